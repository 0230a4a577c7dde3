//! `GET /metrics` in Prometheus' text format. What the process counts itself lives here
//! (request latency by matched route, 404/405 included; relocalization stage latency; uploaded
//! keyframes); what the map holds comes from the counters the store's writes keep (one row per
//! map, no table scan) and the in-memory index. Written by hand rather than with
//! `prometheus-client`: the per-map families are read from the store once per scrape, which the
//! crate's synchronous collectors would need buffered anyway, and the format is a few lines.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;

use crate::reloc::StageTimings;

/// Upper bounds of the latency buckets, seconds (Prometheus' defaults, plus 1 ms and 2.5 ms:
/// relocalizations live there).
pub const BUCKETS: [f64; 13] =
    [0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

#[derive(Debug, Clone, Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

impl Histogram {
    fn observe(&mut self, seconds: f64) {
        for (i, b) in BUCKETS.iter().enumerate() {
            if seconds <= *b {
                self.counts[i] += 1;
            }
        }
        self.count += 1;
        self.sum += seconds;
    }

    fn write(&self, out: &mut Exposition, name: &str, labels: &[(&str, &str)]) {
        for (i, b) in BUCKETS.iter().enumerate() {
            let le = b.to_string();
            out.sample(
                &format!("{name}_bucket"),
                &with(labels, ("le", &le)),
                self.counts[i] as f64,
            );
        }
        out.sample(&format!("{name}_bucket"), &with(labels, ("le", "+Inf")), self.count as f64);
        out.sample(&format!("{name}_sum"), labels, self.sum);
        out.sample(&format!("{name}_count"), labels, self.count as f64);
    }
}

fn with<'a>(labels: &[(&'a str, &'a str)], extra: (&'a str, &'a str)) -> Vec<(&'a str, &'a str)> {
    labels.iter().copied().chain([extra]).collect()
}

/// Builds the text exposition: `# HELP` / `# TYPE` once per family, escaped label values.
#[derive(Debug, Default)]
pub struct Exposition {
    out: String,
}

impl Exposition {
    pub fn family(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.out, "# HELP {name} {help}\n# TYPE {name} {kind}");
    }

    pub fn sample(&mut self, name: &str, labels: &[(&str, &str)], value: f64) {
        self.out.push_str(name);
        if !labels.is_empty() {
            self.out.push('{');
            for (i, (k, v)) in labels.iter().enumerate() {
                if i > 0 {
                    self.out.push(',');
                }
                let v = v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n");
                let _ = write!(self.out, "{k}=\"{v}\"");
            }
            self.out.push('}');
        }
        let _ = writeln!(self.out, " {value}");
    }

    pub fn finish(self) -> String {
        self.out
    }
}

/// What the process counts since it started.
#[derive(Debug, Default)]
pub struct RequestMetrics {
    by_route: Mutex<BTreeMap<(String, String, u16), Histogram>>,
    stages: Mutex<BTreeMap<&'static str, Histogram>>,
    uploaded: Mutex<BTreeMap<(String, &'static str), u64>>,
}

impl RequestMetrics {
    pub fn observe(&self, method: &str, route: &str, status: u16, seconds: f64) {
        let Ok(mut m) = self.by_route.lock() else { return };
        m.entry((method.to_owned(), route.to_owned(), status)).or_default().observe(seconds);
    }

    /// One relocalization's stage timings (microseconds) and its total latency.
    pub fn observe_relocalization(&self, t: &StageTimings, total_us: u64) {
        let Ok(mut m) = self.stages.lock() else { return };
        for (stage, us) in [
            ("bow", t.bow),
            ("retrieve", t.retrieve),
            ("match", t.matching),
            ("ransac", t.ransac),
            ("refine", t.refine),
            ("total", total_us),
        ] {
            m.entry(stage).or_default().observe(us as f64 * 1e-6);
        }
    }

    /// One more stage time (microseconds), e.g. `orb` for relocalizations from an image.
    pub fn observe_stage(&self, stage: &'static str, us: u64) {
        let Ok(mut m) = self.stages.lock() else { return };
        m.entry(stage).or_default().observe(us as f64 * 1e-6);
    }

    /// Keyframes an upload batch sent to `map`, by what became of them.
    pub fn observe_upload(&self, map: &str, stored: u64, duplicates: u64, dropped: u64) {
        let Ok(mut m) = self.uploaded.lock() else { return };
        for (outcome, n) in [("stored", stored), ("duplicate", duplicates), ("dropped", dropped)] {
            *m.entry((map.to_owned(), outcome)).or_insert(0) += n;
        }
    }

    /// The process' own families.
    pub fn render(&self, out: &mut Exposition) {
        out.family(
            "lifemap_http_request_duration_seconds",
            "histogram",
            "Request latency by matched route and status (404 and 405 as route \"unmatched\").",
        );
        if let Ok(m) = self.by_route.lock() {
            for ((method, route, status), h) in m.iter() {
                let status = status.to_string();
                let labels =
                    [("method", method.as_str()), ("route", route.as_str()), ("status", &status)];
                h.write(out, "lifemap_http_request_duration_seconds", &labels);
            }
        }
        out.family(
            "lifemap_relocalization_stage_duration_seconds",
            "histogram",
            "Relocalization time per pipeline stage (orb for images, bow, retrieve, match, ransac, refine, total).",
        );
        if let Ok(m) = self.stages.lock() {
            for (stage, h) in m.iter() {
                h.write(out, "lifemap_relocalization_stage_duration_seconds", &[("stage", stage)]);
            }
        }
        out.family(
            "lifemap_uploaded_keyframes_total",
            "counter",
            "Keyframes received in upload batches since start, by outcome (stored, duplicate, dropped by the novelty gate).",
        );
        if let Ok(m) = self.uploaded.lock() {
            for ((map, outcome), n) in m.iter() {
                out.sample(
                    "lifemap_uploaded_keyframes_total",
                    &[("map", map), ("outcome", outcome)],
                    *n as f64,
                );
            }
        }
    }
}

use crate::store::dashboard::MapSizes;

/// Reads one per-map gauge off a map's sizes.
type SizeOf = fn(&MapSizes) -> f64;

/// `GET /metrics`.
pub async fn scrape(State(state): State<super::AppState>) -> super::error::ApiResult<Response> {
    use axum::response::IntoResponse;
    let sizes = state.dashboard.map_sizes().await?;
    let mut out = Exposition::default();
    out.family("lifemap_build_info", "gauge", "The running build (always 1).");
    out.sample("lifemap_build_info", &[("version", env!("CARGO_PKG_VERSION"))], 1.0);
    render_map_sizes(&mut out, &sizes);
    render_indexes(&mut out, &state.app.indexes, &sizes);
    render_jobs_and_storage(&mut out, &state);
    state.metrics.render(&mut out);
    render_process(&mut out);
    Ok(([(axum::http::header::CONTENT_TYPE, "text/plain; version=0.0.4")], out.finish())
        .into_response())
}

/// The store's per-map counters (one row per map, kept by triggers: no table scan).
fn render_map_sizes(out: &mut Exposition, sizes: &[MapSizes]) {
    let per_map: [(&str, &str, SizeOf); 7] = [
        ("lifemap_keyframes", "Stored keyframes.", |m| m.keyframes as f64),
        ("lifemap_keyframe_bytes", "Bytes of the stored keyframe rows.", |m| {
            m.keyframe_bytes as f64
        }),
        ("lifemap_map_points", "Stored map points.", |m| m.map_points as f64),
        ("lifemap_places", "Places (floor cell x heading bin).", |m| m.places as f64),
        ("lifemap_experiences", "Experiences (appearances of places).", |m| m.experiences as f64),
        ("lifemap_sessions", "Sessions.", |m| m.sessions as f64),
        ("lifemap_distance_driven_meters", "Distance driven by all sessions, metres.", |m| {
            m.distance_m
        }),
    ];
    for (name, help, value) in per_map {
        out.family(name, "gauge", help);
        for m in sizes {
            out.sample(name, &[("map", &m.map.to_string())], value(m));
        }
    }
    out.family(
        "lifemap_relocalizations_total",
        "counter",
        "Relocalization attempts by outcome (all time, from the map's log).",
    );
    for m in sizes {
        for (status, n) in &m.attempts {
            out.sample(
                "lifemap_relocalizations_total",
                &[("map", &m.map.to_string()), ("status", status)],
                *n as f64,
            );
        }
    }
}

/// The in-memory inverted indexes' entries and heap bytes per map.
fn render_indexes(out: &mut Exposition, indexes: &crate::indexes::Indexes, sizes: &[MapSizes]) {
    let per_map: Vec<(String, (u64, usize))> = sizes
        .iter()
        .map(|m| {
            let index = indexes.map(m.map).read().ok().and_then(|r| {
                r.vocabulary_index()
                    .map(|p| (p.index.posting_list_lengths().sum::<u64>(), p.index.memory_bytes()))
            });
            (m.map.to_string(), index.unwrap_or((0, 0)))
        })
        .collect();
    out.family("lifemap_posting_entries", "gauge", "Entries of the in-memory inverted index.");
    for (map, (entries, _)) in &per_map {
        out.sample("lifemap_posting_entries", &[("map", map)], *entries as f64);
    }
    out.family(
        "lifemap_index_memory_bytes",
        "gauge",
        "Heap bytes of the in-memory inverted index.",
    );
    for (map, (_, bytes)) in &per_map {
        out.sample("lifemap_index_memory_bytes", &[("map", map)], *bytes as f64);
    }
}

/// Job gauges and counters, and the storage fault gauge.
fn render_jobs_and_storage(out: &mut Exposition, state: &super::AppState) {
    let (queued, running) = state.app.tasks.counts().active();
    out.family(
        "lifemap_jobs",
        "gauge",
        "Background jobs (training, re-indexing, merges) queued or running.",
    );
    out.sample("lifemap_jobs", &[("state", "queued")], queued as f64);
    out.sample("lifemap_jobs", &[("state", "running")], running as f64);
    out.family(
        "lifemap_jobs_ended_total",
        "counter",
        "Jobs ended since start, by kind and state (done, failed).",
    );
    for ((kind, end), n) in state.app.tasks.counts().ended() {
        out.sample("lifemap_jobs_ended_total", &[("kind", &kind), ("state", end)], n as f64);
    }
    let fault = state.health.degraded().map(|d| d.fault);
    out.family(
        "lifemap_storage_fault",
        "gauge",
        "Writes refused by the storage (1 for the current fault).",
    );
    for f in [crate::store::health::Fault::Full, crate::store::health::Fault::ReadOnly] {
        out.sample(
            "lifemap_storage_fault",
            &[("code", f.code())],
            f64::from(u8::from(fault == Some(f))),
        );
    }
}

/// Records every request, routed or not (a `Router::layer`, so 404 and 405 are seen too).
pub async fn record(State(state): State<super::AppState>, req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = req.method().as_str().to_owned();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let res = next.run(req).await;
    state.metrics.observe(&method, &route, res.status().as_u16(), started.elapsed().as_secs_f64());
    res
}

/// Resident and virtual memory, CPU seconds, open and maximum file descriptors and the start
/// time of this process, from `/proc/self` (the `process_*` names every exporter uses). Nothing
/// is written where `/proc` is missing.
pub fn render_process(out: &mut Exposition) {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return };
    // Fields after the parenthesised command name, which may itself contain spaces.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { return };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let field = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok());
    // Times are in clock ticks and rss in pages.
    // SAFETY: sysconf only reads a system constant.
    let (ticks, page) =
        unsafe { (libc::sysconf(libc::_SC_CLK_TCK), libc::sysconf(libc::_SC_PAGESIZE)) };
    let (ticks, page) = (ticks.max(1) as f64, page.max(1) as f64);
    if let (Some(utime), Some(stime)) = (field(11), field(12)) {
        out.family(
            "process_cpu_seconds_total",
            "counter",
            "User and system CPU time spent, seconds.",
        );
        out.sample("process_cpu_seconds_total", &[], (utime + stime) / ticks);
    }
    if let Some(vsize) = field(20) {
        out.family("process_virtual_memory_bytes", "gauge", "Virtual memory size, bytes.");
        out.sample("process_virtual_memory_bytes", &[], vsize);
    }
    if let Some(rss) = field(21) {
        out.family("process_resident_memory_bytes", "gauge", "Resident memory size, bytes.");
        out.sample("process_resident_memory_bytes", &[], rss * page);
    }
    if let (Some(start), Ok(uptime)) = (field(19), std::fs::read_to_string("/proc/uptime")) {
        let boot_uptime = uptime.split_whitespace().next().and_then(|v| v.parse::<f64>().ok());
        if let Some(up) = boot_uptime {
            let now = crate::auth::unix_now();
            out.family(
                "process_start_time_seconds",
                "gauge",
                "Start time of the process since the epoch, seconds.",
            );
            out.sample("process_start_time_seconds", &[], (now - up + start / ticks).round());
        }
    }
    if let Ok(fds) = std::fs::read_dir("/proc/self/fd") {
        out.family("process_open_fds", "gauge", "Open file descriptors.");
        out.sample("process_open_fds", &[], fds.count() as f64);
    }
    if let Ok(limits) = std::fs::read_to_string("/proc/self/limits")
        && let Some(max) = limits
            .lines()
            .find(|l| l.starts_with("Max open files"))
            .and_then(|l| l.split_whitespace().nth(3))
            .and_then(|v| v.parse::<f64>().ok())
    {
        out.family("process_max_fds", "gauge", "Maximum open file descriptors (soft limit).");
        out.sample("process_max_fds", &[], max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_values_are_escaped() {
        let mut e = Exposition::default();
        e.sample("x", &[("a", "q\"b\\c\nd")], 1.0);
        assert_eq!(e.finish(), "x{a=\"q\\\"b\\\\c\\nd\"} 1\n");
    }

    #[test]
    fn histogram_buckets_are_cumulative() {
        let mut h = Histogram::default();
        for s in [0.0005, 0.003, 0.003, 20.0] {
            h.observe(s);
        }
        assert_eq!(h.counts[0], 1);
        assert_eq!(h.counts[2], 3);
        assert_eq!(h.counts[BUCKETS.len() - 1], 3);
        assert_eq!(h.count, 4);
    }
}
