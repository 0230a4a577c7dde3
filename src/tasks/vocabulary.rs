//! Vocabulary jobs: train on the map's own descriptors or import a DBoW2 text vocabulary, then
//! re-index every stored keyframe under it, then swap it in.
//!
//! A new map starts on the generic vocabulary lifemap ships ([`adopt_generic`], unless the server
//! runs without it). Automatic training rule: a map without a vocabulary of its own gets one
//! trained as soon as it stores at least [`AUTO_TRAIN_MIN_KEYFRAMES`] keyframes and
//! [`AUTO_TRAIN_MIN_DESCRIPTORS`] descriptors (enough for ~5 descriptors per word at the chosen
//! depth); the re-index after training moves every keyframe to it. A map with no vocabulary at
//! all stores uploads without indexing them until then.

use std::sync::Arc;

use super::{JobError, JobResult, TaskContext, TaskQueue};
use crate::indexes::{IndexError, MapIndex, bow_from_pairs, bow_to_pairs};
use crate::model::{JobId, KeyframeId, MapId, VocabularyId, VocabularySource};
use crate::store::{MapStore, StoreResult};
use crate::vocab::{TrainParams, Vocabulary};

pub use crate::indexes::IndexingError;

pub const AUTO_TRAIN_MIN_KEYFRAMES: u64 = 50;
pub const AUTO_TRAIN_MIN_DESCRIPTORS: u64 = 50_000;
/// Keyframes sampled (evenly over the map) to train on.
pub const TRAIN_MAX_KEYFRAMES: usize = 2_000;
const REINDEX_CHUNK: usize = 200;
/// The job kinds of this module.
pub const TRAIN_JOB: &str = "vocabulary_train";
pub const IMPORT_JOB: &str = "vocabulary_import";

/// Depth for a k-ary tree over `descriptors` training descriptors: the deepest `L ≤ 6` with
/// `k^L ≤ descriptors / 5`, at least 2.
pub fn auto_levels(k: u32, descriptors: u64) -> u32 {
    let mut levels = 1;
    while levels < 6 && (k as f64).powi(levels as i32 + 1) <= descriptors as f64 / 5.0 {
        levels += 1;
    }
    levels.max(2)
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainRequest {
    pub k: u32,
    /// `None` picks [`auto_levels`].
    pub levels: Option<u32>,
}

impl TrainRequest {
    pub fn to_json(self) -> serde_json::Value {
        serde_json::json!({ "k": self.k, "levels": self.levels })
    }

    /// The request kept by [`TrainRequest::to_json`]; `None` when it is not one.
    pub fn from_json(v: &serde_json::Value) -> Option<TrainRequest> {
        let k = u32::try_from(v.get("k")?.as_u64()?).ok()?;
        let levels = match v.get("levels")? {
            serde_json::Value::Null => None,
            l => Some(u32::try_from(l.as_u64()?).ok()?),
        };
        Some(TrainRequest { k, levels })
    }
}

/// A done `vocabulary_train` job's report.
#[derive(Debug, serde::Serialize)]
pub struct TrainReport {
    pub vocabulary: String,
    pub k: u32,
    pub levels: u32,
    pub words: u64,
    pub training_descriptors: u64,
    pub train_seconds: f64,
    pub keyframes_indexed: usize,
}

/// A done `vocabulary_import` job's report.
#[derive(Debug, serde::Serialize)]
pub struct ImportReport {
    pub vocabulary: String,
    pub words: u64,
    pub keyframes_indexed: usize,
}

pub async fn train(ctx: TaskContext, req: TrainRequest) -> JobResult<TrainReport> {
    let docs = ctx.store.training_documents(ctx.map, TRAIN_MAX_KEYFRAMES).await?;
    let descriptors: u64 = docs.iter().map(|d| d.len() as u64).sum();
    if descriptors < req.k as u64 * 10 {
        return Err(JobError::map_not_ready(format!(
            "the map has {descriptors} descriptors: too few to train a vocabulary"
        )));
    }
    let levels = req.levels.unwrap_or_else(|| auto_levels(req.k, descriptors));
    let params = TrainParams { branching: req.k, depth: levels, ..TrainParams::default() };
    let started = std::time::Instant::now();
    let vocabulary =
        crate::background::spawn(move || crate::vocab::train(&docs, &params)).await??;
    let train_seconds = started.elapsed().as_secs_f64();
    ctx.progress(0.4).await;
    let text = vocabulary.to_dbow2_text();
    let info = ctx
        .store
        .save_vocabulary(
            ctx.map,
            VocabularySource::Trained,
            req.k,
            levels,
            vocabulary.num_words() as u64,
            &text,
        )
        .await?;
    let indexed = reindex(&ctx, (info.id, info.source), as_stored(&text)?, 0.4).await?;
    Ok(TrainReport {
        vocabulary: info.id.to_string(),
        k: req.k,
        levels,
        words: info.words,
        training_descriptors: descriptors,
        train_seconds,
        keyframes_indexed: indexed,
    })
}

pub async fn import(ctx: TaskContext, vocabulary: Vocabulary) -> JobResult<ImportReport> {
    let text = vocabulary.to_dbow2_text();
    let info = ctx
        .store
        .save_vocabulary(
            ctx.map,
            VocabularySource::Imported,
            vocabulary.branching(),
            vocabulary.depth(),
            vocabulary.num_words() as u64,
            &text,
        )
        .await?;
    let indexed = reindex(&ctx, (info.id, info.source), as_stored(&text)?, 0.1).await?;
    Ok(ImportReport {
        vocabulary: info.id.to_string(),
        words: info.words,
        keyframes_indexed: indexed,
    })
}

/// Where a re-index reports progress: its job, and the span `from..0.95` over `total`
/// keyframes.
struct Progress<'a> {
    ctx: &'a TaskContext,
    from: f64,
    total: u64,
}

/// Index every keyframe lacking a BoW vector under `id` in the store; returns how many. With
/// `map_index` the vectors also go into that map's in-memory inverted index (when `id` is installed
/// there).
async fn index_pending(
    store: &dyn MapStore,
    map: MapId,
    (id, vocabulary): (VocabularyId, &Arc<Vocabulary>),
    map_index: Option<&MapIndex>,
    progress: Option<&Progress<'_>>,
) -> Result<usize, IndexingError> {
    let mut after = KeyframeId(0);
    let mut done = 0usize;
    loop {
        let batch = store.keyframes_to_index(map, id, after, REINDEX_CHUNK).await?;
        let Some(last) = batch.last().map(|(k, _)| *k) else { break };
        after = last;
        let vocab = vocabulary.clone();
        let rows = crate::background::spawn(move || {
            batch
                .into_iter()
                .map(|(k, d)| (k, bow_to_pairs(&vocab.transform(&d))))
                .collect::<Vec<_>>()
        })
        .await
        .map_err(|e| IndexError::Update(format!("BoW transform failed: {e}")))?;
        done += store.write_bows(map, id, &rows).await?;
        if let Some(map_index) = map_index {
            let bows: Vec<_> = rows.iter().map(|(k, b)| (*k, bow_from_pairs(b))).collect();
            map_index.index_bows(id, bows.iter().map(|(k, b)| (*k, b)))?;
        }
        if let Some(p) = progress {
            let f = (done as f64 / p.total.max(1) as f64).min(1.0);
            p.ctx.progress(p.from + (0.95 - p.from) * f).await;
        }
    }
    Ok(done)
}

/// Index every keyframe of `map` that has no BoW vector under the active vocabulary, in the
/// store and in the in-memory index; returns how many. Safe to call at any time: it waits for a
/// vocabulary swap in progress, reloads the in-memory index if a failed swap left it behind
/// the store, and skips keyframes already indexed.
pub async fn index_missing(
    store: &dyn MapStore,
    map_index: &MapIndex,
    map: MapId,
) -> Result<usize, IndexingError> {
    let _indexing = map_index.lock_indexing().await;
    if map_index.vocabulary().map(|(id, _)| id) != store.active_vocabulary_id(map).await? {
        map_index.reload_vocabulary_index(store, map).await?;
    }
    let Some((id, vocabulary)) = map_index.vocabulary() else { return Ok(0) };
    let indexed = index_pending(store, map, (id, &vocabulary), Some(map_index), None).await?;
    if indexed > 0 {
        tracing::info!(%map, indexed, "keyframes missing from the index indexed");
    }
    Ok(indexed)
}

/// The vocabulary as a restart reads it back from its stored text (weights rounded to the
/// text's precision), so BoW vectors and scores are the same before and after a restart.
fn as_stored(text: &str) -> JobResult<Arc<Vocabulary>> {
    Vocabulary::from_dbow2_text(text).map(Arc::new).map_err(|e| {
        IndexError::Update(format!("the stored vocabulary does not parse: {e}")).into()
    })
}

/// Re-index the map under a new vocabulary, activate it, and swap the in-memory index.
async fn reindex(
    ctx: &TaskContext,
    (id, source): (VocabularyId, VocabularySource),
    vocabulary: Arc<Vocabulary>,
    from: f64,
) -> JobResult<usize> {
    let store = ctx.store.as_ref();
    let total = store.map_counts(ctx.map).await?.keyframes;
    let progress = Progress { ctx, from, total };
    let new = (id, &vocabulary);
    let mut indexed = index_pending(store, ctx.map, new, None, Some(&progress)).await?;
    // The swap, under the map's indexing lock: an upload committed under the old vocabulary
    // after the activation waits for the lock and is then indexed under the new one
    // (`index_missing`); one committed before is swept here. The new in-memory index is built
    // before the activation and installed right after it, so no reader sees the store's new
    // vocabulary while the map still answers from the old index (or from none: 409).
    let map_index = ctx.indexes.map(ctx.map);
    let _indexing = map_index.lock_indexing().await;
    indexed += switch_to(store, &map_index, ctx.map, (id, source), &vocabulary).await?;
    Ok(indexed)
}

/// The swap itself, under the map's indexing lock (the caller holds it): index the keyframes
/// still missing under `id`, build the in-memory index, activate `id` in the store and install
/// the index. Returns how many keyframes it indexed.
async fn switch_to(
    store: &dyn MapStore,
    map_index: &MapIndex,
    map: MapId,
    (id, source): (VocabularyId, VocabularySource),
    vocabulary: &Arc<Vocabulary>,
) -> Result<usize, IndexingError> {
    let indexed = index_pending(store, map, (id, vocabulary), None, None).await?;
    let built =
        MapIndex::build_vocabulary_index(store, map, (id, source), vocabulary.clone()).await?;
    store.activate_vocabulary(map, id).await?;
    map_index.install(built)?;
    Ok(indexed)
}

/// Make the shipped generic vocabulary the active one of `map` when it has no active vocabulary
/// (a new map, or one from before lifemap shipped it): store it, index the map's keyframes under
/// it, activate and install it. Returns its id, or `None` when the map already has one (checked
/// under the map's indexing lock, so it never replaces a vocabulary a job has just activated).
pub async fn adopt_generic(
    store: &dyn MapStore,
    map_index: &MapIndex,
    map: MapId,
) -> Result<Option<VocabularyId>, IndexingError> {
    use crate::generic_vocabulary as generic;
    let _indexing = map_index.lock_indexing().await;
    if store.active_vocabulary_id(map).await?.is_some() {
        return Ok(None);
    }
    let vocabulary = generic::shipped();
    let words = vocabulary.num_words() as u64;
    let info = store
        .save_vocabulary(
            map,
            VocabularySource::Generic,
            generic::K,
            generic::LEVELS,
            words,
            generic::TEXT,
        )
        .await?;
    let indexed = switch_to(store, map_index, map, (info.id, info.source), &vocabulary).await?;
    if indexed > 0 {
        tracing::info!(%map, indexed, "generic vocabulary adopted; keyframes indexed under it");
    }
    Ok(Some(info.id))
}

/// Start training when a map without a vocabulary of its own (none, or the generic one) has
/// enough descriptors (the rule above) and no training is queued or running; returns the job
/// started.
pub async fn auto_train_if_due(tasks: &TaskQueue, map: MapId) -> StoreResult<Option<JobId>> {
    let store = tasks.store();
    let counts = store.map_counts(map).await?;
    let own = tasks.indexes().map(map).has_own_vocabulary();
    if counts.keyframes < AUTO_TRAIN_MIN_KEYFRAMES
        || counts.descriptors < AUTO_TRAIN_MIN_DESCRIPTORS
        || own
        || store.job_active(map, TRAIN_JOB).await?
    {
        return Ok(None);
    }
    let req = TrainRequest { k: 10, levels: None };
    let job = spawn_training(tasks, map, req).await?;
    tracing::info!(%map, %job, "automatic vocabulary training started");
    Ok(Some(job))
}

/// Queue a training job (its request is kept in the job's report, so a restart can re-queue it).
pub async fn spawn_training(
    tasks: &TaskQueue,
    map: MapId,
    req: TrainRequest,
) -> StoreResult<JobId> {
    tasks.spawn_with_request(map, TRAIN_JOB, req.to_json(), move |ctx| train(ctx, req)).await
}

#[cfg(test)]
mod tests {
    use super::auto_levels;

    #[test]
    fn auto_levels_follows_the_rule() {
        assert_eq!(auto_levels(10, 50_000), 4);
        assert_eq!(auto_levels(10, 1_000_000), 5);
        assert_eq!(auto_levels(10, 100), 2);
        assert_eq!(auto_levels(10, 100_000_000), 6);
    }
}
