//! Lifelong map bounds: keyframe culling, places and the experience novelty gate, map-size
//! statistics. Pure logic over small trait views of the map, so
//! the SQLite adapter and the in-memory reference ([`InMemoryMap`]) run the same decisions.
//!
//! - [`plan_cull`]: ORB-SLAM's redundancy rule (≥ 90 % of a keyframe's points seen by ≥ 3 other
//!   keyframes), one keyframe at a time over incrementally maintained counts, never removing the
//!   last witness of a place; returns a [`CullPlan`] for one transaction.
//! - [`PlaceGrid`] / [`PlaceKey`]: 2 m floor cells × 8 heading bins of the camera's optical axis.
//! - [`NoveltyGate`]: Churchill & Newman's experience rule; a verified revisit is not stored.
//!   [`SessionGate`] runs it over a session's keyframe sequence (own-session rule, hysteresis,
//!   sparse keyframes, saturation).
//! - [`stats`]: histograms, break-even size, growth curve, per-region success rates.
//! - The patrol loop and the growth harness that drive these from the simulator are
//!   `crate::fixtures::{patrol, growth}`.

pub mod cull;
pub mod error;
pub mod experiences;
pub mod gate;
pub mod memory;
pub mod novelty;
pub mod place;
pub mod points;
pub mod policy;
pub mod redundancy;
pub mod settings;
pub mod stats;
pub mod view;

#[cfg(test)]
mod tests;

pub use cull::{CullDecision, CullPlan, KeepReason, KeyframeVerdict, plan_cull};
pub use error::LifelongError;
pub use experiences::ExperienceBook;
pub use gate::{
    GateCounts, GateInput, GateOutcome, GateRules, GateStep, PlaceExperience, SessionGate,
    in_current_stretch,
};
pub use memory::InMemoryMap;
pub use novelty::{
    Experience, ExperienceId, ExperienceVerifier, NoveltyDecision, NoveltyGate, NoveltyPolicy,
    Verification,
};
pub use place::{PlaceGrid, PlaceKey};
pub use points::{NO_POINT, ObserverCounts, PointSet};
pub use policy::CullPolicy;
pub use redundancy::{Redundancy, measure_redundancy, redundancy};
pub use settings::{DEFAULT_KEYFRAMES_PER_EXPERIENCE, MapSettings};
pub use view::{CullView, KeyframePoints, WitnessKey, Witnesses};
