//! The dashboard's read side of the store: fleet summaries and the rows a map's page draws.
//! Only reads; every figure comes from indexed queries grouped over all maps at once, so the
//! fleet page costs the same few statements whatever the number of maps.

use async_trait::async_trait;

use super::StoreResult;
use crate::geometry::Pose;
use crate::model::{JobInfo, MapId, SessionId};

/// One map's sizes and recent relocalization outcomes.
#[derive(Debug, Clone, PartialEq)]
pub struct MapSummary {
    pub map: MapId,
    pub name: String,
    pub sessions: u64,
    pub keyframes: u64,
    pub places: u64,
    pub experiences: u64,
    /// Bytes of the map's keyframe rows (descriptors, keypoints, observations).
    pub keyframe_bytes: u64,
    /// Unix seconds of the last upload batch, if any.
    pub last_upload: Option<f64>,
    pub attempts_hour: u64,
    pub localized_hour: u64,
    pub attempts_day: u64,
    pub localized_day: u64,
}

impl MapSummary {
    /// A map with nothing counted yet.
    pub fn new(map: MapId, name: String) -> Self {
        MapSummary {
            map,
            name,
            sessions: 0,
            keyframes: 0,
            places: 0,
            experiences: 0,
            keyframe_bytes: 0,
            last_upload: None,
            attempts_hour: 0,
            localized_hour: 0,
            attempts_day: 0,
            localized_day: 0,
        }
    }
}

/// A map's sizes as the writes keep them (migration 0007's counters: one row per map, no scan).
#[derive(Debug, Clone, PartialEq)]
pub struct MapSizes {
    pub map: MapId,
    pub sessions: u64,
    pub keyframes: u64,
    pub keyframe_bytes: u64,
    pub map_points: u64,
    pub places: u64,
    pub experiences: u64,
    /// Distance driven by all sessions, metres.
    pub distance_m: f64,
    /// Relocalization attempts by outcome, ascending by status.
    pub attempts: Vec<(String, u64)>,
}

/// A session as the floor plan needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanSession {
    pub session: SessionId,
    pub robot: String,
    pub label: Option<String>,
    pub state: String,
    /// `T_map←session`; `None` while the session is not in the map frame.
    pub map_from_session: Option<Pose>,
    pub distance_m: f64,
}

/// A keyframe's position in its session's frame (translation of `T_session←camera`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanKeyframe {
    pub session: SessionId,
    pub position: [f64; 3],
    pub experience: Option<i64>,
}

/// One upload batch's growth sample of one session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionGrowthSample {
    pub session: SessionId,
    pub distance_m: f64,
    pub keyframes: u64,
}

/// One relocalization attempt on the time axis.
#[derive(Debug, Clone, PartialEq)]
pub struct AttemptSample {
    pub at: f64,
    pub status: String,
    pub latency_us: u64,
}

#[async_trait]
pub trait DashboardStore: Send + Sync + 'static {
    /// Every map's sizes, ascending by map id.
    async fn map_sizes(&self) -> StoreResult<Vec<MapSizes>>;
    /// Every map's summary; `now` (unix seconds) anchors the last hour and day.
    async fn map_summaries(&self, now: f64) -> StoreResult<Vec<MapSummary>>;
    /// The map's sessions and every keyframe position, in keyframe id order.
    async fn floor_plan(&self, map: MapId) -> StoreResult<(Vec<PlanSession>, Vec<PlanKeyframe>)>;
    /// Per-session growth samples, oldest first (samples before migration 0006 have none).
    async fn session_growth(&self, map: MapId) -> StoreResult<Vec<SessionGrowthSample>>;
    /// Attempts since `since` (unix seconds), oldest first, at most `limit` (the newest kept).
    async fn attempts_since(
        &self,
        map: MapId,
        since: f64,
        limit: u32,
    ) -> StoreResult<Vec<AttemptSample>>;
    /// The newest `limit` jobs, without their reports.
    async fn recent_jobs(&self, map: MapId, limit: u32) -> StoreResult<Vec<JobInfo>>;
}
