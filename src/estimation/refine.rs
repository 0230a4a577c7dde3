//! Levenberg–Marquardt refinement of `T_camera←world` on the reprojection error, and the pose
//! covariance.
//!
//! Parametrisation: left perturbation of the camera-from-world pose, `T ← Exp(ε)·T`
//! ([`se3::exp`]), so the Jacobian of the camera-frame point is `[I | −[X_c]×]` — cheap and
//! singularity-free. Residuals are in undistorted pixels (see [`super::absolute_pose`]).
//! A robust loss is applied by IRLS: each iteration weighs residual `i` by `ρ'(|rᵢ|²)`.
//!
//! Covariance: at the solution, `Σ_ε = σ̂² (JᵀJ)⁻¹` over the inliers, with the pixel noise
//! `σ̂² = Σ|rᵢ|² / (2m − 6)`. The API's pose is `T_world←camera = T⁻¹` perturbed on the left,
//! `T_wc,true = Exp(δ)·T_wc`. From `(Exp(ε)T)⁻¹ = T_wc·Exp(−ε) = Exp(−Ad(T_wc) ε)·T_wc` we get
//! `δ = −Ad(T_wc) ε` and `Σ_δ = Ad Σ_ε Adᵀ`, `Ad = [[R, [t]×R], [0, R]]` for `(ρ, φ)` order.

use nalgebra::{Matrix6, Vector6};

use super::absolute_pose::AbsolutePoseEstimator;
use super::loss::RobustLoss;
use crate::geometry::{Pose, se3};

/// Options of [`refine_pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    pub loss: RobustLoss,
    pub max_iterations: usize,
    /// Stop when the step's norm falls below this.
    pub step_tolerance: f64,
    /// Stop when the relative cost decrease falls below this.
    pub cost_tolerance: f64,
    /// Initial LM damping (relative to the diagonal of JᵀWJ).
    pub initial_lambda: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            loss: RobustLoss::Cauchy(2.0),
            max_iterations: 25,
            step_tolerance: 1e-10,
            cost_tolerance: 1e-12,
            initial_lambda: 1e-3,
        }
    }
}

/// Outcome of a refinement. `pose` is `T_camera←world`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineReport {
    pub pose: Pose,
    /// Robust cost `Σ ρ(|rᵢ|²)` before and after.
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
}

/// Robust cost of `pose` over `indices` (points behind the camera cost the loss of a huge residual).
fn cost(est: &AbsolutePoseEstimator, indices: &[usize], pose: &Pose, loss: &RobustLoss) -> f64 {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let t = pose.translation.vector;
    indices
        .iter()
        .map(|&i| match est.residual(&rot, &t, i) {
            Some((dx, dy, _)) => loss.rho(dx * dx + dy * dy),
            None => loss.rho(1e12),
        })
        .sum()
}

/// Accumulates `JᵀWJ` (upper triangle only) and `JᵀWr` for 2×6 Jacobians given as their two rows.
/// This is the LM inner loop: the explicit symmetric rank-2 update costs 42 multiply-adds per
/// residual, against a full generic `6×2 · 2×6` product (72 plus an out-of-line call) before.
#[derive(Default)]
struct NormalAccumulator {
    /// Row-major upper triangle of `H`: `(0,0), (0,1), …, (0,5), (1,1), …, (5,5)`.
    h: [f64; 21],
    g: [f64; 6],
}

impl NormalAccumulator {
    #[inline(always)]
    fn add(&mut self, j0: &[f64; 6], j1: &[f64; 6], w: f64, r0: f64, r1: f64) {
        let mut k = 0;
        for a in 0..6 {
            let (wa0, wa1) = (w * j0[a], w * j1[a]);
            for b in a..6 {
                self.h[k] += wa0 * j0[b] + wa1 * j1[b];
                k += 1;
            }
            self.g[a] += wa0 * r0 + wa1 * r1;
        }
    }

    fn finish(&self) -> (Matrix6<f64>, Vector6<f64>) {
        let mut h = Matrix6::zeros();
        let mut k = 0;
        for a in 0..6 {
            for b in a..6 {
                h[(a, b)] = self.h[k];
                h[(b, a)] = self.h[k];
                k += 1;
            }
        }
        (h, Vector6::from_column_slice(&self.g))
    }
}

/// Per-residual Jacobian w.r.t. the left perturbation `ε = (ρ, φ)` of `T_camera←world`, as its two
/// rows (plain arrays for [`NormalAccumulator`]).
#[inline(always)]
fn jacobian_rows(fx: f64, fy: f64, pc: &nalgebra::Vector3<f64>) -> ([f64; 6], [f64; 6]) {
    let iz = 1.0 / pc.z;
    let (x, y) = (pc.x * iz, pc.y * iz);
    // d(proj)/dXc = [[fx/z, 0, −fx x/z], [0, fy/z, −fy y/z]]; dXc/dε = [I | −[Xc]×].
    let (a, b) = (fx * iz, fy * iz);
    (
        [a, 0.0, -a * x, -fx * x * y, fx * (1.0 + x * x), -fx * y],
        [0.0, b, -b * y, -fy * (1.0 + y * y), fy * x * y, fy * x],
    )
}

/// Normal equations `(JᵀWJ, JᵀWr)` at `pose`.
fn normal_equations(
    est: &AbsolutePoseEstimator,
    indices: &[usize],
    pose: &Pose,
    loss: &RobustLoss,
) -> (Matrix6<f64>, Vector6<f64>) {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let t = pose.translation.vector;
    let mut acc = NormalAccumulator::default();
    for &i in indices {
        let Some((dx, dy, pc)) = est.residual(&rot, &t, i) else {
            continue;
        };
        let w = loss.weight(dx * dx + dy * dy);
        if w == 0.0 {
            continue;
        }
        let (j0, j1) = jacobian_rows(est.fx, est.fy, &pc);
        acc.add(&j0, &j1, w, dx, dy);
    }
    acc.finish()
}

/// Levenberg–Marquardt on `Σ ρ(|rᵢ|²)` over `indices`, starting from `initial` (`T_camera←world`).
/// Never returns a pose with a higher cost than `initial`.
pub fn refine_pose(
    est: &AbsolutePoseEstimator,
    indices: &[usize],
    initial: &Pose,
    options: &RefineOptions,
) -> RefineReport {
    let loss = options.loss;
    let mut pose = *initial;
    let initial_cost = cost(est, indices, &pose, &loss);
    let mut current = initial_cost;
    let mut lambda = options.initial_lambda;
    let mut iterations = 0;
    let (mut h, mut g) = normal_equations(est, indices, &pose, &loss);
    while iterations < options.max_iterations {
        iterations += 1;
        let mut damped = h;
        for k in 0..6 {
            damped[(k, k)] += lambda * h[(k, k)].max(1e-9);
        }
        let Some(step) = damped.cholesky().map(|c| c.solve(&(-g))) else {
            lambda *= 10.0;
            continue;
        };
        if !step.iter().all(|v| v.is_finite()) {
            break;
        }
        let candidate = se3::exp(&step) * pose;
        let c = cost(est, indices, &candidate, &loss);
        if c < current {
            let decrease = (current - c) / current.max(1e-300);
            pose = candidate;
            current = c;
            lambda = (lambda * 0.1).max(1e-12);
            if step.norm() < options.step_tolerance || decrease < options.cost_tolerance {
                break;
            }
            (h, g) = normal_equations(est, indices, &pose, &loss);
        } else {
            lambda *= 10.0;
            if lambda > 1e12 || step.norm() < options.step_tolerance {
                break;
            }
        }
    }
    RefineReport { pose, initial_cost, final_cost: current, iterations }
}

/// Covariance of `T_world←camera` (left perturbation, `(x, y, z, rx, ry, rz)`) at the solution
/// `t_camera_world` from the Gauss–Newton Hessian over `inliers`, scaled by the estimated pixel
/// variance; also returns that pixel σ. `None` with fewer than 4 usable inliers or a singular
/// Hessian (e.g. all points collinear with the camera centre).
pub fn pose_covariance(
    est: &AbsolutePoseEstimator,
    inliers: &[usize],
    t_camera_world: &Pose,
) -> Option<(Matrix6<f64>, f64)> {
    let rot = t_camera_world.rotation.to_rotation_matrix().into_inner();
    let t = t_camera_world.translation.vector;
    let mut acc = NormalAccumulator::default();
    let (mut ss, mut m) = (0.0, 0usize);
    for &i in inliers {
        let Some((dx, dy, pc)) = est.residual(&rot, &t, i) else {
            continue;
        };
        let (j0, j1) = jacobian_rows(est.fx, est.fy, &pc);
        acc.add(&j0, &j1, 1.0, dx, dy);
        ss += dx * dx + dy * dy;
        m += 1;
    }
    if m < 4 {
        return None;
    }
    let (h, _) = acc.finish();
    let sigma2 = ss / (2 * m - 6) as f64;
    let cov_eps = h.try_inverse()? * sigma2;
    // Adjoint of T_wc = T⁻¹.
    let t_wc = t_camera_world.inverse();
    let r = t_wc.rotation.to_rotation_matrix().into_inner();
    let tx = se3::hat(&t_wc.translation.vector);
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(0, 3).copy_from(&(tx * r));
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    let cov = ad * cov_eps * ad.transpose();
    let cov = 0.5 * (cov + cov.transpose());
    cov.iter().all(|v| v.is_finite()).then_some((cov, sigma2.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2x6, Vector2, Vector3};

    #[test]
    fn jacobian_rows_match_finite_differences() {
        let (fx, fy) = (500.0, 510.0);
        let pc = Vector3::new(0.7, -0.4, 3.0);
        let proj = |p: &Vector3<f64>| Vector2::new(fx * p.x / p.z, fy * p.y / p.z);
        let (j0, j1) = jacobian_rows(fx, fy, &pc);
        let h = 1e-6;
        for k in 0..6 {
            let mut e = Vector6::zeros();
            e[k] = h;
            let p = se3::exp(&e) * nalgebra::Point3::from(pc);
            let m = se3::exp(&-e) * nalgebra::Point3::from(pc);
            let d = (proj(&p.coords) - proj(&m.coords)) / (2.0 * h);
            assert!((d.x - j0[k]).abs() < 1e-4 * (1.0 + j0[k].abs()), "row 0, column {k}");
            assert!((d.y - j1[k]).abs() < 1e-4 * (1.0 + j1[k].abs()), "row 1, column {k}");
        }
    }

    #[test]
    fn accumulator_matches_dense_products() {
        let mut acc = NormalAccumulator::default();
        let (mut h, mut g) = (Matrix6::zeros(), Vector6::zeros());
        for (k, w) in [(1.0, 0.3), (2.0, 1.0), (-0.5, 0.7)] {
            let j0 = [k, 0.5, -1.0, 2.0 * k, 0.1, -0.3];
            let j1 = [0.2, -k, 0.4, 1.5, k * k, 0.6];
            let (r0, r1) = (0.7 * k, -1.3);
            acc.add(&j0, &j1, w, r0, r1);
            let j = Matrix2x6::from_row_slice(&[j0, j1].concat());
            h += w * j.transpose() * j;
            g += w * j.transpose() * Vector2::new(r0, r1);
        }
        let (ha, ga) = acc.finish();
        assert!((ha - h).norm() < 1e-12 && (ga - g).norm() < 1e-12, "{ha} vs {h}");
    }
}
