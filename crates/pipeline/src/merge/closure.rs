//! Loop-closure candidates: the [`ClosureFinder`] abstraction over the relocalization pipeline
//! and the search that queries it for every (n-th) keyframe.

use std::time::Instant;

use super::config::MergeConfig;
use super::error::{FinderError, MergeError};
use super::input::{MergeInput, SessionRole, SessionTrack};
use crate::geometry::Pose;
use crate::model::SessionId;
use crate::retrieval::KeyframeId;

/// Which keyframes may answer a closure query, and hence the frame of the answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClosureTarget<'a> {
    /// Inter-session: any keyframe of a session in the map frame. Answer: `T_map←camera`.
    MapFrame,
    /// Intra-session (a session revisiting its own places): only the listed keyframes of the
    /// query's own session (sorted ascending). The merge lists the keyframes at least
    /// `MergeConfig::min_loop_separation` metres *earlier* along the path, so the query itself,
    /// its temporal neighbours and later laps never answer. Answer: `T_session←camera` in the
    /// session's own reported frame.
    OwnSession { allowed: &'a [KeyframeId] },
}

/// One closure query: relocalize keyframe `keyframe` of `session` against `target`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosureQuery<'a> {
    pub session: SessionId,
    pub keyframe: KeyframeId,
    pub target: ClosureTarget<'a>,
}

/// A verified answer (relocalization status `localized`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoundClosure {
    /// The keyframe of the winning hypothesis.
    pub matched: KeyframeId,
    /// `T_target←camera` of the query keyframe's camera (see [`ClosureTarget`] for the frame).
    pub t_target_camera: Pose,
    pub inliers: usize,
    pub false_accept_probability: f64,
}

/// Finds loop closures. [`super::InMemoryClosureFinder`] implements it with the relocalization
/// pipeline over the involved sessions' keyframes (the merge job loads them from the store). `Ok(None)`: no verified answer (not localized, ambiguous).
/// `Sync` so the search can run queries on several threads.
pub trait ClosureFinder: Sync {
    fn find(&self, query: &ClosureQuery<'_>) -> Result<Option<FoundClosure>, FinderError>;
}

/// Inter-session (query session → map frame) or intra-session (a session's own earlier lap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClosureKind {
    InterSession,
    IntraSession,
}

/// A closure candidate as consensus and the graph see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closure {
    pub kind: ClosureKind,
    pub query_session: SessionId,
    pub query: KeyframeId,
    pub matched: KeyframeId,
    /// `T_map←camera` (inter) or `T_session←camera` (intra) of the query keyframe.
    pub t_target_camera: Pose,
    pub inliers: usize,
    pub false_accept_probability: f64,
}

/// Everything the search produced: the candidates and the query counts for the report.
#[derive(Debug, Clone, Default)]
pub struct ClosureSet {
    pub closures: Vec<Closure>,
    /// Queries run.
    pub tried: usize,
    /// Queries that returned a verified (localized) answer.
    pub verified: usize,
    pub seconds: f64,
}

/// One query to run. Intra-session jobs carry only the *length* of the allowed prefix of their
/// session; the id list is built when the job runs, so memory stays O(threads × keyframes)
/// instead of O(keyframes²).
struct Job {
    kind: ClosureKind,
    session: usize,
    keyframe: KeyframeId,
    allowed_prefix: usize,
}

fn jobs(input: &MergeInput, config: &MergeConfig) -> Vec<Job> {
    let stride = config.query_stride.max(1);
    let mut out = Vec::new();
    for (si, s) in input.sessions.iter().enumerate() {
        let to_merge = s.role == SessionRole::ToMerge;
        let intra = config.intra_session.applies(to_merge);
        let track = SessionTrack::new(s);
        for (i, k) in s.keyframes.iter().enumerate().step_by(stride) {
            if to_merge {
                let kind = ClosureKind::InterSession;
                out.push(Job { kind, session: si, keyframe: k.id, allowed_prefix: 0 });
            }
            let limit = track.cumulative[i] - config.min_loop_separation;
            let allowed_prefix = track.cumulative.iter().take_while(|d| **d <= limit).count();
            if intra && allowed_prefix > 0 {
                let kind = ClosureKind::IntraSession;
                out.push(Job { kind, session: si, keyframe: k.id, allowed_prefix });
            }
        }
    }
    out
}

fn run_job(
    input: &MergeInput,
    finder: &dyn ClosureFinder,
    job: &Job,
) -> Result<Option<Closure>, FinderError> {
    let session = &input.sessions[job.session];
    let mut allowed: Vec<KeyframeId> =
        session.keyframes[..job.allowed_prefix].iter().map(|k| k.id).collect();
    allowed.sort_unstable();
    let target = match job.kind {
        ClosureKind::InterSession => ClosureTarget::MapFrame,
        ClosureKind::IntraSession => ClosureTarget::OwnSession { allowed: &allowed },
    };
    let query = ClosureQuery { session: session.id, keyframe: job.keyframe, target };
    Ok(finder.find(&query)?.map(|f| Closure {
        kind: job.kind,
        query_session: session.id,
        query: job.keyframe,
        matched: f.matched,
        t_target_camera: f.t_target_camera,
        inliers: f.inliers,
        false_accept_probability: f.false_accept_probability,
    }))
}

/// Queries every `query_stride`-th keyframe of each session to merge against the map frame and
/// (per [`super::IntraSessionLoops`]) against its own earlier path, on `config.threads` threads.
/// `progress` receives the fraction of queries done (0..1), from the calling thread only.
pub fn search_closures(
    input: &MergeInput,
    finder: &dyn ClosureFinder,
    config: &MergeConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<ClosureSet, MergeError> {
    let start = Instant::now();
    let jobs = jobs(input, config);
    let threads = config.threads.max(1).min(jobs.len().max(1));
    let mut results: Vec<Option<Closure>> = Vec::with_capacity(jobs.len());
    // Batches keep progress reports flowing while the workers run.
    let batch = (threads * 16).max(1);
    for (b, chunk) in jobs.chunks(batch).enumerate() {
        let per_thread = chunk.len().div_ceil(threads);
        let parts: Vec<Result<Vec<Option<Closure>>, FinderError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = chunk
                .chunks(per_thread)
                .map(|part| {
                    scope.spawn(move || part.iter().map(|j| run_job(input, finder, j)).collect())
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err("closure finder panicked".into())))
                .collect()
        });
        for part in parts {
            results.extend(part.map_err(MergeError::Finder)?);
        }
        progress(((b + 1) * batch).min(jobs.len()) as f64 / jobs.len().max(1) as f64);
    }
    let verified = results.iter().flatten().count();
    Ok(ClosureSet {
        closures: results.into_iter().flatten().collect(),
        tried: jobs.len(),
        verified,
        seconds: start.elapsed().as_secs_f64(),
    })
}
