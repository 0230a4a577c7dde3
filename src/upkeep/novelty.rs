//! The experience novelty gate over an upload batch.
//!
//! **Place.** A keyframe's place is the [`PlaceGrid`] cell of its map-frame pose
//! (`T_map←session · T_session←camera`): a 2 m floor cell × one of 8 heading bins of the optical
//! axis (per-map settings). Only sessions in the map frame have places; the others get theirs
//! when they are merged.
//!
//! **Verification.** A keyframe is checked against each stored experience of its place by the
//! relocalization pipeline itself, run over just that experience's keyframes (their own small
//! inverted index): the experience *verifies* the keyframe when the pipeline answers `localized`
//! (its binomial inlier gate passes at the map's false-accept budget) with at least
//! `novelty_min_inlier_fraction` of the keyframe's features as inliers — the appearance is not
//! just recognisable but well represented.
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

use std::collections::HashMap;

use crate::engine::reloc_view::StoreMapView;
use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose};
use crate::lifelong::{
    Experience, ExperienceId, ExperienceVerifier, MapSettings, NoveltyDecision, NoveltyGate,
    PlaceKey, Verification,
};
use crate::model::{
    ExperienceSlot, KeyframeId, MapId, NewBatch, PlaceAssignment, SessionId, StoredKeyframe,
};
use crate::reloc::{Query, RelocStatus, Relocalizer};
use crate::retrieval::{CovisibilityGraph, InvertedIndex, Scoring};
use crate::store::{MapStore, StoreError};
use crate::vocab::Vocabulary;

/// What the gate did to a batch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GateReport {
    /// Client ids of keyframes dropped as verified revisits.
    pub revisits: Vec<String>,
    /// Keyframes verified against another session's experience (by the pipeline).
    pub verified: usize,
    /// Verifications run.
    pub tried: usize,
}

/// Placeholder ids for experiences this batch creates (never collide with stored ids).
fn pending_id(n: usize) -> ExperienceId {
    ExperienceId(u64::MAX - n as u64)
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
        let mut covis = CovisibilityGraph::new(crate::engine::MIN_SHARED_POINTS);
        let mut bows = Vec::with_capacity(loaded.len());
        for k in &loaded {
            covis
                .add_keyframe(k.id.0 as u64, k.observations.iter().flatten().map(|&p| p as u64))
                .map_err(|e| StoreError::Backend(e.to_string()))?;
            bows.push((k.id.0 as u64, vocabulary.transform(&k.descriptors)));
        }
        let index = InvertedIndex::rebuild(Scoring::L1, bows)
            .map_err(|e| StoreError::Backend(e.to_string()))?;
        let view = StoreMapView::from_stored(loaded, &covis);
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
            inliers = outcome.inliers,
            fraction,
            status = outcome.status.as_str(),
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
    relocalizer: std::sync::Arc<Relocalizer>,
    vocabulary: Option<std::sync::Arc<Vocabulary>>,
    map: MapId,
    session: SessionId,
    map_from_session: Pose,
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

    // Phase 2 (CPU): the decisions, in upload order, each seeing the ones before it.
    tokio::task::spawn_blocking(move || {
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
        for (i, (mut kf, place)) in incoming.into_iter().zip(places).enumerate() {
            let Some(place) = place else {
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
            let decision = gate.decide(&plain, &verifier, &probe)?;
            let placeholder = KeyframeId(-(i as i64) - 1);
            let slot = match decision {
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
                    if experience.0 < u64::MAX / 2 {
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
        Ok((batch, report))
    })
    .await
    .map_err(|e| StoreError::Backend(format!("novelty gate task failed: {e}")))?
}
