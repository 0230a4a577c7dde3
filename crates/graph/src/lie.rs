//! The pose manifolds the optimiser works on: SE(3), SE(2) and the 1-D line.
//!
//! Every variable is updated by *right* perturbation, `T ← T · Exp(δ)` (GTSAM's Pose3/Pose2
//! retraction with the exponential map), and residuals are geodesic,
//! `r = Log(Z⁻¹ · T_i⁻¹ · T_j)`. With right perturbation the Jacobians are
//!
//! * `∂r/∂δ_j = J_r⁻¹(r)`
//! * `∂r/∂δ_i = −J_r⁻¹(r) · Ad(T_j⁻¹ · T_i)`
//!
//! where `J_r` is the right Jacobian of the group's exponential.
//!
//! Tangent ordering: translation first, as in `lifemap_geometry::geometry` — SE(3) is `(x, y, z, rx, ry, rz)`,
//! SE(2) is `(x, y, θ)`. GTSAM orders Pose3 as `(rx, ry, rz, x, y, z)` and therefore permutes the
//! g2o information matrix (which is translation-first) when it reads a file; because our tangent
//! is translation-first we copy the g2o matrix as is, which is the same quadratic form on the same
//! residual (see `g2o.rs`).

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3, Vector6};

use lifemap_geometry::geometry::se3;

/// A Lie group whose elements are pose-graph variables, with tangent dimension `D`.
pub trait PoseVariable<const D: usize>: Copy + std::fmt::Debug + Send + Sync + 'static {
    fn identity() -> Self;
    fn compose(&self, other: &Self) -> Self;
    fn inverse(&self) -> Self;
    fn exp(xi: &SVector<f64, D>) -> Self;
    fn log(&self) -> SVector<f64, D>;
    /// Inverse of the right Jacobian of `exp` at `xi`.
    fn right_jacobian_inv(xi: &SVector<f64, D>) -> SMatrix<f64, D, D>;
    /// The adjoint matrix: `T · Exp(ξ) · T⁻¹ = Exp(Ad_T · ξ)`.
    fn adjoint(&self) -> SMatrix<f64, D, D>;

    /// `T ← T · Exp(δ)`.
    fn retract(&self, delta: &SVector<f64, D>) -> Self {
        self.compose(&Self::exp(delta))
    }

    /// `T_i⁻¹ · T_j`.
    fn between(&self, other: &Self) -> Self {
        self.inverse().compose(other)
    }
}

/// A position on a line: the smallest group that shares the solver, used for the textbook
/// 1-D examples whose answers are known in closed form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line1(pub f64);

impl PoseVariable<1> for Line1 {
    fn identity() -> Self {
        Line1(0.0)
    }
    fn compose(&self, other: &Self) -> Self {
        Line1(self.0 + other.0)
    }
    fn inverse(&self) -> Self {
        Line1(-self.0)
    }
    fn exp(xi: &SVector<f64, 1>) -> Self {
        Line1(xi[0])
    }
    fn log(&self) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(self.0)
    }
    fn right_jacobian_inv(_: &SVector<f64, 1>) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::identity()
    }
    fn adjoint(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::identity()
    }
}

/// A planar pose `(x, y, θ)`: `T = [R(θ) t; 0 1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    /// Heading in (−π, π].
    pub theta: f64,
}

/// Wrap an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut w = a % two_pi;
    if w > std::f64::consts::PI {
        w -= two_pi;
    } else if w <= -std::f64::consts::PI {
        w += two_pi;
    }
    w
}

impl Pose2 {
    pub fn new(x: f64, y: f64, theta: f64) -> Pose2 {
        Pose2 { x, y, theta: wrap_angle(theta) }
    }
}

/// `(sin θ / θ, (1 − cos θ) / θ)`, the entries of SE(2)'s `V(θ)`, with their series near 0.
fn se2_v_coefficients(theta: f64) -> (f64, f64) {
    if theta.abs() < 1e-6 {
        let t2 = theta * theta;
        (1.0 - t2 / 6.0, theta / 2.0 - theta * t2 / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta)
    }
}

impl PoseVariable<3> for Pose2 {
    fn identity() -> Self {
        Pose2 { x: 0.0, y: 0.0, theta: 0.0 }
    }
    fn compose(&self, o: &Self) -> Self {
        let (s, c) = self.theta.sin_cos();
        Pose2::new(self.x + c * o.x - s * o.y, self.y + s * o.x + c * o.y, self.theta + o.theta)
    }
    fn inverse(&self) -> Self {
        let (s, c) = self.theta.sin_cos();
        Pose2::new(-(c * self.x + s * self.y), s * self.x - c * self.y, -self.theta)
    }
    fn exp(xi: &SVector<f64, 3>) -> Self {
        let (a, b) = se2_v_coefficients(xi[2]);
        // t = V v with V = [a −b; b a].
        Pose2::new(a * xi[0] - b * xi[1], b * xi[0] + a * xi[1], xi[2])
    }
    fn log(&self) -> SVector<f64, 3> {
        let th = self.theta;
        let (a, b) = se2_v_coefficients(th);
        let det = a * a + b * b;
        // v = V⁻¹ t, V⁻¹ = [a b; −b a] / det.
        SVector::<f64, 3>::new(
            (a * self.x + b * self.y) / det,
            (-b * self.x + a * self.y) / det,
            th,
        )
    }
    fn right_jacobian_inv(xi: &SVector<f64, 3>) -> SMatrix<f64, 3, 3> {
        // J_r = [A b; 0 1] (Solà et al., "A micro Lie theory", eq. 163), so
        // J_r⁻¹ = [A⁻¹ −A⁻¹b; 0 1].
        let (r1, r2, th) = (xi[0], xi[1], xi[2]);
        let (a, bb, b1, b2) = if th.abs() < 1e-6 {
            (1.0, th / 2.0, -r2 / 2.0 + th * r1 / 6.0, r1 / 2.0 + th * r2 / 6.0)
        } else {
            let (s, c) = th.sin_cos();
            let t2 = th * th;
            (
                s / th,
                (1.0 - c) / th,
                (th * r1 - r2 + r2 * c - r1 * s) / t2,
                (r1 + th * r2 - r1 * c - r2 * s) / t2,
            )
        };
        // A = [a bb; −bb a]; A⁻¹ = [a −bb; bb a] / (a² + bb²).
        let det = a * a + bb * bb;
        let (ia, ib) = (a / det, bb / det);
        let x1 = -(ia * b1 - ib * b2);
        let x2 = -(ib * b1 + ia * b2);
        SMatrix::<f64, 3, 3>::new(ia, -ib, x1, ib, ia, x2, 0.0, 0.0, 1.0)
    }
    fn adjoint(&self) -> SMatrix<f64, 3, 3> {
        let (s, c) = self.theta.sin_cos();
        SMatrix::<f64, 3, 3>::new(c, -s, self.y, s, c, -self.x, 0.0, 0.0, 1.0)
    }
}

/// A spatial pose (the shared `lifemap_geometry::geometry::Pose`).
pub type Pose3 = lifemap_geometry::geometry::Pose;

/// Barfoot's `Q(ρ, φ)`, the off-diagonal block of SE(3)'s left Jacobian
/// (*State Estimation for Robotics*, eq. 7.86), with series coefficients near φ = 0.
fn se3_q(rho: &Vector3<f64>, phi: &Vector3<f64>) -> Matrix3<f64> {
    let th2 = phi.norm_squared();
    let (c1, c2, c3) = if th2 < 1e-8 {
        (1.0 / 6.0 - th2 / 120.0, 1.0 / 24.0 - th2 / 720.0, 1.0 / 120.0 - th2 / 2520.0)
    } else {
        let th = th2.sqrt();
        let (s, c) = th.sin_cos();
        (
            (th - s) / (th2 * th),
            (th2 + 2.0 * c - 2.0) / (2.0 * th2 * th2),
            (2.0 * th - 3.0 * s + th * c) / (2.0 * th2 * th2 * th),
        )
    };
    let p = se3::hat(phi);
    let r = se3::hat(rho);
    let pr = p * r;
    let rp = r * p;
    let prp = pr * p;
    0.5 * r + c1 * (pr + rp + prp) + c2 * (p * pr + rp * p - 3.0 * prp) + c3 * (prp * p + p * prp)
}

/// Inverse of SE(3)'s left Jacobian in `(ρ, φ)` order: `[J⁻¹, −J⁻¹QJ⁻¹; 0, J⁻¹]`.
pub fn se3_left_jacobian_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
    let rho = Vector3::new(xi[0], xi[1], xi[2]);
    let phi = Vector3::new(xi[3], xi[4], xi[5]);
    let ji = se3::so3_left_jacobian_inv(&phi);
    let q = se3_q(&rho, &phi);
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&ji);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&ji);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-ji * q * ji));
    m
}

impl PoseVariable<6> for Pose3 {
    fn identity() -> Self {
        Pose3::identity()
    }
    fn compose(&self, other: &Self) -> Self {
        self * other
    }
    fn inverse(&self) -> Self {
        Pose3::inverse(self)
    }
    fn exp(xi: &Vector6<f64>) -> Self {
        se3::exp(xi)
    }
    fn log(&self) -> Vector6<f64> {
        se3::log(self)
    }
    fn right_jacobian_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
        // J_r(ξ) = J_l(−ξ).
        se3_left_jacobian_inv(&(-xi))
    }
    fn adjoint(&self) -> Matrix6<f64> {
        let r = self.rotation.to_rotation_matrix().into_inner();
        let t = self.translation.vector;
        let mut m = Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(se3::hat(&t) * r));
        m
    }
}

/// The geodesic between-residual `Log(Z⁻¹ T_i⁻¹ T_j)` and its Jacobians w.r.t. right
/// perturbations of `T_i` and `T_j`.
pub fn between_residual<G: PoseVariable<D>, const D: usize>(
    ti: &G,
    tj: &G,
    measured: &G,
) -> (SVector<f64, D>, SMatrix<f64, D, D>, SMatrix<f64, D, D>) {
    let e = measured.inverse().compose(&ti.between(tj));
    let r = e.log();
    let jr_inv = G::right_jacobian_inv(&r);
    let ad = tj.between(ti).adjoint();
    (r, -jr_inv * ad, jr_inv)
}

/// The prior residual `Log(P⁻¹ T)` and its Jacobian.
pub fn prior_residual<G: PoseVariable<D>, const D: usize>(
    t: &G,
    prior: &G,
) -> (SVector<f64, D>, SMatrix<f64, D, D>) {
    let r = prior.between(t).log();
    (r, G::right_jacobian_inv(&r))
}
