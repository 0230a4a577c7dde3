//! End-to-end properties of a simulation.

use std::collections::HashSet;
use std::sync::OnceLock;

use nalgebra::Point3;

use super::config::{DriftConfig, SimConfig};
use super::*;

fn small() -> &'static SimOutput {
    static OUT: OnceLock<SimOutput> = OnceLock::new();
    OUT.get_or_init(|| simulate(&SimConfig::small()).expect("the small preset is valid"))
}

/// Noise-free observations and points, default drift.
fn noise_free() -> &'static SimOutput {
    static OUT: OnceLock<SimOutput> = OnceLock::new();
    OUT.get_or_init(|| {
        let mut c = SimConfig::small();
        c.observation.pixel_sigma = 0.0;
        c.points.relative_sigma = 0.0;
        c.observation.depth_sigma_k = 0.0;
        simulate(&c).expect("valid")
    })
}

#[test]
fn same_seed_same_output_different_seed_different_output() {
    let a = simulate(&SimConfig::small()).expect("valid");
    assert_eq!(&a, small());
    let mut c = SimConfig::small();
    c.seed += 1;
    let b = simulate(&c).expect("valid");
    assert_ne!(a.world.template[0].descriptor, b.world.template[0].descriptor);
    assert_ne!(a.sessions[0].keyframes[1].keypoints, b.sessions[0].keyframes[1].keypoints);
    assert_ne!(a.queries[0].ground_truth, b.queries[0].ground_truth);
}

#[test]
fn sessions_are_sizeable_and_mostly_landmarks() {
    let out = small();
    assert_eq!(out.sessions.len(), 3);
    for s in &out.sessions {
        assert!(s.keyframes.len() > 40, "{} keyframes", s.keyframes.len());
        let kp: usize = s.keyframes.iter().map(|k| k.keypoints.len()).sum();
        let lm: usize = s.keyframes.iter().map(|k| k.landmarks.iter().flatten().count()).sum();
        let per_frame = kp as f64 / s.keyframes.len() as f64;
        assert!(per_frame > 100.0, "{per_frame} keypoints per frame");
        let outliers = 1.0 - lm as f64 / kp as f64;
        assert!((0.15..0.4).contains(&outliers), "outlier fraction {outliers}");
        for k in &s.keyframes {
            assert!(k.keypoints.len() <= out.config.observation.max_features);
            assert_eq!(k.descriptors.len(), k.keypoints.len());
            assert_eq!(k.landmarks.len(), k.keypoints.len());
            assert_eq!(k.depth.len(), k.keypoints.len());
            assert!(k.keypoints.iter().all(|p| k.camera.contains(p.x as f64, p.y as f64)
                && p.octave < 8
                && (0.0..360.0).contains(&p.angle)));
        }
        // Keyframes are ~spacing apart (or closer, in turns).
        for w in s.keyframes.windows(2) {
            let d = w[1].distance - w[0].distance;
            assert!(d <= out.config.route.keyframe_spacing + 0.051, "{d}");
            assert!(w[1].timestamp > w[0].timestamp);
        }
    }
}

#[test]
fn noise_free_keypoints_are_exact_projections() {
    let out = noise_free();
    let mut checked = 0;
    for s in &out.sessions {
        let scene = out.scene(s.appearance).expect("scene of the session");
        let index = scene.index();
        for k in s.keyframes.iter().step_by(5) {
            let t_cam_world = k.ground_truth.inverse();
            for (kp, obs) in k.keypoints.iter().zip(&k.observed) {
                let Some(id) = obs else { continue };
                let l = &scene.landmarks[index[id]];
                let px = k.camera.project(&(t_cam_world * l.position)).expect("in front");
                // Keypoints are f32: exact up to the f32 rounding of the f64 projection.
                assert_eq!((kp.x, kp.y), (px.x as f32, px.y as f32));
                assert!((kp.x as f64 - px.x).abs() < 1e-4 && (kp.y as f64 - px.y).abs() < 1e-4);
                checked += 1;
            }
        }
    }
    assert!(checked > 1000, "{checked}");
}

#[test]
fn session_points_reproject_into_their_keyframe_with_the_reported_pose() {
    // Noise-free points: exact (the drift cancels, since a point is placed with the same drifted pose).
    let out = noise_free();
    for s in &out.sessions {
        for p in s.points.iter().step_by(7) {
            let k = &s.keyframes[p.first_keyframe];
            let i = k
                .landmarks
                .iter()
                .position(|l| *l == Some(p.id))
                .expect("observed by its keyframe");
            let px = k.camera.project(&(k.pose.inverse() * p.position)).expect("in front");
            let kp = k.keypoints[i];
            assert!((px.x - kp.x as f64).abs() < 1e-4 && (px.y - kp.y as f64).abs() < 1e-4);
        }
    }
    // With the default noise: within a few pixels (1 px keypoint noise at octave 0, 0.3 % point error).
    let out = small();
    let mut errors = Vec::new();
    for s in &out.sessions {
        for p in &s.points {
            let k = &s.keyframes[p.first_keyframe];
            let i = k
                .landmarks
                .iter()
                .position(|l| *l == Some(p.id))
                .expect("observed by its keyframe");
            let px = k.camera.project(&(k.pose.inverse() * p.position)).expect("in front");
            let kp = k.keypoints[i];
            let e = ((px.x - kp.x as f64).powi(2) + (px.y - kp.y as f64).powi(2)).sqrt()
                / 1.2f64.powi(kp.octave as i32);
            errors.push(e);
        }
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let p99 = errors[errors.len() * 99 / 100];
    assert!(median < 3.0 && p99 < 8.0, "median {median} px, p99 {p99} px");
    // Every later observation of a point (it is only re-used while tracked) agrees up to the drift
    // accumulated over a few metres of travel.
    let mut later = Vec::new();
    for s in &out.sessions {
        for k in &s.keyframes {
            let t_cam_session = k.pose.inverse();
            for (kp, l) in k.keypoints.iter().zip(&k.landmarks) {
                let Some(id) = l else { continue };
                let p = &s.points[*id as usize];
                assert_eq!(p.id, *id);
                let px = k.camera.project(&(t_cam_session * p.position)).expect("in front");
                later.push(((px.x - kp.x as f64).powi(2) + (px.y - kp.y as f64).powi(2)).sqrt());
            }
        }
    }
    later.sort_by(f64::total_cmp);
    let (median, p99) = (later[later.len() / 2], later[later.len() * 99 / 100]);
    assert!(median < 5.0 && p99 < 40.0, "all observations: median {median} px, p99 {p99} px");
    // A landmark met again after the track gap becomes a new point.
    let s = &out.sessions[0];
    let distinct: HashSet<LandmarkId> = s.points.iter().map(|p| p.landmark).collect();
    assert!(distinct.len() < s.points.len(), "re-visits must create new points");
    // But with the *true* pose they do not agree once drift accumulated: the points are in the
    // drifted session frame, not the world.
    let s = &out.sessions[0];
    let last = s.points.last().expect("points");
    let k = &s.keyframes[last.first_keyframe];
    let world_point = s.world_from_session * last.position;
    let truth_cam = k.ground_truth.inverse() * world_point;
    let reported_cam = k.pose.inverse() * last.position;
    assert!(
        (truth_cam - reported_cam).norm() > 0.05,
        "drift should be visible by the end of the session"
    );
}

#[test]
fn reported_poses_are_the_truth_without_drift() {
    let mut c = SimConfig::small();
    c.drift = DriftConfig::none();
    c.sessions = vec![Appearance::Day, Appearance::Day];
    c.queries.count = 0;
    let out = simulate(&c).expect("valid");
    for s in &out.sessions {
        for k in &s.keyframes {
            let truth = s.world_from_session.inverse() * k.ground_truth;
            let (dr, dt) = lifemap_geometry::geometry::se3::pose_error(&truth, &k.pose);
            assert!(dr < 1e-9 && dt < 1e-9, "{dr} {dt}");
        }
    }
    // Staggered starts: session 1 starts elsewhere on the loop.
    let (a, b) = (&out.sessions[0].world_from_session, &out.sessions[1].world_from_session);
    assert!((a.translation.vector - b.translation.vector).norm() > 1.0);
    // The first keyframe's reported pose is the camera mount.
    let mount =
        route::camera_mount(c.observation.camera_height, c.observation.camera_yaw_deg.to_radians());
    let (dr, dt) =
        lifemap_geometry::geometry::se3::pose_error(&out.sessions[1].keyframes[0].pose, &mount);
    assert!(dr < 1e-12 && dt < 1e-12);
}

#[test]
fn default_drift_is_the_configured_size() {
    let out = small();
    for s in &out.sessions {
        assert!((s.heading_bias.abs().to_degrees() - 0.2).abs() < 1e-12);
        assert!((s.scale_error.abs() - 0.02).abs() < 1e-12);
        // After one lap the reported pose is decimetres to metres off, not centimetres nor tens of metres.
        let k = s.keyframes.last().expect("keyframes");
        let truth = s.world_from_session.inverse() * k.ground_truth;
        let off = (truth.translation.vector - k.pose.translation.vector).norm();
        assert!((0.1..10.0).contains(&off), "{} off by {off} m after {} m", s.name, k.distance);
    }
}

#[test]
fn depth_is_camera_z_with_noise() {
    let out = noise_free();
    let s = &out.sessions[0];
    let scene = out.scene(s.appearance).expect("scene");
    let index = scene.index();
    let k = &s.keyframes[10];
    let mut with_depth = 0;
    for (d, obs) in k.depth.iter().zip(&k.observed) {
        match (d, obs) {
            (Some(d), Some(id)) => {
                let z = (k.ground_truth.inverse() * scene.landmarks[index[id]].position).z;
                assert!((*d as f64 - z).abs() < 1e-5, "{d} vs {z}");
                with_depth += 1;
            }
            (Some(_), None) => panic!("clutter has no depth"),
            _ => {}
        }
    }
    assert!(with_depth > 50);
}

#[test]
fn descriptor_noise_grows_with_viewpoint_change() {
    let out = small();
    let s = &out.sessions[0];
    let scene = out.scene(Appearance::Day).expect("day");
    let index = scene.index();
    let (mut near, mut far) = ((0.0, 0), (0.0, 0));
    for k in &s.keyframes {
        let c = Point3::from(k.ground_truth.translation.vector);
        for (d, obs) in k.descriptors.iter().zip(&k.observed) {
            let Some(id) = obs else { continue };
            let l = &scene.landmarks[index[id]];
            let angle = (c - l.position)
                .normalize()
                .dot(&l.reference_direction)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            let bits = f64::from(d.distance(&l.descriptor));
            if angle < 15.0 {
                near = (near.0 + bits, near.1 + 1);
            } else if angle > 50.0 {
                far = (far.0 + bits, far.1 + 1);
            }
        }
    }
    let (near, far) = (near.0 / near.1 as f64, far.0 / far.1 as f64);
    // 3 % + 0.2 %/° of 256 bits: ~8–15 bits near the reference view, > 33 bits beyond 50°.
    assert!(near > 7.0 && near < 17.0, "{near}");
    assert!(far > 33.0, "{far}");
}

#[test]
fn out_of_map_queries_are_outside_the_visited_area() {
    let out = small();
    let range = out.config.observation.max_range;
    let mut mapped: HashSet<LandmarkId> = HashSet::new();
    let mut positions = Vec::new();
    for s in &out.sessions {
        for k in &s.keyframes {
            mapped.extend(k.observed.iter().flatten());
            positions.push(k.ground_truth.translation.vector);
        }
    }
    let (mut n_in, mut n_out) = (0, 0);
    for q in &out.queries {
        let p = q.ground_truth.translation.vector;
        let nearest = positions.iter().map(|k| (k - p).norm()).fold(f64::INFINITY, f64::min);
        let seen: Vec<&LandmarkId> = q.observed.iter().flatten().collect();
        let shared = seen.iter().filter(|id| mapped.contains(id)).count();
        if q.in_map {
            n_in += 1;
            assert!(nearest < 1.0, "{}: in-map query {nearest} m from the route", q.id);
            assert!(
                shared * 2 > seen.len(),
                "{}: only {shared} of {} landmarks mapped",
                q.id,
                seen.len()
            );
        } else {
            n_out += 1;
            assert!(nearest > range, "{}: out-of-map query only {nearest} m from a keyframe", q.id);
            assert_eq!(shared, 0, "{} sees mapped landmarks", q.id);
            assert!(
                seen.len() > 20,
                "{}: the annex must look like a warehouse, saw {}",
                q.id,
                seen.len()
            );
        }
    }
    let expected_out =
        (out.config.queries.count as f64 * out.config.queries.out_of_map_fraction).round() as usize;
    assert_eq!(n_out, expected_out);
    assert_eq!(n_in + n_out, out.config.queries.count);
    // Every session appearance is queried.
    for a in &out.config.sessions {
        assert!(out.queries.iter().any(|q| q.appearance == *a));
    }
}

#[test]
fn annex_is_aliased_with_the_map() {
    // Out-of-map queries see template landmarks whose descriptors also occur in the map.
    let out = small();
    let template: HashSet<[u8; 32]> = out.world.template.iter().map(|t| t.descriptor.0).collect();
    let scene = out.scene(Appearance::Day).expect("day");
    let index = scene.index();
    let q = out
        .queries
        .iter()
        .find(|q| !q.in_map && q.appearance == Appearance::Day)
        .expect("a day annex query");
    let aliased = q
        .observed
        .iter()
        .flatten()
        .filter(|id| template.contains(&scene.landmarks[index[id]].descriptor.0))
        .count();
    assert!(aliased > 10, "{aliased}");
}

#[test]
fn odd_and_single_aisle_buildings_simulate() {
    for aisles in [1, 3] {
        let mut c = SimConfig::small();
        c.world.aisles = aisles;
        c.world.bays = 3;
        c.world.landmarks_per_bay = 40;
        c.sessions = vec![Appearance::Day];
        c.queries.count = 6;
        let out = simulate(&c).expect("valid");
        let s = &out.sessions[0];
        assert!(s.keyframes.len() > 10, "{aisles} aisles: {} keyframes", s.keyframes.len());
        // The loop closes: the last keyframe's true pose is back near the dock.
        let first = s.keyframes[0].ground_truth.translation.vector;
        let last = s.keyframes.last().expect("keyframes").ground_truth.translation.vector;
        assert!(
            (first - last).norm() < c.route.keyframe_spacing + 1e-6,
            "{aisles} aisles: {}",
            (first - last).norm()
        );
        assert_eq!(out.queries.len(), 6);
    }
}

#[test]
fn nearby_views_of_a_landmark_agree_and_distant_views_differ() {
    // Pairs of observations of one landmark in one session, by the angle between the two views.
    let out = small();
    let s = &out.sessions[0];
    let scene = out.scene(Appearance::Day).expect("day");
    let index = scene.index();
    let mut seen: std::collections::HashMap<
        LandmarkId,
        Vec<(Point3<f64>, lifemap_geometry::features::Descriptor)>,
    > = Default::default();
    for k in &s.keyframes {
        let c = Point3::from(k.ground_truth.translation.vector);
        for (d, obs) in k.descriptors.iter().zip(&k.observed) {
            if let Some(id) = obs {
                seen.entry(*id).or_default().push((c, *d));
            }
        }
    }
    let (mut close, mut wide) = ((0.0, 0), (0.0, 0));
    for (id, views) in &seen {
        let p = scene.landmarks[index[id]].position;
        for pair in views.windows(2) {
            let angle = (pair[0].0 - p)
                .normalize()
                .dot(&(pair[1].0 - p).normalize())
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            let bits = f64::from(pair[0].1.distance(&pair[1].1));
            if angle < 5.0 {
                close = (close.0 + bits, close.1 + 1);
            } else if angle > 20.0 {
                wide = (wide.0 + bits, wide.1 + 1);
            }
        }
    }
    let (close, wide) = (close.0 / close.1 as f64, wide.0 / wide.1 as f64);
    // Two independent 3 % noises ≈ 15 bits, + 0.5 bit per degree between the views.
    assert!(close > 12.0 && close < 19.0, "{close}");
    assert!(wide > close + 8.0, "{wide} vs {close}");
}
