//! The relocalization pipeline's [`MapView`] over the stored map.
//!
//! A query touches a few dozen keyframes (the retrieved places and their covisible neighbours),
//! so instead of caching every keyframe's descriptors in memory the server first asks the
//! in-memory index which keyframes the pipeline will look at ([`candidate_keyframes`], the same
//! grouped retrieval and neighbour rule the pipeline runs), loads just those from the store, and
//! hands the pipeline this view. Points come out in the map frame: landmarks as
//! `T_map←session · p_session`, depth points as `T_map←session · T_session←kf · back_project`.

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, OnceLock};

use nalgebra::Point3;

use super::cache::{CachedKeyframe, KeyframeCache};
use crate::model::StoredKeyframe;
use crate::reloc::{KeyframeView, MapView, RelocConfig};
use crate::retrieval::{
    Covisibility, CovisibilityGraph, GroupCandidate, InvertedIndex, KeyframeId, MapPointId,
    QueryScratch,
};
use crate::vocab::{BowVector, FeatureVector};

/// Depth points get ids with the top bit set: `1 << 63 | keyframe << 20 | keypoint`.
fn depth_point_id(keyframe: KeyframeId, keypoint: usize) -> MapPointId {
    (1 << 63) | (keyframe.0.cast_unsigned() << 20) | keypoint as u64
}

/// What a query's retrieval asks of the store: the grouped places (best group first) and the
/// keyframes to fetch — [`RelocConfig::places_to_load`] (slack for places outside the map
/// frame), each with its best covisible neighbours.
pub struct Candidates {
    pub groups: Vec<GroupCandidate>,
    pub keyframes: Vec<KeyframeId>,
}

/// The keyframes the pipeline will read for `bow` (the same grouped retrieval the pipeline
/// runs, so it finds the same places).
pub fn candidate_keyframes(
    index: &InvertedIndex,
    covisibility: &CovisibilityGraph,
    bow: &BowVector,
    config: &RelocConfig,
) -> Candidates {
    let mut scratch = QueryScratch::default();
    let grouped = index.query_grouped(bow, &config.grouping, covisibility, &mut scratch);
    let places: Vec<KeyframeId> =
        config.places_to_load(&grouped.groups).iter().map(|g| g.keyframe).collect();
    Candidates {
        keyframes: with_neighbours(&places, covisibility, config.group_neighbours),
        groups: grouped.groups,
    }
}

/// Of the `loaded` keyframes, those the pipeline reads: the places it chooses among the loaded
/// ones in the map frame ([`RelocConfig::choose_places`]) and their best covisible neighbours.
/// The rest (slack places, their neighbours) would cost `StoreMapView::new` time for nothing;
/// the pipeline's choice over the kept ones is the same (see `choose_places`).
pub fn keyframes_read(
    loaded: Vec<Arc<CachedKeyframe>>,
    groups: &[GroupCandidate],
    covisibility: &impl Covisibility,
    config: &RelocConfig,
) -> Vec<Arc<CachedKeyframe>> {
    let in_frame: HashSet<KeyframeId> =
        loaded.iter().filter(|k| k.keyframe.map_pose.is_some()).map(|k| k.keyframe.id).collect();
    let places: Vec<KeyframeId> = config
        .choose_places(groups, |k| in_frame.contains(&k))
        .iter()
        .map(|g| g.keyframe)
        .collect();
    let keep: HashSet<KeyframeId> =
        with_neighbours(&places, covisibility, config.group_neighbours).into_iter().collect();
    loaded.into_iter().filter(|k| keep.contains(&k.keyframe.id)).collect()
}

/// Each place followed by its `n` best covisible keyframes, each keyframe once.
fn with_neighbours(
    places: &[KeyframeId],
    covisibility: &impl Covisibility,
    n: usize,
) -> Vec<KeyframeId> {
    let (mut out, mut seen, mut neighbours) = (Vec::new(), HashSet::new(), Vec::new());
    for &place in places {
        neighbours.clear();
        covisibility.best_covisible(place, n, &mut neighbours);
        for k in std::iter::once(place).chain(neighbours.iter().copied()) {
            if seen.insert(k) {
                out.push(k);
            }
        }
    }
    out
}

/// A keyframe's observations in the map frame, index-aligned with its keypoints: point ids
/// (landmarks, then depth points) and their map-frame positions (`MapView::positions_in_map`).
/// All `None` for a keyframe whose session is outside the map frame.
#[derive(Debug)]
pub struct MapFramePoints {
    pub ids: Vec<Option<MapPointId>>,
    pub positions: Vec<Option<Point3<f64>>>,
}

impl MapFramePoints {
    pub fn of(kf: &StoredKeyframe) -> MapFramePoints {
        let n = kf.keypoints.len();
        // T_map←session = T_map←kf · T_session←kf⁻¹ (only for sessions in the map frame).
        let Some(frame) = kf.map_pose.map(|m| m * kf.pose.inverse()) else {
            return MapFramePoints { ids: vec![None; n], positions: vec![None; n] };
        };
        let session_positions: HashMap<u32, [f64; 3]> =
            kf.points.iter().map(|p| (p.id, p.position)).collect();
        let (mut ids, mut positions) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for i in 0..n {
            let (id, q) = match kf.observations[i] {
                Some(pid) => match session_positions.get(&pid) {
                    Some(p) => (Some(pid as MapPointId), Some(frame * Point3::from(*p))),
                    None => (None, None),
                },
                None => match kf.depth_point(i) {
                    Some(p) => (Some(depth_point_id(kf.id, i)), Some(frame * p)),
                    None => (None, None),
                },
            };
            ids.push(id);
            positions.push(q);
        }
        MapFramePoints { ids, positions }
    }
}

struct ViewKeyframe {
    source: Arc<CachedKeyframe>,
    feature_vector: Option<Arc<FeatureVector>>,
}

pub struct StoreMapView<'a> {
    keyframes: HashMap<KeyframeId, ViewKeyframe>,
    /// Load order: the first keyframe observing a point gives its `point_in_map`.
    order: Vec<KeyframeId>,
    /// Point id → map-frame position, built on the first `point_in_map` (the pipeline reads
    /// positions per keyframe and needs it only for views without them).
    points: OnceLock<HashMap<MapPointId, Point3<f64>>>,
    /// Which keyframes form one place: the map's covisibility graph for queries, or a grouping
    /// chosen by the caller (the novelty gate verifies against one experience as one place).
    covisibility: &'a dyn Covisibility,
}

impl<'a> StoreMapView<'a> {
    /// A view over loaded keyframes; `feature_vector` gives each one's cached direct index under
    /// the relocalizer's vocabulary and `levels_up` (`None`: the pipeline recomputes it). Their
    /// map-frame points are computed once per cached keyframe, not per view.
    pub fn new(
        loaded: Vec<(Arc<CachedKeyframe>, Option<Arc<FeatureVector>>)>,
        covisibility: &'a dyn Covisibility,
    ) -> Self {
        let mut keyframes = HashMap::with_capacity(loaded.len());
        let mut order = Vec::with_capacity(loaded.len());
        for (source, feature_vector) in loaded {
            let id = source.keyframe.id;
            if keyframes.insert(id, ViewKeyframe { source, feature_vector }).is_none() {
                order.push(id);
            }
        }
        StoreMapView { keyframes, order, points: OnceLock::new(), covisibility }
    }

    /// A view over keyframes read straight from the store (no cache, no feature vectors).
    pub fn from_stored(loaded: Vec<StoredKeyframe>, covisibility: &'a dyn Covisibility) -> Self {
        let wrapped = KeyframeCache::new(0).insert_many(loaded);
        StoreMapView::new(wrapped.into_iter().map(|k| (k, None)).collect(), covisibility)
    }

    fn points(&self) -> &HashMap<MapPointId, Point3<f64>> {
        self.points.get_or_init(|| {
            let mut points = HashMap::new();
            for k in self.order.iter().filter_map(|id| self.keyframes.get(id)) {
                let m = k.source.map_frame_points();
                for (id, q) in m.ids.iter().zip(&m.positions) {
                    if let (Some(id), Some(q)) = (id, q) {
                        points.entry(*id).or_insert(*q);
                    }
                }
            }
            points
        })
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
        let stored = &k.source.keyframe;
        Some(KeyframeView {
            keypoints: &stored.keypoints,
            descriptors: &stored.descriptors,
            points: &k.source.map_frame_points().ids,
            feature_vector: k.feature_vector.as_deref(),
            t_map_keyframe: stored.map_pose,
        })
    }

    fn positions_in_map(&self, id: KeyframeId) -> Option<&[Option<Point3<f64>>]> {
        self.keyframes.get(&id).map(|k| k.source.map_frame_points().positions.as_slice())
    }

    fn point_in_map(&self, id: MapPointId) -> Option<Point3<f64>> {
        self.points().get(&id).copied()
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    use super::*;
    use crate::features::{Descriptor, Keypoint};
    use crate::geometry::Pose;
    use crate::model::StoredPoint;

    /// Keypoint 0 observes landmark 7, keypoint 1 has a depth of 2 m, keypoint 2 neither.
    fn keyframe(id: i64, t_map_session: Option<Pose>, landmark: u32) -> StoredKeyframe {
        let pose = Pose::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3),
        );
        let kp = |x: f32| Keypoint { x, y: 200.0, octave: 0, angle: 0.0 };
        StoredKeyframe {
            pose,
            map_pose: t_map_session.map(|t| t * pose),
            keypoints: vec![kp(100.0), kp(300.0), kp(500.0)],
            descriptors: vec![Descriptor::default(); 3],
            observations: vec![Some(landmark), None, None],
            depth: vec![None, Some(2.0), None],
            points: vec![StoredPoint {
                id: landmark,
                local_id: None,
                position: [1.0, 2.0, 3.0],
                observers: 1,
            }],
            ..crate::indexes::cache::tests::kf(id, 1)
        }
    }

    #[test]
    fn points_come_out_in_the_map_frame_per_keyframe_and_by_id() {
        let t_map_session = Pose::from_parts(
            Translation3::new(0.0, 5.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let anchored = keyframe(4, Some(t_map_session), 7);
        let depth_in_session = anchored.depth_point(1).expect("keypoint 1 has a depth");
        let outside = keyframe(5, None, 8);
        let graph = CovisibilityGraph::default();
        let view = StoreMapView::from_stored(vec![anchored, outside], &graph);

        let landmark = t_map_session * Point3::new(1.0, 2.0, 3.0);
        let depth = t_map_session * depth_in_session;
        let kf = view.keyframe(KeyframeId(4)).expect("loaded");
        assert_eq!(kf.points, [Some(7), Some(depth_point_id(KeyframeId(4), 1)), None]);
        let positions = view.positions_in_map(KeyframeId(4)).expect("loaded");
        assert!((positions[0].expect("landmark") - landmark).norm() < 1e-12);
        assert!((positions[1].expect("depth point") - depth).norm() < 1e-12);
        assert_eq!(positions[2], None);
        assert_eq!(view.point_in_map(7), positions[0]);
        assert_eq!(view.point_in_map(depth_point_id(KeyframeId(4), 1)), positions[1]);

        // A keyframe outside the map frame contributes nothing.
        assert_eq!(view.keyframe(KeyframeId(5)).expect("loaded").points, [None, None, None]);
        assert_eq!(view.positions_in_map(KeyframeId(5)).expect("loaded"), [None, None, None]);
        assert_eq!(view.point_in_map(8), None);
    }
}
