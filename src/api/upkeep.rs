//! Lifelong-bounds endpoints: `POST /cull`, `GET|PUT /settings`, the `GET /stats` dashboard and
//! `GET /metrics`. Thin: parse, call `service::cull` / the store, shape the JSON.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::header;
use serde::Deserialize;
use serde_json::{Value, json};

use super::AppState;
use super::error::{ApiError, ApiResult};
use super::extract::{WireBody, parse_id};
use crate::lifelong::stats::{
    GrowthSample, break_even, cost_per_keyframe, experiences_per_place, keyframes_vs_distance,
    posting_lengths, wilson_interval,
};
use crate::lifelong::{CullDecision, CullPolicy, KeepReason, MapSettings};
use crate::model::{KeyframeId, MapId};
use crate::service::{self, ServiceError};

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
) -> ApiResult<Json<Value>> {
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
    let verdicts: Vec<Value> = plan
        .report
        .iter()
        .map(|v| {
            json!({
                "keyframe": v.keyframe.to_string(),
                "points": v.points,
                "redundant_points": v.redundant_points,
                "redundancy": v.redundancy,
                "decision": if v.decision == CullDecision::Remove { "remove" } else { "keep" },
                "reason": reason(v.decision),
            })
        })
        .collect();
    Ok(Json(json!({
        "dry_run": body.dry_run,
        "checked": plan.report.len(),
        "culled": plan.remove.iter().map(KeyframeId::to_string).collect::<Vec<_>>(),
        "points_deleted": plan.delete_points.len(),
        "observer_decrements": plan.decrements.len(),
        "policy": policy,
        "keyframes": verdicts,
    })))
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
    Path(raw): Path<String>,
) -> ApiResult<Json<Value>> {
    let map: MapId = parse_id(&raw, "map")?;
    let c = state.app.store.map_counts(map).await?;
    let l = state.app.store.lifelong_stats(map).await?;
    let settings = state.app.store.map_settings(map).await?;
    let engine = state.app.engine.map(map);
    let (postings, index_bytes) = match engine.read().map_err(ServiceError::from)?.places() {
        Some(p) => (posting_lengths(p.index.posting_list_lengths()), p.index.memory_bytes()),
        None => (posting_lengths(std::iter::empty()), 0),
    };
    let attempts: u64 = l.attempts_by_status.iter().map(|(_, n)| n).sum();
    let localized =
        l.attempts_by_status.iter().find(|(s, _)| s == "localized").map_or(0, |(_, n)| *n);
    let c_q = cost_per_keyframe(&l.cost_samples).ok();
    let break_even = c_q.and_then(|c| break_even(settings.query_budget_seconds, c).ok());
    let growth: Vec<GrowthSample> = l
        .growth
        .iter()
        .map(|&(distance_m, keyframes)| GrowthSample { distance_m, keyframes })
        .collect();
    let growth = keyframes_vs_distance(&growth, 200).ok();
    let regions: Vec<Value> = l
        .regions
        .iter()
        .map(|r| {
            let (low, high) = wilson_interval(r.localized, r.attempts);
            let size = settings.region_size_m;
            json!({
                "cell": [r.cell_x, r.cell_y],
                "origin": [r.cell_x as f64 * size, r.cell_y as f64 * size],
                "size_m": size,
                "attempts": r.attempts,
                "localized": r.localized,
                "success_rate": r.localized as f64 / r.attempts.max(1) as f64,
                "success_rate_95": [low, high],
            })
        })
        .collect();
    Ok(Json(json!({
        "map": raw,
        "sessions": c.sessions,
        "keyframes": c.keyframes,
        "map_points": c.map_points,
        "observations": c.observations,
        "places": l.places,
        "experiences": l.experiences,
        "experiences_per_place": experiences_per_place(l.experiences_per_place.iter().copied()),
        "place_visits": l.place_visits,
        "posting_entries": c.postings,
        "posting_lengths": postings,
        "bytes": {
            "keyframes": c.bytes_keyframes,
            "database_file": l.database_bytes,
            "index_memory": index_bytes,
        },
        "distance_m": l.distance_m,
        "keyframes_per_metre": if l.distance_m > 0.0 { c.keyframes as f64 / l.distance_m } else { 0.0 },
        "growth": growth,
        "query_cost_per_keyframe_s": c_q,
        "break_even": break_even,
        "relocalization": {
            "attempts": attempts,
            "localized": localized,
            "success_rate": if attempts > 0 { localized as f64 / attempts as f64 } else { 0.0 },
            "by_status": l.attempts_by_status.iter().map(|(s, n)| (s.clone(), json!(n))).collect::<serde_json::Map<_, _>>(),
            "regions": regions,
        },
    })))
}
