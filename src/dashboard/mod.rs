//! What the dashboard pages draw, assembled from the store's read side: the fleet's maps, and
//! one map's floor plan, growth per session, relocalization outcomes and latency over time and
//! its jobs. The pages themselves are static files (`dashboard::assets`) that read this and
//! `GET /stats` with the viewer's token. Heavy series are downsampled here, on the server, so a
//! page's size does not grow with the map.

pub mod assets;
pub mod series;

use serde::Serialize;

use crate::model::MapId;
use crate::store::StoreResult;
use crate::store::dashboard::{DashboardStore, MapSummary};

pub use series::{FloorPlan, LatencyBin, SessionGrowth};

/// Keyframes drawn on a floor plan at most (every `stride`-th keyframe of each session beyond).
pub const FLOOR_PLAN_POINTS: usize = 5_000;
/// Growth samples per session at most.
pub const GROWTH_POINTS: usize = 200;
/// Bins of the relocalization time series, and the window they cover.
pub const ATTEMPT_BINS: usize = 48;
pub const ATTEMPT_WINDOW_S: f64 = 86_400.0;
/// Attempts read for the series at most (the newest).
pub const ATTEMPT_SAMPLES: u32 = 200_000;
/// Jobs listed.
pub const RECENT_JOBS: u32 = 20;

/// Successes out of attempts over a window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rate {
    pub attempts: u64,
    pub localized: u64,
    /// `localized / attempts`; `None` without attempts.
    pub success_rate: Option<f64>,
}

impl Rate {
    fn new(attempts: u64, localized: u64) -> Self {
        let success_rate = (attempts > 0).then(|| localized as f64 / attempts as f64);
        Rate { attempts, localized, success_rate }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FleetMap {
    pub map: String,
    pub name: String,
    pub sessions: u64,
    pub keyframes: u64,
    pub places: u64,
    pub experiences: u64,
    pub keyframe_bytes: u64,
    pub last_upload: Option<f64>,
    pub relocalization_hour: Rate,
    pub relocalization_day: Rate,
}

impl From<MapSummary> for FleetMap {
    fn from(m: MapSummary) -> Self {
        FleetMap {
            map: m.map.to_string(),
            name: m.name,
            sessions: m.sessions,
            keyframes: m.keyframes,
            places: m.places,
            experiences: m.experiences,
            keyframe_bytes: m.keyframe_bytes,
            last_upload: m.last_upload,
            relocalization_hour: Rate::new(m.attempts_hour, m.localized_hour),
            relocalization_day: Rate::new(m.attempts_day, m.localized_day),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fleet {
    /// Unix seconds the figures were read at.
    pub at: f64,
    pub maps: Vec<FleetMap>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JobRow {
    pub job: String,
    pub kind: String,
    pub state: &'static str,
    pub progress: f64,
    pub created_at: f64,
    pub updated_at: f64,
}

/// One map's page (its sizes and per-region success come from `GET /stats`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapPage {
    pub map: String,
    pub at: f64,
    pub floor_plan: FloorPlan,
    pub growth: Vec<SessionGrowth>,
    /// Relocalization outcomes and latency over the last day, `ATTEMPT_BINS` bins.
    pub relocalization: Vec<LatencyBin>,
    pub jobs: Vec<JobRow>,
}

/// The maps `sees` admits, with their summaries.
pub async fn fleet(
    store: &dyn DashboardStore,
    now: f64,
    sees: impl Fn(MapId) -> bool,
) -> StoreResult<Fleet> {
    let maps = store.map_summaries(now).await?;
    Ok(Fleet {
        at: now,
        maps: maps.into_iter().filter(|m| sees(m.map)).map(FleetMap::from).collect(),
    })
}

/// Everything one map's page draws besides `/stats`.
pub async fn map_page(store: &dyn DashboardStore, map: MapId, now: f64) -> StoreResult<MapPage> {
    let (sessions, keyframes) = store.floor_plan(map).await?;
    let growth = store.session_growth(map).await?;
    let attempts = store.attempts_since(map, now - ATTEMPT_WINDOW_S, ATTEMPT_SAMPLES).await?;
    let jobs = store.recent_jobs(map, RECENT_JOBS).await?;
    Ok(MapPage {
        map: map.to_string(),
        at: now,
        floor_plan: series::floor_plan(&sessions, &keyframes, FLOOR_PLAN_POINTS),
        growth: series::growth_by_session(&growth, GROWTH_POINTS),
        relocalization: series::latency_bins(&attempts, now - ATTEMPT_WINDOW_S, now, ATTEMPT_BINS),
        jobs: jobs
            .into_iter()
            .map(|j| JobRow {
                job: crate::tasks::job_ref(j.map, j.id),
                kind: j.kind,
                state: j.state.as_str(),
                progress: j.progress,
                created_at: j.created_at,
                updated_at: j.updated_at,
            })
            .collect(),
    })
}
