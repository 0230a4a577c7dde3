//! The floor plan as a GeoJSON-like FeatureCollection in the map frame's metres `(x, y)` — a
//! local metric frame, not WGS84 longitude/latitude: one `LineString` per session in the map
//! frame (its keyframe positions by timestamp; a `Point` for a single keyframe) and one `Point`
//! per place at the centre of its floor cell, with its id, heading bin, experiences and visits.
//! A session's coordinates are buffered until it ends (16 B per keyframe).

use super::{ExportError, Item, Scan, Writer, num};

pub struct GeoJsonWriter {
    started: bool,
    features: usize,
    session: Option<(u64, Vec<[f64; 2]>)>,
}

impl Default for GeoJsonWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl GeoJsonWriter {
    pub fn new() -> GeoJsonWriter {
        GeoJsonWriter { started: false, features: 0, session: None }
    }

    fn begin(&mut self, out: &mut String) {
        if !self.started {
            self.started = true;
            out.push_str(
                "{\"type\":\"FeatureCollection\",\"lifemap\":{\"frame\":\"map\",\"units\":\"m\",\
                 \"note\":\"local metric map frame (x, y), not WGS84\"},\"features\":[",
            );
        }
    }

    fn feature_start(&mut self, out: &mut String) {
        if self.features > 0 {
            out.push(',');
        }
        self.features += 1;
        out.push('\n');
    }

    fn flush_session(&mut self, out: &mut String) {
        let Some((session, coords)) = self.session.take() else { return };
        self.feature_start(out);
        let kind = if coords.len() == 1 { "Point" } else { "LineString" };
        out.push_str("{\"type\":\"Feature\",\"geometry\":{\"type\":\"");
        out.push_str(kind);
        out.push_str("\",\"coordinates\":");
        let pair = |out: &mut String, c: &[f64; 2]| {
            out.push('[');
            num(out, c[0]);
            out.push(',');
            num(out, c[1]);
            out.push(']');
        };
        if let [only] = coords.as_slice() {
            pair(out, only);
        } else {
            out.push('[');
            for (i, c) in coords.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                pair(out, c);
            }
            out.push(']');
        }
        out.push_str(&format!(
            "}},\"properties\":{{\"kind\":\"trajectory\",\"session\":\"{session}\",\"keyframes\":{}}}}}",
            coords.len()
        ));
    }
}

impl Writer for GeoJsonWriter {
    fn scan(&self) -> Scan {
        Scan { keyframes: true, places: true, ..Scan::default() }
    }

    fn item(&mut self, item: Item, out: &mut Vec<u8>) -> Result<(), ExportError> {
        let mut text = String::new();
        self.begin(&mut text);
        match item {
            Item::Keyframe(k) if k.in_map_frame => {
                if self.session.as_ref().is_some_and(|(s, _)| *s != k.session) {
                    self.flush_session(&mut text);
                }
                let t = k.pose.translation.vector;
                self.session.get_or_insert_with(|| (k.session, Vec::new())).1.push([t.x, t.y]);
            }
            Item::Place(p) => {
                self.flush_session(&mut text);
                self.feature_start(&mut text);
                text.push_str(
                    "{\"type\":\"Feature\",\"geometry\":{\"type\":\"Point\",\"coordinates\":[",
                );
                num(&mut text, p.centre[0]);
                text.push(',');
                num(&mut text, p.centre[1]);
                text.push_str(&format!(
                    "]}},\"properties\":{{\"kind\":\"place\",\"place\":\"{}\",\"cell\":[{},{}],\
                     \"heading_bin\":{},\"experiences\":{},\"visits\":{}}}}}",
                    p.id, p.cell_x, p.cell_y, p.heading_bin, p.experiences, p.visits
                ));
            }
            _ => {}
        }
        out.extend_from_slice(text.as_bytes());
        Ok(())
    }

    fn finish(&mut self, out: &mut Vec<u8>) -> Result<(), ExportError> {
        let mut text = String::new();
        self.begin(&mut text);
        self.flush_session(&mut text);
        text.push_str("\n]}\n");
        out.extend_from_slice(text.as_bytes());
        Ok(())
    }
}
