//! Recovery: what the server does at start, and when writes commit again after a storage fault,
//! so that no work is left half-done for good.
//!
//! At start (before `/readyz` answers 200; until then every route answers `503 starting`): jobs a previous
//! process left queued or running are re-queued or failed with a reason ([`resume_decision`]),
//! a map without any vocabulary adopts the generic one (unless the server runs without it),
//! every keyframe gets a BoW vector under its map's active vocabulary, and a map without a
//! vocabulary of its own that is due for automatic training gets one queued. While writes are
//! refused ([`StorageHealth`]), a probe write runs every [`PROBE_INTERVAL`]; once it commits, the
//! job ends the store refused are written, and indexing and automatic training catch up.

use std::time::Duration;

use super::TaskQueue;
use super::merge::{self, MERGE_JOB, MergeRequest};
use super::vocabulary::IndexingError;
use super::vocabulary::{self, IMPORT_JOB, TRAIN_JOB, TrainRequest};
use crate::model::{JobInfo, JobState};
use crate::store::health::StorageHealth;

/// How often a degraded store is probed for space.
pub const PROBE_INTERVAL: Duration = Duration::from_secs(1);

/// The default training (what automatic training runs) when a job kept no request.
const DEFAULT_TRAINING: TrainRequest = TrainRequest { k: 10, levels: None };

/// What becomes of a job a previous process left unfinished.
#[derive(Debug, Clone, PartialEq)]
pub enum Resume {
    /// Trained again under its id, with the request it was started with.
    Train(TrainRequest),
    /// Merged again under its id, with the request it was started with: its write-back had not
    /// committed (that commit ends the job).
    Merge(MergeRequest),
    /// Failed, with the reason shown in its report.
    Fail(&'static str),
}

/// The rule: a map's *first* training (the map has no vocabulary of its own: none, so it
/// answers 409 to retrieval until one exists, or only the generic one) is re-queued, and so is
/// a merge that kept its request (the operator asked for it and none of it was written);
/// everything else fails with a reason the
/// operator can act on. A later training is not re-run behind the operator's back (the map
/// keeps the vocabulary that was active), and an import's upload was never kept.
pub fn resume_decision(job: &JobInfo, map_has_own_vocabulary: bool) -> Resume {
    let kept = job.report.as_ref().and_then(|r| r.get("request"));
    match job.kind.as_str() {
        TRAIN_JOB if !map_has_own_vocabulary => {
            Resume::Train(kept.and_then(TrainRequest::from_json).unwrap_or(DEFAULT_TRAINING))
        }
        TRAIN_JOB => Resume::Fail(
            "interrupted when its node stopped: the map keeps the vocabulary that was active \
             then; train again to replace it",
        ),
        IMPORT_JOB => Resume::Fail(
            "interrupted when its node stopped: the uploaded vocabulary is not kept; PUT it \
             again",
        ),
        MERGE_JOB => match kept.and_then(MergeRequest::from_json) {
            Some(req) => Resume::Merge(req),
            None => Resume::Fail("interrupted when its node stopped: submit the merge again"),
        },
        _ => Resume::Fail("interrupted when its node stopped"),
    }
}

/// What [`recover_at_start`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StartRecovery {
    pub requeued: usize,
    pub failed: usize,
    /// Keyframes that had no BoW vector under their map's active vocabulary.
    pub indexed: usize,
    pub trainings_started: usize,
}

/// Resume or fail interrupted jobs, index every map completely and start due trainings. Call
/// once, after the in-memory indexes are loaded and before serving.
pub async fn recover_at_start(tasks: &TaskQueue) -> Result<StartRecovery, IndexingError> {
    let mut done = recover_jobs(tasks).await?;
    let caught_up = catch_up(tasks).await?;
    done.indexed = caught_up.0;
    done.trainings_started = caught_up.1;
    Ok(done)
}

/// How often a node sharing its store looks for jobs whose node died.
pub const ORPHAN_INTERVAL: Duration = Duration::from_secs(5);

/// Runs for the server's lifetime when several nodes share the store: re-queue or fail the jobs
/// of nodes that died (their leases ran out), as a restarted node does with its own.
pub async fn watch_orphaned_jobs(tasks: TaskQueue) {
    loop {
        tokio::time::sleep(ORPHAN_INTERVAL).await;
        match recover_jobs(&tasks).await {
            Ok(done) if done != StartRecovery::default() => {
                tracing::warn!(?done, "took over the jobs of a node that stopped")
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "looking for orphaned jobs failed"),
        }
    }
}

/// Re-queue or fail the jobs [`crate::store::JobStore::unfinished_jobs`] hands over.
async fn recover_jobs(tasks: &TaskQueue) -> Result<StartRecovery, IndexingError> {
    let mut done = StartRecovery::default();
    for job in tasks.store().unfinished_jobs().await? {
        let has_own_vocabulary = tasks.indexes().map(job.map).has_own_vocabulary();
        match resume_decision(&job, has_own_vocabulary) {
            Resume::Train(req) => {
                requeue(tasks, &job, req.to_json()).await?;
                tasks
                    .run_queued(job.map, job.id, TRAIN_JOB, move |ctx| vocabulary::train(ctx, req));
                done.requeued += 1;
            }
            Resume::Merge(req) => {
                requeue(tasks, &job, req.to_json()).await?;
                tasks.run_queued(job.map, job.id, MERGE_JOB, move |ctx| merge::merge(ctx, req));
                done.requeued += 1;
            }
            Resume::Fail(reason) => {
                let report = super::interrupted_report(reason);
                tasks
                    .store()
                    .update_job(job.map, job.id, JobState::Failed, 0.0, Some(&report))
                    .await?;
                done.failed += 1;
            }
        }
        let (map, id, kind) = (job.map, job.id, job.kind);
        tracing::warn!(%map, job = %id, kind, "job interrupted when its node stopped");
    }
    Ok(done)
}

/// Mark `job` queued again, keeping `request`.
async fn requeue(
    tasks: &TaskQueue,
    job: &JobInfo,
    request: serde_json::Value,
) -> Result<(), IndexingError> {
    let report = serde_json::json!({
        "request": request,
        "requeued": "interrupted when its node stopped; queued again",
    });
    tasks.store().update_job(job.map, job.id, JobState::Queued, 0.0, Some(&report)).await?;
    Ok(())
}

/// Give maps without a vocabulary the generic one (when the queue adopts it), index every map's
/// keyframes missing from its index and start due trainings; returns `(keyframes indexed,
/// trainings started)`.
async fn catch_up(tasks: &TaskQueue) -> Result<(usize, usize), IndexingError> {
    let (mut indexed, mut started) = (0, 0);
    for m in tasks.store().list_maps().await? {
        let map_index = tasks.indexes().map(m.id);
        // The in-memory index mirrors the store here; `adopt_generic` checks the store again.
        if tasks.adopts_generic_vocabulary() && map_index.vocabulary().is_none() {
            vocabulary::adopt_generic(tasks.store(), &map_index, m.id).await?;
        }
        indexed += vocabulary::index_missing(tasks.store(), &map_index, m.id).await?;
        started += usize::from(vocabulary::auto_train_if_due(tasks, m.id).await?.is_some());
    }
    Ok((indexed, started))
}

/// Runs for the server's lifetime: while the store is degraded, probe it every
/// [`PROBE_INTERVAL`]; once a probe commits, mark it healthy and catch up.
pub async fn watch_storage(tasks: TaskQueue) {
    let health: &StorageHealth = tasks.health();
    loop {
        health.wait_degraded().await;
        tokio::time::sleep(PROBE_INTERVAL).await;
        match tasks.store().probe_write().await {
            Ok(()) => {
                if health.clear() {
                    let unwritten = tasks.record_unrecorded().await;
                    if let Err(e) = catch_up(&tasks).await {
                        if let IndexingError::Store(e) = &e {
                            health.observe(e);
                        }
                        tracing::warn!(error = %e, "catching up after the storage fault failed");
                    }
                    if unwritten > 0 {
                        tracing::warn!(unwritten, "job ends still unrecorded");
                    }
                }
            }
            Err(e) if e.fault().is_some() => health.observe(&e),
            Err(e) => tracing::warn!(error = %e, "storage probe failed"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{JobId, MapId};

    fn job(kind: &str, report: Option<serde_json::Value>) -> JobInfo {
        JobInfo {
            map: MapId(1),
            id: JobId(1),
            kind: kind.into(),
            state: JobState::Running,
            progress: 0.4,
            report,
            created_at: 0.0,
            updated_at: 0.0,
        }
    }

    #[test]
    fn a_first_training_is_requeued_with_its_request_and_the_rest_fail() {
        let asked = TrainRequest { k: 8, levels: Some(3) };
        let kept = Some(serde_json::json!({ "request": asked.to_json() }));
        assert_eq!(resume_decision(&job(TRAIN_JOB, kept.clone()), false), Resume::Train(asked));
        assert_eq!(resume_decision(&job(TRAIN_JOB, None), false), Resume::Train(DEFAULT_TRAINING));
        for (kind, has_vocabulary) in
            [(TRAIN_JOB, true), (IMPORT_JOB, false), (MERGE_JOB, true), ("other", false)]
        {
            let decision = resume_decision(&job(kind, kept.clone()), has_vocabulary);
            assert!(matches!(decision, Resume::Fail(r) if r.starts_with("interrupted")), "{kind}");
        }
    }

    #[test]
    fn a_merge_that_kept_its_request_is_run_again() {
        use crate::model::SessionId;
        let asked = MergeRequest {
            sessions: vec![SessionId(2), SessionId(5)],
            ground_truth: Default::default(),
            dry_run: false,
        };
        let kept = Some(serde_json::json!({ "request": asked.to_json() }));
        assert_eq!(resume_decision(&job(MERGE_JOB, kept), true), Resume::Merge(asked.clone()));
        assert_eq!(MergeRequest::from_json(&asked.to_json()), Some(asked));
        let odd = serde_json::json!({ "sessions": ["02"], "dry_run": false });
        assert_eq!(MergeRequest::from_json(&odd), None, "not a canonical session id");
    }

    #[test]
    fn train_requests_round_trip_through_json() {
        for req in [TrainRequest { k: 10, levels: None }, TrainRequest { k: 64, levels: Some(8) }] {
            assert_eq!(TrainRequest::from_json(&req.to_json()), Some(req));
        }
        assert_eq!(TrainRequest::from_json(&serde_json::json!({ "k": -1, "levels": null })), None);
    }
}
