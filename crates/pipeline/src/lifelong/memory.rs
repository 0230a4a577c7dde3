//! An in-memory map implementing the culling view: the reference semantics the SQL adapter must
//! match (tests, property tests and `lifemap bench lifelong` use it).

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};

use super::cull::{CullPlan, plan_cull};
use super::error::LifelongError;
use super::points::{ObserverCounts, PointSet};
use super::policy::CullPolicy;
use super::view::{KeyframePoints, WitnessKey, Witnesses};
use crate::model::{KeyframeId, PointId};

#[derive(Debug, Clone, PartialEq)]
struct StoredKeyframe {
    points: PointSet,
    witness: Option<WitnessKey>,
}

/// Keyframes with their points and witness keys, and the incrementally maintained counts.
///
/// Invariants (checked by the property test): `observers[p]` is the number of keyframes whose
/// point set contains `p`; a point is stored iff it has an observer; `witnesses[k]` is the number
/// of keyframes with witness key `k`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InMemoryMap {
    keyframes: BTreeMap<KeyframeId, StoredKeyframe>,
    observers: HashMap<PointId, u32>,
    witnesses: HashMap<WitnessKey, u32>,
}

impl InMemoryMap {
    pub fn new() -> InMemoryMap {
        InMemoryMap::default()
    }

    pub fn keyframe_count(&self) -> usize {
        self.keyframes.len()
    }

    /// Map points with at least one observer.
    pub fn point_count(&self) -> usize {
        self.observers.len()
    }

    pub fn keyframe_ids(&self) -> impl Iterator<Item = KeyframeId> + '_ {
        self.keyframes.keys().copied()
    }

    pub fn contains(&self, kf: KeyframeId) -> bool {
        self.keyframes.contains_key(&kf)
    }

    /// The maintained observer counts.
    pub fn observer_table(&self) -> &HashMap<PointId, u32> {
        &self.observers
    }

    /// Observer counts recomputed from the observation lists (the invariant's other side).
    pub fn recount_observers(&self) -> HashMap<PointId, u32> {
        let mut counts = HashMap::new();
        for kf in self.keyframes.values() {
            for p in kf.points.iter() {
                *counts.entry(p).or_insert(0) += 1;
            }
        }
        counts
    }

    /// Witness counts recomputed from the keyframes.
    pub fn recount_witnesses(&self) -> HashMap<WitnessKey, u32> {
        let mut counts = HashMap::new();
        for key in self.keyframes.values().filter_map(|k| k.witness) {
            *counts.entry(key).or_insert(0) += 1;
        }
        counts
    }

    /// Store a keyframe: O(its points).
    pub fn add_keyframe(
        &mut self,
        kf: KeyframeId,
        points: PointSet,
        witness: Option<WitnessKey>,
    ) -> Result<(), LifelongError> {
        if self.keyframes.contains_key(&kf) {
            return Err(LifelongError::DuplicateKeyframe(kf));
        }
        for p in points.iter() {
            *self.observers.entry(p).or_insert(0) += 1;
        }
        if let Some(key) = witness {
            *self.witnesses.entry(key).or_insert(0) += 1;
        }
        self.keyframes.insert(kf, StoredKeyframe { points, witness });
        Ok(())
    }

    /// Delete a keyframe outright (e.g. its session was deleted), dropping points left without
    /// observers. Returns the dropped points, sorted.
    pub fn delete_keyframe(&mut self, kf: KeyframeId) -> Result<Vec<PointId>, LifelongError> {
        let stored = self.keyframes.remove(&kf).ok_or(LifelongError::UnknownKeyframe(kf))?;
        let mut dropped = Vec::new();
        for p in stored.points.iter() {
            if self.decrement(p, 1) == 0 {
                dropped.push(p);
            }
        }
        if let Some(key) = stored.witness {
            self.decrement_witness(&key);
        }
        Ok(dropped)
    }

    /// Plan a cull pass over `candidates`; apply it unless `dry_run`. The plan is the same either way.
    pub fn cull(
        &mut self,
        candidates: &[KeyframeId],
        policy: &CullPolicy,
        dry_run: bool,
    ) -> Result<CullPlan, LifelongError> {
        let plan = plan_cull(self, candidates, policy)?;
        if !dry_run {
            self.apply(&plan)?;
        }
        Ok(plan)
    }

    /// Apply a plan (as the store's single transaction would): all or nothing.
    pub fn apply(&mut self, plan: &CullPlan) -> Result<(), LifelongError> {
        if let Some(&kf) = plan.remove.iter().find(|kf| !self.keyframes.contains_key(kf)) {
            return Err(LifelongError::UnknownKeyframe(kf));
        }
        for kf in &plan.remove {
            if let Some(stored) = self.keyframes.remove(kf)
                && let Some(key) = stored.witness
            {
                self.decrement_witness(&key);
            }
        }
        for &(p, by) in &plan.decrements {
            self.decrement(p, by);
        }
        for &p in &plan.delete_points {
            if self.observers.remove(&p).is_some() {
                // Still observed (min_point_observers > 1): clear the remaining observations.
                for kf in self.keyframes.values_mut() {
                    kf.points.remove(p);
                }
            }
        }
        Ok(())
    }

    /// Lower a count, removing the entry at 0. Returns the new count.
    fn decrement(&mut self, p: PointId, by: u32) -> u32 {
        let left = self.observers.observers(p).saturating_sub(by);
        if left == 0 {
            self.observers.remove(&p);
        } else {
            self.observers.insert(p, left);
        }
        left
    }

    fn decrement_witness(&mut self, key: &WitnessKey) {
        match self.witnesses.get_mut(key) {
            Some(n) if *n > 1 => *n -= 1,
            _ => {
                self.witnesses.remove(key);
            }
        }
    }
}

impl ObserverCounts for InMemoryMap {
    fn observers(&self, point: PointId) -> u32 {
        self.observers.observers(point)
    }
}

impl KeyframePoints for InMemoryMap {
    fn points_of(&self, kf: KeyframeId) -> Option<Cow<'_, PointSet>> {
        self.keyframes.get(&kf).map(|k| Cow::Borrowed(&k.points))
    }
}

impl Witnesses for InMemoryMap {
    fn witness_of(&self, kf: KeyframeId) -> Option<WitnessKey> {
        self.keyframes.get(&kf).and_then(|k| k.witness)
    }

    fn witnesses(&self, key: &WitnessKey) -> u32 {
        self.witnesses.get(key).copied().unwrap_or(0)
    }
}
