//! SE(3) and SO(3) exponential and logarithm maps.
//!
//! nalgebra has `Isometry3` but no SE(3) exp/log; these are the closed forms (Barfoot, *State
//! Estimation for Robotics*, §7.1.3) with series expansions near the identity so that they are
//! accurate to machine precision for tiny rotations, where pose-graph increments live.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3, Vector6};

/// A rigid transform `T_a←b`.
pub type Pose = Isometry3<f64>;
/// A tangent vector `(x, y, z, rx, ry, rz)`: translation part first, as in the API's covariances.
pub type Tangent6 = Vector6<f64>;

/// The skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// SO(3) exponential: rotation vector (axis · angle) to rotation.
pub fn so3_exp(w: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*w)
}

/// SO(3) logarithm: rotation to rotation vector with angle in [0, π].
pub fn so3_log(r: &UnitQuaternion<f64>) -> Vector3<f64> {
    r.scaled_axis()
}

/// The left Jacobian of SO(3), `J(φ) = Σ [φ]×ⁿ / (n+1)!`, which maps the rotation-vector
/// increment to the translation part of SE(3)'s exponential.
pub fn so3_left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = hat(w);
    if theta2 < 1e-10 {
        return Matrix3::identity() + 0.5 * k + (1.0 / 6.0) * k * k;
    }
    let theta = theta2.sqrt();
    let a = (1.0 - theta.cos()) / theta2;
    let b = (theta - theta.sin()) / (theta2 * theta);
    Matrix3::identity() + a * k + b * k * k
}

/// Inverse of [`so3_left_jacobian`].
pub fn so3_left_jacobian_inv(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let k = hat(w);
    if theta2 < 1e-10 {
        return Matrix3::identity() - 0.5 * k + (1.0 / 12.0) * k * k;
    }
    let theta = theta2.sqrt();
    let half = 0.5 * theta;
    let c = (1.0 / theta2) * (1.0 - half * half.cos() / half.sin());
    Matrix3::identity() - 0.5 * k + c * k * k
}

/// SE(3) exponential of `(ρ, φ)` (translation part first).
pub fn exp(xi: &Tangent6) -> Pose {
    let rho = Vector3::new(xi[0], xi[1], xi[2]);
    let phi = Vector3::new(xi[3], xi[4], xi[5]);
    let t = so3_left_jacobian(&phi) * rho;
    Isometry3::from_parts(Translation3::from(t), so3_exp(&phi))
}

/// SE(3) logarithm, the inverse of [`exp`].
pub fn log(t: &Pose) -> Tangent6 {
    let phi = so3_log(&t.rotation);
    let rho = so3_left_jacobian_inv(&phi) * t.translation.vector;
    Tangent6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
}

/// Build a pose from a position and a quaternion in ROS order `[qx, qy, qz, qw]`.
/// The quaternion must already be validated as (near) unit; it is normalised here.
pub fn from_position_quaternion(p: [f64; 3], q: [f64; 4]) -> Pose {
    let quat = nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]);
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_quaternion(quat),
    )
}

/// A pose as `(position, [qx, qy, qz, qw])`, with `qw ≥ 0` so the output is canonical.
pub fn to_position_quaternion(t: &Pose) -> ([f64; 3], [f64; 4]) {
    let q = t.rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    let v = t.translation.vector;
    ([v.x, v.y, v.z], [s * q.i, s * q.j, s * q.k, s * q.w])
}

/// A planar pose `(x, y, θ)` as an SE(3) pose that rotates about +z.
pub fn from_se2(x: f64, y: f64, theta: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
    )
}

/// Rotation angle (radians) and translation distance between two poses.
pub fn pose_error(a: &Pose, b: &Pose) -> (f64, f64) {
    let d = a.inverse() * b;
    (d.rotation.angle(), d.translation.vector.norm())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn se2_composition_matches_textbook() {
        // Keyframe at (3.0, 1.0, 30°), camera at (0.4, -0.2, -10°) relative to it → (3.446, 1.027, 20°).
        let kf = from_se2(3.0, 1.0, 30f64.to_radians());
        let rel = from_se2(0.4, -0.2, -10f64.to_radians());
        let cam = kf * rel;
        assert!((cam.translation.x - 3.446).abs() < 1e-3, "{}", cam.translation.x);
        assert!((cam.translation.y - 1.027).abs() < 1e-3, "{}", cam.translation.y);
        assert!((cam.rotation.angle().to_degrees() - 20.0).abs() < 1e-9);
    }

    proptest! {
        #[test]
        fn exp_log_round_trip(v in proptest::collection::vec(-3.0f64..3.0, 6)) {
            let mut xi = Tangent6::from_column_slice(&v);
            // Keep the rotation angle inside (0, π) where log is the inverse of exp.
            let phi = Vector3::new(xi[3], xi[4], xi[5]);
            if phi.norm() > 3.0 { let s = 3.0 / phi.norm(); for i in 3..6 { xi[i] *= s; } }
            let back = log(&exp(&xi));
            prop_assert!((back - xi).norm() < 1e-9, "{back:?} vs {xi:?}");
        }

        #[test]
        fn tiny_rotations_are_accurate(s in -1e-7f64..1e-7) {
            let xi = Tangent6::new(0.1, -0.2, 0.3, s, 2.0 * s, -s);
            prop_assert!((log(&exp(&xi)) - xi).norm() < 1e-14);
        }

        #[test]
        fn quaternion_round_trip(v in proptest::collection::vec(-1.0f64..1.0, 7)) {
            let n = (v[3]*v[3] + v[4]*v[4] + v[5]*v[5] + v[6]*v[6]).sqrt();
            prop_assume!(n > 0.1);
            let q = [v[3]/n, v[4]/n, v[5]/n, v[6]/n];
            let t = from_position_quaternion([v[0], v[1], v[2]], q);
            let (p2, q2) = to_position_quaternion(&t);
            let t2 = from_position_quaternion(p2, q2);
            let (dr, dt) = pose_error(&t, &t2);
            prop_assert!(dr < 1e-9 && dt < 1e-12);
        }
    }
}
