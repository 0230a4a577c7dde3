//! The map-size and health dashboard (`GET /stats`): the store's counts, the in-memory index's
//! posting lists and the lifelong statistics (`lifelong::stats`) in one read model.

use std::collections::BTreeMap;

use serde::Serialize;

use super::{App, ServiceResult};
use crate::lifelong::stats::{
    BreakEven, CountHistogram, GrowthCurve, GrowthSample, Log2Histogram, break_even,
    cost_per_keyframe, experiences_per_place, keyframes_vs_distance, posting_lengths,
    wilson_interval,
};
use crate::model::MapId;
use crate::store::RegionAttempts;

/// What `GET /v1/maps/{map}/stats` answers.
#[derive(Debug, Clone, Serialize)]
pub struct MapStats {
    pub map: String,
    pub sessions: u64,
    pub keyframes: u64,
    pub map_points: u64,
    pub observations: u64,
    pub places: u64,
    pub experiences: u64,
    pub experiences_per_place: CountHistogram,
    pub place_visits: u64,
    pub posting_entries: u64,
    pub posting_lengths: Log2Histogram,
    pub bytes: MapBytes,
    pub distance_m: f64,
    pub keyframes_per_metre: f64,
    pub growth: Option<GrowthCurve>,
    pub query_cost_per_keyframe_s: Option<f64>,
    pub break_even: Option<BreakEven>,
    pub relocalization: RelocalizationStats,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct MapBytes {
    pub keyframes: u64,
    pub database_file: u64,
    pub index_memory: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct RelocalizationStats {
    pub attempts: u64,
    pub localized: u64,
    pub success_rate: f64,
    pub by_status: BTreeMap<String, u64>,
    pub regions: Vec<RegionStats>,
}

/// One floor-plan cell's relocalization health, with the Wilson 95 % interval of its rate.
#[derive(Debug, Clone, Serialize)]
pub struct RegionStats {
    pub cell: [i64; 2],
    pub origin: [f64; 2],
    pub size_m: f64,
    pub attempts: u64,
    pub localized: u64,
    pub success_rate: f64,
    pub success_rate_95: (f64, f64),
}

/// Growth curves are downsampled to at most this many points.
const GROWTH_POINTS: usize = 200;

pub async fn map_stats(app: &App, map: MapId) -> ServiceResult<MapStats> {
    let c = app.store.map_counts(map).await?;
    let l = app.store.lifelong_stats(map).await?;
    let settings = app.store.map_settings(map).await?;
    let (postings, index_memory) = match app.indexes.map(map).read()?.vocabulary_index() {
        Some(p) => (posting_lengths(p.index.posting_list_lengths()), p.index.memory_bytes()),
        None => (posting_lengths(std::iter::empty()), 0),
    };
    let attempts: u64 = l.attempts_by_status.iter().map(|(_, n)| n).sum();
    let localized =
        l.attempts_by_status.iter().find(|(s, _)| s == "localized").map_or(0, |(_, n)| *n);
    let c_q = cost_per_keyframe(&l.cost_samples).ok();
    let growth: Vec<GrowthSample> = l
        .growth
        .iter()
        .map(|&(distance_m, keyframes)| GrowthSample { distance_m, keyframes })
        .collect();
    let size = settings.region_size_m;
    Ok(MapStats {
        map: map.to_string(),
        sessions: c.sessions,
        keyframes: c.keyframes,
        map_points: c.map_points,
        observations: c.observations,
        places: l.places,
        experiences: l.experiences,
        experiences_per_place: experiences_per_place(l.experiences_per_place.iter().copied()),
        place_visits: l.place_visits,
        posting_entries: c.postings,
        posting_lengths: postings,
        bytes: MapBytes {
            keyframes: c.bytes_keyframes,
            database_file: l.database_bytes,
            index_memory,
        },
        distance_m: l.distance_m,
        keyframes_per_metre: ratio(c.keyframes, l.distance_m),
        growth: keyframes_vs_distance(&growth, GROWTH_POINTS).ok(),
        query_cost_per_keyframe_s: c_q,
        break_even: c_q.and_then(|c| break_even(settings.query_budget_seconds, c).ok()),
        relocalization: RelocalizationStats {
            attempts,
            localized,
            success_rate: ratio(localized, attempts as f64),
            by_status: l.attempts_by_status.iter().cloned().collect(),
            regions: l.regions.iter().map(|r| region(r, size)).collect(),
        },
    })
}

/// `n / d`, 0 when there is nothing to divide by.
fn ratio(n: u64, d: f64) -> f64 {
    if d > 0.0 { n as f64 / d } else { 0.0 }
}

fn region(r: &RegionAttempts, size: f64) -> RegionStats {
    RegionStats {
        cell: [r.cell_x, r.cell_y],
        origin: [r.cell_x as f64 * size, r.cell_y as f64 * size],
        size_m: size,
        attempts: r.attempts,
        localized: r.localized,
        success_rate: r.localized as f64 / r.attempts.max(1) as f64,
        success_rate_95: wilson_interval(r.localized, r.attempts),
    }
}
