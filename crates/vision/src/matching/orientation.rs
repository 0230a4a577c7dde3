//! ORB-SLAM's rotation-consistency check.
//!
//! Each match votes for the in-plane angle difference of its two keypoints in a 30-bin
//! histogram (12° bins). The true matches share one rotation (the camera's roll relative to the
//! keyframe) and pile into one or two neighbouring bins; mismatches spread uniformly. Keep the
//! matches of the three largest bins, dropping the 2nd / 3rd when they hold less than a tenth of
//! the largest (ORB-SLAM's `ComputeThreeMaxima`). Matches with an unknown angle (< 0) do not
//! vote and are kept.

use super::hamming::Match;

/// Number of histogram bins (ORB-SLAM's `HISTO_LENGTH`).
pub const HISTOGRAM_BINS: usize = 30;

/// `keep[k]` iff match `k` lies in one of the dominant rotation bins (or has an unknown angle).
/// `query_angles` / `map_angles` are in degrees, indexed by the match's `query` / `map` index.
pub fn rotation_consistent(
    matches: &[Match],
    query_angles: &[f32],
    map_angles: &[f32],
) -> Vec<bool> {
    let bin_of = |m: &Match| -> Option<usize> {
        let (a, b) = (*query_angles.get(m.query as usize)?, *map_angles.get(m.map as usize)?);
        if a < 0.0 || b < 0.0 || !a.is_finite() || !b.is_finite() {
            return None;
        }
        let rot = (b - a).rem_euclid(360.0);
        let bin = (rot * (HISTOGRAM_BINS as f32 / 360.0)).round() as usize;
        Some(bin % HISTOGRAM_BINS)
    };
    let bins: Vec<Option<usize>> = matches.iter().map(bin_of).collect();
    let mut hist = [0usize; HISTOGRAM_BINS];
    for b in bins.iter().flatten() {
        hist[*b] += 1;
    }
    let keep_bins = three_maxima(&hist);
    bins.iter().map(|b| b.is_none_or(|b| keep_bins[b])).collect()
}

/// The (up to) three fullest bins; the 2nd and 3rd only if they hold ≥ 10 % of the first.
fn three_maxima(hist: &[usize; HISTOGRAM_BINS]) -> [bool; HISTOGRAM_BINS] {
    let mut order: Vec<usize> = (0..HISTOGRAM_BINS).collect();
    // Stable: ties go to the lower bin, so the result is deterministic.
    order.sort_by(|&a, &b| hist[b].cmp(&hist[a]));
    let mut keep = [false; HISTOGRAM_BINS];
    let max1 = hist[order[0]];
    if max1 == 0 {
        return keep;
    }
    keep[order[0]] = true;
    let enough = |c: usize| c > 0 && (c as f64) >= 0.1 * max1 as f64;
    if enough(hist[order[1]]) {
        keep[order[1]] = true;
        if enough(hist[order[2]]) {
            keep[order[2]] = true;
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_maxima_rules() {
        let mut h = [0usize; HISTOGRAM_BINS];
        h[3] = 50;
        h[4] = 20;
        h[10] = 6;
        h[20] = 4;
        let k = three_maxima(&h);
        assert!(k[3] && k[4] && k[10] && !k[20]);
        h[4] = 4; // 2nd below 10 % of the max: only the max survives
        h[10] = 3;
        let k = three_maxima(&h);
        assert_eq!(k.iter().filter(|&&b| b).count(), 1);
        assert!(three_maxima(&[0; HISTOGRAM_BINS]).iter().all(|&b| !b));
    }

    #[test]
    fn wraparound_near_360_lands_in_bin_zero() {
        let m = [Match { query: 0, map: 0, distance: 0 }, Match { query: 1, map: 1, distance: 0 }];
        // 359° and 1° are the same rotation: both in bin 0.
        let keep = rotation_consistent(&m, &[1.0, 0.0], &[0.0, 1.0]);
        assert_eq!(keep, vec![true, true]);
    }
}
