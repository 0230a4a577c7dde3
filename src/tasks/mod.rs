//! The task queue: long jobs (vocabulary training, re-indexing, merges) run in the background,
//! one at a time per server, with their state, progress and report persisted in the `jobs` table
//! so `GET /v1/jobs/{job}` can follow them. Jobs a previous process left unfinished are marked
//! failed at start (they are never silently lost).

pub mod merge;
pub mod vocabulary;

use std::future::Future;
use std::sync::Arc;

use tokio::sync::Semaphore;

use crate::engine::Engine;
use crate::model::{JobId, JobState, MapId};
use crate::store::{MapStore, StoreResult};

/// What a running job may use.
#[derive(Clone)]
pub struct TaskContext {
    pub store: Arc<dyn MapStore>,
    pub engine: Arc<Engine>,
    pub map: MapId,
    pub job: JobId,
}

impl TaskContext {
    /// Persist progress in [0, 1]; a failure to record progress does not stop the job.
    pub async fn progress(&self, fraction: f64) {
        if let Err(e) =
            self.store.update_job(self.map, self.job, JobState::Running, fraction, None).await
        {
            tracing::warn!(error = %e, job = %self.job, "could not record job progress");
        }
    }
}

/// Runs jobs one at a time (CPU-heavy work must not starve relocalization queries).
#[derive(Clone)]
pub struct TaskQueue {
    store: Arc<dyn MapStore>,
    engine: Arc<Engine>,
    slots: Arc<Semaphore>,
}

impl TaskQueue {
    pub fn new(store: Arc<dyn MapStore>, engine: Arc<Engine>) -> TaskQueue {
        TaskQueue { store, engine, slots: Arc::new(Semaphore::new(1)) }
    }

    /// Queue a job; returns its id at once.
    pub async fn spawn<F, Fut>(&self, map: MapId, kind: &str, run: F) -> StoreResult<JobId>
    where
        F: FnOnce(TaskContext) -> Fut + Send + 'static,
        Fut: Future<Output = Result<serde_json::Value, String>> + Send + 'static,
    {
        let job = self.store.create_job(map, kind).await?;
        let ctx = TaskContext { store: self.store.clone(), engine: self.engine.clone(), map, job };
        let slots = self.slots.clone();
        let kind = kind.to_owned();
        tokio::spawn(async move {
            let Ok(_permit) = slots.acquire_owned().await else { return };
            let store = ctx.store.clone();
            let _ = store.update_job(map, job, JobState::Running, 0.0, None).await;
            tracing::info!(%map, %job, kind, "job started");
            let (state, report) = match run(ctx).await {
                Ok(report) => (JobState::Done, report),
                Err(error) => {
                    tracing::warn!(%map, %job, kind, %error, "job failed");
                    (JobState::Failed, serde_json::json!({ "error": error }))
                }
            };
            let progress = if state == JobState::Done { 1.0 } else { 0.0 };
            if let Err(e) = store.update_job(map, job, state, progress, Some(&report)).await {
                tracing::error!(error = %e, %job, "could not record the job's end");
            }
            tracing::info!(%map, %job, kind, state = state.as_str(), "job ended");
        });
        Ok(job)
    }
}

/// The external job id: `"<map>-<job>"`, so a job id alone finds its map's shard.
pub fn job_ref(map: MapId, job: JobId) -> String {
    format!("{map}-{job}")
}

pub fn parse_job_ref(s: &str) -> Option<(MapId, JobId)> {
    let (m, j) = s.split_once('-')?;
    Some((m.parse().ok()?, j.parse().ok()?))
}
