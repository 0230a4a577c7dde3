//! `POST /v1/maps/{map}/merge`: parse, queue the merge job (`service::merge`), answer 202 with
//! the job id. Progress and the report are at `GET /v1/jobs/{job}`.

use std::collections::HashMap;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::Deserialize;

use super::AppState;
use super::dto::{JobAccepted, PoseDto};
use super::error::ApiResult;
use super::extract::{WireBody, parse_id};
use crate::model::{MapId, SessionId};
use crate::service;
use crate::tasks::job_ref;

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

pub async fn merge(
    State(state): State<AppState>,
    Path(map): Path<String>,
    WireBody(body): WireBody<MergeBody>,
) -> ApiResult<(StatusCode, Json<JobAccepted>)> {
    let map: MapId = parse_id(&map, "map")?;
    let sessions =
        body.sessions.iter().map(|s| parse_id(s, "session")).collect::<ApiResult<Vec<_>>>()?;
    let mut ground_truth = HashMap::with_capacity(body.ground_truth.len());
    for g in &body.ground_truth {
        let session: SessionId = parse_id(&g.session, "session")?;
        let pose = super::validate::pose(&g.pose, "ground_truth.pose")?;
        ground_truth.insert((session, g.client_id.clone()), pose);
    }
    let job = service::merge::submit(&state.app, map, sessions, ground_truth, body.dry_run).await?;
    Ok((StatusCode::ACCEPTED, Json(JobAccepted { job: job_ref(map, job) })))
}
