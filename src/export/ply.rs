//! Map points as binary little-endian PLY: `x y z` float (map frame, metres) and
//! `red green blue` uchar, coloured by session or by experience. The vertex count is in the
//! header, so the scan sends [`Item::PointCount`] before the points; the writer checks that the
//! points it is given add up to it.

use super::{Colour, ExportError, FeatureSet, Item, Scan, Writer};

pub struct PlyWriter {
    colour: Colour,
    declared: Option<u64>,
    written: u64,
}

impl PlyWriter {
    pub fn new(colour: Colour) -> PlyWriter {
        PlyWriter { colour, declared: None, written: 0 }
    }
}

/// The header of a file of `count` vertices.
pub fn header(count: u64, colour: Colour) -> String {
    let by = match colour {
        Colour::Session => "session",
        Colour::Experience => "experience",
    };
    format!(
        "ply\nformat binary_little_endian 1.0\ncomment lifemap map points, map frame, metres, \
         coloured by {by}\nelement vertex {count}\nproperty float x\nproperty float y\n\
         property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
         end_header\n"
    )
}

/// Bytes per vertex: three f32 and three u8.
pub const VERTEX_BYTES: usize = 15;

/// A distinct, saturated colour per key (golden-ratio hues), grey for `None`.
pub fn colour_of(key: Option<u64>) -> [u8; 3] {
    let Some(key) = key else { return [128, 128, 128] };
    let hue = (key as f64 * 0.618_033_988_749_895).fract() * 6.0;
    let x = 1.0 - (hue % 2.0 - 1.0).abs();
    let (r, g, b) = match hue as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    // Value 0.9 and saturation 0.85: bright on a dark background, still distinct.
    let c = |v: f64| ((0.15 + 0.85 * v) * 0.9 * 255.0).round() as u8;
    [c(r), c(g), c(b)]
}

pub fn vertex(out: &mut Vec<u8>, position: [f64; 3], rgb: [u8; 3]) {
    for v in position {
        out.extend_from_slice(&(v as f32).to_le_bytes());
    }
    out.extend_from_slice(&rgb);
}

impl Writer for PlyWriter {
    fn scan(&self) -> Scan {
        Scan { points: true, features: FeatureSet::None, ..Scan::default() }
    }

    fn item(&mut self, item: Item, out: &mut Vec<u8>) -> Result<(), ExportError> {
        match item {
            Item::PointCount(n) => {
                if self.declared.is_some() {
                    return Err(ExportError::Order("two point counts"));
                }
                self.declared = Some(n);
                out.extend_from_slice(header(n, self.colour).as_bytes());
            }
            Item::Points(points) => {
                let Some(declared) = self.declared else {
                    return Err(ExportError::Order("points before their count"));
                };
                self.written += points.len() as u64;
                if self.written > declared {
                    return Err(ExportError::Order("more points than declared"));
                }
                out.reserve(points.len() * VERTEX_BYTES);
                for p in points {
                    let key = match self.colour {
                        Colour::Session => Some(p.session),
                        Colour::Experience => p.experience,
                    };
                    vertex(out, p.position, colour_of(key));
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn finish(&mut self, out: &mut Vec<u8>) -> Result<(), ExportError> {
        match self.declared {
            None => {
                self.declared = Some(0);
                out.extend_from_slice(header(0, self.colour).as_bytes());
                Ok(())
            }
            Some(n) if n == self.written => Ok(()),
            Some(_) => Err(ExportError::Order("fewer points than declared")),
        }
    }
}
