//! ORB feature extraction (Rublee et al. 2011) in the ORB-SLAM2 / OpenCV flavour, for real-data
//! tests, benchmarks and the demo. The server itself receives features from robots; this
//! module lets lifemap produce the same kind of features from the images in `shared/data`.
//!
//! Pipeline per pyramid level (8 levels × 1.2 by default):
//! FAST-9 on a 30-px cell grid (threshold 20, fallback 7 per empty cell) with 3×3 non-max
//! suppression → Harris response (7×7, k = 0.04) → ORB-SLAM quadtree distribution to the
//! level's budget → intensity-centroid angle (radius 15) → rBRIEF with OpenCV's learned
//! 256-test pattern on the 7×7 σ=2 Gaussian-smoothed level.
//!
//! Differences from OpenCV/ORB-SLAM worth knowing: keypoints are ranked by Harris (OpenCV)
//! but distributed by the quadtree (ORB-SLAM); level coordinates are mapped to level 0 with
//! the exact pixel-centre inverse of the resize, `(u + ½)·s − ½`, instead of ORB-SLAM's `u·s`;
//! the angle uses `atan2` (OpenCV's `fastAtan2` differs by < 0.3°). Descriptor bytes and bit
//! order are OpenCV's: byte `i` bit `j` is test `8i + j`.

mod brief;
mod distribute;
pub mod dump;
mod error;
mod extractor;
mod fast;
mod gray;
mod harris;
mod orientation;
mod pattern;
mod pyramid;
mod smooth;

#[doc(hidden)]
pub use smooth::gaussian_7x7_sigma2;

#[cfg(test)]
mod tests;

pub use dump::{
    FeatureDump, dataset_images, descriptors_of_dataset, dump_dataset_features, read_dump,
    write_dump,
};
pub use error::OrbError;
pub use extractor::{Distribution, Features, OrbConfig, OrbExtractor};
pub use gray::GrayImage;

/// Pixels kept free at every level border: room for the rotated pattern (reach 18) + 1.
pub const EDGE_THRESHOLD: usize = 19;
/// Radius of the orientation disc; the descriptor patch is `2·15 + 1 = 31` pixels.
pub const HALF_PATCH_SIZE: usize = 15;

// The rotated pattern and the orientation disc must stay inside the detection margin.
const _: () = assert!(brief::PATTERN_REACH < EDGE_THRESHOLD && HALF_PATCH_SIZE < EDGE_THRESHOLD);
