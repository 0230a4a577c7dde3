//! Robust losses ρ(s) of a squared residual `s = |r|²` (pixels²), for IRLS inside LM.

/// A robust loss with scale `c` (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobustLoss {
    /// ρ(s) = s.
    Trivial,
    /// ρ(s) = c² ln(1 + s/c²): redescending-ish, tolerates gross outliers that slipped through.
    Cauchy(f64),
    /// ρ(s) = s for s ≤ c², 2c√s − c² beyond: convex, linear tails.
    Huber(f64),
    /// ρ(s) = min(s, c²): MSAC's loss; residuals beyond c have no influence (used in LO).
    Truncated(f64),
}

impl RobustLoss {
    /// ρ(s).
    #[inline]
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            RobustLoss::Trivial => s,
            RobustLoss::Cauchy(c) => c * c * (s / (c * c)).ln_1p(),
            RobustLoss::Huber(c) => {
                if s <= c * c {
                    s
                } else {
                    2.0 * c * s.sqrt() - c * c
                }
            }
            RobustLoss::Truncated(c) => s.min(c * c),
        }
    }

    /// ρ'(s): the IRLS weight of a residual.
    #[inline]
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            RobustLoss::Trivial => 1.0,
            RobustLoss::Cauchy(c) => 1.0 / (1.0 + s / (c * c)),
            RobustLoss::Huber(c) => {
                if s <= c * c {
                    1.0
                } else {
                    c / s.sqrt()
                }
            }
            RobustLoss::Truncated(c) => {
                if s < c * c {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_derivatives() {
        for loss in [RobustLoss::Trivial, RobustLoss::Cauchy(2.0), RobustLoss::Huber(1.5)] {
            for &s in &[0.1, 1.0, 4.0, 30.0] {
                let h = 1e-6;
                let numeric = (loss.rho(s + h) - loss.rho(s - h)) / (2.0 * h);
                assert!((numeric - loss.weight(s)).abs() < 1e-6, "{loss:?} at {s}");
            }
        }
        assert_eq!(RobustLoss::Truncated(2.0).rho(9.0), 4.0);
    }
}
