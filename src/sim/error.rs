//! Errors of the simulator and its files.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid simulation config: {0}")]
    InvalidConfig(String),
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot encode {path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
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
