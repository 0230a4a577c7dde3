//! Typed failures of a merge. A session that cannot be connected is *not* an error: it is
//! reported as unconnected in the [`super::MergeReport`].

use thiserror::Error;

use crate::graph::GraphError;
use crate::retrieval::KeyframeId;

/// The boxed error of a [`super::ClosureFinder`] implementation (store I/O, malformed features).
pub type FinderError = Box<dyn std::error::Error + Send + Sync>;

#[derive(Debug, Error)]
pub enum MergeError {
    #[error("no session is in the map frame: nothing to merge into")]
    NoMapSession,
    #[error("session {0} appears twice")]
    DuplicateSession(i64),
    #[error("keyframe {0} appears twice")]
    DuplicateKeyframe(KeyframeId),
    #[error("session {0} has a non-finite T_map←session")]
    NonFiniteSessionPose(i64),
    #[error("keyframe {0} has a non-finite pose")]
    NonFiniteKeyframePose(KeyframeId),
    #[error("closure refers to keyframe {0}, which is in no input session")]
    UnknownKeyframe(KeyframeId),
    #[error("invalid configuration: {0}")]
    InvalidConfig(&'static str),
    #[error("closure search failed: {0}")]
    Finder(FinderError),
    #[error("pose graph: {0}")]
    Graph(#[from] GraphError),
}
