//! Decoded keyframes kept in memory for relocalization: a query reads 50–170 keyframes, and
//! reading them from SQLite (≈ 50 KB of BLOBs each) and recomputing their feature vectors
//! (≈ 0.3 ms each) costs several times the pipeline itself. Hot keyframes — the vindex robots
//! keep relocalizing in — stay decoded here with their feature vector.
//!
//! Bounded by a keyframe count (least recently used out, in amortised batches). It is a cache:
//! entries are dropped when their keyframe is culled, when their session's points or frame
//! change (an upload that moves landmarks, a merge), and feature vectors carry the vocabulary
//! they were computed under.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use super::reloc_view::MapFramePoints;

use crate::model::{KeyframeId, SessionId, StoredKeyframe, VocabularyId};
use crate::vocab::FeatureVector;

/// Default capacity: ~60 KB per 1000-feature keyframe, so about 250 MB.
pub const DEFAULT_CAPACITY: usize = 4096;

/// One cached keyframe and, once computed, its feature vector under a vocabulary.
#[derive(Debug)]
pub struct CachedKeyframe {
    pub keyframe: StoredKeyframe,
    pub feature_vector: Mutex<Option<(VocabularyId, Arc<FeatureVector>)>>,
    /// Its observations in the map frame, computed on first use: an entry's stored pose and
    /// points never change (what moves them replaces the entry).
    map_frame_points: OnceLock<MapFramePoints>,
}

impl CachedKeyframe {
    pub fn new(keyframe: StoredKeyframe) -> Self {
        CachedKeyframe {
            keyframe,
            feature_vector: Mutex::new(None),
            map_frame_points: OnceLock::new(),
        }
    }

    pub fn map_frame_points(&self) -> &MapFramePoints {
        self.map_frame_points.get_or_init(|| MapFramePoints::of(&self.keyframe))
    }

    pub fn feature_vector(&self, vocabulary: VocabularyId) -> Option<Arc<FeatureVector>> {
        let fv = self.feature_vector.lock().ok()?;
        fv.as_ref().filter(|(v, _)| *v == vocabulary).map(|(_, f)| f.clone())
    }

    pub fn set_feature_vector(&self, vocabulary: VocabularyId, fv: Arc<FeatureVector>) {
        if let Ok(mut slot) = self.feature_vector.lock() {
            *slot = Some((vocabulary, fv));
        }
    }

    /// The feature vector under `vindex`' vocabulary, computed (`levels_up` above the leaves)
    /// and kept on first use.
    pub fn feature_vector_under(
        &self,
        vindex: &super::VocabularyIndex,
        levels_up: u32,
    ) -> Arc<FeatureVector> {
        self.feature_vector(vindex.vocabulary_id).unwrap_or_else(|| {
            let fv = Arc::new(
                vindex.vocabulary.transform_with_features(&self.keyframe.descriptors, levels_up).1,
            );
            self.set_feature_vector(vindex.vocabulary_id, fv.clone());
            fv
        })
    }
}

struct Entry {
    keyframe: Arc<CachedKeyframe>,
    used: u64,
}

pub struct KeyframeCache {
    capacity: usize,
    clock: AtomicU64,
    entries: Mutex<HashMap<KeyframeId, Entry>>,
}

impl Default for KeyframeCache {
    fn default() -> Self {
        KeyframeCache::new(DEFAULT_CAPACITY)
    }
}

impl KeyframeCache {
    pub fn new(capacity: usize) -> Self {
        KeyframeCache { capacity, clock: AtomicU64::new(0), entries: Mutex::new(HashMap::new()) }
    }

    /// The cached keyframes among `ids` (in that order) and the ids that are not cached.
    pub fn get_many(&self, ids: &[KeyframeId]) -> (Vec<Arc<CachedKeyframe>>, Vec<KeyframeId>) {
        let now = self.clock.fetch_add(1, Ordering::Relaxed);
        let Ok(mut entries) = self.entries.lock() else { return (Vec::new(), ids.to_vec()) };
        let mut hits = Vec::with_capacity(ids.len());
        let mut misses = Vec::new();
        for id in ids {
            match entries.get_mut(id) {
                Some(e) => {
                    e.used = now;
                    hits.push(e.keyframe.clone());
                }
                None => misses.push(*id),
            }
        }
        (hits, misses)
    }

    /// Cache freshly loaded keyframes; returns them wrapped.
    pub fn insert_many(&self, loaded: Vec<StoredKeyframe>) -> Vec<Arc<CachedKeyframe>> {
        let now = self.clock.fetch_add(1, Ordering::Relaxed);
        let wrapped: Vec<Arc<CachedKeyframe>> =
            loaded.into_iter().map(|keyframe| Arc::new(CachedKeyframe::new(keyframe))).collect();
        if self.capacity == 0 {
            return wrapped;
        }
        let Ok(mut entries) = self.entries.lock() else { return wrapped };
        for k in &wrapped {
            entries.insert(k.keyframe.id, Entry { keyframe: k.clone(), used: now });
        }
        if entries.len() > self.capacity {
            // Evict down to 90 % of the capacity: one sort per ~capacity/10 insertions.
            let mut ages: Vec<(u64, KeyframeId)> =
                entries.iter().map(|(id, e)| (e.used, *id)).collect();
            ages.sort_unstable();
            let excess = entries.len() - self.capacity * 9 / 10;
            for (_, id) in ages.into_iter().take(excess) {
                entries.remove(&id);
            }
        }
        wrapped
    }

    pub fn remove(&self, ids: &[KeyframeId]) {
        if let Ok(mut entries) = self.entries.lock() {
            for id in ids {
                entries.remove(id);
            }
        }
    }

    /// Drop every keyframe of `session` (its landmarks moved, or the session itself did).
    pub fn invalidate_session(&self, session: SessionId) {
        if let Ok(mut entries) = self.entries.lock() {
            entries.retain(|_, e| e.keyframe.keyframe.session != session);
        }
    }

    pub fn clear(&self) {
        if let Ok(mut entries) = self.entries.lock() {
            entries.clear();
        }
    }

    pub fn len(&self) -> usize {
        self.entries.lock().map_or(0, |e| e.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::geometry::{Camera, Pose};

    /// A keyframe without features, outside the map frame.
    pub(in crate::indexes) fn kf(id: i64, session: i64) -> StoredKeyframe {
        StoredKeyframe {
            id: KeyframeId(id),
            session: SessionId(session),
            client_id: format!("kf{id}"),
            timestamp: 0.0,
            pose: Pose::identity(),
            map_pose: None,
            camera: Camera {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
                width: 640,
                height: 480,
                distortion: None,
            },
            keypoints: Vec::new(),
            descriptors: Vec::new(),
            observations: Vec::new(),
            depth: Vec::new(),
            points: Vec::new(),
            experience: None,
        }
    }

    #[test]
    fn least_recently_used_go_first_and_invalidation_is_by_session() {
        let cache = KeyframeCache::new(10);
        cache.insert_many((0..10).map(|i| kf(i, i % 2)).collect());
        // Touch 0..5 so 5..10 are the oldest.
        let (hits, misses) = cache.get_many(&(0..5).map(KeyframeId).collect::<Vec<_>>());
        assert_eq!((hits.len(), misses.len()), (5, 0));
        cache.insert_many(vec![kf(10, 0)]);
        assert_eq!(cache.len(), 9, "evicted down to 90 %");
        let (hits, _) = cache.get_many(&(0..5).map(KeyframeId).collect::<Vec<_>>());
        assert_eq!(hits.len(), 5, "recently used survive");
        cache.invalidate_session(SessionId(0));
        let (hits, misses) = cache.get_many(&[KeyframeId(1), KeyframeId(2), KeyframeId(10)]);
        assert_eq!(hits.len(), 1);
        assert_eq!(misses, vec![KeyframeId(2), KeyframeId(10)]);
    }

    #[test]
    fn feature_vectors_are_per_vocabulary() {
        let cache = KeyframeCache::new(4);
        let k = cache.insert_many(vec![kf(1, 1)]).pop().unwrap();
        k.set_feature_vector(VocabularyId(1), Arc::new(FeatureVector::default()));
        assert!(k.feature_vector(VocabularyId(1)).is_some());
        assert!(k.feature_vector(VocabularyId(2)).is_none());
    }
}
