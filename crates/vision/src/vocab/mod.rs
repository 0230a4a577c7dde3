//! The vocabulary tree: hierarchical k-medians over 256-bit binary descriptors (DBoW2's
//! algorithm), descriptor → word transforms, tf·idf bag-of-words vectors, DBoW2's direct index,
//! and the DBoW2 / ORB-SLAM text format.
//!
//! ```text
//! train(documents, params) ──► Vocabulary ──transform──► BowVector (word → tf·idf, L1 = 1)
//!                                 │  └──transform_with_features──► + FeatureVector (node → kp idx)
//!                                 └── from_dbow2_text / to_dbow2_text (ORBvoc.txt)
//! ```

mod bow;
mod majority;
pub mod synthetic;
mod text;
mod train;
mod tree;
mod weighting;

#[cfg(test)]
mod tests;

pub use bow::{BowVector, FeatureVector, NodeId, WordId};
pub use text::{TextErrorKind, TextFormatError};
pub use train::{MIN_TRAINING_DOCUMENTS, TrainError, TrainParams, train};
pub use tree::{DEFAULT_LEVELS_UP, DbowScoring, DbowWeighting, TreeError, Vocabulary};
pub use weighting::Idf;
