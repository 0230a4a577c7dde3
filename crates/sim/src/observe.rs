//! The ORB-like observation model: which landmarks a camera detects, and how.
//!
//! A landmark is detected when it is in front of its surface, within range, inside the image, not
//! behind a rack row, and passes a detection draw whose probability falls off at grazing angles.
//! Its keypoint gets Gaussian pixel noise growing with the pyramid octave (σ · 1.2^octave, ORB-SLAM's
//! model), an octave from its image size, an angle from its orientation and the camera's roll, and
//! a descriptor with bit flips whose rate grows with the angle between the current viewing
//! direction and the landmark's reference direction. Clutter keypoints (people, reflections,
//! shrink-wrap — no persistent landmark, random descriptor) fill the frame to a realistic outlier
//! fraction; then the frame is shuffled and capped at `max_features`.

use nalgebra::{Point3, Vector3};

use super::appearance::Scene;
use super::config::ObservationConfig;
use super::layout::Slab;
use super::rng::SimRng;
use super::world::{LandmarkId, poisson_count};
use lifemap_geometry::features::{Descriptor, Keypoint};
use lifemap_geometry::geometry::Pose;

/// ORB's pyramid scale factor and number of levels (OpenCV defaults).
const SCALE_FACTOR: f64 = 1.2;
const LEVELS: u8 = 8;
/// ORB's patch size at octave 0, pixels.
const PATCH: f64 = 31.0;

/// One simulated image's features.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    /// Ground truth: the landmark each keypoint observes (`None` for clutter).
    pub observed: Vec<Option<LandmarkId>>,
    /// Measured depth along the camera z axis (`None` for clutter and beyond the sensor's range).
    pub depth: Vec<Option<f32>>,
    /// Ground truth: the observed landmark in camera coordinates.
    pub camera_points: Vec<Option<Point3<f64>>>,
}

impl Frame {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// Renders frames of one scene.
pub struct Observer<'a> {
    pub config: &'a ObservationConfig,
    pub scene: &'a Scene,
    pub slabs: &'a [Slab],
    /// Inward normals of the four side planes of the view frustum (camera frame, through the origin).
    frustum: [Vector3<f64>; 4],
    /// 256 unit directions for the per-bit viewpoint sensitivity.
    directions: Vec<(f64, f64)>,
    cos_start: f64,
    cos_end: f64,
}

impl<'a> Observer<'a> {
    pub fn new(config: &'a ObservationConfig, scene: &'a Scene, slabs: &'a [Slab]) -> Observer<'a> {
        let cam = &config.camera;
        let xmin = (-0.5 - cam.cx) / cam.fx;
        let xmax = (cam.width as f64 - 0.5 - cam.cx) / cam.fx;
        let ymin = (-0.5 - cam.cy) / cam.fy;
        let ymax = (cam.height as f64 - 0.5 - cam.cy) / cam.fy;
        let frustum = [
            Vector3::new(1.0, 0.0, -xmin).normalize(),
            Vector3::new(-1.0, 0.0, xmax).normalize(),
            Vector3::new(0.0, 1.0, -ymin).normalize(),
            Vector3::new(0.0, -1.0, ymax).normalize(),
        ];
        Observer {
            config,
            scene,
            slabs,
            frustum,
            directions: (0..256)
                .map(|i| (std::f64::consts::TAU * i as f64 / 256.0).sin_cos())
                .map(|(s, c)| (c, s))
                .collect(),
            cos_start: config.grazing_start_deg.to_radians().cos(),
            cos_end: config.grazing_end_deg.to_radians().cos(),
        }
    }

    /// Features seen by a camera at `t_world_cam` (`T_world←camera`).
    pub fn render(&self, t_world_cam: &Pose, rng: &mut SimRng) -> Frame {
        let c = self.config;
        let cam = &c.camera;
        let t_cam_world = t_world_cam.inverse();
        let centre = Point3::from(t_world_cam.translation.vector);
        let centre_arr = [centre.x, centre.y, centre.z];
        // Roll of the image about the optical axis: angle of world-up in the image from image-up.
        let up = t_cam_world.rotation * Vector3::z();
        let roll_deg = up.x.atan2(-up.y).to_degrees();
        let mut frame = Frame::default();

        for g in &self.scene.groups {
            let gc = t_cam_world * g.centre;
            if gc.coords.norm() - g.radius > c.max_range
                || gc.z < -g.radius
                || self.frustum.iter().any(|n| n.dot(&gc.coords) < -g.radius)
                || g.facing.is_some_and(|(n, min)| n.dot(&centre.coords) <= min)
            {
                continue;
            }
            for l in &self.scene.landmarks[g.start..g.end] {
                let to_camera = centre - l.position;
                let dist = to_camera.norm();
                if dist > c.max_range || dist < c.min_range {
                    continue;
                }
                let view = to_camera / dist;
                let cos_normal = view.dot(&l.normal);
                if cos_normal <= self.cos_end {
                    continue;
                }
                let pc = t_cam_world * l.position;
                let Some(px) = cam.project(&pc) else { continue };
                if !cam.contains(px.x, px.y) {
                    continue;
                }
                let p_arr = [l.position.x, l.position.y, l.position.z];
                let occluded = self
                    .slabs
                    .iter()
                    .enumerate()
                    .any(|(i, s)| l.row != Some(i as u16) && s.blocks(&centre_arr, &p_arr));
                if occluded {
                    continue;
                }
                let ramp =
                    ((cos_normal - self.cos_end) / (self.cos_start - self.cos_end)).clamp(0.0, 1.0);
                if !rng.chance(c.detection_probability * ramp) {
                    continue;
                }
                let image_size = l.size * cam.fx / dist;
                let octave = ((image_size / PATCH).ln() / SCALE_FACTOR.ln())
                    .round()
                    .clamp(0.0, (LEVELS - 1) as f64);
                let sigma = c.pixel_sigma * SCALE_FACTOR.powf(octave);
                // Keypoints travel as f32: test the rounded value (639.49999 rounds to 639.5,
                // which is outside a 640-wide image).
                let (u, v) =
                    ((px.x + rng.gaussian(sigma)) as f32, (px.y + rng.gaussian(sigma)) as f32);
                if !cam.contains(u as f64, v as f64) {
                    continue;
                }
                let mut descriptor = l.descriptor;
                self.apply_viewpoint(
                    &mut descriptor,
                    l.viewpoint_seed,
                    &view,
                    &l.reference_direction,
                );
                rng.flip_bits(&mut descriptor, c.flip_base);
                let angle = (l.orientation_deg + roll_deg + rng.gaussian(c.angle_sigma_deg))
                    .rem_euclid(360.0);
                let depth = (pc.z <= c.depth_max_range)
                    .then(|| (pc.z + rng.gaussian(c.depth_sigma_k * pc.z * pc.z)) as f32);
                frame.keypoints.push(Keypoint {
                    x: u,
                    y: v,
                    octave: octave as u8,
                    angle: angle as f32,
                });
                frame.descriptors.push(descriptor);
                frame.observed.push(Some(l.id));
                frame.depth.push(depth);
                frame.camera_points.push(Some(pc));
            }
        }
        self.add_clutter(&mut frame, rng);
        self.shuffle_and_cap(frame, rng)
    }

    /// Flip the bits that the viewpoint `view` changes relative to the reference direction.
    ///
    /// The viewpoint is the 2-D deviation `δ` (degrees) of the viewing direction from the reference,
    /// in the reference's tangent plane. Each bit `i` of a landmark has a fixed random direction
    /// `gᵢ` and threshold `τᵢ ~ U(0, T)` and is flipped when `gᵢ·δ > τᵢ`. From the reference a bit
    /// flips with probability `|δ| / (πT)`, and it differs between two views `δ₁, δ₂` with
    /// probability ≈ `|δ₁−δ₂| / (πT)`: the change grows with the viewpoint change *between the two
    /// views*, as a real descriptor's does, and nearby views agree. `T = 1 / (π · flip_per_degree)`.
    fn apply_viewpoint(
        &self,
        d: &mut Descriptor,
        seed: u64,
        view: &Vector3<f64>,
        reference: &Vector3<f64>,
    ) {
        if self.config.flip_per_degree <= 0.0 {
            return;
        }
        let helper = if reference.z.abs() < 0.9 { Vector3::z() } else { Vector3::x() };
        let t1 = reference.cross(&helper).normalize();
        let t2 = reference.cross(&t1);
        let along = view.dot(reference);
        let (a, b) = (view.dot(&t1), view.dot(&t2));
        let tangential = (a * a + b * b).sqrt();
        if tangential < 1e-12 {
            return;
        }
        let angle = tangential.atan2(along).to_degrees();
        let (dx, dy) = (angle * a / tangential, angle * b / tangential);
        // τ = r16 · T / 65536 with a 16-bit random r16, so compare g·δ · 65536 / T with r16.
        let scale = 65536.0 * std::f64::consts::PI * self.config.flip_per_degree;
        let mut bits = SimRng::new(seed);
        let mut w = d.words();
        for word in &mut w {
            let mut mask = 0u64;
            for pair in 0..32 {
                let r = bits.next_u64();
                for half in 0..2 {
                    let chunk = r >> (32 * half);
                    let (gx, gy) = self.directions[(chunk & 0xFF) as usize];
                    let tau = ((chunk >> 8) & 0xFFFF) as f64;
                    if (gx * dx + gy * dy) * scale > tau {
                        mask |= 1 << (2 * pair + half);
                    }
                }
            }
            *word ^= mask;
        }
        *d = Descriptor::from_words(w);
    }

    fn add_clutter(&self, frame: &mut Frame, rng: &mut SimRng) {
        let c = self.config;
        let cam = &c.camera;
        let landmarks = frame.len() as f64;
        let mean = (landmarks * c.clutter_fraction / (1.0 - c.clutter_fraction))
            .max(if c.clutter_fraction > 0.0 { 10.0 } else { 0.0 });
        for _ in 0..poisson_count(mean, rng) {
            let u = rng.range(-0.5, cam.width as f64 - 0.5);
            let v = rng.range(-0.5, cam.height as f64 - 0.5);
            // Octave: geometric, most detections at the fine levels as in a real ORB pyramid.
            let mut octave = 0u8;
            while octave + 1 < LEVELS && rng.chance(1.0 / SCALE_FACTOR / SCALE_FACTOR) {
                octave += 1;
            }
            // As f32 the upper end may round onto the image edge, which is outside it.
            let inside = |x: f64, end: f64| {
                let x = x as f32;
                if x as f64 >= end { x.next_down() } else { x }
            };
            frame.keypoints.push(Keypoint {
                x: inside(u, cam.width as f64 - 0.5),
                y: inside(v, cam.height as f64 - 0.5),
                octave,
                angle: rng.range(0.0, 360.0) as f32,
            });
            frame.descriptors.push(rng.descriptor());
            frame.observed.push(None);
            frame.depth.push(None);
            frame.camera_points.push(None);
        }
    }

    /// Shuffle (so that keypoint order leaks nothing about which are landmarks) and keep at most
    /// `max_features`.
    fn shuffle_and_cap(&self, f: Frame, rng: &mut SimRng) -> Frame {
        let mut order: Vec<usize> = (0..f.len()).collect();
        rng.shuffle(&mut order);
        order.truncate(self.config.max_features);
        Frame {
            keypoints: order.iter().map(|&i| f.keypoints[i]).collect(),
            descriptors: order.iter().map(|&i| f.descriptors[i]).collect(),
            observed: order.iter().map(|&i| f.observed[i]).collect(),
            depth: order.iter().map(|&i| f.depth[i]).collect(),
            camera_points: order.iter().map(|&i| f.camera_points[i]).collect(),
        }
    }
}
