//! The one error type of the lifelong module: every fallible entry point returns it, so the
//! adapters map a single enum onto their responses.

use crate::model::{KeyframeId, PointId};

#[derive(Debug, thiserror::Error)]
pub enum LifelongError {
    /// A keyframe id the caller passed is not in the map view.
    #[error("keyframe {0} is not in the map")]
    UnknownKeyframe(KeyframeId),
    /// A keyframe id that is already in the map was added again.
    #[error("keyframe {0} is already in the map")]
    DuplicateKeyframe(KeyframeId),
    /// The incrementally maintained counts disagree with the observations: a keyframe observes a
    /// point whose count does not include it. The store is corrupt; nothing should be applied.
    #[error("point {point} is observed by keyframe {keyframe} but its observer count is 0")]
    InconsistentCount { point: PointId, keyframe: KeyframeId },
    /// A policy, grid or configuration parameter is out of range.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// The camera looks (nearly) straight up or down, so its heading on the floor is undefined.
    #[error("the camera's optical axis is (nearly) vertical; its floor heading is undefined")]
    VerticalOpticalAxis,
    /// A position is not finite or lies outside the cell range the place grid can index.
    #[error("position ({x}, {y}) cannot be placed on the grid")]
    UnplaceablePosition { x: f64, y: f64 },
    /// Numeric input to a statistics helper is not finite or not positive where it must be.
    #[error("invalid input: {0}")]
    InvalidInput(String),
}
