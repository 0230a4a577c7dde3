//! The small view of a map that culling reads. The SQL adapter implements it over prefetched
//! rows (or per-keyframe queries); [`super::InMemoryMap`] implements it for tests and benches.

use std::borrow::Cow;

use serde::{Deserialize, Serialize};

use super::novelty::ExperienceId;
use super::place::PlaceKey;
use super::points::{ObserverCounts, PointSet};
use crate::model::KeyframeId;

/// What a keyframe is a witness of: its place and, optionally, the experience (appearance) of
/// that place it represents. Culling never removes the last keyframe with a given key.
///
/// The adapter chooses the granularity and must use it consistently within a map:
/// - `experience: None` guards places only (the rule: never drop the last keyframe of a
///   place);
/// - `experience: Some(e)` guards every experience of every place, so culling can never erase
///   an appearance the novelty gate learnt (recommended: a place's night experience is usually
///   represented by a single keyframe whose points only night keyframes share).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct WitnessKey {
    pub place: PlaceKey,
    pub experience: Option<ExperienceId>,
}

/// The keyframes' observations.
pub trait KeyframePoints {
    /// The distinct points keyframe `kf` observes, or `None` if the view has no such keyframe.
    fn points_of(&self, kf: KeyframeId) -> Option<Cow<'_, PointSet>>;
}

/// Which keyframes witness which places.
pub trait Witnesses {
    /// The key `kf` witnesses, or `None` if it has no place (its session is not in the map frame).
    fn witness_of(&self, kf: KeyframeId) -> Option<WitnessKey>;
    /// How many stored keyframes witness `key`.
    fn witnesses(&self, key: &WitnessKey) -> u32;
}

/// Everything a cull pass reads.
pub trait CullView: ObserverCounts + KeyframePoints + Witnesses {}

impl<T: ObserverCounts + KeyframePoints + Witnesses> CullView for T {}
