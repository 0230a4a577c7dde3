//! The pose graph as g2o: one `VERTEX_SE3:QUAT` per keyframe of the sessions in the map frame
//! (id = keyframe id, estimate `T_map←camera`), one `EDGE_SE3:QUAT` between consecutive keyframes
//! of a session (by timestamp, as the merge orders them) with the measurement
//! `T_a⁻¹·T_b` of the session-frame poses and the information matrix the merge gives odometry
//! (`merge::OdometryNoise`, diagonal `1/σ_t²` ×3, `1/σ_r²` ×3, translation first as g2o reads
//! it), and a `FIX` line for each session's first keyframe. Each edge follows its second vertex
//! (g2o needs a vertex before the edges naming it), so nothing is buffered. Loop closures are
//! not stored, so sessions are joined only by their vertices' map-frame estimates.

use std::fmt::Write as _;

use super::{ExportError, Item, Scan, Writer, num};
use crate::geometry::{Pose, se3};
use crate::merge::OdometryNoise;

pub struct G2oWriter {
    noise: OdometryNoise,
    /// Per session: the last keyframe id and its session-frame pose.
    last: Option<(u64, u64, Pose)>,
    frames: std::collections::HashMap<u64, Pose>,
}

impl G2oWriter {
    pub fn new(noise: OdometryNoise) -> G2oWriter {
        G2oWriter { noise, last: None, frames: Default::default() }
    }
}

fn pose_fields(out: &mut String, pose: &Pose) {
    let (t, q) = se3::to_position_quaternion(pose);
    for v in [t[0], t[1], t[2], q[0], q[1], q[2], q[3]] {
        out.push(' ');
        num(out, v);
    }
}

/// The upper triangle (row by row) of the odometry information of an edge measuring `z`.
pub fn odometry_information(noise: &OdometryNoise, z: &Pose) -> [f64; 21] {
    let (st, sr) = noise.sigmas(z.translation.vector.norm(), z.rotation.angle());
    let diag = [st, st, st, sr, sr, sr].map(|s| 1.0 / (s * s));
    let mut upper = [0.0; 21];
    let mut k = 0;
    for (r, d) in diag.iter().enumerate() {
        for c in r..6 {
            upper[k] = if c == r { *d } else { 0.0 };
            k += 1;
        }
    }
    upper
}

impl Writer for G2oWriter {
    fn scan(&self) -> Scan {
        Scan { keyframes: true, ..Scan::default() }
    }

    fn item(&mut self, item: Item, out: &mut Vec<u8>) -> Result<(), ExportError> {
        match item {
            Item::Sessions(sessions) => {
                for s in sessions {
                    if let Some(f) = s.map_from_session {
                        self.frames.insert(s.session, f);
                    }
                }
            }
            Item::Keyframe(k) if k.in_map_frame => {
                let Some(frame) = self.frames.get(&k.session) else {
                    return Err(ExportError::Order("a keyframe before its session"));
                };
                let in_session = frame.inverse() * k.pose;
                let mut text = String::from("VERTEX_SE3:QUAT ");
                let _ = write!(text, "{}", k.id);
                pose_fields(&mut text, &k.pose);
                text.push('\n');
                match self.last {
                    Some((session, from, prev)) if session == k.session => {
                        let z = prev.inverse() * in_session;
                        let _ = write!(text, "EDGE_SE3:QUAT {from} {}", k.id);
                        pose_fields(&mut text, &z);
                        for v in odometry_information(&self.noise, &z) {
                            text.push(' ');
                            num(&mut text, v);
                        }
                        text.push('\n');
                    }
                    _ => {
                        let _ = writeln!(text, "FIX {}", k.id);
                    }
                }
                out.extend_from_slice(text.as_bytes());
                self.last = Some((k.session, k.id, in_session));
            }
            _ => {}
        }
        Ok(())
    }

    fn finish(&mut self, _out: &mut Vec<u8>) -> Result<(), ExportError> {
        Ok(())
    }
}
