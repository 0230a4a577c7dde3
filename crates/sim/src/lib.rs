//! The warehouse simulator: deterministic data for every test and benchmark of lifemap.
//!
//! A seed fully determines a warehouse of aliased pallet racks ([`world`]), mapping sessions under
//! changing appearance with drifting odometry ([`session`]), and kidnapped-robot queries inside and
//! outside the mapped area ([`query`]). The generator is the simulator's own ([`rng`]), so the output
//! of a seed never changes with a dependency upgrade.
//!
//! Frames: world x along the aisles, y across, z up. Keyframe poses are `T_frame←camera` with the
//! OpenCV camera (x right, y down, z forward). The camera sits 1 m above the floor, level, yawed 60°
//! to the left of the direction of travel, so it looks at the rack face on the robot's left.
//! Landmarks lie on rack faces (shared template + unique fraction), the floor, the end walls and
//! the rack rows' end faces (aisle signs). There are none on the ceiling: with a level camera 1 m up
//! and a 51° vertical field of view, a ceiling 6 m up is beyond the 8 m detection range.
//!
//! Use [`simulate`] in-process; lifemap's `sim` module writes the results as upload files. Pure:
//! no files, no JSON, no clock.

pub mod appearance;
pub mod config;
pub mod error;
pub mod layout;
pub mod observe;
pub mod odometry;
pub mod query;
pub mod rng;
pub mod route;
pub mod session;
pub mod world;

#[cfg(test)]
mod tests;

pub use appearance::{Appearance, Scene};
pub use config::SimConfig;
pub use error::SimError;
pub use query::SimQuery;
pub use route::Route;
pub use session::{SessionPoint, SimKeyframe, SimSession};
pub use world::{Landmark, LandmarkId, World};

/// Everything one simulation produced, with the ground truth needed to score it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOutput {
    pub config: SimConfig,
    pub world: World,
    /// The world under each appearance that a session or query uses.
    pub scenes: Vec<Scene>,
    pub route: Route,
    pub sessions: Vec<SimSession>,
    pub queries: Vec<SimQuery>,
}

impl SimOutput {
    pub fn scene(&self, appearance: Appearance) -> Option<&Scene> {
        self.scenes.iter().find(|s| s.appearance == appearance)
    }
}

/// Simulate the whole data set in memory (no files). Sessions run on up to
/// `available_parallelism` threads; the result does not depend on the thread count.
pub fn simulate(config: &SimConfig) -> Result<SimOutput, SimError> {
    config.validate()?;
    let world = World::generate(&config.world, config.seed);
    let mut appearances: Vec<Appearance> = Vec::new();
    for a in &config.sessions {
        if !appearances.contains(a) {
            appearances.push(*a);
        }
    }
    let scenes: Vec<Scene> = appearances
        .iter()
        .map(|a| Scene::new(&world, *a, &config.appearance, &config.world, config.seed))
        .collect();
    let route = Route::lawn_mower(&world.layout, config.world.aisles, config.route.turn_radius);

    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(config.sessions.len())
        .max(1);
    let mut sessions: Vec<Option<SimSession>> = vec![None; config.sessions.len()];
    std::thread::scope(|scope| {
        for (worker, chunk) in
            sessions.chunks_mut(config.sessions.len().div_ceil(threads)).enumerate()
        {
            let (world, scenes, route) = (&world, &scenes, &route);
            scope.spawn(move || {
                let first = worker * config.sessions.len().div_ceil(threads);
                for (k, slot) in chunk.iter_mut().enumerate() {
                    let index = first + k;
                    let appearance = config.sessions[index];
                    if let Some(scene) = scenes.iter().find(|s| s.appearance == appearance) {
                        *slot = Some(session::simulate_session(config, world, scene, route, index));
                    }
                }
            });
        }
    });
    let sessions: Vec<SimSession> = sessions.into_iter().flatten().collect();
    let queries = query::simulate_queries(config, &world, &scenes, &route, &appearances);
    Ok(SimOutput { config: config.clone(), world, scenes, route, sessions, queries })
}
