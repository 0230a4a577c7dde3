//! The in-memory map engine: per map, the active vocabulary, the inverted index and the
//! covisibility graph — what queries read. Kept apart from HTTP (`api`) and from the job queue
//! (`tasks`), as Meilisearch keeps its index engine apart.
//!
//! The store is the source of truth; this is a cache rebuilt from it at start
//! ([`Engine::load`]) and updated after every committed write. Locks are `std::sync::RwLock`:
//! readers are CPU work in blocking threads, never held across an `.await`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use crate::model::{KeyframeId, MapId, PointId, SessionId, VocabularyId};
use crate::retrieval::{CovisibilityGraph, InvertedIndex, Scoring};
use crate::store::{MapStore, StoreError};
use crate::vocab::{BowVector, Vocabulary};

pub mod cache;
pub mod reloc_view;

/// Keyframes sharing fewer map points than this are not covisible (ORB-SLAM uses 15).
pub const MIN_SHARED_POINTS: u32 = 15;

/// A vocabulary with the inverted index built under it.
pub struct PlaceIndex {
    pub vocabulary_id: VocabularyId,
    pub vocabulary: Arc<Vocabulary>,
    pub index: InvertedIndex,
}

/// One map's in-memory state.
pub struct MapEngine {
    pub places: RwLock<Option<PlaceIndex>>,
    pub covisibility: RwLock<CovisibilityGraph>,
    /// Decoded keyframes (with feature vectors) for relocalization.
    pub keyframes: cache::KeyframeCache,
    /// The novelty gate's hysteresis state after each session's last committed batch
    /// ([`GateLineage`]), so that a session's keyframe sequence is judged the same however the
    /// client splits it into batches. Not persisted: after a restart a session's next batch
    /// starts without one (at worst one missed verification starts an experience).
    pub gate_lineage: Mutex<HashMap<SessionId, GateLineage>>,
}

/// Where a session's keyframe sequence stands for the novelty gate's hysteresis
/// (`upkeep::novelty`): the session whose experience last verified one of its keyframes, and
/// how many unverified keyframes have followed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GateLineage {
    pub owner: SessionId,
    pub misses: usize,
}

impl Default for MapEngine {
    fn default() -> Self {
        MapEngine {
            places: RwLock::new(None),
            covisibility: RwLock::new(CovisibilityGraph::new(MIN_SHARED_POINTS)),
            keyframes: cache::KeyframeCache::default(),
            gate_lineage: Mutex::new(HashMap::new()),
        }
    }
}

fn poisoned<T>(_: T) -> StoreError {
    StoreError::Backend("an engine lock was poisoned by a panic".into())
}

pub fn bow_from_pairs(pairs: &[(u32, f32)]) -> BowVector {
    BowVector::from_pairs(pairs.iter().map(|&(w, v)| (w, v as f64)).collect())
}

pub fn bow_to_pairs(bow: &BowVector) -> Vec<(u32, f32)> {
    bow.entries().iter().map(|&(w, v)| (w, v as f32)).collect()
}

impl MapEngine {
    /// The active vocabulary, if the map has one.
    pub fn vocabulary(&self) -> Option<(VocabularyId, Arc<Vocabulary>)> {
        let places = self.places.read().ok()?;
        places.as_ref().map(|p| (p.vocabulary_id, p.vocabulary.clone()))
    }

    /// Record newly stored keyframes: their points in the covisibility graph and, when they were
    /// indexed under the active vocabulary, their BoW vectors in the inverted index.
    pub fn add_keyframes(
        &self,
        vocabulary: Option<VocabularyId>,
        keyframes: &[(KeyframeId, Vec<PointId>, Option<BowVector>)],
    ) -> Result<(), StoreError> {
        {
            let mut covis = self.covisibility.write().map_err(poisoned)?;
            for (id, points, _) in keyframes {
                if !covis.contains(id.0 as u64) {
                    covis
                        .add_keyframe(id.0 as u64, points.iter().map(|&p| p as u64))
                        .map_err(|e| StoreError::Backend(e.to_string()))?;
                }
            }
        }
        let mut places = self.places.write().map_err(poisoned)?;
        if let Some(p) = places.as_mut()
            && Some(p.vocabulary_id) == vocabulary
        {
            for (id, _, bow) in keyframes {
                if let Some(bow) = bow
                    && !p.index.contains(id.0 as u64)
                {
                    p.index
                        .insert(id.0 as u64, bow)
                        .map_err(|e| StoreError::Backend(e.to_string()))?;
                }
            }
        }
        Ok(())
    }

    /// Install a vocabulary and the index built from the stored BoW vectors under it.
    /// (Cached feature vectors carry their vocabulary id, so they need no flush.)
    pub fn install(&self, index: PlaceIndex) -> Result<(), StoreError> {
        *self.places.write().map_err(poisoned)? = Some(index);
        Ok(())
    }
}

/// Every map's engine.
#[derive(Default)]
pub struct Engine {
    maps: RwLock<HashMap<MapId, Arc<MapEngine>>>,
}

/// What loading took, for the start-up log and the rebuild benchmark.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LoadReport {
    pub maps: usize,
    pub keyframes: usize,
    pub indexed_keyframes: usize,
    pub seconds: f64,
}

impl Engine {
    pub fn map(&self, map: MapId) -> Arc<MapEngine> {
        if let Ok(maps) = self.maps.read()
            && let Some(m) = maps.get(&map)
        {
            return m.clone();
        }
        match self.maps.write() {
            Ok(mut maps) => maps.entry(map).or_default().clone(),
            // A poisoned registry still serves a fresh, empty engine rather than panicking.
            Err(_) => Arc::new(MapEngine::default()),
        }
    }

    pub fn drop_map(&self, map: MapId) {
        if let Ok(mut maps) = self.maps.write() {
            maps.remove(&map);
        }
    }

    /// Load one map's vocabulary, inverted index and covisibility graph from the store.
    pub async fn load_map(
        &self,
        store: &dyn MapStore,
        map: MapId,
    ) -> Result<(usize, usize), StoreError> {
        let engine = Arc::new(MapEngine::default());
        let observations = store.load_observations(map).await?;
        let keyframes = observations.len();
        let mut indexed = 0;
        let active = store.active_vocabulary(map).await?;
        let bows = match &active {
            Some((info, _)) => store.load_bows(map, info.id).await?,
            None => Vec::new(),
        };
        let engine2 = engine.clone();
        let built = tokio::task::spawn_blocking(move || -> Result<usize, StoreError> {
            {
                let mut covis = engine2.covisibility.write().map_err(poisoned)?;
                for (id, points) in &observations {
                    covis
                        .add_keyframe(id.0 as u64, points.iter().map(|&p| p as u64))
                        .map_err(|e| StoreError::Backend(e.to_string()))?;
                }
            }
            let Some((info, text)) = active else { return Ok(0) };
            let vocabulary = Vocabulary::from_dbow2_text(&text)
                .map_err(|e| StoreError::Backend(format!("stored vocabulary: {e}")))?;
            let index = InvertedIndex::rebuild(
                Scoring::L1,
                bows.iter().map(|(id, pairs)| (id.0 as u64, bow_from_pairs(pairs))),
            )
            .map_err(|e| StoreError::Backend(e.to_string()))?;
            let n = bows.len();
            engine2.install(PlaceIndex {
                vocabulary_id: info.id,
                vocabulary: Arc::new(vocabulary),
                index,
            })?;
            Ok(n)
        })
        .await
        .map_err(|e| StoreError::Backend(format!("index rebuild failed: {e}")))??;
        indexed += built;
        if let Ok(mut maps) = self.maps.write() {
            maps.insert(map, engine);
        }
        Ok((keyframes, indexed))
    }

    /// Rebuild every map's in-memory state from the store (at start).
    pub async fn load(store: &dyn MapStore) -> Result<(Engine, LoadReport), StoreError> {
        let started = Instant::now();
        let engine = Engine::default();
        let mut report = LoadReport::default();
        for m in store.list_maps().await? {
            let (k, i) = engine.load_map(store, m.id).await?;
            report.maps += 1;
            report.keyframes += k;
            report.indexed_keyframes += i;
        }
        report.seconds = started.elapsed().as_secs_f64();
        Ok((engine, report))
    }
}

impl MapEngine {
    /// Forget culled or deleted keyframes: their postings and their covisibility edges.
    pub fn remove_keyframes(&self, keyframes: &[KeyframeId]) -> Result<(), StoreError> {
        if keyframes.is_empty() {
            return Ok(());
        }
        self.keyframes.remove(keyframes);
        {
            let mut covis = self.covisibility.write().map_err(poisoned)?;
            for k in keyframes {
                if covis.contains(k.0 as u64) {
                    covis
                        .remove_keyframe(k.0 as u64)
                        .map_err(|e| StoreError::Backend(e.to_string()))?;
                }
            }
        }
        let mut places = self.places.write().map_err(poisoned)?;
        if let Some(p) = places.as_mut() {
            for k in keyframes {
                if p.index.contains(k.0 as u64) {
                    p.index.remove(k.0 as u64).map_err(|e| StoreError::Backend(e.to_string()))?;
                }
            }
        }
        Ok(())
    }
}
