//! The scale pyramid: level `l` is the image shrunk by `scale_factor^l`.
//!
//! As in ORB-SLAM, each level is resized from the previous one with bilinear interpolation
//! (OpenCV's `INTER_LINEAR`, same 11-bit fixed-point weights). No explicit border padding is
//! stored: detection never looks closer than [`super::EDGE_THRESHOLD`] pixels to a level's
//! border, which is enough room for the FAST circle, the orientation disc and the rotated
//! descriptor pattern; the Gaussian blur before description handles its own border.

use super::gray::GrayImage;

/// One pyramid level and the exact mapping of its pixels back to level 0.
#[derive(Debug, Clone)]
pub struct PyramidLevel {
    pub image: GrayImage,
    /// Level-0 pixels per level pixel along x (`width₀ / width_l`, ≈ `scale_factor^l`).
    pub scale_x: f32,
    /// Level-0 pixels per level pixel along y.
    pub scale_y: f32,
}

impl PyramidLevel {
    /// Maps a level pixel coordinate (pixel-centre convention) to level 0. With per-axis scale
    /// `s = W₀ / W_l` the bilinear resize samples level-0 position `(u + ½)·s − ½` for level
    /// pixel `u`, so this is the exact inverse of the resampling, not ORB-SLAM's `u·s`
    /// (which is biased by up to `(s − 1)/2` pixels: 1.3 px at level 7).
    #[inline]
    pub fn to_level0(&self, u: f32, v: f32) -> (f32, f32) {
        ((u + 0.5) * self.scale_x - 0.5, (v + 0.5) * self.scale_y - 0.5)
    }
}

/// Builds `levels` levels; stops early when a level would be smaller than `min_side` pixels.
pub fn build_pyramid(
    image: &GrayImage,
    levels: usize,
    scale_factor: f32,
    min_side: usize,
) -> Vec<PyramidLevel> {
    let (w0, h0) = (image.width() as f32, image.height() as f32);
    let mut out: Vec<PyramidLevel> = Vec::with_capacity(levels);
    out.push(PyramidLevel { image: image.clone(), scale_x: 1.0, scale_y: 1.0 });
    let mut scale = 1.0f64;
    for _ in 1..levels {
        scale *= f64::from(scale_factor);
        let w = (f64::from(w0) / scale).round() as usize;
        let h = (f64::from(h0) / scale).round() as usize;
        if w < min_side || h < min_side {
            break;
        }
        let Some(prev) = out.last() else { break };
        let image = resize_bilinear(&prev.image, w, h);
        out.push(PyramidLevel { image, scale_x: w0 / w as f32, scale_y: h0 / h as f32 });
    }
    out
}

const COEF_BITS: u32 = 11;
const COEF_ONE: i32 = 1 << COEF_BITS;

/// Source index and fixed-point weight of the right/bottom neighbour for each output index,
/// OpenCV `INTER_LINEAR` convention: `f = (d + ½)·(src/dst) − ½`, clamped at the borders.
fn axis_taps(src: usize, dst: usize) -> Vec<(usize, usize, i32)> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let f = (d as f64 + 0.5) * scale - 0.5;
            let i = f.floor();
            let mut frac = f - i;
            let mut i0 = i as isize;
            if i0 < 0 {
                i0 = 0;
                frac = 0.0;
            }
            let last = src as isize - 1;
            if i0 >= last {
                i0 = last;
                frac = 0.0;
            }
            let i0 = i0 as usize;
            let i1 = (i0 + 1).min(src - 1);
            (i0, i1, (frac * f64::from(COEF_ONE)).round() as i32)
        })
        .collect()
}

/// Bilinear resize to `w × h` (both ≥ 1).
pub fn resize_bilinear(src: &GrayImage, w: usize, h: usize) -> GrayImage {
    let xt = axis_taps(src.width(), w);
    let yt = axis_taps(src.height(), h);
    let mut out = GrayImage::filled(w, h, 0);
    let mut row0 = vec![0i32; w];
    let mut row1 = vec![0i32; w];
    for (y, &(y0, y1, wy)) in yt.iter().enumerate() {
        for (buf, sy) in [(&mut row0, y0), (&mut row1, y1)] {
            let s = src.row(sy);
            for (b, &(x0, x1, wx)) in buf.iter_mut().zip(&xt) {
                *b = i32::from(s[x0]) * (COEF_ONE - wx) + i32::from(s[x1]) * wx;
            }
        }
        let dst = &mut out.data_mut()[y * w..(y + 1) * w];
        for ((d, &a), &b) in dst.iter_mut().zip(&row0).zip(&row1) {
            let v = (a * (COEF_ONE - wy) + b * wy + (1 << (2 * COEF_BITS - 1))) >> (2 * COEF_BITS);
            *d = v.clamp(0, 255) as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_image_stays_constant_and_sizes_follow_scale() {
        let img = GrayImage::filled(640, 480, 77);
        let pyr = build_pyramid(&img, 8, 1.2, 40);
        assert_eq!(pyr.len(), 8);
        let sizes: Vec<_> = pyr.iter().map(|l| (l.image.width(), l.image.height())).collect();
        // cvRound(640 / 1.2^l), cvRound(480 / 1.2^l) as in ORB-SLAM.
        assert_eq!(sizes[1], (533, 400));
        assert_eq!(sizes[7], (179, 134));
        assert!(pyr.iter().all(|l| l.image.data().iter().all(|&p| p == 77)));
    }

    #[test]
    fn horizontal_ramp_is_resampled_linearly() {
        // I(x) = 2x, resized 100 -> 50 samples at x = 2d + 0.5: I = 4d + 1.
        let data: Vec<u8> =
            (0..10).flat_map(|_| (0..100u32).map(|x| (2 * x).min(255) as u8)).collect();
        let img = GrayImage::from_raw(100, 10, data).unwrap();
        let r = resize_bilinear(&img, 50, 5);
        for d in 1..49 {
            assert_eq!(i32::from(r.get(d, 2)), (4 * d + 1) as i32, "at {d}");
        }
    }

    #[test]
    fn level0_mapping_inverts_resampling() {
        let img = GrayImage::filled(640, 480, 0);
        let pyr = build_pyramid(&img, 2, 2.0, 10);
        // Level-1 pixel 0 covers level-0 pixels 0 and 1: centre 0.5.
        assert_eq!(pyr[1].to_level0(0.0, 0.0), (0.5, 0.5));
    }
}
