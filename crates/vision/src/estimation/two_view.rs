//! 2-D/2-D geometric verification: the fundamental matrix and the homography as
//! [`Estimator`]s, so the generic LO-RANSAC loop ([`super::Ransac`]) verifies image pairs the
//! same way it verifies PnP.
//!
//! Used where intrinsics are unknown (place recognition on foreign image sets): re-ranking BoW
//! candidates by the number of matches a rigid two-view model explains, the check DBoW2's
//! `DLoopDetector` runs after retrieval.
//!
//! * Coordinates: both point sets are Hartley-normalised once (centroid at the origin, mean
//!   distance √2) at construction; minimal and least-squares solves run on normalised
//!   coordinates, models are returned in **pixels** (`x₂ᵀ F x₁ = 0`, `x₂ ~ H x₁`).
//! * Minimal solvers: F by the 7-point algorithm (1 or 3 real solutions of the cubic
//!   `det(α F₁ + (1 − α) F₂) = 0`), H by the 4-point DLT.
//! * Local optimisation: iterated linear least squares on the current inliers (normalised
//!   8-point with rank-2 projection for F, normalised DLT for H), keeping the MSAC-best model
//!   — the classic LO step of Chum et al. 2003.
//! * Residuals (pixels², as the loop's threshold): for F the larger of the two squared
//!   point-to-epipolar-line distances, for H the larger of the two squared transfer errors
//!   (ORB-SLAM's initializer checks each image separately the same way). A natural threshold
//!   is √3.84·σ for F (one degree of freedom) and √5.99·σ for H (two), σ the keypoint noise.

use nalgebra::{Matrix3, Point2, SMatrix, SymmetricEigen, Vector3};

use super::error::EstimationError;
use super::estimator::Estimator;

/// Hartley normalisation `T` (isotropic scale + translation): `T·x` has its centroid at the
/// origin and mean distance √2 from it. Identity for an empty or fully coincident set.
pub fn hartley_normalization(points: &[Point2<f64>]) -> Matrix3<f64> {
    if points.is_empty() {
        return Matrix3::identity();
    }
    let n = points.len() as f64;
    let (cx, cy) = points.iter().fold((0.0, 0.0), |(x, y), p| (x + p.x, y + p.y));
    let (cx, cy) = (cx / n, cy / n);
    let mean = points.iter().map(|p| (p.x - cx).hypot(p.y - cy)).sum::<f64>() / n;
    let s = if mean > 1e-12 { std::f64::consts::SQRT_2 / mean } else { 1.0 };
    Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0)
}

fn apply(t: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    Point2::new(t[(0, 0)] * p.x + t[(0, 2)], t[(1, 1)] * p.y + t[(1, 2)])
}

/// Unit null vector of the 9-column system whose normal matrix is `ata` (eigenvector of the
/// smallest eigenvalue). `None` if not finite.
fn smallest_eigenvector(ata: &SMatrix<f64, 9, 9>) -> Option<SMatrix<f64, 9, 1>> {
    let eig = SymmetricEigen::new(*ata);
    let (k, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(k).into_owned();
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// The two-dimensional null space of a 7 × 9 system (as the two eigenvectors of the smallest
/// eigenvalues of its normal matrix).
fn null_space_2(ata: &SMatrix<f64, 9, 9>) -> Option<(Matrix3<f64>, Matrix3<f64>)> {
    let eig = SymmetricEigen::new(*ata);
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let m = |k: usize| {
        let c = eig.eigenvectors.column(order[k]);
        Matrix3::new(c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8])
    };
    let (a, b) = (m(0), m(1));
    (a.iter().chain(b.iter()).all(|x| x.is_finite())).then_some((a, b))
}

fn row_major(v: &SMatrix<f64, 9, 1>) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}

/// Real roots of `a x³ + b x² + c x + d` (degrades to the quadratic / linear case), each
/// polished by two Newton steps.
pub fn real_cubic_roots(a: f64, b: f64, c: f64, d: f64) -> Vec<f64> {
    let scale = a.abs().max(b.abs()).max(c.abs()).max(d.abs());
    if scale == 0.0 || !scale.is_finite() {
        return Vec::new();
    }
    let mut roots = Vec::with_capacity(3);
    if a.abs() <= 1e-12 * scale {
        if b.abs() <= 1e-12 * scale {
            if c != 0.0 {
                roots.push(-d / c);
            }
        } else {
            let disc = c * c - 4.0 * b * d;
            if disc >= 0.0 {
                let sign = if c >= 0.0 { 1.0 } else { -1.0 };
                let q = -0.5 * (c + sign * disc.sqrt());
                if q != 0.0 {
                    roots.push(q / b);
                    roots.push(d / q);
                } else {
                    roots.push(0.0);
                }
            }
        }
    } else {
        let (bb, cc, dd) = (b / a, c / a, d / a);
        let p = cc - bb * bb / 3.0;
        let q = 2.0 * bb * bb * bb / 27.0 - bb * cc / 3.0 + dd;
        let disc = 0.25 * q * q + p * p * p / 27.0;
        let shift = -bb / 3.0;
        if disc > 0.0 {
            let s = disc.sqrt();
            roots.push((-0.5 * q + s).cbrt() + (-0.5 * q - s).cbrt() + shift);
        } else if p == 0.0 {
            roots.push(shift);
        } else {
            let r = 2.0 * (-p / 3.0).sqrt();
            let arg = ((3.0 * q / (2.0 * p)) * (-3.0 / p).sqrt()).clamp(-1.0, 1.0);
            let phi = arg.acos() / 3.0;
            for k in 0..3 {
                roots.push(r * (phi - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos() + shift);
            }
        }
    }
    for x in &mut roots {
        for _ in 0..2 {
            let f = ((a * *x + b) * *x + c) * *x + d;
            let df = (3.0 * a * *x + 2.0 * b) * *x + c;
            if df != 0.0 {
                let step = f / df;
                if step.is_finite() {
                    *x -= step;
                }
            }
        }
    }
    roots.retain(|x| x.is_finite());
    roots
}

/// Point correspondences `x₁[i] ↔ x₂[i]` (pixels), normalised once.
#[derive(Debug, Clone)]
struct Correspondences {
    x1: Vec<Point2<f64>>,
    x2: Vec<Point2<f64>>,
    n1: Vec<Point2<f64>>,
    n2: Vec<Point2<f64>>,
    t1: Matrix3<f64>,
    t2: Matrix3<f64>,
}

impl Correspondences {
    fn new(x1: &[Point2<f64>], x2: &[Point2<f64>]) -> Result<Correspondences, EstimationError> {
        if x1.len() != x2.len() {
            return Err(EstimationError::ViewLengthMismatch { first: x1.len(), second: x2.len() });
        }
        let (t1, t2) = (hartley_normalization(x1), hartley_normalization(x2));
        Ok(Correspondences {
            n1: x1.iter().map(|p| apply(&t1, p)).collect(),
            n2: x2.iter().map(|p| apply(&t2, p)).collect(),
            x1: x1.to_vec(),
            x2: x2.to_vec(),
            t1,
            t2,
        })
    }
}

/// Squared distances of `x₁` to `Fᵀx₂` and of `x₂` to `F x₁`; the larger one.
#[inline]
fn epipolar_residual_sq(f: &Matrix3<f64>, x1: &Point2<f64>, x2: &Point2<f64>) -> f64 {
    let p1 = Vector3::new(x1.x, x1.y, 1.0);
    let p2 = Vector3::new(x2.x, x2.y, 1.0);
    let l2 = f * p1;
    let l1 = f.tr_mul(&p2);
    let e = p2.dot(&l2);
    let e2 = e * e;
    let (n1, n2) = (l1.x * l1.x + l1.y * l1.y, l2.x * l2.x + l2.y * l2.y);
    if n1 <= 0.0 || n2 <= 0.0 {
        return if e2 == 0.0 { 0.0 } else { f64::INFINITY };
    }
    (e2 / n1).max(e2 / n2)
}

/// The LO step of Chum et al. 2003 shared by both models: least squares (`fit`) on the current
/// model's inliers, re-collect, repeat for at most `rounds` while the MSAC score improves on
/// `score`; the best improved model, if any.
fn iterated_least_squares<E: Estimator>(
    estimator: &E,
    model: &E::Model,
    score: f64,
    threshold_sq: f64,
    rounds: usize,
    fit: impl Fn(&[usize]) -> Option<E::Model>,
) -> Option<(E::Model, f64)> {
    let mut best: Option<(E::Model, f64)> = None;
    let mut current = model.clone();
    let mut inliers = Vec::new();
    for _ in 0..rounds {
        estimator.collect_inliers(&current, threshold_sq, &mut inliers);
        let Some(candidate) = fit(&inliers) else { break };
        let s = estimator.msac_score(&candidate, threshold_sq, f64::INFINITY);
        if s >= best.as_ref().map_or(score, |b| b.1) {
            break;
        }
        current = candidate.clone();
        best = Some((candidate, s));
    }
    best
}

/// Fundamental matrix between two views, `x₂ᵀ F x₁ = 0` (pixels). Model: F, ‖F‖_F = 1, rank 2.
#[derive(Debug, Clone)]
pub struct FundamentalEstimator {
    data: Correspondences,
    /// Rounds of "least squares on the inliers, re-collect" in local optimisation.
    pub lo_rounds: usize,
}

impl FundamentalEstimator {
    /// `x1[i]` in the first image corresponds to `x2[i]` in the second (pixels).
    pub fn new(
        x1: &[Point2<f64>],
        x2: &[Point2<f64>],
    ) -> Result<FundamentalEstimator, EstimationError> {
        Ok(FundamentalEstimator { data: Correspondences::new(x1, x2)?, lo_rounds: 4 })
    }

    fn normal_matrix(&self, idx: &[usize]) -> SMatrix<f64, 9, 9> {
        let mut ata = SMatrix::<f64, 9, 9>::zeros();
        for &i in idx {
            let (a, b) = (self.data.n1[i], self.data.n2[i]);
            let row = SMatrix::<f64, 9, 1>::from_column_slice(&[
                b.x * a.x,
                b.x * a.y,
                b.x,
                b.y * a.x,
                b.y * a.y,
                b.y,
                a.x,
                a.y,
                1.0,
            ]);
            ata += row * row.transpose();
        }
        ata
    }

    /// Normalised F → pixel F with unit Frobenius norm; `None` if degenerate.
    fn denormalize(&self, f_norm: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        let f = self.data.t2.transpose() * f_norm * self.data.t1;
        let norm = f.norm();
        (norm > 1e-300 && norm.is_finite()).then(|| f / norm)
    }

    /// Linear 8-point least squares over `idx` (≥ 8 correspondences) with the rank-2
    /// projection (closest singular matrix in Frobenius norm), in pixels.
    pub fn fit_linear(&self, idx: &[usize]) -> Option<Matrix3<f64>> {
        if idx.len() < 8 {
            return None;
        }
        let f = row_major(&smallest_eigenvector(&self.normal_matrix(idx))?);
        let mut svd = f.svd(true, true);
        svd.singular_values[2] = 0.0;
        let f = svd.recompose().ok()?;
        self.denormalize(&f)
    }
}

impl Estimator for FundamentalEstimator {
    type Model = Matrix3<f64>;
    const SAMPLE_SIZE: usize = 7;

    fn num_data(&self) -> usize {
        self.data.x1.len()
    }

    /// The 7-point algorithm: the 2-D null space `F₁, F₂` of the 7 epipolar constraints, then
    /// the real roots of `det(α F₁ + (1 − α) F₂) = 0` (cubic in α, interpolated from 4 values).
    fn solve_minimal(&self, sample: &[usize], out: &mut Vec<Matrix3<f64>>) {
        let Some((f1, f2)) = null_space_2(&self.normal_matrix(sample)) else {
            return;
        };
        let det = |a: f64| (f1 * a + f2 * (1.0 - a)).determinant();
        let (p0, p1, pm1, p2) = (det(0.0), det(1.0), det(-1.0), det(2.0));
        let d = p0;
        let b = 0.5 * (p1 + pm1) - d;
        let s = 0.5 * (p1 - pm1); // a + c
        let a = (p2 - 4.0 * b - d - 2.0 * s) / 6.0;
        let c = s - a;
        for alpha in real_cubic_roots(a, b, c, d) {
            let f = f1 * alpha + f2 * (1.0 - alpha);
            if let Some(f) = self.denormalize(&f) {
                out.push(f);
            }
        }
    }

    fn residual_sq(&self, model: &Matrix3<f64>, i: usize) -> f64 {
        epipolar_residual_sq(model, &self.data.x1[i], &self.data.x2[i])
    }

    fn local_optimization(
        &self,
        model: &Matrix3<f64>,
        score: f64,
        threshold_sq: f64,
    ) -> Option<(Matrix3<f64>, f64)> {
        iterated_least_squares(self, model, score, threshold_sq, self.lo_rounds, |idx| {
            self.fit_linear(idx)
        })
    }
}

/// A plane-induced homography `x₂ ~ H x₁` (pixels), with its inverse for the backward error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography {
    pub h: Matrix3<f64>,
    pub inverse: Matrix3<f64>,
}

impl Homography {
    /// `H` scaled to `h₃₃ = 1` when possible (unit Frobenius norm otherwise); `None` if singular.
    pub fn new(h: Matrix3<f64>) -> Option<Homography> {
        let s = if h[(2, 2)].abs() > 1e-12 * h.norm() { h[(2, 2)] } else { h.norm() };
        if s == 0.0 || !s.is_finite() {
            return None;
        }
        let h = h / s;
        let inverse = h.try_inverse()?;
        (h.iter().chain(inverse.iter()).all(|v| v.is_finite())).then_some(Homography { h, inverse })
    }

    /// `H x` dehomogenised; `None` at infinity.
    pub fn transfer(m: &Matrix3<f64>, p: &Point2<f64>) -> Option<Point2<f64>> {
        let v = m * Vector3::new(p.x, p.y, 1.0);
        (v.z.abs() > 1e-12).then(|| Point2::new(v.x / v.z, v.y / v.z))
    }
}

#[inline]
fn transfer_residual_sq(model: &Homography, x1: &Point2<f64>, x2: &Point2<f64>) -> f64 {
    match (Homography::transfer(&model.h, x1), Homography::transfer(&model.inverse, x2)) {
        (Some(f), Some(b)) => (f - x2).norm_squared().max((b - x1).norm_squared()),
        _ => f64::INFINITY,
    }
}

/// Homography between two views by the normalised DLT. Model: [`Homography`].
#[derive(Debug, Clone)]
pub struct HomographyEstimator {
    data: Correspondences,
    /// Rounds of "least squares on the inliers, re-collect" in local optimisation.
    pub lo_rounds: usize,
}

impl HomographyEstimator {
    /// `x1[i]` in the first image corresponds to `x2[i]` in the second (pixels).
    pub fn new(
        x1: &[Point2<f64>],
        x2: &[Point2<f64>],
    ) -> Result<HomographyEstimator, EstimationError> {
        Ok(HomographyEstimator { data: Correspondences::new(x1, x2)?, lo_rounds: 4 })
    }

    /// Normalised DLT over `idx` (≥ 4 correspondences), in pixels; `None` if degenerate.
    pub fn fit_linear(&self, idx: &[usize]) -> Option<Homography> {
        if idx.len() < 4 {
            return None;
        }
        let mut ata = SMatrix::<f64, 9, 9>::zeros();
        for &i in idx {
            let (a, b) = (self.data.n1[i], self.data.n2[i]);
            let r1 = SMatrix::<f64, 9, 1>::from_column_slice(&[
                -a.x,
                -a.y,
                -1.0,
                0.0,
                0.0,
                0.0,
                b.x * a.x,
                b.x * a.y,
                b.x,
            ]);
            let r2 = SMatrix::<f64, 9, 1>::from_column_slice(&[
                0.0,
                0.0,
                0.0,
                -a.x,
                -a.y,
                -1.0,
                b.y * a.x,
                b.y * a.y,
                b.y,
            ]);
            ata += r1 * r1.transpose() + r2 * r2.transpose();
        }
        let hn = row_major(&smallest_eigenvector(&ata)?);
        let t2_inv = self.data.t2.try_inverse()?;
        let h = Homography::new(t2_inv * hn * self.data.t1)?;
        // A near-singular H (collinear sample) maps everything onto a line: reject it.
        let sv = h.h.singular_values();
        (sv[2] > 1e-8 * sv[0]).then_some(h)
    }
}

impl Estimator for HomographyEstimator {
    type Model = Homography;
    const SAMPLE_SIZE: usize = 4;

    fn num_data(&self) -> usize {
        self.data.x1.len()
    }

    fn solve_minimal(&self, sample: &[usize], out: &mut Vec<Homography>) {
        if let Some(h) = self.fit_linear(sample) {
            out.push(h);
        }
    }

    fn residual_sq(&self, model: &Homography, i: usize) -> f64 {
        transfer_residual_sq(model, &self.data.x1[i], &self.data.x2[i])
    }

    fn local_optimization(
        &self,
        model: &Homography,
        score: f64,
        threshold_sq: f64,
    ) -> Option<(Homography, f64)> {
        iterated_least_squares(self, model, score, threshold_sq, self.lo_rounds, |idx| {
            self.fit_linear(idx)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::{Ransac, RansacOptions};
    use lifemap_geometry::rng::SplitMix64;
    use nalgebra::{Rotation3, Vector3 as V3};

    const K: [f64; 4] = [500.0, 480.0, 320.0, 240.0];

    fn project(r: &Rotation3<f64>, t: &V3<f64>, x: &V3<f64>) -> Point2<f64> {
        let c = r * x + t;
        Point2::new(K[0] * c.x / c.z + K[2], K[1] * c.y / c.z + K[3])
    }

    /// Camera 1 at the origin, camera 2 rotated and translated; generic points in front.
    fn two_views(n: usize, seed: u64) -> (Vec<Point2<f64>>, Vec<Point2<f64>>, Matrix3<f64>) {
        let mut rng = SplitMix64::new(seed);
        let r = Rotation3::from_euler_angles(0.05, -0.2, 0.1);
        let t = V3::new(0.6, -0.1, 0.25);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let x = V3::new(rng.range(-2.0, 2.0), rng.range(-1.5, 1.5), rng.range(4.0, 9.0));
            a.push(project(&Rotation3::identity(), &V3::zeros(), &x));
            b.push(project(&r, &t, &x));
        }
        // F = K⁻ᵀ [t]ₓ R K⁻¹.
        let k = Matrix3::new(K[0], 0.0, K[2], 0.0, K[1], K[3], 0.0, 0.0, 1.0);
        let k_inv = k.try_inverse().unwrap();
        let f = k_inv.transpose() * t.cross_matrix() * r.matrix() * k_inv;
        (a, b, f / f.norm())
    }

    fn epipolar(f: &Matrix3<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
        V3::new(b.x, b.y, 1.0).dot(&(f * V3::new(a.x, a.y, 1.0)))
    }

    fn same_up_to_sign(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        let (a, b) = (a / a.norm(), b / b.norm());
        (a - b).norm().min((a + b).norm())
    }

    #[test]
    fn cubic_roots() {
        let mut r = real_cubic_roots(1.0, -6.0, 11.0, -6.0);
        r.sort_by(f64::total_cmp);
        assert!(r.len() == 3 && (r[0] - 1.0).abs() < 1e-12 && (r[2] - 3.0).abs() < 1e-12, "{r:?}");
        let r = real_cubic_roots(2.0, 0.0, 2.0, -4.0); // (x − 1)(2x² + 2x + 4)
        assert!(r.len() == 1 && (r[0] - 1.0).abs() < 1e-12, "{r:?}");
        let mut r = real_cubic_roots(0.0, 1.0, -3.0, 2.0);
        r.sort_by(f64::total_cmp);
        assert!(r.len() == 2 && (r[0] - 1.0).abs() < 1e-12 && (r[1] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn eight_exact_correspondences_give_the_true_f() {
        let (a, b, f_true) = two_views(30, 1);
        let est = FundamentalEstimator::new(&a[..8], &b[..8]).unwrap();
        let f = est.fit_linear(&(0..8).collect::<Vec<_>>()).expect("an F");
        assert!(same_up_to_sign(&f, &f_true) < 1e-6, "{f} vs {f_true}");
        assert!(f.determinant().abs() < 1e-12);
        // x₂ᵀ F x₁ = 0 also for points not used in the fit (in pixels: distance to the line).
        for (p, q) in a.iter().zip(&b) {
            assert!(epipolar_residual_sq(&f, p, q) < 1e-12);
            assert!(epipolar(&f, p, q).abs() < 1e-9);
        }
    }

    #[test]
    fn seven_point_solutions_include_the_true_f() {
        let (a, b, f_true) = two_views(7, 2);
        let est = FundamentalEstimator::new(&a, &b).unwrap();
        let mut out = Vec::new();
        est.solve_minimal(&[0, 1, 2, 3, 4, 5, 6], &mut out);
        assert!(!out.is_empty() && out.len() <= 3);
        for f in &out {
            assert!(f.determinant().abs() < 1e-9, "rank 2 by construction");
            for (p, q) in a.iter().zip(&b) {
                assert!(epipolar_residual_sq(f, p, q) < 1e-10, "every solution fits the sample");
            }
        }
        let best = out.iter().map(|f| same_up_to_sign(f, &f_true)).fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "{best}");
    }

    #[test]
    fn homography_of_a_synthetic_plane() {
        let mut rng = SplitMix64::new(3);
        let r = Rotation3::from_euler_angles(0.1, 0.15, -0.05);
        let t = V3::new(0.4, 0.1, -0.2);
        // Plane nᵀX = d with n = (0.1, −0.2, 1)/‖·‖, d = 5 in camera 1.
        let n = V3::new(0.1, -0.2, 1.0).normalize();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for _ in 0..20 {
            let (u, v) = (rng.range(-2.0, 2.0), rng.range(-1.5, 1.5));
            let z = (5.0 - n.x * u - n.y * v) / n.z;
            let x = V3::new(u, v, z);
            a.push(project(&Rotation3::identity(), &V3::zeros(), &x));
            b.push(project(&r, &t, &x));
        }
        // H = K (R + t nᵀ / d) K⁻¹.
        let k = Matrix3::new(K[0], 0.0, K[2], 0.0, K[1], K[3], 0.0, 0.0, 1.0);
        let h_true = k * (r.matrix() + t * n.transpose() / 5.0) * k.try_inverse().unwrap();
        let est = HomographyEstimator::new(&a, &b).unwrap();
        let mut out = Vec::new();
        est.solve_minimal(&[0, 5, 10, 15], &mut out);
        let h = out.first().expect("an H");
        assert!(same_up_to_sign(&h.h, &h_true) < 1e-8, "{} vs {h_true}", h.h);
        for (i, (p, q)) in a.iter().zip(&b).enumerate() {
            assert!(est.residual_sq(h, i) < 1e-12, "{i}: {p} → {q}");
        }
        // Collinear samples are degenerate: no model, never NaN.
        let line: Vec<Point2<f64>> =
            (0..4).map(|i| Point2::new(i as f64, 2.0 * i as f64)).collect();
        let est = HomographyEstimator::new(&line, &a[..4]).unwrap();
        out.clear();
        est.solve_minimal(&[0, 1, 2, 3], &mut out);
        assert!(out.is_empty(), "{out:?}");
    }

    /// Returns the correspondences with every third one replaced by a random pair.
    fn with_outliers(
        a: &[Point2<f64>],
        b: &[Point2<f64>],
        seed: u64,
    ) -> (Vec<Point2<f64>>, Vec<Point2<f64>>, Vec<bool>) {
        let mut rng = SplitMix64::new(seed);
        let (mut x1, mut x2, mut truth) = (Vec::new(), Vec::new(), Vec::new());
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            let noise = |rng: &mut SplitMix64| Point2::new(0.3 * rng.normal(), 0.3 * rng.normal());
            x1.push(p + noise(&mut rng).coords);
            if i % 3 == 0 {
                x2.push(Point2::new(rng.range(0.0, 640.0), rng.range(0.0, 480.0)));
            } else {
                x2.push(q + noise(&mut rng).coords);
            }
            truth.push(i % 3 != 0);
        }
        (x1, x2, truth)
    }

    #[test]
    fn ransac_finds_f_and_h_among_outliers() {
        let (a, b, f_true) = two_views(150, 4);
        let (x1, x2, truth) = with_outliers(&a, &b, 5);
        let opts = RansacOptions { threshold: 2.0, ..RansacOptions::default() };
        let out =
            Ransac::new(opts.clone()).run(&FundamentalEstimator::new(&x1, &x2).unwrap()).unwrap();
        let agree = out.inliers.iter().zip(&truth).filter(|(a, b)| a == b).count();
        // An outlier lies within 2 px of its epipolar line by chance now and then.
        assert!(agree >= 140, "{agree}/150 agree, {} inliers", out.num_inliers);
        assert!(same_up_to_sign(&out.model, &f_true) < 0.05);

        // A general 3-D scene has no dominant plane: H explains far fewer matches than F.
        let h = Ransac::new(opts).run(&HomographyEstimator::new(&x1, &x2).unwrap()).unwrap();
        assert!(h.num_inliers < out.num_inliers / 2, "{} vs {}", h.num_inliers, out.num_inliers);
    }

    #[test]
    fn views_of_different_lengths_are_an_error() {
        let p = vec![Point2::new(1.0, 2.0); 8];
        assert!(matches!(
            FundamentalEstimator::new(&p, &p[..7]),
            Err(EstimationError::ViewLengthMismatch { first: 8, second: 7 })
        ));
        assert!(HomographyEstimator::new(&p[..3], &p).is_err());
    }

    #[test]
    fn degenerate_samples_give_no_nan_models() {
        let p = vec![Point2::new(10.0, 10.0); 8];
        let est = FundamentalEstimator::new(&p, &p).unwrap();
        let mut out = Vec::new();
        est.solve_minimal(&[0, 1, 2, 3, 4, 5, 6], &mut out);
        assert!(out.iter().all(|f| f.iter().all(|v| v.is_finite())));
        let est = HomographyEstimator::new(&p, &p).unwrap();
        out.clear();
        let mut hs = Vec::new();
        est.solve_minimal(&[0, 1, 2, 3], &mut hs);
        assert!(hs.is_empty());
    }
}
