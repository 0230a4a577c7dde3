//! The backend-neutral half of storing an upload batch: what to write, computed from the batch
//! and what the store already holds, without SQL. A backend reads the two inputs inside its
//! write transaction (the session's known client ids, the map points of the batch's landmarks),
//! calls these functions and applies the [`BatchPlan`] in the same transaction.
//!
//! ```text
//! split_duplicates ─► wanted_landmarks ─► (backend: existing points) ─► BatchPlan::new
//!   dedupe by client id   landmark ids      local id → point id          ids, observations,
//!                                                                        new points, observer deltas
//! ```

use std::collections::{HashMap, HashSet};

use super::{StoreError, StoreResult};
use crate::model::{KeyframeId, NewKeyframe, PointId, PointSource};

/// A map point the batch creates.
#[derive(Debug, Clone, PartialEq)]
pub struct NewPoint {
    pub id: PointId,
    /// The client's landmark id (session-local).
    pub local_id: u64,
    /// Session frame.
    pub position: [f64; 3],
    /// Distinct batch keyframes observing it.
    pub observers: i64,
}

/// One keyframe to insert: its id and, per keypoint, the map point it observes.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeRow {
    pub id: KeyframeId,
    pub observations: Vec<Option<PointId>>,
    /// The distinct points among `observations` (for the covisibility graph).
    pub observed: Vec<PointId>,
}

/// Everything the batch writes besides the keyframes' own columns.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchPlan {
    /// Index-aligned with the fresh keyframes.
    pub keyframes: Vec<KeyframeRow>,
    pub new_points: Vec<NewPoint>,
    /// Stored points whose position the batch gives again (session frame): moved.
    pub moved_points: Vec<(PointId, [f64; 3])>,
    /// Stored points gaining observers: `(increment, points)`, by increment, points sorted.
    pub observer_increments: Vec<(i64, Vec<PointId>)>,
    /// The map's id counters after the batch.
    pub next_keyframe: i64,
    pub next_point: i64,
}

/// Keyframes whose client id the session already sent (stored, culled or dropped since) are
/// duplicates, not errors: `(fresh, duplicate client ids)`, both in upload order.
pub fn split_duplicates(
    keyframes: Vec<NewKeyframe>,
    known: &HashSet<String>,
) -> (Vec<NewKeyframe>, Vec<String>) {
    let mut fresh = Vec::with_capacity(keyframes.len());
    let mut duplicates = Vec::new();
    for kf in keyframes {
        if known.contains(&kf.client_id) {
            duplicates.push(kf.client_id);
        } else {
            fresh.push(kf);
        }
    }
    (fresh, duplicates)
}

/// The landmark ids the plan must resolve: those the batch gives positions for and those its
/// fresh keyframes observe, sorted and distinct.
pub fn wanted_landmarks(points: &[(u64, [f64; 3])], fresh: &[NewKeyframe]) -> Vec<u64> {
    let observed = fresh.iter().flat_map(|k| &k.points).filter_map(|p| match p {
        PointSource::Landmark(id) => Some(*id),
        _ => None,
    });
    let mut wanted: Vec<u64> = points.iter().map(|(id, _)| *id).chain(observed).collect();
    wanted.sort_unstable();
    wanted.dedup();
    wanted
}

impl BatchPlan {
    /// Plan `fresh` (and the batch's landmark `points`) given `existing`, the session's stored
    /// points by landmark id, and the map's id counters. New points get ids in landmark-id
    /// order, keyframes in upload order. A keyframe observing a landmark with no position
    /// (neither in the batch nor stored) is `invalid unknown_landmark`; running out of 2³² point
    /// ids is `conflict map_full`.
    pub fn new(
        fresh: &[NewKeyframe],
        points: &[(u64, [f64; 3])],
        mut existing: HashMap<u64, PointId>,
        mut next_keyframe: i64,
        mut next_point: i64,
    ) -> StoreResult<BatchPlan> {
        let positions: HashMap<u64, [f64; 3]> = points.iter().copied().collect();
        let mut moved_points: Vec<(PointId, [f64; 3])> = positions
            .iter()
            .filter_map(|(local, pos)| existing.get(local).map(|id| (*id, *pos)))
            .collect();
        moved_points.sort_unstable_by_key(|(id, _)| *id);
        let mut new_points = Vec::new();
        let mut new_index: HashMap<PointId, usize> = HashMap::new();
        let mut by_local: Vec<(&u64, &[f64; 3])> = positions.iter().collect();
        by_local.sort_unstable_by_key(|(k, _)| **k);
        for (local, position) in by_local {
            if existing.contains_key(local) {
                continue;
            }
            let id = PointId::try_from(next_point).map_err(|_| StoreError::Conflict {
                code: "map_full",
                message: "the map has used all 2^32 point ids".into(),
            })?;
            next_point += 1;
            existing.insert(*local, id);
            new_index.insert(id, new_points.len());
            new_points.push(NewPoint { id, local_id: *local, position: *position, observers: 0 });
        }

        let mut delta: HashMap<PointId, i64> = HashMap::new();
        let mut keyframes = Vec::with_capacity(fresh.len());
        for kf in fresh {
            let observations = kf
                .points
                .iter()
                .map(|p| match p {
                    PointSource::Landmark(local) => existing
                        .get(local)
                        .copied()
                        .map(Some)
                        .ok_or_else(|| unknown_landmark(&kf.client_id, *local)),
                    // Depth points stay in the keyframe row (see `PointSource::Depth`).
                    PointSource::None | PointSource::Depth(_) => Ok(None),
                })
                .collect::<StoreResult<Vec<_>>>()?;
            let mut observed: Vec<PointId> = observations.iter().flatten().copied().collect();
            observed.sort_unstable();
            observed.dedup();
            for id in &observed {
                match new_index.get(id) {
                    Some(&i) => new_points[i].observers += 1,
                    None => *delta.entry(*id).or_insert(0) += 1,
                }
            }
            keyframes.push(KeyframeRow { id: KeyframeId(next_keyframe), observations, observed });
            next_keyframe += 1;
        }
        let mut by_increment: HashMap<i64, Vec<PointId>> = HashMap::new();
        for (id, n) in delta {
            by_increment.entry(n).or_default().push(id);
        }
        let mut observer_increments: Vec<(i64, Vec<PointId>)> = by_increment.into_iter().collect();
        observer_increments.sort_unstable_by_key(|(n, _)| *n);
        for (_, ids) in &mut observer_increments {
            ids.sort_unstable();
        }
        Ok(BatchPlan {
            keyframes,
            new_points,
            moved_points,
            observer_increments,
            next_keyframe,
            next_point,
        })
    }
}

fn unknown_landmark(client_id: &str, local: u64) -> StoreError {
    StoreError::Invalid {
        code: "unknown_landmark",
        message: format!(
            "keyframe {client_id:?} observes landmark {local}, which has no position in this \
             batch's `points` nor in the session"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Camera, Pose};

    fn kf(client_id: &str, points: Vec<PointSource>) -> NewKeyframe {
        NewKeyframe {
            client_id: client_id.into(),
            timestamp: 0.0,
            pose: Pose::identity(),
            camera: Camera::pinhole(500.0, 500.0, 320.0, 240.0, 640, 480),
            keypoints: Vec::new(),
            descriptors: Vec::new(),
            points,
            bow: None,
            place: None,
        }
    }

    use PointSource::{Depth, Landmark, None as Bare};

    #[test]
    fn duplicates_are_split_off_in_order() {
        let known: HashSet<String> = ["b".to_string()].into();
        let (fresh, dup) =
            split_duplicates(vec![kf("a", vec![]), kf("b", vec![]), kf("c", vec![])], &known);
        let ids: Vec<&str> = fresh.iter().map(|k| k.client_id.as_str()).collect();
        assert_eq!((ids, dup), (vec!["a", "c"], vec!["b".to_string()]));
    }

    #[test]
    fn wanted_landmarks_are_the_positioned_and_the_observed_ones() {
        let fresh = [kf("a", vec![Landmark(9), Bare, Landmark(3), Depth(1.0)])];
        assert_eq!(wanted_landmarks(&[(5, [0.0; 3]), (3, [0.0; 3])], &fresh), vec![3, 5, 9]);
    }

    #[test]
    fn new_points_get_ids_in_landmark_order_and_exact_observer_counts() {
        let fresh = [
            kf("a", vec![Landmark(20), Landmark(10), Landmark(10), Landmark(7)]),
            kf("b", vec![Landmark(10), Bare]),
        ];
        let points = [(20, [2.0; 3]), (10, [1.0; 3]), (7, [0.5; 3])];
        // Landmark 7 is stored (point 3): a position for it moves it.
        let existing: HashMap<u64, PointId> = [(7, 3)].into();
        let Ok(plan) = BatchPlan::new(&fresh, &points, existing, 100, 50) else { panic!() };
        let new: Vec<(PointId, u64, i64)> =
            plan.new_points.iter().map(|p| (p.id, p.local_id, p.observers)).collect();
        assert_eq!(new, vec![(50, 10, 2), (51, 20, 1)], "10 seen twice by `a` counts once");
        assert_eq!(plan.moved_points, vec![(3, [0.5; 3])]);
        assert_eq!(plan.observer_increments, vec![(1, vec![3])]);
        assert_eq!(plan.keyframes[0].id, KeyframeId(100));
        assert_eq!(plan.keyframes[0].observations, vec![Some(51), Some(50), Some(50), Some(3)]);
        assert_eq!(plan.keyframes[0].observed, vec![3, 50, 51]);
        assert_eq!(plan.keyframes[1].observations, vec![Some(50), None]);
        assert_eq!((plan.next_keyframe, plan.next_point), (102, 52));
    }

    #[test]
    fn increments_are_grouped_by_count() {
        let fresh = [kf("a", vec![Landmark(1), Landmark(2)]), kf("b", vec![Landmark(1)])];
        let existing: HashMap<u64, PointId> = [(1, 11), (2, 12)].into();
        let Ok(plan) = BatchPlan::new(&fresh, &[], existing, 0, 0) else { panic!() };
        assert_eq!(plan.observer_increments, vec![(1, vec![12]), (2, vec![11])]);
        assert!(plan.new_points.is_empty() && plan.moved_points.is_empty());
    }

    #[test]
    fn an_unpositioned_landmark_and_an_exhausted_map_are_refused() {
        let fresh = [kf("a", vec![Landmark(4)])];
        let Err(e) = BatchPlan::new(&fresh, &[], HashMap::new(), 0, 0) else { panic!() };
        assert!(matches!(e, StoreError::Invalid { code: "unknown_landmark", .. }), "{e}");
        let full = i64::from(u32::MAX) + 1;
        let Err(e) = BatchPlan::new(&fresh, &[(4, [0.0; 3])], HashMap::new(), 0, full) else {
            panic!()
        };
        assert!(matches!(e, StoreError::Conflict { code: "map_full", .. }), "{e}");
    }
}
