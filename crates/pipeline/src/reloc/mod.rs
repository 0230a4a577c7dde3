//! Relocalization: "where is this camera in the map?" from one frame of ORB features.
//!
//! ```text
//! Query ─► BoW (vocab) ─► grouped retrieval (top-K places + the places of the best single
//!   keyframes, margin)
//!   ─► gather the points seen by each candidate and its covisible neighbours (map frame)
//!   ─► ONE Hamming search over the union of all places (feature-vector restricted,
//!      brute-force fallback) with a spatially aware ratio test: a match must beat every
//!      point farther than 0.5 m away, so copies of an aliased template veto each other
//!   ─► per place: P3P + LO-RANSAC ─► LM refine (Cauchy) ─► covariance
//! ─► InlierGate (binomial, Bonferroni over every hypothesis of every place) + min-inlier floor
//! ─► AmbiguityTest (best vs best *different* place; also `Ambiguous` when no place passes
//!    but ≥ min_inliers features were vetoed by copies) ─► optional PriorGate ─► RelocOutcome
//! ```
//!
//! Small maps ([`Relocalizer::relocalize_exhaustive`]): no BoW and no retrieval — every
//! keyframe in the map frame is a place (with its covisible neighbours), the query is matched by
//! brute force against the union of all their points (the same spatially aware ratio test), and
//! every place goes through the same RANSAC, gates and accounting. The server uses it for maps
//! that have no vocabulary yet (up to a size cap); `lifemap bench small-maps` measured it
//! dearer than retrieval at every size, so a map with a vocabulary uses retrieval.
//!
//! Gate accounting: the inlier gate's Bonferroni factor is `4 × Σ RANSAC iterations over every
//! place tried` (Lambda Twist gives ≤ 4 poses per sample), with the 3 sample points discounted,
//! so verifying 16 places (12 by group score, 4 by keyframe score) does not inflate the false-accept probability.
//! ```text
//! ```
//!
//! Pure module: the map is read through the [`MapView`] trait (`engine::reloc_view` implements it
//! over the in-memory index and the store; [`InMemoryMap`] is the reference implementation for tests and benches).
//!
//! Latency. A query reads ~10² keyframes (16 places × candidate + 10 covisible neighbours):
//! ~6·10⁴–10⁵ observations of ~2–3·10⁴ distinct points, from a map far larger than the
//! caches, so the correspondence search is memory-bound. Hence: keyframes are read once each (a keyframe shared
//! by places only re-marks its points), points are deduplicated in a reused generation-stamped
//! table ([`RelocScratch`] keeps every buffer across queries), positions and keypoint angles are
//! read only for the few points a query descriptor comes close to (from the optional batch
//! [`MapView::positions_in_map`], else `point_in_map`), and [`InMemoryMap`] stores each
//! keyframe's features in vocabulary-node order so the search streams them sequentially.
//!
//! Frames. Map points are handed to the pipeline **in the map frame** (`MapView::point_in_map`),
//! so PnP yields `T_map←camera` directly; no keyframe pose enters the estimate. Where do keyframe
//! poses come in? Stores keep points in their *session* frame (uploaded) or in the keyframe's
//! camera frame (RGB-D depth): the map view composes `p_map = T_map←session · p_session`, and
//! `T_map←keyframe = T_map←session · T_session←keyframe` for depth-lifted points
//! (`p_map = T_map←keyframe · p_keyframe`). The answer therefore equals
//! `T_map←keyframe · T_keyframe←camera` for the camera's true offset from the keyframe — the SE(2)
//! known answer test checks this composition through the whole code path. Only keyframes whose
//! session is in the map frame (`KeyframeView::t_map_keyframe` is `Some`) may answer or
//! contribute points.

mod config;
mod group;
mod hash;
mod map;
mod outcome;
mod pipeline;

#[cfg(test)]
mod tests;

pub use config::{RelocConfig, RelocError};
pub use map::{
    COVISIBILITY_MIN_SHARED, InMemoryMap, KeyframeInput, KeyframeView, MapError, MapView,
    SessionHandle, keyframe_id, point_id,
};
pub use outcome::{RansacSummary, RelocOutcome, RelocStatus, RetrievalSummary, StageTimings};
pub use pipeline::{PosePrior, Query, RelocScratch, Relocalizer, Retrieved};
