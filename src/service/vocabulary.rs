//! Vocabulary jobs from the API: training on the map's own descriptors, and importing a DBoW2
//! text vocabulary (parsed before it is queued, so a bad file is refused now rather than a
//! failed job later). The jobs themselves are `tasks::vocabulary`.

use super::{App, ServiceError, ServiceResult, background};
use crate::model::{JobId, MapId};
use crate::tasks::vocabulary::{self as jobs, TrainRequest};
use crate::vocab::Vocabulary;

/// Queue training with branching `k` and `levels` (chosen from the data when `None`).
pub async fn train(app: &App, map: MapId, k: u32, levels: Option<u32>) -> ServiceResult<JobId> {
    app.store.get_map(map).await?;
    if !(2..=64).contains(&k) {
        return Err(ServiceError::invalid("invalid_vocabulary_shape", "k must be within 2–64"));
    }
    if levels.is_some_and(|l| !(1..=8).contains(&l)) {
        return Err(ServiceError::invalid("invalid_vocabulary_shape", "levels must be within 1–8"));
    }
    Ok(jobs::spawn_training(&app.tasks, map, TrainRequest { k, levels }).await?)
}

/// Parse `text` (DBoW2 / ORB-SLAM text format) and queue its import: re-index every keyframe
/// under it, then switch the map to it.
pub async fn import(
    app: &App,
    map: MapId,
    text: impl AsRef<[u8]> + Send + 'static,
) -> ServiceResult<JobId> {
    app.store.get_map(map).await?;
    let vocabulary = background("vocabulary parsing", move || parse(text.as_ref())).await?;
    Ok(app.tasks.spawn(map, jobs::IMPORT_JOB, move |ctx| jobs::import(ctx, vocabulary)).await?)
}

fn parse(bytes: &[u8]) -> ServiceResult<Vocabulary> {
    let text = std::str::from_utf8(bytes).map_err(|_| ServiceError::Malformed {
        code: "invalid_utf8",
        message: "the vocabulary is not UTF-8 text".into(),
    })?;
    let vocabulary = Vocabulary::from_dbow2_text(text).map_err(|e| {
        ServiceError::invalid("invalid_vocabulary", format!("DBoW2 text vocabulary: {e}"))
    })?;
    if !vocabulary.has_discriminative_weights() {
        return Err(ServiceError::invalid(
            "degenerate_vocabulary",
            "every word's weight is 0 under TF-IDF / IDF weighting (a vocabulary trained on one \
             image): it cannot rank keyframes",
        ));
    }
    Ok(vocabulary)
}
