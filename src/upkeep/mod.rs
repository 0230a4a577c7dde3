//! Upkeep: the lifelong bounds applied to the stored map — the experience novelty gate on
//! uploads and the cull pass after them. It sits between the HTTP handlers and the
//! store like `engine`: the decisions are `crate::lifelong`'s pure functions, verification is
//! `crate::reloc`'s pipeline, and the writes are the store's transactions.
//!
//! ```text
//! upload batch ─► NoveltyGate per keyframe (sessions in the map frame) ─► store: insert batch
//!   (places, experiences, visits in the batch's transaction) ─► cull pass over the batch's
//!   covisible neighbours (its own transaction) ─► engine: drop culled keyframes
//! ```

pub mod novelty;

use std::collections::BTreeSet;

use crate::engine::MapEngine;
use crate::lifelong::{CullPlan, CullPolicy};
use crate::model::{KeyframeId, MapId};
use crate::retrieval::Covisibility;
use crate::store::{MapStore, StoreError};

/// How many covisible neighbours of each uploaded keyframe a cull pass checks (ORB-SLAM checks
/// the new keyframe's local covisible keyframes).
pub const CULL_NEIGHBOURS: usize = 10;

/// The cull candidates after an upload: the best covisible neighbours of the accepted keyframes,
/// not the accepted keyframes themselves (the newest keyframes are the robot's local map).
pub fn upload_cull_candidates(engine: &MapEngine, accepted: &[KeyframeId]) -> Vec<KeyframeId> {
    let Ok(covis) = engine.covisibility.read() else { return Vec::new() };
    let fresh: BTreeSet<i64> = accepted.iter().map(|k| k.0).collect();
    let mut out = BTreeSet::new();
    let mut neighbours = Vec::new();
    for kf in accepted {
        neighbours.clear();
        covis.best_covisible(kf.0 as u64, CULL_NEIGHBOURS, &mut neighbours);
        out.extend(neighbours.iter().map(|&n| n as i64).filter(|n| !fresh.contains(n)));
    }
    out.into_iter().map(KeyframeId).collect()
}

/// Run a cull pass and, when it removed keyframes, drop them from the in-memory index and
/// covisibility graph (after the commit: the store is the source of truth).
pub async fn cull(
    store: &dyn MapStore,
    engine: &MapEngine,
    map: MapId,
    candidates: Option<Vec<KeyframeId>>,
    policy: &CullPolicy,
    dry_run: bool,
) -> Result<CullPlan, StoreError> {
    let plan = store.cull(map, candidates, policy, dry_run).await?;
    if !dry_run {
        engine.remove_keyframes(&plan.remove)?;
    }
    Ok(plan)
}
