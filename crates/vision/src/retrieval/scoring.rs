//! Similarity scores between bag-of-words vectors.
//!
//! All scores are computed over the words two vectors have in common, which is what lets the
//! inverted index evaluate them by walking posting lists only. Every score is scale-invariant
//! (vectors are normalised first), in `[0, 1]` for non-negative vectors, 1 for identical
//! directions.

use crate::vocab::BowVector;

/// Scoring function.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scoring {
    /// DBoW2's L1 score (Nistér & Stewénius): s = 1 − ½‖v/|v|₁ − w/|w|₁‖₁
    /// = ½ Σ_common (|v_i| + |w_i| − |v_i − w_i|). ORB-SLAM's choice and the default.
    #[default]
    L1,
    /// DBoW2's L2 score: s = 1 − √(1 − v·w) with L2-normalised vectors
    /// (a monotone map of ‖v − w‖₂ = √(2 − 2 v·w)).
    L2,
    /// Cosine similarity v·w / (‖v‖₂ ‖w‖₂).
    Cosine,
}

impl Scoring {
    /// The norm each vector is divided by before scoring.
    pub fn norm(self, v: &BowVector) -> f64 {
        match self {
            Scoring::L1 => v.l1_norm(),
            Scoring::L2 | Scoring::Cosine => v.l2_norm(),
        }
    }

    /// Contribution of one common word, values already normalised.
    #[inline(always)]
    pub(crate) fn term(self, q: f32, w: f32) -> f32 {
        match self {
            Scoring::L1 => 0.5 * (q.abs() + w.abs() - (q - w).abs()),
            Scoring::L2 | Scoring::Cosine => q * w,
        }
    }

    /// Final score from the sum of [`Scoring::term`]s, in [0, 1]: the terms are summed in f32,
    /// so identical vectors can add up to slightly more than 1 (1.0000015 was served).
    #[inline]
    pub(crate) fn finish(self, sum: f64) -> f64 {
        match self {
            Scoring::L1 | Scoring::Cosine => sum.clamp(0.0, 1.0),
            Scoring::L2 => {
                if sum >= 1.0 {
                    1.0
                } else {
                    1.0 - (1.0 - sum).sqrt()
                }
            }
        }
    }

    /// Score of two vectors (brute force over the sorted entries; 0 if either is empty).
    pub fn score(self, a: &BowVector, b: &BowVector) -> f64 {
        let (na, nb) = (self.norm(a), self.norm(b));
        if na == 0.0 || nb == 0.0 {
            return 0.0;
        }
        let (ea, eb) = (a.entries(), b.entries());
        let (mut i, mut j, mut sum) = (0, 0, 0.0f64);
        while i < ea.len() && j < eb.len() {
            match ea[i].0.cmp(&eb[j].0) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    let (v, w) = (ea[i].1 / na, eb[j].1 / nb);
                    sum += match self {
                        Scoring::L1 => 0.5 * (v.abs() + w.abs() - (v - w).abs()),
                        Scoring::L2 | Scoring::Cosine => v * w,
                    };
                    i += 1;
                    j += 1;
                }
            }
        }
        self.finish(sum)
    }

    /// The best score any database vector could reach against a query whose normalised values
    /// on the words that occur in the database are `present` (the others can never match).
    ///
    /// L1: the best database vector is the query restricted to those words and renormalised;
    /// its score is Σ_present v_i (the query mass the database can explain). Cosine: the same
    /// vector gives √(Σ_present v_i²). L2: 1 − √(1 − cosine bound).
    pub(crate) fn achievable(self, present: impl Iterator<Item = f32>) -> f64 {
        match self {
            Scoring::L1 => present.map(|v| f64::from(v.abs())).sum(),
            Scoring::Cosine => present.map(|v| f64::from(v * v)).sum::<f64>().sqrt(),
            Scoring::L2 => {
                let c = present.map(|v| f64::from(v * v)).sum::<f64>().sqrt();
                Scoring::L2.finish(c)
            }
        }
    }
}
