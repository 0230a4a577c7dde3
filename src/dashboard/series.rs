//! Pure downsampling and binning for the dashboard (no I/O): floor plan, growth, latency bins.

use std::collections::BTreeMap;

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use crate::store::dashboard::{AttemptSample, PlanKeyframe, PlanSession, SessionGrowthSample};

/// Keyframe positions of the sessions in the map frame, on the floor (x, y).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FloorPlan {
    /// Keyframes stored in the map.
    pub keyframes: usize,
    /// Of those, keyframes of sessions in the map frame (the others have no map position yet).
    pub in_map_frame: usize,
    /// Points drawn: every `stride`-th keyframe of each session, in keyframe id order.
    pub shown: usize,
    pub stride: usize,
    /// `[x_min, y_min, x_max, y_max]` over the drawn points, metres; `None` when none.
    pub bounds: Option<[f64; 4]>,
    pub sessions: Vec<PlanTrack>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanTrack {
    pub session: String,
    pub robot: String,
    pub label: Option<String>,
    pub state: String,
    pub in_map_frame: bool,
    pub keyframes: usize,
    pub distance_m: f64,
    /// `[x, y]` in metres (millimetre precision).
    pub points: Vec<[f64; 2]>,
    /// The experience each drawn point witnesses (`None` for keyframes without one).
    pub experiences: Vec<Option<i64>>,
}

fn mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// Map-frame floor positions, downsampled to at most about `cap` points.
pub fn floor_plan(sessions: &[PlanSession], keyframes: &[PlanKeyframe], cap: usize) -> FloorPlan {
    let mut tracks: Vec<PlanTrack> = sessions
        .iter()
        .map(|s| PlanTrack {
            session: s.session.to_string(),
            robot: s.robot.clone(),
            label: s.label.clone(),
            state: s.state.clone(),
            in_map_frame: s.map_from_session.is_some(),
            keyframes: 0,
            distance_m: s.distance_m,
            points: Vec::new(),
            experiences: Vec::new(),
        })
        .collect();
    let index: BTreeMap<_, usize> =
        sessions.iter().enumerate().map(|(i, s)| (s.session, i)).collect();
    for k in keyframes {
        if let Some(&i) = index.get(&k.session) {
            tracks[i].keyframes += 1;
        }
    }
    let in_map_frame: usize = tracks.iter().filter(|t| t.in_map_frame).map(|t| t.keyframes).sum();
    let stride = in_map_frame.div_ceil(cap.max(1)).max(1);
    let mut seen = vec![0usize; tracks.len()];
    let mut bounds: Option<[f64; 4]> = None;
    for k in keyframes {
        let Some(&i) = index.get(&k.session) else { continue };
        let Some(frame) = sessions[i].map_from_session else { continue };
        seen[i] += 1;
        if !(seen[i] - 1).is_multiple_of(stride) {
            continue;
        }
        let p = frame * Point3::from(Vector3::from(k.position));
        let (x, y) = (mm(p.x), mm(p.y));
        bounds = Some(match bounds {
            None => [x, y, x, y],
            Some([a, b, c, d]) => [a.min(x), b.min(y), c.max(x), d.max(y)],
        });
        tracks[i].points.push([x, y]);
        tracks[i].experiences.push(k.experience);
    }
    FloorPlan {
        keyframes: keyframes.len(),
        in_map_frame,
        shown: tracks.iter().map(|t| t.points.len()).sum(),
        stride,
        bounds,
        sessions: tracks,
    }
}

/// Keyframes stored against distance driven, one curve per session.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionGrowth {
    pub session: String,
    /// `[distance_m, keyframes]` after each upload batch (downsampled; the last kept).
    pub samples: Vec<[f64; 2]>,
}

/// Per-session curves with at most `cap` samples each.
pub fn growth_by_session(samples: &[SessionGrowthSample], cap: usize) -> Vec<SessionGrowth> {
    let mut by: BTreeMap<_, Vec<[f64; 2]>> = BTreeMap::new();
    for s in samples {
        by.entry(s.session).or_default().push([mm(s.distance_m), s.keyframes as f64]);
    }
    by.into_iter()
        .map(|(session, all)| {
            let stride = all.len().div_ceil(cap.max(1)).max(1);
            let last = all.len().saturating_sub(1);
            let samples = all
                .iter()
                .enumerate()
                .filter(|(i, _)| i.is_multiple_of(stride) || *i == last)
                .map(|(_, s)| *s)
                .collect();
            SessionGrowth { session: session.to_string(), samples }
        })
        .collect()
}

/// Relocalization attempts in one time bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyBin {
    /// Unix seconds the bin starts at; it lasts `(to − from) / bins`.
    pub start: f64,
    pub attempts: u64,
    pub by_status: BTreeMap<String, u64>,
    /// Latency percentiles (nearest rank), milliseconds; `None` without attempts.
    pub p50_ms: Option<f64>,
    pub p95_ms: Option<f64>,
    pub p99_ms: Option<f64>,
}

/// The nearest-rank `q`-quantile of sorted values.
fn nearest_rank(sorted: &[u64], q: f64) -> Option<u64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted.get(rank.clamp(1, sorted.len()) - 1).copied()
}

/// `bins` equal bins over `[from, to)`; attempts outside are ignored.
pub fn latency_bins(
    attempts: &[AttemptSample],
    from: f64,
    to: f64,
    bins: usize,
) -> Vec<LatencyBin> {
    let bins = bins.max(1);
    let width = (to - from) / bins as f64;
    let mut latencies: Vec<Vec<u64>> = vec![Vec::new(); bins];
    let mut out: Vec<LatencyBin> = (0..bins)
        .map(|i| LatencyBin {
            start: from + i as f64 * width,
            attempts: 0,
            by_status: BTreeMap::new(),
            p50_ms: None,
            p95_ms: None,
            p99_ms: None,
        })
        .collect();
    if width > 0.0 {
        for a in attempts {
            if a.at < from || a.at >= to {
                continue;
            }
            let i = (((a.at - from) / width) as usize).min(bins - 1);
            out[i].attempts += 1;
            *out[i].by_status.entry(a.status.clone()).or_insert(0) += 1;
            latencies[i].push(a.latency_us);
        }
    }
    for (bin, mut l) in out.iter_mut().zip(latencies) {
        l.sort_unstable();
        let ms = |q| nearest_rank(&l, q).map(|us| us as f64 / 1000.0);
        bin.p50_ms = ms(0.50);
        bin.p95_ms = ms(0.95);
        bin.p99_ms = ms(0.99);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use crate::model::SessionId;

    fn session(id: i64, frame: Option<Pose>) -> PlanSession {
        PlanSession {
            session: SessionId(id),
            robot: "r".into(),
            label: None,
            state: "open".into(),
            map_from_session: frame,
            distance_m: 0.0,
        }
    }

    fn kf(session: i64, x: f64) -> PlanKeyframe {
        PlanKeyframe { session: SessionId(session), position: [x, 0.0, 0.0], experience: None }
    }

    #[test]
    fn the_floor_plan_places_points_in_the_map_frame_and_skips_sessions_outside_it() {
        let shifted = Pose::translation(10.0, 5.0, 0.0);
        let sessions = [session(1, Some(shifted)), session(2, None)];
        let keyframes = [kf(1, 0.0), kf(2, 3.0), kf(1, 1.0)];
        let plan = floor_plan(&sessions, &keyframes, 100);
        assert_eq!((plan.keyframes, plan.in_map_frame, plan.shown, plan.stride), (3, 2, 2, 1));
        assert_eq!(plan.sessions[0].points, vec![[10.0, 5.0], [11.0, 5.0]]);
        assert!(plan.sessions[1].points.is_empty());
        assert_eq!(plan.sessions[1].keyframes, 1);
        assert_eq!(plan.bounds, Some([10.0, 5.0, 11.0, 5.0]));
    }

    #[test]
    fn the_floor_plan_strides_every_session_to_the_cap() {
        let sessions = [session(1, Some(Pose::identity())), session(2, Some(Pose::identity()))];
        let keyframes: Vec<_> = (0..1000).map(|i| kf(1 + i % 2, i as f64)).collect();
        let plan = floor_plan(&sessions, &keyframes, 100);
        assert_eq!(plan.stride, 10);
        assert_eq!(plan.shown, 100);
        assert_eq!(plan.sessions[0].points.len(), 50);
        // Each session keeps its first keyframe and then every tenth of its own.
        assert_eq!(plan.sessions[1].points[1], [21.0, 0.0]);
    }

    #[test]
    fn growth_keeps_each_sessions_last_sample() {
        let s = |session, d: f64, k| SessionGrowthSample {
            session: SessionId(session),
            distance_m: d,
            keyframes: k,
        };
        let samples: Vec<_> = (0..10).map(|i| s(1, i as f64, i)).chain([s(2, 1.0, 1)]).collect();
        let g = growth_by_session(&samples, 4);
        assert_eq!(g[0].samples, vec![[0.0, 0.0], [3.0, 3.0], [6.0, 6.0], [9.0, 9.0]]);
        assert_eq!(g[1].samples, vec![[1.0, 1.0]]);
    }

    #[test]
    fn latency_bins_count_outcomes_and_take_nearest_rank_percentiles() {
        let a = |at, status: &str, ms: u64| AttemptSample {
            at,
            status: status.into(),
            latency_us: ms * 1000,
        };
        let mut attempts: Vec<_> = (1..=100).map(|ms| a(0.5, "localized", ms)).collect();
        attempts.push(a(1.5, "ambiguous", 7));
        attempts.push(a(2.0, "localized", 1)); // at `to`: outside
        let bins = latency_bins(&attempts, 0.0, 2.0, 2);
        assert_eq!(bins[0].attempts, 100);
        assert_eq!(
            (bins[0].p50_ms, bins[0].p95_ms, bins[0].p99_ms),
            (Some(50.0), Some(95.0), Some(99.0))
        );
        assert_eq!(bins[1].by_status.get("ambiguous"), Some(&1));
        assert_eq!(bins[1].p99_ms, Some(7.0));
        assert_eq!(bins[1].start, 1.0);
    }

    #[test]
    fn empty_inputs_give_empty_bins_not_errors() {
        let bins = latency_bins(&[], 0.0, 10.0, 5);
        assert_eq!(bins.len(), 5);
        assert!(bins.iter().all(|b| b.attempts == 0 && b.p50_ms.is_none()));
        let plan = floor_plan(&[], &[], 10);
        assert_eq!((plan.shown, plan.bounds), (0, None));
    }
}
