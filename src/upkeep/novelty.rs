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
//! **A session does not verify against itself.** Experiences created by the uploading session
//! (earlier in this batch or in an earlier batch) count as verified, and the session's keyframe
//! joins that experience: its own odometry ties its consecutive keyframes at one place to one
//! appearance, and nothing has to be verified against keyframes not yet committed. The gate never
//! drops a session's keyframe because of the session's own experience; a session's repeated
//! passes share its landmarks, so the redundancy cull bounds them. A session that runs from day
//! into night therefore keeps its day experience; appearances are learnt across sessions.
//!
//! **Revisits are not stored.** When another session's experience verifies the keyframe and
//! already holds `keyframes_per_experience` keyframes, the keyframe is dropped from the batch
//! (the experience and its place record a visit; its pose still counts in the session's
//! distance driven). Across sessions that is what bounds the map by places × appearances.
//!
//! **One miss is not a new appearance.** Verification has a recall below one (a keyframe at a
//! cell's edge, a turn, few features): up to two keyframes in a row that no experience verifies,
//! right after one that another session's experience did, are treated as revisits of that
//! session's experience at their own place (stored while it is short of
//! `keyframes_per_experience` keyframes, dropped as visits after) instead of starting an
//! experience; a third starts one. A real appearance change then loses its first two keyframes
//! (the third and later ones are stored as the new experience). A keyframe too sparse for its
//! miss to mean anything (fewer keypoints than `min_inliers / novelty_min_inlier_fraction`, see
//! [`SparseKeyframe`]) is bridged without spending a miss. The count runs over the
//! session's keyframe sequence, across its upload batches (the state after a batch is stored
//! with the session in the batch's transaction, [`GateLineage`]), so the decisions depend
//! neither on the batch size nor on a restart between batches.

use std::collections::HashMap;

use std::sync::Arc;

use crate::engine::MapEngine;
use crate::engine::cache::CachedKeyframe;
use crate::engine::reloc_view::{StoreMapView, candidate_keyframes};
use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose};
use crate::lifelong::{
    Experience, ExperienceId, ExperienceVerifier, MapSettings, NoveltyDecision, NoveltyGate,
    PlaceKey, Verification,
};
use crate::model::{
    ExperienceSlot, GateLineage, KeyframeId, LineageUpdate, MapId, NewBatch, PlaceAssignment,
    Retirement, SessionId, StoredKeyframe, VocabularyId,
};
use crate::reloc::{Query, RelocStatus, Relocalizer};
use crate::retrieval::{
    Covisibility, CovisibilityGraph, InvertedIndex, KeyframeId as RetrievalKeyframeId, Scoring,
};
use crate::store::{MapStore, StoreError};
use crate::vocab::{BowVector, Vocabulary};

/// What the gate did to a batch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GateReport {
    /// Client ids of keyframes dropped as verified revisits.
    pub revisits: Vec<String>,
    /// Keyframes verified against another session's experience (by the pipeline).
    pub verified: usize,
    /// Verifications run.
    pub tried: usize,
    /// Client ids of unverified keyframes dropped because their place holds the most
    /// experiences a place may (`max_experiences_per_place`).
    pub saturated: Vec<String>,
    /// Keyframes no experience of their own place verified but the map as a whole did
    /// (a neighbouring place's experience of the same appearance): dropped as revisits.
    pub map_wide: usize,
    /// Unverified keyframes whose predecessor in the batch was verified by an experience of
    /// session S, taken as revisits of S's experience at their own place instead of starting
    /// a new one (one missed verification is not an appearance change).
    pub bridged: usize,
    /// Of the bridged keyframes, those too sparse to count as a miss ([`SparseKeyframe`]).
    pub weak: usize,
}

/// Unverified keyframes in a row, after a verified one, still taken as the same appearance
/// (a verification gap at a turn or a cell edge, measured as two in the simulator); one more
/// starts a new experience.
const MAX_BRIDGED_MISSES: usize = 2;

/// Which keyframes are too sparse for a missed verification to say anything.
///
/// A keyframe verifies with at least `min_inlier_fraction` of its keypoints as inliers *and* at
/// least the pipeline's absolute floor of `min_inliers`. Below `min_inliers / min_inlier_fraction`
/// keypoints (150 with the defaults 15 and 0.10) the floor is the binding test, and it asks for
/// a larger share of the keyframe than any other keyframe must match: a bare wall at a turn with
/// 34 keypoints would need 44 % of them verified, where a same-appearance pass explains 8–25 %.
/// Its miss is then the expected outcome under *either* appearance, so it is no evidence of an
/// appearance change: such a keyframe is bridged without spending one of the lineage's misses
/// (and, like every bridged keyframe, joins the lineage's experience). It never starts a
/// lineage: with no verified keyframe before it, it takes the gate's own decision.
///
/// Keypoints, not correspondences: a night keyframe has as many keypoints as a day one but few
/// correspondences to a day experience — *that* miss is the evidence the gate exists to see.
#[derive(Debug, Clone, Copy)]
struct SparseKeyframe {
    below: usize,
}

impl SparseKeyframe {
    fn new(min_inliers: usize, min_inlier_fraction: f64) -> SparseKeyframe {
        let below = if min_inlier_fraction > 0.0 {
            // `as` saturates: a tiny fraction makes every keyframe weak, never wraps.
            (min_inliers as f64 / min_inlier_fraction).ceil() as usize
        } else {
            0
        };
        SparseKeyframe { below }
    }

    fn is_weak(self, keypoints: usize) -> bool {
        keypoints < self.below
    }
}

/// Placeholder ids for experiences this batch creates (never collide with stored ids).
fn pending_id(n: usize) -> ExperienceId {
    ExperienceId(u64::MAX - n as u64)
}

/// Whether `id` is a [`pending_id`] (not yet stored: a visit to it has nothing to record).
fn is_pending(id: ExperienceId) -> bool {
    id.0 >= u64::MAX / 2
}

struct GateExperience {
    experience: Experience,
    session: SessionId,
    slot: ExperienceSlot,
}

/// One keyframe as the gate sees it.
pub struct GateKeyframe<'a> {
    session: SessionId,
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
/// instead of over half) — against one keyframe a same-appearance revisit explains 8–9 % of
/// its features, under the minimum inlier fraction, and every such pass started a new
/// experience; against the experience's keyframes together it explains what the appearance
/// covers. A different appearance gains little: its features are not in any of them.
struct ExperienceGroup(Vec<RetrievalKeyframeId>);

impl Covisibility for ExperienceGroup {
    fn best_covisible(
        &self,
        keyframe: RetrievalKeyframeId,
        n: usize,
        out: &mut Vec<RetrievalKeyframeId>,
    ) {
        if self.0.contains(&keyframe) {
            out.extend(self.0.iter().copied().filter(|&k| k != keyframe).take(n));
        }
    }
}

/// Verifies a keyframe against stored experiences with the relocalization pipeline.
struct PipelineVerifier<'a> {
    relocalizer: &'a Relocalizer,
    vocabulary: Option<&'a Vocabulary>,
    keyframes: &'a HashMap<KeyframeId, StoredKeyframe>,
    sessions: HashMap<ExperienceId, SessionId>,
    tried: std::cell::Cell<usize>,
    min_inlier_fraction: f64,
}

impl ExperienceVerifier<GateKeyframe<'_>> for PipelineVerifier<'_> {
    type Error = StoreError;

    fn verifies(
        &self,
        kf: &GateKeyframe<'_>,
        experience: &Experience,
    ) -> Result<Verification, StoreError> {
        let own = Verification { verified: true, inliers: 0, false_accept_probability: 0.0 };
        let fail = Verification { verified: false, inliers: 0, false_accept_probability: 1.0 };
        if self.sessions.get(&experience.id) == Some(&kf.session) {
            return Ok(own);
        }
        // Without a vocabulary the pipeline cannot run: nothing verifies (a new experience is
        // the safe answer — culling and later sessions can still bound it).
        let Some(vocabulary) = self.vocabulary else { return Ok(fail) };
        let loaded: Vec<StoredKeyframe> =
            experience.keyframes.iter().filter_map(|k| self.keyframes.get(k).cloned()).collect();
        if loaded.is_empty() {
            return Ok(fail);
        }
        self.tried.set(self.tried.get() + 1);
        let group = ExperienceGroup(loaded.iter().map(|k| k.id.0 as u64).collect());
        let bows = loaded.iter().map(|k| (k.id.0 as u64, vocabulary.transform(&k.descriptors)));
        let index = InvertedIndex::rebuild(Scoring::L1, bows.collect::<Vec<_>>())
            .map_err(|e| StoreError::Backend(e.to_string()))?;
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

/// Assign places and experiences to the keyframes of `batch` from a session whose frame is
/// `map_from_session`, drop verified revisits, and fill `batch.visits` / `new_experiences`.
/// Does nothing unless the map's gate is on. Reads the store; writes nothing.
#[allow(clippy::too_many_arguments)]
pub async fn gate_batch(
    store: &dyn MapStore,
    engine: Arc<MapEngine>,
    relocalizer: std::sync::Arc<Relocalizer>,
    vocabulary: Option<std::sync::Arc<Vocabulary>>,
    map: MapId,
    session: SessionId,
    map_from_session: Pose,
    carried: Option<GateLineage>,
    settings: &MapSettings,
    batch: NewBatch,
) -> Result<(NewBatch, GateReport), StoreError> {
    if !settings.novelty_gate {
        return Ok((batch, GateReport::default()));
    }
    let gate = NoveltyGate::new(settings.novelty)
        .map_err(|e| StoreError::Invalid { code: "invalid_settings", message: e.to_string() })?;
    let grid = settings.places;
    let min_inlier_fraction = settings.novelty_min_inlier_fraction;
    let max_experiences = settings.max_experiences_per_place;
    let keyframes_per_experience = settings.novelty.keyframes_per_experience;
    let sparse = SparseKeyframe::new(relocalizer.config.min_inliers, min_inlier_fraction);
    // Phase 1 (async): the places of the batch and their stored experiences with keyframes.
    let places: Vec<Option<PlaceKey>> =
        batch.keyframes.iter().map(|k| grid.place_of(&(map_from_session * k.pose)).ok()).collect();
    let mut experiences: HashMap<PlaceKey, Vec<GateExperience>> = HashMap::new();
    let mut sessions: HashMap<ExperienceId, SessionId> = HashMap::new();
    let mut wanted: Vec<KeyframeId> = Vec::new();
    for place in places.iter().flatten() {
        if experiences.contains_key(place) {
            continue;
        }
        let stored = store.place_experiences(map, place).await?;
        let mut list = Vec::with_capacity(stored.len());
        for e in stored {
            sessions.insert(e.id, e.session);
            if e.session != session {
                wanted.extend(e.keyframes.iter().copied());
            }
            list.push(GateExperience {
                experience: Experience { id: e.id, keyframes: e.keyframes },
                session: e.session,
                slot: ExperienceSlot::Existing(e.id),
            });
        }
        experiences.insert(*place, list);
    }
    let keyframes: HashMap<KeyframeId, StoredKeyframe> =
        store.get_keyframes(map, &wanted).await?.into_iter().map(|k| (k.id, k)).collect();
    // The map-wide second chance can only find another session's experience: worth its
    // retrieval and keyframe loads only where the batch's places hold such experiences, and
    // only for keyframes whose place has none of this session's own (those verify for free).
    let others_here = experiences.values().flatten().any(|e| e.session != session);
    let needs_second_chance: Vec<bool> = places
        .iter()
        .map(|p| {
            others_here
                && p.as_ref().is_some_and(|p| {
                    experiences.get(p).is_none_or(|l| l.iter().all(|e| e.session != session))
                })
        })
        .collect();
    let second = second_chance_candidates(
        store,
        &engine,
        &relocalizer,
        map,
        session,
        &batch,
        &needs_second_chance,
    )
    .await?;

    // Phase 2 (CPU): the decisions, in upload order, each seeing the ones before it.
    crate::background::spawn(move || {
        let places_lock = engine.places.read().map_err(|_| poisoned())?;
        let covis = engine.covisibility.read().map_err(|_| poisoned())?;
        let map_wide = match (&*places_lock, &vocabulary) {
            (Some(p), Some(v)) if Some(p.vocabulary_id) == second.vocabulary => Some(MapWide {
                relocalizer: &relocalizer,
                index: &p.index,
                vocabulary: v,
                vocabulary_id: p.vocabulary_id,
                covisibility: &covis,
                candidates: &second,
                min_inlier_fraction,
            }),
            _ => None,
        };
        let mut batch = batch;
        let mut report = GateReport::default();
        let verifier = PipelineVerifier {
            relocalizer: &relocalizer,
            vocabulary: vocabulary.as_deref(),
            keyframes: &keyframes,
            sessions,
            tried: std::cell::Cell::new(0),
            min_inlier_fraction,
        };
        let mut verifier = verifier;
        let mut kept = Vec::with_capacity(batch.keyframes.len());
        let incoming = std::mem::take(&mut batch.keyframes);
        // The session that created the experience the last verified keyframe was verified
        // against (its appearance lineage), when it was another session's, and how many
        // unverified keyframes have followed it — carried over from the session's previous
        // batch, so the hysteresis does not depend on where the client splits its upload.
        let mut lineage: Option<GateLineage> = carried;
        for (i, (mut kf, place)) in incoming.into_iter().zip(places).enumerate() {
            let Some(place) = place else {
                lineage = None;
                kept.push(kf);
                continue;
            };
            let list = experiences.entry(place).or_default();
            // This session's experiences first: they verify without running the pipeline.
            list.sort_by_key(|e| e.session != session);
            let plain: Vec<Experience> = list.iter().map(|e| e.experience.clone()).collect();
            let probe = GateKeyframe {
                session,
                camera: kf.camera,
                keypoints: &kf.keypoints,
                descriptors: &kf.descriptors,
            };
            let mut decision = gate.decide(&plain, &verifier, &probe)?;
            if decision.adds_experience()
                && let Some(m) = &map_wide
                && let Some((experience, verification)) =
                    m.verify(i, &kf, map_from_session, session)
            {
                report.map_wide += 1;
                decision = NoveltyDecision::Revisit { experience, verification };
            }
            let placeholder = KeyframeId(-(i as i64) - 1);
            tracing::debug!(
                session = session.0,
                client_id = %kf.client_id,
                cell_x = place.cell_x,
                cell_y = place.cell_y,
                heading_bin = place.heading_bin,
                experiences = ?list.iter().map(|e| (e.experience.id.0, e.session.0, e.experience.keyframes.len())).collect::<Vec<_>>(),
                lineage = ?lineage,
                decision = ?decision,
                "novelty decision"
            );
            // Hysteresis: an appearance change shows in a run of unverified keyframes. Up to
            // `MAX_BRIDGED_MISSES` of them right after a verified one join the same lineage's
            // experience at their own place.
            let previous = lineage.take();
            lineage = match &decision {
                NoveltyDecision::Revisit { experience, .. }
                | NoveltyDecision::Extend { experience, .. } => verifier
                    .sessions
                    .get(experience)
                    .copied()
                    .filter(|s| *s != session)
                    .map(|owner| GateLineage { owner, misses: 0 }),
                _ => None,
            };
            // A keyframe too sparse for the inlier fraction to be the binding test is weak
            // evidence either way: bridged without spending one of the lineage's misses.
            let weak = sparse.is_weak(kf.keypoints.len());
            if let (NoveltyDecision::NewExperience { .. }, Some(GateLineage { owner, misses })) =
                (&decision, previous)
                && (weak || misses < MAX_BRIDGED_MISSES)
                && let Some(e) = list.iter_mut().find(|e| e.session == owner)
            {
                let misses = if weak { misses } else { misses + 1 };
                lineage = Some(GateLineage { owner, misses });
                if weak {
                    report.weak += 1;
                }
                report.bridged += 1;
                // As a verified revisit: stored while the experience is short of keyframes,
                // dropped (a visit) once it has them — else every lap would add its misses.
                if e.experience.keyframes.len() < keyframes_per_experience {
                    e.experience.keyframes.push(placeholder);
                    kf.place = Some(PlaceAssignment { place, experience: e.slot });
                    kept.push(kf);
                } else {
                    if !is_pending(e.experience.id) {
                        batch.visits.push(e.experience.id);
                    }
                    report.revisits.push(kf.client_id.clone());
                }
                continue;
            }
            let slot = match decision {
                NoveltyDecision::NewExperience { .. }
                    if max_experiences > 0 && list.len() >= max_experiences =>
                {
                    report.saturated.push(kf.client_id.clone());
                    continue;
                }
                NoveltyDecision::NewPlace | NoveltyDecision::NewExperience { .. } => {
                    let n = batch.new_experiences.len();
                    batch.new_experiences.push(place);
                    let id = pending_id(n);
                    verifier.sessions.insert(id, session);
                    list.push(GateExperience {
                        experience: Experience { id, keyframes: vec![placeholder] },
                        session,
                        slot: ExperienceSlot::New(n),
                    });
                    ExperienceSlot::New(n)
                }
                NoveltyDecision::Extend { experience, verification } => {
                    if verification.inliers > 0 {
                        report.verified += 1;
                    }
                    let e = list.iter_mut().find(|e| e.experience.id == experience);
                    match e {
                        Some(e) => {
                            e.experience.keyframes.push(placeholder);
                            e.slot
                        }
                        None => ExperienceSlot::Existing(experience),
                    }
                }
                // The session's own experience: never a reason to drop its keyframe (see the
                // module doc); redundancy culling bounds a session's own repeated passes.
                NoveltyDecision::Revisit { experience, .. }
                    if verifier.sessions.get(&experience) == Some(&session) =>
                {
                    match list.iter_mut().find(|e| e.experience.id == experience) {
                        Some(e) => {
                            e.experience.keyframes.push(placeholder);
                            e.slot
                        }
                        None => ExperienceSlot::Existing(experience),
                    }
                }
                NoveltyDecision::Revisit { experience, verification } => {
                    if verification.inliers > 0 {
                        report.verified += 1;
                    }
                    if !is_pending(experience) {
                        batch.visits.push(experience);
                    }
                    report.revisits.push(kf.client_id.clone());
                    continue;
                }
            };
            kf.place = Some(PlaceAssignment { place, experience: slot });
            kept.push(kf);
        }
        batch.keyframes = kept;
        report.tried = verifier.tried.get();
        batch.gate_lineage = LineageUpdate::Set(lineage);
        batch.dropped = (report.revisits.iter().map(|c| (c.clone(), Retirement::Revisit)))
            .chain(report.saturated.iter().map(|c| (c.clone(), Retirement::Saturated)))
            .collect();
        Ok((batch, report))
    })
    .await
    .map_err(|e| StoreError::Backend(format!("novelty gate task failed: {e}")))?
}

fn poisoned() -> StoreError {
    StoreError::Backend("an engine lock was poisoned".into())
}

/// The map-wide second chance, prepared before the decisions: per batch keyframe, the keyframes
/// the relocalization pipeline would read for it (retrieval over the whole map), decoded.
struct SecondChance {
    vocabulary: Option<VocabularyId>,
    per_keyframe: Vec<Vec<Arc<CachedKeyframe>>>,
}

async fn second_chance_candidates(
    store: &dyn MapStore,
    engine: &Arc<MapEngine>,
    relocalizer: &Arc<Relocalizer>,
    map: MapId,
    session: SessionId,
    batch: &NewBatch,
    needed: &[bool],
) -> Result<SecondChance, StoreError> {
    let mut out = SecondChance { vocabulary: None, per_keyframe: Vec::new() };
    let Some(vocabulary) = batch.vocabulary else { return Ok(out) };
    if !needed.iter().any(|n| *n) {
        return Ok(out);
    }
    let (engine2, relocalizer2) = (engine.clone(), relocalizer.clone());
    let bows: Vec<Option<BowVector>> = batch
        .keyframes
        .iter()
        .zip(needed)
        .map(|(k, n)| k.bow.as_deref().filter(|_| *n).map(crate::engine::bow_from_pairs))
        .collect();
    let wanted = crate::background::spawn(move || -> Result<Vec<Vec<KeyframeId>>, StoreError> {
        let places = engine2.places.read().map_err(|_| poisoned())?;
        let covis = engine2.covisibility.read().map_err(|_| poisoned())?;
        let Some(p) = places.as_ref().filter(|p| p.vocabulary_id == vocabulary) else {
            return Ok(Vec::new());
        };
        Ok(bows
            .iter()
            .map(|bow| match bow {
                Some(bow) => candidate_keyframes(&p.index, &covis, bow, &relocalizer2.config)
                    .into_iter()
                    .map(|k| KeyframeId(k as i64))
                    .collect(),
                None => Vec::new(),
            })
            .collect())
    })
    .await
    .map_err(|e| StoreError::Backend(format!("novelty retrieval failed: {e}")))??;
    if wanted.is_empty() {
        return Ok(out);
    }
    let mut union: Vec<KeyframeId> = wanted.iter().flatten().copied().collect();
    union.sort_unstable();
    union.dedup();
    let (mut loaded, misses) = engine.keyframes.get_many(&union);
    if !misses.is_empty() {
        loaded.extend(engine.keyframes.insert_many(store.get_keyframes(map, &misses).await?));
    }
    let by_id: HashMap<KeyframeId, Arc<CachedKeyframe>> =
        loaded.into_iter().map(|k| (k.keyframe.id, k)).collect();
    out.vocabulary = Some(vocabulary);
    out.per_keyframe = wanted
        .iter()
        .map(|ids| {
            // Only another session's keyframe can answer (see `MapWide::verify`).
            ids.iter()
                .filter_map(|id| by_id.get(id).filter(|k| k.keyframe.session != session).cloned())
                .collect()
        })
        .collect();
    Ok(out)
}

/// Relocalization of a batch keyframe against the whole map, for the second chance.
struct MapWide<'a> {
    relocalizer: &'a Relocalizer,
    index: &'a InvertedIndex,
    vocabulary: &'a Vocabulary,
    vocabulary_id: VocabularyId,
    covisibility: &'a CovisibilityGraph,
    candidates: &'a SecondChance,
    min_inlier_fraction: f64,
}

/// How far the map-wide answer may be from the keyframe's own map pose and still confirm it.
const AGREE_TRANSLATION_M: f64 = 1.0;
const AGREE_ROTATION_DEG: f64 = 10.0;

impl MapWide<'_> {
    /// The experience (of another session) whose keyframe localizes batch keyframe `i` where it
    /// says it is, with at least the minimum inlier fraction.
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
            .map(|k| {
                let fv = k.feature_vector(self.vocabulary_id).unwrap_or_else(|| {
                    let fv = Arc::new(
                        self.vocabulary
                            .transform_with_features(&k.keyframe.descriptors, levels_up)
                            .1,
                    );
                    k.set_feature_vector(self.vocabulary_id, fv.clone());
                    fv
                });
                (k.clone(), Some(fv))
            })
            .collect();
        let view = StoreMapView::new(with_fv, self.covisibility);
        let query = Query {
            camera: kf.camera,
            keypoints: &kf.keypoints,
            descriptors: &kf.descriptors,
            prior: None,
        };
        let outcome =
            self.relocalizer.relocalize(&view, self.index, self.vocabulary, &query).ok()?;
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
        let answering =
            candidates.iter().find(|k| Some(k.keyframe.id.0 as u64) == outcome.keyframe)?;
        if answering.keyframe.session == session {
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

#[cfg(test)]
mod tests {
    use super::SparseKeyframe;

    #[test]
    fn sparse_below_the_floor_over_the_fraction() {
        // The defaults: 15 inliers, 10 % of the keypoints → 150 keypoints.
        let sparse = SparseKeyframe::new(15, 0.10);
        assert!(sparse.is_weak(34) && sparse.is_weak(149));
        assert!(!sparse.is_weak(150) && !sparse.is_weak(1000));
        // 15 / 0.3 = 50 exactly (ceil of a float that may land a hair above 50).
        assert!(SparseKeyframe::new(15, 0.3).is_weak(49));
        // No fraction rule: the floor alone decides, no keyframe is weak.
        assert!(!SparseKeyframe::new(15, 0.0).is_weak(0));
    }
}
