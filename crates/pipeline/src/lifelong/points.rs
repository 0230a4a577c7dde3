//! The set of map points one keyframe observes, and the count view that culling reads.

use std::collections::HashMap;

use crate::model::PointId;

/// `PointId` 0 is reserved for "observes nothing" (see [`crate::model::PointId`]).
pub const NO_POINT: PointId = 0;

/// The *distinct* map points a keyframe observes: sorted, without duplicates and without
/// [`NO_POINT`]. Observer counts count keyframes, not keypoints, so a point seen by two keypoints
/// of one keyframe must count once; making the set a type rules that mistake out.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct PointSet(Vec<PointId>);

impl PointSet {
    /// From a keyframe's per-keypoint observations (`None` and `Some(0)` observe nothing).
    pub fn from_observations(observations: &[Option<PointId>]) -> PointSet {
        observations.iter().flatten().copied().collect()
    }

    pub fn as_slice(&self) -> &[PointId] {
        &self.0
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    pub fn contains(&self, point: PointId) -> bool {
        self.0.binary_search(&point).is_ok()
    }

    pub fn iter(&self) -> impl Iterator<Item = PointId> + '_ {
        self.0.iter().copied()
    }

    /// Drop `point` from the set (when the point itself is deleted from the map).
    pub fn remove(&mut self, point: PointId) -> bool {
        match self.0.binary_search(&point) {
            Ok(i) => {
                self.0.remove(i);
                true
            }
            Err(_) => false,
        }
    }
}

impl FromIterator<PointId> for PointSet {
    fn from_iter<I: IntoIterator<Item = PointId>>(iter: I) -> Self {
        let mut v: Vec<PointId> = iter.into_iter().filter(|&p| p != NO_POINT).collect();
        v.sort_unstable();
        v.dedup();
        PointSet(v)
    }
}

/// The number of distinct stored keyframes observing each map point (`map_points.observers`).
///
/// The store maintains it incrementally, which is what makes a cull check cost O(points of the
/// keyframe) instead of a scan over every observation of the map. Points the view does not know
/// have 0 observers.
pub trait ObserverCounts {
    fn observers(&self, point: PointId) -> u32;
}

impl ObserverCounts for HashMap<PointId, u32> {
    fn observers(&self, point: PointId) -> u32 {
        self.get(&point).copied().unwrap_or(0)
    }
}
