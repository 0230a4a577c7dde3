//! Relocalizer parameters and input errors.

use thiserror::Error;

use crate::estimation::{AmbiguityTest, EstimationError};
use crate::matching::{MatchOptions, MatchingError, TH_LOW};
use crate::retrieval::GroupingParams;
use crate::vocab::DEFAULT_LEVELS_UP;

/// Everything tunable. Defaults are precision-first (ORB-SLAM / COLMAP practice where they
/// exist; the reason is given per field).
#[derive(Debug, Clone, PartialEq)]
pub struct RelocConfig {
    /// Places (covisibility groups) verified geometrically, best group score first (≤ 64).
    /// Wider than ORB-SLAM on purpose: in aliased buildings the right place and its copies
    /// score alike, and the spatially aware matching can only veto copies it has seen.
    pub top_k: usize,
    /// Retrieval grouping. ORB-SLAM keeps candidates with ≥ 0.8 of the most common words and
    /// groups ≥ 0.75 of the best group score; we keep 0.5 / all groups and let `top_k` cut.
    /// 0.5, not retrieval's default 0 (which ranks the right place first more often, see
    /// [`GroupingParams::min_common_words_ratio`]): the relocalizer is precision-first, and
    /// without the filter `bench reloc` at 10 000 keyframes gave 17 wrong answers of 2000 (11
    /// night queries, 6 out-of-map) against 0 with it — keyframes sharing few of the query's
    /// words are more often the rack template's copies, and the filter keeps them out of the
    /// places the gates must judge. Not higher either: a filter removes the right place when
    /// copies share more words with the query than it does, and then nothing vetoes a copy's
    /// leftover matches. At 0.6 the 50-lap `bench lifelong` map answered one query 5.17 m off
    /// (16 of 33 inliers at the rack template's copy 5 m ahead): the keyframe at the query's own
    /// pose shared 71 words against the best copy's 122 (71 < 0.6 · 122); at 0.5 it is kept and
    /// answers (66 of 73 inliers, 7 mm off). `bench reloc` at 0.5 against 0.6, 10 000 keyframes:
    /// 0 wrong in both, day 96.1 / 95.9 %, night 76.9 / 75.4 %, pallets moved 88.4 / 88.4 %.
    pub grouping: GroupingParams,
    /// Covisible neighbours of a candidate whose map points join its correspondence search (10):
    /// one keyframe sees only part of what the query sees when the query is a metre away.
    /// Neighbours mostly re-observe the candidate's points, which the union gathers once, so
    /// going from 5 to 10 costs ~10 % more matching time and gains ~3 points of same-appearance
    /// recall on the simulator (`lifemap bench reloc`, 10 k keyframes: 92.9 % → 96.3 %).
    pub group_neighbours: usize,
    /// Direct-index level for feature-vector matching (DBoW2 / ORB-SLAM: 4 for a 6-level tree).
    pub levels_up: u32,
    /// Ratio test, distance cap (ORB-SLAM's TH_LOW = 50 bits) and rotation histogram.
    pub matching: MatchOptions,
    /// Match by brute force over the places' points when feature-vector matching found fewer
    /// correspondences than this (the node partition misses matches across node borders)...
    pub brute_force_below: usize,
    /// ... and only when the places hold at most this many points (latency bound).
    pub brute_force_max_points: usize,
    /// The ratio test's second neighbour must lie farther than this from the best (m): two ids
    /// of one physical point do not veto each other, copies of a template elsewhere do.
    pub separation_m: f64,
    /// Inlier radius in pixels (undistorted image). Also sets the gate's chance probability
    /// `p0 = π r² / (W·H)`.
    pub threshold_px: f64,
    /// Significance α of the inlier gate: the accepted answer's (Bonferroni-corrected)
    /// probability of being a chance alignment is below α.
    pub alpha: f64,
    /// RANSAC confidence P in the budget `k = ⌈log(1−P)/log(1−wˢ)⌉`.
    pub ransac_confidence: f64,
    pub min_iterations: usize,
    /// Cap per place. A wrong place has a low inlier ratio, hence a huge budget; the cap bounds
    /// latency (a correct place with ≥ 15 % inliers needs ≤ 1362 iterations at P = 0.99).
    pub max_iterations: usize,
    /// Absolute floor on inliers regardless of the gate (ORB-SLAM accepts at ≥ 50 after
    /// projection search, RTAB-Map at ≥ 20, maplab 10–20). The binomial gate is exact only for
    /// *random* wrong correspondences; aliased structure (identical racks) produces coherent
    /// wrong ones, and a floor guards against small coherent sets.
    pub min_inliers: usize,
    /// Best vs best different place (> 1 m or 10°), β = 1e-3.
    pub ambiguity: AmbiguityTest,
    /// Confidence of the χ²(6) prior gate (0.99).
    pub prior_confidence: f64,
    /// Seed of RANSAC's sampler (each place gets its own stream derived from it).
    pub seed: u64,
}

impl Default for RelocConfig {
    fn default() -> Self {
        RelocConfig {
            top_k: 16,
            grouping: GroupingParams {
                min_common_words_ratio: 0.5,
                min_group_score_ratio: 0.0,
                ..GroupingParams::default()
            },
            group_neighbours: 10,
            levels_up: DEFAULT_LEVELS_UP,
            matching: MatchOptions { ratio: 0.75, max_distance: TH_LOW, check_orientation: true },
            brute_force_below: 30,
            brute_force_max_points: 4000,
            separation_m: 0.5,
            threshold_px: 6.0,
            alpha: 1e-3,
            ransac_confidence: 0.99,
            min_iterations: 50,
            max_iterations: 1000,
            min_inliers: 15,
            ambiguity: AmbiguityTest::default(),
            prior_confidence: 0.99,
            seed: 0x5EED_F1A1,
        }
    }
}

impl RelocConfig {
    /// Reject parameters that make the gates meaningless.
    pub fn validate(&self) -> Result<(), RelocError> {
        let bad = |what: &str| Err(RelocError::InvalidConfig(what.to_string()));
        if self.top_k == 0 || self.top_k > super::group::MAX_GROUPS {
            return bad("top_k must lie in 1..=64");
        }
        if self.separation_m.is_nan() || self.separation_m < 0.0 {
            return bad("separation_m must be non-negative");
        }
        if !(self.threshold_px > 0.0 && self.threshold_px.is_finite()) {
            return bad("threshold_px must be positive");
        }
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return bad("alpha must lie in (0, 1)");
        }
        if !(self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0) {
            return bad("ransac_confidence must lie in (0, 1)");
        }
        if !(self.prior_confidence > 0.0 && self.prior_confidence < 1.0) {
            return bad("prior_confidence must lie in (0, 1)");
        }
        if self.max_iterations == 0 || self.min_iterations > self.max_iterations {
            return bad("need 0 < min_iterations <= max_iterations");
        }
        if self.min_inliers < 4 {
            return bad("min_inliers must be at least 4 (P3P sample + 1)");
        }
        Ok(())
    }
}

/// Malformed input (HTTP 400 / 422 territory). "Not here" is never an error: it is a
/// [`super::RelocOutcome`] with a status.
#[derive(Debug, Error)]
pub enum RelocError {
    #[error("invalid relocalizer configuration: {0}")]
    InvalidConfig(String),
    #[error("query has {keypoints} keypoints but {descriptors} descriptors")]
    LengthMismatch { keypoints: usize, descriptors: usize },
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    #[error("invalid prior: {0}")]
    InvalidPrior(EstimationError),
    #[error("estimation: {0}")]
    Estimation(#[from] EstimationError),
    #[error("matching: {0}")]
    Matching(#[from] MatchingError),
}
