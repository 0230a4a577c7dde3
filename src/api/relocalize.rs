//! `POST /v1/maps/{map}/relocalize`: one frame's features in, `T_map←camera` out — or an honest
//! "not here". The pipeline itself is `crate::reloc`; this handler validates, asks the in-memory
//! index which keyframes the pipeline will read (every keyframe when the map has no vocabulary
//! and at most `ApiConfig::verify_all_max_keyframes` keyframes), loads them, runs the
//! pipeline on the bounded CPU pool and logs the attempt.

use std::time::Instant;

use super::dto::RelocalizeRequest;
use super::error::{ApiError, ApiResult};
use super::extract::{WireBody, parse_id};
use super::handlers::pose_dto;
use super::{AppState, validate};
use crate::auth::Caller;
use crate::engine::reloc_view::{StoreMapView, candidate_keyframes};
use crate::model::{KeyframeId, MapId, RelocAttempt, SessionId};
use crate::reloc::{Query, RelocScratch, RelocStatus};
use axum::Json;
use axum::extract::{Path, State};

pub async fn relocalize(
    State(state): State<AppState>,
    caller: Caller,
    Path(map): Path<String>,
    WireBody(body): WireBody<RelocalizeRequest>,
) -> ApiResult<Json<serde_json::Value>> {
    let started = Instant::now();
    let map: MapId = parse_id(&map, "map")?;
    // 404 for an unknown map, and the region grid its attempts are logged on.
    let region_size = state.store.map_settings(map).await?.region_size_m;
    let session: Option<SessionId> =
        body.session.as_deref().map(|s| parse_id(s, "session")).transpose()?;
    if let Some(s) = session {
        state.store.get_session(map, s).await?;
        // A fix may anchor only a session the robot's token created.
        super::access::require_owner(&state, &caller, map, s).await?;
    }
    let validate::RelocalizeQuery { camera, keypoints, descriptors, prior } =
        validate::relocalize_query(&body, state.config.limits.max_keypoints)?;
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
    Ok(Json(serde_json::json!({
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
    })))
}
