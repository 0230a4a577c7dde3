//! FAST-9 (16-pixel Bresenham circle of radius 3, 9 contiguous pixels) corner scores and
//! 3×3 non-maximum suppression, following OpenCV's `FAST(..., nonmaxSuppression = true)`.
//!
//! The score of a pixel is the largest threshold `t` at which it is still a corner (OpenCV's
//! `cornerScore`), so "corner at threshold `t`" is exactly `score ≥ t`. That lets the detector
//! compute one score map at the *lowest* threshold it will ever use (ORB-SLAM's fallback 7) and
//! answer every per-cell question (threshold 20, else 7) from it. Suppression compares against
//! neighbours' scores at the low threshold; a neighbour that is a corner at 7 but not at 20
//! has a score < 20 and so never suppresses a threshold-20 corner, which makes this identical
//! to running FAST at 20 first.

use super::gray::GrayImage;

/// `(dx, dy)` of the 16 circle pixels, in OpenCV's order (clockwise from straight below).
const CIRCLE: [(isize, isize); 16] = [
    (0, 3),
    (1, 3),
    (2, 2),
    (3, 1),
    (3, 0),
    (3, -1),
    (2, -2),
    (1, -3),
    (0, -3),
    (-1, -3),
    (-2, -2),
    (-3, -1),
    (-3, 0),
    (-3, 1),
    (-2, 2),
    (-1, 3),
];
/// Contiguous arc length that makes a corner.
const ARC: usize = 9;

/// FAST scores for every pixel of an image region; 0 means "not a corner at `min_threshold`".
#[derive(Debug, Clone)]
pub struct ScoreMap {
    width: usize,
    height: usize,
    scores: Vec<u8>,
}

impl ScoreMap {
    /// Corners with `score ≥ threshold` inside `[x0, x1) × [y0, y1)` that are strict maxima
    /// of their 3×3 neighbourhood. The rectangle must be at least one pixel inside the
    /// region the map was computed on (the caller's borders guarantee it).
    pub fn local_maxima(
        &self,
        x0: usize,
        x1: usize,
        y0: usize,
        y1: usize,
        threshold: u8,
        out: &mut Vec<Corner>,
    ) {
        let w = self.width;
        let th = threshold.max(1);
        for y in y0.max(1)..y1.min(self.height.saturating_sub(1)) {
            for x in x0.max(1)..x1.min(w.saturating_sub(1)) {
                let s = self.scores[y * w + x];
                if s < th {
                    continue;
                }
                let up = &self.scores[(y - 1) * w + x - 1..(y - 1) * w + x + 2];
                let mid = &self.scores[y * w + x - 1..y * w + x + 2];
                let down = &self.scores[(y + 1) * w + x - 1..(y + 1) * w + x + 2];
                if s > up[0]
                    && s > up[1]
                    && s > up[2]
                    && s > mid[0]
                    && s > mid[2]
                    && s > down[0]
                    && s > down[1]
                    && s > down[2]
                {
                    out.push(Corner { x: x as u16, y: y as u16, fast_score: s });
                }
            }
        }
    }
}

/// A FAST corner of one pyramid level (level pixel coordinates).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Corner {
    pub x: u16,
    pub y: u16,
    pub fast_score: u8,
}

/// Scores all pixels at least `border` (≥ 3) pixels from the image edge at `min_threshold`.
pub fn score_map(img: &GrayImage, border: usize, min_threshold: u8) -> ScoreMap {
    let (w, h) = (img.width(), img.height());
    let mut scores = vec![0u8; w * h];
    let border = border.max(3);
    if w <= 2 * border || h <= 2 * border {
        return ScoreMap { width: w, height: h, scores };
    }
    let data = img.data();
    let offsets: [isize; 16] = CIRCLE.map(|(dx, dy)| dy * w as isize + dx);
    let t = i16::from(min_threshold);
    for y in border..h - border {
        let row_start = y * w;
        for x in border..w - border {
            let i = row_start + x;
            let p = i16::from(data[i]);
            let at = |k: usize| i16::from(data[(i as isize + offsets[k]) as usize]);
            // Bit 0: darker than p − t, bit 1: brighter than p + t. Every 9-arc contains one
            // pixel of each opposite pair (k, k + 8), so a corner needs, for one polarity,
            // that polarity in every pair (OpenCV's early rejection). Pairs are tested in an
            // order that rejects flat pixels after two loads.
            let class = |q: i16| u8::from(q < p - t) | (u8::from(q > p + t) << 1);
            let mut both = 3u8;
            for k in [0, 4, 2, 6, 1, 3, 5, 7] {
                both &= class(at(k)) | class(at(k + 8));
                if both == 0 {
                    break;
                }
            }
            if both == 0 {
                continue;
            }
            let v: [i16; 16] = std::array::from_fn(at);
            let mut diff = [0i16; 16];
            for (d, &q) in diff.iter_mut().zip(&v) {
                *d = q - p;
            }
            if !has_arc(&diff, t) {
                continue;
            }
            scores[i] = corner_score(&diff).clamp(0, 255) as u8;
        }
    }
    ScoreMap { width: w, height: h, scores }
}

/// Whether 9 contiguous circle pixels are all brighter than `p + t` or all darker than `p − t`.
#[inline]
fn has_arc(diff: &[i16; 16], t: i16) -> bool {
    let (mut bright, mut dark) = (0u32, 0u32);
    for (k, &d) in diff.iter().enumerate() {
        bright |= u32::from(d > t) << k;
        dark |= u32::from(d < -t) << k;
    }
    let run9 = |m: u32| {
        let m = m | (m << 16); // unroll the circle
        let mut r = m;
        for s in 1..ARC as u32 {
            r &= m >> s;
        }
        r != 0
    };
    run9(bright) || run9(dark)
}

/// Largest `t` such that some 9-arc is entirely brighter than `p + t` or darker than `p − t`
/// (`diff[k] = I(circle k) − I(p)`); negative when the pixel is no corner at any threshold.
/// OpenCV's `cornerScore<16>`: the minimum over 8 shared pixels serves the two 9-arcs that
/// extend it on either side.
fn corner_score(diff: &[i16; 16]) -> i16 {
    let d = |k: usize| diff[k & 15];
    let mut bright = i16::MIN;
    let mut dark = i16::MIN;
    for k in (0..16).step_by(2) {
        let (mut lo, mut hi) = (i16::MAX, i16::MIN);
        for j in 1..ARC {
            lo = lo.min(d(k + j));
            hi = hi.max(d(k + j));
        }
        bright = bright.max(lo.min(d(k))).max(lo.min(d(k + ARC)));
        dark = dark.max((-hi).min(-d(k))).max((-hi).min(-d(k + ARC)));
    }
    // Bright arc: every d > t <=> t ≤ min − 1; dark arc likewise with −d.
    bright.max(dark) - 1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Definition-level score: try every start, every arc, both polarities.
    fn naive_score(diff: &[i16; 16]) -> i16 {
        let mut best = i16::MIN;
        for start in 0..16 {
            let arc = (0..ARC).map(|k| diff[(start + k) % 16]);
            best = best.max(arc.clone().min().unwrap_or(0) - 1);
            best = best.max(arc.map(|d| -d).min().unwrap_or(0) - 1);
        }
        best
    }

    proptest::proptest! {
        #[test]
        fn fast_score_matches_definition(v in proptest::array::uniform16(0u8..=255), p in 0u8..=255, t in 1i16..60) {
            let diff = v.map(|q| i16::from(q) - i16::from(p));
            let s = corner_score(&diff);
            proptest::prop_assert_eq!(s, naive_score(&diff));
            proptest::prop_assert_eq!(has_arc(&diff, t), s >= t);
        }
    }

    #[test]
    fn score_is_largest_passing_threshold() {
        let mut diff = [0i16; 16];
        for d in diff.iter_mut().take(9) {
            *d = 30;
        }
        assert_eq!(corner_score(&diff), 29);
        diff[4] = 21;
        assert_eq!(corner_score(&diff), 20);
        diff[4] = 0; // breaks the only 9-arc
        assert!(corner_score(&diff) < 7);
        let dark = diff.map(|d| if d > 0 { -40 } else { 0 });
        assert_eq!(corner_score(&dark), -1); // arc broken at index 4 as well
    }

    #[test]
    fn isolated_dot_is_one_corner_with_the_right_score() {
        // A bright pixel on a dark background: all 16 circle pixels are darker by 190, the
        // neighbours see at most one bright circle pixel and are no corners.
        let mut img = GrayImage::filled(41, 41, 10);
        img.data_mut()[20 * 41 + 20] = 200;
        let map = score_map(&img, 3, 7);
        let mut corners = Vec::new();
        map.local_maxima(3, 38, 3, 38, 20, &mut corners);
        assert_eq!(corners, vec![Corner { x: 20, y: 20, fast_score: 189 }]);
        // Above the score, the threshold test fails.
        corners.clear();
        map.local_maxima(3, 38, 3, 38, 190, &mut corners);
        assert!(corners.is_empty());
        let flat = GrayImage::filled(41, 41, 90);
        score_map(&flat, 3, 7).local_maxima(3, 38, 3, 38, 7, &mut corners);
        assert!(corners.is_empty());
    }
}
