//! `POST /v1/maps/{map}/relocalize`: one frame's features in, `T_map←camera` out — or an honest
//! "not here". The pipeline itself is `crate::reloc`; this handler validates, asks the in-memory
//! index which keyframes the pipeline will read (every keyframe when the map has no vocabulary
//! and at most `ApiConfig::verify_all_max_keyframes` keyframes), loads them, runs the
//! pipeline on the bounded CPU pool and logs the attempt.
//!
//! The same route takes a PNG or JPEG (`Content-Type: image/png | image/jpeg`) with the camera
//! as query parameters: the server decodes it and extracts ORB features on the bounded CPU pool,
//! then answers exactly as for the features it extracted.

use std::time::Instant;

use super::dto::{CameraDto, RelocalizeRequest};
use super::error::{ApiError, ApiResult};
use super::extract::{WireBody, parse_id, read_limited};
use super::handlers::pose_dto;
use super::{AppState, validate};
use crate::auth::Caller;
use crate::engine::reloc_view::{StoreMapView, candidate_keyframes};
use crate::model::{KeyframeId, MapId, RelocAttempt, SessionId};
use crate::reloc::{Query, RelocScratch, RelocStatus};
use axum::Json;
use axum::extract::{FromRequest, Path, State};
use axum::http::header::CONTENT_TYPE;
use serde::Deserialize;

/// Widest or tallest image the server decodes (larger ones are `400 invalid_image` before any
/// pixel is allocated).
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// The query parameters of an image relocalization: the camera (width and height are the
/// image's), optional OpenCV distortion (missing coefficients are 0), the frame's timestamp and
/// the client's frame id (both echoed back) and the asking robot's session.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageQuery {
    pub fx: Option<f64>,
    pub fy: Option<f64>,
    pub cx: Option<f64>,
    pub cy: Option<f64>,
    pub k1: Option<f64>,
    pub k2: Option<f64>,
    pub p1: Option<f64>,
    pub p2: Option<f64>,
    pub k3: Option<f64>,
    pub timestamp: Option<f64>,
    pub frame_id: Option<String>,
    pub session: Option<String>,
}

pub async fn relocalize(
    State(state): State<AppState>,
    caller: Caller,
    Path(map): Path<String>,
    req: axum::extract::Request,
) -> ApiResult<Json<serde_json::Value>> {
    let started = Instant::now();
    let media = req
        .headers()
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(|v| v.split(';').next().unwrap_or("").trim().to_ascii_lowercase());
    if matches!(media.as_deref(), Some("image/png" | "image/jpeg" | "image/jpg")) {
        return relocalize_image(state, caller, map, req, started).await.map(Json);
    }
    let body = if media.as_deref() == Some(super::extract::BINCODE) {
        // Old bincode clients' bodies end before `timestamp` and `frame_id`.
        let bytes = read_limited(req, state.config.body_limit).await?;
        lifemap_wire::bincode::decode_relocalize(&bytes).map_err(|e| {
            ApiError::bad_request("malformed_bincode", format!("malformed bincode body: {e}"))
        })?
    } else {
        WireBody::<RelocalizeRequest>::from_request(req, &state).await?.0
    };
    relocalize_features(&state, &caller, &map, body, started).await.map(Json)
}

/// The image form: query → camera (400 when missing), body (413 beyond the body limit) → gray
/// image → ORB features off the reactor (`400 invalid_image` when it does not decode), then the
/// feature pipeline. The response adds `timestamp` (when given), `features` (extracted) and
/// `timings_us.orb`.
async fn relocalize_image(
    state: AppState,
    caller: Caller,
    map: String,
    req: axum::extract::Request,
    started: Instant,
) -> ApiResult<serde_json::Value> {
    let query = axum::extract::Query::<ImageQuery>::try_from_uri(req.uri())
        .map_err(|e| ApiError::bad_request("invalid_query", e.body_text()))?
        .0;
    let (fx, fy, cx, cy) = match (query.fx, query.fy, query.cx, query.cy) {
        (Some(fx), Some(fy), Some(cx), Some(cy)) => (fx, fy, cx, cy),
        _ => {
            return Err(ApiError::bad_request(
                "missing_camera",
                "an image relocalization needs the camera as query parameters fx, fy, cx, cy \
                 (optional k1, k2, p1, p2, k3)",
            ));
        }
    };
    if query.timestamp.is_some_and(|t| !t.is_finite()) {
        return Err(ApiError::bad_request("invalid_query", "timestamp must be a finite number"));
    }
    // Before the body is read and the extraction's CPU is spent.
    validate::frame_echo(None, query.frame_id.as_deref())?;
    let k = [query.k1, query.k2, query.p1, query.p2, query.k3];
    let distortion = k.iter().any(Option::is_some).then(|| k.map(|c| c.unwrap_or(0.0)));
    let bytes = read_limited(req, state.config.body_limit).await?;
    // 404 before the extraction's CPU is spent.
    let map_id: MapId = parse_id(&map, "map")?;
    state.store.map_settings(map_id).await?;

    let extracting = Instant::now();
    let slot = state.reloc.admit().await?;
    let features = tokio::task::spawn_blocking(move || extract_features(&bytes))
        .await
        .map_err(|e| ApiError::internal(format!("feature extraction failed: {e}")))??;
    drop(slot);
    let orb_us = extracting.elapsed().as_micros() as u64;
    state.metrics.observe_stage("orb", orb_us);

    use base64::Engine;
    let (width, height, features) = features;
    let body = RelocalizeRequest {
        camera: CameraDto { fx, fy, cx, cy, width, height, distortion },
        keypoints: features
            .keypoints
            .iter()
            .map(|k| [f64::from(k.x), f64::from(k.y), f64::from(k.octave), f64::from(k.angle)])
            .collect(),
        descriptors: base64::engine::general_purpose::STANDARD
            .encode(crate::features::Descriptor::slice_to_bytes(&features.descriptors)),
        prior: None,
        session: query.session,
        timestamp: query.timestamp,
        frame_id: query.frame_id,
    };
    let mut answer = relocalize_features(&state, &caller, &map, body, started).await?;
    answer["features"] = serde_json::json!(features.keypoints.len());
    answer["timings_us"]["orb"] = serde_json::json!(orb_us);
    Ok(answer)
}

/// Decode a PNG / JPEG and extract ORB features with the default configuration (what the
/// real-data tests and `lifemap relocalize` use); returns the image's width and height too.
fn extract_features(bytes: &[u8]) -> ApiResult<(u32, u32, crate::orb::Features)> {
    use crate::orb::{GrayImage, OrbConfig, OrbExtractor};
    let image = GrayImage::decode(bytes, MAX_IMAGE_SIDE)
        .map_err(|e| ApiError::bad_request("invalid_image", e.to_string()))?;
    let extractor = OrbExtractor::new(OrbConfig::default())
        .map_err(|e| ApiError::internal(format!("ORB configuration: {e}")))?;
    // Both sides are at most MAX_IMAGE_SIDE.
    let (width, height) = (image.width() as u32, image.height() as u32);
    Ok((width, height, extractor.extract(&image)))
}

/// The feature form (JSON / bincode body), and the second half of the image form.
async fn relocalize_features(
    state: &AppState,
    caller: &Caller,
    map: &str,
    body: RelocalizeRequest,
    started: Instant,
) -> ApiResult<serde_json::Value> {
    let map: MapId = parse_id(map, "map")?;
    // 404 for an unknown map, and the region grid its attempts are logged on.
    let region_size = state.store.map_settings(map).await?.region_size_m;
    let session: Option<SessionId> =
        body.session.as_deref().map(|s| parse_id(s, "session")).transpose()?;
    if let Some(s) = session {
        state.store.get_session(map, s).await?;
        // A fix may anchor only a session the robot's token created.
        super::access::require_owner(state, caller, map, s).await?;
    }
    let validate::RelocalizeQuery { camera, keypoints, descriptors, prior } =
        validate::relocalize_query(&body, state.config.limits.max_keypoints)?;
    validate::frame_echo(body.timestamp, body.frame_id.as_deref())?;
    let (timestamp, frame_id) = (body.timestamp, body.frame_id);
    let prior_pose = prior.as_ref().map(|p| p.t_map_camera);
    let engine = state.engine.map(map);
    let vocabulary = engine.vocabulary();
    // A map without a vocabulary is verified whole up to the size cap; with a vocabulary,
    // retrieval is cheaper at every measured size (`lifemap bench small-maps`).
    let exhaustive = {
        let covis =
            engine.covisibility.read().map_err(|_| ApiError::internal("covisibility lock"))?;
        let cap = state.config.verify_all_max_keyframes;
        (vocabulary.is_none() && cap > 0 && covis.len() <= cap)
            .then(|| covis.keyframes().collect::<Vec<u64>>())
    };
    if exhaustive.is_none() && vocabulary.is_none() {
        return Err(super::handlers::vocabulary_missing());
    }

    // 1. Which keyframes will the pipeline read? All of a small map's, else the retrieved ones
    //    (cheap: BoW + index lookup).
    let _slot = state.reloc.admit().await?;
    let wanted = match (&exhaustive, &vocabulary) {
        (Some(all), _) => all.clone(),
        (None, Some((_, vocabulary))) => {
            let relocalizer = state.relocalizer.clone();
            let (engine1, vocab1, descriptors1) =
                (engine.clone(), vocabulary.clone(), descriptors.clone());
            tokio::task::spawn_blocking(move || -> ApiResult<Vec<u64>> {
                let bow = vocab1.transform(&descriptors1);
                let places =
                    engine1.places.read().map_err(|_| ApiError::internal("index lock poisoned"))?;
                let place = places.as_ref().ok_or_else(super::handlers::vocabulary_missing)?;
                let covis = engine1
                    .covisibility
                    .read()
                    .map_err(|_| ApiError::internal("covisibility lock"))?;
                Ok(candidate_keyframes(&place.index, &covis, &bow, &relocalizer.config))
            })
            .await
            .map_err(|e| ApiError::internal(format!("retrieval failed: {e}")))??
        }
        (None, None) => return Err(super::handlers::vocabulary_missing()),
    };

    // 2. Load them: decoded keyframes come from the engine's cache, the rest from the store in
    //    one read (culled meanwhile: simply absent).
    let wanted: Vec<KeyframeId> = wanted.into_iter().map(|id| KeyframeId(id as i64)).collect();
    let (mut loaded, misses) = engine.keyframes.get_many(&wanted);
    if !misses.is_empty() {
        let fresh = state.store.get_keyframes(map, &misses).await?;
        loaded.extend(engine.keyframes.insert_many(fresh));
    }

    // 3. The pipeline, off the reactor.
    let relocalizer = state.relocalizer.clone();
    let outcome = tokio::task::spawn_blocking(move || {
        let covis =
            engine.covisibility.read().map_err(|_| ApiError::internal("covisibility lock"))?;
        let query = Query { camera, keypoints: &keypoints, descriptors: &descriptors, prior };
        let invalid =
            |e: crate::reloc::RelocError| ApiError::invalid("invalid_query", e.to_string());
        if let Some(all) = exhaustive {
            // Brute-force matching: no feature vectors needed.
            let view = StoreMapView::new(loaded.into_iter().map(|k| (k, None)).collect(), &*covis);
            let mut scratch = RelocScratch::default();
            return relocalizer
                .relocalize_exhaustive(&view, &all, &query, &mut scratch)
                .map(|o| (o, all.len() as u64))
                .map_err(invalid);
        }
        let places = engine.places.read().map_err(|_| ApiError::internal("index lock poisoned"))?;
        let place = places.as_ref().ok_or_else(super::handlers::vocabulary_missing)?;
        let vocabulary = place.vocabulary.clone();
        let map_keyframes = place.index.len() as u64;
        // Feature vectors under the active vocabulary, computed once per cached keyframe.
        let levels_up = relocalizer.config.levels_up;
        let with_fv = loaded
            .into_iter()
            .map(|k| {
                let fv = k.feature_vector(place.vocabulary_id).unwrap_or_else(|| {
                    let fv = std::sync::Arc::new(
                        vocabulary.transform_with_features(&k.keyframe.descriptors, levels_up).1,
                    );
                    k.set_feature_vector(place.vocabulary_id, fv.clone());
                    fv
                });
                (k, Some(fv))
            })
            .collect();
        let view = StoreMapView::new(with_fv, &*covis);
        relocalizer
            .relocalize(&view, &place.index, &vocabulary, &query)
            .map(|o| (o, map_keyframes))
            .map_err(invalid)
    })
    .await
    .map_err(|e| ApiError::internal(format!("relocalization failed: {e}")))??;
    let (outcome, map_keyframes) = outcome;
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
        keyframe: outcome.keyframe.map(|k| KeyframeId(k as i64)),
        region,
        inliers: outcome.inliers as u64,
        correspondences: outcome.correspondences as u64,
        latency_us,
        map_keyframes,
        fix: outcome.pose.filter(|_| outcome.status == RelocStatus::Localized),
    };
    let mut reason = outcome.reason.clone();
    match state.store.log_reloc_attempt(map, &attempt).await {
        Ok(true) => reason.push_str("; session anchored in the map frame by this fix"),
        Ok(false) => {}
        Err(e) => tracing::warn!(error = %e, "could not log the relocalization attempt"),
    }
    state.metrics.observe_relocalization(&outcome.timings_us, latency_us);
    let mut timings =
        serde_json::to_value(outcome.timings_us).map_err(|e| ApiError::internal(e.to_string()))?;
    timings["total"] = serde_json::json!(latency_us);
    let localized = outcome.status == RelocStatus::Localized;
    let mut answer = serde_json::json!({
        "status": outcome.status.as_str(),
        "reason": reason,
        "pose": outcome.pose.as_ref().filter(|_| localized).map(pose_dto),
        "covariance": outcome.covariance.filter(|_| localized).map(|c| c.to_vec()),
        "keyframe": outcome.keyframe.map(|k| k.to_string()),
        "inliers": outcome.inliers,
        "correspondences": outcome.correspondences,
        "inlier_threshold": outcome.inlier_threshold,
        "false_accept_probability": outcome.false_accept_probability,
        "retrieval": outcome.retrieval,
        "ransac": outcome.ransac,
        "timings_us": timings,
    });
    // Echoed only when sent, so an old client's answer is unchanged.
    if let Some(t) = timestamp {
        answer["timestamp"] = serde_json::json!(t);
    }
    if let Some(id) = frame_id {
        answer["frame_id"] = serde_json::json!(id);
    }
    Ok(answer)
}
