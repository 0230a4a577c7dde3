//! Tuning of a merge, with defaults matched to the simulator's odometry and the relocalizer's
//! accuracy (see each field).

use super::error::MergeError;

/// Which sessions are searched for loops with their own earlier path (laps, end-to-start seams).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntraSessionLoops {
    None,
    /// Only the sessions being merged.
    MergingSessions,
    /// Every session in the graph, the map-frame ones included (a first session was never
    /// optimised: its own seam is usually its largest error).
    AllSessions,
}

impl IntraSessionLoops {
    pub(crate) fn applies(&self, to_merge: bool) -> bool {
        match self {
            IntraSessionLoops::None => false,
            IntraSessionLoops::MergingSessions => to_merge,
            IntraSessionLoops::AllSessions => true,
        }
    }
}

/// How the map frame is held fixed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GaugePolicy {
    /// One prior on the first keyframe of each map-frame session: those sessions may bend too
    /// (their own loops and the new closures correct their drift); the map frame stays where
    /// their first keyframes were.
    FirstKeyframe,
    /// A prior on every keyframe of the map-frame sessions: only the merged sessions move.
    AllKeyframes,
}

/// When closures "agree" (see `consensus.rs`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsensusConfig {
    /// Closures (the seed included) that must agree before an alignment is believed.
    pub min_support: usize,
    /// Strict agreement of two implied alignments, evaluated at the query keyframes.
    pub max_translation_m: f64,
    pub max_rotation_deg: f64,
    /// Extra tolerance per metre travelled between two closures when a consensus run is grown
    /// along the trajectory: the implied alignment drifts with the odometry (the simulator's
    /// 2 % scale error and 0.2°/m heading bias, for two sessions).
    pub drift_translation_per_m: f64,
    pub drift_rotation_deg_per_m: f64,
    /// A run is not grown across a gap longer than this (metres travelled without a closure).
    pub max_bridge_m: f64,
    /// Drift gate for intra-session closures: a loop of length `L` (metres travelled) may imply
    /// a correction of at most `max_translation_m + intra_translation_per_m·L` at the keyframe
    /// and `max_rotation_deg + intra_rotation_deg_per_m·L`. Odometry cannot drift by an aisle
    /// or turn a camera around in 20 m; an aliased rack seen from the next aisle can.
    pub intra_translation_per_m: f64,
    pub intra_rotation_deg_per_m: f64,
}

impl Default for ConsensusConfig {
    fn default() -> Self {
        ConsensusConfig {
            min_support: 3,
            max_translation_m: 0.5,
            max_rotation_deg: 5.0,
            drift_translation_per_m: 0.05,
            drift_rotation_deg_per_m: 0.5,
            max_bridge_m: 10.0,
            intra_translation_per_m: 0.08,
            intra_rotation_deg_per_m: 0.8,
        }
    }
}

/// Odometry noise: standard deviations of one odometry edge growing with the distance `d`
/// travelled and the angle `θ` turned between the two keyframes,
/// `σ_t = t0 + kt·d`, `σ_r = r0 + kr·d + kθ·θ` (isotropic in 3-D: session poses carry no
/// covariance, so the model is the wheel odometry's, per-axis equal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryNoise {
    pub t0_m: f64,
    pub kt: f64,
    pub r0_deg: f64,
    pub kr_deg_per_m: f64,
    pub k_theta: f64,
}

impl Default for OdometryNoise {
    fn default() -> Self {
        // 2 % of distance, 0.2°/m (the simulator's systematic drift), 2 % of the turn.
        OdometryNoise { t0_m: 0.005, kt: 0.02, r0_deg: 0.05, kr_deg_per_m: 0.2, k_theta: 0.02 }
    }
}

impl OdometryNoise {
    /// `(σ_t [m], σ_r [rad])` of an edge covering `distance` metres and `turn` radians.
    pub fn sigmas(&self, distance: f64, turn: f64) -> (f64, f64) {
        (
            self.t0_m + self.kt * distance,
            (self.r0_deg + self.kr_deg_per_m * distance).to_radians() + self.k_theta * turn,
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MergeConfig {
    /// Query every n-th keyframe (1: all).
    pub query_stride: usize,
    /// Worker threads of the closure search.
    pub threads: usize,
    /// Intra-session queries only see keyframes at least this far back along the path (m).
    pub min_loop_separation: f64,
    pub intra_session: IntraSessionLoops,
    pub consensus: ConsensusConfig,
    pub odometry: OdometryNoise,
    /// Loop-closure factor noise (PnP on the relocalizer's inliers is a few cm / < 1°).
    pub loop_sigma_m: f64,
    pub loop_sigma_deg: f64,
    /// DCS parameter Φ on loop factors' χ² (6 dof): a closure with χ² > 3Φ is down-weighted
    /// below half its information; false closures that survived consensus stop pulling.
    pub dcs_phi: f64,
    pub gauge: GaugePolicy,
    pub max_iterations: usize,
}

impl Default for MergeConfig {
    fn default() -> Self {
        MergeConfig {
            query_stride: 1,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            min_loop_separation: 15.0,
            intra_session: IntraSessionLoops::AllSessions,
            consensus: ConsensusConfig::default(),
            odometry: OdometryNoise::default(),
            loop_sigma_m: 0.05,
            loop_sigma_deg: 1.0,
            dcs_phi: 10.0,
            gauge: GaugePolicy::FirstKeyframe,
            max_iterations: 100,
        }
    }
}

impl MergeConfig {
    pub fn validate(&self) -> Result<(), MergeError> {
        let c = &self.consensus;
        let positive = |x: f64| x.is_finite() && x > 0.0;
        let non_negative = |x: f64| x.is_finite() && x >= 0.0;
        if c.min_support == 0 {
            return Err(MergeError::InvalidConfig("consensus.min_support must be at least 1"));
        }
        if !(positive(c.max_translation_m) && positive(c.max_rotation_deg)) {
            return Err(MergeError::InvalidConfig("consensus tolerances must be positive"));
        }
        if !(non_negative(c.drift_translation_per_m)
            && non_negative(c.drift_rotation_deg_per_m)
            && non_negative(c.max_bridge_m)
            && non_negative(c.intra_translation_per_m)
            && non_negative(c.intra_rotation_deg_per_m))
        {
            return Err(MergeError::InvalidConfig("consensus drift allowances must be >= 0"));
        }
        let o = &self.odometry;
        let odometry_ok = non_negative(o.kt)
            && non_negative(o.kr_deg_per_m)
            && non_negative(o.k_theta)
            && positive(o.t0_m)
            && positive(o.r0_deg);
        if !odometry_ok {
            return Err(MergeError::InvalidConfig("odometry noise must be positive"));
        }
        if !(positive(self.loop_sigma_m) && positive(self.loop_sigma_deg) && positive(self.dcs_phi))
        {
            return Err(MergeError::InvalidConfig("loop sigmas and dcs_phi must be positive"));
        }
        if !non_negative(self.min_loop_separation) {
            return Err(MergeError::InvalidConfig("min_loop_separation must be >= 0"));
        }
        Ok(())
    }
}
