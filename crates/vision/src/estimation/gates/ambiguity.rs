//! The ambiguity test: two *different* places both pass the inlier gate — is the best one
//! clearly better, or is the scene self-similar (corridors, shelves) and the answer unsafe?
//!
//! Design. Let the best hypothesis have `m₁` inliers out of `n₁` correspondences, inlier rate
//! `w₁ = m₁ / n₁`. If the runner-up were the same kind of answer — a correct pose of a place seen
//! equally well — its count would look like `Binomial(n₂, w₁)`. "Clearly better" means the
//! runner-up's count `m₂` is improbably low under that model: `p = P(Binomial(n₂, w₁) ≤ m₂) < β`
//! (β = 1e-3 by default). Otherwise the two are statistically indistinguishable and the answer is
//! ambiguous; a relocalizer should then return "not localised" rather than a coin toss.
//!
//! "Different place" = the poses differ by more than 1 m or 10° (configurable): hypotheses that
//! agree on the place support each other and are not a conflict.

use crate::estimation::stats::ln_binomial_lower_tail;
use lifemap_geometry::geometry::{Pose, se3};

/// A verified candidate: its pose and support.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseHypothesis {
    pub t_world_camera: Pose,
    pub num_inliers: usize,
    pub num_correspondences: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct AmbiguityTest {
    /// Centre distance beyond which two poses are different places (m).
    pub min_separation_m: f64,
    /// Rotation beyond which two poses are different places (rad).
    pub min_separation_rad: f64,
    /// Significance level β for "improbably low".
    pub beta: f64,
}

impl Default for AmbiguityTest {
    fn default() -> Self {
        AmbiguityTest { min_separation_m: 1.0, min_separation_rad: 10f64.to_radians(), beta: 1e-3 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AmbiguityDecision {
    /// No runner-up, or it agrees with the best on the place.
    Unique,
    /// A different place passed too, but its count is improbably low under the best's rate.
    ClearlyBetter { p_value: f64 },
    /// The two places cannot be told apart: do not answer.
    Ambiguous { p_value: f64 },
}

impl AmbiguityDecision {
    pub fn accepts(&self) -> bool {
        !matches!(self, AmbiguityDecision::Ambiguous { .. })
    }
}

impl AmbiguityTest {
    /// Whether two poses are different places.
    pub fn are_different_places(&self, a: &Pose, b: &Pose) -> bool {
        let (rot, centre) = se3::pose_error(a, b);
        centre > self.min_separation_m || rot > self.min_separation_rad
    }

    /// Decide between `best` and the strongest other hypothesis that passed the inlier gate.
    pub fn decide(
        &self,
        best: &PoseHypothesis,
        runner_up: Option<&PoseHypothesis>,
    ) -> AmbiguityDecision {
        let Some(r) = runner_up else {
            return AmbiguityDecision::Unique;
        };
        if !self.are_different_places(&best.t_world_camera, &r.t_world_camera) {
            return AmbiguityDecision::Unique;
        }
        if best.num_correspondences == 0 {
            return AmbiguityDecision::Ambiguous { p_value: 1.0 };
        }
        let w1 = (best.num_inliers as f64 / best.num_correspondences as f64).clamp(0.0, 1.0);
        let p_value =
            ln_binomial_lower_tail(r.num_correspondences as u64, r.num_inliers as u64, w1).exp();
        if p_value < self.beta {
            AmbiguityDecision::ClearlyBetter { p_value }
        } else {
            AmbiguityDecision::Ambiguous { p_value }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn hyp(x: f64, yaw_deg: f64, m: usize, n: usize) -> PoseHypothesis {
        PoseHypothesis {
            t_world_camera: Pose::from_parts(
                Translation3::new(x, 0.0, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
            ),
            num_inliers: m,
            num_correspondences: n,
        }
    }

    #[test]
    fn decisions() {
        let t = AmbiguityTest::default();
        let best = hyp(0.0, 0.0, 120, 300);
        assert_eq!(t.decide(&best, None), AmbiguityDecision::Unique);
        // Same place (0.5 m, 5° away): support, not conflict.
        assert_eq!(t.decide(&best, Some(&hyp(0.5, 5.0, 110, 300))), AmbiguityDecision::Unique);
        // Different place with a quarter of the support: P(Bin(300, 0.4) ≤ 30) ≈ 1e-25.
        let d = t.decide(&best, Some(&hyp(5.0, 0.0, 30, 300)));
        assert!(
            matches!(d, AmbiguityDecision::ClearlyBetter { p_value } if p_value < 1e-15),
            "{d:?}"
        );
        // Different place (rotated 30°) with nearly the same support: ambiguous.
        let d = t.decide(&best, Some(&hyp(0.0, 30.0, 110, 300)));
        assert!(matches!(d, AmbiguityDecision::Ambiguous { p_value } if p_value > 0.05), "{d:?}");
        assert!(!d.accepts());
        // Between: 95 of 300 under w = 0.4 → mean 120, sd 8.5: p ≈ 2e-3 — still ambiguous at β = 1e-3,
        // 85 of 300 (p ≈ 1e-5) is clearly worse.
        assert!(!t.decide(&best, Some(&hyp(3.0, 0.0, 95, 300))).accepts());
        assert!(t.decide(&best, Some(&hyp(3.0, 0.0, 85, 300))).accepts());
    }
}
