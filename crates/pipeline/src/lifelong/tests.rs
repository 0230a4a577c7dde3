//! Known answers and property tests of the lifelong module.

use std::collections::HashMap;
use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use super::*;
use crate::fixtures::growth::{GrowthOptions, ReferenceLifelongMap, run_growth};
use crate::fixtures::patrol::{PatrolConfig, PatrolLoop};
use crate::geometry::Pose;
use crate::model::KeyframeId;
use crate::sim::Appearance;
use crate::sim::route::camera_mount;

fn kf(i: i64) -> KeyframeId {
    KeyframeId(i)
}

fn place(x: i32) -> WitnessKey {
    WitnessKey { place: PlaceKey { cell_x: x, cell_y: 0, heading_bin: 0 }, experience: None }
}

/// The textbook six keyframes, each at its own place except KF1..KF3, which share one.
fn textbook() -> InMemoryMap {
    let sets: [&[u32]; 6] = [
        &[1, 2, 3, 4, 5],
        &[2, 3, 4, 5, 6],
        &[3, 4, 5, 6],
        &[3, 4, 5, 6, 7],
        &[4, 5, 6, 7, 8],
        &[20, 21, 22, 23, 24],
    ];
    let places = [0, 1, 1, 1, 2, 3];
    let mut map = InMemoryMap::new();
    for (i, s) in sets.iter().enumerate() {
        map.add_keyframe(kf(i as i64), s.iter().copied().collect(), Some(place(places[i])))
            .unwrap();
    }
    map
}

#[test]
fn textbook_redundancies() {
    let map = textbook();
    let policy = CullPolicy::default();
    let r = |i| redundancy(&map.points_of(kf(i)).unwrap(), &map, &policy);
    assert_eq!(r(2), 1.0);
    assert_eq!(r(5), 0.0);
    assert_eq!(r(0), 0.6);
    assert_eq!(r(1), 0.8);
    assert_eq!(r(3), 0.8);
    assert_eq!(r(4), 0.6);
}

#[test]
fn textbook_pass_culls_only_kf2_and_keeps_every_point_observed() {
    let mut map = textbook();
    let all: Vec<KeyframeId> = (0..6).map(kf).collect();
    let plan = map.cull(&all, &CullPolicy::default(), false).unwrap();
    assert_eq!(plan.remove, vec![kf(2)]);
    assert_eq!(plan.decrements, vec![(3, 1), (4, 1), (5, 1), (6, 1)]);
    assert!(plan.delete_points.is_empty());
    let kept: Vec<KeyframeId> = map.keyframe_ids().collect();
    assert_eq!(kept, vec![kf(0), kf(1), kf(3), kf(4), kf(5)]);
    // After KF2 is gone KF3 is checked against the updated counts: 3 and 6 lost a witness.
    let v3 = &plan.report[3];
    assert_eq!(v3.keyframe, kf(3));
    assert!((v3.redundancy - 0.4).abs() < 1e-12);
    assert_eq!(v3.decision, CullDecision::Keep(KeepReason::NotRedundant));
    assert_eq!(plan.report[5].redundancy, 0.0);
    for p in (1..=8).chain(20..=24) {
        assert!(map.observers(p) >= 1, "point {p} lost its last observer");
    }
    assert_eq!(map.observer_table(), &map.recount_observers());
}

#[test]
fn dry_run_gives_the_same_plan_and_changes_nothing() {
    let mut map = textbook();
    let before = map.clone();
    let all: Vec<KeyframeId> = (0..6).map(kf).collect();
    let dry = map.cull(&all, &CullPolicy::default(), true).unwrap();
    assert_eq!(map, before);
    let real = map.cull(&all, &CullPolicy::default(), false).unwrap();
    assert_eq!(dry, real);
    assert_ne!(map, before);
}

#[test]
fn the_last_witness_of_a_place_is_never_culled() {
    // KF2 alone at its place: redundant, but kept.
    let mut map = textbook();
    let mut lonely = InMemoryMap::new();
    for i in 0..6 {
        let pts = map.points_of(kf(i)).unwrap().into_owned();
        lonely.add_keyframe(kf(i), pts, Some(place(i as i32))).unwrap();
    }
    let plan = lonely.cull(&[kf(2)], &CullPolicy::default(), false).unwrap();
    assert!(plan.remove.is_empty());
    assert_eq!(plan.report[0].decision, CullDecision::Keep(KeepReason::LastWitness));
    // Unplaced keyframes are kept unless the policy allows culling them.
    let mut unplaced = InMemoryMap::new();
    for i in 0..6 {
        let pts = map.points_of(kf(i)).unwrap().into_owned();
        unplaced.add_keyframe(kf(i), pts, None).unwrap();
    }
    let keep = unplaced.cull(&[kf(2)], &CullPolicy::default(), true).unwrap();
    assert_eq!(keep.report[0].decision, CullDecision::Keep(KeepReason::Unplaced));
    let policy = CullPolicy { cull_unplaced: true, ..CullPolicy::default() };
    assert_eq!(unplaced.cull(&[kf(2)], &policy, true).unwrap().remove, vec![kf(2)]);
    // Unknown candidates fail without a plan.
    assert!(matches!(
        map.cull(&[kf(9)], &CullPolicy::default(), false),
        Err(LifelongError::UnknownKeyframe(KeyframeId(9)))
    ));
}

#[test]
fn mutually_redundant_keyframes_are_not_both_removed() {
    // Five identical keyframes at one place: each is redundant (4 others), but once two are gone
    // the rest see only 2 others per point.
    let mut map = InMemoryMap::new();
    for i in 0..5 {
        map.add_keyframe(kf(i), (1..=10).collect(), Some(place(0))).unwrap();
    }
    let all: Vec<KeyframeId> = (0..5).map(kf).collect();
    let plan = map.cull(&all, &CullPolicy::default(), false).unwrap();
    assert_eq!(plan.remove, vec![kf(0), kf(1)]);
    assert_eq!(map.keyframe_count(), 3);
    assert!(plan.delete_points.is_empty());
}

#[test]
fn points_below_min_observers_are_deleted_and_detached() {
    // KF0 {1,2}, KF1..KF3 {1}: with min_other_observers 1, KF0 is redundant only if 2 is seen
    // by others — it is not; KF1 is (1 has 3 others). With min_point_observers 4, point 1 (3
    // observers after KF1 goes) is deleted and cleared from the remaining keyframes.
    let mut map = InMemoryMap::new();
    map.add_keyframe(kf(0), [1, 2].into_iter().collect(), Some(place(0))).unwrap();
    for i in 1..4 {
        map.add_keyframe(kf(i), [1].into_iter().collect(), Some(place(0))).unwrap();
    }
    let policy =
        CullPolicy { min_other_observers: 1, min_point_observers: 4, ..CullPolicy::default() };
    let plan = map.cull(&[kf(1)], &policy, false).unwrap();
    assert_eq!(plan.remove, vec![kf(1)]);
    assert_eq!(plan.delete_points, vec![1]);
    assert_eq!(map.observer_table(), &map.recount_observers());
    assert!(!map.points_of(kf(0)).unwrap().contains(1));
}

#[test]
fn bad_policies_and_corrupt_counts_are_rejected() {
    let map = textbook();
    for policy in [
        CullPolicy { redundancy_threshold: 0.0, ..CullPolicy::default() },
        CullPolicy { redundancy_threshold: f64::NAN, ..CullPolicy::default() },
        CullPolicy { min_point_observers: 0, ..CullPolicy::default() },
    ] {
        assert!(matches!(
            plan_cull(&map, &[kf(0)], &policy),
            Err(LifelongError::InvalidParameter(_))
        ));
    }
    struct Corrupt(InMemoryMap);
    impl ObserverCounts for Corrupt {
        fn observers(&self, p: u32) -> u32 {
            if p == 3 { 0 } else { self.0.observers(p) }
        }
    }
    impl KeyframePoints for Corrupt {
        fn points_of(&self, k: KeyframeId) -> Option<std::borrow::Cow<'_, PointSet>> {
            self.0.points_of(k)
        }
    }
    impl Witnesses for Corrupt {
        fn witness_of(&self, k: KeyframeId) -> Option<WitnessKey> {
            self.0.witness_of(k)
        }
        fn witnesses(&self, key: &WitnessKey) -> u32 {
            self.0.witnesses(key)
        }
    }
    assert!(matches!(
        plan_cull(&Corrupt(textbook()), &[kf(2)], &CullPolicy::default()),
        Err(LifelongError::InconsistentCount { point: 3, .. })
    ));
}

#[test]
fn point_sets_are_distinct_sorted_and_skip_no_point() {
    let s = PointSet::from_observations(&[Some(5), None, Some(0), Some(2), Some(5)]);
    assert_eq!(s.as_slice(), &[2, 5]);
}

#[derive(Debug, Clone)]
enum Op {
    Add(Vec<u32>, i32),
    Cull(Vec<usize>),
    Delete(usize),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => (proptest::collection::vec(1u32..40, 0..12), 0i32..4).prop_map(|(p, w)| Op::Add(p, w)),
        1 => proptest::collection::vec(0usize..64, 0..8).prop_map(Op::Cull),
        1 => (0usize..64).prop_map(Op::Delete),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn incremental_counts_equal_a_recount(ops in proptest::collection::vec(op(), 1..60),
                                          min_other in 1u32..4, min_point in 1u32..3) {
        let policy = CullPolicy { min_other_observers: min_other, min_point_observers: min_point,
                                  ..CullPolicy::default() };
        let mut map = InMemoryMap::new();
        let mut next = 0i64;
        for op in ops {
            let ids: Vec<KeyframeId> = map.keyframe_ids().collect();
            match op {
                Op::Add(points, w) => {
                    map.add_keyframe(kf(next), points.into_iter().collect(), Some(place(w))).unwrap();
                    next += 1;
                }
                Op::Cull(picks) if !ids.is_empty() => {
                    let candidates: Vec<KeyframeId> = picks.iter().map(|&i| ids[i % ids.len()]).collect();
                    let before: HashMap<WitnessKey, u32> = map.recount_witnesses();
                    let plan = map.cull(&candidates, &policy, false).unwrap();
                    // No place lost its last witness.
                    for key in before.keys() {
                        prop_assert!(map.witnesses(key) >= 1);
                    }
                    for p in &plan.delete_points {
                        prop_assert_eq!(map.observers(*p), 0);
                    }
                }
                Op::Delete(i) if !ids.is_empty() => {
                    map.delete_keyframe(ids[i % ids.len()]).unwrap();
                }
                _ => {}
            }
            prop_assert_eq!(map.observer_table(), &map.recount_observers());
            let witnesses: HashMap<WitnessKey, u32> = map.ids_witness_table();
            prop_assert_eq!(witnesses, map.recount_witnesses());
            prop_assert!(map.observer_table().values().all(|&c| c > 0));
        }
    }
}

impl InMemoryMap {
    /// The maintained witness counts of every key the map's keyframes carry.
    fn ids_witness_table(&self) -> HashMap<WitnessKey, u32> {
        self.recount_witnesses().keys().map(|k| (*k, self.witnesses(k))).collect()
    }
}

// ---------------------------------------------------------------- places

/// A camera at `(x, y)`, level, optical axis at floor heading `heading` (radians from +x).
fn camera_at(x: f64, y: f64, heading: f64) -> Pose {
    let forward = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::new(heading.sin(), -heading.cos(), 0.0),
        -Vector3::z(),
        Vector3::new(heading.cos(), heading.sin(), 0.0),
    ]));
    Isometry3::from_parts(
        Translation3::new(x, y, 1.0),
        UnitQuaternion::from_rotation_matrix(&forward),
    )
}

#[test]
fn place_keys_of_known_poses() {
    let g = PlaceGrid::default();
    let key = |x, y, h: f64| g.place_of(&camera_at(x, y, h.to_radians())).unwrap();
    assert_eq!(key(0.0, 0.0, 0.0), PlaceKey { cell_x: 0, cell_y: 0, heading_bin: 0 });
    assert_eq!(key(1.999, 3.9, 0.0).cell_x, 0);
    assert_eq!(key(2.0, 4.0, 0.0), PlaceKey { cell_x: 1, cell_y: 2, heading_bin: 0 });
    assert_eq!(key(-0.001, -2.0, 0.0), PlaceKey { cell_x: -1, cell_y: -1, heading_bin: 0 });
    // Bins are centred: 0 covers [-22.5°, 22.5°).
    assert_eq!(key(0.0, 0.0, -22.5).heading_bin, 0);
    assert_eq!(key(0.0, 0.0, 22.4).heading_bin, 0);
    assert_eq!(key(0.0, 0.0, 22.6).heading_bin, 1);
    assert_eq!(key(0.0, 0.0, 90.0).heading_bin, 2);
    assert_eq!(key(0.0, 0.0, 180.0).heading_bin, 4);
    assert_eq!(key(0.0, 0.0, -90.0).heading_bin, 6);
    assert_eq!(key(0.0, 0.0, 337.6).heading_bin, 0);
    assert_eq!(key(0.0, 0.0, -22.6).heading_bin, 7);
    // The sim's mount yaws the camera 60° left of travel: driving +x looks at 60° (bin 1),
    // driving −x at 240° (bin 5). This checks the heading comes from the optical axis, not the
    // camera's x axis or the robot base.
    let mount = camera_mount(1.0, 60f64.to_radians());
    let base_east = crate::geometry::se3::from_se2(5.0, 1.0, 0.0);
    let base_west = crate::geometry::se3::from_se2(5.0, 1.0, PI);
    assert_eq!(g.place_of(&(base_east * mount)).unwrap().heading_bin, 1);
    assert_eq!(g.place_of(&(base_west * mount)).unwrap().heading_bin, 5);
    let heading = |p: &Pose| camera_heading_deg(p);
    assert!((heading(&(base_east * mount)) - 60.0).abs() < 1e-9);
    // A camera looking straight down has no floor heading.
    let down = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 3.0),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
    );
    assert!(matches!(g.place_of(&down), Err(LifelongError::VerticalOpticalAxis)));
    assert!(matches!(
        g.place_of(&camera_at(f64::NAN, 0.0, 0.0)),
        Err(LifelongError::UnplaceablePosition { .. })
    ));
    assert!(PlaceGrid::new(0.0, 8).is_err() && PlaceGrid::new(2.0, 0).is_err());
    let _ = FRAC_PI_2;
}

fn camera_heading_deg(p: &Pose) -> f64 {
    place::camera_heading(&(p.rotation * Vector3::z())).unwrap().to_degrees()
}

// ---------------------------------------------------------------- novelty gate

/// Verifies iff the experience's label equals the keyframe's appearance label.
struct LabelVerifier<'a>(&'a HashMap<ExperienceId, &'static str>);

impl ExperienceVerifier<&'static str> for LabelVerifier<'_> {
    type Error = std::convert::Infallible;
    fn verifies(&self, label: &&'static str, e: &Experience) -> Result<Verification, Self::Error> {
        let verified = self.0.get(&e.id) == Some(label);
        Ok(Verification {
            verified,
            inliers: if verified { 80 } else { 3 },
            false_accept_probability: if verified { 1e-9 } else { 0.5 },
        })
    }
}

/// Run a "session" of `label` along 20 m of aisle (both directions) through the gate.
fn session(
    book: &mut ExperienceBook,
    labels: &mut HashMap<ExperienceId, &'static str>,
    next_kf: &mut i64,
    label: &'static str,
) -> (usize, usize) {
    let (grid, gate) = (PlaceGrid::default(), NoveltyGate::default());
    let (mut new, mut stored) = (0, 0);
    for heading in [0.0, PI] {
        for step in 0..40 {
            let pose = camera_at(0.5 * step as f64 + 0.25, 1.0, heading + 0.1);
            let place = grid.place_of(&pose).unwrap();
            let decision =
                match gate.decide(book.experiences_at(&place), &LabelVerifier(labels), &label) {
                    Ok(d) => d,
                    Err(never) => match never {},
                };
            new += usize::from(decision.adds_experience());
            stored += usize::from(decision.stores_keyframe());
            *next_kf += 1;
            if let Some(e) = book.record(place, KeyframeId(*next_kf), &decision)
                && decision.adds_experience()
            {
                labels.insert(e, label);
            }
        }
    }
    (new, stored)
}

#[test]
fn day_night_day_sessions_add_experiences_only_for_the_new_appearance() {
    let mut book = ExperienceBook::new();
    let mut labels = HashMap::new();
    let mut next = 0;
    // 20 m at 2 m cells, two headings: 20 places, one keyframe stored per place.
    assert_eq!(session(&mut book, &mut labels, &mut next, "day"), (20, 20));
    assert_eq!(book.place_count(), 20);
    // Same appearance again: nothing new, nothing stored.
    assert_eq!(session(&mut book, &mut labels, &mut next, "day"), (0, 0));
    // Night: the day experiences do not verify, one new experience per place visited.
    assert_eq!(session(&mut book, &mut labels, &mut next, "night"), (20, 20));
    assert_eq!(book.experience_count(), 40);
    // Day again: verified by the day experiences.
    assert_eq!(session(&mut book, &mut labels, &mut next, "day"), (0, 0));
    let h = stats::experiences_per_place(book.experiences_per_place());
    assert_eq!(h.buckets, vec![(2, 20)]);
}

#[test]
fn gate_needs_min_verified_and_extends_thin_experiences() {
    let labels: HashMap<ExperienceId, &'static str> =
        [(ExperienceId(1), "day"), (ExperienceId(2), "night"), (ExperienceId(3), "day")].into();
    let exps = |n: usize| -> Vec<Experience> {
        (1..=3)
            .map(|i| Experience {
                id: ExperienceId(i),
                keyframes: (0..n as i64).map(KeyframeId).collect(),
            })
            .collect()
    };
    let v = LabelVerifier(&labels);
    let decide =
        |policy: NoveltyPolicy, e: &[Experience], label: &'static str| match NoveltyGate::new(
            policy,
        )
        .unwrap()
        .decide(e, &v, &label)
        {
            Ok(d) => d,
            Err(never) => match never {},
        };
    let one = NoveltyPolicy::default();
    assert!(matches!(
        decide(one, &exps(1), "day"),
        NoveltyDecision::Revisit { experience: ExperienceId(1), .. }
    ));
    assert!(matches!(
        decide(one, &exps(1), "dusk"),
        NoveltyDecision::NewExperience { tried: 3, verified: 0 }
    ));
    assert_eq!(decide(one, &[], "day"), NoveltyDecision::NewPlace);
    // Churchill & Newman's N = 3: only two day experiences verify, so it is new.
    let three = NoveltyPolicy { min_verified: 3, ..one };
    assert!(matches!(
        decide(three, &exps(1), "day"),
        NoveltyDecision::NewExperience { tried: 3, verified: 2 }
    ));
    let two_kf = NoveltyPolicy { keyframes_per_experience: 2, ..one };
    let d = decide(two_kf, &exps(1), "night");
    assert!(matches!(d, NoveltyDecision::Extend { experience: ExperienceId(2), .. }));
    assert!(d.stores_keyframe() && !d.adds_experience());
    assert!(NoveltyGate::new(NoveltyPolicy { min_verified: 0, ..one }).is_err());
}

// ---------------------------------------------------------------- stats

#[test]
fn posting_histogram_uses_log2_buckets() {
    let h = stats::posting_lengths([0, 1, 2, 3, 4, 7, 8, 100]);
    let b: Vec<(u64, u64, u64)> = h.buckets.iter().map(|b| (b.lo, b.hi, b.count)).collect();
    assert_eq!(
        b,
        vec![
            (0, 0, 1),
            (1, 1, 1),
            (2, 3, 2),
            (4, 7, 2),
            (8, 15, 1),
            (16, 31, 0),
            (32, 63, 0),
            (64, 127, 1)
        ]
    );
    assert_eq!((h.lists, h.total, h.max), (8, 125, 100));
    let top = stats::posting_lengths([u64::MAX]);
    assert_eq!((top.buckets[0].lo, top.buckets[0].hi), (1 << 63, u64::MAX));
    assert!(stats::posting_lengths([]).buckets.is_empty());
}

#[test]
fn break_even_and_cost_fit() {
    let b = stats::break_even(stats::DEFAULT_QUERY_BUDGET_SECONDS, 2e-5).unwrap();
    assert!((b.keyframes - 10_000.0).abs() < 1e-6);
    assert!(stats::break_even(0.2, 0.0).is_err() && stats::break_even(f64::NAN, 1.0).is_err());
    let c = stats::cost_per_keyframe(&[(1000, 0.02), (2000, 0.04), (4000, 0.08)]).unwrap();
    assert!((c - 2e-5).abs() < 1e-15);
    assert!(stats::cost_per_keyframe(&[]).is_err());
}

#[test]
fn growth_curve_detects_a_bounded_map() {
    // 1 keyframe per metre for 300 m, then flat for 100 m.
    let samples: Vec<stats::GrowthSample> = (0..=400)
        .map(|d| stats::GrowthSample { distance_m: d as f64, keyframes: d.min(300) })
        .collect();
    let g = stats::keyframes_vs_distance(&samples, 50).unwrap();
    assert_eq!(g.samples.len(), 50);
    assert_eq!(g.samples.first().unwrap().distance_m, 0.0);
    assert_eq!(g.samples.last().unwrap().distance_m, 400.0);
    assert!((g.overall_per_metre - 0.75).abs() < 1e-12);
    assert_eq!(g.recent_per_metre, 0.0);
    let back = [samples[1], samples[0]];
    assert!(stats::keyframes_vs_distance(&back, 10).is_err());
}

#[test]
fn region_success_rates() {
    let a = |x, y, success| stats::RelocAttempt { x, y, success };
    let r = stats::region_success(
        &[a(1.0, 1.0, true), a(4.9, 0.1, false), a(5.0, 0.0, true), a(-0.1, 0.0, true)],
        5.0,
    )
    .unwrap();
    let cells: Vec<(i32, i32, u64, u64)> =
        r.iter().map(|c| (c.cell_x, c.cell_y, c.attempts, c.successes)).collect();
    assert_eq!(cells, vec![(-1, 0, 1, 1), (0, 0, 2, 1), (1, 0, 1, 1)]);
    assert_eq!(r[1].rate, 0.5);
    // Wilson interval of 1/2: [0.0945, 0.9055].
    assert!((r[1].rate_low - 0.0945).abs() < 1e-4 && (r[1].rate_high - 0.9055).abs() < 1e-4);
    let json = serde_json::to_string(&r).unwrap();
    assert!(json.contains("\"rate_low\""));
}

// ---------------------------------------------------------------- patrol and harness

#[test]
fn default_patrol_is_a_200_m_loop_with_half_metre_keyframes() {
    let patrol = PatrolLoop::new(&PatrolConfig::default()).unwrap();
    assert!((patrol.lap_length() - 200.0).abs() < 2.0, "{}", patrol.lap_length());
    assert_eq!(patrol.sim_config().route.keyframe_spacing, 0.5);
    assert_eq!(patrol.appearance_of(0), Appearance::Day);
    assert_eq!(patrol.appearance_of(1), Appearance::Night);
    assert_eq!(patrol.appearance_of(2), Appearance::Day);
}

#[test]
fn patrol_laps_share_the_map_frame() {
    let patrol = PatrolLoop::new(&PatrolConfig::small()).unwrap();
    let (a, b) = (patrol.lap(0).unwrap(), patrol.lap(1).unwrap());
    assert_eq!(a.appearance, Appearance::Day);
    assert_eq!(b.appearance, Appearance::Night);
    assert_eq!(a.map_poses.len(), b.map_poses.len());
    for (k, (pa, pb)) in a
        .session
        .keyframes
        .iter()
        .zip(&a.map_poses)
        .zip(&b.map_poses)
        .map(|((k, a), b)| (k, (a, b)))
    {
        // Drift-free, same start: identical poses lap to lap, and reported == map pose.
        assert!((pa.translation.vector - pb.translation.vector).norm() < 1e-9);
        assert!((k.pose.translation.vector - pa.translation.vector).norm() < 1e-9);
    }
    // The first keyframe is the camera mount at the dock.
    let first = a.map_poses[0];
    assert!((first.translation.vector - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-9);
}

#[test]
fn oracle_growth_stops_after_one_lap_per_appearance() {
    let patrol = PatrolLoop::new(&PatrolConfig::small()).unwrap();
    let mut map = ReferenceLifelongMap::new(
        PlaceGrid::default(),
        NoveltyGate::default(),
        CullPolicy::default(),
    );
    let options = GrowthOptions { laps: 4, relocalize_every: 5, ..GrowthOptions::default() };
    let report = run_growth(&patrol, &mut map, &options).unwrap();
    let stored: Vec<u64> = report.laps.iter().map(|l| l.stored).collect();
    let places = report.laps[0].size_after.places;
    assert!(places > 10, "{places}");
    // Lap 0 (day) stores one keyframe per place, lap 1 (night) one per place, then nothing.
    assert_eq!(report.laps[0].new_experiences, places);
    assert_eq!(report.laps[1].new_experiences, places);
    assert_eq!(&stored[2..], &[0, 0]);
    assert_eq!(report.laps[3].size_after, report.laps[1].size_after);
    assert_eq!(report.laps[3].size_after.experiences, 2 * places);
    // With the oracle every relocalization from lap 2 on succeeds. In lap 1 (the first night)
    // only those at a place this lap already taught its night experience do.
    let first_night = &report.laps[1];
    assert!(first_night.reloc_successes < first_night.reloc_attempts, "{first_night:?}");
    for l in &report.laps[2..] {
        assert_eq!(l.reloc_successes, l.reloc_attempts);
        assert!(l.reloc_attempts > 0);
    }
    assert_eq!(report.growth.recent_per_metre, 0.0);
    assert_eq!(report.experiences_per_place.buckets, vec![(2, places)]);
    assert_eq!(map.map().observer_table(), &map.map().recount_observers());
    serde_json::to_string(&report).unwrap();
}
