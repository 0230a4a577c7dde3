//! Robust kernels applied by iteratively reweighted least squares (IRLS).
//!
//! Each kernel is a function `ρ(s)` of the squared Mahalanobis error `s = rᵀΩr`; the factor's
//! cost becomes `½ρ(s)` and, at each linearisation, its normal-equation contribution is scaled
//! by the IRLS weight `w = ρ'(s)`. Because `ρ` is a true cost, the LM gain ratio stays consistent.

use serde::Serialize;

/// A robust loss on the squared error `s = rᵀΩr`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum RobustKernel {
    /// Plain least squares, `ρ(s) = s`.
    None,
    /// Huber with threshold `k` on the Mahalanobis *distance* `√s`.
    Huber(f64),
    /// Cauchy with scale `c`: `ρ(s) = c² ln(1 + s/c²)`.
    Cauchy(f64),
    /// Dynamic Covariance Scaling (Agarwal et al., ICRA 2013) with parameter `Φ`: the
    /// information is scaled by `σ² ` with `σ = min(1, 2Φ/(Φ + s))`. Its cost, the integral of
    /// that weight, is `s` for `s ≤ Φ` and `3Φ − 4Φ²/(Φ + s)` beyond: bounded by `3Φ`, so a
    /// false loop closure stops pulling the graph.
    Dcs(f64),
}

impl RobustKernel {
    /// `ρ(s)`.
    pub fn cost(&self, s: f64) -> f64 {
        match *self {
            RobustKernel::None => s,
            RobustKernel::Huber(k) => {
                if s <= k * k {
                    s
                } else {
                    2.0 * k * s.sqrt() - k * k
                }
            }
            RobustKernel::Cauchy(c) => c * c * (s / (c * c)).ln_1p(),
            RobustKernel::Dcs(phi) => {
                if s <= phi {
                    s
                } else {
                    3.0 * phi - 4.0 * phi * phi / (phi + s)
                }
            }
        }
    }

    /// IRLS weight `ρ'(s)`.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            RobustKernel::None => 1.0,
            RobustKernel::Huber(k) => {
                if s <= k * k {
                    1.0
                } else {
                    k / s.sqrt()
                }
            }
            RobustKernel::Cauchy(c) => 1.0 / (1.0 + s / (c * c)),
            RobustKernel::Dcs(_) => {
                let scale = self.dcs_scale(s);
                scale * scale
            }
        }
    }

    /// DCS's scale `σ = min(1, 2Φ/(Φ + s))` (1 for every other kernel).
    pub fn dcs_scale(&self, s: f64) -> f64 {
        match *self {
            RobustKernel::Dcs(phi) => (2.0 * phi / (phi + s)).min(1.0),
            _ => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_derivatives_of_costs() {
        for k in [
            RobustKernel::None,
            RobustKernel::Huber(1.3),
            RobustKernel::Cauchy(0.7),
            RobustKernel::Dcs(2.0),
        ] {
            for s in [0.01, 0.5, 1.0, 1.9, 3.0, 10.0, 250.0] {
                let h = 1e-6 * s;
                let numeric = (k.cost(s + h) - k.cost(s - h)) / (2.0 * h);
                assert!((numeric - k.weight(s)).abs() < 1e-6, "{k:?} at {s}");
            }
        }
    }

    #[test]
    fn dcs_is_continuous_and_bounded() {
        let k = RobustKernel::Dcs(1.0);
        assert!((k.cost(1.0 - 1e-12) - k.cost(1.0 + 1e-12)).abs() < 1e-9);
        assert!(k.cost(1e12) < 3.0);
        assert!((k.dcs_scale(3.0) - 0.5).abs() < 1e-15);
    }
}
