//! The 7×7, σ = 2 Gaussian smoothing applied to each pyramid level before rBRIEF sampling
//! (OpenCV `GaussianBlur(…, Size(7, 7), 2, 2, BORDER_REFLECT_101)`), separable, in 8-bit
//! fixed point per pass like OpenCV's bit-exact 8U path.

use super::gray::GrayImage;

const RADIUS: usize = 3;

/// Q8 kernel taps (sum exactly 256) of `exp(−i²/(2σ²))`, quantised like OpenCV's bit-exact
/// 8U path: taps are rounded from the tails inwards, each carrying the previous rounding
/// error, and the centre takes the remainder. This reproduces `cv::GaussianBlur(7×7, σ=2)`
/// bit for bit (checked against OpenCV 5.1 on a TUM frame), where naive rounding does not.
fn kernel_q8() -> [u32; 2 * RADIUS + 1] {
    let sigma = 2.0f64;
    let raw: Vec<f64> = (0..=2 * RADIUS)
        .map(|i| {
            let d = i as f64 - RADIUS as f64;
            (-d * d / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let sum: f64 = raw.iter().sum();
    let mut k = [0u32; 2 * RADIUS + 1];
    let mut carry = 0.0f64;
    for i in 0..RADIUS {
        let want = raw[i] / sum * 256.0 + carry;
        let q = want.round();
        carry = want - q;
        k[i] = q as u32;
        k[2 * RADIUS - i] = q as u32;
    }
    let tails: u32 = k.iter().sum();
    k[RADIUS] = 256 - tails;
    k
}

/// `BORDER_REFLECT_101` index: −1 → 1, n → n − 2.
#[inline]
fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let mut i = i;
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * n - 2 - i };
    }
    i as usize
}

/// Gaussian-smoothed copy of `img`.
pub fn gaussian_7x7_sigma2(img: &GrayImage) -> GrayImage {
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 {
        return img.clone();
    }
    let k = kernel_q8();
    // Horizontal pass into Q8 u16.
    let mut tmp = vec![0u16; w * h];
    let r = RADIUS as isize;
    for y in 0..h {
        let src = img.row(y);
        let dst = &mut tmp[y * w..(y + 1) * w];
        for (x, out) in dst.iter_mut().enumerate() {
            let xi = x as isize;
            let acc: u32 = if xi >= r && xi + r < w as isize {
                let s = &src[x - RADIUS..=x + RADIUS];
                s.iter().zip(&k).map(|(&p, &q)| u32::from(p) * q).sum()
            } else {
                (-r..=r).zip(&k).map(|(o, &q)| u32::from(src[reflect101(xi + o, w)]) * q).sum()
            };
            *out = acc as u16;
        }
    }
    // Vertical pass, Q16 → u8 with rounding.
    let mut out = GrayImage::filled(w, h, 0);
    let rows: Vec<[usize; 2 * RADIUS + 1]> = (0..h)
        .map(|y| std::array::from_fn(|j| reflect101(y as isize + j as isize - r, h)))
        .collect();
    let mut acc = vec![0u32; w];
    for (y, taps) in rows.iter().enumerate() {
        acc.iter_mut().for_each(|a| *a = 1 << 15);
        for (&sy, &q) in taps.iter().zip(&k) {
            let src = &tmp[sy * w..(sy + 1) * w];
            for (a, &v) in acc.iter_mut().zip(src) {
                *a += u32::from(v) * q;
            }
        }
        let dst = &mut out.data_mut()[y * w..(y + 1) * w];
        for (d, &a) in dst.iter_mut().zip(&acc) {
            *d = (a >> 16).min(255) as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_is_normalised_symmetric_and_gaussian() {
        let k = kernel_q8();
        assert_eq!(k.iter().sum::<u32>(), 256);
        assert_eq!(k, [18, 34, 48, 56, 48, 34, 18]);
    }

    #[test]
    fn reflect101_mirrors_without_repeating_the_edge() {
        assert_eq!(reflect101(-1, 10), 1);
        assert_eq!(reflect101(-3, 10), 3);
        assert_eq!(reflect101(10, 10), 8);
        assert_eq!(reflect101(5, 10), 5);
    }

    #[test]
    fn preserves_constants_and_spreads_an_impulse_by_the_kernel() {
        let flat = GrayImage::filled(20, 15, 200);
        assert!(gaussian_7x7_sigma2(&flat).data().iter().all(|&p| p == 200));
        let mut imp = GrayImage::filled(21, 21, 0);
        imp.data_mut()[10 * 21 + 10] = 255;
        let b = gaussian_7x7_sigma2(&imp);
        // Centre = 255 · 56² / 65536 ≈ 12.2 → 12; the response is symmetric.
        assert_eq!(b.get(10, 10), 12);
        assert_eq!(b.get(7, 10), b.get(13, 10));
        assert_eq!(b.get(10, 7), b.get(7, 10));
        assert_eq!(b.get(10, 6), 0);
    }
}
