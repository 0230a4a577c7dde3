//! Keyframes as a kapture 1.1 tree in a tar: `sensors/sensors.txt` (one camera per session and
//! distinct intrinsics), `sensors/records_camera.txt`, `sensors/trajectories.txt` (world→device,
//! i.e. `T_camera←map`, `qw qx qy qz tx ty tz`), and `reconstruction/keypoints/orb/…/*.kpt`
//! (float32 × 4: x, y, octave, angle in degrees) and `reconstruction/descriptors/orb/…/*.desc`
//! (uint8 × 32, Hamming) per keyframe of the sessions in the map frame. Record timestamps are
//! keyframe ids (kapture timestamps are integers that only have to identify a record); image
//! paths name `s<session>/<keyframe>.jpg`, but lifemap stores no images, so
//! `sensors/records_data/` is absent, as are `points3d.txt` and `observations.txt`. Pixel
//! coordinates and intrinsics are lifemap's (pixel (0,0) is the centre of the top-left pixel).
//!
//! Feature files are written as each keyframe arrives; the text files (≈ 150 B per keyframe)
//! are buffered and written at the end.

use std::fmt::Write as _;

use super::{ExportError, FeatureSet, Item, Scan, Writer, num, tar};
use crate::geometry::{Camera, se3};

const HEADER: &str = "# kapture format: 1.1\n";

pub struct KaptureWriter {
    /// `(sensor id, camera)` in first-seen order.
    sensors: Vec<(String, u64, Camera)>,
    records: String,
    trajectories: String,
}

impl Default for KaptureWriter {
    fn default() -> Self {
        Self::new()
    }
}

fn text_file(comment: &str, body: &str) -> Vec<u8> {
    format!("{HEADER}{comment}\n{body}").into_bytes()
}

/// A `sensors.txt` line's model and parameters for `camera`.
pub fn camera_params(c: &Camera) -> String {
    let mut out = String::new();
    let push = |out: &mut String, v: f64| {
        out.push_str(", ");
        num(out, v);
    };
    let model = match c.distortion {
        None => "PINHOLE",
        Some(d) if d[4] == 0.0 => "OPENCV",
        Some(_) => "FULL_OPENCV",
    };
    out.push_str(model);
    let _ = write!(out, ", {}, {}", c.width, c.height);
    for v in [c.fx, c.fy, c.cx, c.cy] {
        push(&mut out, v);
    }
    match c.distortion {
        None => {}
        Some(d) if d[4] == 0.0 => d[..4].iter().for_each(|&v| push(&mut out, v)),
        Some(d) => d.iter().chain(&[0.0, 0.0, 0.0]).for_each(|&v| push(&mut out, v)),
    }
    out
}

impl KaptureWriter {
    pub fn new() -> KaptureWriter {
        KaptureWriter { sensors: Vec::new(), records: String::new(), trajectories: String::new() }
    }

    fn sensor(&mut self, session: u64, camera: &Camera) -> String {
        if let Some((id, _, _)) = self.sensors.iter().find(|(_, s, c)| *s == session && c == camera)
        {
            return id.clone();
        }
        let n = self.sensors.iter().filter(|(_, s, _)| *s == session).count();
        let id = format!("cam_s{session}_{n}");
        self.sensors.push((id.clone(), session, *camera));
        id
    }
}

/// Kapture paths are short (`…/s<session>/<keyframe>.jpg.desc`); a longer one is a bug.
fn tar_err(_: tar::PathTooLong) -> ExportError {
    ExportError::Order("a kapture path longer than ustar allows")
}

impl Writer for KaptureWriter {
    fn scan(&self) -> Scan {
        Scan { keyframes: true, features: FeatureSet::KeypointsAndDescriptors, ..Scan::default() }
    }

    fn item(&mut self, item: Item, out: &mut Vec<u8>) -> Result<(), ExportError> {
        let Item::Keyframe(k) = item else { return Ok(()) };
        if !k.in_map_frame {
            return Ok(());
        }
        let Some(features) = k.features else {
            return Err(ExportError::Order("a keyframe without its features"));
        };
        let sensor = self.sensor(k.session, &features.camera);
        let image = format!("s{}/{}.jpg", k.session, k.id);
        let _ = writeln!(self.records, "{}, {sensor}, {image}", k.id);
        let (t, q) = se3::to_position_quaternion(&k.pose.inverse());
        let _ = write!(self.trajectories, "{}, {sensor}", k.id);
        for v in [q[3], q[0], q[1], q[2], t[0], t[1], t[2]] {
            self.trajectories.push_str(", ");
            num(&mut self.trajectories, v);
        }
        self.trajectories.push('\n');
        let mut kpt = Vec::with_capacity(features.keypoints.len() * 16);
        for kp in &features.keypoints {
            for v in [kp.x, kp.y, f32::from(kp.octave), kp.angle] {
                kpt.extend_from_slice(&v.to_le_bytes());
            }
        }
        tar::file(out, &format!("reconstruction/keypoints/orb/{image}.kpt"), &kpt, 0)
            .map_err(tar_err)?;
        let desc: Vec<u8> = features.descriptors.iter().flat_map(|d| d.0).collect();
        tar::file(out, &format!("reconstruction/descriptors/orb/{image}.desc"), &desc, 0)
            .map_err(tar_err)?;
        Ok(())
    }

    fn finish(&mut self, out: &mut Vec<u8>) -> Result<(), ExportError> {
        let mut sensors = String::new();
        for (id, session, camera) in &self.sensors {
            let _ = writeln!(sensors, "{id}, session {session}, camera, {}", camera_params(camera));
        }
        let files = [
            (
                "sensors/sensors.txt",
                text_file("# sensor_id, name, sensor_type, [sensor_params]+", &sensors),
            ),
            (
                "sensors/records_camera.txt",
                text_file("# timestamp, device_id, image_path", &self.records),
            ),
            (
                "sensors/trajectories.txt",
                text_file("# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz", &self.trajectories),
            ),
            (
                "reconstruction/keypoints/orb/keypoints.txt",
                text_file("# name, dtype, dsize", "orb, float32, 4\n"),
            ),
            (
                "reconstruction/descriptors/orb/descriptors.txt",
                text_file(
                    "# name, dtype, dsize, keypoints_type, metric_type",
                    "orb, uint8, 32, orb, hamming\n",
                ),
            ),
        ];
        for (path, data) in files {
            tar::file(out, path, &data, 0).map_err(tar_err)?;
        }
        tar::end(out);
        Ok(())
    }
}
