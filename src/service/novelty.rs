//! The experience novelty gate over an upload batch.
//!
//! **Place.** A keyframe's place is the [`PlaceGrid`] cell of its map-frame pose
//! (`T_map←session · T_session←camera`): a 2 m floor cell × one of 8 heading bins of the optical
//! axis (per-map settings). Only sessions in the map frame have places; the others get theirs
//! when they are merged.
//!
//! **Verification.** A keyframe is checked against each stored experience of its place by the
//! relocalization pipeline itself, run over just that experience's keyframes (their own small
//! inverted index, all of them one place: one pose against the union of their points): the
//! experience *verifies* the keyframe when the pipeline answers `localized` (its binomial inlier
//! gate passes at the map's false-accept budget) with at least `novelty_min_inlier_fraction` of
//! the keyframe's features as inliers — the appearance is not just recognisable but well
//! represented *by the experience* (see [`ExperienceGroup`] for why not by its best keyframe).
//!
//! **The sequence rules** (own session, revisits, hysteresis, sparse keyframes, saturation)
//! are [`SessionGate`]'s, a pure state machine fed the batch in upload order; its state after a
//! batch is stored with the session in the batch's transaction ([`GateLineage`]). This module
//! loads what it needs (the places' experiences and their keyframes, the map-wide candidates)
//! and runs the pipeline for it.

use std::collections::HashMap;

use std::sync::Arc;

use super::{ServiceError, ServiceResult};
use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose};
use crate::indexes::cache::CachedKeyframe;
use crate::indexes::reloc_view::{StoreMapView, candidate_keyframes};
use crate::indexes::{IndexError, MapIndex, VocabularyIndex};
use crate::lifelong::{
    Experience, ExperienceId, ExperienceVerifier, GateCounts, GateInput, GateRules, GateStep,
    MapSettings, NoveltyGate, PlaceExperience, PlaceKey, SessionGate, Verification,
    in_current_stretch,
};
use crate::model::{
    GateLineage, KeyframeId, LineageUpdate, MapId, NewBatch, Retirement, SessionId, StoredKeyframe,
    VocabularyId,
};
use crate::reloc::{Query, RelocStatus, Relocalizer};
use crate::retrieval::{Covisibility, CovisibilityGraph, InvertedIndex, Scoring};
use crate::store::MapStore;
use crate::vocab::{BowVector, Vocabulary};

/// What the gate did to a batch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GateReport {
    /// Client ids of keyframes dropped as verified revisits.
    pub revisits: Vec<String>,
    /// Client ids of unverified keyframes dropped because their place holds the most
    /// experiences a place may (`max_experiences_per_place`).
    pub saturated: Vec<String>,
    /// Verifications run (by the pipeline).
    pub tried: usize,
    pub counts: GateCounts,
}

/// One keyframe as the verifier sees it.
pub struct GateKeyframe<'a> {
    camera: Camera,
    keypoints: &'a [Keypoint],
    descriptors: &'a [Descriptor],
}

/// The keyframes of one experience as one place for the relocalization pipeline: each is
/// "covisible" with all the others, so retrieval forms a single place whose points are the
/// union of the experience's keyframes' points, and one pose is estimated against all of them.
///
/// An experience is one appearance of one place by definition (its keyframes lie in one cell
/// and heading bin, in the map frame), so there is no second place to be ambiguous with, and
/// the inlier fraction measures how much of the keyframe the *experience* explains rather than
/// its single best keyframe. That matters where a view holds more features than a keyframe
/// keeps (a corner looking across rack ends: the frame's feature cap keeps a different subset
/// on every pass, and two captures from the same pose share about a fifth of their features
/// instead of over half): against one keyframe a same-appearance revisit explains less than the
/// minimum inlier fraction. A different appearance gains little: its features are in none.
struct ExperienceGroup(Vec<KeyframeId>);

impl Covisibility for ExperienceGroup {
    fn best_covisible(&self, keyframe: KeyframeId, n: usize, out: &mut Vec<KeyframeId>) {
        if self.0.contains(&keyframe) {
            out.extend(self.0.iter().copied().filter(|&k| k != keyframe).take(n));
        }
    }
}

/// Verifies a keyframe against a stored experience with the relocalization pipeline (the gate
/// answers for the session's current stretch).
struct PipelineVerifier<'a> {
    relocalizer: &'a Relocalizer,
    vocabulary: Option<&'a Vocabulary>,
    keyframes: &'a HashMap<KeyframeId, StoredKeyframe>,
    tried: std::cell::Cell<usize>,
    min_inlier_fraction: f64,
}

impl ExperienceVerifier<GateKeyframe<'_>> for PipelineVerifier<'_> {
    type Error = IndexError;

    fn verifies(
        &self,
        kf: &GateKeyframe<'_>,
        experience: &Experience,
    ) -> Result<Verification, IndexError> {
        let fail = Verification { verified: false, inliers: 0, false_accept_probability: 1.0 };
        // Without a vocabulary the pipeline cannot run: nothing verifies (a new experience is
        // the safe answer — culling and later sessions can still bound it).
        let Some(vocabulary) = self.vocabulary else { return Ok(fail) };
        // Batch keyframes (placeholders) are not stored yet: the stored ones answer.
        let loaded: Vec<StoredKeyframe> =
            experience.keyframes.iter().filter_map(|k| self.keyframes.get(k).cloned()).collect();
        if loaded.is_empty() {
            return Ok(fail);
        }
        self.tried.set(self.tried.get() + 1);
        let group = ExperienceGroup(loaded.iter().map(|k| k.id).collect());
        let bows = loaded.iter().map(|k| (k.id, vocabulary.transform(&k.descriptors)));
        let index = InvertedIndex::rebuild(Scoring::L1, bows.collect::<Vec<_>>())
            .map_err(|e| IndexError::Update(e.to_string()))?;
        let view = StoreMapView::from_stored(loaded, &group);
        let query = Query {
            camera: kf.camera,
            keypoints: kf.keypoints,
            descriptors: kf.descriptors,
            prior: None,
        };
        let outcome = match self.relocalizer.relocalize(&view, &index, vocabulary, &query) {
            Ok(o) => o,
            // A keyframe the pipeline cannot read as a query (e.g. too few features) is novel.
            Err(_) => return Ok(fail),
        };
        let fraction = outcome.inliers as f64 / kf.keypoints.len().max(1) as f64;
        tracing::debug!(
            experience = experience.id.0,
            experience_keyframes = ?experience.keyframes,
            answering = ?outcome.keyframe,
            inliers = outcome.inliers,
            correspondences = outcome.correspondences,
            fraction,
            status = outcome.status.as_str(),
            reason = %outcome.reason,
            "novelty verification"
        );
        Ok(Verification {
            verified: outcome.status == RelocStatus::Localized
                && fraction >= self.min_inlier_fraction,
            inliers: outcome.inliers as u32,
            false_accept_probability: outcome.false_accept_probability,
        })
    }
}

/// The session a batch comes from, as the gate sees it.
pub struct GatedSession {
    pub map: MapId,
    pub id: SessionId,
    /// `T_map←session` (only sessions in the map frame are gated).
    pub map_from_session: Pose,
    /// The gate's state after the session's previous batch.
    pub lineage: Option<GateLineage>,
}

/// What the gate reads besides the store: the map's in-memory index (its vocabulary, for
/// verification and the map-wide second chance) and the relocalization pipeline.
pub struct GateReader<'a> {
    pub store: &'a dyn MapStore,
    pub map_index: Arc<MapIndex>,
    pub relocalizer: Arc<Relocalizer>,
}

/// The stored experiences of the batch's places and the keyframes the verifier reads.
struct PlaceLoad {
    experiences: HashMap<PlaceKey, Vec<PlaceExperience>>,
    /// The keyframes of those experiences.
    keyframes: HashMap<KeyframeId, StoredKeyframe>,
}

/// Assign places and experiences to the keyframes of `batch` from `session`, drop verified
/// revisits, and fill `batch.visits` / `new_experiences`. Does nothing unless the map's gate
/// is on. Reads the store; writes nothing.
pub async fn gate_batch(
    reader: GateReader<'_>,
    mut session: GatedSession,
    settings: &MapSettings,
    batch: NewBatch,
) -> ServiceResult<(NewBatch, GateReport)> {
    if !settings.novelty_gate {
        return Ok((batch, GateReport::default()));
    }
    let gate = NoveltyGate::new(settings.novelty)
        .map_err(|e| ServiceError::invalid("invalid_settings", e.to_string()))?;
    let GateReader { store, map_index, relocalizer } = reader;
    let vocabulary = map_index.vocabulary().map(|(_, v)| v);
    let min_inlier_fraction = settings.novelty_min_inlier_fraction;
    let rules = GateRules {
        max_bridged_misses: GateRules::MAX_BRIDGED_MISSES,
        sparse_below: GateRules::sparse_below(relocalizer.config.min_inliers, min_inlier_fraction),
        max_experiences_per_place: settings.max_experiences_per_place,
        own_stretch_seconds: GateRules::OWN_STRETCH_SECONDS,
    };
    // Phase 1 (async): what the decisions read.
    let places: Vec<Option<PlaceKey>> = batch
        .keyframes
        .iter()
        .map(|k| settings.places.place_of(&(session.map_from_session * k.pose)).ok())
        .collect();
    let load = load_places(store, session.map, &places).await?;
    // The map-wide second chance can only find an experience outside the session's current
    // stretch: worth its retrieval and keyframe loads only where the batch's places hold such
    // experiences, and only for keyframes whose place has no current one (that verifies free).
    let own = session.id;
    let stretch = rules.own_stretch_seconds;
    let needs_second_chance: Vec<bool> = places
        .iter()
        .zip(&batch.keyframes)
        .map(|(p, kf)| {
            let current = |e: &PlaceExperience| e.is_current(own, kf.timestamp, stretch);
            let mut all = load.experiences.values().flatten();
            all.any(|e| !current(e))
                && p.as_ref()
                    .is_some_and(|p| load.experiences.get(p).is_none_or(|l| !l.iter().any(current)))
        })
        .collect();
    let second = second_chance_candidates(
        store,
        &map_index,
        &relocalizer,
        &session,
        &batch,
        &needs_second_chance,
        stretch,
    )
    .await?;

    // Phase 2 (CPU): the decisions, in upload order, each seeing the ones before it.
    super::background("novelty gate", move || {
        let read = map_index.read()?;
        let map_wide = match (read.vocabulary_index(), &vocabulary) {
            (Some(p), Some(v)) if Some(p.vocabulary_id) == second.vocabulary => Some(MapWide {
                relocalizer: &relocalizer,
                vindex: p,
                vocabulary: v,
                covisibility: read.covisibility(),
                candidates: &second,
                min_inlier_fraction,
                own_stretch_seconds: stretch,
            }),
            _ => None,
        };
        let verifier = PipelineVerifier {
            relocalizer: &relocalizer,
            vocabulary: vocabulary.as_deref(),
            keyframes: &load.keyframes,
            tried: std::cell::Cell::new(0),
            min_inlier_fraction,
        };
        let lineage = session.lineage.take();
        let gate = SessionGate::new(gate, rules, own, lineage, load.experiences);
        decide(gate, &verifier, map_wide.as_ref(), &session, batch, places)
    })
    .await
}

/// The stored experiences of `places` and their keyframes.
async fn load_places(
    store: &dyn MapStore,
    map: MapId,
    places: &[Option<PlaceKey>],
) -> ServiceResult<PlaceLoad> {
    let mut stored = HashMap::new();
    let mut wanted: Vec<KeyframeId> = Vec::new();
    for place in places.iter().flatten() {
        if stored.contains_key(place) {
            continue;
        }
        let list = store.place_experiences(map, place).await?;
        wanted.extend(list.iter().flat_map(|e| e.keyframes.iter().copied()));
        stored.insert(*place, list);
    }
    let keyframes: HashMap<KeyframeId, StoredKeyframe> =
        store.get_keyframes(map, &wanted).await?.into_iter().map(|k| (k.id, k)).collect();
    let experiences = stored
        .into_iter()
        .map(|(place, list)| {
            let list = list.into_iter().map(|e| {
                // When the owner last added to it: the current-stretch rule's clock.
                let owner_last_seen = (e.keyframes.iter())
                    .filter_map(|k| keyframes.get(k))
                    .filter(|k| k.session == e.session)
                    .map(|k| k.timestamp)
                    .reduce(f64::max);
                let experience = Experience { id: e.id, keyframes: e.keyframes };
                PlaceExperience::stored(experience, e.session, owner_last_seen)
            });
            (place, list.collect())
        })
        .collect();
    Ok(PlaceLoad { experiences, keyframes })
}

/// Feed the batch to the session's gate in upload order and apply its decisions to the batch.
fn decide(
    mut gate: SessionGate,
    verifier: &PipelineVerifier<'_>,
    map_wide: Option<&MapWide<'_>>,
    session: &GatedSession,
    mut batch: NewBatch,
    places: Vec<Option<PlaceKey>>,
) -> ServiceResult<(NewBatch, GateReport)> {
    let mut report = GateReport::default();
    let mut kept = Vec::with_capacity(batch.keyframes.len());
    let keyframes = std::mem::take(&mut batch.keyframes);
    for (i, (mut kf, place)) in keyframes.into_iter().zip(places).enumerate() {
        let probe = GateKeyframe {
            camera: kf.camera,
            keypoints: &kf.keypoints,
            descriptors: &kf.descriptors,
        };
        let second_chance =
            || map_wide.and_then(|m| m.verify(i, &kf, session.map_from_session, session.id));
        let input = GateInput { place, keypoints: kf.keypoints.len(), timestamp: kf.timestamp };
        let step = gate.step(input, verifier, &probe, second_chance)?;
        tracing::debug!(session = session.id.0, client_id = %kf.client_id, ?place, ?step, "novelty decision");
        match step {
            GateStep::Store(assignment) => {
                kf.place = assignment;
                kept.push(kf);
            }
            GateStep::Drop(Retirement::Saturated) => report.saturated.push(kf.client_id),
            GateStep::Drop(_) => report.revisits.push(kf.client_id),
        }
    }
    let outcome = gate.finish();
    batch.keyframes = kept;
    batch.new_experiences = outcome.new_experiences;
    batch.visits = outcome.visits;
    batch.gate_lineage = LineageUpdate::Set(outcome.lineage);
    report.tried = verifier.tried.get();
    report.counts = outcome.counts;
    batch.dropped = (report.revisits.iter().map(|c| (c.clone(), Retirement::Revisit)))
        .chain(report.saturated.iter().map(|c| (c.clone(), Retirement::Saturated)))
        .collect();
    Ok((batch, report))
}

/// The map-wide second chance, prepared before the decisions: per batch keyframe, the keyframes
/// the relocalization pipeline would read for it (retrieval over the whole map), decoded.
struct SecondChance {
    vocabulary: Option<VocabularyId>,
    per_keyframe: Vec<Vec<Arc<CachedKeyframe>>>,
}

async fn second_chance_candidates(
    store: &dyn MapStore,
    map_index: &Arc<MapIndex>,
    relocalizer: &Arc<Relocalizer>,
    session: &GatedSession,
    batch: &NewBatch,
    needed: &[bool],
    own_stretch_seconds: f64,
) -> ServiceResult<SecondChance> {
    let (map, session) = (session.map, session.id);
    let mut out = SecondChance { vocabulary: None, per_keyframe: Vec::new() };
    let Some(vocabulary) = batch.vocabulary else { return Ok(out) };
    if !needed.iter().any(|n| *n) {
        return Ok(out);
    }
    let (map_index2, relocalizer2) = (map_index.clone(), relocalizer.clone());
    let bows: Vec<Option<BowVector>> = batch
        .keyframes
        .iter()
        .zip(needed)
        .map(|(k, n)| k.bow.as_deref().filter(|_| *n).map(crate::indexes::bow_from_pairs))
        .collect();
    let wanted = super::background("novelty retrieval", move || {
        let read = map_index2.read()?;
        let covis = read.covisibility();
        let Some(p) = read.vocabulary_index().filter(|p| p.vocabulary_id == vocabulary) else {
            return Ok(Vec::new());
        };
        Ok(bows
            .iter()
            .map(|bow| match bow {
                Some(bow) => {
                    candidate_keyframes(&p.index, covis, bow, &relocalizer2.config).keyframes
                }
                None => Vec::new(),
            })
            .collect())
    })
    .await?;
    if wanted.is_empty() {
        return Ok(out);
    }
    let mut union: Vec<KeyframeId> = wanted.iter().flatten().copied().collect();
    union.sort_unstable();
    union.dedup();
    let loaded = map_index.load_keyframes(store, map, &union).await?;
    let by_id: HashMap<KeyframeId, Arc<CachedKeyframe>> =
        loaded.into_iter().map(|k| (k.keyframe.id, k)).collect();
    out.vocabulary = Some(vocabulary);
    out.per_keyframe = wanted
        .iter()
        .zip(&batch.keyframes)
        .map(|(ids, kf)| {
            // Only a keyframe outside the current stretch can answer (see `MapWide::verify`).
            ids.iter()
                .filter_map(|id| by_id.get(id))
                .filter(|k| !in_stretch(&k.keyframe, session, kf.timestamp, own_stretch_seconds))
                .cloned()
                .collect()
        })
        .collect();
    Ok(out)
}

/// Relocalization of a batch keyframe against the whole map, for the second chance.
struct MapWide<'a> {
    relocalizer: &'a Relocalizer,
    vindex: &'a VocabularyIndex,
    vocabulary: &'a Vocabulary,
    covisibility: &'a CovisibilityGraph,
    candidates: &'a SecondChance,
    min_inlier_fraction: f64,
    own_stretch_seconds: f64,
}

/// Whether `keyframe` is in `session`'s current stretch for a keyframe stamped `timestamp`
/// (the gate's rule: such a keyframe is the same pass, never a revisit).
fn in_stretch(keyframe: &StoredKeyframe, session: SessionId, timestamp: f64, stretch: f64) -> bool {
    in_current_stretch(keyframe.session, keyframe.timestamp, session, timestamp, stretch)
}

/// How far the map-wide answer may be from the keyframe's own map pose and still confirm it.
const AGREE_TRANSLATION_M: f64 = 1.0;
const AGREE_ROTATION_DEG: f64 = 10.0;

impl MapWide<'_> {
    /// The experience (outside the session's current stretch) whose keyframe localizes batch
    /// keyframe `i` where it says it is, with at least the minimum inlier fraction.
    fn verify(
        &self,
        i: usize,
        kf: &crate::model::NewKeyframe,
        map_from_session: Pose,
        session: SessionId,
    ) -> Option<(ExperienceId, Verification)> {
        let candidates = self.candidates.per_keyframe.get(i)?;
        if candidates.is_empty() {
            return None;
        }
        let levels_up = self.relocalizer.config.levels_up;
        let with_fv = candidates
            .iter()
            .map(|k| (k.clone(), Some(k.feature_vector_under(self.vindex, levels_up))))
            .collect();
        let view = StoreMapView::new(with_fv, self.covisibility);
        let query = Query {
            camera: kf.camera,
            keypoints: &kf.keypoints,
            descriptors: &kf.descriptors,
            prior: None,
        };
        let outcome =
            self.relocalizer.relocalize(&view, &self.vindex.index, self.vocabulary, &query).ok()?;
        let fraction = outcome.inliers as f64 / kf.keypoints.len().max(1) as f64;
        tracing::debug!(
            client_id = %kf.client_id,
            candidates = candidates.len(),
            answering = ?outcome.keyframe,
            inliers = outcome.inliers,
            fraction,
            status = outcome.status.as_str(),
            reason = %outcome.reason,
            "novelty map-wide verification"
        );
        if outcome.status != RelocStatus::Localized || fraction < self.min_inlier_fraction {
            return None;
        }
        let (rotation, translation) =
            crate::geometry::se3::pose_error(&(map_from_session * kf.pose), &outcome.pose?);
        if translation > AGREE_TRANSLATION_M || rotation.to_degrees() > AGREE_ROTATION_DEG {
            return None;
        }
        let answering = candidates.iter().find(|k| Some(k.keyframe.id) == outcome.keyframe)?;
        if in_stretch(&answering.keyframe, session, kf.timestamp, self.own_stretch_seconds) {
            return None;
        }
        Some((
            answering.keyframe.experience?,
            Verification {
                verified: true,
                inliers: outcome.inliers as u32,
                false_accept_probability: outcome.false_accept_probability,
            },
        ))
    }
}
