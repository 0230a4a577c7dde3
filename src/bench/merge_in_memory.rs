//! `lifemap bench merge`: two long drifting sessions of the warehouse simulator merged into one
//! map frame, with the time of every stage.

use std::fmt;
use std::time::Instant;

use crate::fixtures::merge::{sim_merge, train_vocabulary};
use crate::geometry::Pose;
use crate::merge::{
    Closure, ClosureKind, MergeConfig, MergeInput, MergeReport, SessionRole, merge_with_closures,
    search_closures,
};
use crate::model::KeyframeId;
use crate::model::SessionId;
use crate::reloc::RelocConfig;
use crate::sim::{Appearance, SimConfig, simulate};
use crate::vocab::TrainParams;

#[derive(Debug, Clone)]
pub struct BenchMergeConfig {
    pub sim: SimConfig,
    pub merge: MergeConfig,
    pub vocab: TrainParams,
    pub reloc: RelocConfig,
}

impl Default for BenchMergeConfig {
    /// Two day sessions of an 8-aisle × 43-bay warehouse, two laps each (≈ 2 000 keyframes per
    /// session at the simulator's 0.5 m / 20° keyframe spacing).
    fn default() -> Self {
        let mut sim = SimConfig::default();
        sim.world.aisles = 8;
        sim.world.bays = 43;
        sim.route.laps = 2;
        sim.queries.count = 0;
        sim.sessions = vec![Appearance::Day, Appearance::Day];
        BenchMergeConfig {
            sim,
            merge: MergeConfig::default(),
            vocab: TrainParams::default(),
            reloc: RelocConfig::default(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct BenchMergeReport {
    pub keyframes_per_session: Vec<usize>,
    /// Simulation + vocabulary + map building (not part of a merge).
    pub setup_s: f64,
    pub closure_search_s: f64,
    pub consensus_s: f64,
    pub graph_solve_s: f64,
    pub total_s: f64,
    /// Verified closures whose pose of the query relative to the matched keyframe is a wrong
    /// answer against the simulator's truth ([`crate::fixtures::is_wrong`]).
    pub wrong_closures: usize,
    pub report: MergeReport,
}

/// Session 0 is the map frame; session 1 is merged into it.
pub fn bench_merge(config: &BenchMergeConfig) -> Result<BenchMergeReport, String> {
    let t = Instant::now();
    let sim = simulate(&config.sim).map_err(|e| e.to_string())?;
    let (Some(s0), Some(s1)) = (sim.sessions.first(), sim.sessions.get(1)) else {
        return Err("the benchmark needs two simulated sessions".into());
    };
    let vocab = train_vocabulary(s0, &config.vocab).map_err(|e| e.to_string())?;
    let fixture = sim_merge(
        &[
            (s0, SessionId(0), SessionRole::InMap { t_map_session: Pose::identity() }),
            (s1, SessionId(1), SessionRole::ToMerge),
        ],
        vocab,
        config.reloc.clone(),
        config.sim.observation.camera,
    )
    .map_err(|e| e.to_string())?;
    let setup_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let closures = search_closures(&fixture.input, &fixture.finder, &config.merge, &mut |_| {})
        .map_err(|e| e.to_string())?;
    let wrong_closures = closures
        .closures
        .iter()
        .filter(|c| closure_is_wrong(&fixture.input, c).unwrap_or(true))
        .count();
    let outcome = merge_with_closures(&fixture.input, &closures, &config.merge, &mut |_| {})
        .map_err(|e| e.to_string())?;
    let r = outcome.report;
    Ok(BenchMergeReport {
        keyframes_per_session: vec![s0.keyframes.len(), s1.keyframes.len()],
        setup_s,
        closure_search_s: r.timings.closure_search_s,
        consensus_s: r.timings.consensus_s,
        graph_solve_s: r.timings.graph_solve_s,
        total_s: t.elapsed().as_secs_f64(),
        wrong_closures,
        report: r,
    })
}

/// Whether closure `c` puts its query wrongly ([`crate::fixtures::is_wrong`]) relative to the matched
/// keyframe (`None`: a keyframe or the truth is missing).
fn closure_is_wrong(input: &MergeInput, c: &Closure) -> Option<bool> {
    let truth = input.ground_truth.as_ref()?;
    let target_pose = |k: KeyframeId| {
        input.sessions.iter().find_map(|s| {
            let kf = s.keyframes.iter().find(|kf| kf.id == k)?;
            match (c.kind, s.role) {
                (ClosureKind::InterSession, SessionRole::InMap { t_map_session }) => {
                    Some(t_map_session * kf.t_session_camera)
                }
                (ClosureKind::IntraSession, _) => Some(kf.t_session_camera),
                (ClosureKind::InterSession, SessionRole::ToMerge) => None,
            }
        })
    };
    let estimated = target_pose(c.matched)?.inverse() * c.t_target_camera;
    let actual = truth.get(&c.matched)?.inverse() * truth.get(&c.query)?;
    Some(crate::fixtures::is_wrong(&estimated, &actual))
}

impl fmt::Display for BenchMergeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = &self.report;
        let c = &r.closures;
        writeln!(
            f,
            "merge bench: sessions of {:?} keyframes (setup {:.1} s)",
            self.keyframes_per_session, self.setup_s
        )?;
        writeln!(
            f,
            "closures: tried {} verified {} ({} wrong against the truth) used {} (inter {}, intra {}) \
             rejected by consistency {}",
            c.tried,
            c.verified,
            self.wrong_closures,
            c.used,
            c.used_inter_session,
            c.used_intra_session,
            c.rejected_by_consistency
        )?;
        if let Some(g) = &r.graph {
            writeln!(
                f,
                "graph: {} keyframes, {} loop factors, cost {:.1} -> {:.1} in {} iterations, {} loops down-weighted",
                g.keyframes,
                g.loop_factors,
                g.cost_before,
                g.cost_after,
                g.iterations,
                g.loops_down_weighted.len()
            )?;
        }
        if let Some(a) = &r.ate {
            writeln!(f, "ATE: unmerged {:.3} m -> merged {:.3} m", a.unmerged_m, a.merged_m)?;
        }
        writeln!(
            f,
            "time: closure search {:.2} s, consensus {:.3} s, graph solve {:.3} s, total {:.2} s",
            self.closure_search_s, self.consensus_s, self.graph_solve_s, self.total_s
        )
    }
}
