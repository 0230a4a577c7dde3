//! Mapping sessions: a robot drives laps of the route, its odometry drifts, and it records
//! keyframes with features and the 3-D points its SLAM would have estimated.
//!
//! **Session frame.** The session frame is the robot's odometry frame: its origin and axes are the
//! robot *base* (on the floor, x forward, z up) at the session's start. The reported keyframe pose
//! is `T_session←camera = T_odom←base(drifted) · T_base←camera`, so the first keyframe's reported
//! pose is exactly the camera mount. Ground truth is `T_world←camera`, and the session frame's
//! true placement is [`SimSession::world_from_session`] (`T_world←session`).

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

use super::appearance::{Appearance, Scene};
use super::config::SimConfig;
use super::observe::Observer;
use super::odometry::Odometry;
use super::rng::{SimRng, Stream};
use super::route::{Pose2, Route, Step, camera_mount};
use super::world::{LandmarkId, World};
use lifemap_geometry::features::{Descriptor, Keypoint};
use lifemap_geometry::geometry::{Camera, Pose};

/// Angular speed of turns in place, rad/s (for timestamps).
const TURN_RATE: f64 = 0.5;

/// One keyframe as the robot reports it, with ground truth alongside.
#[derive(Debug, Clone, PartialEq)]
pub struct SimKeyframe {
    pub client_id: String,
    pub timestamp: f64,
    /// Reported (drifted) `T_session←camera`.
    pub pose: Pose,
    /// Ground truth `T_world←camera`.
    pub ground_truth: Pose,
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    /// Per keypoint: session-local id of the observed 3-D point (see [`SimSession::points`]).
    pub landmarks: Vec<Option<u64>>,
    /// Per keypoint: measured depth along the camera z axis, metres.
    pub depth: Vec<Option<f32>>,
    /// Ground truth per keypoint: the world landmark observed (`None` for clutter).
    pub observed: Vec<Option<LandmarkId>>,
    /// True distance driven since the session's start, metres.
    pub distance: f64,
}

/// A 3-D point of the session's own map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionPoint {
    /// Session-local id (dense, in order of first observation).
    pub id: u64,
    /// Estimated position in the session frame.
    pub position: Point3<f64>,
    /// Ground truth: the world landmark.
    pub landmark: LandmarkId,
    /// Index of the keyframe that created it.
    pub first_keyframe: usize,
}

/// One mapping session.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSession {
    pub index: usize,
    pub name: String,
    pub robot: String,
    pub appearance: Appearance,
    /// Ground truth `T_world←session`.
    pub world_from_session: Pose,
    /// The drift realisation: heading bias (rad/m) and scale error.
    pub heading_bias: f64,
    pub scale_error: f64,
    pub keyframes: Vec<SimKeyframe>,
    pub points: Vec<SessionPoint>,
}

/// Simulate session `index` through `scene`.
pub fn simulate_session(
    config: &SimConfig,
    world: &World,
    scene: &Scene,
    route: &Route,
    index: usize,
) -> SimSession {
    let rc = &config.route;
    let oc = &config.observation;
    let base_steps = route.steps(0.05, 1f64.to_radians());
    let steps = rotated_laps(&base_steps, route, rc.laps, start_offset(config, route, index));
    let start = steps.start;

    let mut odometry = Odometry::new(
        &config.drift,
        SimRng::stream(config.seed.wrapping_add(index as u64), Stream::Drift, 0),
    );
    let mut point_rng = SimRng::stream(config.seed, Stream::Points, index as u64);
    let mount = camera_mount(oc.camera_height, oc.camera_yaw_deg.to_radians());
    let observer = Observer::new(oc, scene, &world.slabs);
    let t0 = config.start_time + 86_400.0 * index as f64;

    let mut truth = start;
    let mut reported = Pose2::new(0.0, 0.0, 0.0);
    let (mut since_ds, mut since_dtheta, mut distance, mut elapsed) = (0.0, 0.0, 0.0, 0.0);
    let mut keyframes = Vec::new();
    let mut points: Vec<SessionPoint> = Vec::new();
    let mut local_ids: HashMap<LandmarkId, (u64, f64)> = HashMap::new();
    let spacing = rc.keyframe_spacing;
    let max_turn = rc.keyframe_angle_deg.to_radians();

    for k in 0..=steps.steps.len() {
        let due = k == 0 || since_ds >= spacing - 1e-9 || since_dtheta >= max_turn - 1e-9;
        if due {
            let n = keyframes.len();
            let ground_truth = truth.to_pose() * mount;
            let pose = reported.to_pose() * mount;
            let mut frame_rng =
                SimRng::stream(config.seed, Stream::Frame, ((index as u64) << 32) | n as u64);
            let frame = observer.render(&ground_truth, &mut frame_rng);
            let mut landmarks = Vec::with_capacity(frame.len());
            for (obs, pc) in frame.observed.iter().zip(&frame.camera_points) {
                let (Some(id), Some(pc)) = (obs, pc) else {
                    landmarks.push(None);
                    continue;
                };
                // A point is re-used while it stays tracked (seen within the last `track_gap` metres);
                // a landmark met again later (next lap, next aisle) gets a new point, as in visual
                // odometry without loop closure, so a session's points stay consistent with its
                // drifting poses.
                let next = points.len() as u64;
                let local = match local_ids.get(id) {
                    Some(&(local, seen)) if distance - seen <= config.points.track_gap => local,
                    _ => next,
                };
                local_ids.insert(*id, (local, distance));
                if local == next {
                    // SLAM triangulated it in this keyframe: true camera-frame point, placed with the
                    // drifted pose, plus an error proportional to depth.
                    let sigma = config.points.relative_sigma * pc.z.max(0.0);
                    let noise = Vector3::new(
                        point_rng.gaussian(sigma),
                        point_rng.gaussian(sigma),
                        point_rng.gaussian(sigma),
                    );
                    points.push(SessionPoint {
                        id: local,
                        position: pose * pc + noise,
                        landmark: *id,
                        first_keyframe: n,
                    });
                }
                landmarks.push(Some(local));
            }
            keyframes.push(SimKeyframe {
                client_id: format!("kf-{n:06}"),
                timestamp: t0 + elapsed,
                pose,
                ground_truth,
                camera: oc.camera,
                keypoints: frame.keypoints,
                descriptors: frame.descriptors,
                landmarks,
                depth: frame.depth,
                observed: frame.observed,
                distance,
            });
            since_ds = 0.0;
            since_dtheta = 0.0;
        }
        let Some(step) = steps.steps.get(k) else {
            break;
        };
        let measured = odometry.measure(step);
        truth = truth.advance(step.ds, step.dtheta);
        reported = reported.advance(measured.ds, measured.dtheta);
        since_ds += step.ds;
        since_dtheta += step.dtheta.abs();
        distance += step.ds;
        elapsed += step.ds / rc.speed + step.dtheta.abs() / TURN_RATE;
    }

    SimSession {
        index,
        name: format!("session-{index}"),
        robot: format!("amr-{index}"),
        appearance: scene.appearance,
        world_from_session: start.to_pose(),
        heading_bias: odometry.heading_bias,
        scale_error: odometry.scale_error,
        keyframes,
        points,
    }
}

/// Where along the lap session `index` starts, metres (0 for session 0 or without staggering).
fn start_offset(config: &SimConfig, route: &Route, index: usize) -> f64 {
    if index == 0 || !config.route.stagger_starts {
        return 0.0;
    }
    SimRng::stream(config.seed, Stream::SessionStart, index as u64).uniform() * route.length()
}

struct LapSteps {
    start: Pose2,
    steps: Vec<Step>,
}

/// `laps` laps of the loop beginning `offset` metres into it.
fn rotated_laps(lap: &[Step], route: &Route, laps: usize, offset: f64) -> LapSteps {
    let mut start = route.start;
    let mut travelled = 0.0;
    let mut split = 0;
    while split < lap.len() && travelled + 1e-9 < offset {
        start = start.advance(lap[split].ds, lap[split].dtheta);
        travelled += lap[split].ds;
        split += 1;
    }
    let one: Vec<Step> = lap[split..].iter().chain(&lap[..split]).copied().collect();
    let steps = (0..laps).flat_map(|_| one.iter().copied()).collect();
    LapSteps { start, steps }
}
