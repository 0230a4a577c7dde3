//! The merge's explanation of itself: serde-serializable, for the job queue's `GET /v1/jobs/{job}`.

use serde::Serialize;

use crate::geometry::{Pose, se3};

/// A pose on the wire: position and ROS-order quaternion `[qx, qy, qz, qw]` (`qw ≥ 0`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseRecord {
    pub position: [f64; 3],
    pub quaternion: [f64; 4],
}

impl From<&Pose> for PoseRecord {
    fn from(p: &Pose) -> Self {
        let (position, quaternion) = se3::to_position_quaternion(p);
        PoseRecord { position, quaternion }
    }
}

/// Closure accounting over the whole merge.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ClosureCounts {
    /// Queries run.
    pub tried: usize,
    /// Verified answers (relocalization status `localized`) — plus any supplied by the caller.
    pub verified: usize,
    /// Candidates referring to keyframes outside the input or to the wrong kind of session.
    pub unusable: usize,
    /// In a consensus cluster and hence in the graph.
    pub used: usize,
    pub used_inter_session: usize,
    pub used_intra_session: usize,
    /// Verified but inconsistent with every consensus cluster (or, intra-session, implying
    /// more drift than the odometry can have: see `rejected_by_drift_gate`).
    pub rejected_by_consistency: usize,
    /// The intra-session part of `rejected_by_consistency` rejected by the drift gate.
    pub rejected_by_drift_gate: usize,
}

/// Why a session is where it is after the merge.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum SessionStatus {
    /// Was in the map frame already (may have been bent by the optimisation).
    InMap,
    /// Aligned by consensus and optimised into the map frame.
    Merged,
    /// Left as it was: not moved, not in the graph.
    Unconnected { reason: String },
}

/// The end-to-start seam of a session that closes a loop on itself: how far the graph's
/// poses disagree with the verified seam closure (translation of `Z⁻¹·T_i⁻¹·T_j`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeamGap {
    /// The closure's keyframes (the merge's keyframe ids).
    pub query: i64,
    pub matched: i64,
    /// Metres travelled between the two keyframes (the loop's length).
    pub loop_length_m: f64,
    pub before_m: f64,
    pub after_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionReport {
    pub session: i64,
    pub status: SessionStatus,
    pub keyframes: usize,
    /// Inter-session closures verified for this session (0 for map-frame sessions).
    pub closures_verified: usize,
    /// Closures of this session (query side) in the graph, inter + intra.
    pub closures_used: usize,
    /// Strict consensus of the winning alignment (closures agreeing to 0.5 m / 5°).
    pub consensus_support: usize,
    /// `T_map←session` by consensus alone (the "unmerged alignment"), for merged sessions.
    pub alignment: Option<PoseRecord>,
    /// `T_map←session` after the solve (first-keyframe rule, see `MergeOutcome`).
    pub t_map_session_after: Option<PoseRecord>,
    pub seam: Option<SeamGap>,
}

/// A loop factor that DCS switched (mostly) off: its χ² and scale after the solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DownWeightedLoop {
    /// The loop's keyframes (the merge's keyframe ids).
    pub from: i64,
    pub to: i64,
    pub chi2: f64,
    pub dcs_scale: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraphReport {
    pub keyframes: usize,
    pub odometry_factors: usize,
    pub loop_factors: usize,
    pub priors: usize,
    /// `½ Σ rᵀΩr` at the unmerged alignment (the least-squares stage's start)...
    pub cost_before: f64,
    /// ... and `½ Σ ρ(rᵀΩr)` (DCS on loop factors) after the solve.
    pub cost_after: f64,
    /// Of both stages.
    pub iterations: usize,
    pub converged: bool,
    pub loops_down_weighted: Vec<DownWeightedLoop>,
}

/// ATE (RMSE of keyframe positions after one best rigid alignment to the ground truth) over the
/// keyframes of every session in the graph.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AteReport {
    pub keyframes: usize,
    /// Map-frame sessions as given, merged sessions placed by their consensus alignment only.
    pub unmerged_m: f64,
    /// After the pose-graph solve.
    pub merged_m: f64,
}

/// Wall time per stage, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MergeTimings {
    pub closure_search_s: f64,
    pub consensus_s: f64,
    pub graph_solve_s: f64,
    pub total_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MergeReport {
    pub closures: ClosureCounts,
    pub sessions: Vec<SessionReport>,
    /// `None` when no session was connected (nothing to optimise).
    pub graph: Option<GraphReport>,
    pub ate: Option<AteReport>,
    pub timings: MergeTimings,
}
