//! Appearance-only loop detection between two image sequences (two traversals of a place, or a
//! session against an earlier one) where there are no 3-D points or intrinsics to verify with.
//!
//! Two stages, each a small piece that knows nothing of the other:
//! 1. [`TwoViewVerifier`] scores an image pair by the correspondences a rigid two-view model
//!    explains: ratio-test ORB matches, then the inliers of a fundamental matrix fitted by the
//!    crate's LO-RANSAC ([`crate::estimation::FundamentalEstimator`]) — DLoopDetector's check
//!    after bag-of-words retrieval. [`similarity_matrix`] runs it over every pair on all cores.
//! 2. [`SequenceMatcher`] ranks references for a query by the mean similarity along a short
//!    diagonal of the matrix (SeqSLAM, Milford & Wyeth 2012): a revisit is a run of consecutive
//!    frames matching consecutive frames, an aliased look-alike is usually one frame.
//!
//! Why both: a single verified image is often beaten by the next metres of a look-alike corridor,
//! and an unverified BoW score is too weak a vote for sequences to repair; verified sequences are
//! what ranks every revisit first (figures in `docs/BENCHMARKS.md`, "Loop detection"). Every
//! (query, reference) pair is verified, as SeqSLAM's full matrix: a BoW top-K leaves holes in
//! the diagonals. Not used by merging, which verifies closures against 3-D points.

mod sequence;
mod verify;

pub use sequence::{SequenceMatcher, SequenceParams, Similarity, WindowAnchor};
pub use verify::{ImageFeatures, PairVerification, TwoViewVerifier, similarity_matrix};

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum LoopDetectionError {
    #[error("{keypoints} keypoints but {descriptors} descriptors: features must pair up")]
    FeatureCountMismatch { keypoints: usize, descriptors: usize },
    #[error("invalid sequence parameters: {0}")]
    InvalidParams(String),
    #[error("the similarity matrix is {rows}×{cols}, got {values} values")]
    ShapeMismatch { rows: usize, cols: usize, values: usize },
    #[error("similarity ({row}, {col}) is not a finite number")]
    NonFinite { row: usize, col: usize },
}
