//! The patrol loop for lifelong-growth benchmarks: one closed loop of about 200 m driven lap
//! after lap, a keyframe every 0.5 m, the appearance alternating lap by lap.
//!
//! The simulator drives its lawn-mower loop for a fixed number of laps under *one* appearance
//! per session and simulates all sessions at once (a 20-lap patrol would hold ~8000 frames of
//! features in memory). So this adapter sizes the warehouse so that one lap of the sim's loop is
//! as close as possible to the target length, and generates each lap lazily as its own
//! drift-free sim session starting at the dock: every lap shares the map frame (the frame of
//! lap 0), and `reported pose == ground truth in the map frame`.

use nalgebra::Point3;

use super::error::LifelongError;
use crate::geometry::Pose;
use crate::sim::config::DriftConfig;
use crate::sim::layout::Layout;
use crate::sim::session::simulate_session;
use crate::sim::{Appearance, Route, Scene, SimConfig, SimSession, World};

/// How to build the patrol.
#[derive(Debug, Clone, PartialEq)]
pub struct PatrolConfig {
    pub seed: u64,
    /// One lap's length is the sim loop length closest to this, metres.
    pub target_lap_length_m: f64,
    pub keyframe_spacing_m: f64,
    /// Lap `i` is driven under `appearances[i % len]`.
    pub appearances: Vec<Appearance>,
    /// Features per frame cap (the sim's `max_features`).
    pub max_features: usize,
    /// Rack landmarks per bay (the sim's density; fewer makes laps cheaper).
    pub landmarks_per_bay: usize,
    /// Aisles of the warehouse (the rack length is then chosen to hit the lap length); `None`
    /// searches the aisle count too, which tends to pick many short aisles.
    pub aisles: Option<usize>,
    /// How strongly `night` / `pallets_moved` differ from `day` (the sim's defaults).
    pub appearance: crate::sim::config::AppearanceConfig,
}

impl Default for PatrolConfig {
    /// The patrol: ~200 m, 0.5 m spacing, day/night alternating, full feature density.
    fn default() -> Self {
        PatrolConfig {
            seed: 1,
            target_lap_length_m: 200.0,
            keyframe_spacing_m: 0.5,
            appearances: vec![Appearance::Day, Appearance::Night],
            max_features: 1000,
            landmarks_per_bay: 600,
            aisles: Some(4),
            appearance: crate::sim::config::AppearanceConfig::default(),
        }
    }
}

impl PatrolConfig {
    /// A ~40 m loop (2 aisles) with sparse features, for unit tests.
    pub fn small() -> PatrolConfig {
        PatrolConfig {
            target_lap_length_m: 40.0,
            aisles: Some(2),
            max_features: 200,
            landmarks_per_bay: 100,
            ..PatrolConfig::default()
        }
    }
}

/// One lap: the sim session plus the map-frame poses of its keyframes.
#[derive(Debug, Clone)]
pub struct PatrolLap {
    pub lap: usize,
    pub appearance: Appearance,
    pub session: SimSession,
    /// `T_map←camera` per keyframe (the map frame is lap 0's session frame).
    pub map_poses: Vec<Pose>,
}

/// The generator: world, scenes and route built once, laps simulated on demand.
#[derive(Debug, Clone)]
pub struct PatrolLoop {
    sim: SimConfig,
    world: World,
    scenes: Vec<Scene>,
    route: Route,
    appearances: Vec<Appearance>,
    /// `T_map←world`: the inverse of the dock pose (where every lap's session frame sits).
    map_from_world: Pose,
}

impl PatrolLoop {
    pub fn new(config: &PatrolConfig) -> Result<PatrolLoop, LifelongError> {
        if config.appearances.is_empty() {
            return Err(LifelongError::InvalidParameter(
                "a patrol needs at least one appearance".into(),
            ));
        }
        if !(config.target_lap_length_m.is_finite() && config.target_lap_length_m > 0.0) {
            return Err(LifelongError::InvalidParameter(format!(
                "target lap length must be positive, got {}",
                config.target_lap_length_m
            )));
        }
        let mut sim =
            SimConfig { seed: config.seed, drift: DriftConfig::none(), ..SimConfig::default() };
        sim.route.laps = 1;
        sim.route.stagger_starts = false;
        sim.route.keyframe_spacing = config.keyframe_spacing_m;
        sim.observation.max_features = config.max_features;
        sim.world.landmarks_per_bay = config.landmarks_per_bay;
        sim.world.annex_aisles = 0;
        sim.appearance = config.appearance.clone();
        sim.queries.count = 0;
        let (aisles, bays) = closest_loop(&sim, config.aisles, config.target_lap_length_m);
        sim.world.aisles = aisles;
        sim.world.bays = bays;
        sim.sessions = config.appearances.clone();
        sim.validate()?;

        let world = World::generate(&sim.world, sim.seed);
        let mut distinct: Vec<Appearance> = Vec::new();
        for a in &config.appearances {
            if !distinct.contains(a) {
                distinct.push(*a);
            }
        }
        let scenes = distinct
            .iter()
            .map(|a| Scene::new(&world, *a, &sim.appearance, &sim.world, sim.seed))
            .collect();
        let route = Route::lawn_mower(&world.layout, aisles, sim.route.turn_radius);
        let map_from_world = route.start.to_pose().inverse();
        Ok(PatrolLoop {
            sim,
            world,
            scenes,
            route,
            appearances: config.appearances.clone(),
            map_from_world,
        })
    }

    /// Path length of one lap, metres.
    pub fn lap_length(&self) -> f64 {
        self.route.length()
    }

    pub fn sim_config(&self) -> &SimConfig {
        &self.sim
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// `T_map←world` (the sim's world frame to the patrol's map frame).
    pub fn map_from_world(&self) -> &Pose {
        &self.map_from_world
    }

    /// The floor position of a world point in the map frame (e.g. a landmark, for plots).
    pub fn to_map(&self, p: &Point3<f64>) -> Point3<f64> {
        self.map_from_world * p
    }

    pub fn appearance_of(&self, lap: usize) -> Appearance {
        self.appearances[lap % self.appearances.len()]
    }

    /// Simulate lap `lap` (deterministic in the seed and the lap number).
    pub fn lap(&self, lap: usize) -> Result<PatrolLap, LifelongError> {
        let appearance = self.appearance_of(lap);
        let scene = self.scenes.iter().find(|s| s.appearance == appearance).ok_or_else(|| {
            LifelongError::InvalidParameter(format!("no scene for appearance {appearance}"))
        })?;
        let session = simulate_session(&self.sim, &self.world, scene, &self.route, lap);
        let map_poses =
            session.keyframes.iter().map(|k| self.map_from_world * k.ground_truth).collect();
        Ok(PatrolLap { lap, appearance, session, map_poses })
    }
}

/// The (aisles, bays) whose lawn-mower lap is closest to `target` metres (fewest aisles on ties).
fn closest_loop(sim: &SimConfig, aisles: Option<usize>, target: f64) -> (usize, usize) {
    let mut best = (1, 1, f64::INFINITY);
    let range = aisles.map_or(1..=12, |a| a.max(1)..=a.max(1));
    for aisles in range {
        for bays in 1..=120 {
            let mut wc = sim.world.clone();
            wc.aisles = aisles;
            wc.bays = bays;
            let layout = Layout::new(&wc);
            let length = Route::lawn_mower(&layout, aisles, sim.route.turn_radius).length();
            let miss = (length - target).abs();
            if miss < best.2 - 1e-9 {
                best = (aisles, bays, miss);
            }
        }
    }
    (best.0, best.1)
}
