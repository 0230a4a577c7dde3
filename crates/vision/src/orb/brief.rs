//! rBRIEF: the 256 learned binary tests of [`BIT_PATTERN_31`], rotated by the keypoint angle,
//! evaluated on the Gaussian-smoothed pyramid level (OpenCV/ORB-SLAM `computeOrbDescriptor`).

use super::gray::GrayImage;
use super::pattern::{BIT_PATTERN_31, PATTERN_LEN};
use lifemap_geometry::features::Descriptor;

/// Largest pixel distance a rotated test point can reach: `round(13·√2) = 18`. Keypoints must
/// have this much margin in the smoothed image (the detector keeps 19).
pub const PATTERN_REACH: usize = 18;

/// rBRIEF descriptor of the keypoint at integer level pixel `(x, y)` with orientation
/// `angle_deg`, on the *smoothed* level image. Bit `k` (byte `k / 8`, bit `k % 8`) is
/// `I(p1) < I(p2)` for test `k`, with points rotated as OpenCV does:
/// `col = round(px·cos − py·sin)`, `row = round(px·sin + py·cos)` (round half to even, like
/// `cvRound`).
pub fn rbrief(smoothed: &GrayImage, x: usize, y: usize, angle_deg: f32) -> Descriptor {
    // As OpenCV: the angle is converted to radians in f32, cos/sin are taken in f64 and
    // rounded to f32, sample offsets are f32 products.
    let rad = f64::from(angle_deg * (std::f32::consts::PI / 180.0));
    let (b, a) = (rad.sin() as f32, rad.cos() as f32);
    let w = smoothed.width() as isize;
    let d = smoothed.data();
    let centre = (y * smoothed.width() + x) as isize;
    let sample = |px: i8, py: i8| -> u8 {
        let (px, py) = (f32::from(px), f32::from(py));
        let row = (px * b + py * a).round_ties_even() as isize;
        let col = (px * a - py * b).round_ties_even() as isize;
        d[(centre + row * w + col) as usize]
    };
    let mut out = [0u8; 32];
    for (k, t) in BIT_PATTERN_31.iter().enumerate().take(PATTERN_LEN) {
        if sample(t[0], t[1]) < sample(t[2], t[3]) {
            out[k / 8] |= 1 << (k % 8);
        }
    }
    Descriptor(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_fits_in_the_31_patch_and_reach_is_right() {
        assert_eq!(BIT_PATTERN_31.len(), 256);
        assert!(BIT_PATTERN_31.iter().flatten().all(|&v| (-13..=12).contains(&v)));
        // First and last rows as in OpenCV's orb.cpp.
        assert_eq!(BIT_PATTERN_31[0], [8, -3, 9, 5]);
        assert_eq!(BIT_PATTERN_31[255], [-1, -6, 0, -11]);
        let reach = BIT_PATTERN_31
            .iter()
            .flat_map(|t| [(t[0], t[1]), (t[2], t[3])])
            .map(|(x, y)| (f32::from(x).hypot(f32::from(y))).round() as usize)
            .max();
        assert_eq!(reach, Some(PATTERN_REACH));
    }

    #[test]
    fn bit_k_is_test_k() {
        // Image whose value grows with x: test k is set iff x2 > x1 (angle 0).
        let data: Vec<u8> = (0..41 * 41).map(|i| ((i % 41) * 6) as u8).collect();
        let img = GrayImage::from_raw(41, 41, data).unwrap();
        let desc = rbrief(&img, 20, 20, 0.0);
        for (k, t) in BIT_PATTERN_31.iter().enumerate() {
            assert_eq!(desc.bit(k), t[2] > t[0], "test {k}");
        }
        // Rotating the keypoint by 90° turns x into y: bit iff rotated x2 > x1 with col = −py.
        let desc90 = rbrief(&img, 20, 20, 90.0);
        for (k, t) in BIT_PATTERN_31.iter().enumerate() {
            assert_eq!(desc90.bit(k), -t[3] > -t[1], "test {k}");
        }
    }
}
