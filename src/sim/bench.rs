//! A speed measurement the CLI can expose (`lifemap bench sim`); never asserted in unit tests.

use std::time::Instant;

use serde::Serialize;

use super::{SimConfig, SimError, simulate};

/// How long [`simulate`] took for one configuration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimBench {
    pub sessions: usize,
    pub keyframes: usize,
    pub keypoints: usize,
    pub queries: usize,
    /// Wall-clock seconds (sessions run in parallel on up to `available_parallelism` threads).
    pub seconds: f64,
    pub keyframes_per_second: f64,
}

/// Time one in-memory simulation of `config`.
pub fn bench_simulate(config: &SimConfig) -> Result<SimBench, SimError> {
    let start = Instant::now();
    let out = simulate(config)?;
    let seconds = start.elapsed().as_secs_f64();
    let keyframes = out.sessions.iter().map(|s| s.keyframes.len()).sum();
    Ok(SimBench {
        sessions: out.sessions.len(),
        keyframes,
        keypoints: out.sessions.iter().flat_map(|s| &s.keyframes).map(|k| k.keypoints.len()).sum(),
        queries: out.queries.len(),
        seconds,
        keyframes_per_second: keyframes as f64 / seconds.max(1e-9),
    })
}
