//! Route handlers: parse → validate → call the store / pipeline → render. No logic of their own.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;

use super::dto::*;
use super::error::{ApiError, ApiResult};
use super::extract::{WireBody, parse_id};
use super::{AppState, OPENAPI_YAML, validate};
use crate::auth::Caller;
use crate::auth::policy::Role;
use crate::features::Descriptor;
use crate::geometry::{Pose, se3};
use crate::model::{JobState, KeyframeId, MapId, MapInfo, SessionId, SessionInfo, StoredKeyframe};
use crate::service;
use crate::tasks::{job_ref, parse_job_ref};

pub fn pose_dto(t: &Pose) -> PoseDto {
    let (position, orientation) = se3::to_position_quaternion(t);
    PoseDto { position, orientation }
}

fn map_dto(m: MapInfo) -> MapDto {
    MapDto { id: m.id.to_string(), name: m.name, created_at: m.created_at }
}

fn session_dto(s: SessionInfo) -> SessionDto {
    SessionDto {
        id: s.id.to_string(),
        map: s.map.to_string(),
        robot: s.robot,
        label: s.label,
        state: s.state.as_str().to_owned(),
        in_map_frame: s.map_from_session.is_some(),
        map_from_session: s.map_from_session.as_ref().map(pose_dto),
        keyframes: s.keyframes,
        created_at: s.created_at,
    }
}

fn keyframe_dto(k: StoredKeyframe) -> KeyframeDto {
    KeyframeDto {
        id: k.id.to_string(),
        session: k.session.to_string(),
        client_id: k.client_id,
        timestamp: k.timestamp,
        pose: pose_dto(&k.pose),
        map_pose: k.map_pose.as_ref().map(pose_dto),
        camera: CameraDto {
            fx: k.camera.fx,
            fy: k.camera.fy,
            cx: k.camera.cx,
            cy: k.camera.cy,
            width: k.camera.width,
            height: k.camera.height,
            distortion: k.camera.distortion,
        },
        keypoints: k
            .keypoints
            .iter()
            .map(|p| [p.x as f64, p.y as f64, p.octave as f64, p.angle as f64])
            .collect(),
        descriptors: BASE64.encode(Descriptor::slice_to_bytes(&k.descriptors)),
        depth: k
            .depth
            .iter()
            .any(Option::is_some)
            .then(|| k.depth.iter().map(|d| d.map(f64::from)).collect()),
        landmarks: k.observations,
        points: k
            .points
            .into_iter()
            .map(|p| StoredPointDto {
                id: p.id,
                local_id: p.local_id,
                position: p.position,
                observers: p.observers,
            })
            .collect(),
    }
}

fn map_id(raw: &str) -> ApiResult<MapId> {
    parse_id(raw, "map")
}

fn session_id(raw: &str) -> ApiResult<SessionId> {
    parse_id(raw, "session")
}

pub async fn healthz() -> &'static str {
    "ok"
}

/// `ready`, or `degraded: <code> …` while the store refuses writes. Still 200 then: reads
/// (relocalization, retrieval, keyframes) are served, and taking the node out of rotation would
/// stop robots from relocalizing at all.
pub async fn readyz(State(state): State<AppState>) -> ApiResult<String> {
    state.app.store.list_maps().await?;
    Ok(match state.health.degraded() {
        None => "ready".to_owned(),
        Some(d) => format!(
            "degraded: {} for {:.0} s: writes are refused, reads are served",
            d.fault.code(),
            d.since.elapsed().as_secs_f64()
        ),
    })
}

pub async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}

pub async fn create_map(
    State(state): State<AppState>,
    WireBody(body): WireBody<CreateMap>,
) -> ApiResult<(StatusCode, Json<MapDto>)> {
    validate::name("name", &body.name)?;
    let map = crate::service::maps::create(&state.app, &body.name).await?;
    Ok((StatusCode::CREATED, Json(map_dto(map))))
}

/// The maps the caller's token may see.
pub async fn list_maps(State(state): State<AppState>, caller: Caller) -> ApiResult<Json<MapList>> {
    let maps = state.app.store.list_maps().await?;
    let visible =
        maps.into_iter().filter(|m| caller.role == Role::Admin || caller.scope.sees(m.id));
    Ok(Json(MapList { maps: visible.map(map_dto).collect() }))
}

pub async fn get_map(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<MapDto>> {
    Ok(Json(map_dto(state.app.store.get_map(map_id(&map)?).await?)))
}

pub async fn delete_map(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<StatusCode> {
    let map = map_id(&map)?;
    state.app.store.delete_map(map).await?;
    state.app.indexes.drop_map(map);
    Ok(StatusCode::NO_CONTENT)
}

pub async fn create_session(
    State(state): State<AppState>,
    caller: Caller,
    Path(map): Path<String>,
    WireBody(body): WireBody<CreateSession>,
) -> ApiResult<(StatusCode, Json<SessionDto>)> {
    let map = map_id(&map)?;
    validate::name("robot", &body.robot)?;
    if let Some(label) = &body.label {
        validate::name("label", label)?;
    }
    let s = state
        .app
        .store
        .create_session_owned(
            map,
            &body.robot,
            body.label.as_deref(),
            body.in_map_frame,
            caller.token,
        )
        .await?;
    Ok((StatusCode::CREATED, Json(session_dto(s))))
}

pub async fn list_sessions(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<SessionList>> {
    let sessions = state.app.store.list_sessions(map_id(&map)?).await?;
    Ok(Json(SessionList { sessions: sessions.into_iter().map(session_dto).collect() }))
}

pub async fn get_session(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
) -> ApiResult<Json<SessionDto>> {
    let s = state.app.store.get_session(map_id(&map)?, session_id(&session)?).await?;
    Ok(Json(session_dto(s)))
}

pub async fn close_session(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
) -> ApiResult<Json<SessionDto>> {
    let s = state.app.store.close_session(map_id(&map)?, session_id(&session)?).await?;
    Ok(Json(session_dto(s)))
}

pub async fn upload_keyframes(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
    WireBody(body): WireBody<KeyframeBatch>,
) -> ApiResult<Json<BatchResult>> {
    let (map, session) = (map_id(&map)?, session_id(&session)?);
    let (max_batch, max_keypoints) = (state.config.max_batch, state.config.limits.max_keypoints);
    // Decoding base64 and back-projecting depth are CPU work: keep them off the reactor.
    let batch = crate::background::spawn(move || validate::batch(&body, max_batch, max_keypoints))
        .await
        .map_err(|e| ApiError::internal(format!("validation task failed: {e}")))??;
    let up = service::ingest::upload(&state.app, map, session, batch).await?;
    let dropped = (up.revisits.len() + up.saturated.len()) as u64;
    let (accepted, duplicates) = (up.accepted.len() as u64, up.duplicates.len() as u64);
    state.metrics.observe_upload(&map.to_string(), accepted, duplicates, dropped);
    Ok(Json(BatchResult {
        accepted: up.accepted.iter().map(KeyframeId::to_string).collect(),
        duplicates: up.duplicates,
        culled: up.culled.iter().map(KeyframeId::to_string).collect(),
        novel_experiences: up.novel_experiences,
        revisits: up.revisits,
        saturated: up.saturated,
    }))
}

pub async fn get_keyframe(
    State(state): State<AppState>,
    Path((map, keyframe)): Path<(String, String)>,
) -> ApiResult<Json<KeyframeDto>> {
    let map = map_id(&map)?;
    let keyframe: KeyframeId = parse_id(&keyframe, "keyframe")?;
    Ok(Json(keyframe_dto(state.app.store.get_keyframe(map, keyframe).await?)))
}

/// Keyframe poses in the map frame (session frame while the session is not in the map frame);
/// TUM format (`timestamp tx ty tz qx qy qz qw`) with `Accept: text/plain`.
pub async fn trajectory(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let (map, session) = (map_id(&map)?, session_id(&session)?);
    let info = state.app.store.get_session(map, session).await?;
    let poses = state.app.store.trajectory(map, session).await?;
    let frame = info.map_from_session.unwrap_or_else(Pose::identity);
    let wants_text = headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.contains("text/plain"));
    if wants_text {
        let mut out = String::from("# timestamp tx ty tz qx qy qz qw\n");
        for p in &poses {
            let (t, q) = se3::to_position_quaternion(&(frame * p.pose));
            out.push_str(&format!(
                "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
                p.timestamp, t[0], t[1], t[2], q[0], q[1], q[2], q[3]
            ));
        }
        return Ok(([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], out).into_response());
    }
    let poses = poses.iter().map(|p| TrajectoryPoseDto {
        keyframe: p.keyframe.to_string(),
        timestamp: p.timestamp,
        pose: pose_dto(&(frame * p.pose)),
    });
    let body = TrajectoryDto {
        session: session.to_string(),
        in_map_frame: info.map_from_session.is_some(),
        poses: poses.collect(),
    };
    Ok(Json(body).into_response())
}

pub async fn get_vocabulary(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<VocabularyDto>> {
    let map = map_id(&map)?;
    let (info, _) = state
        .app
        .store
        .active_vocabulary(map)
        .await?
        .ok_or_else(|| ApiError::not_found("vocabulary"))?;
    let indexed = state.app.indexes.map(map).indexed_keyframes() as u64;
    Ok(Json(VocabularyDto {
        id: info.id.to_string(),
        k: info.k,
        levels: info.levels,
        words: info.words,
        source: info.source.as_str().to_owned(),
        created_at: info.created_at,
        indexed_keyframes: indexed,
    }))
}

pub async fn train_vocabulary(
    State(state): State<AppState>,
    Path(map): Path<String>,
    req: axum::extract::Request,
) -> ApiResult<(StatusCode, Json<JobAccepted>)> {
    let map = map_id(&map)?;
    let body = super::extract::read_limited(req, state.config.body_limit).await?;
    // Both fields are optional, and so is the body.
    let body: TrainVocabulary = if body.iter().all(u8::is_ascii_whitespace) {
        TrainVocabulary::default()
    } else {
        super::extract::decode_json(&body)?
    };
    let k = body.k.unwrap_or(10);
    let job = service::vocabulary::train(&state.app, map, k, body.levels).await?;
    Ok((StatusCode::ACCEPTED, Json(JobAccepted { job: job_ref(map, job) })))
}

pub async fn import_vocabulary(
    State(state): State<AppState>,
    Path(map): Path<String>,
    req: axum::extract::Request,
) -> ApiResult<(StatusCode, Json<JobAccepted>)> {
    let map = map_id(&map)?;
    let is_text = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("text/plain"));
    if !is_text {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "send the vocabulary as text/plain in the DBoW2 / ORB-SLAM text format",
        ));
    }
    // 404 before a body of up to the vocabulary limit is read.
    state.app.store.get_map(map).await?;
    let text = super::extract::read_limited(req, state.config.vocabulary_limit).await?;
    let job = service::vocabulary::import(&state.app, map, text).await?;
    Ok((StatusCode::ACCEPTED, Json(JobAccepted { job: job_ref(map, job) })))
}

pub async fn export_vocabulary(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Response> {
    let map = map_id(&map)?;
    let (_, text) = state
        .app
        .store
        .active_vocabulary(map)
        .await?
        .ok_or_else(|| ApiError::not_found("vocabulary"))?;
    Ok(([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], text).into_response())
}

pub async fn retrieve(
    State(state): State<AppState>,
    Path(map): Path<String>,
    WireBody(body): WireBody<RetrieveRequest>,
) -> ApiResult<Json<RetrieveResponse>> {
    let map = map_id(&map)?;
    let top = body.top.unwrap_or(10);
    if !(1..=1000).contains(&top) {
        return Err(ApiError::invalid("invalid_top", "top must be within 1–1000"));
    }
    let descriptors = validate::retrieval_descriptors(&body, state.config.limits.max_keypoints)?;
    let r = service::retrieve::retrieve(&state.app, map, descriptors, top).await?;
    let flat = r.flat.candidates.iter();
    Ok(Json(RetrieveResponse {
        candidates: flat
            .map(|c| CandidateDto {
                keyframe: c.keyframe.to_string(),
                score: c.score as f64,
                common_words: c.common_words,
            })
            .collect(),
        margin: r.flat.margin as f64,
        achievable_score: r.flat.achievable_score as f64,
        places: r.grouped.groups.iter().take(top).map(place_dto).collect(),
        postings_touched: r.flat.postings_touched,
        timings_us: serde_json::json!({
            "bow": r.bow_us, "retrieve": r.total_us - r.bow_us, "total": r.total_us,
        }),
    }))
}

fn place_dto(p: &crate::retrieval::GroupCandidate) -> PlaceDto {
    PlaceDto {
        keyframe: p.keyframe.to_string(),
        score: p.score as f64,
        group_score: p.group_score as f64,
        group_size: p.group_size,
    }
}

pub async fn get_job(
    State(state): State<AppState>,
    Path(job): Path<String>,
) -> ApiResult<Json<JobDto>> {
    let (map, id) = parse_job_ref(&job).ok_or_else(|| ApiError::not_found("job"))?;
    let mut j = state.app.store.get_job(map, id).await?;
    // An end the store could not record yet (a storage fault) is the truth meanwhile.
    if let Some(end) = state.app.tasks.unrecorded_end(map, id) {
        j.progress = if end.state == JobState::Done { 1.0 } else { 0.0 };
        (j.state, j.report) = (end.state, Some(end.report));
    }
    Ok(Json(JobDto {
        id: job_ref(j.map, j.id),
        map: j.map.to_string(),
        kind: j.kind,
        state: j.state.as_str().to_owned(),
        progress: j.progress,
        report: j.report,
        created_at: j.created_at,
        updated_at: j.updated_at,
    }))
}
