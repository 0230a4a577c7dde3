//! Rigid-body geometry shared by every stage: SE(3)/SO(3) Lie-group maps and the pinhole camera.
//!
//! Conventions (see `../shared/API.md`): a pose `T_a←b` is an `Isometry3<f64>` that maps
//! coordinates of frame `b` into frame `a`. Keyframe poses are `T_frame←camera`. Tangent vectors
//! are ordered `(x, y, z, rx, ry, rz)` and perturb on the left: `T_true = Exp(δ) · T_est`.

pub mod camera;
pub mod se3;

pub use camera::{Camera, Distortion};
pub use se3::{Pose, Tangent6};
