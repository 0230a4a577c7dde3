//! The correspondence search: the map points of every retrieved place (candidate keyframe +
//! covisible neighbours), matched once against the query with a **spatially aware ratio test**.
//!
//! Why one search over the union of places instead of one per place: warehouses are aliased
//! (the same rack template in every bay and on both faces of a row). A query descriptor of a
//! template landmark matches each copy equally well, and each copy is geometrically consistent
//! with *its* place, so per-place matching hands RANSAC a coherent wrong inlier set and the
//! binomial gate (which models random wrong matches) cannot object. Here a match must be
//! distinctive against every point of every retrieved place that lies farther than
//! `separation_m` from it (Lowe's ratio, second neighbour taken only at a different location,
//! so two ids of one physical point do not veto each other). Copies are then rejected wherever
//! they appear, and each place keeps the evidence only it explains (unique texture).

use nalgebra::{Point2, Point3};

use super::hash::IdSlots;
use super::map::{KeyframeView, MapView};
use crate::features::{Descriptor, Keypoint};
use crate::matching::{Match, MatchOptions, rotation_consistent};
use crate::retrieval::{KeyframeId, MapPointId};
use crate::vocab::{FeatureVector, Vocabulary};

/// Maximum number of retrieved places per search (`RelocConfig::top_k`). The exhaustive search
/// of a small map ([`super::Relocalizer::relocalize_exhaustive`]) has one place per keyframe:
/// [`GroupUnion::groups_of`] holds as many bits per point as there are places.
pub const MAX_GROUPS: usize = 64;

/// The unique map points of all places, each with one representative observation: the first
/// member (best place first, candidate before neighbours) that sees it.
///
/// Lives in [`super::RelocScratch`]: every buffer is cleared, not freed, between queries, so a
/// warmed-up relocalizer gathers ~10⁵ observations without touching the allocator.
#[derive(Debug, Default)]
pub(crate) struct GroupUnion {
    pub ids: Vec<MapPointId>,
    /// The representative observation: (index into [`Sources`], keypoint index).
    observed_at: Vec<(u32, u32)>,
    /// Map-frame positions, fetched on first use (see [`GroupUnion::position`]).
    positions: Vec<Option<Point3<f64>>>,
    fetched: Vec<bool>,
    pub words: Vec<[u64; 4]>,
    /// Keypoint angles of the representative observations; filled for matched points only
    /// (the rotation histogram reads nothing else).
    pub angles: Vec<f32>,
    /// Bit `p` of point `i`'s `stride` words (`groups_of[i * stride + p / 64]`) set iff place
    /// `p` observes the point.
    pub groups_of: Vec<u64>,
    /// Words of `groups_of` per point: ⌈places / 64⌉.
    stride: usize,
    /// Per entry of the query's feature vector (same order), the union points under that
    /// vocabulary node: the candidates of node-restricted matching...
    by_query_node: Vec<Vec<u32>>,
    /// ... and their descriptors, contiguous: the search streams them.
    by_query_node_words: Vec<Vec<[u64; 4]>>,
    /// Point id → union index.
    index_of: IdSlots,
    /// Keyframe id → its range in `keyframe_points` (a keyframe shared by several places is
    /// read once; revisits only mark its points as seen by the new place).
    keyframe_slot: IdSlots,
    keyframe_ranges: Vec<(u32, u32)>,
    keyframe_points: Vec<u32>,
    query_words: Vec<[u64; 4]>,
    /// Candidates of one query descriptor within [`ratio_bound`] of `max_distance`.
    near: Vec<(u32, u32)>,
    /// Per keypoint of the keyframe being gathered: its query bucket, [`NO_BUCKET`] or
    /// [`NOT_INDEXED`].
    kp_bucket: Vec<u32>,
}

/// A keypoint whose node the query does not share: in the union, in no bucket.
const NO_BUCKET: u32 = u32::MAX;
/// A keypoint missing from its keyframe's feature vector (a stopped word): not in the union.
const NOT_INDEXED: u32 = u32::MAX - 1;

/// The keyframes that contributed points to a [`GroupUnion`], borrowed from the map for the
/// duration of one query: positions and angles are read from them only for the few points a
/// query descriptor comes close to, instead of being copied for all ~2.5·10⁴.
pub(crate) struct Sources<'m, M: MapView> {
    map: &'m M,
    keyframes: Vec<Source<'m>>,
}

struct Source<'m> {
    view: KeyframeView<'m>,
    /// `MapView::positions_in_map` (None: fall back to `point_in_map`).
    positions: Option<&'m [Option<Point3<f64>>]>,
}

#[inline]
fn hamming(a: &[u64; 4], b: &[u64; 4]) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

impl GroupUnion {
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    fn clear(&mut self, query_fv: &FeatureVector, places: usize) {
        self.stride = places.div_ceil(64).max(1);
        self.ids.clear();
        self.observed_at.clear();
        self.positions.clear();
        self.fetched.clear();
        self.words.clear();
        self.angles.clear();
        self.groups_of.clear();
        let nodes = query_fv.len();
        self.by_query_node.iter_mut().for_each(Vec::clear);
        self.by_query_node_words.iter_mut().for_each(Vec::clear);
        if self.by_query_node.len() < nodes {
            self.by_query_node.resize_with(nodes, Vec::new);
            self.by_query_node_words.resize_with(nodes, Vec::new);
        }
        self.index_of.clear();
        self.keyframe_slot.clear();
        self.keyframe_ranges.clear();
        self.keyframe_points.clear();
    }

    /// Gather the points of every place (`places[p]` = its member keyframes) into this
    /// (reused) union. Only keyframes in the map frame contribute. Points are bucketed by the
    /// entries of `query_fv` they share a node with; without a vocabulary (or an empty
    /// `query_fv`) nothing is bucketed and only the brute-force search can match.
    pub fn gather<'m, M: MapView>(
        &mut self,
        map: &'m M,
        places: &[Vec<KeyframeId>],
        vocab: Option<&Vocabulary>,
        levels_up: u32,
        query_fv: &FeatureVector,
    ) -> Sources<'m, M> {
        self.clear(query_fv, places.len());
        let mut sources = Sources { map, keyframes: Vec::with_capacity(places.len() * 8) };
        let query_nodes = query_fv.entries();
        for (p, members) in places.iter().enumerate() {
            let (word, bit) = (p / 64, 1u64 << (p % 64));
            for &kf in members {
                let next_slot = self.keyframe_ranges.len() as u32;
                let (slot, fresh) =
                    self.keyframe_slot.get_or_insert(kf.0.cast_unsigned(), || next_slot);
                if !fresh {
                    let (a, b) = self.keyframe_ranges[slot as usize];
                    for &i in &self.keyframe_points[a as usize..b as usize] {
                        self.groups_of[i as usize * self.stride + word] |= bit;
                    }
                    continue;
                }
                let start = self.keyframe_points.len() as u32;
                if let Some(view) = map.keyframe(kf).filter(|v| v.in_map_frame()) {
                    let positions = map.positions_in_map(kf);
                    let source = sources.keyframes.len() as u32;
                    sources.keyframes.push(Source { view, positions });
                    let vocab = vocab.filter(|_| !query_nodes.is_empty());
                    let recomputed: FeatureVector;
                    let fv = match (view.feature_vector, vocab) {
                        (Some(fv), Some(_)) => fv,
                        (None, Some(vocab)) => {
                            recomputed =
                                vocab.transform_with_features(view.descriptors, levels_up).1;
                            &recomputed
                        }
                        (_, None) => {
                            // Nothing to bucket by: every keypoint, in order.
                            for kp in 0..view.keypoints.len() as u32 {
                                self.add_observation(&view, positions, source, kp, word, bit, None);
                            }
                            let end = self.keyframe_points.len() as u32;
                            self.keyframe_ranges.push((start, end));
                            continue;
                        }
                    };
                    // Each keypoint's query bucket, then the keypoints in index order: the
                    // keyframe's arrays are read sequentially, not node by node.
                    let mut kp_bucket = std::mem::take(&mut self.kp_bucket);
                    kp_bucket.clear();
                    kp_bucket.resize(view.points.len(), NOT_INDEXED);
                    let mut q = 0usize;
                    for (node, kps) in fv.entries() {
                        // Both feature vectors are sorted by node: merge to the query's entry.
                        while q < query_nodes.len() && query_nodes[q].0 < *node {
                            q += 1;
                        }
                        let shared = q < query_nodes.len() && query_nodes[q].0 == *node;
                        let bucket = if shared { q as u32 } else { NO_BUCKET };
                        for &kp in kps {
                            if let Some(b) = kp_bucket.get_mut(kp as usize) {
                                *b = bucket;
                            }
                        }
                    }
                    for (kp, &b) in kp_bucket.iter().enumerate() {
                        if b != NOT_INDEXED {
                            let bucket = (b != NO_BUCKET).then_some(b as usize);
                            self.add_observation(
                                &view, positions, source, kp as u32, word, bit, bucket,
                            );
                        }
                    }
                    self.kp_bucket = kp_bucket;
                }
                let end = self.keyframe_points.len() as u32;
                self.keyframe_ranges.push((start, end));
            }
        }
        sources
    }

    /// Add keypoint `k` of `view` (if it observes a usable point) for the place whose bit is
    /// `bit` in word `word` of the point's place set.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn add_observation(
        &mut self,
        view: &KeyframeView<'_>,
        positions: Option<&[Option<Point3<f64>>]>,
        source: u32,
        kp: u32,
        word: usize,
        bit: u64,
        bucket: Option<usize>,
    ) {
        let k = kp as usize;
        let Some(Some(pid)) = view.points.get(k) else {
            return;
        };
        // A cached position of `None` means "not in the map frame": the point can never be a
        // correspondence, so it does not join the union.
        if positions.is_some_and(|ps| !matches!(ps.get(k), Some(Some(_)))) {
            return;
        }
        let Some(d) = view.descriptors.get(k) else {
            return;
        };
        let next = self.ids.len() as u32;
        let (i, fresh) = self.index_of.get_or_insert(*pid, || next);
        self.keyframe_points.push(i);
        if !fresh {
            self.groups_of[i as usize * self.stride + word] |= bit;
            return;
        }
        self.ids.push(*pid);
        self.observed_at.push((source, kp));
        self.positions.push(None);
        self.fetched.push(false);
        self.words.push(d.words());
        self.angles.push(0.0);
        let first = self.groups_of.len();
        self.groups_of.resize(first + self.stride, 0);
        self.groups_of[first + word] = bit;
        if let Some(b) = bucket {
            self.by_query_node[b].push(i);
            self.by_query_node_words[b].push(d.words());
        }
    }

    /// Map-frame position of union point `i`, fetched from the map on first use: only the
    /// points a query descriptor comes close to are ever looked up (a few hundred of ~10⁴).
    fn position(&mut self, sources: &Sources<'_, impl MapView>, i: u32) -> Option<Point3<f64>> {
        let i = i as usize;
        if !self.fetched[i] {
            self.fetched[i] = true;
            let (s, k) = self.observed_at[i];
            self.positions[i] = match sources.keyframes[s as usize].positions {
                Some(ps) => ps.get(k as usize).copied().flatten(),
                None => sources.map.point_in_map(self.ids[i]),
            };
        }
        self.positions[i]
    }

    /// Best point for `q` among the points of query bucket `bucket` (all points: `None`), if
    /// within `max_distance`, and the best distance among the candidates farther than `sep`
    /// from it. Only candidates that could fail the ratio test (`d ≤ ⌈d1 / ratio⌉`) matter,
    /// and `d1 ≤ max_distance`, so one pass keeps those within `⌈max_distance / ratio⌉`
    /// (a handful of ~10⁴) and only they are looked at again; only they need a position.
    fn nearest_distinct(
        &mut self,
        sources: &Sources<'_, impl MapView>,
        q: &[u64; 4],
        bucket: Option<usize>,
        sep_sq: f64,
        options: &MatchOptions,
        near: &mut Vec<(u32, u32)>,
    ) -> Option<(u32, u32, u32)> {
        near.clear();
        let cap = ratio_bound(options.max_distance, options.ratio).max(options.max_distance);
        match bucket {
            Some(b) => {
                within(q, &self.by_query_node_words[b], cap, near);
                let points = &self.by_query_node[b];
                near.iter_mut().for_each(|c| c.0 = points[c.0 as usize]);
            }
            None => within(q, &self.words, cap, near),
        }
        // First of the closest, in candidate order.
        let (mut i1, mut d1) = (u32::MAX, u32::MAX);
        for &(i, d) in near.iter() {
            if d < d1 {
                (i1, d1) = (i, d);
            }
        }
        if i1 == u32::MAX || d1 > options.max_distance {
            return None;
        }
        let p1 = self.position(sources, i1)?;
        let relevant = ratio_bound(d1, options.ratio);
        let mut d2 = u32::MAX;
        for &(i, d) in near.iter() {
            if i == i1 || d >= d2 || d > relevant {
                continue;
            }
            let far = self.position(sources, i).is_none_or(|p| (p - p1).norm_squared() > sep_sq);
            if far {
                d2 = d;
            }
        }
        Some((i1, d1, d2))
    }

    /// One-to-one matches of the query against the union: within vocabulary nodes (the
    /// buckets [`GroupUnion::gather`] filled for this `query_fv`), or by brute force over all
    /// points when the node search finds fewer than `brute_force_below`.
    pub fn match_query(
        &mut self,
        sources: &Sources<'_, impl MapView>,
        query: &[Descriptor],
        query_fv: &FeatureVector,
        options: &MatchOptions,
        separation_m: f64,
        brute_force_below: usize,
    ) -> UnionMatches {
        let sep_sq = separation_m * separation_m;
        let mut qw = std::mem::take(&mut self.query_words);
        qw.clear();
        qw.extend(query.iter().map(Descriptor::words));
        let mut near = std::mem::take(&mut self.near);
        let mut by_node = Judged::default();
        for (b, (_, query_kps)) in query_fv.entries().iter().enumerate() {
            if self.by_query_node[b].is_empty() {
                continue;
            }
            for &qi in query_kps {
                let Some(q) = qw.get(qi as usize) else {
                    continue;
                };
                let r = self.nearest_distinct(sources, q, Some(b), sep_sq, options, &mut near);
                by_node.judge(qi, r, options);
            }
        }
        let mut chosen = by_node;
        if chosen.matches.len() < brute_force_below && !self.ids.is_empty() {
            let mut brute = Judged::default();
            for (qi, q) in qw.iter().enumerate() {
                let r = self.nearest_distinct(sources, q, None, sep_sq, options, &mut near);
                brute.judge(qi as u32, r, options);
            }
            if brute.matches.len() > chosen.matches.len() {
                chosen = brute;
            }
        }
        self.query_words = qw;
        self.near = near;
        let matches = one_to_one(chosen.matches, query.len(), self.len());
        for m in &matches {
            let (s, k) = self.observed_at[m.map as usize];
            let view = &sources.keyframes[s as usize].view;
            self.angles[m.map as usize] =
                view.keypoints.get(k as usize).map_or(-1.0, |kp| kp.angle);
        }
        UnionMatches { matches, vetoed_by_copies: chosen.vetoed }
    }

    /// The matches of place `p`, filtered by the rotation histogram when asked.
    pub fn matches_of_place(
        &self,
        matches: &[Match],
        p: usize,
        query_angles: &[f32],
        check_orientation: bool,
    ) -> Vec<Match> {
        let (word, bit) = (p / 64, 1u64 << (p % 64));
        let own: Vec<Match> = matches
            .iter()
            .filter(|m| self.groups_of[m.map as usize * self.stride + word] & bit != 0)
            .copied()
            .collect();
        if !check_orientation {
            return own;
        }
        let keep = rotation_consistent(&own, query_angles, &self.angles);
        own.into_iter().zip(keep).filter_map(|(m, k)| k.then_some(m)).collect()
    }
}

/// `⌈d / ratio⌉`: the largest second-neighbour distance that can fail the ratio test for a best
/// distance `d`.
fn ratio_bound(d: u32, ratio: f32) -> u32 {
    (d as f32 / ratio.max(1e-3)).ceil() as u32
}

/// Push `(k, distance)` for every `words[k]` within Hamming distance `cap` of `q`, in order.
/// With a 4-level vocabulary the direct index is the root, so this scans every point of the
/// places for every query descriptor (~10⁷ distances): AVX-512 VPOPCNTDQ where the CPU has it.
fn within(q: &[u64; 4], words: &[[u64; 4]], cap: u32, out: &mut Vec<(u32, u32)>) {
    #[cfg(target_arch = "x86_64")]
    let done = if std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512vpopcntdq")
    {
        // SAFETY: the CPU supports the features `within_avx512` is compiled for.
        unsafe { within_avx512(q, words, cap, out) }
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    for (k, w) in words.iter().enumerate().skip(done) {
        let d = hamming(q, w);
        if d <= cap {
            out.push((k as u32, d));
        }
    }
}

/// [`within`] over the first `8 · ⌊len / 8⌋` words, eight at a time; returns how many it read.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vpopcntdq")]
unsafe fn within_avx512(
    q: &[u64; 4],
    words: &[[u64; 4]],
    cap: u32,
    out: &mut Vec<(u32, u32)>,
) -> usize {
    use std::arch::x86_64::*;
    // Distances come out in lane order [0, 2, 1, 3, 4, 6, 5, 7] of the block (see below).
    const LANE: [usize; 8] = [0, 2, 1, 3, 4, 6, 5, 7];
    let qw = q.map(|w| w as i64);
    let q2 = _mm512_set_epi64(qw[3], qw[2], qw[1], qw[0], qw[3], qw[2], qw[1], qw[0]);
    let cap = _mm512_set1_epi64(i64::from(cap));
    let blocks = words.len() / 8;
    let base = words.as_ptr().cast::<i64>();
    let mut lanes = [0u64; 8];
    for b in 0..blocks {
        // Per register two descriptors: lanes 0–3 and 4–7 are their words' popcounts.
        let count = |r: usize| {
            // SAFETY: block `b` holds 8 descriptors = 4 registers of 8 u64 inside `words`.
            let v = unsafe { _mm512_loadu_epi64(base.add(32 * b + 8 * r)) };
            _mm512_popcnt_epi64(_mm512_xor_si512(v, q2))
        };
        let (c0, c1, c2, c3) = (count(0), count(1), count(2), count(3));
        // Pairwise sums within 128-bit lanes, then across them: 8 distances.
        let s01 = _mm512_add_epi64(_mm512_unpacklo_epi64(c0, c1), _mm512_unpackhi_epi64(c0, c1));
        let s23 = _mm512_add_epi64(_mm512_unpacklo_epi64(c2, c3), _mm512_unpackhi_epi64(c2, c3));
        let d = _mm512_add_epi64(
            _mm512_shuffle_i64x2::<0b10_00_10_00>(s01, s23),
            _mm512_shuffle_i64x2::<0b11_01_11_01>(s01, s23),
        );
        let near = _mm512_cmple_epu64_mask(d, cap);
        if near != 0 {
            // SAFETY: `lanes` is 8 u64.
            unsafe { _mm512_storeu_epi64(lanes.as_mut_ptr().cast(), d) };
            for (j, &lane) in LANE.iter().enumerate() {
                if near >> lane & 1 != 0 {
                    out.push(((8 * b + j) as u32, lanes[lane] as u32));
                }
            }
        }
    }
    8 * blocks
}

/// Accepted matches and vetoes of one search pass.
#[derive(Debug, Default)]
struct Judged {
    matches: Vec<Match>,
    vetoed: usize,
}

impl Judged {
    /// Distance cap and the spatially aware ratio test on `(best, d1, d2)`.
    fn judge(&mut self, qi: u32, r: Option<(u32, u32, u32)>, o: &MatchOptions) {
        let Some((i1, d1, d2)) = r else {
            return;
        };
        if d1 > o.max_distance {
            return;
        }
        if d2 == u32::MAX || (d1 as f32) < o.ratio * d2 as f32 {
            self.matches.push(Match { query: qi, map: i1, distance: d1 });
        } else {
            self.vetoed += 1;
        }
    }
}

/// Result of [`GroupUnion::match_query`].
#[derive(Debug, Clone, Default)]
pub(crate) struct UnionMatches {
    pub matches: Vec<Match>,
    /// Query features whose best point has a near-equal copy at another location (rejected by
    /// the spatially aware ratio test): the evidence for "this scene repeats in the map".
    pub vetoed_by_copies: usize,
}

/// Greedy one-to-one by ascending distance (ties to the lower index).
fn one_to_one(mut candidates: Vec<Match>, n_query: usize, n_map: usize) -> Vec<Match> {
    candidates.sort_unstable_by_key(|m| (m.distance, m.query, m.map));
    let (mut q_used, mut m_used) = (vec![false; n_query], vec![false; n_map]);
    candidates.retain(|m| {
        let (q, p) = (m.query as usize, m.map as usize);
        let fresh = !q_used[q] && !m_used[p];
        if fresh {
            q_used[q] = true;
            m_used[p] = true;
        }
        fresh
    });
    candidates
}

/// The 2-D–3-D pairs of `matches` for PnP.
pub(crate) fn correspondences(
    matches: &[Match],
    keypoints: &[Keypoint],
    union: &GroupUnion,
) -> (Vec<Point3<f64>>, Vec<Point2<f64>>) {
    matches
        .iter()
        .filter_map(|m| {
            let kp = keypoints.get(m.query as usize)?;
            let p = union.positions.get(m.map as usize).copied().flatten()?;
            Some((p, Point2::new(kp.x as f64, kp.y as f64)))
        })
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use lifemap_geometry::rng::SplitMix64;

    /// The vector path of `within` gives the plain loop's answer (order included).
    #[test]
    fn within_matches_the_scalar_scan() {
        let mut rng = SplitMix64::new(11);
        let mut word = || {
            let mut w = [0u64; 4];
            w.iter_mut().for_each(|x| *x = rng.next_u64());
            w
        };
        for n in [0, 1, 7, 8, 9, 31, 64, 200] {
            let q = word();
            let mut words: Vec<[u64; 4]> = (0..n).map(|_| word()).collect();
            // Some near copies of the query so that hits occur at every lane.
            for (k, w) in words.iter_mut().enumerate().filter(|(k, _)| k % 3 == 0) {
                *w = q;
                for bit in 0..(k * 7) % 90 {
                    w[bit % 4] ^= 1 << ((bit * 13) % 64);
                }
            }
            for cap in [0, 20, 67, 128, 256] {
                let mut fast = Vec::new();
                within(&q, &words, cap, &mut fast);
                let slow: Vec<(u32, u32)> = words
                    .iter()
                    .enumerate()
                    .map(|(k, w)| (k as u32, hamming(&q, w)))
                    .filter(|&(_, d)| d <= cap)
                    .collect();
                assert_eq!(fast, slow, "n = {n}, cap = {cap}");
            }
        }
    }
}
