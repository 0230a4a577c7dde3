//! Levenberg–Marquardt on the pose manifold.
//!
//! Each iteration linearises every factor at the current estimate (with IRLS weights from the
//! robust kernels), assembles the normal equations `H δ = −g` into the fixed block pattern of
//! [`BlockSparseSystem`], damps them Marquardt-style (`H + λ·diag(H)`, scale invariant, so a
//! 10⁶ gauge prior and a 1 m² odometry edge are damped alike) and solves with the reused
//! symbolic Cholesky. λ follows Nielsen's rule (gain ratio ρ: accept and shrink λ by
//! `max(1/10, 1 − (2ρ − 1)³)`, or reject and grow it by ν, ν doubling). The floor is GTSAM's
//! factor 10 rather than Nielsen's ⅓: with ρ ≈ 1 the pose graphs of `data/posegraph/` spend
//! several iterations just walking λ down from its start (manhattan 12 → 7 iterations, same cost).
//!
//! Extrapolation: when the true decrease beats the Gauss–Newton model (ρ > 1.1), the true
//! curvature along δ is about `(2 − ρ)` times the model's, so the minimum along δ sits near
//! `α = 1 / (2 − ρ)` (capped at 4); that point is tried with one extra cost evaluation and kept if
//! it is lower. This matters for SE-Sync's chordal objective (`--weights isotropic`), whose
//! Gauss–Newton matrix overestimates the curvature of soft modes by up to ~2× on the noisy sets
//! (ρ settles at 1.4–1.85, so plain LM converges linearly: sphere2500 35 iterations → 15).
//!
//! Geodesic warm start: even extrapolated, LM on `F` from the chordal initialisation stays
//! linear (parking-garage 22 iterations). So [`CostModel::Chordal`] first minimises
//! [`CostModel::IsotropicGeodesic`] — the geodesic residual with `F`'s weights (rotation `4κ`,
//! translation `2τ`), which equals `F` to second order in the residuals and whose Gauss–Newton
//! model is accurate (ρ ≈ 1, quadratic convergence: parking-garage 7 iterations, sphere2500 3)
//! — to relative tolerance 1e-6, then finishes on `F` itself from there, keeping λ. The two
//! optima differ by ~1e-4 of `F` at most (smallGrid3D), so the finish is short (1–6
//! iterations) and the result is still `F`'s minimum, not the surrogate's. A looser warm-start
//! tolerance (1e-4) hands over too early: parking-garage's finish then crawls again (23
//! iterations in all). `LmOptions::chordal_warm_start = None` minimises `F` from the start.

use faer::Mat;
use std::time::Instant;

use nalgebra::{DMatrix, SMatrix};
use serde::Serialize;

use super::error::GraphError;
use super::factor::{BlockTerms, EdgeKind};
use super::factor_graph::PoseGraph;
use super::isotropic::{ChordalPose, IsotropicWeights};
use super::robust::RobustKernel;
use super::sparse::{BlockSparseSystem, OffDiagonalSlot};

/// Smallest factor by which an accepted step shrinks λ (see the module doc).
const MIN_LAMBDA_SHRINK: f64 = 0.1;
/// Gain ratio above which the step is extrapolated along δ.
const EXTRAPOLATION_RHO: f64 = 1.1;
/// Largest extrapolation factor.
const MAX_EXTRAPOLATION: f64 = 4.0;
/// Relative tolerance of the geodesic warm start of the chordal objective (see the module doc).
const CHORDAL_WARM_START_TOLERANCE: f64 = 1e-6;

/// Which objective the between factors contribute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum CostModel {
    /// GTSAM's `½ Σ rᵀΩr` with the geodesic residual and the factors' own information.
    Geodesic,
    /// SE-Sync's chordal objective `F` with its isotropic weights (see `isotropic.rs`).
    Chordal,
    /// The geodesic residual with SE-Sync's isotropic weights turned into information
    /// (rotation `4κ`, translation `2τ`): `F`'s small-residual approximation, whose
    /// Gauss–Newton model is accurate, so LM on it converges quadratically. It is the warm
    /// start of [`CostModel::Chordal`] (see the module doc).
    IsotropicGeodesic,
}

#[derive(Debug, Clone, Copy)]
pub struct LmOptions {
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub relative_tolerance: f64,
    /// … or by less than this absolute amount.
    pub absolute_tolerance: f64,
    pub initial_lambda: f64,
    pub odometry_kernel: RobustKernel,
    pub loop_kernel: RobustKernel,
    pub cost_model: CostModel,
    /// With [`CostModel::Chordal`]: first minimise [`CostModel::IsotropicGeodesic`] to this
    /// relative tolerance, then finish on `F` (`None`: `F` from the start). See the module doc.
    pub chordal_warm_start: Option<f64>,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            relative_tolerance: 1e-9,
            absolute_tolerance: 1e-12,
            initial_lambda: 1e-6,
            odometry_kernel: RobustKernel::None,
            loop_kernel: RobustKernel::None,
            cost_model: CostModel::Geodesic,
            chordal_warm_start: Some(CHORDAL_WARM_START_TOLERANCE),
        }
    }
}

/// The state after one LM iteration (iteration 0 is the initial estimate).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct IterationRecord {
    /// Accepted steps so far; a warm start's last record and the next objective's first one
    /// share it (same estimate, two costs).
    pub iteration: usize,
    /// The objective `cost` is measured in (the warm start's records precede `F`'s).
    pub cost_model: CostModel,
    pub cost: f64,
    pub lambda: f64,
    /// Steps tried and rejected before this one was accepted.
    pub rejected_steps: usize,
    /// Seconds since [`optimize`] started.
    pub seconds: f64,
}

/// One between factor after the solve — the per-factor χ² bar chart, where a false loop
/// closure stands out as the tall bar.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FactorReport {
    pub factor: usize,
    pub from: u64,
    pub to: u64,
    pub kind: EdgeKind,
    /// `rᵀΩr` with the geodesic residual and the factor's own information.
    pub chi2: f64,
    /// IRLS weight of the factor's kernel at the solution.
    pub robust_weight: f64,
    /// DCS scale `σ` (1 without DCS).
    pub dcs_scale: f64,
}

impl FactorReport {
    /// DCS decided this loop closure is probably false.
    pub fn down_weighted(&self) -> bool {
        self.dcs_scale < 0.5
    }
}

#[derive(Debug, Clone)]
pub struct Solution<G> {
    pub values: Vec<G>,
    pub history: Vec<IterationRecord>,
    /// Final value of the minimised objective (robust, per the cost model).
    pub cost: f64,
    pub converged: bool,
    pub factors: Vec<FactorReport>,
}

impl<G> Solution<G> {
    /// Number of accepted LM iterations (over all objectives, see [`IterationRecord`]).
    pub fn iterations(&self) -> usize {
        self.history.last().map_or(0, |h| h.iteration)
    }

    pub fn down_weighted_loops(&self) -> impl Iterator<Item = &FactorReport> {
        self.factors.iter().filter(|f| f.kind == EdgeKind::Loop && f.down_weighted())
    }
}

/// A graph bound to its reusable linear system.
struct Problem<'g, G, const D: usize> {
    graph: &'g PoseGraph<G, D>,
    options: LmOptions,
    slots: Vec<Option<OffDiagonalSlot>>,
    weights: Vec<IsotropicWeights>,
    /// Per factor, [`ChordalPose::geodesic_information`] of `weights`.
    isotropic_information: Vec<SMatrix<f64, D, D>>,
    system: BlockSparseSystem<D>,
    gradient: Vec<f64>,
}

impl<'g, G: ChordalPose<D>, const D: usize> Problem<'g, G, D> {
    fn new(graph: &'g PoseGraph<G, D>, options: LmOptions) -> Result<Self, GraphError> {
        let factors = graph.between_factors();
        let system =
            BlockSparseSystem::<D>::new(graph.len(), factors.iter().map(|f| (f.i, f.j)), 1)?;
        let slots = factors.iter().map(|f| system.slot(f.i, f.j)).collect();
        let weights: Vec<IsotropicWeights> =
            factors.iter().map(|f| G::isotropic_weights(f.information.matrix())).collect();
        let isotropic_information = weights.iter().map(G::geodesic_information).collect();
        let gradient = vec![0.0; system.dim()];
        Ok(Self { graph, options, slots, weights, isotropic_information, system, gradient })
    }

    fn kernel(&self, kind: EdgeKind) -> RobustKernel {
        match kind {
            EdgeKind::Odometry => self.options.odometry_kernel,
            EdgeKind::Loop => self.options.loop_kernel,
        }
    }

    /// The χ² the cost model minimises for factor `k`.
    fn model_chi2(&self, k: usize, values: &[G]) -> f64 {
        let f = &self.graph.between_factors()[k];
        match self.options.cost_model {
            CostModel::Geodesic => f.chi2(&values[f.i], &values[f.j]),
            CostModel::Chordal => {
                2.0 * G::chordal_cost(&values[f.i], &values[f.j], &f.measured, &self.weights[k])
            }
            CostModel::IsotropicGeodesic => {
                f.chi2_weighted(&values[f.i], &values[f.j], &self.isotropic_information[k])
            }
        }
    }

    fn cost(&self, values: &[G]) -> f64 {
        let between: f64 = (0..self.graph.between_factors().len())
            .map(|k| {
                let kind = self.graph.between_factors()[k].kind;
                self.kernel(kind).cost(self.model_chi2(k, values))
            })
            .sum();
        let priors: f64 = self.graph.priors().iter().map(|p| p.chi2(&values[p.var])).sum();
        0.5 * (between + priors)
    }

    fn linearize(&mut self, values: &[G]) {
        self.system.clear();
        self.gradient.fill(0.0);
        for (k, f) in self.graph.between_factors().iter().enumerate() {
            let (ti, tj) = (&values[f.i], &values[f.j]);
            let terms: BlockTerms<D> = match self.options.cost_model {
                CostModel::Geodesic => f.linearize(ti, tj),
                CostModel::Chordal => G::chordal_terms(ti, tj, &f.measured, &self.weights[k]),
                CostModel::IsotropicGeodesic => {
                    f.linearize_weighted(ti, tj, &self.isotropic_information[k])
                }
            };
            let w = self.kernel(f.kind).weight(terms.chi2);
            self.system.add_diagonal(f.i, &(terms.h_ii * w));
            self.system.add_diagonal(f.j, &(terms.h_jj * w));
            if let Some(slot) = self.slots[k] {
                self.system.add_coupling(slot, f.i, &(terms.h_ij * w));
            }
            for a in 0..D {
                self.gradient[f.i * D + a] += w * terms.g_i[a];
                self.gradient[f.j * D + a] += w * terms.g_j[a];
            }
        }
        for p in self.graph.priors() {
            let (_, h, g) = p.linearize(&values[p.var]);
            self.system.add_diagonal(p.var, &h);
            for a in 0..D {
                self.gradient[p.var * D + a] += g[a];
            }
        }
    }

    /// Solves the damped system for the step `δ` (returned with the model decrease).
    fn step(&mut self, lambda: f64) -> Result<(Vec<f64>, f64), GraphError> {
        let damping = |_: usize, h: f64| lambda * h.clamp(1e-6, 1e32);
        self.system.factorize(damping)?;
        let n = self.system.dim();
        let mut rhs = Mat::<f64>::from_fn(n, 1, |r, _| -self.gradient[r]);
        self.system.solve_in_place(rhs.as_mut());
        let delta: Vec<f64> = (0..n).map(|r| rhs[(r, 0)]).collect();
        // L(0) − L(δ) = ½ δᵀ(λ D δ − g) for (H + λD)δ = −g.
        let predicted: f64 = (0..n)
            .map(|c| {
                let d = lambda * self.system.diagonal(c).clamp(1e-6, 1e32);
                0.5 * delta[c] * (d * delta[c] - self.gradient[c])
            })
            .sum();
        Ok((delta, predicted))
    }

    fn report(&self, values: &[G]) -> Vec<FactorReport> {
        let ids = self.graph.ids();
        self.graph
            .between_factors()
            .iter()
            .enumerate()
            .map(|(k, f)| {
                let kernel = self.kernel(f.kind);
                let s = self.model_chi2(k, values);
                FactorReport {
                    factor: k,
                    from: ids[f.i],
                    to: ids[f.j],
                    kind: f.kind,
                    chi2: f.chi2(&values[f.i], &values[f.j]),
                    robust_weight: kernel.weight(s),
                    dcs_scale: kernel.dcs_scale(s),
                }
            })
            .collect()
    }
}

fn retract_all<G: ChordalPose<D>, const D: usize>(values: &[G], delta: &[f64]) -> Vec<G> {
    values
        .iter()
        .enumerate()
        .map(|(v, t)| {
            let d = nalgebra::SVector::<f64, D>::from_fn(|a, _| delta[v * D + a]);
            t.retract(&d)
        })
        .collect()
}

/// LM state carried from one objective to the next.
struct Run<G> {
    values: Vec<G>,
    lambda: f64,
    history: Vec<IterationRecord>,
    converged: bool,
}

/// LM on `problem`'s current cost model from `run.values`, appending to `run.history`;
/// returns the final cost. `max_iterations` bounds each call (each objective) separately.
fn minimize<G: ChordalPose<D>, const D: usize>(
    problem: &mut Problem<'_, G, D>,
    run: &mut Run<G>,
    clock: &Instant,
) -> Result<f64, GraphError> {
    let options = problem.options;
    let mut cost = problem.cost(&run.values);
    if !cost.is_finite() {
        return Err(GraphError::NonFinite);
    }
    let mut lambda = run.lambda;
    let mut nu = 2.0;
    let first = run.history.len();
    // A later objective's first record is the same point (same iteration number) re-costed.
    let mut iteration = run.history.last().map_or(0, |h| h.iteration);
    let record = |iteration, cost, lambda, rejected_steps| IterationRecord {
        iteration,
        cost_model: options.cost_model,
        cost,
        lambda,
        rejected_steps,
        seconds: clock.elapsed().as_secs_f64(),
    };
    run.history.push(record(iteration, cost, lambda, 0));
    let mut factorization_failures = 0usize;
    let mut values = std::mem::take(&mut run.values);
    'outer: while run.history.len() - first <= options.max_iterations {
        problem.linearize(&values);
        let mut rejected = 0;
        loop {
            let (delta, predicted) = match problem.step(lambda) {
                Ok(s) => s,
                Err(e) => {
                    // Indefinite only through round-off: more damping makes it definite.
                    factorization_failures += 1;
                    if factorization_failures > 20 {
                        return Err(e);
                    }
                    lambda *= 10.0;
                    continue;
                }
            };
            let candidate = retract_all(&values, &delta);
            let new_cost = problem.cost(&candidate);
            let actual = cost - new_cost;
            let rho = if predicted > 0.0 { actual / predicted } else { -1.0 };
            if new_cost.is_finite() && actual >= 0.0 && rho > 0.0 {
                let (mut candidate, mut new_cost, mut actual) = (candidate, new_cost, actual);
                if rho > EXTRAPOLATION_RHO {
                    let alpha = (1.0 / (2.0 - rho).max(0.25)).min(MAX_EXTRAPOLATION);
                    let scaled: Vec<f64> = delta.iter().map(|d| d * alpha).collect();
                    let further = retract_all(&values, &scaled);
                    let further_cost = problem.cost(&further);
                    if further_cost.is_finite() && further_cost < new_cost {
                        candidate = further;
                        new_cost = further_cost;
                        actual = cost - further_cost;
                    }
                }
                values = candidate;
                lambda *= MIN_LAMBDA_SHRINK.max(1.0 - (2.0 * rho.min(1.0) - 1.0).powi(3));
                nu = 2.0;
                let old = cost;
                cost = new_cost;
                iteration += 1;
                run.history.push(record(iteration, cost, lambda, rejected));
                if actual <= options.relative_tolerance * old
                    || actual <= options.absolute_tolerance
                {
                    run.converged = true;
                    break 'outer;
                }
                break;
            }
            rejected += 1;
            lambda *= nu;
            nu *= 2.0;
            if lambda > 1e20 || predicted.abs() <= options.absolute_tolerance {
                // No descent possible any more: at a minimum to working precision.
                run.converged = true;
                break 'outer;
            }
        }
    }
    run.values = values;
    run.lambda = lambda;
    Ok(cost)
}

/// Minimises the graph's cost from `initial` (one value per variable, in variable order).
///
/// Fails with a typed error, before any numerics, if the graph is empty, has no prior, or is
/// disconnected; and if the normal equations are not positive definite even when damped.
pub fn optimize<G: ChordalPose<D>, const D: usize>(
    graph: &PoseGraph<G, D>,
    initial: &[G],
    options: &LmOptions,
) -> Result<Solution<G>, GraphError> {
    if initial.len() != graph.len() {
        return Err(GraphError::InitialEstimateSize { expected: graph.len(), got: initial.len() });
    }
    graph.check_well_posed()?;
    let clock = Instant::now();
    let mut problem = Problem::new(graph, *options)?;
    let mut run = Run {
        values: initial.to_vec(),
        lambda: options.initial_lambda,
        history: Vec::new(),
        converged: false,
    };
    if let (CostModel::Chordal, Some(tolerance)) = (options.cost_model, options.chordal_warm_start)
    {
        problem.options.cost_model = CostModel::IsotropicGeodesic;
        problem.options.relative_tolerance = tolerance;
        minimize(&mut problem, &mut run, &clock)?;
        problem.options = *options;
        // The warm start's λ suits F too: the two models agree to second order near the optimum.
        run.converged = false;
    }
    let cost = minimize(&mut problem, &mut run, &clock)?;
    let Run { values, history, converged, .. } = run;
    let factors = problem.report(&values);
    Ok(Solution { values, history, cost, converged, factors })
}

/// The undamped Gauss–Newton information matrix `JᵀΩJ` (geodesic model, file weights) at
/// `values`, dense, for diagnostics on small graphs (rank, marginal covariances). Built without
/// the well-posedness check so that a rank-deficient graph can be inspected.
pub fn information_matrix<G: ChordalPose<D>, const D: usize>(
    graph: &PoseGraph<G, D>,
    values: &[G],
) -> Result<DMatrix<f64>, GraphError> {
    if values.len() != graph.len() {
        return Err(GraphError::InitialEstimateSize { expected: graph.len(), got: values.len() });
    }
    if graph.is_empty() {
        return Err(GraphError::Empty);
    }
    let mut problem = Problem::new(graph, LmOptions::default())?;
    problem.linearize(values);
    Ok(problem.system.to_dense())
}
