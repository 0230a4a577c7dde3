//! The correspondence search of one place: the map points seen by a candidate keyframe and its
//! covisible neighbours, matched against the query's descriptors.

use std::collections::HashMap;

use nalgebra::{Point2, Point3};

use super::config::RelocError;
use super::map::MapView;
use crate::features::{Descriptor, Keypoint};
use crate::matching::{
    DescriptorSet, Match, MatchOptions, match_brute_force, match_by_feature_vectors,
};
use crate::retrieval::{KeyframeId, MapPointId};
use crate::vocab::{FeatureVector, Vocabulary};

/// The unique map points of a place, each with one representative observation: the first
/// member (candidate first, then neighbours by covisibility) that sees it. One descriptor per
/// point keeps the ratio test meaningful (two observations of the *same* point must not count as
/// a competing second-best).
#[derive(Debug, Default)]
pub(crate) struct PlacePoints {
    pub ids: Vec<MapPointId>,
    pub positions: Vec<Point3<f64>>,
    pub descriptors: Vec<Descriptor>,
    pub angles: Vec<f32>,
    /// Direct index over the points: `(node, point indices)`, sorted by node.
    pub feature_vector: Vec<(u32, Vec<u32>)>,
}

impl PlacePoints {
    /// Gather the points of `members` (only keyframes in the map frame contribute).
    pub fn gather(
        map: &impl MapView,
        members: &[KeyframeId],
        vocab: &Vocabulary,
        levels_up: u32,
    ) -> PlacePoints {
        let mut out = PlacePoints::default();
        let mut index_of: HashMap<MapPointId, u32> = HashMap::new();
        let mut node_pairs: Vec<(u32, u32)> = Vec::new();
        for &kf in members {
            let Some(view) = map.keyframe(kf) else {
                continue;
            };
            if !view.in_map_frame() {
                continue;
            }
            let recomputed: FeatureVector;
            let fv = match view.feature_vector {
                Some(fv) => fv,
                None => {
                    recomputed = vocab.transform_with_features(view.descriptors, levels_up).1;
                    &recomputed
                }
            };
            for (node, kps) in fv.entries() {
                for &kp in kps {
                    let k = kp as usize;
                    let Some(Some(pid)) = view.points.get(k) else {
                        continue;
                    };
                    if index_of.contains_key(pid) {
                        continue;
                    }
                    let (Some(pos), Some(d), Some(key)) =
                        (map.point_in_map(*pid), view.descriptors.get(k), view.keypoints.get(k))
                    else {
                        continue;
                    };
                    let idx = out.ids.len() as u32;
                    index_of.insert(*pid, idx);
                    out.ids.push(*pid);
                    out.positions.push(pos);
                    out.descriptors.push(*d);
                    out.angles.push(key.angle);
                    node_pairs.push((*node, idx));
                }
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

    /// Query ↔ point matches: within vocabulary nodes first; brute force over all points when
    /// that finds fewer than `brute_force_below` (whichever finds more is kept).
    pub fn match_query(
        &self,
        query_descriptors: &[Descriptor],
        query_angles: &[f32],
        query_fv: &FeatureVector,
        options: &MatchOptions,
        brute_force_below: usize,
    ) -> Result<Vec<Match>, RelocError> {
        let q = DescriptorSet::with_angles(query_descriptors, query_angles)?;
        let m = DescriptorSet::with_angles(&self.descriptors, &self.angles)?;
        let by_node =
            match_by_feature_vectors(&q, query_fv.entries(), &m, &self.feature_vector, options)?;
        if by_node.len() >= brute_force_below {
            return Ok(by_node);
        }
        let brute = match_brute_force(&q, &m, options);
        Ok(if brute.len() > by_node.len() { brute } else { by_node })
    }
}

/// The 2-D–3-D pairs of `matches` for PnP.
pub(crate) fn correspondences(
    matches: &[Match],
    keypoints: &[Keypoint],
    place: &PlacePoints,
) -> (Vec<Point3<f64>>, Vec<Point2<f64>>) {
    matches
        .iter()
        .filter_map(|m| {
            let kp = keypoints.get(m.query as usize)?;
            let p = place.positions.get(m.map as usize)?;
            Some((*p, Point2::new(kp.x as f64, kp.y as f64)))
        })
        .unzip()
}
