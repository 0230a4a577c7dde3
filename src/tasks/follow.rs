//! Catching up with writes made through other nodes (several nodes on one PostgreSQL store).
//! Woken by the store's notification and at least every [`POLL`], so a missed notification
//! delays a map by one poll at most. For every map whose change sequence moved, the entries
//! another node wrote are applied to this node's index by the keyframes they name: added or
//! re-indexed keyframes are read and inserted, culled ones removed. A change that names no
//! keyframes (a merge, a vocabulary switch) or a gap in the log (pruned while this node was
//! behind) reloads the whole map.
//!
//! A reload reads the store at one moment while this node's own writes go on; a write of its
//! own that commits during the reload may be missing from the reloaded index, so a map that
//! moved while it was reloaded is checked once more at the next wake-up and reloaded again if
//! it moved. Applying entries never loses an own write: inserts and removals are idempotent and
//! leave the rest of the index alone.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::indexes::{Indexes, IndexingError, bow_from_pairs};
use crate::model::{KeyframeId, MapId};
use crate::store::{ChangeFeed, ChangeKind, ChangeListener, MapChange, MapStore};

/// Longest wait between two looks at the change log.
pub const POLL: Duration = Duration::from_secs(1);

/// How often old change-log entries are pruned.
const PRUNE_EVERY: Duration = Duration::from_secs(60);

/// What one look at the change log did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CatchUp {
    /// Maps reloaded whole.
    pub reloaded: Vec<MapId>,
    /// Maps caught up by applying another node's entries.
    pub applied: Vec<MapId>,
    pub dropped: Vec<MapId>,
}

/// How a map catches up with the entries after the sequence this node holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Plan {
    /// Every entry was written by this node: its index already holds them.
    UpToDate,
    /// Another node's entries, in log order.
    Apply(Vec<Step>),
    Reload,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    /// Read these keyframes from the store and insert what the index lacks of them.
    Load(Vec<KeyframeId>),
    Remove(Vec<KeyframeId>),
}

/// The plan for `changes`, the entries after `known`.
pub fn plan(known: u64, changes: &[MapChange]) -> Plan {
    if changes.first().is_none_or(|c| c.seq != known + 1) {
        return Plan::Reload;
    }
    let mut steps = Vec::new();
    for change in changes.iter().filter(|c| !c.by_this_node) {
        steps.push(match &change.kind {
            ChangeKind::Added(k) | ChangeKind::Indexed(k) => Step::Load(k.clone()),
            ChangeKind::Culled(k) => Step::Remove(k.clone()),
            ChangeKind::Reload(_) => return Plan::Reload,
        });
    }
    if steps.is_empty() { Plan::UpToDate } else { Plan::Apply(steps) }
}

/// The maps' change sequences this node's index reflects.
pub struct Follower {
    feed: Arc<dyn ChangeFeed>,
    store: Arc<dyn MapStore>,
    indexes: Arc<Indexes>,
    known: HashMap<MapId, u64>,
    /// Maps that moved while the last look reloaded them: reloaded again at the next one.
    recheck: HashSet<MapId>,
}

impl Follower {
    /// A follower of `feed` whose index was loaded after `versions` were read.
    pub fn new(
        feed: Arc<dyn ChangeFeed>,
        store: Arc<dyn MapStore>,
        indexes: Arc<Indexes>,
        versions: Vec<(MapId, u64)>,
    ) -> Follower {
        let known = versions.into_iter().collect();
        Follower { feed, store, indexes, known, recheck: HashSet::new() }
    }

    /// Look at the change log once: catch up with the maps another node changed, forget deleted
    /// ones.
    pub async fn catch_up(&mut self) -> Result<CatchUp, IndexingError> {
        let mut done = CatchUp::default();
        let versions = self.feed.map_versions().await?;
        let live: HashSet<MapId> = versions.iter().map(|(m, _)| *m).collect();
        let mut reloaded_at = Vec::new();
        for (map, seq) in versions {
            let known = self.known.get(&map).copied();
            if known.is_some_and(|k| k >= seq) {
                self.recheck.remove(&map);
                continue;
            }
            let mut reached = seq;
            let plan = match known {
                Some(_) if self.recheck.contains(&map) => Plan::Reload,
                // A map new to this follower was created since the node started; with no
                // writes yet there is nothing to load.
                None if seq == 0 => Plan::UpToDate,
                known => {
                    // From the start of the log for a new map: this node's own writes are
                    // already in its index.
                    let k = known.unwrap_or(0);
                    let changes = self.feed.changes_since(map, k).await?;
                    reached = changes.last().map_or(seq, |c| c.seq.max(seq));
                    plan(k, &changes)
                }
            };
            self.recheck.remove(&map);
            match plan {
                Plan::UpToDate => {}
                Plan::Apply(steps) => {
                    self.apply(map, steps).await?;
                    done.applied.push(map);
                }
                Plan::Reload => {
                    self.indexes.load_map(self.store.as_ref(), map).await?;
                    reloaded_at.push((map, seq));
                    done.reloaded.push(map);
                    reached = seq;
                }
            }
            self.known.insert(map, reached);
        }
        if !reloaded_at.is_empty() {
            let now: HashMap<MapId, u64> = self.feed.map_versions().await?.into_iter().collect();
            for (map, seq) in reloaded_at {
                if now.get(&map).is_some_and(|n| *n != seq) {
                    self.recheck.insert(map);
                }
            }
        }
        let gone: Vec<MapId> = self.known.keys().filter(|m| !live.contains(m)).copied().collect();
        for map in gone {
            self.known.remove(&map);
            self.recheck.remove(&map);
            self.indexes.drop_map(map);
            done.dropped.push(map);
        }
        Ok(done)
    }

    /// Apply another node's entries to `map`'s index, under its indexing lock (so a vocabulary
    /// swap of this node cannot interleave with inserting BoW vectors).
    async fn apply(&self, map: MapId, steps: Vec<Step>) -> Result<(), IndexingError> {
        let index = self.indexes.map(map);
        let _indexing = index.lock_indexing().await;
        for step in steps {
            match step {
                Step::Load(keyframes) => {
                    let read = self.feed.index_entries(map, &keyframes).await?;
                    let mut sessions = HashSet::new();
                    let added: Vec<_> = read
                        .entries
                        .into_iter()
                        .map(|e| {
                            sessions.insert(e.session);
                            (e.keyframe, e.points, e.bow.as_deref().map(bow_from_pairs))
                        })
                        .collect();
                    index.add_keyframes(read.vocabulary, &added)?;
                    // The batch may have moved its session's landmarks.
                    for session in sessions {
                        index.invalidate_session(session);
                    }
                }
                Step::Remove(keyframes) => index.remove_keyframes(&keyframes)?,
            }
        }
        Ok(())
    }

    /// Follow until the task is aborted (at shutdown).
    pub async fn run(mut self) {
        let mut listener: Option<Box<dyn ChangeListener>> = None;
        let mut pruned = Instant::now();
        loop {
            if listener.is_none() {
                listener = self.feed.listener().await.unwrap_or_else(|e| {
                    tracing::warn!(error = %e, "change-log notifications unavailable; polling");
                    None
                });
            }
            match listener.as_mut() {
                Some(l) => {
                    if let Ok(Err(e)) = tokio::time::timeout(POLL, l.wake()).await {
                        tracing::warn!(error = %e, "change-log listener dropped");
                        listener = None;
                    }
                }
                None => tokio::time::sleep(POLL).await,
            }
            match self.catch_up().await {
                Ok(done) if done != CatchUp::default() => {
                    tracing::info!(
                        ?done.reloaded, ?done.applied, ?done.dropped,
                        "caught up with other nodes"
                    )
                }
                Ok(_) => {}
                Err(e) => tracing::warn!(error = %e, "catching up with other nodes failed"),
            }
            if pruned.elapsed() >= PRUNE_EVERY {
                pruned = Instant::now();
                if let Err(e) = self.feed.prune_changes().await {
                    tracing::warn!(error = %e, "pruning the change log failed");
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(seq: u64, by_this_node: bool, kind: ChangeKind) -> MapChange {
        MapChange { seq, by_this_node, kind }
    }

    fn ids(k: &[i64]) -> Vec<KeyframeId> {
        k.iter().map(|&k| KeyframeId(k)).collect()
    }

    #[test]
    fn another_nodes_entries_are_applied_in_log_order_and_own_ones_skipped() {
        let changes = [
            entry(4, false, ChangeKind::Added(ids(&[7, 8]))),
            entry(5, true, ChangeKind::Added(ids(&[9]))),
            entry(6, false, ChangeKind::Culled(ids(&[7]))),
            entry(7, false, ChangeKind::Indexed(ids(&[8]))),
        ];
        assert_eq!(
            plan(3, &changes),
            Plan::Apply(vec![
                Step::Load(ids(&[7, 8])),
                Step::Remove(ids(&[7])),
                Step::Load(ids(&[8])),
            ])
        );
        assert_eq!(plan(4, &changes[1..2]), Plan::UpToDate, "only this node's entry");
    }

    #[test]
    fn a_gap_or_a_change_without_keyframes_reloads_the_map() {
        let added = entry(5, false, ChangeKind::Added(ids(&[1])));
        assert_eq!(plan(3, std::slice::from_ref(&added)), Plan::Reload, "entry 4 was pruned");
        assert_eq!(plan(3, &[]), Plan::Reload, "the sequence moved but no entry is left");
        let merged = entry(6, true, ChangeKind::Reload("merged".into()));
        assert_eq!(plan(4, &[added.clone(), merged]), Plan::Apply(vec![Step::Load(ids(&[1]))]));
        let merged = entry(6, false, ChangeKind::Reload("merged".into()));
        assert_eq!(plan(4, &[added, merged]), Plan::Reload);
    }
}
