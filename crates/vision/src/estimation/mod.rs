//! The verification stage of relocalization: minimal solvers, a reusable robust loop,
//! non-linear refinement with covariance, and statistical acceptance gates.
//!
//! Structure (as COLMAP / PoseLib): a minimal problem implements [`Estimator`] (sample size,
//! minimal solve, residual, optional local refinement); the generic [`Ransac`] loop (LO-RANSAC,
//! MSAC scoring, adaptive budget, seeded sampler) works for any of them. Absolute pose (PnP) is the
//! first instance: [`p3p()`] (Lambda Twist) + [`AbsolutePoseEstimator`] + [`refine_pose`]. 2-D/3-D
//! alignment and Sim(3) only need a new `Estimator` impl.
//!
//! Pose conventions: the public API speaks `T_world←camera` (as keyframe poses). Internally the
//! estimator's model is `T_camera←world` (maps world points into the camera), because that is
//! what residuals need; [`estimate_absolute_pose`] converts at the boundary, including the
//! covariance (left perturbation `T_world←camera,true = Exp(δ)·T_world←camera,est`,
//! order `(x, y, z, rx, ry, rz)`).

pub mod absolute_pose;
pub mod error;
pub mod estimator;
pub mod gates;
pub mod loss;
pub mod p3p;
pub mod problems;
pub mod ransac;
pub mod refine;
pub mod stats;
pub mod two_view;

pub use absolute_pose::{
    AbsolutePoseEstimate, AbsolutePoseEstimator, AbsolutePoseOptions, estimate_absolute_pose,
};
pub use error::EstimationError;
pub use estimator::Estimator;
pub use gates::{
    AmbiguityDecision, AmbiguityTest, GateDecision, InlierGate, PoseHypothesis, PriorGate,
    PriorGateDecision,
};
pub use lifemap_geometry::rng::SplitMix64;
pub use loss::{LossAccumulator, RobustLoss};
pub use p3p::p3p;
pub use ransac::{Ransac, RansacOptions, RansacOutcome, ransac_budget};
pub use refine::{RefineOptions, RefineReport, pose_covariance, refine_pose};
pub use two_view::{FundamentalEstimator, Homography, HomographyEstimator};
