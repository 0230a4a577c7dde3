//! `lifemap bench pnp`: a JSON problem runner (identical files can be fed to PoseLib / OpenCV for
//! a side-by-side) and a runner over the ANCHORS.md problems that reports wall time and success per
//! cell. Output of the runner, one JSON line per problem:
//! `{"pose": {"position": [...], "orientation": [qx,qy,qz,qw]} | null, "inliers": [...], "us": µs}`,
//! the pose being `T_world←camera`.

use std::time::Instant;

use nalgebra::{Point2, Point3};
use serde::Serialize;

use crate::bench::thread_cpu_ns;
use crate::estimation::problems::{
    PnpProblem, PnpProblemSet, PoseJson, anchors_camera, generate_pnp_problems,
};
use crate::estimation::{AbsolutePoseOptions, EstimationError, RobustLoss, estimate_absolute_pose};
use crate::geometry::se3;

#[derive(Debug, Serialize)]
struct PnpResultLine {
    pose: Option<PoseJson>,
    inliers: Vec<usize>,
    us: f64,
}

/// Solve every problem of a problem file; one JSON line per problem (`pose: null` when no pose
/// was found). Errors only for a malformed file.
pub fn run_pnp_problems(json: &str) -> anyhow::Result<Vec<String>> {
    let set: PnpProblemSet = serde_json::from_str(json)?;
    if !(set.threshold_px > 0.0 && set.threshold_px.is_finite()) {
        anyhow::bail!(EstimationError::InvalidInput(format!(
            "threshold_px must be positive, got {}",
            set.threshold_px
        )));
    }
    let options = options_for(set.threshold_px);
    let mut lines = Vec::with_capacity(set.problems.len());
    for problem in &set.problems {
        let (points, pixels) = to_points(problem);
        let start = Instant::now();
        let result = estimate_absolute_pose(&set.camera, &points, &pixels, &options);
        let us = start.elapsed().as_secs_f64() * 1e6;
        let line = match result {
            Ok(est) => PnpResultLine {
                pose: Some(PoseJson::from_pose(&est.t_world_camera)),
                inliers: est.inlier_indices(),
                us,
            },
            Err(EstimationError::NoModel | EstimationError::TooFewCorrespondences { .. }) => {
                PnpResultLine { pose: None, inliers: vec![], us }
            }
            Err(e) => return Err(e.into()),
        };
        lines.push(serde_json::to_string(&line)?);
    }
    Ok(lines)
}

fn options_for(threshold_px: f64) -> AbsolutePoseOptions {
    let mut o = AbsolutePoseOptions::default();
    o.ransac.threshold = threshold_px;
    o.refine.loss = RobustLoss::Cauchy(0.5 * threshold_px);
    o
}

fn to_points(p: &PnpProblem) -> (Vec<Point3<f64>>, Vec<Point2<f64>>) {
    (
        p.points.iter().map(|q| Point3::new(q[0], q[1], q[2])).collect(),
        p.pixels.iter().map(|q| Point2::new(q[0], q[1])).collect(),
    )
}

/// One cell of the ANCHORS.md table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PnpBenchCell {
    pub n: usize,
    pub outlier_ratio: f64,
    pub problems: usize,
    pub median_ms: f64,
    pub mean_ms: f64,
    /// Median thread-CPU time (ms): unlike wall time it does not count time the thread spent
    /// preempted, so it is the fairer reading on a shared machine. `None` off 64-bit Linux.
    pub median_cpu_ms: Option<f64>,
    /// Rotation error < 1° and centre error < 10 cm.
    pub success_pct: f64,
    pub median_rot_err_deg: f64,
    pub median_centre_err_m: f64,
    pub median_iterations: f64,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 { v[m] } else { 0.5 * (v[m - 1] + v[m]) }
}

/// Default benchmark options: the library defaults (τ = 4 px, P = 0.99, adaptive budget ≤ 10 000,
/// LO on, Cauchy(τ/2) final refinement, covariance on).
pub fn default_bench_options() -> AbsolutePoseOptions {
    options_for(4.0)
}

/// Run one cell (`problems` random problems, fixed seed) and time each estimation.
pub fn pnp_bench_cell(
    n: usize,
    outlier_ratio: f64,
    problems: usize,
    seed: u64,
    options: &AbsolutePoseOptions,
) -> PnpBenchCell {
    let camera = anchors_camera();
    let set = generate_pnp_problems(&camera, n, outlier_ratio, 1.0, problems, seed);
    let (mut ms, mut cpu_ms, mut rot, mut centre, mut iters) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut ok = 0usize;
    for p in &set.problems {
        let (points, pixels) = to_points(p);
        let cpu_start = thread_cpu_ns();
        let start = Instant::now();
        let result = estimate_absolute_pose(&camera, &points, &pixels, options);
        ms.push(start.elapsed().as_secs_f64() * 1e3);
        if let (Some(a), Some(b)) = (cpu_start, thread_cpu_ns()) {
            cpu_ms.push(b.saturating_sub(a) as f64 * 1e-6);
        }
        let Some(truth) = p.truth.map(|t| t.to_pose()) else {
            continue;
        };
        match result {
            Ok(est) => {
                let (dr, _) = se3::pose_error(&est.t_world_camera, &truth);
                let dc = (est.t_world_camera.translation.vector - truth.translation.vector).norm();
                if dr.to_degrees() < 1.0 && dc < 0.1 {
                    ok += 1;
                }
                rot.push(dr.to_degrees());
                centre.push(dc);
                iters.push(est.iterations as f64);
            }
            Err(_) => {
                rot.push(180.0);
                centre.push(f64::INFINITY);
            }
        }
    }
    let mean_ms = ms.iter().sum::<f64>() / ms.len().max(1) as f64;
    PnpBenchCell {
        n,
        outlier_ratio,
        problems,
        median_ms: median(&mut ms),
        mean_ms,
        median_cpu_ms: (!cpu_ms.is_empty()).then(|| median(&mut cpu_ms)),
        success_pct: 100.0 * ok as f64 / problems.max(1) as f64,
        median_rot_err_deg: median(&mut rot),
        median_centre_err_m: median(&mut centre),
        median_iterations: median(&mut iters),
    }
}

/// The nine ANCHORS.md cells: n ∈ {100, 500, 1000} × outliers ∈ {0, 50, 80 %}.
pub fn pnp_benchmark(
    problems_per_cell: usize,
    seed: u64,
    options: &AbsolutePoseOptions,
) -> Vec<PnpBenchCell> {
    let mut cells = Vec::new();
    for &n in &[100, 500, 1000] {
        for &o in &[0.0, 0.5, 0.8] {
            cells.push(pnp_bench_cell(
                n,
                o,
                problems_per_cell,
                seed ^ (n as u64 * 31 + (o * 10.0) as u64),
                options,
            ));
        }
    }
    cells
}

/// A Markdown table of cells, with the PoseLib (min_iterations 100) column of ANCHORS.md.
pub fn format_pnp_table(cells: &[PnpBenchCell]) -> String {
    let poselib = |n: usize, o: f64| -> &'static str {
        match (n, (o * 100.0).round() as u32) {
            (100, 0) => "0.39",
            (100, 50) => "0.33",
            (100, 80) => "2.70",
            (500, 0) => "1.60",
            (500, 50) => "1.21",
            (500, 80) => "12.6",
            (1000, 0) => "3.38",
            (1000, 50) => "2.47",
            (1000, 80) => "23.8",
            _ => "-",
        }
    };
    let mut s = String::from(
        "| n | outliers | lifemap median ms | CPU median ms | mean ms | success % | median rot ° | median centre m | median iters | PoseLib ms |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for c in cells {
        s += &format!(
            "| {} | {:.0} % | {:.3} | {} | {:.3} | {:.1} | {:.4} | {:.4} | {:.0} | {} |\n",
            c.n,
            c.outlier_ratio * 100.0,
            c.median_ms,
            c.median_cpu_ms.map_or("-".to_string(), |v| format!("{v:.3}")),
            c.mean_ms,
            c.success_pct,
            c.median_rot_err_deg,
            c.median_centre_err_m,
            c.median_iterations,
            poselib(c.n, c.outlier_ratio)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_runner_solves_generated_problems() {
        let cam = anchors_camera();
        let set = generate_pnp_problems(&cam, 60, 0.5, 1.0, 3, 9);
        let json = serde_json::to_string(&set).unwrap();
        let lines = run_pnp_problems(&json).unwrap();
        assert_eq!(lines.len(), 3);
        for (line, p) in lines.iter().zip(&set.problems) {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            let pose: PoseJson = serde_json::from_value(v["pose"].clone()).unwrap();
            let (dr, _) = se3::pose_error(&pose.to_pose(), &p.truth.unwrap().to_pose());
            assert!(dr.to_degrees() < 1.0, "{line}");
            let inliers = v["inliers"].as_array().unwrap().len();
            assert!((28..=34).contains(&inliers), "{inliers}");
            assert!(v["us"].as_f64().unwrap() > 0.0);
        }
    }

    #[test]
    fn json_runner_reports_bad_files_and_unsolvable_problems() {
        assert!(run_pnp_problems("{").is_err());
        let json = r#"{"camera": {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480},
            "problems": [{"points": [[0,0,5],[1,0,5]], "pixels": [[320,240],[420,240]]}]}"#;
        let lines = run_pnp_problems(json).unwrap();
        assert_eq!(lines.len(), 1);
        let v: serde_json::Value = serde_json::from_str(&lines[0]).unwrap();
        assert!(v["pose"].is_null() && v["inliers"].as_array().unwrap().is_empty(), "{}", lines[0]);
        let mismatched = r#"{"camera": {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480},
            "problems": [{"points": [[0,0,5]], "pixels": []}]}"#;
        assert!(run_pnp_problems(mismatched).is_err());
    }
}
