//! Keypoint orientation by the intensity centroid (Rosin 1999) over a disc of radius
//! [`HALF_PATCH_SIZE`], as ORB-SLAM's / OpenCV's `IC_Angle`.

use super::HALF_PATCH_SIZE;
use super::gray::GrayImage;

/// Half-widths of the circular patch per row offset `v ∈ 0..=HALF_PATCH_SIZE`, made symmetric
/// exactly as ORB-SLAM's `umax` so that the disc is invariant to 90° rotations.
pub fn disc_half_widths() -> [usize; HALF_PATCH_SIZE + 1] {
    let hp = HALF_PATCH_SIZE as f64;
    let mut umax = [0usize; HALF_PATCH_SIZE + 1];
    let vmax = (hp * 2f64.sqrt() / 2.0 + 1.0).floor() as usize;
    let vmin = (hp * 2f64.sqrt() / 2.0).ceil() as usize;
    for (v, u) in umax.iter_mut().enumerate().take(vmax + 1) {
        *u = (hp * hp - (v * v) as f64).sqrt().round() as usize;
    }
    let mut v0 = 0;
    for v in (vmin..=HALF_PATCH_SIZE).rev() {
        while umax[v0] == umax[v0 + 1] {
            v0 += 1;
        }
        umax[v] = v0;
        v0 += 1;
    }
    umax
}

/// Orientation in degrees, `[0, 360)`, of the vector from `(x, y)` to the intensity centroid of
/// the disc. Image axes (x right, y down), so angles increase clockwise as displayed. Needs
/// `HALF_PATCH_SIZE` pixels of margin.
pub fn intensity_centroid_angle(
    img: &GrayImage,
    x: usize,
    y: usize,
    umax: &[usize; HALF_PATCH_SIZE + 1],
) -> f32 {
    let w = img.width();
    let d = img.data();
    let c = y * w + x;
    let hp = HALF_PATCH_SIZE as isize;
    let (mut m01, mut m10) = (0i64, 0i64);
    for u in -hp..=hp {
        m10 += u as i64 * i64::from(d[(c as isize + u) as usize]);
    }
    for v in 1..=HALF_PATCH_SIZE {
        let du = umax[v] as isize;
        let mut v_sum = 0i64;
        for u in -du..=du {
            let plus = i64::from(d[(c as isize + u + (v * w) as isize) as usize]);
            let minus = i64::from(d[(c as isize + u - (v * w) as isize) as usize]);
            v_sum += plus - minus;
            m10 += u as i64 * (plus + minus);
        }
        m01 += v as i64 * v_sum;
    }
    let deg = (m01 as f64).atan2(m10 as f64).to_degrees();
    let deg = if deg < 0.0 { deg + 360.0 } else { deg };
    // atan2 ∈ (−180, 180] gives deg ∈ [0, 360]; fold the single 360 case (and f32 rounding up).
    let out = deg as f32;
    if out >= 360.0 { 0.0 } else { out }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disc_matches_orb_slam_table() {
        // Values of ORB-SLAM's umax for HALF_PATCH_SIZE = 15.
        assert_eq!(
            disc_half_widths(),
            [15, 15, 15, 15, 14, 14, 14, 13, 13, 12, 11, 10, 9, 8, 6, 3]
        );
    }

    #[test]
    fn angle_points_to_bright_side_and_rotates_with_image() {
        // Brightness increasing to the right => centroid to the right => angle 0.
        let data: Vec<u8> = (0..41 * 41).map(|i| ((i % 41) * 6) as u8).collect();
        let img = GrayImage::from_raw(41, 41, data).unwrap();
        let umax = disc_half_widths();
        let a = intensity_centroid_angle(&img, 20, 20, &umax);
        assert!(a.abs() < 1e-3, "{a}");
        // Rotated 90° clockwise: bright side is now down (+y) => 90°.
        let rot = img.rotated_90_cw();
        let b = intensity_centroid_angle(&rot, 20, 20, &umax);
        assert!((b - 90.0).abs() < 1e-3, "{b}");
        let r2 = rot.rotated_90_cw();
        let c = intensity_centroid_angle(&r2, 20, 20, &umax);
        assert!((c - 180.0).abs() < 1e-3, "{c}");
    }
}
