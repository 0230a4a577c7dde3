//! Merging sessions into the map frame: inter-session loop closures found by the
//! relocalization pipeline, a consensus over closures, and one pose graph over all involved
//! sessions.
//!
//! ```text
//! sessions (poses only) ─► search_closures (ClosureFinder: every n-th keyframe → map frame,
//!                          and → own earlier path) ─► ClosureSet
//!   ─► consensus per session (≥ 3 closures agreeing to 0.5 m / 5°, grown along the path with
//!      a drift allowance) ─► alignment T_map←session, or "unconnected"
//!   ─► pose graph: odometry + consensus closures (DCS) + gauge priors ─► LM ─► MergeOutcome
//! ```
//!
//! Pure: no store, no HTTP. The lead implements [`ClosureFinder`] over the server's relocalizer
//! and writes [`MergeOutcome`] back (keyframe poses, map points via
//! [`KeyframeUpdate::point_transform`], `T_map←session`), then re-indexes.
//! [`merge_with_closures`] runs everything after the search, so closures can be cached, audited
//! or (in tests) corrupted on purpose.

mod ate;
mod closure;
mod config;
mod consensus;
mod engine;
mod error;
mod in_memory;
mod input;
mod report;
mod solve;

#[cfg(test)]
mod tests;

pub use ate::{aligned_errors, ate_rmse, rigid_alignment};
pub use closure::{
    Closure, ClosureFinder, ClosureKind, ClosureQuery, ClosureSet, ClosureTarget, FoundClosure,
    search_closures,
};
pub use config::{ConsensusConfig, GaugePolicy, IntraSessionLoops, MergeConfig, OdometryNoise};
pub use engine::{
    KeyframeUpdate, MergeOutcome, SessionUpdate, merge_sessions, merge_with_closures,
};
pub use error::{FinderError, MergeError};
pub use in_memory::{InMemoryClosureFinder, RecordedKeyframe};
pub use input::{MergeInput, MergeKeyframe, MergeSession, SessionRole};
pub use report::{
    AteReport, ClosureCounts, DownWeightedLoop, GraphReport, MergeReport, MergeTimings, PoseRecord,
    SeamGap, SessionReport, SessionStatus,
};
