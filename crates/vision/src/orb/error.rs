//! Errors of the ORB module. Everything that comes from outside (files, image bytes, dumps)
//! is reported through [`OrbError`]; nothing in this module panics on input.

use std::path::PathBuf;

/// Why an image could not be loaded, an extractor configured, or a feature dump read/written.
#[derive(Debug, thiserror::Error)]
pub enum OrbError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot decode image {path}: {source}")]
    Decode {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("cannot decode the image: {0}")]
    DecodeBytes(#[source] image::ImageError),
    #[error(
        "image {path} has {bits}-bit samples; only 8-bit images are feature sources (is it a depth map?)"
    )]
    NotEightBit { path: PathBuf, bits: u16 },
    #[error("image buffer of {len} bytes does not match {width}×{height}")]
    BadBuffer { width: usize, height: usize, len: usize },
    #[error("invalid ORB configuration: {0}")]
    Config(String),
    #[error("malformed feature dump: {0}")]
    Dump(String),
}

impl OrbError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        OrbError::Io { path: path.into(), source }
    }
}
