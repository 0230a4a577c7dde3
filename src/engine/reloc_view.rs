//! The relocalization pipeline's [`MapView`] over the stored map.
//!
//! A query touches a few dozen keyframes (the retrieved places and their covisible neighbours),
//! so instead of caching every keyframe's descriptors in memory the server first asks the
//! in-memory index which keyframes the pipeline will look at ([`candidate_keyframes`], the same
//! grouped retrieval and neighbour rule the pipeline runs), loads just those from the store, and
//! hands the pipeline this view. Points come out in the map frame: landmarks as
//! `T_map←session · p_session`, depth points as `T_map←session · T_session←kf · back_project`.

use std::collections::{HashMap, HashSet};

use nalgebra::Point3;

use crate::features::{Descriptor, Keypoint};
use crate::geometry::Pose;
use crate::model::StoredKeyframe;
use crate::reloc::{KeyframeView, MapView, RelocConfig};
use crate::retrieval::{
    Covisibility, CovisibilityGraph, InvertedIndex, KeyframeId, MapPointId, QueryScratch,
};
use crate::vocab::BowVector;

/// Depth points get ids with the top bit set: `1 << 63 | keyframe << 20 | keypoint`.
fn depth_point_id(keyframe: KeyframeId, keypoint: usize) -> MapPointId {
    (1 << 63) | (keyframe << 20) | keypoint as u64
}

/// The keyframes the pipeline will read for `bow`: retrieved places (with slack for places
/// outside the map frame) and each place's best covisible neighbours.
pub fn candidate_keyframes(
    index: &InvertedIndex,
    covisibility: &CovisibilityGraph,
    bow: &BowVector,
    config: &RelocConfig,
) -> Vec<KeyframeId> {
    let mut scratch = QueryScratch::default();
    let grouped = index.query_grouped(bow, &config.grouping, covisibility, &mut scratch);
    let mut out = Vec::new();
    let mut seen = HashSet::new();
    let mut neighbours = Vec::new();
    for place in grouped.places.iter().take(config.top_k * 3) {
        neighbours.clear();
        covisibility.best_covisible(place.keyframe, config.group_neighbours, &mut neighbours);
        for k in std::iter::once(place.keyframe).chain(neighbours.iter().copied()) {
            if seen.insert(k) {
                out.push(k);
            }
        }
    }
    out
}

struct OwnedKeyframe {
    keypoints: Vec<Keypoint>,
    descriptors: Vec<Descriptor>,
    points: Vec<Option<MapPointId>>,
    t_map_keyframe: Option<Pose>,
}

pub struct StoreMapView<'a> {
    keyframes: HashMap<KeyframeId, OwnedKeyframe>,
    points: HashMap<MapPointId, Point3<f64>>,
    covisibility: &'a CovisibilityGraph,
}

impl<'a> StoreMapView<'a> {
    pub fn new(loaded: Vec<StoredKeyframe>, covisibility: &'a CovisibilityGraph) -> Self {
        let mut keyframes = HashMap::with_capacity(loaded.len());
        let mut points = HashMap::new();
        for kf in loaded {
            let id = kf.id.0 as KeyframeId;
            // T_map←session = T_map←kf · T_session←kf⁻¹ (only for sessions in the map frame).
            let map_from_session = kf.map_pose.map(|m| m * kf.pose.inverse());
            let positions: HashMap<u32, [f64; 3]> =
                kf.points.iter().map(|p| (p.id, p.position)).collect();
            let ids = (0..kf.keypoints.len())
                .map(|i| {
                    let frame = map_from_session?;
                    if let Some(pid) = kf.observations[i] {
                        let p = positions.get(&pid)?;
                        points.entry(pid as MapPointId).or_insert_with(|| frame * Point3::from(*p));
                        return Some(pid as MapPointId);
                    }
                    let p = kf.depth_point(i)?;
                    let did = depth_point_id(id, i);
                    points.insert(did, frame * p);
                    Some(did)
                })
                .collect();
            keyframes.insert(
                id,
                OwnedKeyframe {
                    keypoints: kf.keypoints,
                    descriptors: kf.descriptors,
                    points: ids,
                    t_map_keyframe: kf.map_pose,
                },
            );
        }
        StoreMapView { keyframes, points, covisibility }
    }
}

impl Covisibility for StoreMapView<'_> {
    fn best_covisible(&self, keyframe: KeyframeId, n: usize, out: &mut Vec<KeyframeId>) {
        self.covisibility.best_covisible(keyframe, n, out);
    }
}

impl MapView for StoreMapView<'_> {
    fn keyframe(&self, id: KeyframeId) -> Option<KeyframeView<'_>> {
        let k = self.keyframes.get(&id)?;
        Some(KeyframeView {
            keypoints: &k.keypoints,
            descriptors: &k.descriptors,
            points: &k.points,
            feature_vector: None,
            t_map_keyframe: k.t_map_keyframe,
        })
    }

    fn point_in_map(&self, id: MapPointId) -> Option<Point3<f64>> {
        self.points.get(&id).copied()
    }
}
