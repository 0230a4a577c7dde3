//! Map-size statistics for the dashboard: pure functions over plain inputs, serde-serializable.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::error::LifelongError;
use super::place::PlaceGrid;

/// A histogram over small integer values (one bucket per value that occurs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CountHistogram {
    /// `(value, how many items have it)`, ascending by value.
    pub buckets: Vec<(u32, u64)>,
    pub items: u64,
    pub mean: f64,
    pub max: u32,
}

/// Experiences per place (one input value per place).
pub fn experiences_per_place(counts: impl IntoIterator<Item = u32>) -> CountHistogram {
    let mut buckets: BTreeMap<u32, u64> = BTreeMap::new();
    let (mut items, mut sum) = (0u64, 0u64);
    for c in counts {
        *buckets.entry(c).or_insert(0) += 1;
        items += 1;
        sum += u64::from(c);
    }
    CountHistogram {
        max: buckets.keys().next_back().copied().unwrap_or(0),
        buckets: buckets.into_iter().collect(),
        items,
        mean: if items == 0 { 0.0 } else { sum as f64 / items as f64 },
    }
}

/// One bucket of a log2 histogram: lengths in `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Log2Bucket {
    pub lo: u64,
    pub hi: u64,
    pub count: u64,
}

/// Posting-list lengths in log2 buckets: `[0,0]`, `[1,1]`, `[2,3]`, `[4,7]`, ... (empty buckets
/// between the first and last non-empty one are included, so the plot has no gaps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Log2Histogram {
    pub buckets: Vec<Log2Bucket>,
    pub lists: u64,
    pub total: u64,
    pub max: u64,
    pub mean: f64,
}

/// Bucket index of a length: 0 for 0, else `1 + floor(log2 len)`.
fn log2_bucket(len: u64) -> usize {
    if len == 0 { 0 } else { 1 + (63 - len.leading_zeros()) as usize }
}

fn log2_bounds(bucket: usize) -> (u64, u64) {
    match bucket {
        0 => (0, 0),
        64 => (1 << 63, u64::MAX),
        b => (1 << (b - 1), (1 << b) - 1),
    }
}

pub fn posting_lengths(lengths: impl IntoIterator<Item = u64>) -> Log2Histogram {
    let mut counts = [0u64; 65];
    let (mut lists, mut total, mut max) = (0u64, 0u64, 0u64);
    for len in lengths {
        counts[log2_bucket(len)] += 1;
        lists += 1;
        total = total.saturating_add(len);
        max = max.max(len);
    }
    let first = counts.iter().position(|&c| c > 0);
    let last = counts.iter().rposition(|&c| c > 0);
    let buckets = match (first, last) {
        (Some(f), Some(l)) => (f..=l)
            .map(|b| {
                let (lo, hi) = log2_bounds(b);
                Log2Bucket { lo, hi, count: counts[b] }
            })
            .collect(),
        _ => Vec::new(),
    };
    Log2Histogram {
        buckets,
        lists,
        total,
        max,
        mean: if lists == 0 { 0.0 } else { total as f64 / lists as f64 },
    }
}

/// The map size at which a query's per-keyframe cost alone uses up the time budget.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BreakEven {
    /// `S`, seconds per query.
    pub budget_seconds: f64,
    /// `c_q`, seconds of query cost per stored keyframe.
    pub cost_per_keyframe_seconds: f64,
    /// `M = S / c_q`: beyond this many keyframes a query costs more than the budget, so the map
    /// must be bounded (culling, novelty gate) below it.
    pub keyframes: f64,
}

/// Default query budget `S`, seconds.
pub const DEFAULT_QUERY_BUDGET_SECONDS: f64 = 0.2;

pub fn break_even(
    budget_seconds: f64,
    cost_per_keyframe_seconds: f64,
) -> Result<BreakEven, LifelongError> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(budget_seconds) && positive(cost_per_keyframe_seconds)) {
        return Err(LifelongError::InvalidInput(format!(
            "break-even needs a positive budget and cost, got S = {budget_seconds}, c_q = {cost_per_keyframe_seconds}"
        )));
    }
    Ok(BreakEven {
        budget_seconds,
        cost_per_keyframe_seconds,
        keyframes: budget_seconds / cost_per_keyframe_seconds,
    })
}

/// `c_q` from measured `(map keyframes, query seconds)` samples: the least-squares slope of a
/// line through the origin, `Σ n·t / Σ n²` (query cost is linear in the map size for a scoring
/// pass over posting lists; the origin fit keeps a few small maps from dominating an intercept).
pub fn cost_per_keyframe(samples: &[(u64, f64)]) -> Result<f64, LifelongError> {
    let (mut nt, mut nn) = (0.0, 0.0);
    for &(n, t) in samples {
        if !(t.is_finite() && t >= 0.0) {
            return Err(LifelongError::InvalidInput(format!(
                "query time {t} is not a finite non-negative number"
            )));
        }
        let n = n as f64;
        nt += n * t;
        nn += n * n;
    }
    if nn == 0.0 || nt == 0.0 {
        return Err(LifelongError::InvalidInput(
            "cost per keyframe needs samples with keyframes > 0 and time > 0".into(),
        ));
    }
    Ok(nt / nn)
}

/// Stored keyframes after a given distance driven.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GrowthSample {
    pub distance_m: f64,
    pub keyframes: u64,
}

/// Keyframes against distance, summarised for a plot and a boundedness check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrowthCurve {
    /// At most `max_points` samples, evenly spread over the input (first and last included).
    pub samples: Vec<GrowthSample>,
    /// Keyframes per metre over the whole run.
    pub overall_per_metre: f64,
    /// Keyframes per metre over the last quarter of the distance: near 0 once the map is bounded.
    pub recent_per_metre: f64,
}

/// Summarise `samples` (sorted by distance, distances finite). `max_points` ≥ 2.
pub fn keyframes_vs_distance(
    samples: &[GrowthSample],
    max_points: usize,
) -> Result<GrowthCurve, LifelongError> {
    if samples.iter().any(|s| !s.distance_m.is_finite())
        || samples.windows(2).any(|w| w[1].distance_m < w[0].distance_m)
    {
        return Err(LifelongError::InvalidInput(
            "growth samples must have finite, non-decreasing distances".into(),
        ));
    }
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return Ok(GrowthCurve {
            samples: Vec::new(),
            overall_per_metre: 0.0,
            recent_per_metre: 0.0,
        });
    };
    let rate = |a: &GrowthSample, b: &GrowthSample| {
        let d = b.distance_m - a.distance_m;
        if d > 0.0 { (b.keyframes as f64 - a.keyframes as f64) / d } else { 0.0 }
    };
    let quarter = last.distance_m - 0.25 * (last.distance_m - first.distance_m);
    let recent_start = samples.iter().rev().find(|s| s.distance_m <= quarter).unwrap_or(first);
    let keep = max_points.max(2);
    let picked = if samples.len() <= keep {
        samples.to_vec()
    } else {
        (0..keep).map(|i| samples[i * (samples.len() - 1) / (keep - 1)]).collect()
    };
    Ok(GrowthCurve {
        samples: picked,
        overall_per_metre: rate(first, last),
        recent_per_metre: rate(recent_start, last),
    })
}

/// One relocalization attempt, at the map-frame floor position it was made at (ground truth in
/// benches, the prior or the result in production).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RelocAttempt {
    pub x: f64,
    pub y: f64,
    pub success: bool,
}

/// Success rate of the attempts in one region, with the 95 % Wilson score interval (honest for
/// the handful of attempts a region often has).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegionSuccess {
    pub cell_x: i32,
    pub cell_y: i32,
    /// Region bounds in the map frame: `[x0, x0 + size) × [y0, y0 + size)`.
    pub x0: f64,
    pub y0: f64,
    pub size: f64,
    pub attempts: u64,
    pub successes: u64,
    pub rate: f64,
    pub rate_low: f64,
    pub rate_high: f64,
}

/// Default region size for success maps, metres.
pub const DEFAULT_REGION_SIZE_M: f64 = 5.0;

/// Per-region success rates over a `region_size` grid of the floor plan, sorted by cell.
pub fn region_success(
    attempts: &[RelocAttempt],
    region_size: f64,
) -> Result<Vec<RegionSuccess>, LifelongError> {
    let grid = PlaceGrid::new(region_size, 1)?;
    let mut cells: BTreeMap<(i32, i32), (u64, u64)> = BTreeMap::new();
    for a in attempts {
        let cell = grid.cell_of(a.x, a.y)?;
        let e = cells.entry(cell).or_insert((0, 0));
        e.0 += 1;
        e.1 += u64::from(a.success);
    }
    Ok(cells
        .into_iter()
        .map(|((cx, cy), (n, k))| {
            let (rate_low, rate_high) = wilson_interval(k, n);
            RegionSuccess {
                cell_x: cx,
                cell_y: cy,
                x0: f64::from(cx) * region_size,
                y0: f64::from(cy) * region_size,
                size: region_size,
                attempts: n,
                successes: k,
                rate: k as f64 / n as f64,
                rate_low,
                rate_high,
            }
        })
        .collect())
}

/// 95 % Wilson score interval of `k` successes in `n > 0` trials.
pub fn wilson_interval(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}
