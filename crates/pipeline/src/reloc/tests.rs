//! Known answers (SE(2) composition through the pipeline), gates (prior, ambiguity, unanchored
//! sessions) and the warehouse simulator (precision on aliased racks and out-of-map queries).

use std::sync::OnceLock;

use nalgebra::{Matrix6, Point3, Vector6};

use super::*;
use crate::estimation::SplitMix64;
use crate::features::{Descriptor, Keypoint};
use crate::fixtures::reloc::add_sim_session;
use crate::geometry::{Camera, Pose, se3};
use crate::retrieval::{InvertedIndex, KeyframeId, Scoring};
use crate::sim::route::camera_mount;
use crate::sim::{Appearance, SimConfig, SimOutput, simulate};
use crate::vocab::{TrainParams, Vocabulary, train};

fn random_descriptor(rng: &mut SplitMix64) -> Descriptor {
    Descriptor::from_words([rng.next_u64(), rng.next_u64(), rng.next_u64(), rng.next_u64()])
}

fn flipped(d: &Descriptor, bits: usize, rng: &mut SplitMix64) -> Descriptor {
    let mut out = *d;
    for _ in 0..bits {
        out.flip(rng.below(256));
    }
    out
}

fn camera() -> Camera {
    Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480)
}

/// A textured wall in front of a keyframe: 400 points in the keyframe's camera frame (2–6 m
/// deep), each with a random descriptor and angle.
struct Place {
    points_cam: Vec<Point3<f64>>,
    descriptors: Vec<Descriptor>,
    angles: Vec<f32>,
}

fn place(seed: u64) -> Place {
    let mut rng = SplitMix64::new(seed);
    let cam = camera();
    let mut p = Place { points_cam: Vec::new(), descriptors: Vec::new(), angles: Vec::new() };
    while p.points_cam.len() < 400 {
        let z = rng.range(2.0, 6.0);
        let (u, v) = (rng.range(10.0, 630.0), rng.range(10.0, 470.0));
        p.points_cam.push(cam.back_project(u, v, z));
        p.descriptors.push(random_descriptor(&mut rng));
        p.angles.push(rng.range(0.0, 360.0) as f32);
    }
    p
}

/// Keypoints and depth of `place` seen from its own keyframe.
fn keyframe_observation(p: &Place) -> (Vec<Keypoint>, Vec<Option<f32>>) {
    let cam = camera();
    p.points_cam
        .iter()
        .zip(&p.angles)
        .map(|(x, &a)| {
            let uv = cam.project(x).expect("in front");
            (Keypoint { x: uv.x as f32, y: uv.y as f32, octave: 0, angle: a }, Some(x.z as f32))
        })
        .unzip()
}

/// The query camera `T_kf←query` away from the place's keyframe: the visible points with
/// 0.5 px noise and 6 flipped bits, plus 30 % clutter.
fn query_observation(p: &Place, t_kf_query: &Pose, seed: u64) -> (Vec<Keypoint>, Vec<Descriptor>) {
    let cam = camera();
    let mut rng = SplitMix64::new(seed);
    let t_query_kf = t_kf_query.inverse();
    let (mut kps, mut ds) = (Vec::new(), Vec::new());
    for ((x, d), &a) in p.points_cam.iter().zip(&p.descriptors).zip(&p.angles) {
        let Some(uv) = cam.project(&(t_query_kf * x)) else {
            continue;
        };
        let (u, v) = (uv.x + rng.normal() * 0.5, uv.y + rng.normal() * 0.5);
        if !cam.contains(u, v) {
            continue;
        }
        kps.push(Keypoint { x: u as f32, y: v as f32, octave: 0, angle: a });
        ds.push(flipped(d, 6, &mut rng));
    }
    for _ in 0..kps.len() * 3 / 10 {
        kps.push(Keypoint {
            x: rng.range(0.0, 639.0) as f32,
            y: rng.range(0.0, 479.0) as f32,
            octave: 0,
            angle: rng.range(0.0, 360.0) as f32,
        });
        ds.push(random_descriptor(&mut rng));
    }
    (kps, ds)
}

fn synthetic_vocab() -> &'static Vocabulary {
    static V: OnceLock<Vocabulary> = OnceLock::new();
    V.get_or_init(|| {
        let docs: Vec<Vec<Descriptor>> = (0..4).map(|s| place(100 + s).descriptors).collect();
        let params = TrainParams { branching: 8, depth: 3, ..TrainParams::default() };
        train(&docs, &params).expect("vocabulary trains")
    })
}

/// The base (robot) pose `(x, y, θ)` → camera pose with the simulator's level, forward mount.
fn camera_at(x: f64, y: f64, theta_deg: f64) -> Pose {
    se3::from_se2(x, y, theta_deg.to_radians()) * camera_mount(1.0, 0.0)
}

/// One place per entry: `(place seed, T_map←keyframe camera, T_map←session or None)`.
fn synthetic_map(entries: &[(u64, Pose, Option<Pose>)]) -> (InMemoryMap, InvertedIndex) {
    let vocab = synthetic_vocab();
    let mut map = InMemoryMap::new(RelocConfig::default().levels_up);
    let mut next_point = 0;
    for (i, (seed, t_map_kf, t_map_session)) in entries.iter().enumerate() {
        let p = place(*seed);
        let (kps, depth) = keyframe_observation(&p);
        let s = map.add_session(*t_map_session);
        // The keyframe pose is stored in its session frame; with no anchoring we still need a
        // session-frame pose: use the map pose as if the session frame were the map's.
        let t_session_kf = t_map_session.map_or(*t_map_kf, |t| t.inverse() * t_map_kf);
        next_point = map
            .add_rgbd_keyframe(
                s,
                KeyframeId(i as i64),
                t_session_kf,
                &camera(),
                kps,
                p.descriptors.clone(),
                &depth,
                next_point,
                vocab,
            )
            .expect("valid keyframe");
    }
    let index = map.build_index(Scoring::L1).expect("index builds");
    (map, index)
}

fn yaw_deg(t: &Pose) -> f64 {
    // Camera z axis (forward) in the map frame, projected on the floor.
    let f = t.rotation * nalgebra::Vector3::z();
    f.y.atan2(f.x).to_degrees()
}

#[test]
fn se2_composition_known_answer_through_the_pipeline() {
    // Keyframe at (3.0 m, 1.0 m, 30°); its session is anchored by a non-trivial T_map←session,
    // so both T_map←session · T_session←kf and T_map←kf · p_kf are exercised.
    let t_map_kf = camera_at(3.0, 1.0, 30.0);
    let t_map_session = se3::from_se2(-1.5, 2.0, 45f64.to_radians());
    let (map, index) = synthetic_map(&[(7, t_map_kf, Some(t_map_session))]);
    // Camera at (0.4, −0.2, −10°) relative to the keyframe's base.
    let t_kf_query = camera_mount(1.0, 0.0).inverse()
        * se3::from_se2(0.4, -0.2, (-10f64).to_radians())
        * camera_mount(1.0, 0.0);
    let (kps, ds) = query_observation(&place(7), &t_kf_query, 1);
    let q = Query { camera: camera(), keypoints: &kps, descriptors: &ds, prior: None };
    let reloc = Relocalizer::new(RelocConfig::default()).unwrap();
    let out = reloc.relocalize(&map, &index, synthetic_vocab(), &q).unwrap();
    assert_eq!(out.status, RelocStatus::Localized, "{}", out.reason);
    let pose = out.pose.unwrap();
    let p = pose.translation.vector;
    assert!(
        (p.x - 3.446).abs() < 0.003 && (p.y - 1.027).abs() < 0.003 && (p.z - 1.0).abs() < 0.003,
        "{p:?}"
    );
    assert!((yaw_deg(&pose) - 20.0).abs() < 0.1, "{}", yaw_deg(&pose));
    assert_eq!(out.keyframe, Some(KeyframeId(0)));
    assert!(out.inliers >= 200 && out.inliers <= out.correspondences);
    assert!(out.false_accept_probability < 1e-100);
    let cov = out.covariance.unwrap();
    assert!((0..6).all(|i| cov[i * 7] > 0.0 && cov[i * 7] < 1e-3), "{cov:?}");
    assert!(out.ransac.iterations >= 50 && out.retrieval.candidates == 1);
}

fn prior_case(prior_offset: f64) -> RelocOutcome {
    let t_map_kf = camera_at(3.0, 1.0, 30.0);
    let (map, index) = synthetic_map(&[(7, t_map_kf, Some(Pose::identity()))]);
    let t_kf_query = se3::from_se2(0.1, 0.0, 0.0);
    let (kps, ds) = query_observation(&place(7), &t_kf_query, 2);
    let truth = t_map_kf * t_kf_query;
    let sig = Vector6::new(0.3, 0.3, 0.3, 0.05, 0.05, 0.05);
    let q = Query {
        camera: camera(),
        keypoints: &kps,
        descriptors: &ds,
        prior: Some(PosePrior {
            t_map_camera: se3::from_se2(prior_offset, 0.0, 0.0) * truth,
            covariance: Matrix6::from_diagonal(&sig.component_mul(&sig)),
        }),
    };
    Relocalizer::new(RelocConfig::default())
        .unwrap()
        .relocalize(&map, &index, synthetic_vocab(), &q)
        .unwrap()
}

#[test]
fn prior_far_away_rejects_a_correct_localization() {
    let near = prior_case(0.2);
    assert_eq!(near.status, RelocStatus::Localized, "{}", near.reason);
    let far = prior_case(5.0);
    assert_eq!(far.status, RelocStatus::RejectedByPrior, "{}", far.reason);
    assert!(far.pose.is_none() && far.covariance.is_none() && far.inliers >= 200);
}

#[test]
fn two_identical_places_are_ambiguous_unless_one_is_not_in_the_map_frame() {
    let a = camera_at(3.0, 1.0, 30.0);
    let b = camera_at(13.0, -4.0, 120.0);
    let t_kf_query = se3::from_se2(0.2, 0.1, 0.05);
    let (kps, ds) = query_observation(&place(7), &t_kf_query, 3);
    let q = Query { camera: camera(), keypoints: &kps, descriptors: &ds, prior: None };
    let reloc = Relocalizer::new(RelocConfig::default()).unwrap();

    let (map, index) =
        synthetic_map(&[(7, a, Some(Pose::identity())), (7, b, Some(Pose::identity()))]);
    let out = reloc.relocalize(&map, &index, synthetic_vocab(), &q).unwrap();
    assert_eq!(out.status, RelocStatus::Ambiguous, "{}", out.reason);
    assert!(out.pose.is_none() && out.retrieval.candidates == 2);

    // The copy in a session not in the map frame is retrieved but cannot answer.
    let (map, index) = synthetic_map(&[(7, a, Some(Pose::identity())), (7, b, None)]);
    let out = reloc.relocalize(&map, &index, synthetic_vocab(), &q).unwrap();
    assert_eq!(out.status, RelocStatus::Localized, "{}", out.reason);
    let (rot, dist) = se3::pose_error(&out.pose.unwrap(), &(a * t_kf_query));
    assert!(dist < 0.02 && rot.to_degrees() < 0.3, "{dist} m {rot} rad");
    assert_eq!(out.keyframe, Some(KeyframeId(0)));
}

#[test]
fn unrelated_query_is_not_localized_and_bad_input_is_an_error() {
    let (map, index) = synthetic_map(&[(7, camera_at(3.0, 1.0, 30.0), Some(Pose::identity()))]);
    let (kps, ds) = query_observation(&place(8), &Pose::identity(), 4);
    let reloc = Relocalizer::new(RelocConfig::default()).unwrap();
    let q = Query { camera: camera(), keypoints: &kps, descriptors: &ds, prior: None };
    let out = reloc.relocalize(&map, &index, synthetic_vocab(), &q).unwrap();
    assert_eq!(out.status, RelocStatus::NotLocalized, "{}", out.reason);
    assert!(out.pose.is_none());
    let short = Query { descriptors: &ds[..ds.len() - 1], ..q.clone() };
    assert!(matches!(
        reloc.relocalize(&map, &index, synthetic_vocab(), &short),
        Err(RelocError::LengthMismatch { .. })
    ));
    let bad_prior = Query {
        prior: Some(PosePrior { t_map_camera: Pose::identity(), covariance: Matrix6::zeros() }),
        ..q
    };
    assert!(matches!(
        reloc.relocalize(&map, &index, synthetic_vocab(), &bad_prior),
        Err(RelocError::InvalidPrior(_))
    ));
    assert!(Relocalizer::new(RelocConfig { min_inliers: 2, ..RelocConfig::default() }).is_err());
}

// ---------------------------------------------------------------- simulator

struct SimFixture {
    sim: SimOutput,
    vocab: Vocabulary,
    map: InMemoryMap,
    index: InvertedIndex,
}

fn sim_fixture() -> &'static SimFixture {
    static F: OnceLock<SimFixture> = OnceLock::new();
    F.get_or_init(|| {
        let mut config = SimConfig::small();
        config.sessions = vec![Appearance::Day, Appearance::Night];
        config.queries.count = 60;
        let sim = simulate(&config).expect("simulates");
        let docs: Vec<&[Descriptor]> =
            sim.sessions[0].keyframes.iter().map(|k| k.descriptors.as_slice()).collect();
        let vocab =
            train(&docs, &TrainParams { branching: 10, depth: 4, ..TrainParams::default() })
                .expect("trains");
        let mut map = InMemoryMap::new(RelocConfig::default().levels_up);
        // Session 0 defines the map frame (its reported, drifting poses); session 1 is not
        // merged, so it must never answer.
        add_sim_session(&mut map, &sim.sessions[0], Some(Pose::identity()), &vocab).unwrap();
        add_sim_session(&mut map, &sim.sessions[1], None, &vocab).unwrap();
        let index = map.build_index(Scoring::L1).unwrap();
        SimFixture { sim, vocab, map, index }
    })
}

/// Error of an answer against the truth *expressed locally at the answering keyframe*: session
/// 0's poses drift, so the map frame is a distorted copy of the world; near a keyframe it agrees
/// with the world up to that keyframe's reported-vs-true offset. Compare `T_kf←camera`
/// estimated (`T_map←kf⁻¹ · T_map←camera`) with the truth (`GT_kf⁻¹ · GT_camera`).
pub(crate) fn local_error(
    reported_kf: &Pose,
    truth_kf: &Pose,
    estimate: &Pose,
    truth: &Pose,
) -> (f64, f64) {
    let est = reported_kf.inverse() * estimate;
    let tru = truth_kf.inverse() * truth;
    let (rot, dist) = se3::pose_error(&est, &tru);
    (rot.to_degrees(), dist)
}

#[test]
fn simulated_warehouse_is_precise_and_rejects_out_of_map_queries() {
    let f = sim_fixture();
    let reloc = Relocalizer::new(RelocConfig::default()).unwrap();
    let s0 = &f.sim.sessions[0];
    let (mut day_in_map, mut day_ok, mut localized) = (0, 0, 0);
    for q in &f.sim.queries {
        let out = reloc
            .relocalize(
                &f.map,
                &f.index,
                &f.vocab,
                &Query {
                    camera: q.camera,
                    keypoints: &q.keypoints,
                    descriptors: &q.descriptors,
                    prior: None,
                },
            )
            .unwrap();
        if out.status != RelocStatus::Localized {
            if q.in_map && q.appearance == Appearance::Day {
                day_in_map += 1;
            }
            continue;
        }
        localized += 1;
        assert!(q.in_map, "{}: out-of-map query localized: {}", q.id, out.reason);
        let kf = out.keyframe.unwrap();
        assert_eq!(kf.0 >> 32, 0, "only session 0 is in the map frame");
        let k = &s0.keyframes[(kf.0 & 0xFFFF_FFFF) as usize];
        assert_eq!(keyframe_id(0, (kf.0 & 0xFFFF_FFFF) as usize), kf);
        let (deg, m) = local_error(&k.pose, &k.ground_truth, &out.pose.unwrap(), &q.ground_truth);
        assert!(deg < 5.0 && m < 0.5, "{}: {m:.3} m {deg:.2}° ({})", q.id, out.reason);
        if q.appearance == Appearance::Day {
            day_in_map += 1;
            if deg < 2.0 && m < 0.1 {
                day_ok += 1;
            }
        }
    }
    eprintln!("sim small: {localized} localized, day in-map recall {day_ok}/{day_in_map}");
    assert!(day_in_map > 0 && day_ok * 2 >= day_in_map, "{day_ok}/{day_in_map}");
}

/// Verifying every keyframe (more than 64 places: more than one word of place bits) answers
/// the same kidnapped queries without retrieval: never out of the map, never an unanchored
/// session, never wrong, and with at least half of retrieval's day recall.
#[test]
fn exhaustive_search_of_a_small_map_is_as_precise_as_retrieval() {
    let f = sim_fixture();
    let reloc = Relocalizer::new(RelocConfig::default()).unwrap();
    let s0 = &f.sim.sessions[0];
    let all: Vec<KeyframeId> = f
        .sim
        .sessions
        .iter()
        .enumerate()
        .flat_map(|(s, session)| (0..session.keyframes.len()).map(move |i| keyframe_id(s, i)))
        .collect();
    let mut scratch = RelocScratch::default();
    let (mut day_in_map, mut exhaustive_ok, mut retrieval_ok) = (0, 0, 0);
    for q in &f.sim.queries {
        let query = Query {
            camera: q.camera,
            keypoints: &q.keypoints,
            descriptors: &q.descriptors,
            prior: None,
        };
        let out = reloc.relocalize_exhaustive(&f.map, &all, &query, &mut scratch).unwrap();
        assert!(out.retrieval.exhaustive);
        assert_eq!(out.retrieval.candidates, s0.keyframes.len(), "session 1 is not a place");
        let retrieved = reloc.relocalize(&f.map, &f.index, &f.vocab, &query).unwrap();
        let is_day = q.in_map && q.appearance == Appearance::Day;
        day_in_map += usize::from(is_day);
        let good = |o: &RelocOutcome| {
            o.status == RelocStatus::Localized && {
                let kf = o.keyframe.unwrap();
                let k = &s0.keyframes[(kf.0 & 0xFFFF_FFFF) as usize];
                let (deg, m) =
                    local_error(&k.pose, &k.ground_truth, &o.pose.unwrap(), &q.ground_truth);
                deg < 2.0 && m < 0.1
            }
        };
        retrieval_ok += usize::from(is_day && good(&retrieved));
        if out.status != RelocStatus::Localized {
            continue;
        }
        assert!(q.in_map, "{}: out-of-map query localized: {}", q.id, out.reason);
        let kf = out.keyframe.unwrap();
        assert_eq!(kf.0 >> 32, 0, "only session 0 is in the map frame");
        let k = &s0.keyframes[(kf.0 & 0xFFFF_FFFF) as usize];
        let (deg, m) = local_error(&k.pose, &k.ground_truth, &out.pose.unwrap(), &q.ground_truth);
        assert!(deg < 5.0 && m < 0.5, "{}: {m:.3} m {deg:.2}° ({})", q.id, out.reason);
        exhaustive_ok += usize::from(is_day && good(&out));
    }
    eprintln!(
        "day in-map {day_in_map}: exhaustive {exhaustive_ok} correct, retrieval {retrieval_ok}"
    );
    assert!(day_in_map > 0 && exhaustive_ok * 2 >= day_in_map, "{exhaustive_ok}/{day_in_map}");
    // Recall is lower than retrieval's (16 vs 24 of 24 day queries): the ratio test over
    // every point of the map vetoes more, and the Bonferroni factor counts every place.
    assert!(exhaustive_ok * 2 >= retrieval_ok, "{exhaustive_ok} vs {retrieval_ok}");
    // A map with nothing in the map frame has no place to verify.
    let unanchored: Vec<KeyframeId> =
        (0..f.sim.sessions[1].keyframes.len()).map(|i| keyframe_id(1, i)).collect();
    let q = &f.sim.queries[0];
    let query = Query {
        camera: q.camera,
        keypoints: &q.keypoints,
        descriptors: &q.descriptors,
        prior: None,
    };
    let out = reloc.relocalize_exhaustive(&f.map, &unanchored, &query, &mut scratch).unwrap();
    assert_eq!((out.status, out.retrieval.candidates), (RelocStatus::NotLocalized, 0));
}

// ---------------------------------------------------------------- batch reads vs fallback

/// The same map seen only through the required `MapView` methods (no `positions_in_map`):
/// what a store adapter without the batch method gives the pipeline.
struct PointwiseView<'a>(&'a InMemoryMap);

impl crate::retrieval::Covisibility for PointwiseView<'_> {
    fn best_covisible(&self, keyframe: KeyframeId, n: usize, out: &mut Vec<KeyframeId>) {
        self.0.best_covisible(keyframe, n, out);
    }
}

impl MapView for PointwiseView<'_> {
    fn keyframe(&self, id: KeyframeId) -> Option<KeyframeView<'_>> {
        self.0.keyframe(id)
    }

    fn point_in_map(&self, id: u64) -> Option<Point3<f64>> {
        self.0.point_in_map(id)
    }
}

#[test]
fn cached_positions_and_storage_order_agree_with_the_pointwise_map() {
    let f = sim_fixture();
    let levels_up = RelocConfig::default().levels_up;
    let mut anchored = f.map.clone();
    anchored.anchor_session(SessionHandle(1), camera_at(0.5, -0.25, 3.0)).unwrap();
    for (s, session) in f.sim.sessions.iter().enumerate() {
        for i in 0..session.keyframes.len() {
            let id = keyframe_id(s, i);
            for map in [&f.map, &anchored] {
                let view = map.keyframe(id).unwrap();
                let cached = map.positions_in_map(id).unwrap();
                assert_eq!(cached.len(), view.points.len());
                for (p, c) in view.points.iter().zip(cached) {
                    assert_eq!(*c, p.and_then(|p| map.point_in_map(p)), "keyframe {id}");
                }
                // Features are stored in node order; the stored direct index must describe the
                // stored order exactly.
                let recomputed = f.vocab.transform_with_features(view.descriptors, levels_up).1;
                assert_eq!(Some(&recomputed), view.feature_vector, "keyframe {id}");
            }
            // Session 1 is not in the map frame until anchored.
            let unanchored = f.map.positions_in_map(id).unwrap();
            assert_eq!(s == 1, unanchored.iter().all(Option::is_none));
        }
    }

    // Same answers with and without the batch method (the fallback fetches lazily).
    let reloc = Relocalizer::new(RelocConfig::default()).unwrap();
    let mut scratch = RelocScratch::default();
    for q in f.sim.queries.iter().take(24) {
        let query = Query {
            camera: q.camera,
            keypoints: &q.keypoints,
            descriptors: &q.descriptors,
            prior: None,
        };
        let batch = reloc
            .relocalize_with_scratch(&f.map, &f.index, &f.vocab, &query, &mut scratch)
            .unwrap();
        let pointwise = reloc
            .relocalize_with_scratch(
                &PointwiseView(&f.map),
                &f.index,
                &f.vocab,
                &query,
                &mut scratch,
            )
            .unwrap();
        assert_eq!(batch.status, pointwise.status, "{} / {}", batch.reason, pointwise.reason);
        assert_eq!(batch.pose, pointwise.pose);
        assert_eq!(
            (batch.inliers, batch.correspondences),
            (pointwise.inliers, pointwise.correspondences)
        );
    }
}

/// A retrieval run outside the pipeline (as the server runs it, to know which keyframes to
/// load) and handed in gives the same answer as the pipeline running it itself.
#[test]
fn an_outside_retrieval_handed_in_gives_the_same_answer() {
    let f = sim_fixture();
    let reloc = Relocalizer::new(RelocConfig::default()).unwrap();
    let c = &reloc.config;
    let mut localized = 0;
    for q in &f.sim.queries {
        let query = Query {
            camera: q.camera,
            keypoints: &q.keypoints,
            descriptors: &q.descriptors,
            prior: None,
        };
        let whole = reloc.relocalize(&f.map, &f.index, &f.vocab, &query).unwrap();
        let (bow, query_fv) = f.vocab.transform_with_features(&q.descriptors, c.levels_up);
        let mut retrieval = crate::retrieval::QueryScratch::default();
        let grouped = f.index.query_grouped(&bow, &c.grouping, &f.map, &mut retrieval);
        let mut scratch = RelocScratch::default();
        let retrieved = Retrieved {
            vocab: &f.vocab,
            query_fv: &query_fv,
            groups: &grouped.groups,
            bow_us: 0,
            retrieve_us: 0,
            started: std::time::Instant::now(),
        };
        let handed = reloc.relocalize_retrieved(&f.map, retrieved, &query, &mut scratch).unwrap();
        assert_eq!(
            (whole.status, whole.keyframe, whole.pose, whole.inliers, whole.retrieval),
            (handed.status, handed.keyframe, handed.pose, handed.inliers, handed.retrieval),
        );
        localized += usize::from(whole.status == RelocStatus::Localized);
    }
    assert!(localized > 10, "only {localized} localized: the comparison says little");
}
