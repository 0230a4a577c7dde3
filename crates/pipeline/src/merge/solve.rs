//! The pose graph over every session in the map frame after consensus: one SE(3) variable per
//! keyframe, odometry factors between consecutive keyframes of a session, loop factors from the
//! consensus-accepted closures (DCS), gauge priors on the map-frame sessions.

use std::collections::HashMap;

use super::closure::{Closure, ClosureKind};
use super::config::{GaugePolicy, MergeConfig};
use super::error::MergeError;
use super::input::{MergeInput, SessionRole, SessionTrack};
use super::report::{DownWeightedLoop, GraphReport, SeamGap};
use crate::geometry::Pose;
use crate::graph::{
    DEFAULT_PRIOR_SIGMA, EdgeKind, Information, LmOptions, PoseGraph3, RobustKernel, optimize,
};
use crate::retrieval::KeyframeId;

/// The merge state the graph is built from.
pub(crate) struct GraphProblem<'a> {
    pub input: &'a MergeInput,
    pub tracks: &'a [SessionTrack],
    pub locate: &'a HashMap<KeyframeId, (usize, usize)>,
    /// `T_map←session` per session (`None`: unconnected, not in the graph).
    pub frames: &'a [Option<Pose>],
}

pub(crate) struct SolvedGraph {
    pub poses: HashMap<KeyframeId, Pose>,
    pub seams: HashMap<usize, SeamGap>,
    pub report: GraphReport,
}

/// The pose graph's variable of a keyframe: the keyframe's id itself (merge ids are
/// non-negative), so the graph's errors name keyframes.
fn variable(id: KeyframeId) -> u64 {
    id.0.cast_unsigned()
}

fn information(sigma_t: f64, sigma_r: f64) -> Result<Information<6>, MergeError> {
    Information::from_sigmas(&[sigma_t, sigma_t, sigma_t, sigma_r, sigma_r, sigma_r])
        .ok_or(MergeError::InvalidConfig("noise model gives a non-positive sigma"))
}

/// One loop factor: `Z = T_target←matched⁻¹ · T_target←camera`, between matched and query.
struct LoopEdge {
    matched: KeyframeId,
    query: KeyframeId,
    measured: Pose,
    /// Query session and metres travelled between the two keyframes (intra only).
    seam: Option<(usize, f64)>,
}

impl GraphProblem<'_> {
    fn initial(&self, id: KeyframeId) -> Option<Pose> {
        let &(s, i) = self.locate.get(&id)?;
        Some(self.frames[s]? * self.input.sessions[s].keyframes[i].t_session_camera)
    }

    fn loop_edge(&self, c: &Closure) -> Option<LoopEdge> {
        let &(ms, mi) = self.locate.get(&c.matched)?;
        let &(qs, qi) = self.locate.get(&c.query)?;
        let t_session_matched = self.input.sessions[ms].keyframes[mi].t_session_camera;
        let (t_target_matched, seam) = match c.kind {
            ClosureKind::InterSession => (self.initial(c.matched)?, None),
            ClosureKind::IntraSession => {
                let travelled = self.tracks[qs].cumulative[qi] - self.tracks[ms].cumulative[mi];
                (t_session_matched, Some((qs, travelled.abs())))
            }
        };
        Some(LoopEdge {
            matched: c.matched,
            query: c.query,
            measured: t_target_matched.inverse() * c.t_target_camera,
            seam,
        })
    }
}

fn gap(edge: &LoopEdge, poses: &HashMap<KeyframeId, Pose>) -> f64 {
    match (poses.get(&edge.matched), poses.get(&edge.query)) {
        (Some(m), Some(q)) => (edge.measured.inverse() * m.inverse() * q).translation.vector.norm(),
        _ => f64::NAN,
    }
}

pub(crate) fn solve_graph(
    problem: &GraphProblem<'_>,
    closures: &[Closure],
    used: &[usize],
    config: &MergeConfig,
) -> Result<SolvedGraph, MergeError> {
    let mut graph = PoseGraph3::new();
    let mut initial = Vec::new();
    // The keyframe of each graph variable, in the graph's (dense) variable order.
    let mut keyframes: Vec<KeyframeId> = Vec::new();
    let (mut odometry, mut priors) = (0, 0);
    let gauge = information(DEFAULT_PRIOR_SIGMA, DEFAULT_PRIOR_SIGMA)?;
    for (s, session) in problem.input.sessions.iter().enumerate() {
        let Some(t_map_session) = problem.frames[s] else {
            continue;
        };
        for (i, k) in session.keyframes.iter().enumerate() {
            graph.add_variable(variable(k.id))?;
            let pose = t_map_session * k.t_session_camera;
            initial.push(pose);
            keyframes.push(k.id);
            let anchored = matches!(session.role, SessionRole::InMap { .. });
            if anchored && (i == 0 || config.gauge == GaugePolicy::AllKeyframes) {
                graph.add_prior(variable(k.id), pose, gauge)?;
                priors += 1;
            }
        }
        for pair in session.keyframes.windows(2) {
            let z = pair[0].t_session_camera.inverse() * pair[1].t_session_camera;
            let (st, sr) = config.odometry.sigmas(z.translation.vector.norm(), z.rotation.angle());
            graph.add_between(
                variable(pair[0].id),
                variable(pair[1].id),
                z,
                information(st, sr)?,
                EdgeKind::Odometry,
            )?;
            odometry += 1;
        }
    }
    let loop_information = information(config.loop_sigma_m, config.loop_sigma_deg.to_radians())?;
    let mut edges = Vec::with_capacity(used.len());
    for &k in used {
        let Some(edge) = closures.get(k).and_then(|c| problem.loop_edge(c)) else {
            continue;
        };
        graph.add_between(
            variable(edge.matched),
            variable(edge.query),
            edge.measured,
            loop_information,
            EdgeKind::Loop,
        )?;
        edges.push(edge);
    }
    let options = LmOptions {
        max_iterations: config.max_iterations,
        loop_kernel: RobustKernel::Dcs(config.dcs_phi),
        ..LmOptions::default()
    };
    // Least squares first, then DCS from there: from odometry that drifted metres, every loop's
    // χ² is far past Φ, so DCS alone scales the right loops down with the wrong ones and stops
    // near the odometry (`bench merge`: 1792 of 2014 loops down-weighted, ATE 20.7 → 15.3 m;
    // with this start 2 loops, → 2.65 m). The consensus has already removed the inconsistent.
    let least_squares = LmOptions { loop_kernel: RobustKernel::None, ..options };
    let start = optimize(&graph, &initial, &least_squares)?;
    let solution = optimize(&graph, &start.values, &options)?;
    let before: HashMap<KeyframeId, Pose> =
        keyframes.iter().copied().zip(initial.iter().copied()).collect();
    let poses: HashMap<KeyframeId, Pose> =
        keyframes.iter().copied().zip(solution.values.iter().copied()).collect();

    // The seam of a session: its longest accepted loop onto itself.
    let mut seams: HashMap<usize, SeamGap> = HashMap::new();
    for e in &edges {
        let Some((s, length)) = e.seam else { continue };
        if seams.get(&s).is_some_and(|g| g.loop_length_m >= length) {
            continue;
        }
        seams.insert(
            s,
            SeamGap {
                query: e.query.0,
                matched: e.matched.0,
                loop_length_m: length,
                before_m: gap(e, &before),
                after_m: gap(e, &poses),
            },
        );
    }
    let report = GraphReport {
        keyframes: graph.len(),
        odometry_factors: odometry,
        loop_factors: edges.len(),
        priors,
        cost_before: start.history.first().map_or(f64::NAN, |h| h.cost),
        cost_after: solution.cost,
        iterations: start.iterations() + solution.iterations(),
        converged: solution.converged,
        loops_down_weighted: solution
            .down_weighted_loops()
            .map(|f| {
                let factor = &graph.between_factors()[f.factor];
                DownWeightedLoop {
                    from: keyframes[factor.i].0,
                    to: keyframes[factor.j].0,
                    chi2: f.chi2,
                    dcs_scale: f.dcs_scale,
                }
            })
            .collect(),
    };
    Ok(SolvedGraph { poses, seams, report })
}
