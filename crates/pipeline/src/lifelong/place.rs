//! Places: spatial cells of the map's floor plan × bins of the camera's heading.
//!
//! **Map frame.** The map frame is the robot world frame of the map's first session, as the
//! simulator builds it: the floor is the x–y plane and z points up (`crate::sim`: x along the
//! aisles, y across, z up). Camera poses are `T_map←camera` with the OpenCV camera (x right,
//! y down, z forward), so the viewing direction in the map frame is the third column of the
//! rotation, and its heading is the angle of that column's floor projection from +x towards +y.
//! Height is ignored: a place is a floor cell (one building level per map).
//!
//! **Why heading is part of a place.** Two cameras at the same spot looking in opposite
//! directions share no features, so they cannot verify each other; an experience is only
//! meaningful for one viewing direction. Heading bins are *centred* on the multiples of the bin
//! width (bin 0 covers [−w/2, w/2)), so the axis-aligned headings that warehouse robots drive
//! (0°, 90°, ...) sit in the middle of a bin rather than on a boundary where noise would split them.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::error::LifelongError;
use crate::geometry::Pose;

pub use crate::model::PlaceKey;

/// How the floor plan and the headings are divided into places (a per-map setting).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "PlaceGridSettings", into = "PlaceGridSettings")]
pub struct PlaceGrid {
    cell_size: f64,
    heading_bins: u16,
}

/// The serialized form of [`PlaceGrid`], validated on the way in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaceGridSettings {
    pub cell_size: f64,
    pub heading_bins: u16,
}

impl TryFrom<PlaceGridSettings> for PlaceGrid {
    type Error = LifelongError;
    fn try_from(s: PlaceGridSettings) -> Result<Self, Self::Error> {
        PlaceGrid::new(s.cell_size, s.heading_bins)
    }
}

impl From<PlaceGrid> for PlaceGridSettings {
    fn from(g: PlaceGrid) -> Self {
        PlaceGridSettings { cell_size: g.cell_size, heading_bins: g.heading_bins }
    }
}

impl Default for PlaceGrid {
    /// 2 m × 2 m cells and 8 heading bins of 45°.
    fn default() -> Self {
        PlaceGrid { cell_size: 2.0, heading_bins: 8 }
    }
}

/// Below this horizontal component of the unit optical axis (≈ 84° of tilt) the heading is
/// too noise-sensitive to bin.
const MIN_HORIZONTAL: f64 = 0.1;

impl PlaceGrid {
    /// `cell_size` in metres (finite, > 0), `heading_bins` ≥ 1.
    pub fn new(cell_size: f64, heading_bins: u16) -> Result<PlaceGrid, LifelongError> {
        if !(cell_size.is_finite() && cell_size > 0.0) {
            return Err(LifelongError::InvalidParameter(format!(
                "place cell size must be finite and positive, got {cell_size}"
            )));
        }
        if heading_bins == 0 {
            return Err(LifelongError::InvalidParameter("heading_bins must be at least 1".into()));
        }
        Ok(PlaceGrid { cell_size, heading_bins })
    }

    pub fn cell_size(&self) -> f64 {
        self.cell_size
    }

    pub fn heading_bins(&self) -> u16 {
        self.heading_bins
    }

    /// Width of one heading bin, radians.
    pub fn bin_width(&self) -> f64 {
        std::f64::consts::TAU / f64::from(self.heading_bins)
    }

    /// The place of a camera at `map_from_camera` (`T_map←camera`).
    pub fn place_of(&self, map_from_camera: &Pose) -> Result<PlaceKey, LifelongError> {
        let axis = map_from_camera.rotation * Vector3::z();
        let heading = camera_heading(&axis)?;
        let t = map_from_camera.translation.vector;
        let (cell_x, cell_y) = self.cell_of(t.x, t.y)?;
        Ok(PlaceKey { cell_x, cell_y, heading_bin: self.heading_bin(heading) })
    }

    /// The floor cell containing `(x, y)`.
    pub fn cell_of(&self, x: f64, y: f64) -> Result<(i32, i32), LifelongError> {
        let index = |v: f64| {
            let i = (v / self.cell_size).floor();
            (i.is_finite() && i >= f64::from(i32::MIN) && i <= f64::from(i32::MAX))
                .then_some(i as i32)
        };
        match (index(x), index(y)) {
            (Some(cx), Some(cy)) => Ok((cx, cy)),
            _ => Err(LifelongError::UnplaceablePosition { x, y }),
        }
    }

    /// The bin of a heading (radians, any range): bin `k` covers `[k·w − w/2, k·w + w/2)`.
    pub fn heading_bin(&self, heading: f64) -> u16 {
        let w = self.bin_width();
        let k = ((heading + 0.5 * w).rem_euclid(std::f64::consts::TAU) / w).floor();
        // rem_euclid can return exactly TAU after rounding; wrap that to bin 0.
        (k as u16) % self.heading_bins
    }
}

/// Heading of a map-frame viewing direction on the floor: `atan2(y, x)` of its x–y projection.
pub fn camera_heading(axis: &Vector3<f64>) -> Result<f64, LifelongError> {
    let horizontal = axis.x.hypot(axis.y);
    // Written so that NaN components also fail.
    if horizontal.is_nan() || horizontal < MIN_HORIZONTAL * axis.norm() {
        return Err(LifelongError::VerticalOpticalAxis);
    }
    Ok(axis.y.atan2(axis.x))
}
