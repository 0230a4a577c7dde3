//! Domain types exchanged by api, store and pipeline: `lifemap_pipeline::model` (ids, batches,
//! stored keyframes, sessions), plus the job rows, whose report is JSON.

pub use lifemap_pipeline::model::*;

#[derive(Debug, Clone, PartialEq)]
pub struct JobInfo {
    pub map: MapId,
    pub id: JobId,
    pub kind: String,
    pub state: JobState,
    pub progress: f64,
    pub report: Option<serde_json::Value>,
    pub created_at: f64,
    pub updated_at: f64,
}
