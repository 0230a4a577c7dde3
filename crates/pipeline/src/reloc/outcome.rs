//! The relocalizer's answer: exactly the fields of the `/relocalize` response (API.md).

use serde::Serialize;

use crate::geometry::Pose;
use crate::retrieval::KeyframeId;

/// Wire names: `localized | not_localized | ambiguous | rejected_by_prior`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RelocStatus {
    /// One place passed every gate; `pose` is `T_map←camera`.
    Localized,
    /// No place passed the inlier gate and the floor (out of map, or too little overlap).
    NotLocalized,
    /// Two different places passed and cannot be told apart (self-similar scenes).
    Ambiguous,
    /// The answer passed the gates but contradicts the caller's prior.
    RejectedByPrior,
}

impl RelocStatus {
    pub fn as_str(&self) -> &'static str {
        match self {
            RelocStatus::Localized => "localized",
            RelocStatus::NotLocalized => "not_localized",
            RelocStatus::Ambiguous => "ambiguous",
            RelocStatus::RejectedByPrior => "rejected_by_prior",
        }
    }
}

/// The retrieval stage: best place's BoW score, margin to the second place, places verified.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RetrievalSummary {
    pub score: f32,
    /// Score of the best place minus the second place's (the best's score when there is one).
    pub margin: f32,
    /// Places (candidate groups) verified geometrically.
    pub candidates: usize,
    /// `true` when the map was small enough to verify every keyframe in the map frame instead
    /// of retrieving candidates (`score` and `margin` are then 0).
    pub exhaustive: bool,
}

/// RANSAC of the reported hypothesis: iterations run and the adaptive budget reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RansacSummary {
    pub iterations: usize,
    pub budget: usize,
}

/// Wall time per stage in microseconds (summed over places for match / ransac / refine).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct StageTimings {
    pub bow: u64,
    pub retrieve: u64,
    #[serde(rename = "match")]
    pub matching: u64,
    pub ransac: u64,
    pub refine: u64,
    pub total: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RelocOutcome {
    pub status: RelocStatus,
    pub reason: String,
    /// `T_map←camera`; `Some` iff `status` is `Localized`.
    pub pose: Option<Pose>,
    /// 6×6 row-major, `(x, y, z, rx, ry, rz)`, left perturbation of `T_map←camera`
    /// (`T_true = Exp(δ)·T_est`); `Some` iff `pose` is.
    pub covariance: Option<[f64; 36]>,
    /// Keyframe of the best hypothesis (also reported when not localized, for diagnosis).
    pub keyframe: Option<KeyframeId>,
    /// Inliers / correspondences of the best hypothesis (0 when there is none).
    pub inliers: usize,
    pub correspondences: usize,
    /// Inlier radius used (px).
    pub inlier_threshold: f64,
    /// Bonferroni-corrected probability that a wrong pose reaches `inliers` (1 without one).
    pub false_accept_probability: f64,
    pub retrieval: RetrievalSummary,
    pub ransac: RansacSummary,
    pub timings_us: StageTimings,
}
