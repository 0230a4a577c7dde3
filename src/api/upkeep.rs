//! Lifelong-bounds endpoints: `POST /cull`, `GET|PUT /settings`, the `GET /stats` dashboard and
//! `GET /metrics`. Thin: parse, call `service::cull` / the store, shape the JSON.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::header;
use serde::{Deserialize, Serialize};

use super::AppState;
use super::error::{ApiError, ApiResult};
use super::extract::{WireBody, parse_id};
use crate::lifelong::{CullDecision, CullPolicy, KeepReason, KeyframeVerdict, MapSettings};
use crate::model::{KeyframeId, MapId};
use crate::service;

#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CullRequest {
    /// Report what would be culled without changing anything.
    pub dry_run: bool,
    /// Keyframes to check (every keyframe of the map when absent).
    pub keyframes: Option<Vec<String>>,
    /// Thresholds for this pass instead of the map's settings.
    pub policy: Option<CullPolicy>,
}

fn reason(d: CullDecision) -> &'static str {
    match d {
        CullDecision::Remove => "redundant",
        CullDecision::Keep(KeepReason::NoMapPoints) => "no_map_points",
        CullDecision::Keep(KeepReason::NotRedundant) => "not_redundant",
        CullDecision::Keep(KeepReason::LastWitness) => "last_witness",
        CullDecision::Keep(KeepReason::Unplaced) => "unplaced",
    }
}

pub async fn cull(
    State(state): State<AppState>,
    Path(map): Path<String>,
    req: axum::extract::Request,
) -> ApiResult<Json<CullResponse>> {
    use axum::extract::FromRequest;
    let map: MapId = parse_id(&map, "map")?;
    // The body is optional: `POST /cull` with none is a full pass under the map's settings.
    let empty = req.headers().get(header::CONTENT_LENGTH).is_none_or(|v| v == "0")
        && req.headers().get(header::TRANSFER_ENCODING).is_none();
    let body = if empty {
        CullRequest::default()
    } else {
        WireBody::<CullRequest>::from_request(req, &state).await?.0
    };
    let candidates = body
        .keyframes
        .map(|ids| ids.iter().map(|k| parse_id::<KeyframeId>(k, "keyframe")).collect())
        .transpose()?;
    let (plan, policy) =
        service::cull::cull(&state.app, map, candidates, body.policy, body.dry_run).await?;
    Ok(Json(CullResponse {
        dry_run: body.dry_run,
        checked: plan.report.len(),
        culled: plan.remove.iter().map(KeyframeId::to_string).collect(),
        points_deleted: plan.delete_points.len(),
        observer_decrements: plan.decrements.len(),
        policy,
        keyframes: plan.report.iter().map(verdict_dto).collect(),
    }))
}

/// What `POST /cull` answers.
#[derive(Debug, Serialize)]
pub struct CullResponse {
    pub dry_run: bool,
    pub checked: usize,
    pub culled: Vec<String>,
    pub points_deleted: usize,
    pub observer_decrements: usize,
    pub policy: CullPolicy,
    pub keyframes: Vec<VerdictDto>,
}

#[derive(Debug, Serialize)]
pub struct VerdictDto {
    pub keyframe: String,
    pub points: usize,
    pub redundant_points: usize,
    pub redundancy: f64,
    pub decision: &'static str,
    pub reason: &'static str,
}

fn verdict_dto(v: &KeyframeVerdict) -> VerdictDto {
    VerdictDto {
        keyframe: v.keyframe.to_string(),
        points: v.points,
        redundant_points: v.redundant_points,
        redundancy: v.redundancy,
        decision: if v.decision == CullDecision::Remove { "remove" } else { "keep" },
        reason: reason(v.decision),
    }
}

pub async fn get_settings(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<MapSettings>> {
    Ok(Json(state.app.store.map_settings(parse_id(&map, "map")?).await?))
}

pub async fn put_settings(
    State(state): State<AppState>,
    Path(map): Path<String>,
    WireBody(settings): WireBody<MapSettings>,
) -> ApiResult<Json<MapSettings>> {
    let map: MapId = parse_id(&map, "map")?;
    settings.validate().map_err(|e| ApiError::invalid("invalid_settings", e.to_string()))?;
    service::cull::check_policy(&settings.cull)?;
    state.app.store.set_map_settings(map, &settings).await?;
    Ok(Json(settings))
}

/// The map-size and health dashboard.
pub async fn map_stats(
    State(state): State<AppState>,
    Path(map): Path<String>,
) -> ApiResult<Json<service::stats::MapStats>> {
    let map: MapId = parse_id(&map, "map")?;
    Ok(Json(service::stats::map_stats(&state.app, map).await?))
}
