//! Per-map culling thresholds.

use serde::{Deserialize, Serialize};

use super::error::LifelongError;

/// When a keyframe is redundant and which map points survive its removal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CullPolicy {
    /// A keyframe is redundant when at least this fraction of its map points are each seen by at
    /// least [`Self::min_other_observers`] other keyframes (ORB-SLAM: 0.9).
    pub redundancy_threshold: f64,
    /// Other keyframes that must observe a point for it to count as redundant (ORB-SLAM: 3).
    pub min_other_observers: u32,
    /// After the removals, points with fewer observers than this are deleted. The default 1
    /// deletes only points nobody observes any more: a point with one observer still anchors
    /// that keyframe's pose for PnP, and the known answer requires every remaining point
    /// to keep an observer. With 2, points seen by a single remaining keyframe are deleted too,
    /// and the adapter must clear that keyframe's observation of them.
    pub min_point_observers: u32,
    /// Whether keyframes without a place (session not in the map frame) may be culled. Off by
    /// default: without a place the "last witness" guard cannot protect them.
    pub cull_unplaced: bool,
}

impl Default for CullPolicy {
    fn default() -> Self {
        CullPolicy {
            redundancy_threshold: 0.9,
            min_other_observers: 3,
            min_point_observers: 1,
            cull_unplaced: false,
        }
    }
}

impl CullPolicy {
    pub fn validate(&self) -> Result<(), LifelongError> {
        let bad = |m: String| Err(LifelongError::InvalidParameter(m));
        if !(self.redundancy_threshold > 0.0 && self.redundancy_threshold <= 1.0) {
            return bad(format!(
                "redundancy_threshold must lie in (0, 1], got {}",
                self.redundancy_threshold
            ));
        }
        if self.min_other_observers == 0 {
            return bad("min_other_observers must be at least 1".into());
        }
        if self.min_point_observers == 0 {
            return bad(
                "min_point_observers must be at least 1 (points without observers are garbage)"
                    .into(),
            );
        }
        Ok(())
    }
}
