//! The task queue: long jobs (vocabulary training, re-indexing, merges) run in the background,
//! one at a time per server, with their state, progress and report persisted in the `jobs` table
//! so `GET /v1/jobs/{job}` can follow them. Jobs a previous process left unfinished are
//! re-queued or failed with a reason at start (`recovery`): they are never silently lost. After
//! every job, keyframes missing from the map's index are indexed. On shutdown
//! ([`TaskQueue::shutdown`]) queued jobs do not start and a running one may finish within the
//! grace period; after it, the job is let go of and stays queued / running in the table for the
//! next start to deal with.

mod error;
pub mod follow;
pub mod merge;
pub mod recovery;
pub mod vocabulary;

use std::collections::HashMap;
use std::future::Future;
use std::sync::{Arc, Mutex};

use tokio::sync::{Semaphore, watch};

use crate::indexes::Indexes;
use crate::model::{JobId, JobState, MapId};
use crate::shutdown::{InFlight, Phase};
use crate::store::health::StorageHealth;
use crate::store::{MapStore, StoreResult};

pub use error::{JobError, interrupted_report};

/// What a job's future resolves to: its report (any serialisable value) or why it failed.
pub type JobResult<R> = Result<R, JobError>;

/// What a running job may use.
#[derive(Clone)]
pub struct TaskContext {
    pub store: Arc<dyn MapStore>,
    pub indexes: Arc<Indexes>,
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

/// How a job ended, as `GET /v1/jobs/{job}` reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct JobEnd {
    pub state: JobState,
    pub report: serde_json::Value,
}

/// Runs jobs one at a time (CPU-heavy work must not starve relocalization queries; their CPU
/// work runs on `crate::background`'s low-priority threads).
#[derive(Clone)]
pub struct TaskQueue {
    store: Arc<dyn MapStore>,
    indexes: Arc<Indexes>,
    health: Arc<StorageHealth>,
    slots: Arc<Semaphore>,
    /// Job ends the store refused to record (a storage fault): reported from here and written
    /// once writes commit again ([`TaskQueue::record_unrecorded`]); a restart before then
    /// fails the job at start.
    unrecorded: Arc<Mutex<HashMap<(MapId, JobId), JobEnd>>>,
    /// Job tasks queued or running.
    jobs: Arc<InFlight>,
    /// Jobs waiting, running and ended since start, for `/metrics`.
    counts: Arc<JobCounts>,
    phase: Arc<watch::Sender<Phase>>,
    /// Maps without a vocabulary adopt the shipped generic one (at creation and at start).
    generic_vocabulary: bool,
}

/// Jobs by state since the process started.
#[derive(Debug, Default)]
pub struct JobCounts {
    queued: std::sync::atomic::AtomicI64,
    running: std::sync::atomic::AtomicI64,
    ended: Mutex<std::collections::BTreeMap<(String, &'static str), u64>>,
}

impl JobCounts {
    fn add(counter: &std::sync::atomic::AtomicI64, by: i64) {
        counter.fetch_add(by, std::sync::atomic::Ordering::Relaxed);
    }

    /// `(queued, running)` now.
    pub fn active(&self) -> (u64, u64) {
        let get = |c: &std::sync::atomic::AtomicI64| {
            c.load(std::sync::atomic::Ordering::Relaxed).max(0) as u64
        };
        (get(&self.queued), get(&self.running))
    }

    /// Ended jobs by `(kind, state)`.
    pub fn ended(&self) -> Vec<((String, &'static str), u64)> {
        let m = self.ended.lock().unwrap_or_else(|p| p.into_inner());
        m.iter().map(|(k, v)| (k.clone(), *v)).collect()
    }
}

impl TaskQueue {
    pub fn counts(&self) -> &JobCounts {
        &self.counts
    }

    pub fn new(
        store: Arc<dyn MapStore>,
        indexes: Arc<Indexes>,
        health: Arc<StorageHealth>,
    ) -> Self {
        TaskQueue {
            store,
            indexes,
            health,
            slots: Arc::new(Semaphore::new(1)),
            unrecorded: Arc::default(),
            jobs: Arc::default(),
            counts: Arc::default(),
            phase: Arc::new(watch::Sender::new(Phase::Serving)),
            generic_vocabulary: false,
        }
    }

    /// Whether maps without a vocabulary adopt the shipped generic one
    /// ([`vocabulary::adopt_generic`]); off unless set.
    pub fn with_generic_vocabulary(mut self, on: bool) -> Self {
        self.generic_vocabulary = on;
        self
    }

    pub fn adopts_generic_vocabulary(&self) -> bool {
        self.generic_vocabulary
    }

    /// Stop starting jobs, give the running one until `deadline`, then let go of it (its row
    /// stays `running` for the next start). Resolves when no job task is left.
    pub async fn shutdown(&self, deadline: tokio::time::Instant) {
        self.phase.send_replace(Phase::Stopping);
        if tokio::time::timeout_at(deadline, self.jobs.wait_idle()).await.is_err() {
            tracing::warn!(
                "a job is still running at the end of the grace period: left for the next start"
            );
            self.phase.send_replace(Phase::Aborting);
            self.jobs.wait_idle().await;
        }
    }

    pub fn store(&self) -> &dyn MapStore {
        self.store.as_ref()
    }

    pub fn indexes(&self) -> &Indexes {
        &self.indexes
    }

    pub fn health(&self) -> &Arc<StorageHealth> {
        &self.health
    }

    /// Queue a job; returns its id at once.
    pub async fn spawn<F, Fut, R>(&self, map: MapId, kind: &str, run: F) -> StoreResult<JobId>
    where
        F: FnOnce(TaskContext) -> Fut + Send + 'static,
        Fut: Future<Output = JobResult<R>> + Send + 'static,
        R: serde::Serialize,
    {
        let job = self.store.create_job(map, kind).await?;
        self.run_queued(map, job, kind, run);
        Ok(job)
    }

    /// [`TaskQueue::spawn`] keeping `request` in the queued job's report (`{"request": …}`),
    /// so a restart can queue the same work again.
    pub async fn spawn_with_request<F, Fut, R>(
        &self,
        map: MapId,
        kind: &str,
        request: serde_json::Value,
        run: F,
    ) -> StoreResult<JobId>
    where
        F: FnOnce(TaskContext) -> Fut + Send + 'static,
        Fut: Future<Output = JobResult<R>> + Send + 'static,
        R: serde::Serialize,
    {
        let job = self.store.create_job(map, kind).await?;
        let report = serde_json::json!({ "request": request });
        self.store.update_job(map, job, JobState::Queued, 0.0, Some(&report)).await?;
        self.run_queued(map, job, kind, run);
        Ok(job)
    }

    /// Run a job whose row is already `queued` (a new one, or one re-queued at start).
    pub fn run_queued<F, Fut, R>(&self, map: MapId, job: JobId, kind: &str, run: F)
    where
        F: FnOnce(TaskContext) -> Fut + Send + 'static,
        Fut: Future<Output = JobResult<R>> + Send + 'static,
        R: serde::Serialize,
    {
        let ctx =
            TaskContext { store: self.store.clone(), indexes: self.indexes.clone(), map, job };
        let queue = self.clone();
        let kind = kind.to_owned();
        let guard = self.jobs.enter();
        let mut phase = self.phase.subscribe();
        JobCounts::add(&self.counts.queued, 1);
        tokio::spawn(async move {
            let _guard = guard;
            let permit = tokio::select! {
                permit = queue.slots.clone().acquire_owned() => permit,
                _ = phase.wait_for(|p| *p >= Phase::Stopping) => {
                    tracing::info!(%map, %job, kind, "shutting down: job left queued");
                    JobCounts::add(&queue.counts.queued, -1);
                    return;
                }
            };
            JobCounts::add(&queue.counts.queued, -1);
            let Ok(_permit) = permit else { return };
            JobCounts::add(&queue.counts.running, 1);
            if let Err(e) = queue.store.update_job(map, job, JobState::Running, 0.0, None).await {
                queue.health.observe(&e);
            }
            tracing::info!(%map, %job, kind, "job started");
            let outcome = tokio::select! {
                outcome = run(ctx) => outcome,
                _ = phase.wait_for(|p| *p >= Phase::Aborting) => {
                    tracing::warn!(%map, %job, kind, "job interrupted by shutdown");
                    JobCounts::add(&queue.counts.running, -1);
                    return;
                }
            };
            JobCounts::add(&queue.counts.running, -1);
            let outcome = outcome.and_then(|r| Ok(serde_json::to_value(r)?));
            if let Err(e) = &outcome
                && e.ended_elsewhere()
            {
                tracing::warn!(%map, %job, kind, error = %e, "job ended elsewhere; nothing written");
                return;
            }
            let end = match outcome {
                Ok(report) => JobEnd { state: JobState::Done, report },
                Err(error) => {
                    tracing::warn!(%map, %job, kind, %error, code = error.code(), "job failed");
                    if let Some(fault) = error.storage_fault() {
                        queue.health.observe(fault);
                    }
                    JobEnd { state: JobState::Failed, report: error.report() }
                }
            };
            tracing::info!(%map, %job, kind, state = end.state.as_str(), "job ended");
            if let Ok(mut ended) = queue.counts.ended.lock() {
                *ended.entry((kind.clone(), end.state.as_str())).or_insert(0) += 1;
            }
            queue.after_job(map, job, end).await;
        });
    }

    /// Record a job's end and index what the job left unindexed (uploads racing a vocabulary
    /// swap, a swap that failed half-way).
    async fn after_job(&self, map: MapId, job: JobId, end: JobEnd) {
        self.record_end(map, job, end).await;
        let map_index = self.indexes.map(map);
        if let Err(e) = vocabulary::index_missing(self.store.as_ref(), &map_index, map).await {
            if let vocabulary::IndexingError::Store(e) = &e {
                self.health.observe(e);
            }
            tracing::warn!(error = %e, %map, "could not index keyframes after the job");
        }
    }

    async fn record_end(&self, map: MapId, job: JobId, end: JobEnd) {
        let progress = if end.state == JobState::Done { 1.0 } else { 0.0 };
        match self.store.update_job(map, job, end.state, progress, Some(&end.report)).await {
            Ok(()) => {
                self.unrecorded_ends().remove(&(map, job));
            }
            Err(e) => {
                self.health.observe(&e);
                tracing::error!(error = %e, %job, "could not record the job's end; kept in memory");
                self.unrecorded_ends().insert((map, job), end);
            }
        }
    }

    fn unrecorded_ends(&self) -> std::sync::MutexGuard<'_, HashMap<(MapId, JobId), JobEnd>> {
        // A panic while holding this lock leaves a consistent map: recover it.
        self.unrecorded.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// How a job ended when the store could not record it yet.
    pub fn unrecorded_end(&self, map: MapId, job: JobId) -> Option<JobEnd> {
        self.unrecorded_ends().get(&(map, job)).cloned()
    }

    /// Write the job ends the store refused earlier; returns how many are still unwritten.
    pub async fn record_unrecorded(&self) -> usize {
        let pending: Vec<_> = self.unrecorded_ends().drain().collect();
        for ((map, job), end) in pending {
            self.record_end(map, job, end).await;
        }
        self.unrecorded_ends().len()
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

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::store::SqliteStore;
    use crate::store::prelude::*;

    async fn state(store: &SqliteStore, map: MapId, job: JobId) -> JobState {
        store.get_job(map, job).await.expect("job").state
    }

    /// A queue over a fresh SQLite store holding one empty map (the directory keeps the file).
    async fn queue_on_a_new_map() -> (tempfile::TempDir, Arc<SqliteStore>, MapId, TaskQueue) {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Arc::new(SqliteStore::open(&dir.path().join("t.db")).await.expect("store"));
        let (indexes, _) = Indexes::load(store.as_ref()).await.expect("indexes");
        let map = store.create_map("m").await.expect("map").id;
        let queue = TaskQueue::new(store.clone(), Arc::new(indexes), Arc::default());
        (dir, store, map, queue)
    }

    async fn wait_running(store: &SqliteStore, map: MapId, job: JobId) {
        for _ in 0..3000 {
            if state(store, map, job).await == JobState::Running {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("job {job} never started");
    }

    #[tokio::test]
    async fn shutdown_lets_go_of_a_job_that_outlives_the_grace_period() {
        let (_dir, store, map, queue) = queue_on_a_new_map().await;
        let stuck = queue
            .spawn(map, "test", |_| std::future::pending::<JobResult<()>>())
            .await
            .expect("spawn");
        let queued =
            queue.spawn(map, "test", |_| async { Ok(serde_json::json!({})) }).await.expect("spawn");
        wait_running(&store, map, stuck).await;

        let grace = tokio::time::Instant::now() + Duration::from_millis(200);
        tokio::time::timeout(Duration::from_secs(30), queue.shutdown(grace))
            .await
            .expect("shutdown is bounded by the grace period");
        // Neither was finished nor failed: both are left for the next start.
        assert_eq!(state(&store, map, stuck).await, JobState::Running);
        assert_eq!(state(&store, map, queued).await, JobState::Queued);
    }

    #[tokio::test]
    async fn shutdown_waits_for_a_job_that_ends_within_the_grace_period() {
        let (_dir, store, map, queue) = queue_on_a_new_map().await;
        let (release, released) = tokio::sync::oneshot::channel::<()>();
        let job = queue
            .spawn(map, "test", |_| async move {
                let _ = released.await;
                Ok(serde_json::json!({"finished": true}))
            })
            .await
            .expect("spawn");
        wait_running(&store, map, job).await;
        let grace = tokio::time::Instant::now() + Duration::from_secs(60);
        let shutdown = queue.shutdown(grace);
        tokio::pin!(shutdown);
        tokio::select! {
            _ = &mut shutdown => panic!("shutdown returned while the job ran"),
            _ = tokio::time::sleep(Duration::from_millis(100)) => {}
        }
        let _ = release.send(());
        tokio::time::timeout(Duration::from_secs(30), shutdown).await.expect("shutdown ends");
        assert_eq!(state(&store, map, job).await, JobState::Done);
    }

    #[tokio::test]
    async fn a_failed_job_reports_why_with_a_code() {
        let (_dir, store, map, queue) = queue_on_a_new_map().await;
        // An empty map has no descriptors to train on.
        let req = vocabulary::TrainRequest { k: 10, levels: None };
        let job = vocabulary::spawn_training(&queue, map, req).await.expect("spawn");
        let mut info = store.get_job(map, job).await.expect("job");
        for _ in 0..3000 {
            if info.state.is_final() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
            info = store.get_job(map, job).await.expect("job");
        }
        assert_eq!(info.state, JobState::Failed);
        let report = info.report.expect("a report");
        assert_eq!(report["code"], "map_not_ready", "{report}");
        assert!(report["error"].as_str().is_some_and(|e| e.contains("too few")), "{report}");
    }
}
