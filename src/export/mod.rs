//! Map exports people open in their tools: points as PLY, trajectories as TUM, a floor plan as
//! GeoJSON-like JSON, the pose graph as g2o and keyframes as a kapture tree in a tar.
//!
//! The writers here are pure: a store scan (`store::export`) feeds them [`Item`]s in a fixed
//! order and they append bytes to a buffer, so a 100 000-keyframe map is written in pieces
//! and never held as one string. `service` connects a scan, a writer and a byte channel.

pub mod g2o;
pub mod geojson;
pub mod kapture;
pub mod ply;
pub mod service;
pub mod tar;
pub mod tum;

use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose};

/// The export formats of `GET /v1/maps/{map}/export/...`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Ply,
    Tum,
    GeoJson,
    G2o,
    Kapture,
}

impl Format {
    pub const ALL: [Format; 5] =
        [Format::Ply, Format::Tum, Format::GeoJson, Format::G2o, Format::Kapture];

    /// The last path segment of the route (`points.ply`, ...).
    pub fn file_name(self) -> &'static str {
        match self {
            Format::Ply => "points.ply",
            Format::Tum => "trajectories.tum",
            Format::GeoJson => "floorplan.geojson",
            Format::G2o => "posegraph.g2o",
            Format::Kapture => "kapture.tar",
        }
    }

    pub fn content_type(self) -> &'static str {
        match self {
            Format::Ply => "application/octet-stream",
            Format::Tum | Format::G2o => "text/plain; charset=utf-8",
            Format::GeoJson => "application/geo+json",
            Format::Kapture => "application/x-tar",
        }
    }

    /// The CLI's `--format` names.
    pub fn from_name(name: &str) -> Option<Format> {
        match name {
            "ply" => Some(Format::Ply),
            "tum" => Some(Format::Tum),
            "geojson" => Some(Format::GeoJson),
            "g2o" => Some(Format::G2o),
            "kapture" => Some(Format::Kapture),
            _ => None,
        }
    }
}

/// What PLY points are coloured by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Colour {
    #[default]
    Session,
    /// The experience of the first keyframe (in id order) that observes the point; grey when
    /// that keyframe witnesses none.
    Experience,
}

/// Which per-keypoint arrays a keyframe scan reads (descriptors only when they are written).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FeatureSet {
    #[default]
    None,
    Keypoints,
    KeypointsAndDescriptors,
}

/// What a writer needs from the store, in this order: [`Item::Sessions`], then
/// [`Item::Keyframe`]s (by session, then timestamp, then id), then [`Item::PointCount`] and
/// [`Item::Points`], then [`Item::Place`]s. Everything comes from one read snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Scan {
    /// Only this session (whether or not it is in the map frame); otherwise every session in the
    /// map frame.
    pub session: Option<u64>,
    pub keyframes: bool,
    pub features: FeatureSet,
    pub points: bool,
    pub places: bool,
}

/// A session and its `T_map←session` (`None`: not in the map frame).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionFrame {
    pub session: u64,
    pub map_from_session: Option<Pose>,
}

/// One keyframe of a scan.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeRecord {
    pub id: u64,
    pub session: u64,
    pub timestamp: f64,
    /// `T_map←camera` when `in_map_frame`, else `T_session←camera`.
    pub pose: Pose,
    pub in_map_frame: bool,
    pub experience: Option<u64>,
    pub features: Option<Features>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    /// Empty unless [`FeatureSet::KeypointsAndDescriptors`].
    pub descriptors: Vec<Descriptor>,
}

/// A 3-D point in the map frame with what it can be coloured by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointRecord {
    pub position: [f64; 3],
    pub session: u64,
    pub experience: Option<u64>,
}

/// A place (floor cell × heading bin) with its counts and the centre of its cell (map frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaceRecord {
    pub id: u64,
    pub cell_x: i64,
    pub cell_y: i64,
    pub heading_bin: i64,
    pub centre: [f64; 2],
    pub experiences: u64,
    pub visits: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    Sessions(Vec<SessionFrame>),
    Keyframe(KeyframeRecord),
    /// The number of points the [`Item::Points`] that follow carry, in total.
    PointCount(u64),
    Points(Vec<PointRecord>),
    Place(PlaceRecord),
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ExportError {
    /// The scan broke the order or a count the format depends on (a bug, not bad input).
    #[error("export stream out of order: {0}")]
    Order(&'static str),
}

/// A streaming writer: fed the scan's items, it appends the file's bytes to `out`.
pub trait Writer: Send {
    /// What the writer needs scanned.
    fn scan(&self) -> Scan;
    fn item(&mut self, item: Item, out: &mut Vec<u8>) -> Result<(), ExportError>;
    /// Whatever ends the file.
    fn finish(&mut self, out: &mut Vec<u8>) -> Result<(), ExportError>;
}

/// Options of one export request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Options {
    pub session: Option<u64>,
    pub colour: Colour,
}

/// The writer of `format`.
pub fn writer(format: Format, options: Options) -> Box<dyn Writer> {
    match format {
        Format::Ply => Box::new(ply::PlyWriter::new(options.colour)),
        Format::Tum => Box::new(tum::TumWriter::new(options.session)),
        Format::GeoJson => Box::new(geojson::GeoJsonWriter::new()),
        Format::G2o => Box::new(g2o::G2oWriter::new(crate::merge::MergeConfig::default().odometry)),
        Format::Kapture => Box::new(kapture::KaptureWriter::new()),
    }
}

/// Writes a whole file from a list of items (tests, small maps).
pub fn write_all(
    writer: &mut dyn Writer,
    items: impl IntoIterator<Item = Item>,
) -> Result<Vec<u8>, ExportError> {
    let mut out = Vec::new();
    for item in items {
        writer.item(item, &mut out)?;
    }
    writer.finish(&mut out)?;
    Ok(out)
}

/// A float as Rust's shortest round-trip decimal (never an exponent), so text files read back
/// exactly; non-finite values (never stored) are written as 0.
pub(crate) fn num(out: &mut String, x: f64) {
    use std::fmt::Write as _;
    let x = if x.is_finite() { x } else { 0.0 };
    let _ = write!(out, "{x}");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keyframe(id: u64, session: u64, x: f64) -> Item {
        Item::Keyframe(KeyframeRecord {
            id,
            session,
            timestamp: id as f64,
            pose: Pose::translation(x, 2.0 * x, 0.5),
            in_map_frame: true,
            experience: None,
            features: None,
        })
    }

    fn sessions() -> Item {
        Item::Sessions(vec![
            SessionFrame { session: 1, map_from_session: Some(Pose::identity()) },
            SessionFrame { session: 2, map_from_session: Some(Pose::translation(1.0, 0.0, 0.0)) },
        ])
    }

    #[test]
    fn empty_maps_give_valid_empty_files() {
        for format in Format::ALL {
            let out = write_all(writer(format, Options::default()).as_mut(), [sessions()])
                .unwrap_or_else(|e| panic!("{format:?}: {e}"));
            match format {
                Format::Ply => {
                    assert!(String::from_utf8_lossy(&out).contains("element vertex 0\n"))
                }
                Format::GeoJson => {
                    let v: serde_json::Value = serde_json::from_slice(&out).expect("JSON");
                    assert_eq!(v["features"].as_array().map(Vec::len), Some(0));
                }
                Format::Kapture => assert!(tar::read(&out).is_some_and(|f| f.len() == 5)),
                Format::Tum | Format::G2o => {
                    assert!(String::from_utf8_lossy(&out).lines().all(|l| l.starts_with('#')))
                }
            }
        }
    }

    #[test]
    fn ply_refuses_counts_that_do_not_add_up() {
        let p = PointRecord { position: [1.0, 2.0, 3.0], session: 1, experience: None };
        let mut w = ply::PlyWriter::new(Colour::Session);
        let short = write_all(&mut w, [Item::PointCount(2), Item::Points(vec![p])]);
        assert_eq!(short, Err(ExportError::Order("fewer points than declared")));
        let mut w = ply::PlyWriter::new(Colour::Session);
        assert!(write_all(&mut w, [Item::Points(vec![p])]).is_err());
        let mut w = ply::PlyWriter::new(Colour::Session);
        let ok = write_all(&mut w, [Item::PointCount(1), Item::Points(vec![p])]).unwrap();
        assert_eq!(ok.len(), ply::header(1, Colour::Session).len() + ply::VERTEX_BYTES);
    }

    #[test]
    fn sessions_become_blocks_lines_and_chains() {
        let items = [sessions(), keyframe(1, 1, 0.0), keyframe(2, 1, 1.0), keyframe(5, 2, 3.0)];
        let tum = write_all(&mut tum::TumWriter::new(None), items.clone()).unwrap();
        let tum = String::from_utf8(tum).unwrap();
        assert_eq!(tum.matches("# session ").count(), 2);
        assert_eq!(tum.lines().filter(|l| !l.starts_with('#')).count(), 3);
        let geo = write_all(&mut geojson::GeoJsonWriter::new(), items.clone()).unwrap();
        let geo: serde_json::Value = serde_json::from_slice(&geo).unwrap();
        let f = geo["features"].as_array().unwrap();
        assert_eq!(f.len(), 2);
        assert_eq!(f[0]["geometry"]["type"], "LineString");
        assert_eq!(f[1]["geometry"]["type"], "Point");
        let xy: Vec<f64> = f[1]["geometry"]["coordinates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(xy, [3.0, 6.0]);
        let mut g2o = writer(Format::G2o, Options::default());
        let g2o = String::from_utf8(write_all(g2o.as_mut(), items).unwrap()).unwrap();
        assert_eq!(g2o.matches("VERTEX_SE3:QUAT").count(), 3);
        assert_eq!(g2o.matches("EDGE_SE3:QUAT 1 2 ").count(), 1);
        assert_eq!(g2o.matches("FIX").count(), 2);
    }
}
