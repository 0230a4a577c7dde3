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

/// `Σ ρ(sᵢ)` over a stream of squared residuals, handing back each residual's IRLS weight.
///
/// Why not `Σ loss.rho(s)`: Cauchy's ρ costs a `ln_1p` per residual, about a third of an LM pass
/// over 1000 correspondences. Here `Σ ln(1 + sᵢ/c²) = ln Π(1 + sᵢ/c²)`: the factors (each ≥ 1)
/// are multiplied and the product is folded into the sum with one `ln` whenever it passes 1e150,
/// so a pass over 1000 inliers takes a handful of logarithms. A factor above 1e100 (a residual of
/// more than 1e50 px: a point grazing the image plane) is added as its own logarithm, so the
/// product never overflows. The weight `1 / (1 + s/c²)` reuses the same factor.
#[derive(Debug, Clone, Copy)]
pub struct LossAccumulator {
    loss: RobustLoss,
    sum: f64,
    /// Cauchy only: the pending product of `1 + sᵢ/c²`.
    product: f64,
    inv_c2: f64,
}

impl LossAccumulator {
    pub fn new(loss: RobustLoss) -> LossAccumulator {
        let inv_c2 = match loss {
            RobustLoss::Cauchy(c) => 1.0 / (c * c),
            _ => 0.0,
        };
        LossAccumulator { loss, sum: 0.0, product: 1.0, inv_c2 }
    }

    /// Adds `ρ(s)` and returns `ρ'(s)`.
    #[inline(always)]
    pub fn add(&mut self, s: f64) -> f64 {
        if let RobustLoss::Cauchy(_) = self.loss {
            let factor = 1.0 + s * self.inv_c2;
            if factor > 1e100 {
                self.sum += factor.ln();
            } else {
                self.product *= factor;
                if self.product > 1e150 {
                    self.sum += self.product.ln();
                    self.product = 1.0;
                }
            }
            1.0 / factor
        } else {
            self.sum += self.loss.rho(s);
            self.loss.weight(s)
        }
    }

    /// `Σ ρ(sᵢ)` so far.
    pub fn total(&self) -> f64 {
        match self.loss {
            RobustLoss::Cauchy(c) => c * c * (self.sum + self.product.ln()),
            _ => self.sum,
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

    /// The batched logarithms give `Σ ρ(sᵢ)` and `ρ'(sᵢ)` of every loss, also across the
    /// product's fold points and for residuals large enough to take the separate-logarithm path.
    #[test]
    fn accumulator_matches_the_sum_of_rho() {
        let mut rng = lifemap_geometry::rng::SplitMix64::new(3);
        for loss in [
            RobustLoss::Trivial,
            RobustLoss::Cauchy(2.0),
            RobustLoss::Huber(1.5),
            RobustLoss::Truncated(4.0),
        ] {
            let mut acc = LossAccumulator::new(loss);
            let mut expected = 0.0;
            for k in 0..5000 {
                let s = match k % 500 {
                    0 => 1e120,
                    1 => 1e12,
                    2 => 0.0,
                    _ => rng.range(0.0, 40.0),
                };
                expected += loss.rho(s);
                let w = acc.add(s);
                assert!((w - loss.weight(s)).abs() <= 1e-15 * (1.0 + w.abs()), "{loss:?} {s}");
            }
            let got = acc.total();
            assert!((got - expected).abs() <= 1e-10 * expected, "{loss:?}: {got} vs {expected}");
        }
    }
}
