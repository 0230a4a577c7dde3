//! The `lifemap graph optimize` entry point and the `lifemap bench graph` benchmark.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::chordal::{RotationalPose, chordal_initialization};
use super::error::CommandError;
use super::factor_graph::{DEFAULT_PRIOR_SIGMA, PoseGraph};
use super::g2o::{G2oFile, G2oGraph, G2oRecord, read_g2o, write_g2o};
use super::isotropic::ChordalPose;
use super::lm::{CostModel, IterationRecord, LmOptions, optimize};

/// Where the optimisation starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitMethod {
    /// Chordal relaxation (Carlone et al. 2015): rotations, then translations.
    Chordal,
    /// The file's vertices; vertices it lacks start on the odometry chain.
    Odometry,
}

/// Which objective is minimised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightMode {
    /// GTSAM's geodesic cost with the file's information matrices.
    File,
    /// SE-Sync's chordal objective with its isotropic weights.
    Isotropic,
}

#[derive(Debug, Clone)]
pub struct OptimizeOptions {
    pub input: PathBuf,
    pub output: Option<PathBuf>,
    pub init: InitMethod,
    pub weights: WeightMode,
    /// Standard deviation of the gauge prior on the first (or `FIX`) vertex.
    pub prior_sigma: f64,
}

impl OptimizeOptions {
    pub fn new(input: impl Into<PathBuf>) -> Self {
        Self {
            input: input.into(),
            output: None,
            init: InitMethod::Chordal,
            weights: WeightMode::File,
            prior_sigma: DEFAULT_PRIOR_SIGMA,
        }
    }
}

/// The command's last output line.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct OptimizeSummary {
    /// `½ Σ rᵀΩr`, geodesic residual, file weights (GTSAM's graph error, prior included).
    pub cost: f64,
    /// SE-Sync's `F` (no ½, isotropic weights, no prior).
    pub sesync_objective: f64,
    pub iterations: usize,
    /// Initialisation plus optimisation, excluding file parsing.
    pub seconds: f64,
    /// Edges whose information matrix in the file is not symmetric positive definite: projected
    /// to the nearest SPD matrix (file weights) or read by their diagonal blocks (isotropic).
    pub repaired_information: usize,
}

struct RunResult {
    summary: OptimizeSummary,
    history: Vec<IterationRecord>,
    g2o_text: Option<String>,
}

/// GTSAM's cost and SE-Sync's objective of `values`.
fn evaluate<G: ChordalPose<D>, const D: usize>(
    graph: &PoseGraph<G, D>,
    values: &[G],
) -> (f64, f64) {
    let mut cost = 0.0;
    let mut f = 0.0;
    for b in graph.between_factors() {
        let (ti, tj) = (&values[b.i], &values[b.j]);
        cost += 0.5 * b.chi2(ti, tj);
        f += G::chordal_cost(ti, tj, &b.measured, &G::isotropic_weights(b.information.matrix()));
    }
    for p in graph.priors() {
        cost += 0.5 * p.chi2(&values[p.var]);
    }
    (cost, f)
}

fn run<G, const D: usize, const R: usize>(
    file: &G2oFile<G, D>,
    opts: &OptimizeOptions,
    want_output: bool,
) -> Result<RunResult, CommandError>
where
    G: ChordalPose<D> + RotationalPose<R> + G2oRecord<D>,
{
    let mut file = file.clone();
    let repaired_information = file.repaired();
    if opts.weights == WeightMode::Isotropic {
        file.read_diagonal_blocks_of_repaired();
    }
    let (graph, file_values) = file.to_problem(opts.prior_sigma)?;
    let start = Instant::now();
    let initial = match opts.init {
        InitMethod::Chordal => chordal_initialization::<G, D, R>(&graph)?,
        InitMethod::Odometry => file_values,
    };
    let options = LmOptions {
        cost_model: match opts.weights {
            WeightMode::File => CostModel::Geodesic,
            WeightMode::Isotropic => CostModel::Chordal,
        },
        ..LmOptions::default()
    };
    let solution = optimize(&graph, &initial, &options)?;
    let seconds = start.elapsed().as_secs_f64();
    let (cost, sesync_objective) = evaluate(&graph, &solution.values);
    Ok(RunResult {
        summary: OptimizeSummary {
            cost,
            sesync_objective,
            iterations: solution.iterations(),
            seconds,
            repaired_information,
        },
        g2o_text: want_output.then(|| write_g2o(&graph, &solution.values)),
        history: solution.history,
    })
}

fn run_file(
    graph: &G2oGraph,
    opts: &OptimizeOptions,
    want_output: bool,
) -> Result<RunResult, CommandError> {
    match graph {
        G2oGraph::Planar(f) => run::<_, 3, 2>(f, opts, want_output),
        G2oGraph::Spatial(f) => run::<_, 6, 3>(f, opts, want_output),
    }
}

/// `lifemap graph optimize IN.g2o [--out OUT.g2o] [--init chordal|odometry] [--weights file|isotropic]`.
///
/// Prints one line per LM iteration (`iteration cost lambda`) and returns the summary (the command
/// prints it as its last line, in JSON).
pub fn optimize_command(
    opts: &OptimizeOptions,
    out: &mut dyn Write,
) -> Result<OptimizeSummary, CommandError> {
    let graph = read_g2o(&opts.input)?;
    let result = run_file(&graph, opts, opts.output.is_some())?;
    let io =
        |e: std::io::Error| CommandError::Io { path: "<stdout>".into(), message: e.to_string() };
    if result.summary.repaired_information > 0 {
        let how = match opts.weights {
            WeightMode::File => "projected to the nearest SPD matrix",
            WeightMode::Isotropic => {
                "read by their translation and rotation blocks, as SE-Sync does"
            }
        };
        writeln!(
            out,
            "note: {} information matrices are not symmetric positive definite: {how}",
            result.summary.repaired_information
        )
        .map_err(io)?;
    }
    for h in &result.history {
        writeln!(
            out,
            "iteration {:>3}  {:<17}  cost {:.6e}  lambda {:.3e}  t {:.4} s",
            h.iteration,
            format!("{:?}", h.cost_model),
            h.cost,
            h.lambda,
            h.seconds
        )
        .map_err(io)?;
    }
    if let (Some(path), Some(text)) = (&opts.output, &result.g2o_text) {
        std::fs::write(path, text).map_err(|e| CommandError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
    }
    Ok(result.summary)
}

/// GTSAM 4.3's numbers on this machine kind (ANCHORS.md): file-weight time (s), iterations,
/// cost; isotropic time (s), F; SE-Sync's certified optimum of F if published.
pub struct GtsamAnchor {
    pub name: &'static str,
    pub file_seconds: f64,
    pub file_cost: f64,
    pub isotropic_seconds: f64,
    pub isotropic_f: f64,
    pub certified_f: Option<f64>,
}

pub const GTSAM_ANCHORS: &[GtsamAnchor] = &[
    GtsamAnchor {
        name: "CSAIL",
        file_seconds: 0.0233,
        file_cost: 20.2754,
        isotropic_seconds: 0.0143,
        isotropic_f: 31.7037,
        certified_f: Some(31.7),
    },
    GtsamAnchor {
        name: "MIT",
        file_seconds: 0.0373,
        file_cost: 385.121,
        isotropic_seconds: 0.0277,
        isotropic_f: 1300.34,
        certified_f: None,
    },
    GtsamAnchor {
        name: "intel",
        file_seconds: 0.0519,
        file_cost: 22.5021,
        isotropic_seconds: 0.0421,
        isotropic_f: 52.3482,
        certified_f: Some(52.35),
    },
    GtsamAnchor {
        name: "manhattan",
        file_seconds: 0.13,
        file_cost: 1774.52,
        isotropic_seconds: 0.0806,
        isotropic_f: 6431.39,
        certified_f: Some(6432.0),
    },
    GtsamAnchor {
        name: "kitti_00",
        file_seconds: 0.0912,
        file_cost: 49.1611,
        isotropic_seconds: 0.103,
        isotropic_f: 125.694,
        certified_f: None,
    },
    GtsamAnchor {
        name: "kitti_02",
        file_seconds: 0.0923,
        file_cost: 39.3823,
        isotropic_seconds: 0.0965,
        isotropic_f: 108.351,
        certified_f: None,
    },
    GtsamAnchor {
        name: "ais2klinik",
        file_seconds: 7.48,
        file_cost: 86.4112,
        isotropic_seconds: 7.77,
        isotropic_f: 188.511,
        certified_f: Some(188.5),
    },
    GtsamAnchor {
        name: "tinyGrid3D",
        file_seconds: 0.000469,
        file_cost: 9.31391,
        isotropic_seconds: 0.000464,
        isotropic_f: 18.5201,
        certified_f: None,
    },
    GtsamAnchor {
        name: "smallGrid3D",
        file_seconds: 0.0143,
        file_cost: 517.925,
        isotropic_seconds: 0.0147,
        isotropic_f: 1025.5,
        certified_f: None,
    },
    GtsamAnchor {
        name: "parking-garage",
        file_seconds: 0.249,
        file_cost: 0.634192,
        isotropic_seconds: 0.236,
        isotropic_f: 1.26252,
        certified_f: Some(1.263),
    },
    GtsamAnchor {
        name: "sphere2500",
        file_seconds: 0.463,
        file_cost: 675.701,
        isotropic_seconds: 0.444,
        isotropic_f: 1687.01,
        certified_f: Some(1687.0),
    },
];

/// One dataset of the benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    pub name: String,
    pub file: OptimizeSummary,
    pub isotropic: OptimizeSummary,
    pub gtsam_file_seconds: f64,
    pub gtsam_file_cost: f64,
    pub gtsam_isotropic_seconds: f64,
    pub gtsam_isotropic_f: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub rows: Vec<BenchRow>,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{:<15} {:>9} {:>9} {:>6} {:>13} {:>13} | {:>9} {:>9} {:>12} {:>12} {:>9}",
            "dataset",
            "file s",
            "gtsam s",
            "iters",
            "cost",
            "gtsam cost",
            "iso s",
            "gtsam s",
            "F",
            "gtsam F",
            "rel"
        )?;
        for r in &self.rows {
            writeln!(
                f,
                "{:<15} {:>9.4} {:>9.4} {:>6} {:>13.6} {:>13.6} | {:>9.4} {:>9.4} {:>12.6} {:>12.6} {:>9.1e}",
                r.name,
                r.file.seconds,
                r.gtsam_file_seconds,
                r.file.iterations,
                r.file.cost,
                r.gtsam_file_cost,
                r.isotropic.seconds,
                r.gtsam_isotropic_seconds,
                r.isotropic.sesync_objective,
                r.gtsam_isotropic_f,
                (r.isotropic.sesync_objective - r.gtsam_isotropic_f) / r.gtsam_isotropic_f,
            )?;
        }
        Ok(())
    }
}

/// Times every dataset of `data_dir` (the `posegraph/` folder) from chordal initialisation with
/// file weights and with isotropic weights (initialisation included, parsing excluded), next to
/// GTSAM's figures. Run in release.
pub fn bench_graph(data_dir: &Path) -> Result<BenchReport, CommandError> {
    let mut rows = Vec::new();
    for a in GTSAM_ANCHORS {
        let path = data_dir.join(format!("{}.g2o", a.name));
        let graph = read_g2o(&path)?;
        let mut opts = OptimizeOptions::new(&path);
        let file = run_file(&graph, &opts, false)?.summary;
        opts.weights = WeightMode::Isotropic;
        let isotropic = run_file(&graph, &opts, false)?.summary;
        rows.push(BenchRow {
            name: a.name.to_string(),
            file,
            isotropic,
            gtsam_file_seconds: a.file_seconds,
            gtsam_file_cost: a.file_cost,
            gtsam_isotropic_seconds: a.isotropic_seconds,
            gtsam_isotropic_f: a.isotropic_f,
        });
    }
    Ok(BenchReport { rows })
}
