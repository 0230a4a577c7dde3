//! Inverse document frequency over a set of documents, for scoring raw-count vectors (the
//! textbook TF-IDF setting). A trained [`super::Vocabulary`] carries its own idf per word.

use super::bow::{BowVector, WordId};

/// idf_i = ln(N / n_i): N documents, n_i of them contain word i. Words no document contains
/// get 0 (they cannot discriminate anything in this collection).
#[derive(Debug, Clone, PartialEq)]
pub struct Idf {
    weights: Vec<f64>,
}

impl Idf {
    /// idf from a document collection.
    pub fn from_documents(docs: &[BowVector]) -> Self {
        let n_words = docs.iter().flat_map(|d| d.words()).max().map_or(0, |w| w as usize + 1);
        let mut df = vec![0u32; n_words];
        for d in docs {
            for w in d.words() {
                df[w as usize] += 1;
            }
        }
        let n = docs.len() as f64;
        Self {
            weights: df
                .iter()
                .map(|&c| if c == 0 { 0.0 } else { (n / f64::from(c)).ln() })
                .collect(),
        }
    }

    pub fn weight(&self, word: WordId) -> f64 {
        self.weights.get(word as usize).copied().unwrap_or(0.0)
    }

    /// tf·idf: each value times its word's idf; words with idf 0 disappear.
    pub fn apply(&self, v: &BowVector) -> BowVector {
        v.map_values(|w, x| x * self.weight(w))
    }
}
