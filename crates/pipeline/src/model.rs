//! The map's domain types: what the pipeline and the store exchange. Validated on the way in
//! (`api::validate`), so everything here is already finite, unit and in range.

use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose};
use serde::{Deserialize, Serialize};

// The one keyframe id (also the key of the inverted index and the covisibility graph) and the
// canonical id text every id below shares.
use lifemap_vision::id_type;
pub use lifemap_vision::ids::{InvalidId, KeyframeId};

id_type!(
    /// A map: the unit of sharding; every stored row's key starts with it.
    MapId
);
id_type!(
    /// A mapping session, unique within its map.
    SessionId
);
id_type!(
    /// A vocabulary of a map (vocabularies are versioned per map).
    VocabularyId
);
id_type!(
    /// A long job (training, re-indexing, merging) of a map.
    JobId
);

/// A 3-D map point id, unique within its map. `u32` because observations are stored as 4 bytes
/// per keypoint; 0 is reserved for "observes nothing".
pub type PointId = u32;

#[derive(Debug, Clone, PartialEq)]
pub struct MapInfo {
    pub id: MapId,
    pub name: String,
    pub created_at: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionState {
    Open,
    Closed,
    Merged,
}

impl SessionState {
    pub fn as_str(self) -> &'static str {
        match self {
            SessionState::Open => "open",
            SessionState::Closed => "closed",
            SessionState::Merged => "merged",
        }
    }

    pub fn parse(s: &str) -> Option<SessionState> {
        match s {
            "open" => Some(SessionState::Open),
            "closed" => Some(SessionState::Closed),
            "merged" => Some(SessionState::Merged),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    pub id: SessionId,
    pub map: MapId,
    pub robot: String,
    pub label: Option<String>,
    pub state: SessionState,
    /// `T_map←session` when the session lives in the map frame (the first session of a map does
    /// from the start; others once merged or anchored).
    pub map_from_session: Option<Pose>,
    /// Stored (not culled) keyframes.
    pub keyframes: u64,
    pub created_at: f64,
    /// The novelty gate's hysteresis state after the session's last committed batch.
    pub gate_lineage: Option<GateLineage>,
}

/// A place: floor cell `(cell_x, cell_y)` (cell `i` covers `[i·s, (i+1)·s)`) and heading bin
/// (`lifelong::PlaceGrid` assigns them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct PlaceKey {
    pub cell_x: i32,
    pub cell_y: i32,
    pub heading_bin: u16,
}

/// An experience (one appearance of a place), unique within its map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ExperienceId(pub u64);

/// Where a session's keyframe sequence stands for the novelty gate's hysteresis
/// (`lifelong::SessionGate`): the session whose experience last verified one of its keyframes, and
/// how many unverified keyframes have followed. Stored with the session (written in each
/// batch's transaction), so a session's keyframes are judged the same however the client splits
/// them into batches, and across a server restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GateLineage {
    pub owner: SessionId,
    pub misses: usize,
}

/// What a batch does to its session's [`GateLineage`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum LineageUpdate {
    /// The batch was not gated (gate off, session not in the map frame): leave it.
    #[default]
    Unchanged,
    /// The gate's state after the batch's last keyframe (`None`: no lineage).
    Set(Option<GateLineage>),
}

/// Where a keypoint's 3-D point comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PointSource {
    /// Used for retrieval only.
    None,
    /// The client's session-local landmark id (positions come in the batch's `points`).
    Landmark(u64),
    /// Depth along the camera z axis: the point is `pose · back_project(keypoint, depth)`. It is
    /// stored as the depth itself (4 bytes) rather than as a map-point row: a depth point is seen
    /// by its own keyframe only, and keeping it relative to the keyframe means it moves with the
    /// keyframe when sessions are merged.
    Depth(f64),
}

/// A validated keyframe ready to store.
#[derive(Debug, Clone)]
pub struct NewKeyframe {
    pub client_id: String,
    pub timestamp: f64,
    /// `T_session←camera`.
    pub pose: Pose,
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    /// One per keypoint.
    pub points: Vec<PointSource>,
    /// The bag of words under the batch's vocabulary: `(word, weight)` sorted by word.
    pub bow: Option<Vec<(u32, f32)>>,
    /// The place and experience the novelty gate assigned (sessions in the map frame only).
    pub place: Option<PlaceAssignment>,
}

/// Which experience of its place a new keyframe joins, decided by the novelty gate before the
/// write (the server's novelty gate).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExperienceSlot {
    /// An experience already stored.
    Existing(ExperienceId),
    /// The n-th entry of [`NewBatch::new_experiences`]: created by this batch's transaction.
    New(usize),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlaceAssignment {
    pub place: PlaceKey,
    pub experience: ExperienceSlot,
}

/// Why an acknowledged keyframe is not (or no longer) in the map. Its client id is remembered,
/// so a retry of its batch is a duplicate, not a new keyframe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Retirement {
    /// Removed by a cull pass.
    Culled,
    /// Dropped by the novelty gate: a stored experience verified it.
    Revisit,
    /// Dropped by the novelty gate: its place holds as many experiences as allowed.
    Saturated,
}

impl Retirement {
    pub fn as_str(self) -> &'static str {
        match self {
            Retirement::Culled => "culled",
            Retirement::Revisit => "revisit",
            Retirement::Saturated => "saturated",
        }
    }
}

/// A validated upload batch: stored in one transaction or not at all.
#[derive(Debug, Clone, Default)]
pub struct NewBatch {
    pub keyframes: Vec<NewKeyframe>,
    /// Landmark positions in the session frame, by the client's local id.
    pub points: Vec<(u64, [f64; 3])>,
    /// The vocabulary the keyframes' `bow` vectors were computed with. The store writes BoW rows
    /// and postings only while it is still the map's active vocabulary (a re-index job picks up
    /// the rest).
    pub vocabulary: Option<VocabularyId>,
    /// Experiences this batch creates, by place (referenced by [`ExperienceSlot::New`]).
    pub new_experiences: Vec<PlaceKey>,
    /// Stored experiences that verified a keyframe the gate then dropped (a revisit): one visit
    /// each is recorded.
    pub visits: Vec<ExperienceId>,
    /// `(client_id, position in the session frame)` of every keyframe the client sent, stored
    /// or not, in order: the distance the session drove (duplicates of stored keyframes are
    /// skipped by the store, so a retry adds no distance).
    pub travelled: Vec<(String, [f64; 3])>,
    /// The novelty gate's hysteresis state after this batch, written with it (not by a pure
    /// retry, which stores nothing and drives nowhere).
    pub gate_lineage: LineageUpdate,
    /// Keyframes the client sent that the novelty gate dropped, remembered with the batch.
    pub dropped: Vec<(String, Retirement)>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct BatchOutcome {
    pub accepted: Vec<KeyframeId>,
    /// Per accepted keyframe, the distinct map points it observes (for the covisibility graph).
    pub observed: Vec<Vec<PointId>>,
    /// Whether the accepted keyframes' BoW vectors were stored (under `NewBatch::vocabulary`).
    pub indexed: bool,
    pub duplicates: Vec<String>,
    pub culled: Vec<KeyframeId>,
    pub novel_experiences: u64,
    /// Stored landmarks whose position this batch changed (cached keyframes of the session
    /// that observe them are stale).
    pub moved_points: usize,
}

/// A map point as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredPoint {
    pub id: PointId,
    pub local_id: Option<u64>,
    /// In the frame of the point's session.
    pub position: [f64; 3],
    pub observers: u32,
}

/// A keyframe as stored, with the points it observes.
#[derive(Debug, Clone)]
pub struct StoredKeyframe {
    pub id: KeyframeId,
    pub session: SessionId,
    pub client_id: String,
    pub timestamp: f64,
    pub pose: Pose,
    /// `T_map←camera` when the session is in the map frame.
    pub map_pose: Option<Pose>,
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    pub observations: Vec<Option<PointId>>,
    /// Per keypoint, the depth the client sent (for keypoints without a landmark).
    pub depth: Vec<Option<f32>>,
    pub points: Vec<StoredPoint>,
    /// The experience of its place this keyframe witnesses (novelty gate), if any.
    pub experience: Option<ExperienceId>,
}

impl StoredKeyframe {
    /// The 3-D point of keypoint `i` made from its depth, in the session frame.
    pub fn depth_point(&self, i: usize) -> Option<nalgebra::Point3<f64>> {
        let z = (*self.depth.get(i)?)? as f64;
        let k = self.keypoints.get(i)?;
        Some(self.pose * self.camera.back_project(k.x as f64, k.y as f64, z))
    }
}

/// Row counts and sizes of one map, for the demo, dashboards and tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MapCounts {
    pub sessions: u64,
    pub keyframes: u64,
    pub map_points: u64,
    pub observations: u64,
    pub postings: u64,
    pub descriptors: u64,
    pub bytes_keyframes: u64,
}

/// One relocalization attempt, for per-region health dashboards.
#[derive(Debug, Clone, PartialEq)]
pub struct RelocAttempt {
    pub session: Option<SessionId>,
    pub status: String,
    pub keyframe: Option<KeyframeId>,
    /// Grid cell of the answer (or of the prior) over the map's floor plan.
    pub region: Option<(i64, i64)>,
    pub inliers: u64,
    pub correspondences: u64,
    pub latency_us: u64,
    /// Keyframes in the map's index when the attempt ran (for the query cost per keyframe).
    pub map_keyframes: u64,
    /// `T_map←camera` of a `localized` answer. With `session`, it anchors that session when the
    /// session is not yet in the map frame and has no keyframes: a robot relocalizes on boot,
    /// before it uploads, so its session frame is the camera at that moment.
    pub fix: Option<Pose>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VocabularySource {
    /// Trained on the map's own descriptors.
    Trained,
    /// A DBoW2 text vocabulary an operator imported.
    Imported,
    /// The generic vocabulary lifemap ships, a map's vocabulary until it has its own.
    Generic,
}

impl VocabularySource {
    pub fn as_str(self) -> &'static str {
        match self {
            VocabularySource::Trained => "trained",
            VocabularySource::Imported => "imported",
            VocabularySource::Generic => "generic",
        }
    }
}

/// A stored vocabulary's description (the tree itself travels as DBoW2 text).
#[derive(Debug, Clone, PartialEq)]
pub struct VocabularyInfo {
    pub id: VocabularyId,
    pub k: u32,
    pub levels: u32,
    pub words: u64,
    pub source: VocabularySource,
    pub active: bool,
    pub created_at: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
}

impl JobState {
    /// Done or failed: the job will not change again.
    pub fn is_final(self) -> bool {
        matches!(self, JobState::Done | JobState::Failed)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Done => "done",
            JobState::Failed => "failed",
        }
    }

    pub fn parse(s: &str) -> Option<JobState> {
        match s {
            "queued" => Some(JobState::Queued),
            "running" => Some(JobState::Running),
            "done" => Some(JobState::Done),
            "failed" => Some(JobState::Failed),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_canonical_ids_parse() {
        assert_eq!("1".parse::<MapId>(), Ok(MapId(1)));
        assert_eq!("0".parse::<SessionId>(), Ok(SessionId(0)));
        assert_eq!("9223372036854775807".parse::<KeyframeId>(), Ok(KeyframeId(i64::MAX)));
        for bad in ["", "01", "00", "+1", "-1", " 1", "1 ", "1e3", "0x1", "9223372036854775808"] {
            assert_eq!(bad.parse::<MapId>(), Err(InvalidId), "{bad:?}");
        }
    }
}
