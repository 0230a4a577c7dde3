//! Sparse pose-graph optimisation (GTSAM / g2o style).
//!
//! * Variables: SE(3) ([`Pose3`]), SE(2) ([`Pose2`]) and a 1-D line ([`Line1`]) — see `lie.rs`.
//! * Factors: relative-pose ([`BetweenFactor`], odometry or loop) and priors — see `factor.rs`.
//! * Solver: Levenberg–Marquardt on the manifold over faer's sparse Cholesky with a reused
//!   symbolic factorisation — `lm.rs`, `sparse.rs`; robust kernels and DCS — `robust.rs`.
//! * Initialisation: chordal relaxation (Carlone et al., ICRA 2015) — `chordal.rs`.
//! * I/O: g2o files — `g2o.rs`; the CLI entry and benchmark — `cli.rs`.

mod chordal;
mod cli;
mod error;
mod factor;
mod factor_graph;
mod g2o;
mod isotropic;
mod lie;
mod lm;
mod robust;
mod sparse;

#[cfg(test)]
mod tests;

pub use chordal::{RotationalPose, chordal_initialization};
pub use cli::{
    BenchReport, BenchRow, GTSAM_ANCHORS, GtsamAnchor, InitMethod, OptimizeOptions,
    OptimizeSummary, WeightMode, bench_graph, optimize_command,
};
pub use error::{CommandError, G2oError, GraphError};
pub use factor::{BetweenFactor, EdgeKind, Information, PriorFactor};
pub use factor_graph::{DEFAULT_PRIOR_SIGMA, PoseGraph, PoseGraph1, PoseGraph2, PoseGraph3};
pub use g2o::{G2oFile, G2oGraph, parse_g2o, read_g2o, write_g2o};
pub use isotropic::{ChordalPose, IsotropicWeights};
pub use lie::{Line1, Pose2, Pose3, PoseVariable, wrap_angle};
pub use lm::{
    CostModel, FactorReport, IterationRecord, LmOptions, Solution, information_matrix, optimize,
};
pub use robust::RobustKernel;
