//! Harris corner response used to rank FAST corners, exactly OpenCV ORB's `HarrisResponses`:
//! 3×3 Sobel gradients summed over a `block × block` window, `R = det − k·trace²`, normalised
//! by `(4 · block · 255)^-4` so values are comparable across images.

use super::gray::GrayImage;

/// Harris response at integer pixel `(x, y)`; the caller guarantees `block/2 + 1` pixels of
/// margin on every side.
pub fn harris_response(img: &GrayImage, x: usize, y: usize, block: usize, k: f32) -> f32 {
    let r = block / 2;
    let w = img.width();
    let d = img.data();
    let (mut a, mut b, mut c) = (0i64, 0i64, 0i64);
    for yy in y - r..y - r + block {
        for xx in x - r..x - r + block {
            let i = yy * w + xx;
            let p = |o: isize| i32::from(d[(i as isize + o) as usize]);
            let s = w as isize;
            let ix = (p(1) - p(-1)) * 2 + (p(-s + 1) - p(-s - 1)) + (p(s + 1) - p(s - 1));
            let iy = (p(s) - p(-s)) * 2 + (p(s - 1) - p(-s - 1)) + (p(s + 1) - p(-s + 1));
            a += i64::from(ix * ix);
            b += i64::from(iy * iy);
            c += i64::from(ix * iy);
        }
    }
    let scale = 1.0 / (4.0 * block as f64 * 255.0);
    let scale4 = scale * scale * scale * scale;
    let (a, b, c) = (a as f64, b as f64, c as f64);
    ((a * b - c * c - f64::from(k) * (a + b) * (a + b)) * scale4) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corner_beats_edge_beats_flat() {
        let mut img = GrayImage::filled(30, 30, 0);
        for y in 15..30 {
            for x in 15..30 {
                img.data_mut()[y * 30 + x] = 255;
            }
        }
        let corner = harris_response(&img, 15, 15, 7, 0.04);
        let edge = harris_response(&img, 15, 25, 7, 0.04);
        let flat = harris_response(&img, 6, 6, 7, 0.04);
        assert!(corner > 0.0, "{corner}");
        assert!(edge < 0.0, "{edge}"); // straight edge: det = 0, response = −k·trace²
        assert_eq!(flat, 0.0);
    }

    #[test]
    fn response_is_invariant_to_90_degree_rotation() {
        let data: Vec<u8> = (0..40 * 40u32).map(|i| ((i * 7919) % 251) as u8).collect();
        let img = GrayImage::from_raw(40, 40, data).unwrap();
        let rot = img.rotated_90_cw();
        for (x, y) in [(10, 12), (20, 20), (30, 8)] {
            let r0 = harris_response(&img, x, y, 7, 0.04);
            let r1 = harris_response(&rot, 40 - 1 - y, x, 7, 0.04);
            assert!((r0 - r1).abs() <= 1e-6 * r0.abs().max(1.0), "{r0} vs {r1}");
        }
    }
}
