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

use super::hash::IdHashMap;
use super::map::MapView;
use crate::features::{Descriptor, Keypoint};
use crate::matching::{Match, MatchOptions, rotation_consistent};
use crate::retrieval::{KeyframeId, MapPointId};
use crate::vocab::{FeatureVector, Vocabulary};

/// Maximum number of places per search (one bit each in [`PlaceUnion::places_of`]).
pub const MAX_PLACES: usize = 64;

/// The unique map points of all places, each with one representative observation: the first
/// member (best place first, candidate before neighbours) that sees it.
#[derive(Debug, Default)]
pub(crate) struct PlaceUnion {
    pub ids: Vec<MapPointId>,
    /// Lazily fetched map-frame positions (see [`PlaceUnion::position`]).
    positions: Vec<Option<Point3<f64>>>,
    fetched: Vec<bool>,
    pub words: Vec<[u64; 4]>,
    pub angles: Vec<f32>,
    /// Bit `p` set iff place `p` observes the point.
    pub places_of: Vec<u64>,
    /// Direct index over the points: `(node, point indices)`, sorted by node.
    pub feature_vector: Vec<(u32, Vec<u32>)>,
}

#[inline]
fn hamming(a: &[u64; 4], b: &[u64; 4]) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

impl PlaceUnion {
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Gather the points of every place (`places[p]` = its member keyframes). Only keyframes in
    /// the map frame contribute; at most [`MAX_PLACES`] places are used.
    pub fn gather(
        map: &impl MapView,
        places: &[Vec<KeyframeId>],
        vocab: &Vocabulary,
        levels_up: u32,
    ) -> PlaceUnion {
        let mut out = PlaceUnion::default();
        let mut index_of: IdHashMap<MapPointId, u32> =
            IdHashMap::with_capacity_and_hasher(1 << 15, Default::default());
        let mut node_pairs: Vec<(u32, u32)> = Vec::new();
        // Neighbouring places share most members: a keyframe is read once, and revisits only
        // mark its (already gathered) points as seen by the new place.
        let mut gathered: IdHashMap<KeyframeId, Vec<u32>> = IdHashMap::default();
        for (p, members) in places.iter().enumerate().take(MAX_PLACES) {
            let bit = 1u64 << p;
            for &kf in members {
                if let Some(own) = gathered.get(&kf) {
                    for &i in own {
                        out.places_of[i as usize] |= bit;
                    }
                    continue;
                }
                let mut own: Vec<u32> = Vec::new();
                if let Some(view) = map.keyframe(kf).filter(|v| v.in_map_frame()) {
                    let recomputed: FeatureVector;
                    let fv = match view.feature_vector {
                        Some(fv) => fv,
                        None => {
                            recomputed =
                                vocab.transform_with_features(view.descriptors, levels_up).1;
                            &recomputed
                        }
                    };
                    own.reserve(view.points.len());
                    for (node, kps) in fv.entries() {
                        for &kp in kps {
                            let k = kp as usize;
                            let Some(Some(pid)) = view.points.get(k) else {
                                continue;
                            };
                            if let Some(&i) = index_of.get(pid) {
                                out.places_of[i as usize] |= bit;
                                own.push(i);
                                continue;
                            }
                            let (Some(d), Some(key)) =
                                (view.descriptors.get(k), view.keypoints.get(k))
                            else {
                                continue;
                            };
                            let idx = out.ids.len() as u32;
                            index_of.insert(*pid, idx);
                            out.ids.push(*pid);
                            out.positions.push(None);
                            out.fetched.push(false);
                            out.words.push(d.words());
                            out.angles.push(key.angle);
                            out.places_of.push(bit);
                            node_pairs.push((*node, idx));
                            own.push(idx);
                        }
                    }
                }
                gathered.insert(kf, own);
            }
        }
        node_pairs.sort_unstable();
        for (node, idx) in node_pairs {
            match out.feature_vector.last_mut() {
                Some(last) if last.0 == node => last.1.push(idx),
                _ => out.feature_vector.push((node, vec![idx])),
            }
        }
        out
    }

    /// Map-frame position of union point `i`, fetched from the map on first use: only the
    /// points a query descriptor comes close to are ever looked up (a few hundred of ~10⁴).
    fn position(&mut self, map: &impl MapView, i: u32) -> Option<Point3<f64>> {
        let i = i as usize;
        if !self.fetched[i] {
            self.fetched[i] = true;
            self.positions[i] = map.point_in_map(self.ids[i]);
        }
        self.positions[i]
    }

    /// Best point for `q` among `candidates` (if within `max_distance`), and the best distance
    /// among the candidates farther than `sep` from it. Only candidates that could fail the
    /// ratio test (`d < d1 / ratio`) need a position.
    #[allow(clippy::too_many_arguments)]
    fn nearest_distinct(
        &mut self,
        map: &impl MapView,
        q: &[u64; 4],
        candidates: &[u32],
        sep_sq: f64,
        options: &MatchOptions,
        distances: &mut Vec<u32>,
    ) -> Option<(u32, u32, u32)> {
        distances.clear();
        let (mut d1, mut i1) = (u32::MAX, u32::MAX);
        for &i in candidates {
            let d = hamming(q, &self.words[i as usize]);
            distances.push(d);
            if d < d1 {
                d1 = d;
                i1 = i;
            }
        }
        if i1 == u32::MAX || d1 > options.max_distance {
            return None;
        }
        let p1 = self.position(map, i1)?;
        let relevant = (d1 as f32 / options.ratio.max(1e-3)).ceil() as u32;
        let mut d2 = u32::MAX;
        for (&i, &d) in candidates.iter().zip(distances.iter()) {
            if i == i1 || d >= d2 || d > relevant {
                continue;
            }
            let far = self.position(map, i).is_none_or(|p| (p - p1).norm_squared() > sep_sq);
            if far {
                d2 = d;
            }
        }
        Some((i1, d1, d2))
    }

    /// One-to-one matches of the query against the union: within vocabulary nodes, or by brute
    /// force over all points when the node search finds fewer than `brute_force_below`.
    pub fn match_query(
        &mut self,
        map: &impl MapView,
        query: &[Descriptor],
        query_fv: &FeatureVector,
        options: &MatchOptions,
        separation_m: f64,
        brute_force_below: usize,
    ) -> UnionMatches {
        let sep_sq = separation_m * separation_m;
        let qw: Vec<[u64; 4]> = query.iter().map(Descriptor::words).collect();
        let mut distances = Vec::new();
        let mut by_node = Judged::default();
        let (mut i, mut j) = (0, 0);
        let qfv = query_fv.entries();
        while i < qfv.len() && j < self.feature_vector.len() {
            let (qn, mn) = (qfv[i].0, self.feature_vector[j].0);
            if qn < mn {
                i += 1;
            } else if mn < qn {
                j += 1;
            } else {
                let node_points = std::mem::take(&mut self.feature_vector[j].1);
                for &qi in &qfv[i].1 {
                    let Some(q) = qw.get(qi as usize) else {
                        continue;
                    };
                    let r = self.nearest_distinct(
                        map,
                        q,
                        &node_points,
                        sep_sq,
                        options,
                        &mut distances,
                    );
                    by_node.judge(qi, r, options);
                }
                self.feature_vector[j].1 = node_points;
                i += 1;
                j += 1;
            }
        }
        let mut chosen = by_node;
        if chosen.matches.len() < brute_force_below && !self.ids.is_empty() {
            let all: Vec<u32> = (0..self.len() as u32).collect();
            let mut brute = Judged::default();
            for (qi, q) in qw.iter().enumerate() {
                let r = self.nearest_distinct(map, q, &all, sep_sq, options, &mut distances);
                brute.judge(qi as u32, r, options);
            }
            if brute.matches.len() > chosen.matches.len() {
                chosen = brute;
            }
        }
        UnionMatches {
            matches: one_to_one(chosen.matches, query.len(), self.len()),
            vetoed_by_copies: chosen.vetoed,
        }
    }

    /// The matches of place `p`, filtered by the rotation histogram when asked.
    pub fn matches_of_place(
        &self,
        matches: &[Match],
        p: usize,
        query_angles: &[f32],
        check_orientation: bool,
    ) -> Vec<Match> {
        let bit = 1u64 << p;
        let own: Vec<Match> =
            matches.iter().filter(|m| self.places_of[m.map as usize] & bit != 0).copied().collect();
        if !check_orientation {
            return own;
        }
        let keep = rotation_consistent(&own, query_angles, &self.angles);
        own.into_iter().zip(keep).filter_map(|(m, k)| k.then_some(m)).collect()
    }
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

/// Result of [`PlaceUnion::match_query`].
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
    union: &PlaceUnion,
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
