//! Absolute trajectory error: RMSE of keyframe positions after the best rigid alignment
//! (Horn / Kabsch, rotation + translation, no scale) of the estimate onto the ground truth.
//!
//! Why aligned and not "in the map frame": the map frame is session 0's drifting odometry
//! frame, not the world, so only the map's *shape* can be scored; one rigid transform over all
//! keyframes of all scored sessions still punishes sessions that are misplaced relative to
//! each other.

use nalgebra::{Matrix3, Point3, Vector3};

/// The rigid transform `(R, t)` minimising `Σ |R·e_i + t − g_i|²`, or `None` with < 3 points.
pub fn rigid_alignment(
    estimate: &[Point3<f64>],
    truth: &[Point3<f64>],
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    if estimate.len() != truth.len() || estimate.len() < 3 {
        return None;
    }
    let n = estimate.len() as f64;
    let ce = estimate.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let cg = truth.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (e, g) in estimate.iter().zip(truth) {
        h += (e.coords - ce) * (g.coords - cg).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (v_t.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = v_t.transpose() * d * u.transpose();
    Some((r, cg - r * ce))
}

/// Per-point errors after [`rigid_alignment`] (`None` with < 3 points).
pub fn aligned_errors(estimate: &[Point3<f64>], truth: &[Point3<f64>]) -> Option<Vec<f64>> {
    let (r, t) = rigid_alignment(estimate, truth)?;
    Some(estimate.iter().zip(truth).map(|(e, g)| (r * e.coords + t - g.coords).norm()).collect())
}

/// ATE RMSE (metres).
pub fn ate_rmse(estimate: &[Point3<f64>], truth: &[Point3<f64>]) -> Option<f64> {
    let e = aligned_errors(estimate, truth)?;
    Some((e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::se3;
    use nalgebra::Vector6;

    #[test]
    fn rigidly_moved_copy_has_zero_ate_and_noise_gives_its_rms() {
        let truth: Vec<Point3<f64>> = (0..20)
            .map(|i| Point3::new(i as f64 * 0.7, (i as f64 * 0.3).sin() * 4.0, 0.1 * i as f64))
            .collect();
        let t = se3::exp(&Vector6::new(3.0, -2.0, 0.5, 0.1, -0.2, 1.3));
        let moved: Vec<Point3<f64>> = truth.iter().map(|p| t * p).collect();
        assert!(ate_rmse(&moved, &truth).is_some_and(|e| e < 1e-9));
        // A rigid copy with one point displaced by 1 m: error bounded by the displacement.
        let mut bent = moved.clone();
        bent[7] += Vector3::new(0.0, 0.0, 1.0);
        let e = ate_rmse(&bent, &truth).unwrap_or(f64::NAN);
        assert!(e > 0.1 && e < 1.0 / (20f64).sqrt() + 1e-9, "{e}");
        assert!(ate_rmse(&moved[..2], &truth[..2]).is_none());
    }
}
