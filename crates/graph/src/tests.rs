//! Known-answer, property and real-data tests of the pose-graph module.

use std::path::PathBuf;

use nalgebra::{SMatrix, SVector, Vector3, Vector6};
use proptest::prelude::*;

use super::*;
use lifemap_geometry::geometry::se3;

// ---------------------------------------------------------------- helpers

fn data_dir() -> PathBuf {
    let base = std::env::var_os("LIFEMAP_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    let dir = base.join("posegraph");
    assert!(dir.is_dir(), "pose-graph data missing at {} (set LIFEMAP_DATA)", dir.display());
    dir
}

fn info1(sigma: f64) -> Information<1> {
    Information::isotropic(sigma).unwrap()
}

/// A 1-D graph: `n` poses, edges `(from, to, measured, sigma)`, prior σ on pose 0.
fn line_graph(n: u64, edges: &[(u64, u64, f64, f64)], prior: Option<f64>) -> PoseGraph1 {
    let mut g = PoseGraph1::new();
    for id in 0..n {
        g.add_variable(id).unwrap();
    }
    for &(a, b, z, s) in edges {
        let kind = if b == a + 1 { EdgeKind::Odometry } else { EdgeKind::Loop };
        g.add_between(a, b, Line1(z), info1(s), kind).unwrap();
    }
    if let Some(s) = prior {
        g.add_prior(0, Line1(0.0), info1(s)).unwrap();
    }
    g
}

fn solve_line(g: &PoseGraph1) -> Vec<f64> {
    let init = vec![Line1(0.0); g.len()];
    optimize(g, &init, &LmOptions::default()).unwrap().values.iter().map(|v| v.0).collect()
}

// ---------------------------------------------------------------- known answers (1-D)

#[test]
fn textbook_chain_spreads_the_loop_gap() {
    // 4 poses, unit odometry (weight 1), loop "end is 2.7 from start" with weight 3.
    let w3 = 1.0 / 3f64.sqrt();
    let edges = [(0, 1, 1.0, 1.0), (1, 2, 1.0, 1.0), (2, 3, 1.0, 1.0), (0, 3, 2.7, w3)];
    let x = solve_line(&line_graph(4, &edges, Some(1e-6)));
    for (got, want) in x.iter().zip([0.0, 0.91, 1.82, 2.73]) {
        assert!((got - want).abs() < 1e-6, "{x:?}");
    }
    // Gap between the loop's claim and the estimate: 0.30 before, 0.03 after.
    assert!(((x[3] - x[0]) - 2.7 - 0.03).abs() < 1e-6);
}

fn cycle_absorption(sigmas: [f64; 6]) -> Vec<f64> {
    // Six edges around a cycle; the measurements disagree by 1.0 in total.
    let mut edges: Vec<(u64, u64, f64, f64)> =
        (0..5).map(|k| (k, k + 1, 1.0, sigmas[k as usize])).collect();
    edges.push((5, 0, -4.0, sigmas[5])); // consistent would be −5
    let g = line_graph(6, &edges, Some(1e-4));
    let x = solve_line(&g);
    g.between_factors().iter().map(|f| (f.measured.0 - (x[f.j] - x[f.i])).abs()).collect()
}

#[test]
fn residual_spreads_in_proportion_to_variance() {
    let a = cycle_absorption([1.0, 1.0, 1.0, 3.0, 1.0, 1.0]);
    for (k, want) in [0.071, 0.071, 0.071, 0.643, 0.071, 0.071].iter().enumerate() {
        assert!((a[k] - want).abs() < 1e-3, "{a:?}");
    }
    let b = cycle_absorption([1.0, 2.0, 1.0, 3.0, 1.0, 1.0]);
    for (k, want) in [0.059, 0.235, 0.059, 0.529, 0.059, 0.059].iter().enumerate() {
        assert!((b[k] - want).abs() < 1e-3, "{b:?}");
    }
    assert!((a.iter().sum::<f64>() - 1.0).abs() < 1e-6);
}

#[test]
fn ring_information_matrix_diagonal() {
    let mut edges: Vec<(u64, u64, f64, f64)> = (0..9).map(|k| (k, k + 1, 1.0, 0.10)).collect();
    edges.push((9, 0, -9.0, 0.02));
    let g = line_graph(10, &edges, Some(1e-3));
    let h = information_matrix(&g, &[Line1(0.0); 10]).unwrap();
    let mut want = [200.0; 10];
    want[0] = 1_002_600.0;
    want[9] = 2600.0;
    for (k, w) in want.iter().enumerate() {
        assert!((h[(k, k)] - w).abs() < 1e-6 * w, "diag {k}: {}", h[(k, k)]);
    }
}

#[test]
fn relative_only_graph_has_rank_n_minus_one() {
    let edges: Vec<(u64, u64, f64, f64)> = (0..4).map(|k| (k, k + 1, 1.0, 0.1)).collect();
    let free = line_graph(5, &edges, None);
    let h = information_matrix(&free, &[Line1(0.0); 5]).unwrap();
    assert_eq!(h.rank(1e-9 * h.norm()), 4);
    assert_eq!(
        optimize(&free, &[Line1(0.0); 5], &LmOptions::default()).unwrap_err(),
        GraphError::NoGauge
    );
    let anchored = line_graph(5, &edges, Some(1.0));
    let h = information_matrix(&anchored, &[Line1(0.0); 5]).unwrap();
    assert_eq!(h.rank(1e-9 * h.norm()), 5);
}

#[test]
fn disconnected_graph_is_a_typed_error() {
    let g = line_graph(4, &[(0, 1, 1.0, 0.1), (2, 3, 1.0, 0.1)], Some(1e-3));
    let err = optimize(&g, &[Line1(0.0); 4], &LmOptions::default()).unwrap_err();
    assert_eq!(err, GraphError::Disconnected { components: 2, example: 2 });
    let err = chordal_initialization::<Pose2, 3, 2>(&PoseGraph2::new()).unwrap_err();
    assert_eq!(err, GraphError::Empty);
}

// ---------------------------------------------------------------- Jacobians

fn numeric_jacobian<G: PoseVariable<D>, const D: usize>(
    f: impl Fn(&G) -> SVector<f64, D>,
    at: &G,
) -> SMatrix<f64, D, D> {
    let mut j = SMatrix::<f64, D, D>::zeros();
    let h = 1e-6;
    for k in 0..D {
        let mut d = SVector::<f64, D>::zeros();
        d[k] = h;
        let plus = f(&at.retract(&d));
        d[k] = -h;
        let minus = f(&at.retract(&d));
        j.set_column(k, &((plus - minus) / (2.0 * h)));
    }
    j
}

fn check_between_jacobians<G: PoseVariable<D>, const D: usize>(ti: G, tj: G, z: G) {
    let (_, ji, jj) = super::lie::between_residual(&ti, &tj, &z);
    let ni = numeric_jacobian(|t: &G| z.inverse().compose(&t.between(&tj)).log(), &ti);
    let nj = numeric_jacobian(|t: &G| z.inverse().compose(&ti.between(t)).log(), &tj);
    assert!((ji - ni).abs().max() < 1e-6, "J_i {ji} vs {ni}");
    assert!((jj - nj).abs().max() < 1e-6, "J_j {jj} vs {nj}");
}

fn pose3(v: &[f64]) -> Pose3 {
    se3::exp(&Vector6::from_column_slice(v))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn se2_between_jacobians_match_finite_differences(v in proptest::collection::vec(-2.0f64..2.0, 9)) {
        check_between_jacobians(Pose2::new(v[0], v[1], v[2]), Pose2::new(v[3], v[4], v[5]), Pose2::new(v[6], v[7], v[8] * 0.5));
    }

    #[test]
    fn se3_between_jacobians_match_finite_differences(v in proptest::collection::vec(-1.0f64..1.0, 18)) {
        check_between_jacobians(pose3(&v[0..6]), pose3(&v[6..12]), pose3(&v[12..18]));
    }

    #[test]
    fn chordal_gradient_matches_finite_differences(v in proptest::collection::vec(-1.0f64..1.0, 18)) {
        let (ti, tj, z) = (pose3(&v[0..6]), pose3(&v[6..12]), pose3(&v[12..18]));
        let w = IsotropicWeights { kappa: 2.0, tau: 3.0 };
        let terms = Pose3::chordal_terms(&ti, &tj, &z, &w);
        prop_assert!((terms.chi2 - 2.0 * Pose3::chordal_cost(&ti, &tj, &z, &w)).abs() < 1e-9);
        for k in 0..6 {
            let h = 1e-6;
            let d = Vector6::ith(k, h);
            let num_i = (Pose3::chordal_cost(&ti.retract(&d), &tj, &z, &w) - Pose3::chordal_cost(&ti.retract(&-d), &tj, &z, &w)) / (2.0 * h);
            let num_j = (Pose3::chordal_cost(&ti, &tj.retract(&d), &z, &w) - Pose3::chordal_cost(&ti, &tj.retract(&-d), &z, &w)) / (2.0 * h);
            // ∂F/∂δ = ½ ∂χ²/∂δ = g.
            prop_assert!((num_i - terms.g_i[k]).abs() < 1e-5, "i {k}: {num_i} vs {}", terms.g_i[k]);
            prop_assert!((num_j - terms.g_j[k]).abs() < 1e-5, "j {k}: {num_j} vs {}", terms.g_j[k]);
        }
        let (a, b, c) = (Pose2::new(v[0], v[1], v[2] * 3.0), Pose2::new(v[3], v[4], v[5] * 3.0), Pose2::new(v[6], v[7], v[8] * 3.0));
        let t2 = Pose2::chordal_terms(&a, &b, &c, &w);
        for k in 0..3 {
            let h = 1e-6;
            let d = SVector::<f64, 3>::ith(k, h);
            let num = (Pose2::chordal_cost(&a, &b.retract(&d), &c, &w) - Pose2::chordal_cost(&a, &b.retract(&-d), &c, &w)) / (2.0 * h);
            prop_assert!((num - t2.g_j[k]).abs() < 1e-5);
            let num = (Pose2::chordal_cost(&a.retract(&d), &b, &c, &w) - Pose2::chordal_cost(&a.retract(&-d), &b, &c, &w)) / (2.0 * h);
            prop_assert!((num - t2.g_i[k]).abs() < 1e-5);
        }
    }

    #[test]
    fn g2o_round_trip_is_lossless(v in proptest::collection::vec(-3.0f64..3.0, 12), info in proptest::collection::vec(0.5f64..4.0, 6)) {
        let mut g = PoseGraph3::new();
        g.add_variable(7).unwrap();
        g.add_variable(9).unwrap();
        let mut m = SMatrix::<f64, 6, 6>::from_diagonal(&Vector6::from_column_slice(&info));
        m[(0, 4)] = 0.1; m[(4, 0)] = 0.1;
        let z = pose3(&[v[0], v[1], v[2], v[3] * 0.3, v[4] * 0.3, v[5] * 0.3]);
        g.add_between(7, 9, z, Information::new(m).unwrap(), EdgeKind::Loop).unwrap();
        let values = vec![Pose3::identity(), pose3(&[v[6], v[7], v[8], v[9] * 0.3, v[10] * 0.3, v[11] * 0.3])];
        let text = write_g2o(&g, &values);
        let G2oGraph::Spatial(back) = parse_g2o(&text).unwrap() else { panic!("dimension") };
        prop_assert_eq!(back.vertices.len(), 2);
        let (dr, dt) = se3::pose_error(&back.vertices[1].1, &values[1]);
        prop_assert!(dr < 1e-12 && dt < 1e-12);
        prop_assert!((back.edges[0].information.matrix() - m).abs().max() == 0.0);
        prop_assert_eq!(back.fixed.clone(), Vec::<u64>::new());
        let (dr, dt) = se3::pose_error(&back.edges[0].measured, &z);
        prop_assert!(dr < 1e-12 && dt < 1e-12);
    }
}

// ---------------------------------------------------------------- g2o parsing

#[test]
fn parse_errors_carry_line_numbers() {
    let bad = "VERTEX_SE2 0 0 0 0\n\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n";
    assert_eq!(
        parse_g2o(bad).unwrap_err(),
        G2oError::FieldCount { line: 3, tag: "EDGE_SE2".into(), expected: 11, found: 10 }
    );
    let nan = "VERTEX_SE2 0 0 zero 0\n";
    assert!(matches!(parse_g2o(nan).unwrap_err(), G2oError::BadNumber { line: 1, field: 3, .. }));
    let mixed = "VERTEX_SE2 0 0 0 0\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 1\n";
    assert_eq!(parse_g2o(mixed).unwrap_err(), G2oError::MixedDimensions { line: 2 });
    assert!(matches!(
        parse_g2o("VERTEX_XY 0 1 2\n").unwrap_err(),
        G2oError::UnsupportedTag { line: 1, .. }
    ));
    // No positive eigenvalue: nothing to project to.
    let zero = "EDGE_SE2 0 1 1 0 0 0 0 0 0 0 0\n";
    assert!(matches!(parse_g2o(zero).unwrap_err(), G2oError::Graph { line: 1, .. }));
    let negative = "EDGE_SE2 0 1 1 0 0 -1 0 0 -1 0 -1\n";
    assert!(matches!(parse_g2o(negative).unwrap_err(), G2oError::Graph { line: 1, .. }));
    let bad_q = "VERTEX_SE3:QUAT 1 0 0 0 0 0 0 0\n";
    assert_eq!(parse_g2o(bad_q).unwrap_err(), G2oError::BadQuaternion { line: 1 });
}

#[test]
fn nearest_spd_clamps_only_the_negative_eigenvalues() {
    // [[1, 5], [5, 1]] has eigenvalues 6 (along (1, 1)) and −4 (along (1, −1)); the nearest SPD
    // matrix in the Frobenius norm keeps the first and floors the second: ≈ 3·[[1, 1], [1, 1]].
    let m = SMatrix::<f64, 2, 2>::new(1.0, 5.0, 5.0, 1.0);
    let p = *Information::nearest_spd(m).unwrap().matrix();
    let expected = SMatrix::<f64, 2, 2>::new(3.0, 3.0, 3.0, 3.0);
    assert!((p - expected).abs().max() < 1e-7, "{p}");
    assert!(p.cholesky().is_some());
    // An SPD matrix is its own projection.
    let spd = SMatrix::<f64, 3, 3>::new(4.0, 1.0, 0.0, 1.0, 3.0, 0.5, 0.0, 0.5, 2.0);
    assert!((*Information::nearest_spd(spd).unwrap().matrix() - spd).abs().max() < 1e-12);
}

proptest! {
    /// The projection is SPD and no farther from the input than the identity-scaled candidate
    /// with the same top eigenvalue (a sanity bound on "nearest").
    #[test]
    fn nearest_spd_is_spd_and_close(v in proptest::collection::vec(-10.0f64..10.0, 6)) {
        let m = SMatrix::<f64, 3, 3>::new(v[0], v[1], v[2], v[1], v[3], v[4], v[2], v[4], v[5]);
        let top = m.symmetric_eigen().eigenvalues.max();
        prop_assume!(top > 1e-3);
        let p = *Information::nearest_spd(m).unwrap().matrix();
        prop_assert!(p.cholesky().is_some());
        prop_assert!((p - p.transpose()).abs().max() < 1e-9 * top.max(1.0));
        let scaled = SMatrix::<f64, 3, 3>::identity() * top;
        prop_assert!((p - m).norm() <= (scaled - m).norm() + 1e-9);
    }
}

/// An SE(2) file whose loop closure has an indefinite information matrix (translation–rotation
/// coupling 5 with unit diagonal) but SPD diagonal blocks, as published benchmark files do.
const INDEFINITE_LOOP: &str = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n\
    EDGE_SE2 0 1 1 0 0 100 0 0 100 0 100\nEDGE_SE2 1 2 1 0 0 100 0 0 100 0 100\n\
    EDGE_SE2 0 2 2.1 0 0 1 0 5 1 0 1\n";

#[test]
fn a_file_with_an_indefinite_information_matrix_is_repaired_and_solved() {
    let G2oGraph::Planar(file) = parse_g2o(INDEFINITE_LOOP).unwrap() else { panic!("dimension") };
    assert_eq!(file.repaired(), 1);
    assert!(file.edges[2].information.matrix().cholesky().is_some());
    // Isotropic weights read the file's diagonal blocks, like SE-Sync: κ = I33 = 1, τ = 2 /
    // tr(I_tt⁻¹) = 1 — not the projection's blocks.
    let mut iso = file.clone();
    assert_eq!(iso.read_diagonal_blocks_of_repaired(), 0);
    let w = Pose2::isotropic_weights(iso.edges[2].information.matrix());
    assert!((w.kappa - 1.0).abs() < 1e-12 && (w.tau - 1.0).abs() < 1e-12, "{w:?}");
    let projected = Pose2::isotropic_weights(file.edges[2].information.matrix());
    assert!((projected.kappa - 1.0).abs() > 0.1, "the projection changes the blocks");

    let path = std::env::temp_dir().join(format!("lifemap-indefinite-{}.g2o", std::process::id()));
    std::fs::write(&path, INDEFINITE_LOOP).unwrap();
    for weights in [WeightMode::File, WeightMode::Isotropic] {
        let mut opts = OptimizeOptions::new(&path);
        opts.weights = weights;
        let mut out = Vec::new();
        let summary = optimize_command(&opts, &mut out).unwrap();
        assert_eq!(summary.repaired_information, 1);
        assert!(summary.cost.is_finite() && summary.sesync_objective.is_finite());
        let text = String::from_utf8(out).unwrap();
        assert!(text.contains("note: 1 information matrices are not symmetric positive definite"));
    }
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn edges_only_file_starts_on_the_odometry_chain_and_fix_sets_the_gauge() {
    let text = "# comment\nEDGE_SE2 0 1 1 0 1.5707963267948966 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\nEDGE_SE2 0 2 1 1 1.5707963267948966 1 0 0 1 0 1\nFIX 1\n";
    let G2oGraph::Planar(file) = parse_g2o(text).unwrap() else { panic!("dimension") };
    let (graph, init) = file.to_problem(1e-3).unwrap();
    assert_eq!(graph.len(), 3);
    assert!((init[2].x - 1.0).abs() < 1e-12 && (init[2].y - 1.0).abs() < 1e-12);
    assert_eq!(graph.priors()[0].var, 1);
    assert_eq!(graph.between_factors()[2].kind, EdgeKind::Loop);
    let sol = optimize(&graph, &init, &LmOptions::default()).unwrap();
    assert!(sol.cost < 1e-12);
}

// ---------------------------------------------------------------- robust / DCS

/// A noiseless planar square loop driven around 3 times, plus one false loop closure.
fn square_with_false_loop() -> (PoseGraph2, Vec<Pose2>, usize) {
    let mut g = PoseGraph2::new();
    let n = 12u64;
    let step = Pose2::new(1.0, 0.0, std::f64::consts::FRAC_PI_2);
    let info = Information::from_sigmas(&[0.05, 0.05, 0.01]).unwrap();
    for id in 0..n {
        g.add_variable(id).unwrap();
    }
    for id in 0..n - 1 {
        g.add_between(id, id + 1, step, info, EdgeKind::Odometry).unwrap();
    }
    for id in 0..n - 4 {
        g.add_between(id, id + 4, Pose2::identity(), info, EdgeKind::Loop).unwrap();
    }
    let false_loop = g.add_between(1, 7, Pose2::new(0.3, 2.0, 1.0), info, EdgeKind::Loop).unwrap();
    g.add_prior(0, Pose2::identity(), Information::isotropic(1e-3).unwrap()).unwrap();
    let mut init = vec![Pose2::identity()];
    for k in 1..n as usize {
        init.push(init[k - 1].compose(&step));
    }
    (g, init, false_loop)
}

#[test]
fn dcs_down_weights_only_the_false_loop() {
    let (g, init, false_loop) = square_with_false_loop();
    let plain = optimize(&g, &init, &LmOptions::default()).unwrap();
    let tallest = plain.factors.iter().max_by(|a, b| a.chi2.total_cmp(&b.chi2)).unwrap();
    assert_eq!(tallest.factor, false_loop, "the false loop is the tall red bar");
    let options = LmOptions { loop_kernel: RobustKernel::Dcs(1.0), ..LmOptions::default() };
    let robust = optimize(&g, &init, &options).unwrap();
    let flagged: Vec<usize> = robust.down_weighted_loops().map(|f| f.factor).collect();
    assert_eq!(flagged, vec![false_loop]);
    // With the outlier neutralised, the true loop closures are satisfied again.
    let worst_inlier = robust
        .factors
        .iter()
        .filter(|f| f.factor != false_loop)
        .map(|f| f.chi2)
        .fold(0.0, f64::max);
    assert!(worst_inlier < 1e-3, "{worst_inlier}");
    let cauchy = LmOptions { loop_kernel: RobustKernel::Cauchy(1.0), ..LmOptions::default() };
    let c = optimize(&g, &init, &cauchy).unwrap();
    assert!(c.factors[false_loop].robust_weight < 0.01);
}

// ---------------------------------------------------------------- chordal initialisation

#[test]
fn chordal_initialisation_is_exact_on_noiseless_3d_graph() {
    let truth: Vec<Pose3> = (0..8)
        .map(|k| {
            let a = k as f64;
            pose3(&[a.cos() * 3.0, a.sin() * 2.0, 0.3 * a, 0.2 * a, -0.4 * a.sin(), 0.9 * a])
        })
        .collect();
    let mut g = PoseGraph3::new();
    for k in 0..8 {
        g.add_variable(k).unwrap();
    }
    let info = Information::from_sigmas(&[0.1, 0.1, 0.1, 0.02, 0.02, 0.02]).unwrap();
    for (a, b) in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 7), (7, 0), (2, 6), (1, 5)] {
        let z = truth[a].inverse() * truth[b];
        let kind = if b == a + 1 { EdgeKind::Odometry } else { EdgeKind::Loop };
        g.add_between(a as u64, b as u64, z, info, kind).unwrap();
    }
    g.add_prior(0, truth[0], Information::isotropic(1e-3).unwrap()).unwrap();
    let init = chordal_initialization::<Pose3, 6, 3>(&g).unwrap();
    for (e, t) in init.iter().zip(&truth) {
        let (dr, dt) = se3::pose_error(e, t);
        assert!(dr < 1e-9 && dt < 1e-9, "{dr} {dt}");
    }
    let _ = Vector3::<f64>::zeros();
}

// ---------------------------------------------------------------- real data

fn check_dataset(name: &str, gtsam_cost: f64, gtsam_f: f64, certified: bool) -> f64 {
    let path = data_dir().join(format!("{name}.g2o"));
    let mut sink = Vec::new();
    let mut opts = OptimizeOptions::new(&path);
    let file = optimize_command(&opts, &mut sink).unwrap();
    assert!(
        file.cost <= gtsam_cost * (1.0 + 1e-4),
        "{name}: cost {} vs GTSAM {gtsam_cost}",
        file.cost
    );
    let log = String::from_utf8(sink).unwrap();
    assert!(log.lines().count() > 0 && log.lines().all(|l| l.starts_with("iteration")), "{log}");
    assert!(file.cost.is_finite() && file.sesync_objective.is_finite());
    opts.weights = WeightMode::Isotropic;
    let iso = optimize_command(&opts, &mut Vec::new()).unwrap();
    let rel = (iso.sesync_objective - gtsam_f) / gtsam_f;
    if certified {
        assert!(rel.abs() < 2e-4, "{name}: F {} vs {gtsam_f}", iso.sesync_objective);
    } else {
        assert!(rel < 2e-4, "{name}: F {} vs {gtsam_f}", iso.sesync_objective);
    }
    iso.sesync_objective
}

/// F against SE-Sync's published certified optimum (Rosen et al. 2019, Tables 1–2): within
/// 2e-4 relative, or equal to it at the digits the table prints (parking-garage's 1.263 has
/// four: its F = 1.262524 — GTSAM's too — is 3.8e-4 below the printed figure and rounds to it).
fn assert_matches_published(name: &str, f: f64, published: f64) {
    let rel = (f - published) / published;
    let decimals = format!("{published}").split_once('.').map_or(0, |(_, d)| d.len()) as i32;
    let scale = 10f64.powi(decimals);
    let rounds_to = (f * scale).round() / scale == published;
    assert!(
        rel.abs() < 2e-4 || rounds_to,
        "{name}: F {f} vs the certified optimum {published} ({rel:.1e} relative)"
    );
}

/// Every other set of `../shared/data/posegraph/` that ANCHORS.md lists: the file-weight cost
/// no higher than GTSAM's, and F at SE-Sync's certified optimum where SE-Sync certifies one.
#[test]
fn real_larger_sets_meet_gtsam_and_the_certified_optimum() {
    let small = ["tinyGrid3D", "smallGrid3D", "CSAIL", "intel", "MIT"];
    for a in cli::GTSAM_ANCHORS {
        let f = if small.contains(&a.name) {
            if a.certified_f.is_none() {
                continue;
            }
            // Tested above against GTSAM; here against the published optimum.
            let mut opts = OptimizeOptions::new(data_dir().join(format!("{}.g2o", a.name)));
            opts.weights = WeightMode::Isotropic;
            optimize_command(&opts, &mut Vec::new()).unwrap().sesync_objective
        } else {
            check_dataset(a.name, a.file_cost, a.isotropic_f, a.certified_f.is_some())
        };
        if let Some(published) = a.certified_f {
            assert_matches_published(a.name, f, published);
        }
    }
}

#[test]
fn real_tiny_grid_3d() {
    check_dataset("tinyGrid3D", 9.31391, 18.5201, false);
}

#[test]
fn real_small_grid_3d() {
    check_dataset("smallGrid3D", 517.925, 1025.5, false);
}

#[test]
fn real_csail() {
    check_dataset("CSAIL", 20.2754, 31.7037, true);
}

#[test]
fn real_intel() {
    check_dataset("intel", 22.5021, 52.3482, true);
}

#[test]
fn real_mit() {
    check_dataset("MIT", 385.121, 1300.34, false);
}

/// The geodesic warm start of `--weights isotropic` must still end at F's own minimum: on
/// smallGrid3D, whose isotropic-geodesic optimum is ~1e-4 above F's, it matches LM on F alone.
#[test]
fn chordal_warm_start_reaches_the_same_f() {
    let G2oGraph::Spatial(file) = read_g2o(&data_dir().join("smallGrid3D.g2o")).unwrap() else {
        panic!("smallGrid3D is 3-D");
    };
    let (graph, _) = file.to_problem(1e-3).unwrap();
    let initial = chordal_initialization::<_, 6, 3>(&graph).unwrap();
    let solve = |warm: Option<f64>| {
        let options = LmOptions {
            cost_model: CostModel::Chordal,
            chordal_warm_start: warm,
            ..LmOptions::default()
        };
        optimize(&graph, &initial, &options).unwrap()
    };
    let (cold, warm) = (solve(None), solve(LmOptions::default().chordal_warm_start));
    assert!(warm.converged && cold.converged);
    assert!((warm.cost - cold.cost).abs() < 1e-7 * cold.cost, "{} vs {}", warm.cost, cold.cost);
    let warm_start = warm.history.iter().filter(|h| h.cost_model != CostModel::Chordal).count();
    assert!(warm_start > 1 && warm.history.last().unwrap().cost_model == CostModel::Chordal);
}
