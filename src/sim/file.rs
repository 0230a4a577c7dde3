//! The JSON files the simulator writes.
//!
//! A session file is exactly the body of `POST /v1/maps/{map}/sessions/{session}/keyframes`
//! (`keyframes`, `points`) plus what `POST /v1/maps/{map}/sessions` takes (`robot`, `label`), the
//! ground truth and the simulation metadata, so `lifemap upload` can send its keyframes in batches
//! and an evaluator can score the result. Poses are `T_frame←camera` as
//! `{"position": [x, y, z], "orientation": [qx, qy, qz, qw]}`; keypoints `[x, y, octave, angle_deg]`;
//! descriptors standard base64 (with padding) of 32 bytes per keypoint, in keypoint order.
//!
//! The in-memory types ([`SimSession`], [`SimQuery`]) are separate from these wire types; the
//! conversions are below.

use base64::Engine;
use base64::engine::general_purpose::STANDARD;
use serde::{Deserialize, Serialize};

use super::appearance::Appearance;
use super::query::SimQuery;
use super::session::SimSession;
use crate::features::{Descriptor, Keypoint};
use crate::geometry::se3::{from_position_quaternion, to_position_quaternion};
use crate::geometry::{Camera, Pose};

/// Name of the generator in file metadata; bump when the output of a seed changes.
pub const GENERATOR: &str = "lifemap-sim/1";

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseFile {
    pub position: [f64; 3],
    /// `[qx, qy, qz, qw]`, `qw ≥ 0`.
    pub orientation: [f64; 4],
}

impl PoseFile {
    pub fn from_pose(p: &Pose) -> PoseFile {
        let (position, orientation) = to_position_quaternion(p);
        PoseFile { position, orientation }
    }

    /// The pose, after checking that the quaternion is (near) unit.
    pub fn to_pose(&self, what: &str) -> Result<Pose, FileError> {
        let norm = self.orientation.iter().map(|q| q * q).sum::<f64>().sqrt();
        if (norm - 1.0).abs() < 1e-6 {
            Ok(from_position_quaternion(self.position, self.orientation))
        } else {
            Err(FileError::Quaternion { what: what.to_string(), norm: format!("{norm}") })
        }
    }
}

/// `[x, y, octave, angle_deg]`.
pub type KeypointFile = (f32, f32, u8, f32);

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyframeFile {
    pub client_id: String,
    pub timestamp: f64,
    pub pose: PoseFile,
    pub camera: Camera,
    pub keypoints: Vec<KeypointFile>,
    pub descriptors: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landmarks: Option<Vec<Option<u64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<Vec<Option<f32>>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointFile {
    pub id: u64,
    pub position: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthFile {
    pub client_id: String,
    /// `T_world←camera`.
    pub pose: PoseFile,
}

/// Facts about how a session file was made (not part of the upload body).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionMetadata {
    pub generator: String,
    pub seed: u64,
    /// Ground truth `T_world←session` (the session frame's true placement).
    pub world_from_session: PoseFile,
    pub heading_bias_deg_per_m: f64,
    pub scale_error: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionFile {
    pub name: String,
    pub robot: String,
    pub label: String,
    pub keyframes: Vec<KeyframeFile>,
    pub points: Vec<PointFile>,
    pub ground_truth: Vec<GroundTruthFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulation: Option<SessionMetadata>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueryFile {
    pub id: String,
    pub appearance: String,
    pub in_map: bool,
    pub camera: Camera,
    pub keypoints: Vec<KeypointFile>,
    pub descriptors: String,
    /// `T_world←camera`.
    pub ground_truth: PoseFile,
}

/// Facts about how a queries file was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueriesMetadata {
    pub generator: String,
    pub seed: u64,
    /// Ground truth `T_world←map`: session-0's frame, which the first session of a map defines.
    pub world_from_map: PoseFile,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueriesFile {
    pub queries: Vec<QueryFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulation: Option<QueriesMetadata>,
}

/// What to leave out of a session file (to test the server's other ingestion paths).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileOptions {
    /// Write per-keypoint `depth` (the RGB-D path).
    pub include_depth: bool,
    /// Write per-keypoint `landmarks` and the `points` (the visual-SLAM path).
    pub include_landmarks: bool,
}

impl Default for FileOptions {
    fn default() -> Self {
        FileOptions { include_depth: true, include_landmarks: true }
    }
}

pub fn keypoint_to_file(k: &Keypoint) -> KeypointFile {
    (k.x, k.y, k.octave, k.angle)
}

pub fn keypoint_from_file(k: &KeypointFile) -> Keypoint {
    Keypoint { x: k.0, y: k.1, octave: k.2, angle: k.3 }
}

pub fn encode_descriptors(d: &[Descriptor]) -> String {
    STANDARD.encode(Descriptor::slice_to_bytes(d))
}

pub fn decode_descriptors(
    s: &str,
    keypoints: usize,
    what: &str,
) -> Result<Vec<Descriptor>, FileError> {
    let bytes = STANDARD
        .decode(s)
        .map_err(|e| FileError::Base64 { what: what.to_string(), message: e.to_string() })?;
    match Descriptor::vec_from_bytes(&bytes) {
        Some(d) if d.len() == keypoints => Ok(d),
        _ => Err(FileError::DescriptorCount {
            what: what.to_string(),
            bytes: bytes.len(),
            keypoints,
        }),
    }
}

impl SessionFile {
    pub fn from_session(s: &SimSession, seed: u64, options: FileOptions) -> SessionFile {
        let keyframes = s
            .keyframes
            .iter()
            .map(|k| KeyframeFile {
                client_id: k.client_id.clone(),
                timestamp: k.timestamp,
                pose: PoseFile::from_pose(&k.pose),
                camera: k.camera,
                keypoints: k.keypoints.iter().map(keypoint_to_file).collect(),
                descriptors: encode_descriptors(&k.descriptors),
                landmarks: options.include_landmarks.then(|| k.landmarks.clone()),
                depth: options.include_depth.then(|| k.depth.clone()),
            })
            .collect();
        let points = if options.include_landmarks {
            s.points
                .iter()
                .map(|p| PointFile {
                    id: p.id,
                    position: [p.position.x, p.position.y, p.position.z],
                })
                .collect()
        } else {
            Vec::new()
        };
        SessionFile {
            name: s.name.clone(),
            robot: s.robot.clone(),
            label: s.appearance.label().to_string(),
            keyframes,
            points,
            ground_truth: s
                .keyframes
                .iter()
                .map(|k| GroundTruthFile {
                    client_id: k.client_id.clone(),
                    pose: PoseFile::from_pose(&k.ground_truth),
                })
                .collect(),
            simulation: Some(SessionMetadata {
                generator: GENERATOR.to_string(),
                seed,
                world_from_session: PoseFile::from_pose(&s.world_from_session),
                heading_bias_deg_per_m: s.heading_bias.to_degrees(),
                scale_error: s.scale_error,
            }),
        }
    }
}

/// A keyframe read back from a file, checked for consistency.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedKeyframe {
    pub client_id: String,
    pub timestamp: f64,
    pub pose: Pose,
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    pub landmarks: Option<Vec<Option<u64>>>,
    pub depth: Option<Vec<Option<f32>>>,
}

impl KeyframeFile {
    pub fn decode(&self) -> Result<DecodedKeyframe, FileError> {
        let what = format!("keyframe {}", self.client_id);
        let n = self.keypoints.len();
        let descriptors = decode_descriptors(&self.descriptors, n, &what)?;
        let check = |field: &'static str, got: Option<usize>| match got {
            Some(got) if got != n => {
                Err(FileError::Length { what: what.clone(), field, got, keypoints: n })
            }
            _ => Ok(()),
        };
        check("landmarks", self.landmarks.as_ref().map(Vec::len))?;
        check("depth", self.depth.as_ref().map(Vec::len))?;
        Ok(DecodedKeyframe {
            client_id: self.client_id.clone(),
            timestamp: self.timestamp,
            pose: self.pose.to_pose(&what)?,
            camera: self.camera,
            keypoints: self.keypoints.iter().map(keypoint_from_file).collect(),
            descriptors,
            landmarks: self.landmarks.clone(),
            depth: self.depth.clone(),
        })
    }
}

/// A query read back from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedQuery {
    pub id: String,
    pub appearance: Appearance,
    pub in_map: bool,
    pub camera: Camera,
    pub keypoints: Vec<Keypoint>,
    pub descriptors: Vec<Descriptor>,
    pub ground_truth: Pose,
}

impl QueryFile {
    pub fn from_query(q: &SimQuery) -> QueryFile {
        QueryFile {
            id: q.id.clone(),
            appearance: q.appearance.label().to_string(),
            in_map: q.in_map,
            camera: q.camera,
            keypoints: q.keypoints.iter().map(keypoint_to_file).collect(),
            descriptors: encode_descriptors(&q.descriptors),
            ground_truth: PoseFile::from_pose(&q.ground_truth),
        }
    }

    pub fn decode(&self) -> Result<DecodedQuery, FileError> {
        let what = format!("query {}", self.id);
        let appearance = self.appearance.parse().map_err(|_| FileError::Appearance {
            what: what.clone(),
            label: self.appearance.clone(),
        })?;
        Ok(DecodedQuery {
            id: self.id.clone(),
            appearance,
            in_map: self.in_map,
            camera: self.camera,
            keypoints: self.keypoints.iter().map(keypoint_from_file).collect(),
            descriptors: decode_descriptors(&self.descriptors, self.keypoints.len(), &what)?,
            ground_truth: self.ground_truth.to_pose(&what)?,
        })
    }
}

impl QueriesFile {
    pub fn from_queries(queries: &[SimQuery], seed: u64, world_from_map: &Pose) -> QueriesFile {
        QueriesFile {
            queries: queries.iter().map(QueryFile::from_query).collect(),
            simulation: Some(QueriesMetadata {
                generator: GENERATOR.to_string(),
                seed,
                world_from_map: PoseFile::from_pose(world_from_map),
            }),
        }
    }
}

/// A simulator file that does not decode into consistent keyframes or queries.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FileError {
    #[error("{what}: descriptors are not valid base64: {message}")]
    Base64 { what: String, message: String },
    #[error("{what}: {bytes} descriptor bytes for {keypoints} keypoints (need 32 per keypoint)")]
    DescriptorCount { what: String, bytes: usize, keypoints: usize },
    #[error("{what}: {field} has {got} entries for {keypoints} keypoints")]
    Length { what: String, field: &'static str, got: usize, keypoints: usize },
    #[error("{what}: unknown appearance {label:?}")]
    Appearance { what: String, label: String },
    #[error("{what}: orientation is not a unit quaternion (norm {norm})")]
    Quaternion { what: String, norm: String },
}
