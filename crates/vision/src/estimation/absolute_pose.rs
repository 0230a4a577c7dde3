//! Absolute pose (PnP) as an [`Estimator`], and the one-call relocalization verifier
//! [`estimate_absolute_pose`].
//!
//! Residual space: **undistorted pixels**. Raw pixels are undistorted once
//! ([`Camera::undistort`]) into normalised coordinates `(x̄, ȳ)`; the residual of world point `X`
//! under `T_camera←world` is `(fx (X_c.x/X_c.z − x̄), fy (X_c.y/X_c.z − ȳ))`. This avoids
//! evaluating the distortion model in the inner loops; for the moderate distortion of robot
//! cameras the local pixel scale differs from the raw one by the distortion Jacobian (a few %),
//! which is inside the slack of a 4 px threshold. For a pinhole camera it is exactly the raw
//! reprojection error.

use nalgebra::{Matrix6, Point2, Point3, Vector3};

use super::error::EstimationError;
use super::estimator::Estimator;
use super::loss::RobustLoss;
use super::p3p::p3p;
use super::ransac::{Ransac, RansacOptions};
use super::refine::{RefineOptions, RefineReport, pose_covariance, refine_pose};
use lifemap_geometry::geometry::{Camera, Pose};

/// 2-D–3-D correspondences prepared for PnP. The model is `T_camera←world`.
#[derive(Debug, Clone)]
pub struct AbsolutePoseEstimator {
    pub(crate) points: Vec<Point3<f64>>,
    pub(crate) normalized: Vec<Point2<f64>>,
    bearings: Vec<Vector3<f64>>,
    pub(crate) fx: f64,
    pub(crate) fy: f64,
    /// Local optimisation's LM ([`Estimator::local_optimization`]); its loss is always MSAC's
    /// truncated loss at the loop's threshold, whatever `local.loss` says.
    pub local: RefineOptions,
    /// `0..n`, the index set of local optimisation.
    all: Vec<usize>,
}

/// LO's LM. LO only has to move a minimal-sample model close enough that the inlier set is the
/// right one — the final refinement converges it — so it stops at a 1e-6 relative cost
/// decrease instead of polishing to the final refinement's tolerance.
pub fn default_local_refinement() -> RefineOptions {
    RefineOptions {
        loss: RobustLoss::Truncated(1.0),
        max_iterations: 10,
        cost_tolerance: 1e-6,
        ..RefineOptions::default()
    }
}

impl AbsolutePoseEstimator {
    /// `points_world[i]` is observed at raw pixel `pixels[i]`.
    pub fn new(
        camera: &Camera,
        points_world: &[Point3<f64>],
        pixels: &[Point2<f64>],
    ) -> Result<Self, EstimationError> {
        if points_world.len() != pixels.len() {
            return Err(EstimationError::LengthMismatch {
                points: points_world.len(),
                pixels: pixels.len(),
            });
        }
        if !(camera.fx > 0.0 && camera.fy > 0.0 && camera.fx.is_finite() && camera.fy.is_finite()) {
            return Err(EstimationError::InvalidInput(
                "focal lengths must be positive and finite".into(),
            ));
        }
        let finite = points_world.iter().all(|p| p.coords.iter().all(|v| v.is_finite()))
            && pixels.iter().all(|p| p.x.is_finite() && p.y.is_finite());
        if !finite {
            return Err(EstimationError::InvalidInput("non-finite point or pixel".into()));
        }
        let normalized: Vec<Point2<f64>> =
            pixels.iter().map(|p| camera.undistort(p.x, p.y)).collect();
        let bearings = normalized.iter().map(|n| Vector3::new(n.x, n.y, 1.0).normalize()).collect();
        Ok(AbsolutePoseEstimator {
            points: points_world.to_vec(),
            normalized,
            bearings,
            fx: camera.fx,
            fy: camera.fy,
            local: default_local_refinement(),
            all: (0..points_world.len()).collect(),
        })
    }

    /// Reprojection residual in undistorted pixels; `None` behind the camera.
    #[inline]
    pub(crate) fn residual(
        &self,
        rot: &nalgebra::Matrix3<f64>,
        t: &Vector3<f64>,
        i: usize,
    ) -> Option<(f64, f64, Vector3<f64>)> {
        let pc = rot * self.points[i].coords + t;
        if pc.z <= 1e-9 {
            return None;
        }
        let iz = 1.0 / pc.z;
        let n = self.normalized[i];
        Some((self.fx * (pc.x * iz - n.x), self.fy * (pc.y * iz - n.y), pc))
    }
}

impl Estimator for AbsolutePoseEstimator {
    type Model = Pose;
    const SAMPLE_SIZE: usize = 3;

    fn num_data(&self) -> usize {
        self.points.len()
    }

    fn solve_minimal(&self, s: &[usize], out: &mut Vec<Pose>) {
        let y = [self.bearings[s[0]], self.bearings[s[1]], self.bearings[s[2]]];
        let x = [self.points[s[0]], self.points[s[1]], self.points[s[2]]];
        p3p(&y, &x, out);
    }

    fn residual_sq(&self, model: &Pose, i: usize) -> f64 {
        let rot = model.rotation.to_rotation_matrix().into_inner();
        match self.residual(&rot, &model.translation.vector, i) {
            Some((dx, dy, _)) => dx * dx + dy * dy,
            None => f64::INFINITY,
        }
    }

    fn msac_score(&self, model: &Pose, threshold_sq: f64, give_up: f64) -> f64 {
        let rot = model.rotation.to_rotation_matrix().into_inner();
        let t = model.translation.vector;
        let mut score = 0.0;
        for i in 0..self.points.len() {
            let s = match self.residual(&rot, &t, i) {
                Some((dx, dy, _)) => dx * dx + dy * dy,
                None => threshold_sq,
            };
            score += s.min(threshold_sq);
            if score > give_up {
                return score;
            }
        }
        score
    }

    fn collect_inliers(&self, model: &Pose, threshold_sq: f64, out: &mut Vec<usize>) {
        let rot = model.rotation.to_rotation_matrix().into_inner();
        let t = model.translation.vector;
        out.clear();
        out.extend((0..self.points.len()).filter(|&i| {
            self.residual(&rot, &t, i).is_some_and(|(dx, dy, _)| dx * dx + dy * dy < threshold_sq)
        }));
    }

    /// LM on MSAC's own cost `Σ min(r², τ²)` over **all** correspondences (the truncated loss):
    /// its cost *is* the MSAC score, so one LM run replaces the classic "least squares on the
    /// inliers, re-collect, repeat" rounds — a point drifting inside τ during the iterations
    /// joins at once, one leaving it stops pulling — and its final cost is the refined score
    /// without another pass. Outliers cost a residual each, no Jacobian.
    fn local_optimization(
        &self,
        model: &Pose,
        score: f64,
        threshold_sq: f64,
    ) -> Option<(Pose, f64)> {
        if self.points.len() < 4 {
            return None;
        }
        let opts = RefineOptions { loss: RobustLoss::Truncated(threshold_sq.sqrt()), ..self.local };
        let report = refine_pose(self, &self.all, model, &opts);
        (report.final_cost < score).then_some((report.pose, report.final_cost))
    }
}

/// Options of [`estimate_absolute_pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct AbsolutePoseOptions {
    /// `threshold` is in (undistorted) pixels.
    pub ransac: RansacOptions,
    /// Final refinement on the RANSAC inliers (default: Cauchy with scale τ/2, as PoseLib).
    pub refine: RefineOptions,
    pub compute_covariance: bool,
}

impl Default for AbsolutePoseOptions {
    fn default() -> Self {
        let ransac = RansacOptions::default();
        let refine = RefineOptions {
            loss: RobustLoss::Cauchy(0.5 * ransac.threshold),
            ..RefineOptions::default()
        };
        AbsolutePoseOptions { ransac, refine, compute_covariance: true }
    }
}

/// The verified pose and everything the gates need.
#[derive(Debug, Clone)]
pub struct AbsolutePoseEstimate {
    /// Camera pose in the world, `T_world←camera`.
    pub t_world_camera: Pose,
    /// `inliers[i]` iff correspondence `i` reprojects within the threshold at the final pose.
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    /// RANSAC iterations run and the final budget.
    pub iterations: usize,
    pub budget: usize,
    /// 6×6 covariance of `T_world←camera`, left perturbation, order `(x, y, z, rx, ry, rz)`.
    pub covariance: Option<Matrix6<f64>>,
    /// Estimated pixel noise σ (from the inlier residuals) that scales the covariance.
    pub pixel_sigma: Option<f64>,
    pub refinement: RefineReport,
}

impl AbsolutePoseEstimate {
    pub fn inlier_indices(&self) -> Vec<usize> {
        self.inliers.iter().enumerate().filter_map(|(i, &b)| b.then_some(i)).collect()
    }
}

/// LO-RANSAC with P3P, robust LM refinement on the inliers, and the pose covariance.
pub fn estimate_absolute_pose(
    camera: &Camera,
    points_world: &[Point3<f64>],
    pixels: &[Point2<f64>],
    options: &AbsolutePoseOptions,
) -> Result<AbsolutePoseEstimate, EstimationError> {
    let est = AbsolutePoseEstimator::new(camera, points_world, pixels)?;
    if est.num_data() < AbsolutePoseEstimator::SAMPLE_SIZE {
        return Err(EstimationError::TooFewCorrespondences {
            got: est.num_data(),
            need: AbsolutePoseEstimator::SAMPLE_SIZE,
        });
    }
    let outcome = Ransac::new(options.ransac.clone()).run(&est).ok_or(EstimationError::NoModel)?;
    let tau2 = options.ransac.threshold * options.ransac.threshold;
    let ransac_inliers: Vec<usize> =
        outcome.inliers.iter().enumerate().filter_map(|(i, &b)| b.then_some(i)).collect();
    // LM never increases the cost, so this is safe even for a minimal inlier set.
    let refinement = refine_pose(&est, &ransac_inliers, &outcome.model, &options.refine);
    let t_cw = refinement.pose;
    let mut idx = Vec::with_capacity(est.num_data());
    est.collect_inliers(&t_cw, tau2, &mut idx);
    let mut inliers = vec![false; est.num_data()];
    for &i in &idx {
        inliers[i] = true;
    }
    let (covariance, pixel_sigma) =
        match options.compute_covariance.then(|| pose_covariance(&est, &idx, &t_cw)).flatten() {
            Some((c, s)) => (Some(c), Some(s)),
            None => (None, None),
        };
    Ok(AbsolutePoseEstimate {
        t_world_camera: t_cw.inverse(),
        num_inliers: idx.len(),
        inliers,
        iterations: outcome.iterations,
        budget: outcome.budget,
        covariance,
        pixel_sigma,
        refinement,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::problems::{anchors_camera, generate_pnp_problems};
    use lifemap_geometry::geometry::se3;
    use lifemap_geometry::rng::SplitMix64;
    use nalgebra::Vector6;

    fn unpack(
        p: &crate::estimation::problems::PnpProblem,
    ) -> (Vec<Point3<f64>>, Vec<Point2<f64>>, Pose) {
        (
            p.points.iter().map(|q| Point3::new(q[0], q[1], q[2])).collect(),
            p.pixels.iter().map(|q| Point2::new(q[0], q[1])).collect(),
            p.truth.expect("generated problems carry truth").to_pose(),
        )
    }

    #[test]
    fn ransac_and_refinement_recover_pose_and_inliers_at_50_percent_outliers() {
        let cam = anchors_camera();
        let set = generate_pnp_problems(&cam, 200, 0.5, 1.0, 10, 77);
        for (k, p) in set.problems.iter().enumerate() {
            let (pts, px, truth) = unpack(p);
            let est =
                estimate_absolute_pose(&cam, &pts, &px, &AbsolutePoseOptions::default()).unwrap();
            let (dr, _) = se3::pose_error(&est.t_world_camera, &truth);
            let dc = (est.t_world_camera.translation.vector - truth.translation.vector).norm();
            assert!(dr.to_degrees() < 1.0 && dc < 0.1, "problem {k}: {}° {dc} m", dr.to_degrees());
            // The inlier set is the true one up to outliers landing within 4 px by chance and the
            // rare 4σ noise draw: compare with the set the true pose defines.
            let e = AbsolutePoseEstimator::new(&cam, &pts, &px).unwrap();
            let truth_cw = truth.inverse();
            let true_set: Vec<bool> =
                (0..pts.len()).map(|i| e.residual_sq(&truth_cw, i) < 16.0).collect();
            let disagree = true_set.iter().zip(&est.inliers).filter(|(a, b)| a != b).count();
            assert!(disagree <= 2, "problem {k}: {disagree} inlier labels differ");
            assert!(est.num_inliers >= 95, "{}", est.num_inliers);
            let sigma = est.pixel_sigma.unwrap();
            assert!((0.8..1.2).contains(&sigma), "σ̂ = {sigma}");
        }
    }

    #[test]
    fn lm_reduces_cost_from_a_perturbed_start() {
        let cam = anchors_camera();
        let set = generate_pnp_problems(&cam, 100, 0.0, 1.0, 1, 5);
        let (pts, px, truth) = unpack(&set.problems[0]);
        let e = AbsolutePoseEstimator::new(&cam, &pts, &px).unwrap();
        let start =
            se3::exp(&Vector6::new(0.05, -0.03, 0.08, 0.01, -0.02, 0.015)) * truth.inverse();
        let idx: Vec<usize> = (0..pts.len()).collect();
        for loss in [RobustLoss::Trivial, RobustLoss::Cauchy(2.0), RobustLoss::Huber(2.0)] {
            let opts = RefineOptions { loss, ..RefineOptions::default() };
            let r = refine_pose(&e, &idx, &start, &opts);
            // The optimum is at or below the cost of the true pose (the noise floor, ≈ 2n px² here).
            let at_truth = refine_pose(
                &e,
                &idx,
                &truth.inverse(),
                &RefineOptions { max_iterations: 0, ..opts },
            )
            .initial_cost;
            assert!(
                r.final_cost < 0.2 * r.initial_cost,
                "{loss:?}: {} → {}",
                r.initial_cost,
                r.final_cost
            );
            assert!(
                r.final_cost <= at_truth + 1e-9,
                "{loss:?}: {} vs truth {at_truth}",
                r.final_cost
            );
            let (dr, dt) = se3::pose_error(&r.pose, &truth.inverse());
            assert!(dr < 1e-3 && dt < 0.05, "{loss:?}: {dr} {dt}");
        }
    }

    /// The predicted covariance (in the T_world←camera left tangent) must match the empirical
    /// spread of LM solutions over repeated noise draws.
    #[test]
    fn covariance_matches_empirical_spread() {
        let cam = anchors_camera();
        let mut rng = SplitMix64::new(2024);
        let t_wc = crate::estimation::problems::random_pose(&mut rng);
        let t_cw = t_wc.inverse();
        let n = 60;
        let mut pts = Vec::new();
        let mut clean = Vec::new();
        for _ in 0..n {
            let (u, v) = (rng.range(0.0, 639.0), rng.range(0.0, 479.0));
            pts.push(t_wc * cam.back_project(u, v, rng.range(2.0, 20.0)));
            clean.push(Point2::new(u, v));
        }
        let idx: Vec<usize> = (0..n).collect();
        let trials = 300;
        let mut deltas = Vec::with_capacity(trials);
        let mut predicted = Matrix6::zeros();
        let opts = RefineOptions { loss: RobustLoss::Trivial, ..RefineOptions::default() };
        for _ in 0..trials {
            let noisy: Vec<Point2<f64>> =
                clean.iter().map(|p| Point2::new(p.x + rng.normal(), p.y + rng.normal())).collect();
            let e = AbsolutePoseEstimator::new(&cam, &pts, &noisy).unwrap();
            let r = refine_pose(&e, &idx, &t_cw, &opts);
            let (cov, _) = pose_covariance(&e, &idx, &r.pose).unwrap();
            predicted += cov / trials as f64;
            // δ with T_wc,true = Exp(δ)·T_wc,est.
            deltas.push(se3::log(&(t_wc * r.pose)));
        }
        let mean = deltas.iter().fold(Vector6::zeros(), |a, d| a + d) / trials as f64;
        let empirical =
            deltas.iter().fold(Matrix6::zeros(), |a, d| a + (d - mean) * (d - mean).transpose())
                / (trials - 1) as f64;
        for k in 0..6 {
            let ratio = empirical[(k, k)] / predicted[(k, k)];
            assert!(
                (0.7..1.4).contains(&ratio),
                "axis {k}: empirical/predicted variance = {ratio}"
            );
        }
        // A wrong convention (e.g. right perturbation, or T_camera←world) would not match the
        // off-diagonal structure either: check the dominant correlation too.
        let corr =
            |m: &Matrix6<f64>, a: usize, b: usize| m[(a, b)] / (m[(a, a)] * m[(b, b)]).sqrt();
        for (a, b) in [(0, 4), (1, 3), (0, 1), (2, 5)] {
            assert!((corr(&empirical, a, b) - corr(&predicted, a, b)).abs() < 0.2, "corr({a},{b})");
        }
    }

    #[test]
    fn distorted_camera_raw_pixels() {
        let mut cam = Camera::pinhole(520.9, 521.0, 325.1, 249.7, 640, 480);
        cam.distortion = Some([0.2312, -0.7849, -0.0033, -0.0001, 0.9172]);
        let mut rng = SplitMix64::new(11);
        let t_wc = crate::estimation::problems::random_pose(&mut rng);
        let (mut pts, mut px) = (Vec::new(), Vec::new());
        while pts.len() < 150 {
            let pc = Point3::new(rng.range(-0.55, 0.55), rng.range(-0.42, 0.42), 1.0)
                * rng.range(2.0, 20.0);
            let Some(p) = cam.project(&pc) else { continue };
            if !cam.contains(p.x, p.y) {
                continue;
            }
            pts.push(t_wc * pc);
            if pts.len() % 3 == 0 {
                px.push(Point2::new(rng.range(0.0, 639.0), rng.range(0.0, 479.0)));
            } else {
                px.push(Point2::new(p.x + 0.5 * rng.normal(), p.y + 0.5 * rng.normal()));
            }
        }
        let est = estimate_absolute_pose(&cam, &pts, &px, &AbsolutePoseOptions::default()).unwrap();
        let (dr, _) = se3::pose_error(&est.t_world_camera, &t_wc);
        let dc = (est.t_world_camera.translation.vector - t_wc.translation.vector).norm();
        assert!(dr.to_degrees() < 0.5 && dc < 0.05, "{}° {dc} m", dr.to_degrees());
        assert!((95..=105).contains(&est.num_inliers), "{}", est.num_inliers);
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let cam = anchors_camera();
        let p = [Point3::new(0.0, 0.0, 5.0)];
        let e = estimate_absolute_pose(&cam, &p, &[], &AbsolutePoseOptions::default());
        assert!(matches!(e, Err(EstimationError::LengthMismatch { .. })));
        let e = estimate_absolute_pose(
            &cam,
            &p,
            &[Point2::new(1.0, 1.0)],
            &AbsolutePoseOptions::default(),
        );
        assert!(matches!(e, Err(EstimationError::TooFewCorrespondences { .. })));
        let e = AbsolutePoseEstimator::new(
            &cam,
            &[Point3::new(f64::NAN, 0.0, 1.0)],
            &[Point2::new(1.0, 1.0)],
        );
        assert!(e.is_err());
    }
}
