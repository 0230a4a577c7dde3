//! TUM trajectories: `timestamp tx ty tz qx qy qz qw` per keyframe, `T_map←camera` (the
//! session frame for a requested session not in the map frame). Sessions are blocks, each
//! preceded by a `# session <id>` comment line (TUM readers skip `#` lines).

use super::{ExportError, Item, Scan, Writer, num};
use crate::geometry::se3;

pub struct TumWriter {
    session: Option<u64>,
    current: Option<u64>,
    started: bool,
}

impl TumWriter {
    pub fn new(session: Option<u64>) -> TumWriter {
        TumWriter { session, current: None, started: false }
    }
}

/// One TUM line of a pose at `timestamp`.
pub fn line(out: &mut String, timestamp: f64, pose: &crate::geometry::Pose) {
    let (t, q) = se3::to_position_quaternion(pose);
    num(out, timestamp);
    for v in [t[0], t[1], t[2], q[0], q[1], q[2], q[3]] {
        out.push(' ');
        num(out, v);
    }
    out.push('\n');
}

impl Writer for TumWriter {
    fn scan(&self) -> Scan {
        Scan { session: self.session, keyframes: true, ..Scan::default() }
    }

    fn item(&mut self, item: Item, out: &mut Vec<u8>) -> Result<(), ExportError> {
        let mut text = String::new();
        if !self.started {
            self.started = true;
            text.push_str("# timestamp tx ty tz qx qy qz qw\n");
        }
        if let Item::Keyframe(k) = item {
            if self.current != Some(k.session) {
                self.current = Some(k.session);
                let frame = if k.in_map_frame { "map" } else { "session" };
                text.push_str(&format!("# session {} frame {frame}\n", k.session));
            }
            line(&mut text, k.timestamp, &k.pose);
        }
        out.extend_from_slice(text.as_bytes());
        Ok(())
    }

    fn finish(&mut self, out: &mut Vec<u8>) -> Result<(), ExportError> {
        if !self.started {
            self.started = true;
            out.extend_from_slice(b"# timestamp tx ty tz qx qy qz qw\n");
        }
        Ok(())
    }
}
