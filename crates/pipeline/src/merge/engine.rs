//! The merge itself: consensus alignment per session, one pose graph, the solve, the report.

use std::collections::HashMap;
use std::time::Instant;

use nalgebra::Point3;

use super::ate::ate_rmse;
use super::closure::{Closure, ClosureFinder, ClosureKind, ClosureSet, search_closures};
use super::config::{ConsensusConfig, MergeConfig};
use super::consensus::{Candidate, Cluster, cluster};
use super::error::MergeError;
use super::input::{MergeInput, SessionRole, SessionTrack};
use super::report::{AteReport, ClosureCounts, MergeReport, MergeTimings, PoseRecord};
use super::report::{SessionReport, SessionStatus};
use super::solve::{GraphProblem, solve_graph};
use crate::geometry::Pose;
use crate::model::SessionId;
use crate::retrieval::KeyframeId;

/// A keyframe after the merge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframeUpdate {
    pub id: KeyframeId,
    pub session: SessionId,
    /// As uploaded.
    pub t_session_camera: Pose,
    /// Before the solve: `T_map←session` (given, or the consensus alignment) `· T_session←camera`.
    pub t_map_camera_before: Pose,
    /// After the solve.
    pub t_map_camera: Pose,
}

impl KeyframeUpdate {
    /// `T_map←camera(new) · (T_session←camera)⁻¹`: maps a point stored in the *session* frame to
    /// its new map-frame position. Rule: a map point moves with its reference keyframe (the one
    /// that first observed it), `p_map = point_transform() · p_session`; a store that keeps points
    /// in the session frame writes back `T_map←session(new)⁻¹ · p_map`.
    pub fn point_transform(&self) -> Pose {
        self.t_map_camera * self.t_session_camera.inverse()
    }
}

/// A session's new placement: `T_map←session = T_map←camera(first keyframe, new) ·
/// T_session←camera(first keyframe)⁻¹` — exact at the first keyframe; elsewhere the keyframes'
/// own [`KeyframeUpdate`]s carry the graph's bending.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionUpdate {
    pub session: SessionId,
    pub t_map_session: Pose,
}

#[derive(Debug, Clone)]
pub struct MergeOutcome {
    /// Every keyframe of every session in the graph (map-frame and merged); unconnected
    /// sessions are absent (not moved).
    pub keyframes: Vec<KeyframeUpdate>,
    pub sessions: Vec<SessionUpdate>,
    pub report: MergeReport,
}

/// Search for closures with `finder`, then [`merge_with_closures`]. `progress` goes 0 → 1
/// (search 0–0.85, consensus 0.9, solve 1).
pub fn merge_sessions(
    input: &MergeInput,
    finder: &dyn ClosureFinder,
    config: &MergeConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<MergeOutcome, MergeError> {
    input.validate()?;
    config.validate()?;
    let closures = search_closures(input, finder, config, &mut |f| progress(0.85 * f))?;
    merge_with_closures(input, &closures, config, &mut |f| progress(0.85 + 0.15 * f))
}

/// Where each keyframe lives: `(session index, keyframe index)`.
type Locator = HashMap<KeyframeId, (usize, usize)>;

struct Groups {
    inter: Vec<Vec<usize>>,
    intra: Vec<Vec<usize>>,
    unusable: usize,
}

/// Sorts closures by (kind, query session); drops those that cannot be interpreted.
fn group(input: &MergeInput, locate: &Locator, closures: &[Closure]) -> Groups {
    let n = input.sessions.len();
    let mut g = Groups { inter: vec![Vec::new(); n], intra: vec![Vec::new(); n], unusable: 0 };
    for (k, c) in closures.iter().enumerate() {
        let (Some(&(qs, _)), Some(&(ms, _))) = (locate.get(&c.query), locate.get(&c.matched))
        else {
            g.unusable += 1;
            continue;
        };
        let query_merges = input.sessions[qs].role == SessionRole::ToMerge;
        let matched_in_map = matches!(input.sessions[ms].role, SessionRole::InMap { .. });
        match c.kind {
            ClosureKind::InterSession if query_merges && matched_in_map => g.inter[qs].push(k),
            ClosureKind::IntraSession if qs == ms && c.query != c.matched => g.intra[qs].push(k),
            _ => g.unusable += 1,
        }
    }
    g
}

fn candidates(
    input: &MergeInput,
    tracks: &[SessionTrack],
    locate: &Locator,
    closures: &[Closure],
    members: &[usize],
) -> Vec<Candidate> {
    members
        .iter()
        .filter_map(|&k| {
            let c = &closures[k];
            let &(s, i) = locate.get(&c.query)?;
            let t_session_camera = input.sessions[s].keyframes[i].t_session_camera;
            Some(Candidate {
                closure: k,
                s: tracks[s].cumulative[i],
                correction: c.t_target_camera * t_session_camera.inverse(),
                at: Point3::from(t_session_camera.translation.vector),
            })
        })
        .collect()
}

/// Consensus, graph and solve over closures found elsewhere (or edited, e.g. by tests that
/// inject false closures).
pub fn merge_with_closures(
    input: &MergeInput,
    closures: &ClosureSet,
    config: &MergeConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<MergeOutcome, MergeError> {
    let start = Instant::now();
    input.validate()?;
    config.validate()?;
    let tracks: Vec<SessionTrack> = input.sessions.iter().map(SessionTrack::new).collect();
    let mut locate: Locator = HashMap::new();
    for (s, session) in input.sessions.iter().enumerate() {
        for (i, k) in session.keyframes.iter().enumerate() {
            locate.insert(k.id, (s, i));
        }
    }
    let list = &closures.closures;
    let groups = group(input, &locate, list);

    // 1. Inter-session consensus: which sessions connect, and where.
    let mut frame: Vec<Option<Pose>> = Vec::with_capacity(input.sessions.len());
    let mut reports: Vec<SessionReport> = Vec::with_capacity(input.sessions.len());
    let mut used: Vec<usize> = Vec::new();
    let mut rejected = 0usize;
    for (s, session) in input.sessions.iter().enumerate() {
        let mut report = SessionReport {
            session: session.id.0,
            status: SessionStatus::InMap,
            keyframes: session.keyframes.len(),
            closures_verified: groups.inter[s].len(),
            closures_used: 0,
            consensus_support: 0,
            alignment: None,
            t_map_session_after: None,
            seam: None,
        };
        match session.role {
            SessionRole::InMap { t_map_session } => frame.push(Some(t_map_session)),
            SessionRole::ToMerge => {
                let cands = candidates(input, &tracks, &locate, list, &groups.inter[s]);
                let aligned = align_session(&cands, config);
                rejected += aligned.rejected;
                report.closures_used += aligned.used.len();
                used.extend(&aligned.used);
                report.consensus_support = aligned.support;
                report.alignment = aligned.alignment.as_ref().map(PoseRecord::from);
                report.status = aligned.status;
                frame.push(aligned.alignment);
            }
        }
        reports.push(report);
    }
    let used_inter = used.len();

    // 2. Intra-session loops of every session in the graph.
    let mut drift_gated = 0usize;
    for (s, members) in groups.intra.iter().enumerate() {
        if frame[s].is_none() {
            continue; // unconnected: its loops are moot, not inconsistent
        }
        let all = candidates(input, &tracks, &locate, list, members);
        let cands: Vec<Candidate> = all
            .iter()
            .copied()
            .filter(|c| within_drift(c, &list[c.closure], &tracks[s], &locate, &config.consensus))
            .collect();
        drift_gated += all.len() - cands.len();
        rejected += all.len() - cands.len();
        let (clusters, out) = cluster(&cands, &config.consensus);
        rejected += out.len();
        for c in &clusters {
            reports[s].closures_used += c.members.len();
            used.extend(c.members.iter().copied());
        }
    }
    let consensus_s = start.elapsed().as_secs_f64();
    progress(0.4);

    // 3. The graph.
    let t_solve = Instant::now();
    let problem = GraphProblem { input, tracks: &tracks, locate: &locate, frames: &frame };
    let solved =
        if !used.is_empty() { Some(solve_graph(&problem, list, &used, config)?) } else { None };
    let graph_solve_s = t_solve.elapsed().as_secs_f64();
    progress(1.0);

    let mut keyframes = Vec::new();
    let mut sessions = Vec::new();
    let mut ate = AteSamples::default();
    for (s, session) in input.sessions.iter().enumerate() {
        let Some(t_map_session) = frame[s] else {
            continue;
        };
        for k in &session.keyframes {
            let before = t_map_session * k.t_session_camera;
            let after = solved.as_ref().and_then(|g| g.poses.get(&k.id).copied()).unwrap_or(before);
            keyframes.push(KeyframeUpdate {
                id: k.id,
                session: session.id,
                t_session_camera: k.t_session_camera,
                t_map_camera_before: before,
                t_map_camera: after,
            });
            if let Some(truth) = input.ground_truth.as_ref().and_then(|g| g.get(&k.id)) {
                ate.push(&before, &after, truth);
            }
        }
        if let Some(first) = session.keyframes.first() {
            let after = keyframes.iter().rev().find(|u| u.id == first.id).map(|u| u.t_map_camera);
            if let Some(after) = after {
                let t = after * first.t_session_camera.inverse();
                reports[s].t_map_session_after = Some(PoseRecord::from(&t));
                sessions.push(SessionUpdate { session: session.id, t_map_session: t });
            }
        }
        reports[s].seam = solved.as_ref().and_then(|g| g.seams.get(&s).copied());
    }
    let used_intra = used.len() - used_inter;
    let report = MergeReport {
        closures: ClosureCounts {
            tried: closures.tried,
            verified: list.len(),
            unusable: groups.unusable,
            used: used.len(),
            used_inter_session: used_inter,
            used_intra_session: used_intra,
            rejected_by_consistency: rejected,
            rejected_by_drift_gate: drift_gated,
        },
        sessions: reports,
        graph: solved.map(|g| g.report),
        ate: ate.report(),
        timings: MergeTimings {
            closure_search_s: closures.seconds,
            consensus_s,
            graph_solve_s,
            total_s: closures.seconds + start.elapsed().as_secs_f64(),
        },
    };
    Ok(MergeOutcome { keyframes, sessions, report })
}

/// The consensus verdict on one session to merge.
struct SessionAlignment {
    status: SessionStatus,
    alignment: Option<Pose>,
    support: usize,
    /// Closure indices for the graph (every cluster's members).
    used: Vec<usize>,
    rejected: usize,
}

/// Consensus over a session's inter-session closures: the largest cluster gives
/// `T_map←session`; further clusters (e.g. after the map session's own seam, where its drift
/// jumps) add their closures to the graph; no cluster leaves the session unconnected.
fn align_session(cands: &[Candidate], config: &MergeConfig) -> SessionAlignment {
    let (clusters, out) = cluster(cands, &config.consensus);
    let Some(best) = clusters.first() else {
        let largest = consensus_size(cands, config);
        let reason = format!(
            "no consensus: {} verified closures, largest agreeing set {} < {} required",
            cands.len(),
            largest,
            config.consensus.min_support
        );
        return SessionAlignment {
            status: SessionStatus::Unconnected { reason },
            alignment: None,
            support: largest,
            used: Vec::new(),
            rejected: out.len(),
        };
    };
    SessionAlignment {
        status: SessionStatus::Merged,
        alignment: Some(best.alignment),
        support: best.support,
        used: clusters.iter().flat_map(|c: &Cluster| c.members.iter().copied()).collect(),
        rejected: out.len(),
    }
}

/// Keyframe positions before / after the solve and their ground truth.
#[derive(Default)]
struct AteSamples {
    before: Vec<Point3<f64>>,
    after: Vec<Point3<f64>>,
    truth: Vec<Point3<f64>>,
}

impl AteSamples {
    fn push(&mut self, before: &Pose, after: &Pose, truth: &Pose) {
        self.before.push(Point3::from(before.translation.vector));
        self.after.push(Point3::from(after.translation.vector));
        self.truth.push(Point3::from(truth.translation.vector));
    }

    fn report(&self) -> Option<AteReport> {
        Some(AteReport {
            keyframes: self.truth.len(),
            unmerged_m: ate_rmse(&self.before, &self.truth)?,
            merged_m: ate_rmse(&self.after, &self.truth)?,
        })
    }
}

/// The drift gate of intra-session closures (see [`ConsensusConfig::intra_translation_per_m`]).
fn within_drift(
    candidate: &Candidate,
    closure: &Closure,
    track: &SessionTrack,
    locate: &Locator,
    c: &ConsensusConfig,
) -> bool {
    let Some(&(_, m)) = locate.get(&closure.matched) else {
        return false;
    };
    let length = (candidate.s - track.cumulative[m]).abs();
    let moved = (candidate.correction * candidate.at - candidate.at).norm();
    let turned = candidate.correction.rotation.angle();
    moved <= c.max_translation_m + c.intra_translation_per_m * length
        && turned <= (c.max_rotation_deg + c.intra_rotation_deg_per_m * length).to_radians()
}

/// The largest strict consensus among `cands` (for the "unconnected" reason).
fn consensus_size(cands: &[Candidate], config: &MergeConfig) -> usize {
    let mut strict = config.consensus;
    strict.min_support = 1;
    strict.max_bridge_m = 0.0;
    cluster(cands, &strict).0.first().map_or(0, |c| c.support)
}
