//! `POST /v1/maps/{map}/merge`: validate, queue the merge job (`crate::tasks::merge`), answer
//! 202 with the job id. Progress and the report are at `GET /v1/jobs/{job}`.

use std::collections::HashMap;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::Deserialize;

use super::AppState;
use super::dto::{JobAccepted, PoseDto};
use super::error::{ApiError, ApiResult};
use super::extract::{WireBody, parse_id};
use crate::model::{MapId, SessionId};
use crate::tasks::job_ref;
use crate::tasks::merge::MergeRequest;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeBody {
    pub sessions: Vec<String>,
    /// Optional ground truth (simulator runs): the report then carries ATE before / after.
    #[serde(default)]
    pub ground_truth: Vec<GroundTruthPose>,
    /// Plan only: the job runs the closure search and the solve and reports, writes nothing.
    #[serde(default)]
    pub dry_run: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundTruthPose {
    pub session: String,
    pub client_id: String,
    /// `T_map←camera`.
    pub pose: PoseDto,
}

/// Most sessions one merge may take.
const MAX_SESSIONS: usize = 64;

pub async fn merge(
    State(state): State<AppState>,
    Path(map): Path<String>,
    WireBody(body): WireBody<MergeBody>,
) -> ApiResult<(StatusCode, Json<JobAccepted>)> {
    let map: MapId = parse_id(&map, "map")?;
    state.store.get_map(map).await?;
    if body.sessions.is_empty() || body.sessions.len() > MAX_SESSIONS {
        return Err(ApiError::invalid(
            "invalid_sessions",
            format!("`sessions` must list 1–{MAX_SESSIONS} sessions"),
        ));
    }
    let mut sessions = Vec::with_capacity(body.sessions.len());
    for raw in &body.sessions {
        let id: SessionId = parse_id(raw, "session")?;
        state.store.get_session(map, id).await?;
        if sessions.contains(&id) {
            return Err(ApiError::invalid(
                "invalid_sessions",
                format!("session {id} is listed twice"),
            ));
        }
        sessions.push(id);
    }
    if state.engine.map(map).vocabulary().is_none() {
        return Err(super::handlers::vocabulary_missing());
    }
    let mut ground_truth = HashMap::with_capacity(body.ground_truth.len());
    for g in &body.ground_truth {
        let session: SessionId = parse_id(&g.session, "session")?;
        let pose = super::validate::pose(&g.pose, "ground_truth.pose")?;
        ground_truth.insert((session, g.client_id.clone()), pose);
    }
    let req = MergeRequest { sessions, ground_truth, dry_run: body.dry_run };
    let job =
        state.tasks.spawn(map, "merge", move |ctx| crate::tasks::merge::merge(ctx, req)).await?;
    Ok((StatusCode::ACCEPTED, Json(JobAccepted { job: job_ref(map, job) })))
}
