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
//! Why both, measured on the corridor revisit set (`tests/place_recognition.rs`, 111 queries
//! against 111 references, partner = ±2 frames): single images ranked by BoW score put the
//! partner first for 31 % of the queries, by verified inliers for 82 %, the misses ±3–6
//! frames off where the next metres of corridor look the same. Sequences of verified inliers
//! rank every partner first from 17 frames on (9 frames: 91 %, 13: 98 %); sequences of BoW
//! scores reach only 77 % at 21 frames and 89 % at 31 — the verification is what makes each
//! frame's vote informative.
//!
//! Cost: every (query, reference) pair is verified (SeqSLAM's full matrix), ~2 ms per pair of
//! ~900-feature images on one core; verifying only each query's BoW top-K leaves holes in the
//! diagonals (K = 20: 93 % at 21 frames). Not yet wired into merging, which verifies closures
//! against 3-D points with the relocalization pipeline.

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
