//! The in-memory map indexes: per map, the active vocabulary, the inverted index and the
//! covisibility graph — what queries read. Kept apart from HTTP (`api`) and from the job queue
//! (`tasks`), as Meilisearch keeps its index engine (milli) apart.
//!
//! The store is the source of truth; this is a cache rebuilt from it at start
//! ([`Indexes::load`]) and updated after every committed write. Locks are `std::sync::RwLock`:
//! readers are CPU work in blocking threads, never held across an `.await`.

use std::collections::HashMap;
use std::sync::{Arc, RwLock};
use std::time::Instant;

use crate::model::{KeyframeId, MapId, PointId, VocabularyId, VocabularyInfo, VocabularySource};
use crate::retrieval::{CovisibilityGraph, InvertedIndex, Scoring};
use crate::store::{MapStore, StoreError, StoreResult};
use crate::vocab::{BowVector, Vocabulary};
use cache::CachedKeyframe;

pub mod cache;
pub mod reloc_view;

/// Keyframes sharing fewer map points than this are not covisible (ORB-SLAM uses 15).
pub const MIN_SHARED_POINTS: u32 = 15;

/// A vocabulary with the inverted index built under it.
pub struct VocabularyIndex {
    pub vocabulary_id: VocabularyId,
    pub source: VocabularySource,
    pub vocabulary: Arc<Vocabulary>,
    pub index: InvertedIndex,
}

/// One map's in-memory state. Readers take [`MapIndex::read`] (both read locks, in one order);
/// writers call the update methods after the store has committed.
pub struct MapIndex {
    vocabulary_index: RwLock<Option<VocabularyIndex>>,
    covisibility: RwLock<CovisibilityGraph>,
    /// Decoded keyframes (with feature vectors) for relocalization.
    keyframes: cache::KeyframeCache,
    /// Held while the map's vocabulary is swapped and while keyframes missing from its index
    /// are indexed (`tasks::vocabulary::index_missing`): under it, `vocabulary_index` holds the store's
    /// active vocabulary.
    indexing: tokio::sync::Mutex<()>,
}

/// The in-memory index failed: a lock poisoned by a panic or an update it refused. A bug of
/// this process, never a storage fault (the store still holds everything).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IndexError {
    #[error("an in-memory index lock was poisoned by a panic")]
    Poisoned,
    #[error("in-memory index update: {0}")]
    Update(String),
}

/// An operation over the store and the in-memory index failed in one or the other.
#[derive(Debug, thiserror::Error)]
pub enum IndexingError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Index(#[from] IndexError),
}

/// What a query reads, under the read locks: the installed vocabulary and inverted index (none
/// before the map's first vocabulary) and the covisibility graph.
pub struct MapRead<'a> {
    vocabulary_index: std::sync::RwLockReadGuard<'a, Option<VocabularyIndex>>,
    covisibility: std::sync::RwLockReadGuard<'a, CovisibilityGraph>,
}

impl MapRead<'_> {
    pub fn vocabulary_index(&self) -> Option<&VocabularyIndex> {
        self.vocabulary_index.as_ref()
    }

    pub fn covisibility(&self) -> &CovisibilityGraph {
        &self.covisibility
    }
}

impl Default for MapIndex {
    fn default() -> Self {
        MapIndex {
            vocabulary_index: RwLock::new(None),
            covisibility: RwLock::new(CovisibilityGraph::new(MIN_SHARED_POINTS)),
            keyframes: cache::KeyframeCache::default(),
            indexing: tokio::sync::Mutex::new(()),
        }
    }
}

fn poisoned<T>(_: T) -> IndexError {
    IndexError::Poisoned
}

fn refused(e: impl std::fmt::Display) -> IndexError {
    IndexError::Update(e.to_string())
}

pub fn bow_from_pairs(pairs: &[(u32, f32)]) -> BowVector {
    BowVector::from_pairs(pairs.iter().map(|&(w, v)| (w, v as f64)).collect())
}

pub fn bow_to_pairs(bow: &BowVector) -> Vec<(u32, f32)> {
    bow.entries().iter().map(|&(w, v)| (w, v as f32)).collect()
}

impl MapIndex {
    /// Whether the map has a vocabulary of its own (trained on it or imported), not none or
    /// only the generic one.
    pub fn has_own_vocabulary(&self) -> bool {
        let vindex = self.vocabulary_index.read();
        vindex.is_ok_and(|v| v.as_ref().is_some_and(|v| v.source != VocabularySource::Generic))
    }

    /// The active vocabulary, if the map has one.
    pub fn vocabulary(&self) -> Option<(VocabularyId, Arc<Vocabulary>)> {
        let vindex = self.vocabulary_index.read().ok()?;
        vindex.as_ref().map(|p| (p.vocabulary_id, p.vocabulary.clone()))
    }

    /// The index and covisibility graph for a query (hold it only inside blocking work).
    pub fn read(&self) -> Result<MapRead<'_>, IndexError> {
        let vocabulary_index = self.vocabulary_index.read().map_err(poisoned)?;
        let covisibility = self.covisibility.read().map_err(poisoned)?;
        Ok(MapRead { vocabulary_index, covisibility })
    }

    /// Keyframes in the index (0 without a vocabulary).
    pub fn indexed_keyframes(&self) -> usize {
        self.vocabulary_index.read().map_or(0, |p| p.as_ref().map_or(0, |p| p.index.len()))
    }

    /// Keyframes in the covisibility graph: every stored keyframe of the map.
    pub fn keyframe_count(&self) -> Result<usize, IndexError> {
        Ok(self.covisibility.read().map_err(poisoned)?.len())
    }

    /// Serialise vocabulary swaps and the indexing of missing keyframes (see the field).
    pub async fn lock_indexing(&self) -> tokio::sync::MutexGuard<'_, ()> {
        self.indexing.lock().await
    }

    /// Decoded keyframes `ids`: from the cache, the rest read from the store in one query and
    /// cached (keyframes culled meanwhile are simply absent).
    pub async fn load_keyframes(
        &self,
        store: &dyn MapStore,
        map: MapId,
        ids: &[KeyframeId],
    ) -> StoreResult<Vec<Arc<CachedKeyframe>>> {
        let (mut loaded, misses) = self.keyframes.get_many(ids);
        if !misses.is_empty() {
            loaded.extend(self.keyframes.insert_many(store.get_keyframes(map, &misses).await?));
        }
        Ok(loaded)
    }

    /// A session's landmarks moved (a batch or a merge changed their positions): its cached
    /// keyframes are stale.
    pub fn invalidate_session(&self, session: crate::model::SessionId) {
        self.keyframes.invalidate_session(session);
    }

    /// Record newly stored keyframes: their points in the covisibility graph and, when they were
    /// indexed under the active vocabulary, their BoW vectors in the inverted index.
    pub fn add_keyframes(
        &self,
        vocabulary: Option<VocabularyId>,
        keyframes: &[(KeyframeId, Vec<PointId>, Option<BowVector>)],
    ) -> Result<(), IndexError> {
        {
            let mut covis = self.covisibility.write().map_err(poisoned)?;
            for (id, points, _) in keyframes {
                if !covis.contains(*id) {
                    covis.add_keyframe(*id, points.iter().map(|&p| p as u64)).map_err(refused)?;
                }
            }
        }
        let Some(vocabulary) = vocabulary else { return Ok(()) };
        let bows = keyframes.iter().filter_map(|(id, _, bow)| Some((*id, bow.as_ref()?)));
        self.index_bows(vocabulary, bows)?;
        Ok(())
    }

    /// Insert BoW vectors computed under `vocabulary` into the inverted index when that is the
    /// installed vocabulary (keyframes already indexed are left alone); returns how many went in.
    pub fn index_bows<'a>(
        &self,
        vocabulary: VocabularyId,
        bows: impl IntoIterator<Item = (KeyframeId, &'a BowVector)>,
    ) -> Result<usize, IndexError> {
        let mut vindex = self.vocabulary_index.write().map_err(poisoned)?;
        let Some(p) = vindex.as_mut().filter(|p| p.vocabulary_id == vocabulary) else {
            return Ok(0);
        };
        let mut inserted = 0;
        for (id, bow) in bows {
            if !p.index.contains(id) {
                p.index.insert(id, bow).map_err(refused)?;
                inserted += 1;
            }
        }
        Ok(inserted)
    }

    /// Rebuild the vocabulary and inverted index from the store (after a vocabulary swap),
    /// keeping the covisibility graph and keyframe cache: uploads updating those meanwhile lose
    /// nothing. Returns how many keyframes the new index holds.
    pub async fn reload_vocabulary_index(
        &self,
        store: &dyn MapStore,
        map: MapId,
    ) -> Result<usize, IndexingError> {
        let active = store.active_vocabulary(map).await?;
        let bows = match &active {
            Some((info, _)) => store.load_bows(map, info.id).await?,
            None => Vec::new(),
        };
        let (vindex, _) = tokio::task::spawn_blocking(move || {
            build_vocabulary_index(active, bows, LoadPhases::default())
        })
        .await
        .map_err(|e| IndexError::Update(format!("index rebuild failed: {e}")))??;
        let indexed = vindex.as_ref().map_or(0, |p| p.index.len());
        *self.vocabulary_index.write().map_err(poisoned)? = vindex;
        Ok(indexed)
    }

    /// The index of `vocabulary` (id `id`, active or not yet) over the BoW vectors stored under
    /// it, built off the async runtime, for [`MapIndex::install`].
    pub async fn build_vocabulary_index(
        store: &dyn MapStore,
        map: MapId,
        (id, source): (VocabularyId, VocabularySource),
        vocabulary: Arc<Vocabulary>,
    ) -> Result<VocabularyIndex, IndexingError> {
        let bows = store.load_bows(map, id).await?;
        let index = tokio::task::spawn_blocking(move || inverted_index(bows))
            .await
            .map_err(|e| IndexError::Update(format!("index rebuild failed: {e}")))?
            .map_err(|e| IndexError::Update(e.to_string()))?;
        Ok(VocabularyIndex { vocabulary_id: id, source, vocabulary, index })
    }

    /// Install a vocabulary and the index built from the stored BoW vectors under it.
    /// (Cached feature vectors carry their vocabulary id, so they need no flush.)
    pub fn install(&self, index: VocabularyIndex) -> Result<(), IndexError> {
        *self.vocabulary_index.write().map_err(poisoned)? = Some(index);
        Ok(())
    }
}

/// Every map's in-memory index.
#[derive(Default)]
pub struct Indexes {
    maps: RwLock<HashMap<MapId, Arc<MapIndex>>>,
}

/// What loading took, for the start-up log and the rebuild benchmark.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LoadReport {
    pub maps: usize,
    pub keyframes: usize,
    pub indexed_keyframes: usize,
    pub seconds: f64,
    /// Where the time went, summed over maps.
    pub phases: LoadPhases,
}

/// Seconds per phase of [`Indexes::load_map`].
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct LoadPhases {
    /// Reading and decoding the keyframes' observations.
    pub read_observations: f64,
    /// Reading and decoding the BoW vectors under the active vocabulary.
    pub read_bows: f64,
    /// Building the covisibility graph.
    pub covisibility: f64,
    /// Parsing the stored vocabulary.
    pub vocabulary: f64,
    /// Building the inverted index.
    pub index: f64,
}

impl LoadPhases {
    fn add(&mut self, o: &LoadPhases) {
        self.read_observations += o.read_observations;
        self.read_bows += o.read_bows;
        self.covisibility += o.covisibility;
        self.vocabulary += o.vocabulary;
        self.index += o.index;
    }
}

/// What loading one map found and took.
#[derive(Debug, Clone, Copy, Default)]
pub struct MapLoad {
    pub keyframes: usize,
    pub indexed: usize,
    pub phases: LoadPhases,
}

impl Indexes {
    pub fn map(&self, map: MapId) -> Arc<MapIndex> {
        if let Ok(maps) = self.maps.read()
            && let Some(m) = maps.get(&map)
        {
            return m.clone();
        }
        match self.maps.write() {
            Ok(mut maps) => maps.entry(map).or_default().clone(),
            // A poisoned registry still serves a fresh, empty index rather than panicking.
            Err(_) => Arc::new(MapIndex::default()),
        }
    }

    pub fn drop_map(&self, map: MapId) {
        if let Ok(mut maps) = self.maps.write() {
            maps.remove(&map);
        }
    }

    /// Load one map's vocabulary, inverted index and covisibility graph from the store.
    ///
    /// The covisibility graph is built in bulk ([`CovisibilityGraph::rebuild`]) on a blocking
    /// thread while SQLite reads the BoW vectors, then the inverted index is built in bulk
    /// ([`InvertedIndex::rebuild`]); both equal what adding the keyframes one by one in id
    /// order gives.
    pub async fn load_map(&self, store: &dyn MapStore, map: MapId) -> Result<MapLoad, StoreError> {
        let mut phases = LoadPhases::default();
        let t = Instant::now();
        let observations = store.load_observations(map).await?;
        phases.read_observations = t.elapsed().as_secs_f64();
        let keyframes = observations.len();
        let covisibility = tokio::task::spawn_blocking(move || {
            let t = Instant::now();
            let graph = CovisibilityGraph::rebuild(
                MIN_SHARED_POINTS,
                observations
                    .into_iter()
                    .map(|(id, points)| (id, points.into_iter().map(u64::from))),
            )
            .map_err(|e| StoreError::Backend(e.to_string()));
            (graph, t.elapsed().as_secs_f64())
        });
        let active = store.active_vocabulary(map).await;
        let t = Instant::now();
        let bows = match &active {
            Ok(Some((info, _))) => store.load_bows(map, info.id).await,
            _ => Ok(Vec::new()),
        };
        phases.read_bows = t.elapsed().as_secs_f64();
        // Joined before any error returns, so no build outlives the load.
        let (graph, seconds) = covisibility
            .await
            .map_err(|e| StoreError::Backend(format!("covisibility rebuild failed: {e}")))?;
        phases.covisibility = seconds;
        let (active, bows, graph) = (active?, bows?, graph?);
        let (vindex, phases) =
            tokio::task::spawn_blocking(move || build_vocabulary_index(active, bows, phases))
                .await
                .map_err(|e| StoreError::Backend(format!("index rebuild failed: {e}")))??;
        let indexed = vindex.as_ref().map_or(0, |p| p.index.len());
        let map_index = Arc::new(MapIndex {
            vocabulary_index: RwLock::new(vindex),
            covisibility: RwLock::new(graph),
            ..MapIndex::default()
        });
        if let Ok(mut maps) = self.maps.write() {
            maps.insert(map, map_index);
        }
        Ok(MapLoad { keyframes, indexed, phases })
    }

    /// Rebuild every map's in-memory state from the store (at start).
    pub async fn load(store: &dyn MapStore) -> Result<(Indexes, LoadReport), StoreError> {
        let started = Instant::now();
        let indexes = Indexes::default();
        let mut report = LoadReport::default();
        for m in store.list_maps().await? {
            let loaded = indexes.load_map(store, m.id).await?;
            report.maps += 1;
            report.keyframes += loaded.keyframes;
            report.indexed_keyframes += loaded.indexed;
            report.phases.add(&loaded.phases);
        }
        report.seconds = started.elapsed().as_secs_f64();
        Ok((indexes, report))
    }
}

/// The vocabulary parsed from its stored text and the inverted index built in bulk from the
/// BoW vectors stored under it (timed into `phases`).
/// The inverted index over stored BoW vectors.
fn inverted_index(
    bows: Vec<(KeyframeId, Vec<(u32, f32)>)>,
) -> Result<InvertedIndex, crate::retrieval::IndexError> {
    InvertedIndex::rebuild(
        Scoring::L1,
        bows.into_iter().map(|(id, pairs)| (id, bow_from_pairs(&pairs))),
    )
}

fn build_vocabulary_index(
    active: Option<(VocabularyInfo, String)>,
    bows: Vec<(KeyframeId, Vec<(u32, f32)>)>,
    mut phases: LoadPhases,
) -> StoreResult<(Option<VocabularyIndex>, LoadPhases)> {
    let Some((info, text)) = active else { return Ok((None, phases)) };
    let t = Instant::now();
    // Maps on the shipped generic vocabulary share one parsed copy.
    let vocabulary =
        if info.source == VocabularySource::Generic && text == crate::generic_vocabulary::TEXT {
            crate::generic_vocabulary::shipped()
        } else {
            Arc::new(
                Vocabulary::from_dbow2_text(&text)
                    .map_err(|e| StoreError::Backend(format!("stored vocabulary: {e}")))?,
            )
        };
    phases.vocabulary = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let index = inverted_index(bows).map_err(|e| StoreError::Backend(e.to_string()))?;
    phases.index = t.elapsed().as_secs_f64();
    let vindex = VocabularyIndex { vocabulary_id: info.id, source: info.source, vocabulary, index };
    Ok((Some(vindex), phases))
}

impl MapIndex {
    /// Forget culled or deleted keyframes: their postings and their covisibility edges.
    pub fn remove_keyframes(&self, keyframes: &[KeyframeId]) -> Result<(), IndexError> {
        if keyframes.is_empty() {
            return Ok(());
        }
        self.keyframes.remove(keyframes);
        {
            let mut covis = self.covisibility.write().map_err(poisoned)?;
            for k in keyframes {
                if covis.contains(*k) {
                    covis.remove_keyframe(*k).map_err(refused)?;
                }
            }
        }
        let mut vindex = self.vocabulary_index.write().map_err(poisoned)?;
        if let Some(p) = vindex.as_mut() {
            for k in keyframes {
                if p.index.contains(*k) {
                    p.index.remove(*k).map_err(refused)?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::{Descriptor, Keypoint};
    use crate::geometry::{Camera, Pose};
    use crate::model::{NewBatch, NewKeyframe, PointSource, VocabularySource};
    use crate::sim::rng::SimRng;
    use crate::store::SqliteStore;
    use crate::store::prelude::*;

    /// What start-up rebuilds from SQLite is exactly what uploads built incrementally: the same
    /// inverted index (slots, lists, weights) and the same covisibility graph — and both stay
    /// equal through removals.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn rebuild_from_sqlite_equals_the_incremental_engine() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = SqliteStore::open(&dir.path().join("e.db")).await.expect("open");
        let map = store.create_map("m").await.expect("map").id;
        let session = store.create_session(map, "r", None, false).await.expect("session").id;
        let docs: Vec<Vec<Descriptor>> = (0..4)
            .map(|i| (0..64).map(|j| Descriptor([(i * 64 + j) as u8; 32])).collect())
            .collect();
        let params = crate::vocab::TrainParams { depth: 2, ..Default::default() };
        let vocab = crate::vocab::train(&docs, &params).expect("vocabulary");
        let text = vocab.to_dbow2_text();
        let v = store
            .save_vocabulary(map, VocabularySource::Trained, 10, 2, vocab.num_words() as u64, &text)
            .await
            .expect("save");
        store.activate_vocabulary(map, v.id).await.expect("activate");
        let incremental = MapIndex::default();
        incremental
            .install(VocabularyIndex {
                vocabulary_id: v.id,
                source: VocabularySource::Trained,
                vocabulary: Arc::new(vocab),
                index: InvertedIndex::new(Scoring::L1),
            })
            .expect("install");
        let camera = Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480);
        let mut rng = SimRng::new(7);
        let mut next_landmark = 0u64;
        for b in 0..4 {
            let mut batch = NewBatch { vocabulary: Some(v.id), ..NewBatch::default() };
            let mut bows = Vec::new();
            for i in 0..25 {
                // Landmarks from a sliding window (unsorted, repeated, some keypoints unmatched).
                let first = next_landmark.saturating_sub(30);
                let points: Vec<PointSource> = (0..60)
                    .map(|_| match rng.next_u64() % 10 {
                        0 => PointSource::None,
                        _ => PointSource::Landmark(first + rng.next_u64() % 50),
                    })
                    .collect();
                for id in next_landmark.max(first)..first + 50 {
                    batch.points.push((id, [0.0, 0.0, 1.0]));
                }
                next_landmark = first + 50;
                let mut bow: Vec<(u32, f32)> = (0..40)
                    .map(|_| {
                        ((rng.next_u64() % 500) as u32, (rng.next_u64() % 100 + 1) as f32 / 7.0)
                    })
                    .collect();
                bow.sort_unstable_by_key(|p| p.0);
                bow.dedup_by_key(|p| p.0);
                bows.push(bow.clone());
                batch.keyframes.push(NewKeyframe {
                    client_id: format!("kf-{b}-{i}"),
                    timestamp: 0.0,
                    pose: Pose::identity(),
                    camera,
                    keypoints: vec![Keypoint { x: 1.0, y: 1.0, octave: 0, angle: 0.0 }; 60],
                    descriptors: vec![Descriptor::default(); 60],
                    points,
                    bow: Some(bow),
                    place: None,
                });
            }
            let outcome = store.insert_keyframes(map, session, batch).await.expect("insert");
            assert!(outcome.indexed);
            let added: Vec<_> = outcome
                .accepted
                .iter()
                .zip(&outcome.observed)
                .zip(&bows)
                .map(|((id, points), bow)| (*id, points.clone(), Some(bow_from_pairs(bow))))
                .collect();
            incremental.add_keyframes(Some(v.id), &added).expect("add");
        }
        let (indexes, report) = Indexes::load(&store).await.expect("load");
        assert_eq!((report.keyframes, report.indexed_keyframes), (100, 100));
        let loaded = indexes.map(map);
        let same = |a: &MapIndex, b: &MapIndex| {
            let (pa, pb) = (
                a.vocabulary_index.read().expect("lock"),
                b.vocabulary_index.read().expect("lock"),
            );
            let (pa, pb) = (pa.as_ref().expect("index"), pb.as_ref().expect("index"));
            assert_eq!(pa.vocabulary_id, pb.vocabulary_id);
            assert!(pa.index == pb.index, "inverted indexes differ");
            let (ca, cb) =
                (a.covisibility.read().expect("lock"), b.covisibility.read().expect("lock"));
            assert!(*ca == *cb, "covisibility graphs differ");
            assert!(ca.len() == 100 || ca.len() == 90);
        };
        same(&loaded, &incremental);
        let culled: Vec<KeyframeId> = (1..=10).map(|k| KeyframeId(k * 7)).collect();
        loaded.remove_keyframes(&culled).expect("remove");
        incremental.remove_keyframes(&culled).expect("remove");
        same(&loaded, &incremental);
    }
}
