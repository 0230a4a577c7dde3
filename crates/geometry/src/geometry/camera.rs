//! The pinhole camera with OpenCV's radial-tangential distortion `[k1, k2, p1, p2, k3]`.
//!
//! Keypoints arrive in raw (distorted) pixels. Geometry works on normalised, undistorted image
//! coordinates; `undistort` inverts the distortion model by fixed-point iteration (as OpenCV's
//! `undistortPoints` does), which converges in a few steps for the moderate distortion of robot
//! cameras.

use nalgebra::{Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// OpenCV radial-tangential distortion coefficients `[k1, k2, p1, p2, k3]`.
pub type Distortion = [f64; 5];

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Distortion>,
}

impl Camera {
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Camera {
        Camera { fx, fy, cx, cy, width, height, distortion: None }
    }

    /// Whether a raw pixel lies on the sensor. Pixel (0,0) is the centre of the top-left pixel,
    /// so the sensor spans [-0.5, width-0.5) × [-0.5, height-0.5).
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= -0.5 && v >= -0.5 && u < self.width as f64 - 0.5 && v < self.height as f64 - 0.5
    }

    /// Apply the distortion model to normalised coordinates.
    pub fn distort_normalized(&self, x: f64, y: f64) -> (f64, f64) {
        match self.distortion {
            None => (x, y),
            Some([k1, k2, p1, p2, k3]) => {
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                (xd, yd)
            }
        }
    }

    /// Raw pixel → undistorted normalised image coordinates `(x/z, y/z)`.
    pub fn undistort(&self, u: f64, v: f64) -> Point2<f64> {
        let xd = (u - self.cx) / self.fx;
        let yd = (v - self.cy) / self.fy;
        let Some(_) = self.distortion else {
            return Point2::new(xd, yd);
        };
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (dx, dy) = self.distort_normalized(x, y);
            let (ex, ey) = (dx - xd, dy - yd);
            x -= ex;
            y -= ey;
            if ex * ex + ey * ey < 1e-24 {
                break;
            }
        }
        Point2::new(x, y)
    }

    /// Unit bearing vector of a raw pixel in the camera frame.
    pub fn bearing(&self, u: f64, v: f64) -> Vector3<f64> {
        let n = self.undistort(u, v);
        Vector3::new(n.x, n.y, 1.0).normalize()
    }

    /// Project a camera-frame point to raw pixels (with distortion); `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 1e-9 {
            return None;
        }
        let (x, y) = self.distort_normalized(p.x / p.z, p.y / p.z);
        Some(Point2::new(self.fx * x + self.cx, self.fy * y + self.cy))
    }

    /// Back-project a raw pixel with depth along the camera z axis into the camera frame.
    pub fn back_project(&self, u: f64, v: f64, depth: f64) -> Point3<f64> {
        let n = self.undistort(u, v);
        Point3::new(n.x * depth, n.y * depth, depth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistort_inverts_distort() {
        let mut cam = Camera::pinhole(520.9, 521.0, 325.1, 249.7, 640, 480);
        cam.distortion = Some([0.2312, -0.7849, -0.0033, -0.0001, 0.9172]);
        for &(x, y, z) in &[(0.3, -0.2, 1.5), (-0.5, 0.4, 2.0), (0.0, 0.0, 1.0), (0.6, 0.45, 1.1)] {
            let p = Point3::new(x, y, z);
            let px = cam.project(&p).unwrap();
            let back = cam.back_project(px.x, px.y, z);
            assert!((back - p).norm() < 1e-9, "{back:?} vs {p:?}");
        }
    }

    #[test]
    fn pixel_centre_convention() {
        let cam = Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480);
        assert!(cam.contains(0.0, 0.0) && cam.contains(639.4, 479.4));
        assert!(!cam.contains(639.5, 0.0) && !cam.contains(-0.6, 10.0));
    }
}
