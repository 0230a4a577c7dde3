//! Covisibility: keyframes are neighbours when they observe the same map points, weighted by how
//! many they share (ORB-SLAM's covisibility graph). Place-recognition grouping asks it for a
//! candidate's best neighbours; the [`Covisibility`] trait lets the stored map answer directly.

use std::collections::HashMap;

use thiserror::Error;

use super::index::KeyframeId;

/// Identifier of a 3-D map point.
pub type MapPointId = u64;

/// Source of covisibility neighbours.
pub trait Covisibility {
    /// Appends to `out` up to `n` keyframes sharing the most map points with `keyframe`, most
    /// shared first (nothing if the keyframe is unknown).
    fn best_covisible(&self, keyframe: KeyframeId, n: usize, out: &mut Vec<KeyframeId>);
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CovisibilityError {
    #[error("keyframe {0} is already in the covisibility graph")]
    DuplicateKeyframe(KeyframeId),
    #[error("keyframe {0} is not in the covisibility graph")]
    UnknownKeyframe(KeyframeId),
}

/// In-memory covisibility graph, maintained incrementally.
///
/// Edges lighter than `min_shared_points` are kept (they can grow) but not reported as
/// neighbours; ORB-SLAM uses 15.
#[derive(Debug, Clone, Default)]
pub struct CovisibilityGraph {
    min_shared_points: u32,
    points_of: HashMap<KeyframeId, Vec<MapPointId>>,
    observers: HashMap<MapPointId, Vec<KeyframeId>>,
    shared: HashMap<KeyframeId, HashMap<KeyframeId, u32>>,
}

impl CovisibilityGraph {
    pub fn new(min_shared_points: u32) -> Self {
        Self { min_shared_points, ..Self::default() }
    }

    pub fn len(&self) -> usize {
        self.points_of.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points_of.is_empty()
    }

    pub fn contains(&self, keyframe: KeyframeId) -> bool {
        self.points_of.contains_key(&keyframe)
    }

    /// Adds a keyframe with the map points it observes (duplicates ignored).
    pub fn add_keyframe(
        &mut self,
        keyframe: KeyframeId,
        points: impl IntoIterator<Item = MapPointId>,
    ) -> Result<(), CovisibilityError> {
        if self.points_of.contains_key(&keyframe) {
            return Err(CovisibilityError::DuplicateKeyframe(keyframe));
        }
        self.points_of.insert(keyframe, Vec::new());
        self.shared.entry(keyframe).or_default();
        for p in points {
            self.add_observation(keyframe, p)?;
        }
        Ok(())
    }

    /// Records that `keyframe` observes `point` (no-op if already recorded).
    pub fn add_observation(
        &mut self,
        keyframe: KeyframeId,
        point: MapPointId,
    ) -> Result<(), CovisibilityError> {
        let pts = self
            .points_of
            .get_mut(&keyframe)
            .ok_or(CovisibilityError::UnknownKeyframe(keyframe))?;
        match pts.binary_search(&point) {
            Ok(_) => return Ok(()),
            Err(pos) => pts.insert(pos, point),
        }
        let obs = self.observers.entry(point).or_default();
        for &other in obs.iter() {
            *self.shared.entry(keyframe).or_default().entry(other).or_insert(0) += 1;
            *self.shared.entry(other).or_default().entry(keyframe).or_insert(0) += 1;
        }
        obs.push(keyframe);
        Ok(())
    }

    /// Removes a keyframe (e.g. culled) and all its edges.
    pub fn remove_keyframe(&mut self, keyframe: KeyframeId) -> Result<(), CovisibilityError> {
        let pts =
            self.points_of.remove(&keyframe).ok_or(CovisibilityError::UnknownKeyframe(keyframe))?;
        for p in pts {
            if let Some(obs) = self.observers.get_mut(&p) {
                obs.retain(|&k| k != keyframe);
                if obs.is_empty() {
                    self.observers.remove(&p);
                }
            }
        }
        if let Some(edges) = self.shared.remove(&keyframe) {
            for other in edges.keys() {
                if let Some(e) = self.shared.get_mut(other) {
                    e.remove(&keyframe);
                }
            }
        }
        Ok(())
    }

    /// Map points both keyframes observe.
    pub fn shared_points(&self, a: KeyframeId, b: KeyframeId) -> u32 {
        self.shared.get(&a).and_then(|e| e.get(&b)).copied().unwrap_or(0)
    }

    /// Neighbours with at least `min_shared_points` shared points, heaviest first (ties by id).
    pub fn neighbours(&self, keyframe: KeyframeId) -> Vec<(KeyframeId, u32)> {
        let mut v: Vec<(KeyframeId, u32)> = self
            .shared
            .get(&keyframe)
            .map(|e| {
                e.iter()
                    .filter(|&(_, &w)| w > 0 && w >= self.min_shared_points)
                    .map(|(&k, &w)| (k, w))
                    .collect()
            })
            .unwrap_or_default();
        v.sort_unstable_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v
    }
}

impl Covisibility for CovisibilityGraph {
    fn best_covisible(&self, keyframe: KeyframeId, n: usize, out: &mut Vec<KeyframeId>) {
        out.extend(self.neighbours(keyframe).into_iter().take(n).map(|(k, _)| k));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_follow_shared_points_incrementally() {
        let mut g = CovisibilityGraph::new(1);
        g.add_keyframe(1, [10, 11, 12, 13]).expect("new");
        g.add_keyframe(2, [11, 12, 13, 14]).expect("new");
        g.add_keyframe(3, [13, 14]).expect("new");
        assert_eq!(g.shared_points(1, 2), 3);
        assert_eq!(g.shared_points(2, 3), 2);
        assert_eq!(g.shared_points(1, 3), 1);
        assert_eq!(g.neighbours(2), vec![(1, 3), (3, 2)]);
        g.add_observation(3, 12).expect("known");
        g.add_observation(3, 12).expect("idempotent");
        assert_eq!(g.shared_points(1, 3), 2);
        assert_eq!(g.add_keyframe(1, []), Err(CovisibilityError::DuplicateKeyframe(1)));
        g.remove_keyframe(1).expect("known");
        assert_eq!(g.shared_points(2, 1), 0);
        assert_eq!(g.neighbours(2), vec![(3, 3)]);
        assert_eq!(g.remove_keyframe(1), Err(CovisibilityError::UnknownKeyframe(1)));
        let mut out = Vec::new();
        g.best_covisible(3, 10, &mut out);
        assert_eq!(out, vec![2]);
    }

    #[test]
    fn light_edges_are_not_neighbours() {
        let mut g = CovisibilityGraph::new(15);
        g.add_keyframe(1, 0..20).expect("new");
        g.add_keyframe(2, 0..14).expect("new");
        g.add_keyframe(3, 0..15).expect("new");
        assert_eq!(g.neighbours(1), vec![(3, 15)]);
    }
}
