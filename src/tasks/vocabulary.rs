//! Vocabulary jobs: train on the map's own descriptors or import a DBoW2 text vocabulary, then
//! re-index every stored keyframe under it, then swap it in.
//!
//! Automatic training rule: a map without a vocabulary gets one trained as soon as it stores at
//! least [`AUTO_TRAIN_MIN_KEYFRAMES`] keyframes and [`AUTO_TRAIN_MIN_DESCRIPTORS`] descriptors
//! (enough for ~5 descriptors per word at the chosen depth). Until then uploads are stored and
//! simply not indexed; the re-index after training indexes them all.

use std::sync::Arc;

use super::TaskContext;
use crate::engine::{bow_from_pairs, bow_to_pairs};
use crate::model::{KeyframeId, VocabularyId, VocabularySource};
use crate::vocab::{TrainParams, Vocabulary};

pub const AUTO_TRAIN_MIN_KEYFRAMES: u64 = 50;
pub const AUTO_TRAIN_MIN_DESCRIPTORS: u64 = 50_000;
/// Keyframes sampled (evenly over the map) to train on.
pub const TRAIN_MAX_KEYFRAMES: usize = 2_000;
const REINDEX_CHUNK: usize = 200;

/// Depth for a k-ary tree over `descriptors` training descriptors: the deepest `L ≤ 6` with
/// `k^L ≤ descriptors / 5`, at least 2.
pub fn auto_levels(k: u32, descriptors: u64) -> u32 {
    let mut levels = 1;
    while levels < 6 && (k as f64).powi(levels as i32 + 1) <= descriptors as f64 / 5.0 {
        levels += 1;
    }
    levels.max(2)
}

#[derive(Debug, Clone, Copy)]
pub struct TrainRequest {
    pub k: u32,
    /// `None` picks [`auto_levels`].
    pub levels: Option<u32>,
}

pub async fn train(ctx: TaskContext, req: TrainRequest) -> Result<serde_json::Value, String> {
    let docs = ctx
        .store
        .training_documents(ctx.map, TRAIN_MAX_KEYFRAMES)
        .await
        .map_err(|e| e.to_string())?;
    let descriptors: u64 = docs.iter().map(|d| d.len() as u64).sum();
    if descriptors < req.k as u64 * 10 {
        return Err(format!(
            "the map has {descriptors} descriptors: too few to train a vocabulary"
        ));
    }
    let levels = req.levels.unwrap_or_else(|| auto_levels(req.k, descriptors));
    let params = TrainParams { branching: req.k, depth: levels, ..TrainParams::default() };
    let started = std::time::Instant::now();
    let vocabulary = tokio::task::spawn_blocking(move || crate::vocab::train(&docs, &params))
        .await
        .map_err(|e| e.to_string())?
        .map_err(|e| e.to_string())?;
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
        .await
        .map_err(|e| e.to_string())?;
    let indexed = reindex(&ctx, info.id, Arc::new(vocabulary), 0.4).await?;
    Ok(serde_json::json!({
        "vocabulary": info.id.to_string(),
        "k": req.k, "levels": levels, "words": info.words,
        "training_descriptors": descriptors, "train_seconds": train_seconds,
        "keyframes_indexed": indexed,
    }))
}

pub async fn import(ctx: TaskContext, vocabulary: Vocabulary) -> Result<serde_json::Value, String> {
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
        .await
        .map_err(|e| e.to_string())?;
    let indexed = reindex(&ctx, info.id, Arc::new(vocabulary), 0.1).await?;
    Ok(serde_json::json!({
        "vocabulary": info.id.to_string(), "words": info.words, "keyframes_indexed": indexed,
    }))
}

/// Index every keyframe lacking a BoW vector under `id`; returns how many. With `into_engine`
/// the vectors also go into the map's in-memory index (for the sweep after the engine reload).
async fn index_pending(
    ctx: &TaskContext,
    id: VocabularyId,
    vocabulary: &Arc<Vocabulary>,
    progress: Option<(f64, f64, u64)>,
    into_engine: bool,
) -> Result<usize, String> {
    let mut after = KeyframeId(0);
    let mut done = 0usize;
    loop {
        let batch = ctx
            .store
            .keyframes_to_index(ctx.map, id, after, REINDEX_CHUNK)
            .await
            .map_err(|e| e.to_string())?;
        let Some(last) = batch.last().map(|(k, _)| *k) else { break };
        after = last;
        let vocab = vocabulary.clone();
        let rows = tokio::task::spawn_blocking(move || {
            batch
                .into_iter()
                .map(|(k, d)| (k, bow_to_pairs(&vocab.transform(&d))))
                .collect::<Vec<_>>()
        })
        .await
        .map_err(|e| e.to_string())?;
        done += ctx.store.write_bows(ctx.map, id, &rows).await.map_err(|e| e.to_string())?;
        if into_engine {
            let added: Vec<_> =
                rows.iter().map(|(k, b)| (*k, Vec::new(), Some(bow_from_pairs(b)))).collect();
            ctx.engine.map(ctx.map).add_keyframes(Some(id), &added).map_err(|e| e.to_string())?;
        }
        if let Some((from, to, total)) = progress {
            let f = (done as f64 / total.max(1) as f64).min(1.0);
            ctx.progress(from + (to - from) * f).await;
        }
    }
    Ok(done)
}

/// Re-index the map under a new vocabulary, activate it, and swap the in-memory index.
async fn reindex(
    ctx: &TaskContext,
    id: VocabularyId,
    vocabulary: Arc<Vocabulary>,
    from: f64,
) -> Result<usize, String> {
    let total = ctx.store.map_counts(ctx.map).await.map_err(|e| e.to_string())?.keyframes;
    let mut indexed = index_pending(ctx, id, &vocabulary, Some((from, 0.95, total)), false).await?;
    ctx.store.activate_vocabulary(ctx.map, id).await.map_err(|e| e.to_string())?;
    // Keyframes committed while the job ran were indexed under the old vocabulary (or not at
    // all): sweep them, reload the engine, and sweep once more for the last few.
    indexed += index_pending(ctx, id, &vocabulary, None, false).await?;
    ctx.engine.load_map(ctx.store.as_ref(), ctx.map).await.map_err(|e| e.to_string())?;
    indexed += index_pending(ctx, id, &vocabulary, None, true).await?;
    Ok(indexed)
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
