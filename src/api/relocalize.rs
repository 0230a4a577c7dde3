//! `POST /v1/maps/{map}/relocalize`: one frame's features in, `T_map←camera` out — or an honest
//! "not here". Parses the body (JSON / bincode features, or a PNG / JPEG with the camera as
//! query parameters), checks that a robot names only its own session, calls
//! `service::relocalize` and renders [`RelocalizeAnswer`].

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::dto::{CameraDto, PoseDto, RelocalizeRequest};
use super::error::{ApiError, ApiResult};
use super::extract::{WireBody, parse_id, read_limited};
use super::handlers::pose_dto;
use super::{AppState, validate};
use crate::auth::Caller;
use crate::model::{MapId, SessionId};
use crate::reloc::{RansacSummary, RelocStatus, RetrievalSummary, StageTimings};
use crate::service::relocalize::{self as service, FrameQuery, Relocalized};
use axum::Json;
use axum::extract::{FromRequest, Path, State};
use axum::http::header::CONTENT_TYPE;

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

/// The answer (`RelocalizeResponse` in the spec).
#[derive(Debug, Serialize)]
pub struct RelocalizeAnswer {
    pub status: &'static str,
    pub reason: String,
    /// `T_map←camera`, when localized.
    pub pose: Option<PoseDto>,
    pub covariance: Option<Vec<f64>>,
    pub keyframe: Option<String>,
    pub inliers: usize,
    pub correspondences: usize,
    pub inlier_threshold: f64,
    pub false_accept_probability: f64,
    pub retrieval: RetrievalSummary,
    pub ransac: RansacSummary,
    pub timings_us: AnswerTimings,
    /// Echoed when sent, so an old client's answer is unchanged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timestamp: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_id: Option<String>,
    /// Features extracted from an image query.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub features: Option<usize>,
}

/// The pipeline's stage timings with `total` from the request's arrival, and `orb` for images.
#[derive(Debug, Serialize)]
pub struct AnswerTimings {
    #[serde(flatten)]
    pub stages: StageTimings,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orb: Option<u64>,
}

pub async fn relocalize(
    State(state): State<AppState>,
    caller: Caller,
    Path(map): Path<String>,
    req: axum::extract::Request,
) -> ApiResult<Json<RelocalizeAnswer>> {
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
    let map: MapId = parse_id(&map, "map")?;
    let mut query = validate::relocalize_query(&body, state.config.limits.max_keypoints)?;
    validate::frame_echo(body.timestamp, body.frame_id.as_deref())?;
    query.session = own_session(&state, &caller, map, body.session.as_deref()).await?;
    let answer = service::relocalize(&state.app, map, query, started).await?;
    state.metrics.observe_relocalization(&answer.outcome.timings_us, answer.latency_us);
    Ok(Json(render(answer, body.timestamp, body.frame_id)))
}

/// The session a query names, checked: stored, and (for a robot) created by its token — a fix
/// may anchor only the caller's own session.
async fn own_session(
    state: &AppState,
    caller: &Caller,
    map: MapId,
    raw: Option<&str>,
) -> ApiResult<Option<SessionId>> {
    let Some(raw) = raw else { return Ok(None) };
    let session: SessionId = parse_id(raw, "session")?;
    state.app.store.get_session(map, session).await?;
    super::access::require_owner(state, caller, map, session).await?;
    Ok(Some(session))
}

/// The image form: query → camera (400 when missing), body (413 beyond the body limit) → ORB
/// features (`400 invalid_image` when it does not decode), then the same pipeline.
async fn relocalize_image(
    state: AppState,
    caller: Caller,
    map: String,
    req: axum::extract::Request,
    started: Instant,
) -> ApiResult<RelocalizeAnswer> {
    let query = axum::extract::Query::<ImageQuery>::try_from_uri(req.uri())
        .map_err(|e| ApiError::bad_request("invalid_query", e.body_text()))?
        .0;
    let camera = image_camera(&query)?;
    if query.timestamp.is_some_and(|t| !t.is_finite()) {
        return Err(ApiError::bad_request("invalid_query", "timestamp must be a finite number"));
    }
    // Before the body is read and the extraction's CPU is spent.
    validate::frame_echo(None, query.frame_id.as_deref())?;
    let bytes = read_limited(req, state.config.body_limit).await?;
    let map: MapId = parse_id(&map, "map")?;
    // 404 before the extraction's CPU is spent.
    state.app.store.get_map(map).await?;
    let session = own_session(&state, &caller, map, query.session.as_deref()).await?;
    let extracted = service::extract_features(&state.app, bytes).await?;
    state.metrics.observe_stage("orb", extracted.orb_us);
    let camera = validate::camera(&CameraDto {
        width: extracted.width,
        height: extracted.height,
        ..camera
    })?;
    let features = extracted.features;
    let n = features.keypoints.len();
    validate::keypoint_count(n, state.config.limits.max_keypoints, "query")?;
    let frame = FrameQuery {
        camera,
        keypoints: features.keypoints,
        descriptors: features.descriptors,
        prior: None,
        session,
    };
    let answer = service::relocalize(&state.app, map, frame, started).await?;
    state.metrics.observe_relocalization(&answer.outcome.timings_us, answer.latency_us);
    let mut answer = render(answer, query.timestamp, query.frame_id);
    answer.features = Some(n);
    answer.timings_us.orb = Some(extracted.orb_us);
    Ok(answer)
}

/// The camera of an image query (its size is the image's, filled in after decoding).
fn image_camera(q: &ImageQuery) -> ApiResult<CameraDto> {
    let (Some(fx), Some(fy), Some(cx), Some(cy)) = (q.fx, q.fy, q.cx, q.cy) else {
        return Err(ApiError::bad_request(
            "missing_camera",
            "an image relocalization needs the camera as query parameters fx, fy, cx, cy \
             (optional k1, k2, p1, p2, k3)",
        ));
    };
    let k = [q.k1, q.k2, q.p1, q.p2, q.k3];
    let distortion = k.iter().any(Option::is_some).then(|| k.map(|c| c.unwrap_or(0.0)));
    Ok(CameraDto { fx, fy, cx, cy, width: 0, height: 0, distortion })
}

fn render(r: Relocalized, timestamp: Option<f64>, frame_id: Option<String>) -> RelocalizeAnswer {
    let o = r.outcome;
    let localized = o.status == RelocStatus::Localized;
    let mut reason = o.reason;
    if r.anchored {
        reason.push_str("; session anchored in the map frame by this fix");
    }
    RelocalizeAnswer {
        status: o.status.as_str(),
        reason,
        pose: o.pose.as_ref().filter(|_| localized).map(pose_dto),
        covariance: o.covariance.filter(|_| localized).map(|c| c.to_vec()),
        keyframe: o.keyframe.map(|k| k.to_string()),
        inliers: o.inliers,
        correspondences: o.correspondences,
        inlier_threshold: o.inlier_threshold,
        false_accept_probability: o.false_accept_probability,
        retrieval: o.retrieval,
        ransac: o.ransac,
        timings_us: AnswerTimings {
            stages: StageTimings { total: r.latency_us, ..o.timings_us },
            orb: None,
        },
        timestamp,
        frame_id,
        features: None,
    }
}
