//! The wire schema of `../shared/API.md`: serde types only, no logic, and the
//! `application/x-bincode` codec ([`bincode`]). Request types are decoded from JSON or bincode, so
//! they avoid serde features bincode cannot represent (`flatten`, untagged enums,
//! `skip_serializing_if`). The server (`lifemap::api::dto` re-exports this crate) and the Rust
//! client (`lifemap-client`) share these types, so both sides encode with the same code.

pub mod bincode;

/// The media type of the bincode wire format.
pub const BINCODE: &str = "application/x-bincode";

use serde::{Deserialize, Serialize};

/// `{"position": [x, y, z], "orientation": [qx, qy, qz, qw]}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseDto {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraDto {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    #[serde(default)]
    pub distortion: Option<[f64; 5]>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CreateMap {
    pub name: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MapDto {
    pub id: String,
    pub name: String,
    pub created_at: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MapList {
    pub maps: Vec<MapDto>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CreateSession {
    pub robot: String,
    #[serde(default)]
    pub label: Option<String>,
    /// The robot uploads poses already in the map frame (it relocalized on boot).
    #[serde(default)]
    pub in_map_frame: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SessionDto {
    pub id: String,
    pub map: String,
    pub robot: String,
    pub label: Option<String>,
    pub state: String,
    pub in_map_frame: bool,
    /// `T_map←session` when `in_map_frame`.
    pub map_from_session: Option<PoseDto>,
    pub keyframes: u64,
    pub created_at: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SessionList {
    pub sessions: Vec<SessionDto>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KeyframeUpload {
    pub client_id: String,
    pub timestamp: f64,
    pub pose: PoseDto,
    pub camera: CameraDto,
    /// `[[x, y, octave, angle_deg], ...]`.
    pub keypoints: Vec<[f64; 4]>,
    /// Standard base64 of `32 × n` bytes.
    pub descriptors: String,
    #[serde(default)]
    pub landmarks: Option<Vec<Option<u64>>>,
    #[serde(default)]
    pub depth: Option<Vec<Option<f64>>>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct PointDto {
    pub id: u64,
    pub position: [f64; 3],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KeyframeBatch {
    pub keyframes: Vec<KeyframeUpload>,
    #[serde(default)]
    pub points: Vec<PointDto>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BatchResult {
    pub accepted: Vec<String>,
    pub duplicates: Vec<String>,
    pub culled: Vec<String>,
    pub novel_experiences: u64,
    /// Client ids the novelty gate dropped: verified revisits of a known experience (a visit
    /// is recorded; nothing else is stored).
    #[serde(default)]
    pub revisits: Vec<String>,
    /// Client ids the novelty gate dropped because no experience verified them and their place
    /// already holds `max_experiences_per_place` experiences.
    #[serde(default)]
    pub saturated: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StoredPointDto {
    /// The server's map point id (what `landmarks` refers to).
    pub id: u32,
    /// The client's session-local landmark id, when the client gave one.
    pub local_id: Option<u64>,
    /// In the frame of the keyframe's session.
    pub position: [f64; 3],
    pub observers: u32,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KeyframeDto {
    pub id: String,
    pub session: String,
    pub client_id: String,
    pub timestamp: f64,
    pub pose: PoseDto,
    pub map_pose: Option<PoseDto>,
    pub camera: CameraDto,
    pub keypoints: Vec<[f64; 4]>,
    pub descriptors: String,
    /// Per keypoint the server's map point id, or null.
    pub landmarks: Vec<Option<u32>>,
    /// Per keypoint the depth the client sent (its point is `pose · back_project(u, v, depth)`),
    /// or null; absent when no keypoint has depth.
    pub depth: Option<Vec<Option<f64>>>,
    pub points: Vec<StoredPointDto>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ErrorDetail {
    pub code: String,
    pub message: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VocabularyDto {
    pub id: String,
    pub k: u32,
    pub levels: u32,
    pub words: u64,
    pub source: String,
    pub created_at: f64,
    /// Keyframes in the in-memory inverted index.
    pub indexed_keyframes: u64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct TrainVocabulary {
    #[serde(default)]
    pub k: Option<u32>,
    #[serde(default)]
    pub levels: Option<u32>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobAccepted {
    pub job: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobDto {
    pub id: String,
    pub map: String,
    pub kind: String,
    pub state: String,
    pub progress: f64,
    pub report: Option<serde_json::Value>,
    pub created_at: f64,
    pub updated_at: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RetrieveRequest {
    #[serde(default)]
    pub keypoints: Vec<[f64; 4]>,
    pub descriptors: String,
    #[serde(default)]
    pub top: Option<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CandidateDto {
    pub keyframe: String,
    pub score: f64,
    pub common_words: u32,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlaceDto {
    /// The group's best keyframe.
    pub keyframe: String,
    pub score: f64,
    /// Score accumulated over the keyframe and its covisible neighbours.
    pub group_score: f64,
    pub group_size: usize,
}

/// `GET …/sessions/{session}/trajectory` as JSON: keyframe poses in the map frame (the
/// session frame while `in_map_frame` is false).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryDto {
    pub session: String,
    pub in_map_frame: bool,
    pub poses: Vec<TrajectoryPoseDto>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoseDto {
    pub keyframe: String,
    pub timestamp: f64,
    pub pose: PoseDto,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RetrieveResponse {
    pub candidates: Vec<CandidateDto>,
    pub margin: f64,
    /// The best score any keyframe could reach for this query (the minimum-score rule's base).
    pub achievable_score: f64,
    /// Candidates grouped with their covisible neighbours (ORB-SLAM), best group first.
    pub places: Vec<PlaceDto>,
    pub postings_touched: usize,
    pub timings_us: serde_json::Value,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PriorDto {
    pub pose: PoseDto,
    /// 36 numbers, row-major, order (x, y, z, rx, ry, rz), left perturbation.
    pub covariance: Vec<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RelocalizeRequest {
    pub camera: CameraDto,
    pub keypoints: Vec<[f64; 4]>,
    pub descriptors: String,
    #[serde(default)]
    pub prior: Option<PriorDto>,
    /// The asking robot's session (recorded with the attempt).
    #[serde(default)]
    pub session: Option<String>,
    /// The frame's capture time (seconds, the client's clock), echoed in the answer.
    #[serde(default)]
    pub timestamp: Option<f64>,
    /// The client's own id of the frame (at most [`MAX_FRAME_ID_CHARS`] characters, no control
    /// characters), echoed in the answer.
    #[serde(default)]
    pub frame_id: Option<String>,
}

/// The longest `frame_id` a relocalization accepts, in characters.
pub const MAX_FRAME_ID_CHARS: usize = 128;

/// The bincode layout of [`RelocalizeRequest`] before `timestamp` and `frame_id` existed: bincode
/// structs have no field names, so an old client's body ends after `session`. The server decodes
/// the full layout first and this one second ([`bincode::decode_relocalize`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RelocalizeRequestV1 {
    pub camera: CameraDto,
    pub keypoints: Vec<[f64; 4]>,
    pub descriptors: String,
    pub prior: Option<PriorDto>,
    pub session: Option<String>,
}

impl From<RelocalizeRequestV1> for RelocalizeRequest {
    fn from(v: RelocalizeRequestV1) -> RelocalizeRequest {
        RelocalizeRequest {
            camera: v.camera,
            keypoints: v.keypoints,
            descriptors: v.descriptors,
            prior: v.prior,
            session: v.session,
            timestamp: None,
            frame_id: None,
        }
    }
}

/// `POST /v1/tokens`' answer: the new token, its secret shown only here.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CreatedToken {
    pub id: String,
    /// The secret: shown here once, never stored.
    pub token: String,
    pub role: String,
    pub maps: serde_json::Value,
    pub name: String,
    pub expires_at: Option<f64>,
    pub created_at: f64,
}
