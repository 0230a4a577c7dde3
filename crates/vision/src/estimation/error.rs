//! Errors of the estimation stage. Everything that comes from input is reported, never panicked on.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum EstimationError {
    #[error("{points} points but {pixels} pixels: correspondences must pair up")]
    LengthMismatch { points: usize, pixels: usize },
    #[error(
        "{first} points in the first view but {second} in the second: correspondences must pair up"
    )]
    ViewLengthMismatch { first: usize, second: usize },
    #[error("need at least {need} correspondences, got {got}")]
    TooFewCorrespondences { got: usize, need: usize },
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("no model found: every minimal sample was degenerate or produced no consensus")]
    NoModel,
}
