//! Hamming nearest-neighbour matching, brute force or restricted by BoW feature vectors.

use thiserror::Error;

use super::orientation::rotation_consistent;
use lifemap_geometry::features::Descriptor;

/// ORB-SLAM's strict distance cap (matching by BoW).
pub const TH_LOW: u32 = 50;
/// ORB-SLAM's loose distance cap (matching by projection); an absolute upper bound.
pub const TH_HIGH: u32 = 100;

#[derive(Debug, Error, PartialEq, Eq)]
pub enum MatchingError {
    #[error("{descriptors} descriptors but {angles} angles")]
    AngleCountMismatch { descriptors: usize, angles: usize },
    #[error("feature vector is not strictly sorted by node at entry {0}")]
    UnsortedFeatureVector(usize),
    #[error("feature vector index {index} out of range for {len} descriptors")]
    IndexOutOfRange { index: u32, len: usize },
}

/// One side of a matching problem: descriptors and, optionally, keypoint angles (degrees,
/// negative = unknown) for the rotation check.
#[derive(Debug, Clone, Copy)]
pub struct DescriptorSet<'a> {
    descriptors: &'a [Descriptor],
    angles: Option<&'a [f32]>,
}

impl<'a> DescriptorSet<'a> {
    pub fn new(descriptors: &'a [Descriptor]) -> DescriptorSet<'a> {
        DescriptorSet { descriptors, angles: None }
    }

    /// With one angle per descriptor.
    pub fn with_angles(
        descriptors: &'a [Descriptor],
        angles: &'a [f32],
    ) -> Result<DescriptorSet<'a>, MatchingError> {
        if angles.len() != descriptors.len() {
            return Err(MatchingError::AngleCountMismatch {
                descriptors: descriptors.len(),
                angles: angles.len(),
            });
        }
        Ok(DescriptorSet { descriptors, angles: Some(angles) })
    }

    pub fn len(&self) -> usize {
        self.descriptors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.descriptors.is_empty()
    }
}

/// A query feature matched to a map point (indices into the two [`DescriptorSet`]s).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Match {
    pub query: u32,
    pub map: u32,
    pub distance: u32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchOptions {
    /// Lowe ratio: accept iff `best < ratio · second_best` (0.7–0.8; ORB-SLAM uses 0.75).
    pub ratio: f32,
    /// Accept iff `best ≤ max_distance` (see [`TH_LOW`], [`TH_HIGH`]).
    pub max_distance: u32,
    /// Apply the rotation-consistency histogram (needs angles on both sides).
    pub check_orientation: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        MatchOptions { ratio: 0.75, max_distance: TH_LOW, check_orientation: true }
    }
}

/// Descriptors as 4 × u64 once, so the inner loop is 4 XOR + 4 POPCNT.
fn to_words(d: &[Descriptor]) -> Vec<[u64; 4]> {
    d.iter().map(Descriptor::words).collect()
}

#[inline]
fn hamming(a: &[u64; 4], b: &[u64; 4]) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

/// Best and second-best distance of `q` among `candidates` → a match if it passes the tests.
#[inline]
fn nearest(
    q: &[u64; 4],
    qi: u32,
    map: &[[u64; 4]],
    candidates: impl Iterator<Item = u32>,
    o: &MatchOptions,
) -> Option<Match> {
    let (mut best, mut second, mut best_idx) = (u32::MAX, u32::MAX, u32::MAX);
    for mi in candidates {
        let d = hamming(q, &map[mi as usize]);
        if d < best {
            second = best;
            best = d;
            best_idx = mi;
        } else if d < second {
            second = d;
        }
    }
    accept(qi, best, second, best_idx, o)
}

/// The ratio test and distance cap on a query's best / second-best distances.
#[inline]
fn accept(qi: u32, best: u32, second: u32, best_idx: u32, o: &MatchOptions) -> Option<Match> {
    let passes_ratio = second == u32::MAX || (best as f32) < o.ratio * second as f32;
    (best <= o.max_distance && passes_ratio).then_some(Match {
        query: qi,
        map: best_idx,
        distance: best,
    })
}

/// Greedy one-to-one by ascending distance: each map point keeps its best query (and each query
/// its best map point). Ties resolve to the lower index, so results are deterministic.
fn one_to_one(mut candidates: Vec<Match>, n_query: usize, n_map: usize) -> Vec<Match> {
    candidates.sort_unstable_by_key(|m| (m.distance, m.query, m.map));
    let (mut q_used, mut m_used) = (vec![false; n_query], vec![false; n_map]);
    let mut out = Vec::with_capacity(candidates.len());
    for m in candidates {
        let (q, p) = (m.query as usize, m.map as usize);
        if !q_used[q] && !m_used[p] {
            q_used[q] = true;
            m_used[p] = true;
            out.push(m);
        }
    }
    out.sort_unstable_by_key(|m| m.query);
    out
}

fn finish(
    candidates: Vec<Match>,
    query: &DescriptorSet,
    map: &DescriptorSet,
    o: &MatchOptions,
) -> Vec<Match> {
    let matches = one_to_one(candidates, query.len(), map.len());
    match (o.check_orientation, query.angles, map.angles) {
        (true, Some(qa), Some(ma)) => {
            let keep = rotation_consistent(&matches, qa, ma);
            matches.into_iter().zip(keep).filter_map(|(m, k)| k.then_some(m)).collect()
        }
        _ => matches,
    }
}

/// Map descriptors per tile of the brute-force loop: 512 × 32 B = 16 KB stays in L1 while every
/// query streams past it, however large the candidate's map is.
const MAP_TILE: usize = 512;

/// Every query descriptor against every map descriptor. Sorted by query index.
pub fn match_brute_force(
    query: &DescriptorSet,
    map: &DescriptorSet,
    options: &MatchOptions,
) -> Vec<Match> {
    let (qw, mw) = (to_words(query.descriptors), to_words(map.descriptors));
    // Running best / second-best per query across map tiles.
    let mut best = vec![(u32::MAX, u32::MAX, u32::MAX); qw.len()];
    for (t, tile) in mw.chunks(MAP_TILE).enumerate() {
        let base = (t * MAP_TILE) as u32;
        for (q, b) in qw.iter().zip(best.iter_mut()) {
            let (mut d1, mut d2, mut i1) = *b;
            for (k, m) in tile.iter().enumerate() {
                let d = hamming(q, m);
                if d < d1 {
                    d2 = d1;
                    d1 = d;
                    i1 = base + k as u32;
                } else if d < d2 {
                    d2 = d;
                }
            }
            *b = (d1, d2, i1);
        }
    }
    let candidates = best
        .iter()
        .enumerate()
        .filter_map(|(qi, &(d1, d2, i1))| accept(qi as u32, d1, d2, i1, options))
        .collect();
    finish(candidates, query, map, options)
}

/// A BoW feature vector: `(node id, feature indices)` pairs, strictly sorted by node.
pub type FeatureVector = [(u32, Vec<u32>)];

fn validate(fv: &FeatureVector, len: usize) -> Result<(), MatchingError> {
    for (k, w) in fv.windows(2).enumerate() {
        if w[0].0 >= w[1].0 {
            return Err(MatchingError::UnsortedFeatureVector(k + 1));
        }
    }
    for (_, idx) in fv {
        if let Some(&index) = idx.iter().find(|&&i| i as usize >= len) {
            return Err(MatchingError::IndexOutOfRange { index, len });
        }
    }
    Ok(())
}

/// Only pairs that fall into the same vocabulary node are compared (merge-join of the two
/// sorted feature vectors): ~k× fewer distance computations than brute force with the
/// node's `k` branches per level. The ratio test is within the node, as in ORB-SLAM.
pub fn match_by_feature_vectors(
    query: &DescriptorSet,
    query_fv: &FeatureVector,
    map: &DescriptorSet,
    map_fv: &FeatureVector,
    options: &MatchOptions,
) -> Result<Vec<Match>, MatchingError> {
    validate(query_fv, query.len())?;
    validate(map_fv, map.len())?;
    let (qw, mw) = (to_words(query.descriptors), to_words(map.descriptors));
    let mut candidates = Vec::new();
    let (mut i, mut j) = (0, 0);
    while i < query_fv.len() && j < map_fv.len() {
        let (qn, mn) = (query_fv[i].0, map_fv[j].0);
        if qn < mn {
            i += 1;
        } else if mn < qn {
            j += 1;
        } else {
            let map_idx = &map_fv[j].1;
            for &qi in &query_fv[i].1 {
                if let Some(m) =
                    nearest(&qw[qi as usize], qi, &mw, map_idx.iter().copied(), options)
                {
                    candidates.push(m);
                }
            }
            i += 1;
            j += 1;
        }
    }
    Ok(finish(candidates, query, map, options))
}

#[cfg(test)]
mod tests {
    use super::*;
    use lifemap_geometry::rng::SplitMix64;

    fn random_descriptor(rng: &mut SplitMix64) -> Descriptor {
        Descriptor::from_words([rng.next_u64(), rng.next_u64(), rng.next_u64(), rng.next_u64()])
    }

    fn flipped(d: &Descriptor, bits: usize, rng: &mut SplitMix64) -> Descriptor {
        let mut out = *d;
        let mut done = Vec::new();
        while done.len() < bits {
            let b = rng.below(256);
            if !done.contains(&b) {
                out.flip(b);
                done.push(b);
            }
        }
        out
    }

    /// Map of `n_map` random descriptors; query = the first `n_true` map points (permuted, with
    /// ≤ 20 flipped bits) followed by `n_noise` unrelated descriptors. Returns the expected pairs.
    fn planted(
        n_map: usize,
        n_true: usize,
        n_noise: usize,
        seed: u64,
    ) -> (Vec<Descriptor>, Vec<Descriptor>, Vec<(u32, u32)>) {
        let mut rng = SplitMix64::new(seed);
        let map: Vec<Descriptor> = (0..n_map).map(|_| random_descriptor(&mut rng)).collect();
        let mut query = Vec::new();
        let mut truth = Vec::new();
        for k in 0..n_true {
            let target = (k * 7919) % n_map;
            query.push(flipped(&map[target], rng.below(21), &mut rng));
            truth.push((k as u32, target as u32));
        }
        for _ in 0..n_noise {
            query.push(random_descriptor(&mut rng));
        }
        (query, map, truth)
    }

    #[test]
    fn brute_force_finds_planted_matches_only() {
        let (query, map, truth) = planted(500, 200, 100, 1);
        let m = match_brute_force(
            &DescriptorSet::new(&query),
            &DescriptorSet::new(&map),
            &MatchOptions::default(),
        );
        let got: Vec<(u32, u32)> = m.iter().map(|m| (m.query, m.map)).collect();
        // Random 256-bit descriptors are ~128 bits apart, far beyond the cap of 50.
        assert_eq!(got, truth);
        assert!(m.iter().all(|m| m.distance <= 20));
    }

    #[test]
    fn ratio_cap_and_one_to_one() {
        let mut rng = SplitMix64::new(2);
        let a = random_descriptor(&mut rng);
        let b = flipped(&a, 30, &mut rng); // b is 30 bits from a
        let map = vec![a, b];
        // Query 0 is 10 bits from a and ≤ 40 from b: ratio 10/… passes; query 1 sits between.
        let q0 = flipped(&a, 10, &mut rng);
        let mut q1 = a;
        let mut flipped_bits = 0;
        for i in 0..256 {
            if a.bit(i) != b.bit(i) && flipped_bits < 15 {
                q1.flip(i);
                flipped_bits += 1;
            }
        }
        let o = MatchOptions { check_orientation: false, ..MatchOptions::default() };
        let m = match_brute_force(&DescriptorSet::new(&[q1]), &DescriptorSet::new(&map), &o);
        assert!(m.is_empty(), "equidistant query must fail the ratio test: {m:?}");
        // Two queries near a: only the closer one keeps it (one-to-one).
        let q2 = flipped(&a, 3, &mut rng);
        let m = match_brute_force(&DescriptorSet::new(&[q0, q2]), &DescriptorSet::new(&[a]), &o);
        assert_eq!(m, vec![Match { query: 1, map: 0, distance: 3 }]);
        // Distance cap.
        let far = flipped(&a, 60, &mut rng);
        assert!(
            match_brute_force(&DescriptorSet::new(&[far]), &DescriptorSet::new(&[a]), &o)
                .is_empty()
        );
        let loose = MatchOptions { max_distance: TH_HIGH, ..o };
        assert_eq!(
            match_brute_force(&DescriptorSet::new(&[far]), &DescriptorSet::new(&[a]), &loose).len(),
            1
        );
    }

    #[test]
    fn feature_vectors_covering_everything_equal_brute_force() {
        let (query, map, _) = planted(1300, 150, 80, 3); // > 2 tiles of the brute-force loop
        let (qs, ms) = (DescriptorSet::new(&query), DescriptorSet::new(&map));
        let o = MatchOptions::default();
        let brute = match_brute_force(&qs, &ms, &o);
        let qfv = vec![(7u32, (0..query.len() as u32).collect::<Vec<_>>())];
        let mfv =
            vec![(2u32, vec![]), (7u32, (0..map.len() as u32).collect::<Vec<_>>()), (9, vec![0])];
        let restricted = match_by_feature_vectors(&qs, &qfv, &ms, &mfv, &o).unwrap();
        assert_eq!(brute, restricted);
        // A real partition can only lose matches (pairs split across nodes), never invent them.
        let qfv: Vec<(u32, Vec<u32>)> =
            (0..4).map(|n| (n, (0..query.len() as u32).filter(|i| i % 4 == n).collect())).collect();
        let mfv: Vec<(u32, Vec<u32>)> =
            (0..4).map(|n| (n, (0..map.len() as u32).filter(|i| i % 4 == n).collect())).collect();
        let part = match_by_feature_vectors(&qs, &qfv, &ms, &mfv, &o).unwrap();
        assert!(
            !part.is_empty() && part.iter().all(|m| brute.contains(m) && m.query % 4 == m.map % 4)
        );
    }

    #[test]
    fn malformed_feature_vectors_are_errors() {
        let d = [Descriptor::default(); 2];
        let s = DescriptorSet::new(&d);
        let o = MatchOptions::default();
        let ok = vec![(1u32, vec![0u32, 1])];
        let unsorted = vec![(3u32, vec![0u32]), (1, vec![1])];
        let out_of_range = vec![(1u32, vec![5u32])];
        assert_eq!(
            match_by_feature_vectors(&s, &unsorted, &s, &ok, &o),
            Err(MatchingError::UnsortedFeatureVector(1))
        );
        assert!(matches!(
            match_by_feature_vectors(&s, &ok, &s, &out_of_range, &o),
            Err(MatchingError::IndexOutOfRange { index: 5, .. })
        ));
        assert!(DescriptorSet::with_angles(&d, &[0.0]).is_err());
    }

    #[test]
    fn rotation_histogram_removes_inconsistent_matches() {
        let (query, map, truth) = planted(400, 200, 0, 4);
        let mut rng = SplitMix64::new(5);
        let map_angles: Vec<f32> = (0..map.len()).map(|_| rng.range(0.0, 360.0) as f32).collect();
        // True matches: query keypoints rotated by −40° ± 4° w.r.t. the map's; every 10th query
        // gets a random angle (an inconsistent match).
        let mut query_angles = vec![0f32; query.len()];
        let mut inconsistent = Vec::new();
        for &(q, m) in &truth {
            let a = if q % 10 == 0 {
                inconsistent.push(q);
                rng.range(0.0, 360.0)
            } else {
                map_angles[m as usize] as f64 + 40.0 + rng.range(-4.0, 4.0)
            };
            query_angles[q as usize] = a.rem_euclid(360.0) as f32;
        }
        let qs = DescriptorSet::with_angles(&query, &query_angles).unwrap();
        let ms = DescriptorSet::with_angles(&map, &map_angles).unwrap();
        let m = match_brute_force(&qs, &ms, &MatchOptions::default());
        let kept_consistent = m.iter().filter(|m| m.query % 10 != 0).count();
        assert_eq!(kept_consistent, 180, "all consistent matches survive");
        // Inconsistent ones survive only if they happen to land in the kept bins (≤ 3 of 30).
        let kept_bad = m.iter().filter(|m| m.query % 10 == 0).count();
        assert!(kept_bad <= 5, "{kept_bad} of {} inconsistent matches kept", inconsistent.len());
        let unchecked = match_brute_force(
            &qs,
            &ms,
            &MatchOptions { check_orientation: false, ..MatchOptions::default() },
        );
        assert_eq!(unchecked.len(), 200);
    }
}
