//! Merge tests: synthetic known answers (consensus, alignment) and the warehouse simulator
//! (drifting sessions, aliased racks, injected false closures, a foreign building).

use std::sync::OnceLock;

use super::*;
use crate::estimation::SplitMix64;
use crate::fixtures::merge::{SimMerge, sim_merge, train_vocabulary};
use crate::geometry::{Pose, se3};
use crate::model::{KeyframeId, SessionId};
use crate::reloc::RelocConfig;
use crate::sim::{Appearance, SimConfig, SimOutput, simulate};
use crate::vocab::{TrainParams, Vocabulary};

struct Fixture {
    sim: SimOutput,
    vocab: Vocabulary,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let mut config = SimConfig::small();
        config.route.laps = 2;
        config.sessions = vec![Appearance::Day, Appearance::Day, Appearance::PalletsMoved];
        config.queries.count = 0;
        let sim = simulate(&config).expect("simulates");
        let vocab = train_vocabulary(
            &sim.sessions[0],
            &TrainParams { branching: 10, depth: 4, ..TrainParams::default() },
        )
        .expect("trains");
        Fixture { sim, vocab }
    })
}

fn map_role() -> SessionRole {
    SessionRole::InMap { t_map_session: Pose::identity() }
}

fn build(merge: &[usize]) -> SimMerge {
    let f = fixture();
    let mut sessions = vec![(&f.sim.sessions[0], SessionId(0), map_role())];
    for &s in merge {
        sessions.push((&f.sim.sessions[s], SessionId(s as i64), SessionRole::ToMerge));
    }
    sim_merge(&sessions, f.vocab.clone(), RelocConfig::default(), f.sim.config.observation.camera)
        .expect("builds")
}

/// Adds `fraction × verified` false closures at wrong places (true positions > 3 m apart), as an
/// aliased rack would produce: the camera placed exactly at the wrong keyframe. Alternates
/// inter-session (merged session → map session 0) and intra-session (any session → its own
/// earlier path). Returns how many were added.
fn inject_false_closures(
    m: &SimMerge,
    closures: &mut ClosureSet,
    fraction: f64,
    seed: u64,
) -> usize {
    let truth = m.input.ground_truth.as_ref().expect("simulated input has ground truth");
    let position = |id: KeyframeId| truth.get(&id).map(|t| t.translation.vector);
    let far_apart = |a: KeyframeId, b: KeyframeId| match (position(a), position(b)) {
        (Some(p), Some(q)) => (p - q).norm() > 3.0,
        _ => false,
    };
    let mut rng = SplitMix64::new(seed);
    let wanted = (fraction * closures.closures.len() as f64).ceil() as usize;
    let map = &m.input.sessions[0];
    let mut added = 0;
    while added < wanted {
        let inter = added % 2 == 0;
        let query_session = if inter {
            &m.input.sessions[1 + rng.below(m.input.sessions.len() - 1)]
        } else {
            &m.input.sessions[rng.below(m.input.sessions.len())]
        };
        let q = rng.below(query_session.keyframes.len());
        let query = query_session.keyframes[q];
        let (target, kind) = if inter {
            (map, ClosureKind::InterSession)
        } else {
            (query_session, ClosureKind::IntraSession)
        };
        let limit = if inter { target.keyframes.len() } else { q };
        if limit == 0 {
            continue;
        }
        let matched = target.keyframes[rng.below(limit)];
        if !far_apart(query.id, matched.id) {
            continue;
        }
        let wobble = se3::exp(&nalgebra::Vector6::new(
            0.05 * rng.normal(),
            0.05 * rng.normal(),
            0.0,
            0.0,
            0.0,
            0.02 * rng.normal(),
        ));
        closures.closures.push(Closure {
            kind,
            query_session: query_session.id,
            query: query.id,
            matched: matched.id,
            t_target_camera: matched.t_session_camera * wobble,
            inliers: 60,
            false_accept_probability: 1e-9,
        });
        added += 1;
    }
    added
}

/// Per keyframe of the outcome (in order): error to the truth after one rigid alignment.
fn errors(m: &SimMerge, out: &MergeOutcome) -> Vec<f64> {
    let truth = m.input.ground_truth.as_ref().expect("ground truth");
    let est: Vec<_> = out
        .keyframes
        .iter()
        .map(|k| nalgebra::Point3::from(k.t_map_camera.translation.vector))
        .collect();
    let gt: Vec<_> = out
        .keyframes
        .iter()
        .map(|k| nalgebra::Point3::from(truth[&k.id].translation.vector))
        .collect();
    aligned_errors(&est, &gt).expect("enough keyframes")
}

/// The simulator test for `merged` sessions merged into session 0.
fn check_merge_with_false_closures(merged: &[usize]) {
    let m = build(merged);
    let config = MergeConfig::default();
    let clean = search_closures(&m.input, &m.finder, &config, &mut |_| {}).expect("search");
    let mut corrupted = clean.clone();
    let injected = inject_false_closures(&m, &mut corrupted, 0.10, 7);
    assert!(injected * 10 >= clean.closures.len() && injected > 5, "{injected}");

    let reference = merge_with_closures(&m.input, &clean, &config, &mut |_| {}).expect("merges");
    let out = merge_with_closures(&m.input, &corrupted, &config, &mut |_| {}).expect("merges");
    let r = &out.report;
    for s in &r.sessions[1..] {
        assert_eq!(s.status, SessionStatus::Merged, "{s:?}");
        assert!(s.consensus_support >= 3);
    }
    // Every injected closure is rejected: the graph uses exactly the clean set.
    assert_eq!(r.closures.used, reference.report.closures.used);
    assert_eq!(
        r.closures.rejected_by_consistency,
        reference.report.closures.rejected_by_consistency + injected
    );
    let ate = r.ate.expect("ground truth supplied");
    println!(
        "merge {merged:?}: injected {injected}, closures {:?}, ATE {:?}, seams {:?}",
        r.closures,
        ate,
        r.sessions.iter().map(|s| s.seam.map(|g| (g.before_m, g.after_m))).collect::<Vec<_>>()
    );
    assert!(ate.merged_m * 5.0 <= ate.unmerged_m, "{ate:?}");
    assert!(ate.merged_m < 0.1, "{ate:?}");
    // Never folds: no keyframe ends up 0.5 m from the truth, nor 0.5 m worse than without the
    // false closures.
    let (with, without) = (errors(&m, &out), errors(&m, &reference));
    for (a, b) in with.iter().zip(&without) {
        assert!(*a < 0.5 && *a < b + 0.5, "error {a} m (without false closures {b} m)");
    }
    let graph = r.graph.as_ref().expect("solved");
    assert!(graph.converged && graph.cost_after < graph.cost_before);
    assert!(r.sessions.iter().all(|s| s.seam.is_none_or(|g| g.after_m < g.before_m)));
}

#[test]
fn two_drifting_sessions_merge_despite_false_closures() {
    check_merge_with_false_closures(&[1]);
}

#[test]
fn three_drifting_sessions_merge_despite_false_closures() {
    check_merge_with_false_closures(&[1, 2]);
}

#[test]
fn session_from_another_building_stays_unconnected_and_unmoved() {
    let f = fixture();
    let mut other = SimConfig::small();
    other.seed = 99;
    other.sessions = vec![Appearance::Day];
    other.queries.count = 0;
    let other = simulate(&other).expect("simulates");
    let m = sim_merge(
        &[
            (&f.sim.sessions[0], SessionId(0), map_role()),
            (&other.sessions[0], SessionId(7), SessionRole::ToMerge),
        ],
        f.vocab.clone(),
        RelocConfig::default(),
        f.sim.config.observation.camera,
    )
    .expect("builds");
    let mut progress = Vec::new();
    let out =
        merge_sessions(&m.input, &m.finder, &MergeConfig::default(), &mut |p| progress.push(p))
            .expect("merges");
    let report = &out.report.sessions[1];
    assert!(matches!(report.status, SessionStatus::Unconnected { .. }), "{report:?}");
    assert!(out.keyframes.iter().all(|k| k.session != SessionId(7)));
    assert!(out.sessions.iter().all(|s| s.session != SessionId(7)));
    assert!(report.alignment.is_none() && report.t_map_session_after.is_none());
    assert!(progress.windows(2).all(|w| w[0] <= w[1]));
    assert!(progress.first().is_some_and(|p| *p >= 0.0) && progress.last() == Some(&1.0));
    let json = serde_json::to_value(&out.report).expect("serializes");
    assert_eq!(json["sessions"][1]["status"]["state"], "unconnected");
}

/// A straight corridor: session 0 in the map frame, session 1 the same path in a frame moved by
/// a known `T_map←session`; closures are exact unless said otherwise.
fn corridor(t_map_session: &Pose) -> (MergeInput, Vec<MergeKeyframe>) {
    let path = |s: i64| -> Vec<MergeKeyframe> {
        (0..30)
            .map(|i| MergeKeyframe {
                id: KeyframeId((s << 32) | i),
                t_session_camera: se3::from_se2(0.5 * i as f64, 0.0, 0.0),
            })
            .collect()
    };
    let s1 = path(1);
    let input = MergeInput {
        sessions: vec![
            MergeSession { id: SessionId(0), role: map_role(), keyframes: path(0) },
            MergeSession {
                id: SessionId(1),
                role: SessionRole::ToMerge,
                keyframes: s1
                    .iter()
                    .map(|k| MergeKeyframe {
                        id: k.id,
                        t_session_camera: t_map_session.inverse() * k.t_session_camera,
                    })
                    .collect(),
            },
        ],
        ground_truth: None,
    };
    (input, s1)
}

fn inter(query: i64, matched: i64, t_map_camera: Pose) -> Closure {
    Closure {
        kind: ClosureKind::InterSession,
        query_session: SessionId(1),
        query: KeyframeId((1 << 32) | query),
        matched: KeyframeId(matched),
        t_target_camera: t_map_camera,
        inliers: 80,
        false_accept_probability: 1e-12,
    }
}

#[test]
fn consensus_rejects_a_single_aliased_closure() {
    let t = se3::from_se2(3.0, -2.0, 0.4);
    let (input, truth) = corridor(&t);
    let true_pose = |i: usize| truth[i].t_session_camera;
    // One bay (1.2 m) along the aisle: the aliased rack's copy.
    let aliased = se3::from_se2(1.2, 0.0, 0.0);
    let config = MergeConfig { intra_session: IntraSessionLoops::None, ..MergeConfig::default() };

    // Alone, an aliased closure connects nothing.
    let lone =
        ClosureSet { closures: vec![inter(10, 10, aliased * true_pose(10))], ..Default::default() };
    let out = merge_with_closures(&input, &lone, &config, &mut |_| {}).expect("runs");
    assert!(matches!(out.report.sessions[1].status, SessionStatus::Unconnected { .. }));
    assert_eq!(out.report.closures.rejected_by_consistency, 1);
    assert!(out.keyframes.iter().all(|k| k.session == SessionId(0)));

    // Among six true closures it is rejected; the alignment is the known answer.
    let mut closures: Vec<Closure> = [4usize, 8, 12, 16, 20, 24]
        .iter()
        .map(|&i| inter(i as i64, i as i64, true_pose(i)))
        .collect();
    closures.push(inter(14, 14, aliased * true_pose(14)));
    let set = ClosureSet { closures, ..Default::default() };
    let out = merge_with_closures(&input, &set, &config, &mut |_| {}).expect("runs");
    let r = &out.report;
    assert_eq!(r.sessions[1].status, SessionStatus::Merged);
    assert_eq!((r.closures.used, r.closures.rejected_by_consistency), (6, 1));
    assert_eq!(r.sessions[1].consensus_support, 6);
    let moved = out.sessions.iter().find(|s| s.session == SessionId(1)).expect("merged");
    let (rot, dist) = se3::pose_error(&moved.t_map_session, &t);
    assert!(rot < 1e-6 && dist < 1e-6, "{rot} {dist}");
    for k in out.keyframes.iter().filter(|k| k.session == SessionId(1)) {
        let i = (k.id.0 & 0xffff_ffff) as usize;
        let (rot, dist) = se3::pose_error(&k.t_map_camera, &true_pose(i));
        assert!(rot < 1e-6 && dist < 1e-6);
        // Points move with their keyframe: a point 2 m in front of the camera.
        let p = k.t_session_camera * nalgebra::Point3::new(0.0, 0.0, 2.0);
        let expected = true_pose(i) * nalgebra::Point3::new(0.0, 0.0, 2.0);
        assert!((k.point_transform() * p - expected).norm() < 1e-6);
    }

    // Two agreeing closures are not a consensus (3 required).
    let two = ClosureSet {
        closures: vec![inter(4, 4, true_pose(4)), inter(8, 8, true_pose(8))],
        ..Default::default()
    };
    let out = merge_with_closures(&input, &two, &config, &mut |_| {}).expect("runs");
    assert!(matches!(out.report.sessions[1].status, SessionStatus::Unconnected { .. }));
}

#[test]
fn invalid_inputs_are_typed_errors() {
    let (mut input, _) = corridor(&Pose::identity());
    let empty = ClosureSet::default();
    let config = MergeConfig::default();
    let mut no_map = input.clone();
    no_map.sessions.remove(0);
    assert!(matches!(
        merge_with_closures(&no_map, &empty, &config, &mut |_| {}),
        Err(MergeError::NoMapSession)
    ));
    let duplicate = input.sessions[0].keyframes[3];
    input.sessions[1].keyframes.push(duplicate);
    assert!(matches!(
        merge_with_closures(&input, &empty, &config, &mut |_| {}),
        Err(MergeError::DuplicateKeyframe(_))
    ));
    let bad = MergeConfig { dcs_phi: f64::NAN, ..MergeConfig::default() };
    assert!(matches!(bad.validate(), Err(MergeError::InvalidConfig(_))));
}

/// A *consistent* run of false closures (an aisle matched to its aliased copy one bay along)
/// passes consensus as a cluster of its own; the graph's DCS kernel must switch it off.
#[test]
fn consistent_false_run_is_down_weighted_by_the_graph() {
    let m = build(&[1]);
    let config = MergeConfig::default();
    let clean = search_closures(&m.input, &m.finder, &config, &mut |_| {}).expect("search");
    let reference = merge_with_closures(&m.input, &clean, &config, &mut |_| {}).expect("merges");
    let shift = se3::from_se2(1.2, 0.0, 0.0);
    let mut corrupted = clean.clone();
    let map = &m.input.sessions[0];
    let run: Vec<&KeyframeUpdate> =
        reference.keyframes.iter().filter(|k| k.session == SessionId(1)).skip(60).take(6).collect();
    for k in &run {
        corrupted.closures.push(Closure {
            kind: ClosureKind::InterSession,
            query_session: SessionId(1),
            query: k.id,
            matched: map.keyframes[0].id,
            t_target_camera: shift * k.t_map_camera,
            inliers: 60,
            false_accept_probability: 1e-9,
        });
    }
    let out = merge_with_closures(&m.input, &corrupted, &config, &mut |_| {}).expect("merges");
    let graph = out.report.graph.as_ref().expect("solved");
    let switched_off =
        graph.loops_down_weighted.iter().filter(|l| run.iter().any(|k| k.id.0 == l.to)).count();
    let (with, without) = (errors(&m, &out), errors(&m, &reference));
    let worst = with.iter().zip(&without).map(|(a, b)| a - b).fold(f64::MIN, f64::max);
    assert_eq!(out.report.closures.used, reference.report.closures.used + run.len());
    assert_eq!(switched_off, run.len());
    assert!(worst < 0.5, "{worst}");
    assert!(with.iter().all(|e| *e < 0.5));
}

/// `AllKeyframes` holds the map-frame session still; only the merged session bends.
#[test]
fn all_keyframes_gauge_keeps_the_map_session_fixed() {
    let t = se3::from_se2(-1.0, 4.0, -0.3);
    let (mut input, truth) = corridor(&t);
    // Session 1's odometry reads 3 % long: its far end is 0.45 m off before the solve.
    for k in input.sessions[1].keyframes.iter_mut() {
        let mut p = t * k.t_session_camera;
        p.translation.vector *= 1.03;
        k.t_session_camera = t.inverse() * p;
    }
    let closures: Vec<Closure> =
        (0..30).step_by(3).map(|i| inter(i as i64, i as i64, truth[i].t_session_camera)).collect();
    let set = ClosureSet { closures, ..Default::default() };
    let config = MergeConfig {
        gauge: GaugePolicy::AllKeyframes,
        intra_session: IntraSessionLoops::None,
        ..MergeConfig::default()
    };
    let out = merge_with_closures(&input, &set, &config, &mut |_| {}).expect("merges");
    assert_eq!(out.report.sessions[1].status, SessionStatus::Merged);
    let (mut worst_before, mut worst_after) = (0.0f64, 0.0f64);
    for k in &out.keyframes {
        let i = (k.id.0 & 0xffff_ffff) as usize;
        let error = |p: &Pose| se3::pose_error(p, &truth[i].t_session_camera).1;
        if k.session == SessionId(0) {
            assert!(error(&k.t_map_camera) < 1e-3, "map keyframe {i} moved");
        } else {
            worst_before = worst_before.max(error(&k.t_map_camera_before));
            worst_after = worst_after.max(error(&k.t_map_camera));
        }
    }
    // Biased odometry (1σ per step, always the same sign) against 5 cm loop closures: the
    // least-squares compromise leaves ~9 cm at the ends (23 cm by the consensus alignment alone).
    assert!(worst_after < 0.1 && worst_after * 2.0 < worst_before, "{worst_before} {worst_after}");
}

/// The lead's write-back rule end to end: move every map point with its reference keyframe
/// (`point_transform`), rebuild the map in the one map frame, and relocalize an unmerged
/// session's keyframes in it: the answers agree with the truth once the map's single rigid
/// offset from the world is removed.
#[test]
fn merged_map_relocalizes_other_sessions_in_one_frame() {
    use crate::reloc::{InMemoryMap, KeyframeInput, Query, RelocStatus, Relocalizer};
    use crate::reloc::{keyframe_id, point_id};
    use crate::retrieval::Scoring;
    let f = fixture();
    let m = build(&[1]);
    let config = MergeConfig::default();
    let out = merge_sessions(&m.input, &m.finder, &config, &mut |_| {}).expect("merges");
    let updates: std::collections::HashMap<KeyframeId, &KeyframeUpdate> =
        out.keyframes.iter().map(|k| (k.id, k)).collect();
    let reloc = RelocConfig::default();
    let mut map = InMemoryMap::new(reloc.levels_up);
    for s in [0usize, 1] {
        let sim = &f.sim.sessions[s];
        let handle = map.add_session(Some(Pose::identity()));
        for p in &sim.points {
            let reference = updates[&keyframe_id(s, p.first_keyframe)];
            map.add_point(handle, point_id(s, p.id), reference.point_transform() * p.position)
                .expect("adds point");
        }
        for (i, kf) in sim.keyframes.iter().enumerate() {
            map.add_keyframe(
                handle,
                KeyframeInput {
                    id: keyframe_id(s, i),
                    t_session_keyframe: updates[&keyframe_id(s, i)].t_map_camera,
                    keypoints: kf.keypoints.clone(),
                    descriptors: kf.descriptors.clone(),
                    points: kf.landmarks.iter().map(|l| l.map(|p| point_id(s, p))).collect(),
                },
                &f.vocab,
            )
            .expect("adds keyframe");
        }
    }
    // Both sessions' points of the same world landmark now coincide (the write-back rule).
    let spread = same_landmark_spread(&f.sim, &updates);
    println!(
        "cross-session same-landmark distance: n {} p50 {:.3} p99 {:.3}",
        spread.len(),
        spread[spread.len() / 2],
        spread[spread.len() * 99 / 100]
    );
    assert!(spread.len() > 1000 && spread[spread.len() * 99 / 100] < 0.2);
    let index = map.build_index(Scoring::L1).expect("index");
    let relocalizer = Relocalizer::new(reloc).expect("config");
    // The merged map's one rigid offset from the world.
    let truth = m.input.ground_truth.as_ref().expect("ground truth");
    let est: Vec<_> = out
        .keyframes
        .iter()
        .map(|k| nalgebra::Point3::from(k.t_map_camera.translation.vector))
        .collect();
    let gt: Vec<_> = out
        .keyframes
        .iter()
        .map(|k| nalgebra::Point3::from(truth[&k.id].translation.vector))
        .collect();
    let (r, t) = rigid_alignment(&est, &gt).expect("aligns");
    let (mut localized, mut errors) = (0, Vec::new());
    let queries: Vec<_> = f.sim.sessions[2].keyframes.iter().step_by(4).collect();
    for q in &queries {
        let query = Query {
            camera: q.camera,
            keypoints: &q.keypoints,
            descriptors: &q.descriptors,
            prior: None,
        };
        let o = relocalizer.relocalize(&map, &index, &f.vocab, &query).expect("valid query");
        if let (RelocStatus::Localized, Some(pose)) = (o.status, o.pose) {
            localized += 1;
            let p = r * pose.translation.vector + t;
            errors.push((p - q.ground_truth.translation.vector).norm());
        }
    }
    errors.sort_by(f64::total_cmp);
    println!("localized {localized}/{} errors {errors:?}", queries.len());
    // Ambiguous answers grow with two sessions of an aliased template in the map (see REPORT);
    // what matters here is that every answer is in the one frame.
    assert!(localized * 3 >= queries.len(), "{localized}/{}", queries.len());
    assert!(errors.last().is_some_and(|e| *e < 0.3), "{errors:?}");
}

/// Sorted distances between session 0's and session 1's map points of the same world landmark
/// after moving each with its reference keyframe.
fn same_landmark_spread(
    sim: &SimOutput,
    updates: &std::collections::HashMap<KeyframeId, &KeyframeUpdate>,
) -> Vec<f64> {
    use crate::reloc::keyframe_id;
    let mut by_landmark: std::collections::HashMap<u32, [Vec<nalgebra::Point3<f64>>; 2]> =
        Default::default();
    for s in [0usize, 1] {
        for p in &sim.sessions[s].points {
            let reference = updates[&keyframe_id(s, p.first_keyframe)];
            by_landmark.entry(p.landmark.0).or_default()[s]
                .push(reference.point_transform() * p.position);
        }
    }
    let mut d: Vec<f64> = by_landmark
        .values()
        .flat_map(|[a, b]| a.iter().flat_map(move |p| b.iter().map(move |q| (p - q).norm())))
        .collect();
    d.sort_by(f64::total_cmp);
    d
}

/// A session whose odometry turned 0.2°/m (the simulator's heading bias) along a 40 m corridor
/// ends metres off; exact closures every metre pull all of it in (known answer: the truth).
#[test]
fn metres_of_drift_are_pulled_in_by_exact_closures() {
    let truth = |i: usize| se3::from_se2(0.5 * i as f64, 0.0, 0.0);
    let n = 80;
    let map: Vec<MergeKeyframe> = (0..n)
        .map(|i| MergeKeyframe { id: KeyframeId(i as i64), t_session_camera: truth(i) })
        .collect();
    // Odometry: each 0.5 m step turns by 0.1° more than it did.
    let mut drifted = Vec::with_capacity(n);
    let mut pose = truth(0);
    for i in 0..n {
        if i > 0 {
            pose *= se3::from_se2(0.5, 0.0, 0.1f64.to_radians());
        }
        drifted
            .push(MergeKeyframe { id: KeyframeId((1 << 32) | i as i64), t_session_camera: pose });
    }
    let end_gap = (drifted[n - 1].t_session_camera.translation.vector
        - truth(n - 1).translation.vector)
        .norm();
    assert!(end_gap > 2.0, "the odometry must drift metres ({end_gap:.2} m)");
    let input = MergeInput {
        sessions: vec![
            MergeSession { id: SessionId(0), role: map_role(), keyframes: map },
            MergeSession { id: SessionId(1), role: SessionRole::ToMerge, keyframes: drifted },
        ],
        ground_truth: None,
    };
    let closures = (0..n).step_by(2).map(|i| inter(i as i64, i as i64, truth(i))).collect();
    let set = ClosureSet { closures, ..Default::default() };
    // The map session is exact and held (otherwise both odometries share the correction).
    let config = MergeConfig {
        intra_session: IntraSessionLoops::None,
        gauge: GaugePolicy::AllKeyframes,
        ..MergeConfig::default()
    };
    let out = merge_with_closures(&input, &set, &config, &mut |_| {}).expect("runs");
    assert_eq!(out.report.sessions[1].status, SessionStatus::Merged);
    let worst = out
        .keyframes
        .iter()
        .filter(|k| k.session == SessionId(1))
        .map(|k| se3::pose_error(&k.t_map_camera, &truth((k.id.0 & 0xffff_ffff) as usize)).1)
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "worst keyframe {worst:.3} m from the truth");
}
