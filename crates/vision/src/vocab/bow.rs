//! Bag-of-words vectors and DBoW2's direct index ("feature vector").

/// Index of a word (a leaf of the vocabulary tree), `0..num_words`, in DBoW2's order (leaves in
/// node-id order).
pub type WordId = u32;

/// Index of a tree node in DBoW2's numbering (root = 0, then file order of `ORBvoc.txt`).
pub type NodeId = u32;

/// A sparse bag-of-words vector: `(word, value)` pairs sorted by word, no duplicates, no zero
/// values. Produced by [`crate::vocab::Vocabulary::transform`] (tf·idf, L1-normalised) or built
/// from raw counts for textbook scoring.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BowVector {
    entries: Vec<(WordId, f64)>,
}

impl BowVector {
    /// Builds a vector from arbitrary `(word, value)` pairs: sorts, sums duplicates and drops
    /// entries whose value is zero (DBoW2 drops "stopped" words with weight 0 the same way).
    pub fn from_pairs(mut pairs: Vec<(WordId, f64)>) -> Self {
        // In place (stored vectors arrive sorted: the sort only checks, nothing is copied).
        pairs.sort_unstable_by_key(|&(w, _)| w);
        pairs.dedup_by(|next, kept| {
            let same = next.0 == kept.0;
            if same {
                kept.1 += next.1;
            }
            same
        });
        pairs.retain(|&(_, v)| v != 0.0);
        Self { entries: pairs }
    }

    /// Dense raw counts (`counts[i]` occurrences of word `i`), e.g. for the textbook TF-IDF
    /// examples. Not normalised.
    pub fn from_counts(counts: &[u32]) -> Self {
        Self {
            entries: counts
                .iter()
                .enumerate()
                .filter(|&(_, &c)| c > 0)
                .map(|(w, &c)| (w as WordId, f64::from(c)))
                .collect(),
        }
    }

    pub fn entries(&self) -> &[(WordId, f64)] {
        &self.entries
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn words(&self) -> impl Iterator<Item = WordId> + '_ {
        self.entries.iter().map(|&(w, _)| w)
    }

    pub fn l1_norm(&self) -> f64 {
        self.entries.iter().map(|&(_, v)| v.abs()).sum()
    }

    pub fn l2_norm(&self) -> f64 {
        self.entries.iter().map(|&(_, v)| v * v).sum::<f64>().sqrt()
    }

    /// Scales the vector to unit L1 norm (no-op for the empty vector).
    pub fn normalize_l1(&mut self) {
        let n = self.l1_norm();
        if n > 0.0 {
            self.entries.iter_mut().for_each(|e| e.1 /= n);
        }
    }

    /// Value of `word`, 0 when absent (binary search).
    pub fn get(&self, word: WordId) -> f64 {
        self.entries.binary_search_by_key(&word, |&(w, _)| w).map_or(0.0, |i| self.entries[i].1)
    }

    /// Multiplies each entry by `f(word)`, dropping entries that become zero (e.g. idf = 0).
    pub fn map_values(&self, mut f: impl FnMut(WordId, f64) -> f64) -> Self {
        Self {
            entries: self
                .entries
                .iter()
                .map(|&(w, v)| (w, f(w, v)))
                .filter(|&(_, v)| v != 0.0)
                .collect(),
        }
    }
}

/// DBoW2's direct index: for each tree node at a fixed level (`levels_up` above the leaves), the
/// indices of the query keypoints that fell under it, ascending. Matching descriptors only within
/// the same node is what makes ORB-SLAM's BoW-guided matching fast.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeatureVector {
    entries: Vec<(NodeId, Vec<u32>)>,
}

impl FeatureVector {
    /// Groups `(node, keypoint index)` pairs; the result is sorted by node, indices ascending.
    pub fn from_pairs(mut pairs: Vec<(NodeId, u32)>) -> Self {
        pairs.sort_unstable();
        let mut entries: Vec<(NodeId, Vec<u32>)> = Vec::new();
        for (node, idx) in pairs {
            match entries.last_mut() {
                Some(last) if last.0 == node => last.1.push(idx),
                _ => entries.push((node, vec![idx])),
            }
        }
        Self { entries }
    }

    pub fn entries(&self) -> &[(NodeId, Vec<u32>)] {
        &self.entries
    }

    /// Keypoint indices under `node` (empty when none).
    pub fn features_of(&self, node: NodeId) -> &[u32] {
        self.entries.binary_search_by_key(&node, |e| e.0).map_or(&[][..], |i| &self.entries[i].1)
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_pairs_sorts_merges_and_drops_zeros() {
        let v = BowVector::from_pairs(vec![(5, 1.0), (2, 0.5), (5, 2.0), (9, 0.0)]);
        assert_eq!(v.entries(), &[(2, 0.5), (5, 3.0)]);
        assert_eq!(v.get(5), 3.0);
        assert_eq!(v.get(9), 0.0);
    }

    #[test]
    fn feature_vector_groups_by_node() {
        let f = FeatureVector::from_pairs(vec![(7, 3), (2, 1), (7, 0)]);
        assert_eq!(f.features_of(7), &[0, 3]);
        assert_eq!(f.features_of(2), &[1]);
        assert!(f.features_of(1).is_empty());
    }
}
