//! The inlier-count gate: accept a pose only if its inlier count is improbable under chance.
//!
//! Null hypothesis: the pose is wrong, so every correspondence is effectively a random wrong one
//! and lands inside the inlier disc (radius `r` px) independently with probability `p0`. The
//! inlier count is then `Binomial(n, p0)` and the false-accept probability of a count `m` is the
//! upper tail `P(X ≥ m)`, computed exactly in log space ([`crate::estimation::stats`]).
//!
//! Default `p0 = π r² / (W · H)` ([`InlierGate::from_camera`]): a wrong correspondence's predicted
//! pixel is uniform over the image. This is optimistic for repetitive texture (mismatches cluster
//! near the right place) — override `p0` from data if available ([`InlierGate::new`]).
//!
//! Two refinements a relocalizer should turn on (both off by default so the textbook numbers hold):
//! * [`InlierGate::with_minimal_sample`]: a hypothesis fits its own `s` sample points exactly, so
//!   only `m − s` of the other `n − s` count as evidence.
//! * [`InlierGate::with_hypotheses`]: RANSAC keeps the best of `K` hypotheses; the Bonferroni bound
//!   `K · P(X ≥ m)` bounds the probability that *any* wrong one reaches `m`.

use crate::estimation::error::EstimationError;
use crate::estimation::stats::ln_binomial_upper_tail;
use lifemap_geometry::geometry::Camera;

/// Default significance level α.
pub const DEFAULT_ALPHA: f64 = 1e-3;

#[derive(Debug, Clone, PartialEq)]
pub struct InlierGate {
    p0: f64,
    alpha: f64,
    minimal_sample: usize,
    hypotheses: usize,
}

/// The gate's verdict on one count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateDecision {
    pub accepted: bool,
    /// Probability that a wrong pose would reach this many inliers.
    pub false_accept_probability: f64,
    /// The smallest count that would have been accepted (`None`: no count can reach α).
    pub min_inliers: Option<usize>,
}

impl InlierGate {
    /// A gate with an explicit chance-inlier probability `p0 ∈ (0, 1)` and α = 1e-3.
    pub fn new(p0: f64) -> Result<InlierGate, EstimationError> {
        if !(p0 > 0.0 && p0 < 1.0) {
            return Err(EstimationError::InvalidInput(format!("p0 must be in (0, 1), got {p0}")));
        }
        Ok(InlierGate { p0, alpha: DEFAULT_ALPHA, minimal_sample: 0, hypotheses: 1 })
    }

    /// `p0 = π r² / (W · H)` for inlier radius `threshold_px` on `camera`'s image.
    pub fn from_camera(camera: &Camera, threshold_px: f64) -> Result<InlierGate, EstimationError> {
        let area = camera.width as f64 * camera.height as f64;
        let p0 = std::f64::consts::PI * threshold_px * threshold_px / area;
        InlierGate::new(p0.min(0.5))
    }

    /// Significance level α ∈ (0, 1).
    pub fn with_alpha(mut self, alpha: f64) -> Result<InlierGate, EstimationError> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(EstimationError::InvalidInput(format!(
                "alpha must be in (0, 1), got {alpha}"
            )));
        }
        self.alpha = alpha;
        Ok(self)
    }

    /// Discount the `s` points of the minimal sample that produced the hypothesis.
    pub fn with_minimal_sample(mut self, s: usize) -> InlierGate {
        self.minimal_sample = s;
        self
    }

    /// Bonferroni correction for the best of `k ≥ 1` hypotheses.
    pub fn with_hypotheses(mut self, k: usize) -> InlierGate {
        self.hypotheses = k.max(1);
        self
    }

    pub fn p0(&self) -> f64 {
        self.p0
    }

    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Probability that a wrong pose gets `≥ m` inliers among `n` correspondences.
    pub fn false_accept_probability(&self, n: usize, m: usize) -> f64 {
        let s = self.minimal_sample;
        if m <= s || n <= s {
            return 1.0;
        }
        let ln_tail = ln_binomial_upper_tail((n - s) as u64, (m - s) as u64, self.p0);
        (ln_tail + (self.hypotheses as f64).ln()).exp().min(1.0)
    }

    /// The smallest `m` with false-accept probability `< α`; `None` if even `m = n` is not enough.
    pub fn min_inliers(&self, n: usize) -> Option<usize> {
        if self.false_accept_probability(n, n) >= self.alpha {
            return None;
        }
        // The tail decreases in m: binary search for the first m below α.
        let (mut lo, mut hi) = (0usize, n);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if self.false_accept_probability(n, mid) < self.alpha {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        Some(lo)
    }

    /// Judge `m` inliers out of `n` correspondences.
    pub fn evaluate(&self, n: usize, m: usize) -> GateDecision {
        let fap = self.false_accept_probability(n, m);
        GateDecision {
            accepted: fap < self.alpha,
            false_accept_probability: fap,
            min_inliers: self.min_inliers(n),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_answers_n24_p005() {
        let g = InlierGate::new(0.05).unwrap();
        assert!((g.false_accept_probability(24, 4) - 0.030).abs() < 1e-3);
        assert!((g.false_accept_probability(24, 5) - 0.0060).abs() < 1e-4);
        assert!((g.false_accept_probability(24, 6) - 0.00096).abs() < 2e-5);
        assert_eq!(g.min_inliers(24), Some(6));
        let d = g.evaluate(24, 5);
        assert!(!d.accepted && d.min_inliers == Some(6));
        assert!(g.evaluate(24, 6).accepted);
    }

    #[test]
    fn camera_model_and_corrections() {
        let cam = Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480);
        let g = InlierGate::from_camera(&cam, 4.0).unwrap();
        assert!((g.p0() - std::f64::consts::PI * 16.0 / 307_200.0).abs() < 1e-15);
        let plain = g.min_inliers(500).unwrap();
        let corrected =
            g.clone().with_minimal_sample(3).with_hypotheses(1000).min_inliers(500).unwrap();
        assert!(corrected > plain, "{corrected} vs {plain}");
        // n = 10⁵ stays finite and monotone.
        let big = g.min_inliers(100_000).unwrap();
        assert!(big > plain && big < 200, "{big}");
    }

    proptest::proptest! {
        /// The tail falls with m, and the gate's m is exactly where it crosses α.
        #[test]
        fn tail_is_monotone_and_gate_is_tight(n in 10usize..3000, p0 in 1e-4f64..0.3) {
            let g = InlierGate::new(p0).unwrap();
            let mut prev = 1.0;
            for m in (0..=n).step_by((n / 20).max(1)) {
                let t = g.false_accept_probability(n, m);
                proptest::prop_assert!(t <= prev + 1e-12 && (0.0..=1.0).contains(&t));
                prev = t;
            }
            if let Some(m) = g.min_inliers(n) {
                proptest::prop_assert!(g.false_accept_probability(n, m) < g.alpha());
                proptest::prop_assert!(m == 0 || g.false_accept_probability(n, m - 1) >= g.alpha());
            }
        }
    }

    #[test]
    fn tiny_n_cannot_pass_and_bad_parameters_are_rejected() {
        let g = InlierGate::new(0.5).unwrap();
        assert_eq!(g.min_inliers(3), None);
        assert!(InlierGate::new(0.0).is_err() && InlierGate::new(f64::NAN).is_err());
        assert!(g.with_alpha(1.5).is_err());
    }
}
