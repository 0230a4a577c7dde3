//! Relocalization of one camera frame against a map: ask the in-memory index which keyframes
//! the pipeline will read (every keyframe of a small map without a vocabulary when
//! `App::verify_all_max_keyframes` allows it), load them (cache, then the store), run the
//! pipeline on the bounded CPU pool and log the attempt.

use std::time::Instant;

use super::{App, ServiceError, ServiceResult, blocking};
use crate::features::{Descriptor, Keypoint};
use crate::geometry::Camera;
use crate::indexes::reloc_view::{StoreMapView, candidate_keyframes, keyframes_read};
use crate::model::{KeyframeId, MapId, RelocAttempt, SessionId, VocabularyId};
use crate::orb::{Features, GrayImage, OrbConfig, OrbExtractor};
use crate::reloc::{PosePrior, Query, RelocOutcome, RelocScratch, RelocStatus, Retrieved};
use crate::retrieval::GroupCandidate;
use crate::vocab::FeatureVector;

/// Widest or tallest image the server decodes (larger ones are refused before any pixel is
/// allocated).
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// One frame's features (validated), and the robot's session when it sent one.
#[derive(Debug, Clone)]
pub struct FrameQuery {
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    pub prior: Option<PosePrior>,
    pub session: Option<SessionId>,
}

/// Step 1's BoW and grouped retrieval, handed to the pipeline so it does not run them again.
struct Retrieval {
    vocabulary: VocabularyId,
    query_fv: FeatureVector,
    groups: Vec<GroupCandidate>,
    bow_us: u64,
    retrieve_us: u64,
}

/// The pipeline's answer and what the attempt changed.
#[derive(Debug, Clone)]
pub struct Relocalized {
    pub outcome: RelocOutcome,
    /// This fix put the (still empty) session in the map frame.
    pub anchored: bool,
    /// From `started` to the answer, µs.
    pub latency_us: u64,
}

/// Relocalize `query` against `map`; `started` is when the request arrived (the latency
/// logged with the attempt counts from it).
pub async fn relocalize(
    app: &App,
    map: MapId,
    query: FrameQuery,
    started: Instant,
) -> ServiceResult<Relocalized> {
    // 404 for an unknown map, and the region grid its attempts are logged on.
    let region_size = app.store.map_settings(map).await?.region_size_m;
    let map_index = app.indexes.map(map);
    let vocabulary = map_index.vocabulary();
    // A map without a vocabulary is verified whole up to the size cap; with a vocabulary,
    // retrieval is cheaper at every size (docs/BENCHMARKS.md, `bench small-maps`).
    let cap = app.verify_all_max_keyframes;
    let exhaustive = vocabulary.is_none() && cap > 0 && map_index.keyframe_count()? <= cap;
    if !exhaustive && vocabulary.is_none() {
        return Err(ServiceError::VocabularyMissing);
    }
    let FrameQuery { camera, keypoints, descriptors, prior, session } = query;
    let prior_pose = prior.as_ref().map(|p| p.t_map_camera);

    // 1. Which keyframes will the pipeline read? All of a small map's, else the retrieved ones
    //    (cheap: BoW + index lookup).
    let _slot = app.admission.admit().await?;
    let pipeline_started = Instant::now();
    let (map_index1, relocalizer, descriptors1) =
        (map_index.clone(), app.relocalizer.clone(), descriptors.clone());
    let (wanted, retrieval) = blocking("retrieval", move || {
        let read = map_index1.read()?;
        if exhaustive {
            return Ok((read.covisibility().keyframes().collect::<Vec<KeyframeId>>(), None));
        }
        let vindex = read.vocabulary_index().ok_or(ServiceError::VocabularyMissing)?;
        let levels_up = relocalizer.config.levels_up;
        let t = Instant::now();
        let (bow, query_fv) = vindex.vocabulary.transform_with_features(&descriptors1, levels_up);
        let bow_us = t.elapsed().as_micros() as u64;
        let t = Instant::now();
        let c = candidate_keyframes(&vindex.index, read.covisibility(), &bow, &relocalizer.config);
        let retrieval = Retrieval {
            vocabulary: vindex.vocabulary_id,
            query_fv,
            groups: c.groups,
            bow_us,
            retrieve_us: t.elapsed().as_micros() as u64,
        };
        Ok((c.keyframes, Some(retrieval)))
    })
    .await?;

    // 2. Load them (culled meanwhile: simply absent).
    let loaded = map_index.load_keyframes(app.store.as_ref(), map, &wanted).await?;

    // 3. The pipeline, off the reactor.
    let relocalizer = app.relocalizer.clone();
    let (outcome, map_keyframes) = blocking("relocalization", move || {
        let read = map_index.read()?;
        let query = Query { camera, keypoints: &keypoints, descriptors: &descriptors, prior };
        let invalid =
            |e: crate::reloc::RelocError| ServiceError::invalid("invalid_query", e.to_string());
        if exhaustive {
            // Brute-force matching: no feature vectors needed.
            let view = StoreMapView::new(
                loaded.into_iter().map(|k| (k, None)).collect(),
                read.covisibility(),
            );
            let mut scratch = RelocScratch::default();
            let outcome = relocalizer
                .relocalize_exhaustive(&view, &wanted, &query, &mut scratch)
                .map_err(invalid)?;
            return Ok((outcome, wanted.len() as u64));
        }
        let vindex = read.vocabulary_index().ok_or(ServiceError::VocabularyMissing)?;
        let groups = retrieval.as_ref().map_or(&[][..], |r| r.groups.as_slice());
        let loaded = keyframes_read(loaded, groups, read.covisibility(), &relocalizer.config);
        // Feature vectors under the active vocabulary, computed once per cached keyframe.
        let levels_up = relocalizer.config.levels_up;
        let with_fv = loaded
            .into_iter()
            .map(|k| {
                let fv = k.feature_vector_under(vindex, levels_up);
                (k, Some(fv))
            })
            .collect();
        let view = StoreMapView::new(with_fv, read.covisibility());
        let outcome = match &retrieval {
            // Step 1's retrieval, unless the vocabulary was swapped since.
            Some(r) if r.vocabulary == vindex.vocabulary_id => {
                let retrieved = Retrieved {
                    vocab: &vindex.vocabulary,
                    query_fv: &r.query_fv,
                    groups: &r.groups,
                    bow_us: r.bow_us,
                    retrieve_us: r.retrieve_us,
                    started: pipeline_started,
                };
                let mut scratch = RelocScratch::default();
                relocalizer.relocalize_retrieved(&view, retrieved, &query, &mut scratch)
            }
            _ => relocalizer.relocalize(&view, &vindex.index, &vindex.vocabulary, &query),
        }
        .map_err(invalid)?;
        Ok((outcome, vindex.index.len() as u64))
    })
    .await?;
    drop(_slot);

    let latency_us = started.elapsed().as_micros() as u64;
    // The region of the answer, or of the robot's prior when there is no answer.
    let region = outcome.pose.or(prior_pose).map(|p| {
        let t = p.translation.vector;
        ((t.x / region_size).floor() as i64, (t.y / region_size).floor() as i64)
    });
    let attempt = RelocAttempt {
        session,
        status: outcome.status.as_str().to_owned(),
        keyframe: outcome.keyframe,
        region,
        inliers: outcome.inliers as u64,
        correspondences: outcome.correspondences as u64,
        latency_us,
        map_keyframes,
        fix: outcome.pose.filter(|_| outcome.status == RelocStatus::Localized),
    };
    // The answer stands even when its log entry cannot be written.
    let anchored = match app.store.log_reloc_attempt(map, &attempt).await {
        Ok(anchored) => anchored,
        Err(e) => {
            tracing::warn!(error = %e, "could not log the relocalization attempt");
            false
        }
    };
    Ok(Relocalized { outcome, anchored, latency_us })
}

/// A PNG or JPEG frame's ORB features (the default configuration, what the real-data tests
/// and `lifemap relocalize` use), extracted on the relocalization CPU pool.
#[derive(Debug)]
pub struct Extracted {
    pub width: u32,
    pub height: u32,
    pub features: Features,
    /// Extraction time including the wait for a CPU slot, µs.
    pub orb_us: u64,
}

pub async fn extract_features(
    app: &App,
    image: impl AsRef<[u8]> + Send + 'static,
) -> ServiceResult<Extracted> {
    let started = Instant::now();
    let _slot = app.admission.admit().await?;
    let (width, height, features) = blocking("feature extraction", move || {
        let image = GrayImage::decode(image.as_ref(), MAX_IMAGE_SIDE).map_err(|e| {
            ServiceError::Malformed { code: "invalid_image", message: e.to_string() }
        })?;
        let extractor = OrbExtractor::new(OrbConfig::default())
            .map_err(|e| ServiceError::Worker(format!("ORB configuration: {e}")))?;
        // Both sides are at most MAX_IMAGE_SIDE.
        let (width, height) = (image.width() as u32, image.height() as u32);
        Ok((width, height, extractor.extract(&image)))
    })
    .await?;
    Ok(Extracted { width, height, features, orb_us: started.elapsed().as_micros() as u64 })
}
