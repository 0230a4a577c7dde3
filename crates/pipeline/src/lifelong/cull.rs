//! A cull pass: remove redundant keyframes one at a time, each check seeing the removals before it.
//!
//! The pass is a pure function of a [`CullView`]: it returns a [`CullPlan`] that the store
//! applies in one transaction. A **dry run** is the same call with the plan reported instead of
//! applied; the plan is identical either way, because planning never writes.

use std::collections::{BTreeMap, HashMap, HashSet};

use super::error::LifelongError;
use super::points::{ObserverCounts, PointSet};
use super::policy::CullPolicy;
use super::redundancy::measure_redundancy;
use super::view::{CullView, WitnessKey};
use crate::model::{KeyframeId, PointId};

/// Why a candidate keyframe stays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeepReason {
    /// It observes no map points (redundancy 0; it still serves retrieval).
    NoMapPoints,
    /// Fewer than the threshold share of its points are seen by enough other keyframes.
    NotRedundant,
    /// Redundant, but the last keyframe witnessing its place (or experience).
    LastWitness,
    /// Redundant, but it has no place and the policy does not cull unplaced keyframes.
    Unplaced,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CullDecision {
    Remove,
    Keep(KeepReason),
}

/// The pass's finding for one candidate, in the order checked.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeVerdict {
    pub keyframe: KeyframeId,
    /// Distinct map points of the keyframe.
    pub points: usize,
    /// Points seen by at least `min_other_observers` other keyframes *at the time of the check*.
    pub redundant_points: usize,
    /// `redundant_points / points` (0 without points).
    pub redundancy: f64,
    pub decision: CullDecision,
}

/// What a cull pass decided, to be applied in one transaction.
///
/// Applying it: delete the `remove` keyframes (rows, observations, postings), subtract each
/// `decrements` amount from the point's `observers`, then delete the `delete_points` rows. With
/// `min_point_observers` > 1 a deleted point may still be observed by remaining keyframes; the
/// adapter must clear those observations (with the default 1 it never is).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CullPlan {
    /// Keyframes to delete, in the order they were found redundant.
    pub remove: Vec<KeyframeId>,
    /// `(point, by how much its observer count falls)`, sorted by point.
    pub decrements: Vec<(PointId, u32)>,
    /// Points whose count falls below `min_point_observers`, sorted.
    pub delete_points: Vec<PointId>,
    /// One verdict per distinct candidate.
    pub report: Vec<KeyframeVerdict>,
}

impl CullPlan {
    pub fn is_empty(&self) -> bool {
        self.remove.is_empty()
    }
}

/// Counts as they will be after the removals planned so far.
struct Overlay<'a, V> {
    view: &'a V,
    decrements: BTreeMap<PointId, u32>,
    removed_witnesses: HashMap<WitnessKey, u32>,
}

impl<V: CullView> ObserverCounts for Overlay<'_, V> {
    fn observers(&self, point: PointId) -> u32 {
        let gone = self.decrements.get(&point).copied().unwrap_or(0);
        self.view.observers(point).saturating_sub(gone)
    }
}

impl<V: CullView> Overlay<'_, V> {
    fn remaining_witnesses(&self, key: &WitnessKey) -> u32 {
        let gone = self.removed_witnesses.get(key).copied().unwrap_or(0);
        self.view.witnesses(key).saturating_sub(gone)
    }

    fn remove(&mut self, points: &PointSet, key: Option<WitnessKey>) {
        for p in points.iter() {
            *self.decrements.entry(p).or_insert(0) += 1;
        }
        if let Some(key) = key {
            *self.removed_witnesses.entry(key).or_insert(0) += 1;
        }
    }
}

/// Check `candidates` in the given order (duplicates are checked once) and plan the removal of
/// each redundant one that is not the last witness of its place. Each check sees the effect of
/// the removals before it, so two keyframes that only make each other redundant are never both
/// removed.
///
/// Cost: O(Σ points of the candidates) count lookups. Fails, without a plan, if a candidate is
/// not in the view or the view's counts do not include a candidate's own observation.
pub fn plan_cull<V: CullView>(
    view: &V,
    candidates: &[KeyframeId],
    policy: &CullPolicy,
) -> Result<CullPlan, LifelongError> {
    policy.validate()?;
    let mut overlay =
        Overlay { view, decrements: BTreeMap::new(), removed_witnesses: HashMap::new() };
    let mut seen = HashSet::with_capacity(candidates.len());
    let mut plan = CullPlan::default();
    for &kf in candidates {
        if !seen.insert(kf) {
            continue;
        }
        let points = view.points_of(kf).ok_or(LifelongError::UnknownKeyframe(kf))?;
        if let Some(point) = points.iter().find(|&p| view.observers(p) == 0) {
            return Err(LifelongError::InconsistentCount { point, keyframe: kf });
        }
        let measured = measure_redundancy(&points, &overlay, policy);
        let witness = view.witness_of(kf);
        let decision = if measured.points == 0 {
            CullDecision::Keep(KeepReason::NoMapPoints)
        } else if !measured.is_redundant(policy) {
            CullDecision::Keep(KeepReason::NotRedundant)
        } else {
            match witness {
                None if !policy.cull_unplaced => CullDecision::Keep(KeepReason::Unplaced),
                Some(key) if overlay.remaining_witnesses(&key) <= 1 => {
                    CullDecision::Keep(KeepReason::LastWitness)
                }
                _ => CullDecision::Remove,
            }
        };
        if decision == CullDecision::Remove {
            overlay.remove(&points, witness);
            plan.remove.push(kf);
        }
        plan.report.push(KeyframeVerdict {
            keyframe: kf,
            points: measured.points,
            redundant_points: measured.redundant,
            redundancy: measured.fraction(),
            decision,
        });
    }
    plan.delete_points = overlay
        .decrements
        .keys()
        .copied()
        .filter(|&p| overlay.observers(p) < policy.min_point_observers)
        .collect();
    plan.decrements = overlay.decrements.into_iter().collect();
    Ok(plan)
}
