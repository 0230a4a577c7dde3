//! The generic robust loop: LO-RANSAC with MSAC scoring and an adaptive budget.
//!
//! * **Sampling**: uniform minimal samples from a seeded [`SplitMix64`], so a run is reproducible.
//! * **Scoring (MSAC, Torr & Zisserman 2000)**: `Σ min(r², τ²)`. Unlike inlier counting it prefers,
//!   among hypotheses with the same support, the one that fits its inliers better.
//! * **Local optimisation (LO-RANSAC, Chum et al. 2003)**: whenever a hypothesis becomes the best
//!   so far, the estimator refines it ([`Estimator::local_optimization`]; PnP minimises the MSAC
//!   score itself by LM) and the refined model replaces it if it scores better. Minimal models
//!   are noisy; LO recovers most of the gap to the all-inlier fit, which both raises the inlier
//!   count (so the budget shrinks sooner) and makes the answer accurate.
//! * **Budget**: `k = ⌈log(1−P) / log(1−wˢ)⌉` recomputed from the best inlier ratio `w` so far,
//!   clamped to `[min_iterations, max_iterations]` (at least one iteration runs).

use super::estimator::Estimator;
use lifemap_geometry::rng::SplitMix64;

/// Options of the robust loop.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacOptions {
    /// Residual threshold τ in the estimator's unit (pixels for PnP); inlier iff `r² < τ²`.
    pub threshold: f64,
    /// Probability `P` of drawing at least one all-inlier sample.
    pub confidence: f64,
    /// Lower bound on iterations. 0 by default: the budget is computed from the inlier ratio of
    /// an actual (locally optimised) model, which can only under-estimate the true ratio (an
    /// outlier lands within τ of a wrong pose with probability ~πτ²/area), so the budget already
    /// achieves confidence P without a floor. Callers that want more samples for other reasons
    /// (the relocalizer, which compares places) set their own.
    pub min_iterations: usize,
    /// Hard cap on iterations.
    pub max_iterations: usize,
    /// Run local optimisation on every new best hypothesis.
    pub local_optimization: bool,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            threshold: 4.0,
            confidence: 0.99,
            min_iterations: 0,
            max_iterations: 10_000,
            local_optimization: true,
            seed: 0x5EED_1234_ABCD_0001,
        }
    }
}

/// Result of a run.
#[derive(Debug, Clone)]
pub struct RansacOutcome<M> {
    pub model: M,
    /// `inliers[i]` iff observation `i` has `r² < τ²` under `model`.
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    /// MSAC score of `model`.
    pub score: f64,
    /// Hypothesis-generating iterations actually run.
    pub iterations: usize,
    /// The final (clamped) budget that stopped the loop.
    pub budget: usize,
}

/// Number of iterations `⌈log(1−P) / log(1−wˢ)⌉` needed to draw an all-inlier sample of size `s`
/// with probability `P` when a fraction `w` of the data are inliers. Unclamped; `usize::MAX` when
/// `w` is so small that no finite budget suffices, 1 when `w ≥ 1`.
pub fn ransac_budget(inlier_ratio: f64, sample_size: usize, confidence: f64) -> usize {
    let ws = inlier_ratio.clamp(0.0, 1.0).powi(sample_size as i32);
    if ws >= 1.0 {
        return 1;
    }
    // ln_1p keeps precision when wˢ is tiny (1 − wˢ rounds to 1 otherwise).
    let denom = (-ws).ln_1p();
    if denom == 0.0 {
        return usize::MAX;
    }
    let k = ((1.0 - confidence).ln() / denom).ceil();
    if k.is_finite() && k < usize::MAX as f64 { (k as usize).max(1) } else { usize::MAX }
}

/// The LO-RANSAC loop; generic over any [`Estimator`].
#[derive(Debug, Clone, Default)]
pub struct Ransac {
    pub options: RansacOptions,
}

impl Ransac {
    pub fn new(options: RansacOptions) -> Ransac {
        Ransac { options }
    }

    /// Run the loop. `None` when there are fewer observations than a minimal sample or no sample
    /// ever produced a model.
    pub fn run<E: Estimator>(&self, est: &E) -> Option<RansacOutcome<E::Model>> {
        let o = &self.options;
        let n = est.num_data();
        let s = E::SAMPLE_SIZE;
        if n < s || s == 0 {
            return None;
        }
        let tau2 = o.threshold * o.threshold;
        let mut rng = SplitMix64::new(o.seed);
        let mut sample = Vec::with_capacity(s);
        let mut models = Vec::with_capacity(4);
        let mut inlier_idx = Vec::with_capacity(n);

        let mut best: Option<(E::Model, f64)> = None;
        let mut best_inliers = 0usize;
        let mut budget = o.max_iterations.max(o.min_iterations);
        let mut iterations = 0usize;

        while iterations < budget {
            iterations += 1;
            rng.sample_distinct(n, s, &mut sample);
            models.clear();
            est.solve_minimal(&sample, &mut models);
            for m in models.drain(..) {
                let give_up = best.as_ref().map_or(f64::INFINITY, |b| b.1);
                let score = est.msac_score(&m, tau2, give_up);
                if score >= give_up {
                    continue;
                }
                let (mut model, mut score) = (m, score);
                if o.local_optimization
                    && let Some((refined, refined_score)) =
                        est.local_optimization(&model, score, tau2)
                    && refined_score < score
                {
                    model = refined;
                    score = refined_score;
                }
                est.collect_inliers(&model, tau2, &mut inlier_idx);
                best_inliers = inlier_idx.len();
                best = Some((model, score));
                let k = ransac_budget(best_inliers as f64 / n as f64, s, o.confidence);
                budget = k.clamp(o.min_iterations, o.max_iterations.max(o.min_iterations));
            }
        }

        let (model, score) = best?;
        est.collect_inliers(&model, tau2, &mut inlier_idx);
        let mut inliers = vec![false; n];
        for &i in &inlier_idx {
            inliers[i] = true;
        }
        let num_inliers = inlier_idx.len();
        debug_assert_eq!(num_inliers, best_inliers);
        Some(RansacOutcome { model, inliers, num_inliers, score, iterations, budget })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budget_known_answers() {
        for &(w, s, k) in &[
            (0.6, 2, 11),
            (0.6, 4, 34),
            (0.5, 2, 17),
            (0.8, 2, 5),
            (0.5, 3, 35),
            (0.4, 2, 27),
            (0.4, 3, 70),
        ] {
            assert_eq!(ransac_budget(w, s, 0.99), k, "w={w} s={s}");
        }
        assert_eq!(ransac_budget(1.0, 3, 0.99), 1);
        assert_eq!(ransac_budget(0.0, 3, 0.99), usize::MAX);
    }

    /// 2-D line fitting through two points: a second `Estimator` to show the loop is generic.
    struct Line {
        pts: Vec<(f64, f64)>,
    }

    impl Estimator for Line {
        type Model = (f64, f64, f64); // a x + b y + c = 0, (a, b) unit
        const SAMPLE_SIZE: usize = 2;
        fn num_data(&self) -> usize {
            self.pts.len()
        }
        fn solve_minimal(&self, s: &[usize], out: &mut Vec<Self::Model>) {
            let (p, q) = (self.pts[s[0]], self.pts[s[1]]);
            let (dx, dy) = (q.0 - p.0, q.1 - p.1);
            let len = dx.hypot(dy);
            if len > 1e-12 {
                let (a, b) = (-dy / len, dx / len);
                out.push((a, b, -(a * p.0 + b * p.1)));
            }
        }
        fn residual_sq(&self, m: &Self::Model, i: usize) -> f64 {
            let (x, y) = self.pts[i];
            (m.0 * x + m.1 * y + m.2).powi(2)
        }
    }

    #[test]
    fn line_with_outliers_is_found_and_budget_is_adaptive() {
        let mut rng = SplitMix64::new(3);
        let mut pts = Vec::new();
        for i in 0..200 {
            if i % 2 == 0 {
                let x = rng.range(-10.0, 10.0);
                pts.push((x, 0.5 * x + 1.0 + 0.01 * rng.normal()));
            } else {
                pts.push((rng.range(-10.0, 10.0), rng.range(-10.0, 10.0)));
            }
        }
        let opts = RansacOptions { threshold: 0.05, min_iterations: 1, ..RansacOptions::default() };
        let out = Ransac::new(opts).run(&Line { pts }).expect("a line");
        let (a, b, c) = out.model;
        assert!((-a / b - 0.5).abs() < 0.01 && (-c / b - 1.0).abs() < 0.02, "{:?}", out.model);
        assert!((100..=106).contains(&out.num_inliers), "{}", out.num_inliers);
        // w ≈ 0.5, s = 2 → 17-ish iterations; far below the cap.
        assert!(out.budget < 30 && out.iterations < 30, "{} {}", out.iterations, out.budget);
    }

    #[test]
    fn same_seed_same_answer() {
        let mut rng = SplitMix64::new(8);
        let pts: Vec<(f64, f64)> =
            (0..100).map(|_| (rng.range(-5.0, 5.0), rng.range(-5.0, 5.0))).collect();
        let line = Line { pts };
        let (a, b) = (Ransac::default().run(&line).unwrap(), Ransac::default().run(&line).unwrap());
        assert_eq!(a.model, b.model);
        assert_eq!(a.inliers, b.inliers);
        assert_eq!(a.iterations, b.iterations);
    }

    #[test]
    fn too_few_points_gives_none() {
        let out = Ransac::default().run(&Line { pts: vec![(0.0, 0.0)] });
        assert!(out.is_none());
    }
}
