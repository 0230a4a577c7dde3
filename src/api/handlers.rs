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
use crate::features::Descriptor;
use crate::geometry::{Pose, se3};
use crate::model::{KeyframeId, MapId, MapInfo, SessionId, SessionInfo, StoredKeyframe};

pub fn pose_dto(t: &Pose) -> PoseDto {
    let (position, orientation) = se3::to_position_quaternion(t);
    PoseDto {
        position,
        orientation,
    }
}

fn map_dto(m: MapInfo) -> MapDto {
    MapDto {
        id: m.id.to_string(),
        name: m.name,
        created_at: m.created_at,
    }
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

const MAX_NAME_BYTES: usize = 200;

fn check_name(field: &str, value: &str) -> ApiResult<()> {
    if value.trim().is_empty() || value.len() > MAX_NAME_BYTES {
        return Err(ApiError::invalid(
            "invalid_name",
            format!("{field} must be 1–{MAX_NAME_BYTES} bytes and not blank"),
        ));
    }
    Ok(())
}

pub async fn healthz() -> &'static str {
    "ok"
}

pub async fn readyz(State(state): State<AppState>) -> ApiResult<&'static str> {
    state.store.list_maps().await?;
    Ok("ready")
}

pub async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}

pub async fn create_map(
    State(state): State<AppState>,
    WireBody(body): WireBody<CreateMap>,
) -> ApiResult<(StatusCode, Json<MapDto>)> {
    check_name("name", &body.name)?;
    let map = state.store.create_map(&body.name).await?;
    Ok((StatusCode::CREATED, Json(map_dto(map))))
}

pub async fn list_maps(State(state): State<AppState>) -> ApiResult<Json<MapList>> {
    let maps = state.store.list_maps().await?;
    Ok(Json(MapList {
        maps: maps.into_iter().map(map_dto).collect(),
    }))
}

pub async fn get_map(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<MapDto>> {
    Ok(Json(map_dto(state.store.get_map(map_id(&map)?).await?)))
}

pub async fn delete_map(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<StatusCode> {
    state.store.delete_map(map_id(&map)?).await?;
    Ok(StatusCode::NO_CONTENT)
}

pub async fn map_stats(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<serde_json::Value>> {
    let c = state.store.map_counts(map_id(&map)?).await?;
    Ok(Json(serde_json::json!({
        "map": map,
        "sessions": c.sessions,
        "keyframes": c.keyframes,
        "map_points": c.map_points,
        "observations": c.observations,
        "posting_entries": c.postings,
        "bytes": {"keyframes": c.bytes_keyframes},
    })))
}

pub async fn create_session(
    State(state): State<AppState>,
    Path(map): Path<String>,
    WireBody(body): WireBody<CreateSession>,
) -> ApiResult<(StatusCode, Json<SessionDto>)> {
    let map = map_id(&map)?;
    check_name("robot", &body.robot)?;
    if let Some(label) = &body.label {
        check_name("label", label)?;
    }
    let s = state
        .store
        .create_session(map, &body.robot, body.label.as_deref())
        .await?;
    Ok((StatusCode::CREATED, Json(session_dto(s))))
}

pub async fn list_sessions(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<SessionList>> {
    let sessions = state.store.list_sessions(map_id(&map)?).await?;
    Ok(Json(SessionList {
        sessions: sessions.into_iter().map(session_dto).collect(),
    }))
}

pub async fn get_session(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
) -> ApiResult<Json<SessionDto>> {
    let s = state
        .store
        .get_session(map_id(&map)?, session_id(&session)?)
        .await?;
    Ok(Json(session_dto(s)))
}

pub async fn close_session(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
) -> ApiResult<Json<SessionDto>> {
    let s = state
        .store
        .close_session(map_id(&map)?, session_id(&session)?)
        .await?;
    Ok(Json(session_dto(s)))
}

pub async fn upload_keyframes(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
    WireBody(body): WireBody<KeyframeBatch>,
) -> ApiResult<Json<BatchResult>> {
    let (map, session) = (map_id(&map)?, session_id(&session)?);
    let max_batch = state.config.max_batch;
    // Decoding base64 and back-projecting depth is CPU work: keep it off the reactor.
    let batch = tokio::task::spawn_blocking(move || validate::batch(&body, max_batch))
        .await
        .map_err(|e| ApiError::internal(format!("validation task failed: {e}")))??;
    let outcome = state.store.insert_keyframes(map, session, batch).await?;
    Ok(Json(BatchResult {
        accepted: outcome.accepted.iter().map(KeyframeId::to_string).collect(),
        duplicates: outcome.duplicates,
        culled: outcome.culled.iter().map(KeyframeId::to_string).collect(),
        novel_experiences: outcome.novel_experiences,
    }))
}

pub async fn get_keyframe(
    State(state): State<AppState>,
    Path((map, keyframe)): Path<(String, String)>,
) -> ApiResult<Json<KeyframeDto>> {
    let map = map_id(&map)?;
    let keyframe: KeyframeId = parse_id(&keyframe, "keyframe")?;
    Ok(Json(keyframe_dto(
        state.store.get_keyframe(map, keyframe).await?,
    )))
}

/// Keyframe poses in the map frame (session frame while the session is not in the map frame);
/// TUM format (`timestamp tx ty tz qx qy qz qw`) with `Accept: text/plain`.
pub async fn trajectory(
    State(state): State<AppState>,
    Path((map, session)): Path<(String, String)>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let (map, session) = (map_id(&map)?, session_id(&session)?);
    let info = state.store.get_session(map, session).await?;
    let poses = state.store.trajectory(map, session).await?;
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
    let body = serde_json::json!({
        "session": session.to_string(),
        "in_map_frame": info.map_from_session.is_some(),
        "poses": poses.iter().map(|p| serde_json::json!({
            "keyframe": p.keyframe.to_string(),
            "timestamp": p.timestamp,
            "pose": pose_dto(&(frame * p.pose)),
        })).collect::<Vec<_>>(),
    });
    Ok(Json(body).into_response())
}
