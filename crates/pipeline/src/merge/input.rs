//! What a merge works on: sessions as ordered keyframe poses, each either already in the map
//! frame (with its `T_map←session`) or waiting to be merged.
//!
//! Only poses live here. The features a closure query needs (keypoints, descriptors, camera) stay
//! with whoever implements [`super::ClosureFinder`] (the store, or [`super::InMemoryClosureFinder`]),
//! which resolves them by keyframe id — a 2 000-keyframe session's descriptors are not copied.

use std::collections::{HashMap, HashSet};

use nalgebra::Point3;

use super::error::MergeError;
use crate::geometry::Pose;
use crate::model::SessionId;
use crate::retrieval::KeyframeId;

/// One keyframe of a session, as uploaded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MergeKeyframe {
    pub id: KeyframeId,
    /// `T_session←camera`: the session's own (drifting) odometry frame.
    pub t_session_camera: Pose,
}

/// Where a session stands before the merge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SessionRole {
    /// Already in the map frame: answers closure queries and carries the gauge.
    InMap { t_map_session: Pose },
    /// To be merged: queries the map; moved only if a consensus alignment is found.
    ToMerge,
}

/// A session: keyframes **in temporal order** (odometry factors link consecutive ones).
#[derive(Debug, Clone, PartialEq)]
pub struct MergeSession {
    pub id: SessionId,
    pub role: SessionRole,
    pub keyframes: Vec<MergeKeyframe>,
}

/// The whole problem. `ground_truth` (`T_world←camera` per keyframe, e.g. from the simulator)
/// only feeds the ATE numbers of the report; the algorithm never reads it.
#[derive(Debug, Clone, Default)]
pub struct MergeInput {
    pub sessions: Vec<MergeSession>,
    pub ground_truth: Option<HashMap<KeyframeId, Pose>>,
}

fn finite(p: &Pose) -> bool {
    p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|v| v.is_finite())
}

impl MergeInput {
    /// Rejects inputs the algorithm cannot interpret: no session in the map frame, duplicate
    /// session or keyframe ids, non-finite poses.
    pub fn validate(&self) -> Result<(), MergeError> {
        if !self.sessions.iter().any(|s| matches!(s.role, SessionRole::InMap { .. })) {
            return Err(MergeError::NoMapSession);
        }
        let mut sessions = HashSet::new();
        let mut keyframes = HashSet::new();
        for s in &self.sessions {
            if !sessions.insert(s.id) {
                return Err(MergeError::DuplicateSession(s.id.0));
            }
            if let SessionRole::InMap { t_map_session } = &s.role
                && !finite(t_map_session)
            {
                return Err(MergeError::NonFiniteSessionPose(s.id.0));
            }
            for k in &s.keyframes {
                if !keyframes.insert(k.id) {
                    return Err(MergeError::DuplicateKeyframe(k.id));
                }
                if !finite(&k.t_session_camera) {
                    return Err(MergeError::NonFiniteKeyframePose(k.id));
                }
            }
        }
        Ok(())
    }
}

/// Path length along a session's reported trajectory: "temporal neighbour" and drift
/// allowances are measured in metres travelled, not in keyframe counts (keyframes are spaced by
/// distance *or* turn angle).
#[derive(Debug, Clone)]
pub(crate) struct SessionTrack {
    /// Metres travelled from the first keyframe to keyframe `k`.
    pub cumulative: Vec<f64>,
}

impl SessionTrack {
    pub fn new(session: &MergeSession) -> SessionTrack {
        let mut cumulative = Vec::with_capacity(session.keyframes.len());
        let mut total = 0.0;
        let mut previous: Option<Point3<f64>> = None;
        for k in &session.keyframes {
            let p = Point3::from(k.t_session_camera.translation.vector);
            if let Some(q) = previous {
                total += (p - q).norm();
            }
            cumulative.push(total);
            previous = Some(p);
        }
        SessionTrack { cumulative }
    }
}
