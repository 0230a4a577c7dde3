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
use super::loss::{LossAccumulator, RobustLoss};
use lifemap_geometry::geometry::{Pose, se3};

/// Options of [`refine_pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    pub loss: RobustLoss,
    pub max_iterations: usize,
    /// Stop when the step's norm falls below this.
    pub step_tolerance: f64,
    /// Stop when the relative cost decrease falls below this. Default 1e-8: with cost
    /// `C ≈ 2nσ²`, a step that lowers it by `δC` leaves the pose about `√(4nδ)` of its own
    /// standard deviation from the optimum — 0.6 % at n = 1000 — so further steps move it by
    /// nothing the covariance could resolve (1e-12 ran 3–4 more iterations, identical errors
    /// to four digits on the ANCHORS problems).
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
            cost_tolerance: 1e-8,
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

/// Points per block of [`NormalAccumulator`]: 14 arrays × 64 × 8 B = 7 KB, well inside L1.
const BLOCK: usize = 64;

/// Accumulates `JᵀWJ` (upper triangle only) and `JᵀWr` for 2×6 Jacobians given as their two rows.
///
/// This is the LM inner loop. Why blocks: the scalar rank-2 update per residual (42 multiply-adds
/// into 27 running sums) spills most of its accumulators to the stack. Instead, a block of
/// residuals is stored column-wise, scaled by `√w` (structure of arrays), and each of the 21 + 6
/// entries is one dot product over the block with four independent partial sums, which the
/// compiler turns into packed SIMD.
struct NormalAccumulator {
    /// Row-major upper triangle of `H`: `(0,0), (0,1), …, (0,5), (1,1), …, (5,5)`.
    h: [f64; 21],
    g: [f64; 6],
    /// Pending block: `√w·J[0][c]` in `rows[c]`, `√w·J[1][c]` in `rows[6 + c]`, `√w·r` in
    /// `res[0..2]`. Entries at `len..` are zero, so blocks are always processed whole.
    rows: [[f64; BLOCK]; 12],
    res: [[f64; BLOCK]; 2],
    len: usize,
}

impl Default for NormalAccumulator {
    fn default() -> Self {
        NormalAccumulator {
            h: [0.0; 21],
            g: [0.0; 6],
            rows: [[0.0; BLOCK]; 12],
            res: [[0.0; BLOCK]; 2],
            len: 0,
        }
    }
}

/// `Σₖ x₀[k]·y₀[k] + x₁[k]·y₁[k]` over a block with four partial sums (vectorisable: the
/// compiler may not reorder a single running sum).
#[inline(always)]
fn dot2(x0: &[f64; BLOCK], y0: &[f64; BLOCK], x1: &[f64; BLOCK], y1: &[f64; BLOCK]) -> f64 {
    let mut acc = [0.0f64; 4];
    for k in (0..BLOCK).step_by(4) {
        for l in 0..4 {
            acc[l] += x0[k + l] * y0[k + l] + x1[k + l] * y1[k + l];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

impl NormalAccumulator {
    #[inline(always)]
    fn add(&mut self, j0: &[f64; 6], j1: &[f64; 6], w: f64, r0: f64, r1: f64) {
        let sw = w.sqrt();
        let k = self.len;
        for c in 0..6 {
            self.rows[c][k] = sw * j0[c];
            self.rows[6 + c][k] = sw * j1[c];
        }
        self.res[0][k] = sw * r0;
        self.res[1][k] = sw * r1;
        self.len += 1;
        if self.len == BLOCK {
            self.flush();
        }
    }

    /// Folds the pending block into `h` and `g` and clears it.
    fn flush(&mut self) {
        if self.len == 0 {
            return;
        }
        let mut k = 0;
        for a in 0..6 {
            for b in a..6 {
                self.h[k] +=
                    dot2(&self.rows[a], &self.rows[b], &self.rows[6 + a], &self.rows[6 + b]);
                k += 1;
            }
            self.g[a] += dot2(&self.rows[a], &self.res[0], &self.rows[6 + a], &self.res[1]);
        }
        for row in self.rows.iter_mut().chain(self.res.iter_mut()) {
            row[..self.len].fill(0.0);
        }
        self.len = 0;
    }

    fn finish(mut self) -> (Matrix6<f64>, Vector6<f64>) {
        self.flush();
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

/// Robust cost `Σ ρ(|rᵢ|²)` with the normal equations `(JᵀWJ, JᵀWr)` at `pose`, in **one pass**
/// over the residuals: LM needs the cost of every candidate and, when the candidate is accepted,
/// its normal equations — computing both together halves the passes (rejected steps are rare, so
/// their wasted Jacobians cost less than a second pass on every accepted one). Points behind the
/// camera cost the loss of a huge residual and contribute no Jacobian.
fn linearize(
    est: &AbsolutePoseEstimator,
    indices: &[usize],
    pose: &Pose,
    loss: &RobustLoss,
) -> (f64, Matrix6<f64>, Vector6<f64>) {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let t = pose.translation.vector;
    let mut acc = NormalAccumulator::default();
    let mut cost = LossAccumulator::new(*loss);
    for &i in indices {
        let Some((dx, dy, pc)) = est.residual(&rot, &t, i) else {
            cost.add(1e12);
            continue;
        };
        let w = cost.add(dx * dx + dy * dy);
        if w == 0.0 {
            continue;
        }
        let (j0, j1) = jacobian_rows(est.fx, est.fy, &pc);
        acc.add(&j0, &j1, w, dx, dy);
    }
    let (h, g) = acc.finish();
    (cost.total(), h, g)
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
    let (initial_cost, mut h, mut g) = linearize(est, indices, &pose, &loss);
    let mut current = initial_cost;
    let mut lambda = options.initial_lambda;
    let mut iterations = 0;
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
        let (c, hc, gc) = linearize(est, indices, &candidate, &loss);
        if c < current {
            let decrease = (current - c) / current.max(1e-300);
            pose = candidate;
            current = c;
            (h, g) = (hc, gc);
            lambda = (lambda * 0.1).max(1e-12);
            if step.norm() < options.step_tolerance || decrease < options.cost_tolerance {
                break;
            }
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
        // 150 residuals: two full blocks and a partial one.
        for i in 0..150 {
            let (k, w) = (-1.0 + 0.02 * i as f64, [0.3, 1.0, 0.7][i % 3]);
            let j0 = [k, 0.5, -1.0, 2.0 * k, 0.1, -0.3];
            let j1 = [0.2, -k, 0.4, 1.5, k * k, 0.6];
            let (r0, r1) = (0.7 * k, -1.3);
            acc.add(&j0, &j1, w, r0, r1);
            let j = Matrix2x6::from_row_slice(&[j0, j1].concat());
            h += w * j.transpose() * j;
            g += w * j.transpose() * Vector2::new(r0, r1);
        }
        let (ha, ga) = acc.finish();
        assert!(
            (ha - h).norm() < 1e-10 * h.norm() && (ga - g).norm() < 1e-10 * g.norm(),
            "{ha} vs {h}"
        );
    }
}
