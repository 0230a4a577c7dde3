//! Building an [`InMemoryMap`] from simulator sessions (tests and benches).
//!
//! Ids: keyframe `i` of session `s` is `s << 32 | i`; the session-local point id `p` becomes
//! `s << 40 | p`, so sessions never collide.

use super::map::{InMemoryMap, KeyframeInput, MapError, SessionHandle};
use crate::geometry::Pose;
use crate::retrieval::{KeyframeId, MapPointId};
use crate::sim::SimSession;
use crate::vocab::Vocabulary;

pub fn keyframe_id(session: usize, index: usize) -> KeyframeId {
    ((session as u64) << 32) | index as u64
}

pub fn point_id(session: usize, local: u64) -> MapPointId {
    ((session as u64) << 40) | local
}

/// Add a simulated session with its *reported* poses and points (session frame, drift
/// included — what a robot would upload). `t_map_session` is `Some(identity)` for the session
/// that defines the map frame, `None` for a session not merged yet.
pub fn add_sim_session(
    map: &mut InMemoryMap,
    session: &SimSession,
    t_map_session: Option<Pose>,
    vocab: &Vocabulary,
) -> Result<SessionHandle, MapError> {
    let s = session.index;
    let handle = map.add_session(t_map_session);
    for p in &session.points {
        map.add_point(handle, point_id(s, p.id), p.position)?;
    }
    for (i, kf) in session.keyframes.iter().enumerate() {
        map.add_keyframe(
            handle,
            KeyframeInput {
                id: keyframe_id(s, i),
                t_session_keyframe: kf.pose,
                keypoints: kf.keypoints.clone(),
                descriptors: kf.descriptors.clone(),
                points: kf.landmarks.iter().map(|l| l.map(|p| point_id(s, p))).collect(),
            },
            vocab,
        )?;
    }
    Ok(handle)
}
