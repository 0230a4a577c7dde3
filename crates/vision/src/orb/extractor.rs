//! The ORB extractor: pyramid → per-cell FAST → Harris ranking → quadtree distribution →
//! intensity-centroid orientation → rBRIEF on the smoothed level.

use super::brief::rbrief;
use super::distribute::{Candidate, Region, distribute_quadtree};
use super::error::OrbError;
use super::fast::{Corner, score_map};
use super::gray::GrayImage;
use super::harris::harris_response;
use super::orientation::{disc_half_widths, intensity_centroid_angle};
use super::pyramid::{PyramidLevel, build_pyramid};
use super::smooth::gaussian_7x7_sigma2;
use super::{EDGE_THRESHOLD, HALF_PATCH_SIZE};
use lifemap_geometry::features::{Descriptor, Keypoint};

/// Extractor parameters. Defaults are ORB-SLAM2's TUM settings (1000 features, 8 levels ×1.2,
/// FAST 20 with per-cell fallback 7) with OpenCV's Harris ranking.
#[derive(Debug, Clone, PartialEq)]
pub struct OrbConfig {
    /// Total number of features wanted over all levels (≈; the quadtree may return a few more
    /// per level, and texture-poor images fewer).
    pub n_features: usize,
    /// Ratio between consecutive pyramid levels (> 1).
    pub scale_factor: f32,
    /// Number of pyramid levels (1..=32; levels too small for a patch are skipped).
    pub n_levels: usize,
    /// FAST threshold tried first in every detection cell.
    pub fast_threshold: u8,
    /// FAST threshold used in cells where `fast_threshold` found no corner.
    pub fast_min_threshold: u8,
    /// Side of the square detection cells, level pixels (ORB-SLAM: 30).
    pub cell_size: usize,
    /// Harris window side (OpenCV ORB: 7) and `k` (0.04).
    pub harris_block: usize,
    pub harris_k: f32,
    /// How each level's budget is chosen among its corners.
    pub distribution: Distribution,
}

/// Selection of a level's features among its FAST corners.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Distribution {
    /// ORB-SLAM's quadtree: spatially uniform, strongest corner per cell.
    #[default]
    Quadtree,
    /// OpenCV's `cv::ORB`: the level's strongest corners by Harris response, wherever they are.
    Strongest,
}

impl Default for OrbConfig {
    fn default() -> Self {
        OrbConfig {
            n_features: 1000,
            scale_factor: 1.2,
            n_levels: 8,
            fast_threshold: 20,
            fast_min_threshold: 7,
            cell_size: 30,
            harris_block: 7,
            harris_k: 0.04,
            distribution: Distribution::Quadtree,
        }
    }
}

impl OrbConfig {
    fn validate(&self) -> Result<(), OrbError> {
        let bad = |m: &str| Err(OrbError::Config(m.to_string()));
        if self.n_features == 0 {
            return bad("n_features must be ≥ 1");
        }
        if !(self.scale_factor > 1.0 && self.scale_factor.is_finite()) {
            return bad("scale_factor must be a finite number > 1");
        }
        if !(1..=32).contains(&self.n_levels) {
            return bad("n_levels must be in 1..=32");
        }
        if self.fast_min_threshold == 0 || self.fast_min_threshold > self.fast_threshold {
            return bad("need 1 ≤ fast_min_threshold ≤ fast_threshold");
        }
        if self.cell_size < 8 {
            return bad("cell_size must be ≥ 8");
        }
        // The Harris window plus the Sobel ring must fit in the detection margin.
        if self.harris_block.is_multiple_of(2) || self.harris_block / 2 + 1 > EDGE_THRESHOLD {
            return bad("harris_block must be odd and ≤ 2·EDGE_THRESHOLD − 1");
        }
        Ok(())
    }
}

/// Keypoints and their descriptors, index-aligned, ordered by pyramid level.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Features {
    /// Level-0 pixel coordinates, `octave` = level, `angle` in degrees `[0, 360)`.
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// A configured ORB extractor; cheap to share between threads (`&self` API, no state).
#[derive(Debug, Clone)]
pub struct OrbExtractor {
    config: OrbConfig,
    features_per_level: Vec<usize>,
    umax: [usize; HALF_PATCH_SIZE + 1],
}

impl OrbExtractor {
    pub fn new(config: OrbConfig) -> Result<Self, OrbError> {
        config.validate()?;
        let features_per_level =
            features_per_level(config.n_features, config.scale_factor, config.n_levels);
        Ok(OrbExtractor { config, features_per_level, umax: disc_half_widths() })
    }

    pub fn config(&self) -> &OrbConfig {
        &self.config
    }

    /// Feature budget of each level: a geometric series in `1/scale_factor` summing to
    /// `n_features` (ORB-SLAM), so each level gets features in proportion to its side length.
    pub fn features_per_level(&self) -> &[usize] {
        &self.features_per_level
    }

    /// Extracts ORB features. Images smaller than a patch (≈ 2·19 px) give no features.
    pub fn extract(&self, image: &GrayImage) -> Features {
        let min_side = 2 * EDGE_THRESHOLD + 1;
        let pyramid =
            build_pyramid(image, self.config.n_levels, self.config.scale_factor, min_side);
        let mut out = Features::default();
        for (level, lvl) in pyramid.iter().enumerate() {
            self.extract_level(lvl, level, self.features_per_level[level], &mut out);
        }
        out
    }

    fn extract_level(&self, lvl: &PyramidLevel, level: usize, budget: usize, out: &mut Features) {
        let img = &lvl.image;
        let (w, h) = (img.width(), img.height());
        if budget == 0 || w <= 2 * EDGE_THRESHOLD || h <= 2 * EDGE_THRESHOLD {
            return;
        }
        let corners = self.detect_corners(img);
        let cands: Vec<Candidate> = corners
            .iter()
            .map(|c| Candidate {
                x: f32::from(c.x),
                y: f32::from(c.y),
                response: harris_response(
                    img,
                    usize::from(c.x),
                    usize::from(c.y),
                    self.config.harris_block,
                    self.config.harris_k,
                ),
            })
            .collect();
        let e = EDGE_THRESHOLD as f32;
        let region = Region {
            x0: e,
            y0: e,
            x1: (w - EDGE_THRESHOLD) as f32,
            y1: (h - EDGE_THRESHOLD) as f32,
        };
        let mut kept = match self.config.distribution {
            Distribution::Quadtree => distribute_quadtree(&cands, region, budget),
            Distribution::Strongest => (0..cands.len()).collect(),
        };
        if kept.len() > budget {
            // The last quadtree split can overshoot by up to 3; `Strongest` keeps the best.
            kept.sort_by(|&a, &b| cands[b].response.total_cmp(&cands[a].response));
            kept.truncate(budget);
        }
        kept.sort_unstable(); // deterministic, row-major order within the level
        let smoothed = gaussian_7x7_sigma2(img);
        for i in kept {
            let c = corners[i];
            let (x, y) = (usize::from(c.x), usize::from(c.y));
            let angle = intensity_centroid_angle(img, x, y, &self.umax);
            let (x0, y0) = lvl.to_level0(f32::from(c.x), f32::from(c.y));
            out.keypoints.push(Keypoint { x: x0, y: y0, octave: level as u8, angle });
            out.descriptors.push(rbrief(&smoothed, x, y, angle));
        }
    }

    /// FAST corners of one level on a `cell_size` grid over the detection area
    /// `[EDGE_THRESHOLD, side − EDGE_THRESHOLD)`: threshold `fast_threshold`, or
    /// `fast_min_threshold` in cells where that found nothing (ORB-SLAM), so that low-contrast
    /// regions still contribute candidates.
    fn detect_corners(&self, img: &GrayImage) -> Vec<Corner> {
        let (w, h) = (img.width(), img.height());
        // Scores one pixel beyond the detection area so suppression sees full neighbourhoods.
        let map = score_map(img, EDGE_THRESHOLD - 1, self.config.fast_min_threshold);
        let (x0, x1, y0, y1) =
            (EDGE_THRESHOLD, w - EDGE_THRESHOLD, EDGE_THRESHOLD, h - EDGE_THRESHOLD);
        let cells = |len: usize| {
            let n = (len / self.config.cell_size).max(1);
            (n, len.div_ceil(n))
        };
        let (ncols, cw) = cells(x1 - x0);
        let (nrows, ch) = cells(y1 - y0);
        let mut corners = Vec::new();
        let mut cell = Vec::new();
        for r in 0..nrows {
            let (cy0, cy1) = (y0 + r * ch, (y0 + (r + 1) * ch).min(y1));
            for c in 0..ncols {
                let (cx0, cx1) = (x0 + c * cw, (x0 + (c + 1) * cw).min(x1));
                cell.clear();
                map.local_maxima(cx0, cx1, cy0, cy1, self.config.fast_threshold, &mut cell);
                if cell.is_empty() {
                    map.local_maxima(cx0, cx1, cy0, cy1, self.config.fast_min_threshold, &mut cell);
                }
                corners.extend_from_slice(&cell);
            }
        }
        corners
    }
}

fn features_per_level(n: usize, scale_factor: f32, levels: usize) -> Vec<usize> {
    let factor = 1.0 / f64::from(scale_factor);
    let mut per_scale = n as f64 * (1.0 - factor) / (1.0 - factor.powi(levels as i32));
    let mut out = Vec::with_capacity(levels);
    let mut sum = 0usize;
    for _ in 0..levels.saturating_sub(1) {
        let k = per_scale.round() as usize;
        out.push(k);
        sum += k;
        per_scale *= factor;
    }
    out.push(n.saturating_sub(sum));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_budget_matches_orb_slam() {
        // ORB-SLAM2 with 1000 / 1.2 / 8: 217 181 151 126 105 87 73 60.
        let v = features_per_level(1000, 1.2, 8);
        assert_eq!(v, vec![217, 181, 151, 126, 105, 87, 73, 60]);
        assert_eq!(v.iter().sum::<usize>(), 1000);
    }

    #[test]
    fn invalid_configs_are_rejected() {
        let bad = [
            OrbConfig { n_features: 0, ..OrbConfig::default() },
            OrbConfig { scale_factor: 1.0, ..OrbConfig::default() },
            OrbConfig { n_levels: 0, ..OrbConfig::default() },
            OrbConfig { fast_min_threshold: 30, ..OrbConfig::default() },
            OrbConfig { harris_block: 6, ..OrbConfig::default() },
        ];
        for c in bad {
            assert!(OrbExtractor::new(c.clone()).is_err(), "{c:?}");
        }
    }

    #[test]
    fn tiny_and_flat_images_give_no_features() {
        let ex = OrbExtractor::new(OrbConfig::default()).unwrap();
        assert!(ex.extract(&GrayImage::filled(30, 30, 9)).is_empty());
        assert!(ex.extract(&GrayImage::filled(640, 480, 9)).is_empty());
    }
}
