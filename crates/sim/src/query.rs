//! Kidnapped-robot queries: single frames at random poses with ground truth, inside the mapped
//! aisles (`in_map`) and in the annex that no mapping session visits — built from the same rack
//! template, so an out-of-map query looks just like the map and must be *rejected*, not matched.

use super::appearance::{Appearance, Scene};
use super::config::SimConfig;
use super::layout::Layout;
use super::observe::Observer;
use super::rng::{SimRng, Stream};
use super::route::{Pose2, Route, camera_mount};
use super::world::{LandmarkId, World};
use lifemap_geometry::features::{Descriptor, Keypoint};
use lifemap_geometry::geometry::{Camera, Pose};

/// One query frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SimQuery {
    pub id: String,
    pub appearance: Appearance,
    /// Whether the pose is inside the mapped area (viewing mapped rack faces).
    pub in_map: bool,
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    /// Ground truth `T_world←camera`.
    pub ground_truth: Pose,
    /// Ground truth per keypoint: the world landmark observed (`None` for clutter).
    pub observed: Vec<Option<LandmarkId>>,
}

/// Simulate the queries. `scenes` must hold a scene for every appearance in `appearances`.
///
/// In-map queries lie on the route's aisle drives (random point, lateral offset, heading jitter), so
/// they face the rack faces the mapping robots saw; out-of-map queries lie in a random annex aisle,
/// facing either way.
pub fn simulate_queries(
    config: &SimConfig,
    world: &World,
    scenes: &[Scene],
    route: &Route,
    appearances: &[Appearance],
) -> Vec<SimQuery> {
    let qc = &config.queries;
    let oc = &config.observation;
    let mut rng = SimRng::stream(config.seed, Stream::Queries, 0);
    let mount = camera_mount(oc.camera_height, oc.camera_yaw_deg.to_radians());
    let n_out = if world.layout.annex().is_some() {
        (qc.count as f64 * qc.out_of_map_fraction).round() as usize
    } else {
        0
    };
    let mut out = Vec::with_capacity(qc.count);
    for q in 0..qc.count {
        let appearance = appearances[q % appearances.len()];
        let Some(scene) = scenes.iter().find(|s| s.appearance == appearance) else {
            continue;
        };
        // Interleave out-of-map queries evenly through the list.
        let in_map = (q * n_out) / qc.count.max(1) == ((q + 1) * n_out) / qc.count.max(1);
        let base = if in_map {
            in_map_pose(route, &world.layout, config, &mut rng)
        } else {
            annex_pose(&world.layout, config, &mut rng)
        };
        let ground_truth = base.to_pose() * mount;
        let observer = Observer::new(oc, scene, &world.slabs);
        let frame = observer
            .render(&ground_truth, &mut SimRng::stream(config.seed, Stream::QueryFrame, q as u64));
        out.push(SimQuery {
            id: format!("q-{q:05}"),
            appearance,
            in_map,
            camera: oc.camera,
            keypoints: frame.keypoints,
            descriptors: frame.descriptors,
            ground_truth,
            observed: frame.observed,
        });
    }
    out
}

fn jitter(p: Pose2, layout: &Layout, config: &SimConfig, rng: &mut SimRng) -> Pose2 {
    let qc = &config.queries;
    let max_lateral = (0.5 * layout.aisle_width - 0.3).max(0.0).min(qc.lateral_jitter);
    let shifted = p.shifted_left(rng.range(-max_lateral, max_lateral));
    Pose2::new(
        shifted.x,
        shifted.y,
        shifted.theta + rng.range(-qc.heading_jitter_deg, qc.heading_jitter_deg).to_radians(),
    )
}

fn in_map_pose(route: &Route, layout: &Layout, config: &SimConfig, rng: &mut SimRng) -> Pose2 {
    let span = route.aisle_spans[rng.below(route.aisle_spans.len())];
    let along = rng.range(0.05, 0.95) * span.length;
    jitter(span.start.advance(along, 0.0), layout, config, rng)
}

fn annex_pose(layout: &Layout, config: &SimConfig, rng: &mut SimRng) -> Pose2 {
    let Some(annex) = layout.annex() else {
        return Pose2::new(0.0, 0.0, 0.0);
    };
    let aisle = rng.below(annex.aisles);
    let x = annex.x0 + rng.range(0.05, 0.95) * layout.length();
    let theta = if rng.chance(0.5) { 0.0 } else { std::f64::consts::PI };
    jitter(Pose2::new(x, layout.aisle_centre_y(aisle), theta), layout, config, rng)
}
