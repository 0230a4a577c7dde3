//! Sequence matching over a similarity matrix (SeqSLAM's diagonal search).
//!
//! The score of reference `r` for query `q` is the mean similarity along the line through
//! `(q, r)` with slope `v` (reference frames per query frame), over a window of `length` query
//! frames, maximised over the velocities `v`: `max_v mean_k S(q + k, round(r + v·k))`. Pairs
//! falling outside either sequence are skipped; a window with fewer than `min_overlap` pairs
//! gives no score.

use super::LoopDetectionError;

/// Dense similarities between a query sequence (rows) and a reference sequence (columns).
#[derive(Debug, Clone, PartialEq)]
pub struct Similarity {
    rows: usize,
    cols: usize,
    values: Vec<f32>,
}

impl Similarity {
    /// From row-major values (`values[q · cols + r]`), all finite (a NaN would compare above
    /// every score).
    pub fn from_values(
        rows: usize,
        cols: usize,
        values: Vec<f32>,
    ) -> Result<Similarity, LoopDetectionError> {
        if rows.checked_mul(cols) != Some(values.len()) {
            return Err(LoopDetectionError::ShapeMismatch { rows, cols, values: values.len() });
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(LoopDetectionError::NonFinite { row: i / cols, col: i % cols });
        }
        Ok(Similarity { rows, cols, values })
    }

    /// From `f(q, r)` for every cell.
    pub fn from_fn(
        rows: usize,
        cols: usize,
        f: impl Fn(usize, usize) -> f32,
    ) -> Result<Similarity, LoopDetectionError> {
        let values = (0..rows).flat_map(|q| (0..cols).map(move |r| (q, r))).map(|(q, r)| f(q, r));
        Similarity::from_values(rows, cols, values.collect())
    }

    /// From counts the caller made (`rows × cols` of them, finite by construction).
    pub(super) fn from_counts(rows: usize, cols: usize, values: Vec<f32>) -> Similarity {
        debug_assert_eq!(rows * cols, values.len());
        Similarity { rows, cols, values }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The similarity of query `q` and reference `r`. Panics outside the matrix.
    pub fn get(&self, q: usize, r: usize) -> f32 {
        assert!(q < self.rows && r < self.cols, "({q}, {r}) outside {}×{}", self.rows, self.cols);
        self.values[q * self.cols + r]
    }

    /// Row `q` (the query's similarity to every reference). Panics if `q ≥ rows`.
    pub fn row(&self, q: usize) -> &[f32] {
        &self.values[q * self.cols..(q + 1) * self.cols]
    }
}

/// Where the window sits relative to the query frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowAnchor {
    /// ⌊length / 2⌋ frames before the query and the rest after it (as many on both sides for
    /// an odd length): offline matching of recorded sessions (merging).
    Centred,
    /// The query frame and the `length − 1` before it: online detection, where later frames do
    /// not exist yet.
    Trailing,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SequenceParams {
    /// Query frames per window (odd for a centred window).
    pub length: usize,
    /// Reference frames per query frame to try (1 = the same speed on both traversals).
    pub velocities: Vec<f32>,
    /// Fewest in-range pairs a window may have and still score.
    pub min_overlap: usize,
    pub anchor: WindowAnchor,
}

impl Default for SequenceParams {
    /// 21 frames centred, one velocity, scoring from 11 pairs on. On the corridor set every
    /// length from 17 ranks all partners first (`tests/place_recognition.rs`); 21 leaves four
    /// frames of slack above that. Searching velocities 0.8–1.25 on the same matrix made the
    /// set worse (92.8 % at 21 frames: more freedom for a look-alike diagonal), so robots whose
    /// speeds differ between sessions should pass their speed ratios explicitly.
    fn default() -> Self {
        SequenceParams {
            length: 21,
            velocities: vec![1.0],
            min_overlap: 11,
            anchor: WindowAnchor::Centred,
        }
    }
}

/// Ranks references for each query frame by sequence score.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceMatcher {
    params: SequenceParams,
}

impl SequenceMatcher {
    pub fn new(params: SequenceParams) -> Result<SequenceMatcher, LoopDetectionError> {
        let invalid = |why: &str| Err(LoopDetectionError::InvalidParams(why.to_owned()));
        if params.length == 0 {
            return invalid("length must be at least 1");
        }
        if params.min_overlap == 0 || params.min_overlap > params.length {
            return invalid("min_overlap must be in 1..=length");
        }
        if params.velocities.is_empty()
            || params.velocities.iter().any(|v| !v.is_finite() || *v <= 0.0)
        {
            return invalid("velocities must be finite, positive and at least one");
        }
        Ok(SequenceMatcher { params })
    }

    pub fn params(&self) -> &SequenceParams {
        &self.params
    }

    /// Offsets `k` of the window's query frames relative to the query.
    fn window(&self) -> std::ops::RangeInclusive<i64> {
        let length = self.params.length as i64;
        match self.params.anchor {
            WindowAnchor::Centred => -(length / 2)..=(length - 1 - length / 2),
            WindowAnchor::Trailing => -(length - 1)..=0,
        }
    }

    /// Sequence score of reference `r` for query `q`; `None` if every velocity's window has
    /// fewer than `min_overlap` pairs inside the matrix (or `q`, `r` lie outside it).
    pub fn score(&self, s: &Similarity, q: usize, r: usize) -> Option<f32> {
        if q >= s.rows || r >= s.cols {
            return None;
        }
        let mut best: Option<f32> = None;
        for &v in &self.params.velocities {
            let (mut sum, mut pairs) = (0.0f64, 0usize);
            for k in self.window() {
                let qk = q as i64 + k;
                let rk = (r as f64 + f64::from(v) * k as f64).round() as i64;
                if (0..s.rows as i64).contains(&qk) && (0..s.cols as i64).contains(&rk) {
                    sum += f64::from(s.values[qk as usize * s.cols + rk as usize]);
                    pairs += 1;
                }
            }
            if pairs >= self.params.min_overlap {
                let mean = (sum / pairs as f64) as f32;
                best = Some(best.map_or(mean, |b| b.max(mean)));
            }
        }
        best
    }

    /// Every reference that scores, best first (ties by index), for query `q`.
    pub fn rank(&self, s: &Similarity, q: usize) -> Vec<(usize, f32)> {
        let mut ranked: Vec<(usize, f32)> =
            (0..s.cols).filter_map(|r| self.score(s, q, r).map(|score| (r, score))).collect();
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        ranked
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lifemap_geometry::rng::SplitMix64;

    fn matcher(length: usize, velocities: &[f32], anchor: WindowAnchor) -> SequenceMatcher {
        SequenceMatcher::new(SequenceParams {
            length,
            velocities: velocities.to_vec(),
            min_overlap: length.div_ceil(2),
            anchor,
        })
        .unwrap()
    }

    /// A traversal revisiting the reference 3 frames ahead (`r = q + 3`), similarity 10 on the
    /// diagonal and uniform noise in [0, 4) elsewhere, plus a look-alike spike of 15 per row
    /// at a random column: single-frame argmax always picks the spike. Random spikes do line
    /// up (3 of 15 on some diagonal happens several times per 60 × 60 matrix); a wrong line
    /// outscores the diagonal's 10 only with k spikes where (15k + 4(w − k)) / w ≥ 10, i.e.
    /// k ≥ 9 of a full window (w = 15) or k ≥ 5 of the 8 in-range pairs at the matrix's edges —
    /// for any seed, about 10⁻⁷ per line.
    fn noisy_diagonal(n: usize, seed: u64) -> Similarity {
        let mut rng = SplitMix64::new(seed);
        let spikes: Vec<usize> = (0..n)
            .map(|q| {
                loop {
                    let r = rng.below(n);
                    if r != q + 3 {
                        break r;
                    }
                }
            })
            .collect();
        let noise: Vec<f32> = (0..n * n).map(|_| rng.range(0.0, 4.0) as f32).collect();
        Similarity::from_fn(n, n, |q, r| {
            if r == spikes[q] {
                15.0
            } else if r == q + 3 {
                10.0
            } else {
                noise[q * n + r]
            }
        })
        .expect("finite values")
    }

    #[test]
    fn the_diagonal_beats_single_frame_look_alikes() {
        let s = noisy_diagonal(60, 1);
        let m = matcher(15, &[1.0], WindowAnchor::Centred);
        for q in 0..57 {
            let single = (0..60).max_by(|&a, &b| s.get(q, a).total_cmp(&s.get(q, b))).unwrap();
            assert_ne!(single, q + 3, "the spike wins a single frame at {q}");
            assert_eq!(m.rank(&s, q)[0].0, q + 3, "query {q}");
        }
        // Trailing windows see the same diagonal once enough frames precede the query.
        let t = matcher(15, &[1.0], WindowAnchor::Trailing);
        for q in 14..57 {
            assert_eq!(t.rank(&s, q)[0].0, q + 3, "trailing, query {q}");
        }
    }

    #[test]
    fn the_score_is_the_mean_along_the_line() {
        let s = Similarity::from_fn(5, 5, |q, r| (10 * q + r) as f32).unwrap();
        let m = matcher(3, &[1.0], WindowAnchor::Centred);
        // (1,1), (2,2), (3,3) → 11, 22, 33.
        assert_eq!(m.score(&s, 2, 2), Some(22.0));
        // At the corner only (0,0), (1,1) are inside: 2 pairs ≥ min_overlap 2.
        assert_eq!(m.score(&s, 0, 0), Some(5.5));
        // (0,3) and (1,4) inside, (2,5) outside → mean of 3 and 14.
        assert_eq!(m.score(&s, 1, 4), Some(8.5));
        assert_eq!(m.score(&s, 0, 4), None, "only (0,4) inside the matrix");
        assert_eq!(m.score(&s, 5, 0), None);
        let t = matcher(3, &[1.0], WindowAnchor::Trailing);
        // (0,0), (1,1), (2,2).
        assert_eq!(t.score(&s, 2, 2), Some(11.0));
    }

    #[test]
    fn velocities_follow_a_faster_reference_traversal() {
        // The reference traversal moves twice as fast: query q sees reference 2q.
        let s = Similarity::from_fn(40, 80, |q, r| if r == 2 * q { 10.0 } else { 1.0 }).unwrap();
        let same_speed = matcher(9, &[1.0], WindowAnchor::Centred);
        let searched = matcher(9, &[1.0, 2.0], WindowAnchor::Centred);
        let q = 20;
        assert_eq!(searched.rank(&s, q)[0], (40, 10.0));
        // At velocity 1 the line through (20, 40) meets the true track once.
        assert_eq!(same_speed.score(&s, q, 40), Some(2.0));
    }

    #[test]
    fn parameters_are_validated() {
        let bad = |p: SequenceParams| SequenceMatcher::new(p).is_err();
        let ok = SequenceParams::default();
        assert!(SequenceMatcher::new(ok.clone()).is_ok());
        assert!(bad(SequenceParams { length: 0, min_overlap: 0, ..ok.clone() }));
        assert!(bad(SequenceParams { min_overlap: 22, ..ok.clone() }));
        assert!(bad(SequenceParams { min_overlap: 0, ..ok.clone() }));
        assert!(bad(SequenceParams { velocities: vec![], ..ok.clone() }));
        assert!(bad(SequenceParams { velocities: vec![1.0, -1.0], ..ok.clone() }));
        assert!(bad(SequenceParams { velocities: vec![f32::NAN], ..ok }));
        assert_eq!(
            Similarity::from_values(2, 3, vec![0.0; 5]).unwrap_err(),
            LoopDetectionError::ShapeMismatch { rows: 2, cols: 3, values: 5 }
        );
        let mut values = vec![0.0; 6];
        values[4] = f32::NAN;
        assert_eq!(
            Similarity::from_values(2, 3, values).unwrap_err(),
            LoopDetectionError::NonFinite { row: 1, col: 1 }
        );
        assert!(
            Similarity::from_fn(1, 2, |_, r| if r == 1 { f32::INFINITY } else { 0.0 }).is_err()
        );
    }
}
