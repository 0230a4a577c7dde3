//! The vocabulary tree in flat arrays, and descriptor → word / BoW transforms.
//!
//! Layout (why): DBoW2 stores a `std::vector<Node>` whose children are `std::vector<NodeId>` and
//! whose descriptors are heap `cv::Mat`s, so every level of the descent chases three pointers.
//! Here node ids are DBoW2's ids, children of a node are *consecutive* ids (true for every tree
//! DBoW2 or this crate trains, and checked on import), and centroids live in one contiguous
//! `Vec<[u64; 4]>`: the descent reads `k` adjacent 32-byte centroids (5 cache lines at k = 10)
//! per level and nothing else.

use thiserror::Error;

use super::bow::{BowVector, FeatureVector, NodeId, WordId};
use lifemap_geometry::features::Descriptor;

/// Default `levels_up` of the direct index (ORB-SLAM uses 4 with k = 10, L = 6).
pub const DEFAULT_LEVELS_UP: u32 = 4;

/// DBoW2's `ScoringType`, kept so a vocabulary file round-trips. lifemap's own scoring is chosen
/// in [`crate::retrieval::Scoring`]; this is file metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DbowScoring {
    L1 = 0,
    L2 = 1,
    ChiSquare = 2,
    Kl = 3,
    Bhattacharyya = 4,
    DotProduct = 5,
}

impl DbowScoring {
    pub fn from_code(code: i64) -> Option<Self> {
        Some(match code {
            0 => Self::L1,
            1 => Self::L2,
            2 => Self::ChiSquare,
            3 => Self::Kl,
            4 => Self::Bhattacharyya,
            5 => Self::DotProduct,
            _ => return None,
        })
    }
}

/// DBoW2's `WeightingType`: how [`Vocabulary::transform`] turns word occurrences into values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DbowWeighting {
    /// Σ idf over occurrences (= term count × idf). lifemap's default, as ORB-SLAM.
    TfIdf = 0,
    /// Term count.
    Tf = 1,
    /// idf once per present word.
    Idf = 2,
    /// 1 per present word.
    Binary = 3,
}

impl DbowWeighting {
    pub fn from_code(code: i64) -> Option<Self> {
        Some(match code {
            0 => Self::TfIdf,
            1 => Self::Tf,
            2 => Self::Idf,
            3 => Self::Binary,
            _ => return None,
        })
    }
}

/// One node in DBoW2 order, as produced by training or read from a text file.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RawNode {
    pub parent: NodeId,
    pub is_leaf: bool,
    pub centroid: [u64; 4],
    pub weight: f64,
}

/// Why a node list does not form a usable tree (node ids are DBoW2 ids, root = 0).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TreeError {
    #[error("branching factor k = {0} is outside 2..=255")]
    BadBranching(u32),
    #[error("depth L = {0} is outside 1..=16")]
    BadDepth(u32),
    #[error("node {node}: parent {parent} does not precede it")]
    ParentNotBefore { node: NodeId, parent: NodeId },
    #[error("node {node}: parent {parent} is a leaf")]
    ParentIsLeaf { node: NodeId, parent: NodeId },
    #[error("node {node}: children of node {parent} are not consecutive")]
    ChildrenNotConsecutive { node: NodeId, parent: NodeId },
    #[error("node {node}: node {parent} has more than k = {k} children")]
    TooManyChildren { node: NodeId, parent: NodeId, k: u32 },
    #[error("node {node}: depth exceeds L = {depth}")]
    TooDeep { node: NodeId, depth: u32 },
    #[error("node {node}: internal node without children")]
    InternalWithoutChildren { node: NodeId },
    #[error("node {node}: weight {weight} is not finite and non-negative")]
    BadWeight { node: NodeId, weight: f64 },
    #[error("the tree has no words")]
    NoWords,
}

/// One tree node as the descent reads it. Children of a node are consecutive `FlatNode`s, so
/// choosing a child and reading where *its* children are touches only the block just scanned:
/// one cache-miss stream per level (the tree is ~50 MB at k = 10, L = 6, far beyond cache).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
struct FlatNode {
    centroid: [u64; 4],
    first_child: NodeId,
    child_count: u32,
    /// Word id for leaves, `NO_WORD` for internal nodes.
    word: WordId,
    _pad: u32,
}

/// A trained (or imported) hierarchical vocabulary of binary words.
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    branching: u32,
    depth: u32,
    scoring: DbowScoring,
    weighting: DbowWeighting,
    /// Per node, DBoW2 ids (the root's centroid is all zeros and never read).
    nodes: Vec<FlatNode>,
    parent: Vec<NodeId>,
    /// Per node; DBoW2 keeps a weight on every node (0 on internal ones), kept for round trips.
    node_weight: Vec<f64>,
    /// Per word (dense copy of the leaves' weights: 1 MB at 123 k words, cache-resident).
    word_weights: Vec<f64>,
    node_of_word: Vec<NodeId>,
}

/// Descriptors descended in lockstep: their cache misses overlap instead of queueing.
const LANES: usize = 8;

const NO_WORD: WordId = WordId::MAX;

impl Vocabulary {
    /// Validates a node list in DBoW2 order (`nodes[i]` is node `i + 1`) and lays it out flat.
    /// Word ids are assigned to leaves in node order, exactly as DBoW2 does.
    pub(crate) fn from_raw(
        branching: u32,
        depth: u32,
        scoring: DbowScoring,
        weighting: DbowWeighting,
        nodes: &[RawNode],
    ) -> Result<Self, TreeError> {
        if !(2..=255).contains(&branching) {
            return Err(TreeError::BadBranching(branching));
        }
        if !(1..=16).contains(&depth) {
            return Err(TreeError::BadDepth(depth));
        }
        let n = nodes.len() + 1;
        let mut v = Vocabulary {
            branching,
            depth,
            scoring,
            weighting,
            nodes: vec![
                FlatNode {
                    centroid: [0; 4],
                    first_child: 0,
                    child_count: 0,
                    word: NO_WORD,
                    _pad: 0,
                };
                n
            ],
            parent: vec![0; n],
            node_weight: vec![0.0; n],
            word_weights: Vec::new(),
            node_of_word: Vec::new(),
        };
        let mut is_leaf = vec![false; n];
        let mut node_depth = vec![0u32; n];
        for (i, raw) in nodes.iter().enumerate() {
            let id = (i + 1) as NodeId;
            let p = raw.parent;
            if p >= id {
                return Err(TreeError::ParentNotBefore { node: id, parent: p });
            }
            let pu = p as usize;
            if is_leaf[pu] {
                return Err(TreeError::ParentIsLeaf { node: id, parent: p });
            }
            if v.nodes[pu].child_count == 0 {
                v.nodes[pu].first_child = id;
            } else if v.nodes[pu].first_child + v.nodes[pu].child_count != id {
                return Err(TreeError::ChildrenNotConsecutive { node: id, parent: p });
            }
            if v.nodes[pu].child_count >= branching {
                return Err(TreeError::TooManyChildren { node: id, parent: p, k: branching });
            }
            v.nodes[pu].child_count += 1;
            node_depth[id as usize] = node_depth[pu] + 1;
            if node_depth[id as usize] > depth {
                return Err(TreeError::TooDeep { node: id, depth });
            }
            if !(raw.weight.is_finite() && raw.weight >= 0.0) {
                return Err(TreeError::BadWeight { node: id, weight: raw.weight });
            }
            is_leaf[id as usize] = raw.is_leaf;
            v.parent[id as usize] = p;
            v.nodes[id as usize].centroid = raw.centroid;
            v.node_weight[id as usize] = raw.weight;
            if raw.is_leaf {
                v.nodes[id as usize].word = v.node_of_word.len() as WordId;
                v.node_of_word.push(id);
                v.word_weights.push(raw.weight);
            }
        }
        if v.node_of_word.is_empty() {
            return Err(TreeError::NoWords);
        }
        if let Some(node) = (0..n).find(|&i| !is_leaf[i] && v.nodes[i].child_count == 0) {
            return Err(TreeError::InternalWithoutChildren { node: node as NodeId });
        }
        Ok(v)
    }

    /// The node list in DBoW2 order (inverse of [`Vocabulary::from_raw`]).
    pub(crate) fn raw_nodes(&self) -> impl Iterator<Item = RawNode> + '_ {
        (1..self.num_nodes()).map(move |i| RawNode {
            parent: self.parent[i],
            is_leaf: self.nodes[i].child_count == 0,
            centroid: self.nodes[i].centroid,
            weight: self.node_weight[i],
        })
    }

    /// Branching factor `k`.
    pub fn branching(&self) -> u32 {
        self.branching
    }

    /// Depth `L` (levels below the root).
    pub fn depth(&self) -> u32 {
        self.depth
    }

    pub fn scoring(&self) -> DbowScoring {
        self.scoring
    }

    pub fn weighting(&self) -> DbowWeighting {
        self.weighting
    }

    pub fn num_words(&self) -> usize {
        self.node_of_word.len()
    }

    /// Nodes including the root.
    pub fn num_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// idf weight of a word (0 = "stopped": the word never contributes).
    pub fn word_weight(&self, word: WordId) -> f64 {
        self.word_weights.get(word as usize).copied().unwrap_or(0.0)
    }

    /// The leaf node of a word.
    pub fn word_node(&self, word: WordId) -> Option<NodeId> {
        self.node_of_word.get(word as usize).copied()
    }

    /// Centroid of a node (the root has none).
    pub fn node_centroid(&self, node: NodeId) -> Option<Descriptor> {
        (node != 0 && (node as usize) < self.num_nodes())
            .then(|| Descriptor::from_words(self.nodes[node as usize].centroid))
    }

    /// Greedy descent (DBoW2's) of up to [`LANES`] descriptors in lockstep: at each level the
    /// nearest child centroid, ties to the first. Writes each descriptor's leaf and the node
    /// it passed at depth `stop_depth` (the leaf itself if the leaf is shallower; the root when
    /// `stop_depth == 0`).
    #[inline]
    fn descend_lanes(
        &self,
        ds: &[Descriptor],
        stop_depth: u32,
        leaf: &mut [NodeId],
        at: &mut [NodeId],
    ) {
        let n = ds.len().min(LANES);
        let mut q = [[0u64; 4]; LANES];
        for (qj, d) in q.iter_mut().zip(ds) {
            *qj = d.words();
        }
        let mut cur = [0u32; LANES];
        let mut at_level = [0u32; LANES];
        let mut level = 0u32;
        loop {
            level += 1;
            let mut active = false;
            for j in 0..n {
                let node = &self.nodes[cur[j] as usize];
                let count = node.child_count as usize;
                if count == 0 {
                    continue;
                }
                active = true;
                let first = node.first_child as usize;
                let mut best = first;
                let mut best_d = u32::MAX;
                for (k, c) in self.nodes[first..first + count].iter().enumerate() {
                    let dist = hamming(&q[j], &c.centroid);
                    if dist < best_d {
                        best_d = dist;
                        best = first + k;
                    }
                }
                cur[j] = best as u32;
                if level <= stop_depth {
                    // Deepest node reached so far, up to `stop_depth`.
                    at_level[j] = best as u32;
                }
            }
            if !active {
                break;
            }
        }
        leaf[..n].copy_from_slice(&cur[..n]);
        at[..n].copy_from_slice(&at_level[..n]);
    }

    /// Leaf and direct-index node of every descriptor.
    fn descend_all(&self, ds: &[Descriptor], stop_depth: u32) -> (Vec<NodeId>, Vec<NodeId>) {
        let mut leaves = vec![0; ds.len()];
        let mut at = vec![0; ds.len()];
        for ((chunk, l), a) in
            ds.chunks(LANES).zip(leaves.chunks_mut(LANES)).zip(at.chunks_mut(LANES))
        {
            self.descend_lanes(chunk, stop_depth, l, a);
        }
        (leaves, at)
    }

    /// Word of one descriptor.
    #[inline]
    pub fn word_of(&self, d: &Descriptor) -> WordId {
        let (mut leaf, mut at) = ([0; 1], [0; 1]);
        self.descend_lanes(std::slice::from_ref(d), 0, &mut leaf, &mut at);
        self.nodes[leaf[0] as usize].word
    }

    /// Words of many descriptors (same order).
    pub fn words_of(&self, ds: &[Descriptor]) -> Vec<WordId> {
        let (leaves, _) = self.descend_all(ds, 0);
        leaves.iter().map(|&l| self.nodes[l as usize].word).collect()
    }

    /// BoW vector of an image: per word the value given by the vocabulary's weighting
    /// (tf·idf for trained vocabularies), L1-normalised, sorted by word. Words of weight 0 are
    /// skipped (DBoW2's "stopped" words) — unless *every* word of the image has weight 0: then
    /// the vector is the words' term counts (tf), so an image a degenerate idf would erase
    /// (a vocabulary trained on one image, or words common to every training image) still
    /// scores against images described the same way instead of scoring 0 against all.
    pub fn transform(&self, ds: &[Descriptor]) -> BowVector {
        let mut words = self.words_of(ds);
        words.sort_unstable();
        self.bow_from_sorted_words(&words)
    }

    /// Whether the weights can rank anything: `false` when the weighting reads idf (tf·idf or
    /// idf) and every word's weight is 0, as training on a single image gives. Such a
    /// vocabulary scores every image by term counts alone ([`Vocabulary::transform`]); the
    /// server refuses to train or import one.
    pub fn has_discriminative_weights(&self) -> bool {
        match self.weighting {
            DbowWeighting::TfIdf | DbowWeighting::Idf => self.word_weights.iter().any(|&w| w > 0.0),
            DbowWeighting::Tf | DbowWeighting::Binary => true,
        }
    }

    /// BoW vector plus the direct index at `levels_up` levels above the leaves (node at depth
    /// `L − levels_up`; the root when `levels_up ≥ L`). Keypoints of stopped words are left out
    /// of both, as in DBoW2 (unless every word is stopped: see [`Vocabulary::transform`]).
    pub fn transform_with_features(
        &self,
        ds: &[Descriptor],
        levels_up: u32,
    ) -> (BowVector, FeatureVector) {
        let stop_depth = self.depth.saturating_sub(levels_up);
        let (leaves, at) = self.descend_all(ds, stop_depth);
        // The same fallback as `transform`: when no word contributes, every keypoint does.
        let any = leaves.iter().any(|&l| self.contributes(self.nodes[l as usize].word));
        let mut words = Vec::with_capacity(ds.len());
        let mut feats = Vec::with_capacity(ds.len());
        for (i, (&leaf, &at_level)) in leaves.iter().zip(&at).enumerate() {
            let w = self.nodes[leaf as usize].word;
            if self.contributes(w) || !any {
                words.push(w);
                feats.push((at_level, i as u32));
            }
        }
        words.sort_unstable();
        (self.bow_from_sorted_words(&words), FeatureVector::from_pairs(feats))
    }

    fn contributes(&self, w: WordId) -> bool {
        match self.weighting {
            DbowWeighting::TfIdf | DbowWeighting::Idf => self.word_weight(w) > 0.0,
            DbowWeighting::Tf | DbowWeighting::Binary => true,
        }
    }

    fn bow_from_sorted_words(&self, words: &[WordId]) -> BowVector {
        let mut pairs = Vec::with_capacity(words.len());
        let mut i = 0;
        while i < words.len() {
            let w = words[i];
            let mut j = i + 1;
            while j < words.len() && words[j] == w {
                j += 1;
            }
            let count = (j - i) as f64;
            let value = match self.weighting {
                DbowWeighting::TfIdf => count * self.word_weight(w),
                DbowWeighting::Tf => count,
                DbowWeighting::Idf => self.word_weight(w),
                DbowWeighting::Binary => 1.0,
            };
            if value > 0.0 {
                pairs.push((w, value));
            }
            i = j;
        }
        if pairs.is_empty() && !words.is_empty() {
            // Every word has weight 0: rank by term counts (see `transform`).
            pairs = words.chunk_by(|a, b| a == b).map(|c| (c[0], c.len() as f64)).collect();
        }
        let mut v = BowVector::from_pairs(pairs);
        v.normalize_l1();
        v
    }

    /// Replaces the per-word weights (used by training after the tree is built).
    pub(crate) fn set_word_weights(&mut self, weights: &[f64]) {
        for (w, &node) in self.node_of_word.iter().enumerate() {
            let weight = weights.get(w).copied().unwrap_or(0.0);
            self.node_weight[node as usize] = weight;
            self.word_weights[w] = weight;
        }
    }

    /// Heap bytes of the tree (for capacity planning).
    pub fn memory_bytes(&self) -> usize {
        let n = self.num_nodes();
        n * (std::mem::size_of::<FlatNode>() + 4 + 8) + self.num_words() * (4 + 8)
    }
}

#[inline]
pub(crate) fn hamming(a: &[u64; 4], b: &[u64; 4]) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}
