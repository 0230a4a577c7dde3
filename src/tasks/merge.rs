//! The merge job (`POST /v1/maps/{map}/merge`): load the sessions, find inter- and intra-session
//! loop closures with the relocalization pipeline, agree on each session's alignment by
//! consensus, optimise one pose graph (`crate::merge`), then write keyframe poses, landmark
//! positions and session frames back in one transaction.
//!
//! **What moves.** A keyframe's stored pose is `T_session←camera`; with its session's new frame
//! `T_map←session` (the merge's, from its first keyframe) the stored pose becomes
//! `T_map←session⁻¹ · T_map←camera(new)`. A landmark moves with its reference keyframe — the
//! lowest keyframe id that observes it, i.e. the first to see it —
//! `p_session(new) = T_map←session⁻¹ · KeyframeUpdate::point_transform() · p_session(old)`.
//! Depth points live in their keyframe's frame and move with it by construction.
//!
//! **Re-indexing.** Bag-of-words vectors and the inverted index do not depend on poses, so they
//! stay; what the merge invalidates is every decoded keyframe of the involved sessions in the
//! in-memory keyframe cache (their map-frame points moved).
//!
//! Sessions are loaded whole into memory for the closure search (≈ 60 KB per 1000-feature
//! keyframe: two 2000-keyframe sessions take ≈ 250 MB while the job runs).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::{JobError, JobResult, TaskContext};
use crate::geometry::Pose;
use crate::lifelong::PlaceGrid;
use crate::merge::{
    InMemoryClosureFinder, MergeConfig, MergeInput, MergeOutcome, SessionRole, SessionStatus,
    merge_sessions,
};
use crate::model::{KeyframeId, PointId, SessionId, StoredKeyframe};
use crate::reloc::RelocConfig;
use crate::store::{MergeJobEnd, MergeWrite};

/// The job kind of a merge.
pub const MERGE_JOB: &str = "merge";

/// What the operator asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeRequest {
    pub sessions: Vec<SessionId>,
    /// Optional ground truth `T_map←camera` per `(session, client_id)` (simulator runs): the
    /// report then carries ATE before and after.
    pub ground_truth: HashMap<(SessionId, String), Pose>,
    /// Report what the merge would do without writing anything.
    pub dry_run: bool,
}

impl MergeRequest {
    /// The request as the queued job keeps it, so a restart can run it again. Ground truth
    /// (simulator runs) is not kept: a merge run again reports no ATE.
    pub fn to_json(&self) -> serde_json::Value {
        let sessions: Vec<String> = self.sessions.iter().map(|s| s.to_string()).collect();
        serde_json::json!({ "sessions": sessions, "dry_run": self.dry_run })
    }

    /// The request kept by [`MergeRequest::to_json`]; `None` when it is not one.
    pub fn from_json(v: &serde_json::Value) -> Option<MergeRequest> {
        let sessions = (v.get("sessions")?.as_array()?.iter())
            .map(|s| s.as_str()?.parse().ok())
            .collect::<Option<Vec<SessionId>>>()?;
        let dry_run = v.get("dry_run")?.as_bool()?;
        Some(MergeRequest { sessions, ground_truth: HashMap::new(), dry_run })
    }
}

/// Queue a merge (its request is kept in the job's report, so a restart can run it again).
pub async fn spawn_merge(
    tasks: &super::TaskQueue,
    map: crate::model::MapId,
    req: MergeRequest,
) -> crate::store::StoreResult<crate::model::JobId> {
    tasks.spawn_with_request(map, MERGE_JOB, req.to_json(), move |ctx| merge(ctx, req)).await
}

/// Search, solve and write back. The write-back ends the job `done` in its own transaction, so a
/// merge interrupted before it commits runs again from the start and one interrupted after it
/// is done: it is applied once.
pub async fn merge(ctx: TaskContext, req: MergeRequest) -> JobResult<serde_json::Value> {
    let map = ctx.map;
    let dry_run = req.dry_run;
    let map_index = ctx.indexes.map(map);
    let Some((_, vocabulary)) = map_index.vocabulary() else {
        return Err(JobError::map_not_ready(
            "the map has no vocabulary yet: train or import one first",
        ));
    };
    let loaded = load_sessions(&ctx, &req.sessions).await?;
    let grid = ctx.store.map_settings(map).await?.places;
    ctx.progress(0.05).await;

    let progress = Arc::new(Mutex::new(0.05));
    let progress_in = progress.clone();
    let work = crate::background::spawn(move || -> JobResult<_> {
        let reloc = RelocConfig::default();
        let camera = loaded
            .iter()
            .flat_map(|(_, _, k)| k.first())
            .map(|k| k.camera)
            .next()
            .ok_or_else(|| JobError::map_not_ready("the sessions have no keyframes"))?;
        let mut finder = InMemoryClosureFinder::new((*vocabulary).clone(), reloc, camera)?;
        let mut input = MergeInput::default();
        let mut to_store: HashMap<KeyframeId, KeyframeId> = HashMap::new();
        let mut by_store: HashMap<KeyframeId, (usize, usize)> = HashMap::new();
        let mut truth = HashMap::new();
        for (si, (session, frame, keyframes)) in loaded.iter().enumerate() {
            let role = match frame {
                Some(t) => SessionRole::InMap { t_map_session: *t },
                None => SessionRole::ToMerge,
            };
            let (merge_session, ids) = finder.add_stored_session(*session, keyframes, role)?;
            for (ki, (internal, stored)) in ids.iter().enumerate() {
                to_store.insert(*internal, *stored);
                by_store.insert(*stored, (si, ki));
                if let Some(t) = req.ground_truth.get(&(*session, keyframes[ki].client_id.clone()))
                {
                    truth.insert(*internal, *t);
                }
            }
            input.sessions.push(merge_session);
        }
        if !truth.is_empty() {
            input.ground_truth = Some(truth);
        }
        let config = MergeConfig::default();
        let mut report_progress = |f: f64| {
            if let Ok(mut p) = progress_in.lock() {
                *p = 0.05 + 0.85 * f.clamp(0.0, 1.0);
            }
        };
        let outcome = merge_sessions(&input, &finder, &config, &mut report_progress)?;

        let write = write_back(&outcome, &loaded, &to_store, &by_store, grid);
        let mut report = serde_json::to_value(&outcome.report)?;
        name_stored_keyframes(&mut report, &to_store);
        if let Some(r) = report.as_object_mut() {
            r.insert("trajectories".into(), floor_tracks(&outcome.keyframes));
        }
        Ok((write, report))
    });
    // Follow the blocking search's progress while it runs.
    let mut work = work;
    let (write, report) = loop {
        tokio::select! {
            done = &mut work => break done??,
            _ = tokio::time::sleep(std::time::Duration::from_millis(500)) => {
                let p = progress.lock().map(|p| *p).unwrap_or(0.0);
                ctx.progress(p).await;
            }
        }
    };
    let mut report = report;
    let trajectories = report.as_object_mut().and_then(|r| r.remove("trajectories"));
    // A dry run's counts are what the merge would move.
    let mut report = serde_json::json!({
        "dry_run": dry_run,
        "merged_sessions": write.merged.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
        "trajectories": trajectories,
        "keyframes_moved": write.keyframes.len(),
        "points_moved": write.points.len(),
        "merge": report,
    });
    if dry_run {
        if let Some(r) = report.as_object_mut() {
            r.insert("write_back_seconds".into(), 0.0.into());
        }
    } else {
        let writing = std::time::Instant::now();
        let mut write = write;
        let end = MergeJobEnd { job: ctx.job, report };
        write.job = Some(end.clone());
        ctx.store.apply_merge(map, &write).await?;
        // What record_end writes again is what the write-back stored, or close to it.
        report = end.report_after(writing);
        tracing::info!(
            keyframes = write.keyframes.len(),
            points = write.points.len(),
            "merge written back"
        );
        for (session, _) in &write.frames {
            map_index.invalidate_session(*session);
        }
    }
    Ok(report)
}

/// A session taking part in the merge: its frame (`None` until merged) and its keyframes.
type LoadedSession = (SessionId, Option<Pose>, Vec<StoredKeyframe>);

/// Every session in the map frame (the target) plus the requested ones, with their keyframes
/// in temporal order.
async fn load_sessions(
    ctx: &TaskContext,
    requested: &[SessionId],
) -> Result<Vec<LoadedSession>, crate::store::StoreError> {
    let map = ctx.map;
    let mut loaded = Vec::new();
    for s in ctx.store.list_sessions(map).await? {
        if s.map_from_session.is_none() && !requested.contains(&s.id) {
            continue;
        }
        let trajectory = ctx.store.trajectory(map, s.id).await?;
        let ids: Vec<KeyframeId> = trajectory.into_iter().map(|t| t.keyframe).collect();
        let keyframes = ctx.store.get_keyframes(map, &ids).await?;
        loaded.push((s.id, s.map_from_session, keyframes));
    }
    Ok(loaded)
}

/// What the merge writes back: session frames, keyframe poses, landmark positions (moved with
/// the lowest-id keyframe observing them) and the places of newly merged keyframes.
fn write_back(
    outcome: &MergeOutcome,
    loaded: &[LoadedSession],
    to_store: &HashMap<KeyframeId, KeyframeId>,
    by_store: &HashMap<KeyframeId, (usize, usize)>,
    grid: PlaceGrid,
) -> MergeWrite {
    let frames: HashMap<SessionId, Pose> =
        outcome.sessions.iter().map(|s| (s.session, s.t_map_session)).collect();
    let mut write = MergeWrite::default();
    let mut point_moves: HashMap<PointId, (KeyframeId, Pose)> = HashMap::new();
    for u in &outcome.keyframes {
        let (Some(stored), Some(frame)) = (to_store.get(&u.id), frames.get(&u.session)) else {
            continue;
        };
        write.keyframes.push((*stored, frame.inverse() * u.t_map_camera));
        let Some(&(si, ki)) = by_store.get(stored) else { continue };
        let to_session = frame.inverse() * u.point_transform();
        for p in &loaded[si].2[ki].points {
            point_moves
                .entry(p.id)
                .and_modify(|e| {
                    if *stored < e.0 {
                        *e = (*stored, to_session);
                    }
                })
                .or_insert((*stored, to_session));
        }
    }
    let positions: HashMap<PointId, [f64; 3]> = loaded
        .iter()
        .flat_map(|(_, _, k)| k.iter().flat_map(|k| k.points.iter()))
        .map(|p| (p.id, p.position))
        .collect();
    for (id, (_, t)) in &point_moves {
        if let Some(p) = positions.get(id) {
            let q = t * nalgebra::Point3::from(*p);
            write.points.push((*id, [q.x, q.y, q.z]));
        }
    }
    write.points.sort_unstable_by_key(|(id, _)| *id);
    write.frames = outcome.sessions.iter().map(|s| (s.session, s.t_map_session)).collect();
    write.merged = outcome
        .report
        .sessions
        .iter()
        .filter(|s| matches!(s.status, SessionStatus::Merged))
        .map(|s| SessionId(s.session))
        .collect();
    // Newly merged keyframes get their place (and one experience per place and session).
    for u in &outcome.keyframes {
        let Some(stored) = to_store.get(&u.id) else { continue };
        let Some(&(si, ki)) = by_store.get(stored) else { continue };
        if !write.merged.contains(&u.session) || loaded[si].2[ki].experience.is_some() {
            continue;
        }
        if let Ok(key) = grid.place_of(&u.t_map_camera) {
            write.places.push((*stored, u.session, key));
        }
    }
    write
}

/// Floor positions `[x, y]` of each session in the graph before (given frames and consensus
/// alignments) and after the solve, at most `TRACK_POINTS` per session, for the report page.
fn floor_tracks(keyframes: &[crate::merge::KeyframeUpdate]) -> serde_json::Value {
    const TRACK_POINTS: usize = 1000;
    let mut by: std::collections::BTreeMap<SessionId, Vec<&crate::merge::KeyframeUpdate>> =
        std::collections::BTreeMap::new();
    for k in keyframes {
        by.entry(k.session).or_default().push(k);
    }
    let xy = |p: &Pose| {
        let t = p.translation.vector;
        [(t.x * 1000.0).round() / 1000.0, (t.y * 1000.0).round() / 1000.0]
    };
    by.into_iter()
        .map(|(session, ks)| {
            let stride = ks.len().div_ceil(TRACK_POINTS).max(1);
            let kept: Vec<_> = ks.iter().step_by(stride).collect();
            serde_json::json!({
                "session": session.to_string(),
                "before": kept.iter().map(|k| xy(&k.t_map_camera_before)).collect::<Vec<_>>(),
                "after": kept.iter().map(|k| xy(&k.t_map_camera)).collect::<Vec<_>>(),
            })
        })
        .collect()
}

/// The report names keyframes by the merge's internal ids; clients know the stored ids (as
/// strings, like every id on the wire): down-weighted loops' ends and seam closures.
fn name_stored_keyframes(
    report: &mut serde_json::Value,
    to_store: &HashMap<KeyframeId, KeyframeId>,
) {
    let rename = |v: &mut serde_json::Value| {
        if let Some(stored) = v.as_i64().and_then(|id| to_store.get(&KeyframeId(id))) {
            *v = serde_json::Value::String(stored.to_string());
        }
    };
    if let Some(loops) =
        report.pointer_mut("/graph/loops_down_weighted").and_then(|l| l.as_array_mut())
    {
        for l in loops {
            for end in ["from", "to"] {
                if let Some(v) = l.get_mut(end) {
                    rename(v);
                }
            }
        }
    }
    if let Some(sessions) = report.get_mut("sessions").and_then(|s| s.as_array_mut()) {
        for s in sessions {
            if let Some(seam) = s.get_mut("seam").filter(|v| v.is_object()) {
                for end in ["query", "matched"] {
                    if let Some(v) = seam.get_mut(end) {
                        rename(v);
                    }
                }
            }
        }
    }
}
