//! Place recognition alone (`POST /retrieve`): a frame's descriptors → BoW → the inverted
//! index, flat (top-K + margin) and grouped by covisibility.

use std::time::Instant;

use super::{App, ServiceError, ServiceResult, blocking};
use crate::features::Descriptor;
use crate::model::MapId;
use crate::retrieval::{GroupedResult, GroupingParams, QueryParams, QueryResult, QueryScratch};

/// The index's answers and where the time went.
#[derive(Debug, Clone)]
pub struct Retrieved {
    pub flat: QueryResult,
    pub grouped: GroupedResult,
    pub bow_us: u64,
    pub total_us: u64,
}

/// The `top` best keyframes of `map` for `descriptors`.
pub async fn retrieve(
    app: &App,
    map: MapId,
    descriptors: Vec<Descriptor>,
    top: usize,
) -> ServiceResult<Retrieved> {
    app.store.get_map(map).await?;
    let map_index = app.indexes.map(map);
    blocking("retrieval", move || {
        let started = Instant::now();
        let read = map_index.read()?;
        let vindex = read.vocabulary_index().ok_or(ServiceError::VocabularyMissing)?;
        let bow = vindex.vocabulary.transform(&descriptors);
        let bow_us = started.elapsed().as_micros() as u64;
        let mut scratch = QueryScratch::default();
        let params = QueryParams { top_k: top, ..QueryParams::default() };
        let flat = vindex.index.query(&bow, &params, &mut scratch);
        let grouped = vindex.index.query_grouped(
            &bow,
            &GroupingParams::default(),
            read.covisibility(),
            &mut scratch,
        );
        Ok(Retrieved { flat, grouped, bow_us, total_us: started.elapsed().as_micros() as u64 })
    })
    .await
}
