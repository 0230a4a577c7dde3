//! Synthetic PnP problems: the ANCHORS.md generator (random poses, points 2–20 m deep, Gaussian
//! pixel noise, uniform outliers) and the problem-file types that `lifemap bench pnp` reads and the
//! side-by-side scripts share with PoseLib / OpenCV.
//!
//! Problem file: `{"camera": {fx, fy, cx, cy, width, height[, distortion]}, "threshold_px": 4.0,
//! "problems": [{"points": [[x,y,z],...], "pixels": [[u,v],...][, "truth": pose]}]}` with world
//! points and raw pixels.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use lifemap_geometry::geometry::{Camera, Pose, se3};
use lifemap_geometry::rng::SplitMix64;

/// A pose on the wire: position and ROS-order quaternion `[qx, qy, qz, qw]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseJson {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

impl PoseJson {
    pub fn from_pose(p: &Pose) -> PoseJson {
        let (position, orientation) = se3::to_position_quaternion(p);
        PoseJson { position, orientation }
    }

    pub fn to_pose(&self) -> Pose {
        se3::from_position_quaternion(self.position, self.orientation)
    }
}

/// One PnP problem: world points and their raw pixels; optional ground truth `T_world←camera`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PnpProblem {
    pub points: Vec<[f64; 3]>,
    pub pixels: Vec<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<PoseJson>,
}

fn default_threshold() -> f64 {
    4.0
}

/// A problem file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PnpProblemSet {
    pub camera: Camera,
    #[serde(default = "default_threshold")]
    pub threshold_px: f64,
    pub problems: Vec<PnpProblem>,
}

/// The ANCHORS.md camera: pinhole 640×480, f = 500, principal point at the centre.
pub fn anchors_camera() -> Camera {
    Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480)
}

/// A random pose `T_world←camera`: uniform-ish rotation, centre in a 20 m cube.
pub fn random_pose(rng: &mut SplitMix64) -> Pose {
    let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
    let angle = rng.range(0.0, std::f64::consts::PI);
    let rot = axis * angle;
    let centre =
        Vector3::new(rng.range(-10.0, 10.0), rng.range(-10.0, 10.0), rng.range(-10.0, 10.0));
    let r = se3::so3_exp(&rot);
    Pose::from_parts(nalgebra::Translation3::from(centre), r)
}

/// ANCHORS.md problems: `n` correspondences, points 2–20 m deep, `noise_px` Gaussian pixel noise,
/// a fraction `outlier_ratio` replaced by uniform random pixels (at random positions in the list).
pub fn generate_pnp_problems(
    camera: &Camera,
    n: usize,
    outlier_ratio: f64,
    noise_px: f64,
    count: usize,
    seed: u64,
) -> PnpProblemSet {
    let mut rng = SplitMix64::new(seed);
    let (w, h) = (camera.width as f64, camera.height as f64);
    let problems = (0..count)
        .map(|_| {
            let t_wc = random_pose(&mut rng);
            let outliers = (outlier_ratio.clamp(0.0, 1.0) * n as f64).round() as usize;
            let mut is_outlier: Vec<bool> = (0..n).map(|i| i < outliers).collect();
            for i in (1..n).rev() {
                is_outlier.swap(i, rng.below(i + 1));
            }
            let mut points = Vec::with_capacity(n);
            let mut pixels = Vec::with_capacity(n);
            for &outlier in &is_outlier {
                let (u, v) = (rng.range(-0.5, w - 0.5), rng.range(-0.5, h - 0.5));
                let pc = camera.back_project(u, v, rng.range(2.0, 20.0));
                let pw = t_wc * pc;
                points.push([pw.x, pw.y, pw.z]);
                if outlier {
                    pixels.push([rng.range(-0.5, w - 0.5), rng.range(-0.5, h - 0.5)]);
                } else {
                    pixels.push([u + noise_px * rng.normal(), v + noise_px * rng.normal()]);
                }
            }
            PnpProblem { points, pixels, truth: Some(PoseJson::from_pose(&t_wc)) }
        })
        .collect();
    PnpProblemSet { camera: *camera, threshold_px: 4.0, problems }
}
