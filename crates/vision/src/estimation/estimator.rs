//! The minimal-problem interface that the robust loop is generic over.

/// A robust-estimation problem over `num_data()` observations (correspondences).
///
/// Implementors own their data (pre-processed once: bearings, normalised coordinates), so the
/// loop only passes indices around. Residuals are squared and in the problem's natural unit
/// (pixels for PnP), the same unit as the loop's threshold.
pub trait Estimator {
    /// What is estimated (a pose, a similarity, ...).
    type Model: Clone;
    /// Number of observations a minimal solve consumes.
    const SAMPLE_SIZE: usize;

    /// Number of observations.
    fn num_data(&self) -> usize;

    /// All models consistent with the minimal `sample` (`SAMPLE_SIZE` distinct indices), appended
    /// to `out` (cleared by the caller). Degenerate samples append nothing — never NaN models.
    fn solve_minimal(&self, sample: &[usize], out: &mut Vec<Self::Model>);

    /// Squared residual of observation `i` under `model`; `f64::INFINITY` if undefined
    /// (e.g. a point behind the camera).
    fn residual_sq(&self, model: &Self::Model, i: usize) -> f64;

    /// MSAC score `Σ min(r², τ²)` (lower is better), abandoning as soon as it exceeds `give_up`
    /// (then any value `> give_up` may be returned). Override to hoist per-model work (e.g. a
    /// quaternion → matrix conversion) out of the per-observation loop.
    fn msac_score(&self, model: &Self::Model, threshold_sq: f64, give_up: f64) -> f64 {
        let mut score = 0.0;
        for i in 0..self.num_data() {
            score += self.residual_sq(model, i).min(threshold_sq);
            if score > give_up {
                return score;
            }
        }
        score
    }

    /// Indices with `r² < τ²` under `model`, written to `out` (cleared first). Override for the
    /// same reason as [`Estimator::msac_score`].
    fn collect_inliers(&self, model: &Self::Model, threshold_sq: f64, out: &mut Vec<usize>) {
        out.clear();
        out.extend((0..self.num_data()).filter(|&i| self.residual_sq(model, i) < threshold_sq));
    }

    /// Local optimisation (LO-RANSAC, Chum et al. 2003): starting from the new best `model`
    /// (MSAC score `score`), a nearby model with a lower MSAC score, and that score. The
    /// estimator decides how (and whether to use the model's inliers); `None` when it has no
    /// local optimisation or found nothing better, and the loop keeps `model`.
    fn local_optimization(
        &self,
        _model: &Self::Model,
        _score: f64,
        _threshold_sq: f64,
    ) -> Option<(Self::Model, f64)> {
        None
    }
}
