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

use nalgebra::{Matrix2x6, Matrix6, Vector6};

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

/// Per-residual Jacobian w.r.t. the left perturbation `ε = (ρ, φ)` of `T_camera←world`.
#[inline]
fn jacobian(fx: f64, fy: f64, pc: &nalgebra::Vector3<f64>) -> Matrix2x6<f64> {
    let iz = 1.0 / pc.z;
    let (x, y) = (pc.x * iz, pc.y * iz);
    // d(proj)/dXc = [[fx/z, 0, −fx x/z], [0, fy/z, −fy y/z]]; dXc/dε = [I | −[Xc]×].
    let (a, b) = (fx * iz, fy * iz);
    Matrix2x6::new(
        a,
        0.0,
        -a * x,
        -fx * x * y,
        fx * (1.0 + x * x),
        -fx * y,
        0.0,
        b,
        -b * y,
        -fy * (1.0 + y * y),
        fy * x * y,
        fy * x,
    )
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

/// Normal equations `(JᵀWJ, JᵀWr)` at `pose`.
fn normal_equations(
    est: &AbsolutePoseEstimator,
    indices: &[usize],
    pose: &Pose,
    loss: &RobustLoss,
) -> (Matrix6<f64>, Vector6<f64>) {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let t = pose.translation.vector;
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    for &i in indices {
        let Some((dx, dy, pc)) = est.residual(&rot, &t, i) else {
            continue;
        };
        let w = loss.weight(dx * dx + dy * dy);
        if w == 0.0 {
            continue;
        }
        let j = jacobian(est.fx, est.fy, &pc);
        let r = nalgebra::Vector2::new(dx, dy);
        h += w * j.transpose() * j;
        g += w * j.transpose() * r;
    }
    (h, g)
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
    let mut h = Matrix6::zeros();
    let (mut ss, mut m) = (0.0, 0usize);
    for &i in inliers {
        let Some((dx, dy, pc)) = est.residual(&rot, &t, i) else {
            continue;
        };
        let j = jacobian(est.fx, est.fy, &pc);
        h += j.transpose() * j;
        ss += dx * dx + dy * dy;
        m += 1;
    }
    if m < 4 {
        return None;
    }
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
