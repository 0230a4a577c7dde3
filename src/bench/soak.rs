//! `lifemap bench soak`: the server under a fleet's load, on loopback, bounded in time.
//!
//! A `lifemap serve` child process (this binary, or `--server-binary`) on a temporary database
//! gets the simulator's full warehouse: one mapping session (the map frame) and a second one to
//! merge, then its vocabulary. Two phases follow, each of fixed length:
//! 1. **idle**: `robots` robots relocalize in a closed loop (each sends the next kidnapped
//!    query as soon as it has its answer; a `503` is retried after its `Retry-After`);
//! 2. **load**: the same robots, plus `uploaders` robots uploading sessions in batches of 20
//!    (bincode, back to back), plus a training job and a merge job queued at its start.
//!
//! Reported per phase and route: requests/s, p50 / p99 / p99.9 latency of the answered (2xx)
//! requests, status counts and the median time to a `503`; the
//! server's RSS (from `/proc`) at start and end and over the load phase's second half; the jobs'
//! states; and the time SIGTERM takes to stop the server at the end (jobs may still run).
//! Targets: no 5xx but the documented 503s, relocalize p99 under load ≤ 3× its idle p99, RSS
//! flat over the load phase's second half.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use serde::Serialize;
use serde_json::{Value, json};

use crate::client::{Client, SessionFile, WireFormat};
use crate::features::Descriptor;
use crate::sim::{self, Appearance, SimConfig};

#[derive(Debug, Clone)]
pub struct SoakConfig {
    /// Length of the load phase.
    pub seconds: u64,
    /// Length of the relocalization-only phase before it.
    pub idle_seconds: u64,
    pub robots: usize,
    pub uploaders: usize,
    /// The server to start (default: this executable).
    pub server_binary: Option<PathBuf>,
    /// Extra arguments for `serve` (e.g. limits).
    pub server_args: Vec<String>,
}

impl Default for SoakConfig {
    fn default() -> Self {
        SoakConfig {
            seconds: 60,
            idle_seconds: 20,
            robots: 32,
            uploaders: 4,
            server_binary: None,
            server_args: Vec::new(),
        }
    }
}

/// One route's requests in one phase.
#[derive(Debug, Clone, Serialize)]
pub struct RouteReport {
    pub phase: &'static str,
    pub route: &'static str,
    pub requests: usize,
    pub per_second: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    /// Median time to a `503` answer.
    pub refused_p50_ms: f64,
    pub statuses: BTreeMap<u16, usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub setup_seconds: f64,
    pub routes: Vec<RouteReport>,
    /// Responses with a 5xx status other than 503.
    pub unexpected_5xx: usize,
    /// Transport errors (connection refused / reset, client timeout).
    pub transport_errors: usize,
    pub rss_start_mb: f64,
    pub rss_end_mb: f64,
    /// RSS at the start and end of the load phase's second half, and its peak there.
    pub rss_second_half_mb: [f64; 3],
    pub jobs: Vec<Value>,
    pub shutdown_seconds: Option<f64>,
    pub load_p99_over_idle_p99: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Phase {
    Idle,
    Load,
}

impl Phase {
    fn name(self) -> &'static str {
        match self {
            Phase::Idle => "idle",
            Phase::Load => "load",
        }
    }
}

/// What every worker records: `(phase, route, status or 0 for a transport error, latency)`.
#[derive(Default)]
struct Samples(Mutex<Vec<(Phase, &'static str, u16, Duration)>>);

impl Samples {
    fn push(&self, phase: Phase, route: &'static str, status: u16, latency: Duration) {
        if let Ok(mut v) = self.0.lock() {
            v.push((phase, route, status, latency));
        }
    }
}

/// The server child process; killed if the bench stops early.
struct ServerProcess {
    child: std::process::Child,
    url: String,
    /// The server's `LIFEMAP_ADMIN_TOKEN` (the load is not rate limited: `LIFEMAP_RATE_LIMIT=0`).
    admin: crate::auth::secret::Secret,
    _dir: tempfile::TempDir,
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl ServerProcess {
    async fn start(config: &SoakConfig) -> anyhow::Result<ServerProcess> {
        let dir = tempfile::tempdir()?;
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let binary = match &config.server_binary {
            Some(b) => b.clone(),
            None => std::env::current_exe()?,
        };
        let log = std::fs::File::create(dir.path().join("server.log"))?;
        let admin = crate::auth::secret::Secret::generate()?;
        let child = std::process::Command::new(&binary)
            .arg("serve")
            .arg("--db")
            .arg(dir.path().join("soak.db"))
            .arg("--listen")
            .arg(format!("127.0.0.1:{port}"))
            .args(&config.server_args)
            .env("LIFEMAP_LOG", "warn")
            .env("LIFEMAP_ADMIN_TOKEN", admin.expose())
            .env("LIFEMAP_RATE_LIMIT", "0")
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {}", binary.display()))?;
        let url = format!("http://127.0.0.1:{port}");
        let server = ServerProcess { child, url, admin, _dir: dir };
        let http = reqwest::Client::new();
        for _ in 0..600 {
            if let Ok(r) = http.get(format!("{}/readyz", server.url)).send().await
                && r.status().is_success()
            {
                return Ok(server);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        bail!("the server did not become ready within 60 s")
    }

    fn rss_mb(&self) -> f64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()));
        status
            .ok()
            .and_then(|s| {
                let line = s.lines().find(|l| l.starts_with("VmRSS:"))?.to_owned();
                line.split_whitespace().nth(1)?.parse::<f64>().ok()
            })
            .map_or(0.0, |kb| kb / 1024.0)
    }

    /// SIGTERM, then wait (at most `limit`) for the exit; the time it took, if it exited.
    async fn terminate(&mut self, limit: Duration) -> Option<f64> {
        let started = Instant::now();
        // SAFETY: kill(2) on our own child's pid with a constant signal.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        while started.elapsed() < limit {
            if let Ok(Some(_)) = self.child.try_wait() {
                return Some(started.elapsed().as_secs_f64());
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        None
    }
}

/// Pre-encoded request bodies.
struct Workload {
    /// Relocalize bodies (JSON, as robots send them).
    queries: Vec<bytes::Bytes>,
    /// Per uploader: its session's batches, bincode.
    uploads: Vec<Vec<bytes::Bytes>>,
}

fn relocalize_body(q: &sim::SimQuery) -> anyhow::Result<bytes::Bytes> {
    let keypoints: Vec<[f64; 4]> = q
        .keypoints
        .iter()
        .map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64])
        .collect();
    let body = json!({
        "camera": q.camera,
        "keypoints": keypoints,
        "descriptors": BASE64.encode(Descriptor::slice_to_bytes(&q.descriptors)),
    });
    Ok(serde_json::to_vec(&body)?.into())
}

/// The full warehouse: sessions 0 (map) and 1 (to merge) for the setup, one session per
/// uploader, and the kidnapped queries inside the map.
fn simulate(uploaders: usize) -> anyhow::Result<(Vec<SessionFile>, Workload)> {
    let config = SimConfig {
        sessions: (0..2 + uploaders)
            .map(|i| if i % 2 == 0 { Appearance::Day } else { Appearance::Night })
            .collect(),
        ..SimConfig::default()
    };
    let world = sim::simulate(&config)?;
    let files = world
        .sessions
        .iter()
        .map(|s| crate::demo::upload_file(s, config.seed))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let queries = world
        .queries
        .iter()
        .filter(|q| q.in_map)
        .map(relocalize_body)
        .collect::<anyhow::Result<Vec<_>>>()?;
    let uploads = files[2..]
        .iter()
        .map(|f| {
            f.batches(20)
                .iter()
                .map(|b| Ok(crate::codec::encode_bincode(b)?.into()))
                .collect::<anyhow::Result<Vec<bytes::Bytes>>>()
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((files[..2].to_vec(), Workload { queries, uploads }))
}

/// Upload the setup sessions and wait until the map has its vocabulary (the automatic training
/// and its re-indexing); returns the map id and the second session's id.
pub(super) async fn setup(
    client: &Client,
    sessions: &[SessionFile],
) -> anyhow::Result<(String, String)> {
    let map = client.create_map("soak").await?.id;
    let mut ids = Vec::new();
    for file in sessions {
        ids.push(client.upload_session(&map, file, 50, WireFormat::Bincode).await?.0);
    }
    for _ in 0..6000 {
        let v = client.http().get(client.url(&format!("/v1/maps/{map}/vocabulary"))).send().await?;
        if v.status().is_success() && no_job_running(client, &map).await? {
            return Ok((map, ids.swap_remove(1)));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    bail!("the map got no vocabulary within 10 minutes")
}

async fn no_job_running(client: &Client, map: &str) -> anyhow::Result<bool> {
    // Jobs are numbered per map from 1: poll until one is not found.
    for n in 1.. {
        let res = client.http().get(client.url(&format!("/v1/jobs/{map}-{n}"))).send().await?;
        if res.status() == 404 {
            return Ok(true);
        }
        let job: Value = res.json().await?;
        if matches!(job["state"].as_str(), Some("queued" | "running")) {
            return Ok(false);
        }
    }
    Ok(true)
}

/// A robot: relocalize queries in a closed loop until `until`.
async fn robot(
    http: reqwest::Client,
    url: String,
    queries: Arc<Vec<bytes::Bytes>>,
    first: usize,
    phase: Phase,
    until: Instant,
    samples: Arc<Samples>,
) {
    let mut i = first;
    while Instant::now() < until {
        let body = queries[i % queries.len()].clone();
        i += 1;
        let started = Instant::now();
        let sent = http
            .post(&url)
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .body(body)
            .send()
            .await;
        let (status, retry_after) = match sent {
            Ok(res) => {
                let status = res.status().as_u16();
                let retry = res
                    .headers()
                    .get(reqwest::header::RETRY_AFTER)
                    .and_then(|v| v.to_str().ok())
                    .and_then(|v| v.parse::<u64>().ok());
                let _ = res.bytes().await;
                (status, retry)
            }
            Err(_) => (0, Some(1)),
        };
        samples.push(phase, "relocalize", status, started.elapsed());
        if let Some(s) = retry_after.filter(|_| status == 503 || status == 0) {
            tokio::time::sleep(Duration::from_secs(s.min(1))).await;
        }
    }
}

/// An uploading robot: a new session, its batches back to back, again, until `until`.
async fn uploader(
    client: Client,
    map: String,
    batches: Vec<bytes::Bytes>,
    until: Instant,
    samples: Arc<Samples>,
) {
    while Instant::now() < until {
        let started = Instant::now();
        let session = client.create_session(&map, "soak-uploader", None).await;
        samples.push(
            Phase::Load,
            "other",
            if session.is_ok() { 201 } else { 0 },
            started.elapsed(),
        );
        let Ok(session) = session else {
            tokio::time::sleep(Duration::from_secs(1)).await;
            continue;
        };
        let url = client.url(&format!("/v1/maps/{map}/sessions/{}/keyframes", session.id));
        for body in &batches {
            if Instant::now() >= until {
                return;
            }
            let started = Instant::now();
            let sent = client
                .http()
                .post(&url)
                .header(reqwest::header::CONTENT_TYPE, crate::api::extract::BINCODE)
                .body(body.clone())
                .send()
                .await;
            let status = match sent {
                Ok(res) => {
                    let s = res.status().as_u16();
                    let _ = res.bytes().await;
                    s
                }
                Err(_) => 0,
            };
            samples.push(Phase::Load, "upload", status, started.elapsed());
            if status == 503 || status == 0 {
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
}

/// Queue a training and a merge job at the load phase's start; poll them once a second.
async fn jobs(
    client: Client,
    map: String,
    merge_session: String,
    until: Instant,
    samples: Arc<Samples>,
) -> Vec<String> {
    let mut ids = Vec::new();
    let requests = [
        (format!("/v1/maps/{map}/vocabulary/train"), json!({"k": 10, "levels": 6})),
        (format!("/v1/maps/{map}/merge"), json!({"sessions": [merge_session]})),
    ];
    for (path, body) in requests {
        let started = Instant::now();
        match client.http().post(client.url(&path)).json(&body).send().await {
            Ok(res) => {
                samples.push(Phase::Load, "other", res.status().as_u16(), started.elapsed());
                if let Ok(v) = res.json::<Value>().await
                    && let Some(job) = v["job"].as_str()
                {
                    ids.push(job.to_owned());
                }
            }
            Err(_) => samples.push(Phase::Load, "other", 0, started.elapsed()),
        }
    }
    while Instant::now() < until {
        tokio::time::sleep(Duration::from_secs(1)).await;
        for job in &ids {
            let started = Instant::now();
            let status =
                match client.http().get(client.url(&format!("/v1/jobs/{job}"))).send().await {
                    Ok(res) => res.status().as_u16(),
                    Err(_) => 0,
                };
            samples.push(Phase::Load, "other", status, started.elapsed());
        }
    }
    ids
}

fn percentile_ms(sorted: &[Duration], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)].as_secs_f64() * 1e3
}

fn route_reports(samples: &Samples, seconds: &[(Phase, f64)]) -> Vec<RouteReport> {
    let all = samples.0.lock().map(|v| v.clone()).unwrap_or_default();
    let mut groups: BTreeMap<(Phase, &'static str), Vec<(u16, Duration)>> = BTreeMap::new();
    for (phase, route, status, latency) in all {
        groups.entry((phase, route)).or_default().push((status, latency));
    }
    groups
        .into_iter()
        .map(|((phase, route), v)| {
            // Latency of answers (2xx); refusals (503) are counted, and timed on their own.
            let sorted = |keep: fn(u16) -> bool| {
                let mut l: Vec<Duration> =
                    v.iter().filter(|(s, _)| keep(*s)).map(|(_, l)| *l).collect();
                l.sort();
                l
            };
            let latencies = sorted(|s| (200..300).contains(&s));
            let refused = sorted(|s| s == 503);
            let mut statuses = BTreeMap::new();
            for (s, _) in &v {
                *statuses.entry(*s).or_insert(0) += 1;
            }
            let secs = seconds.iter().find(|(p, _)| *p == phase).map_or(1.0, |(_, s)| *s);
            RouteReport {
                phase: phase.name(),
                route,
                requests: v.len(),
                per_second: v.len() as f64 / secs,
                p50_ms: percentile_ms(&latencies, 0.5),
                p99_ms: percentile_ms(&latencies, 0.99),
                p999_ms: percentile_ms(&latencies, 0.999),
                refused_p50_ms: percentile_ms(&refused, 0.5),
                statuses,
            }
        })
        .collect()
}

pub async fn run(config: &SoakConfig) -> anyhow::Result<SoakReport> {
    let started = Instant::now();
    let (setup_sessions, workload) = tokio::task::spawn_blocking({
        let uploaders = config.uploaders;
        move || simulate(uploaders)
    })
    .await??;
    let mut server = ServerProcess::start(config).await?;
    let client = Client::with_token(&server.url, Some(server.admin.expose()))?;
    let (map, merge_session) = setup(&client, &setup_sessions).await?;
    let setup_seconds = started.elapsed().as_secs_f64();
    let samples = Arc::new(Samples::default());
    let queries = Arc::new(workload.queries);
    let reloc_url = client.url(&format!("/v1/maps/{map}/relocalize"));
    let rss_start = server.rss_mb();
    let mut rss: Vec<(Instant, f64)> = Vec::new();

    let mut phase_seconds = Vec::new();
    let mut job_ids = Vec::new();
    for (phase, seconds) in [(Phase::Idle, config.idle_seconds), (Phase::Load, config.seconds)] {
        let phase_start = Instant::now();
        let until = phase_start + Duration::from_secs(seconds);
        let mut workers = tokio::task::JoinSet::new();
        for r in 0..config.robots {
            workers.spawn(robot(
                client.http().clone(),
                reloc_url.clone(),
                queries.clone(),
                r * 7,
                phase,
                until,
                samples.clone(),
            ));
        }
        let job_task = (phase == Phase::Load).then(|| {
            for batches in &workload.uploads {
                workers.spawn(uploader(
                    client.clone(),
                    map.clone(),
                    batches.clone(),
                    until,
                    samples.clone(),
                ));
            }
            tokio::spawn(jobs(
                client.clone(),
                map.clone(),
                merge_session.clone(),
                until,
                samples.clone(),
            ))
        });
        while Instant::now() < until {
            if phase == Phase::Load {
                rss.push((Instant::now(), server.rss_mb()));
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        while workers.join_next().await.is_some() {}
        if let Some(t) = job_task {
            job_ids = t.await.unwrap_or_default();
        }
        phase_seconds.push((phase, phase_start.elapsed().as_secs_f64()));
    }
    let rss_end = server.rss_mb();
    let mut jobs = Vec::new();
    for job in &job_ids {
        let j = client.get_json(&format!("/v1/jobs/{job}")).await.unwrap_or(Value::Null);
        jobs.push(json!({"job": job, "state": j["state"], "progress": j["progress"]}));
    }
    let shutdown_seconds = server.terminate(Duration::from_secs(120)).await;

    let routes = route_reports(&samples, &phase_seconds);
    let all = samples.0.lock().map(|v| v.clone()).unwrap_or_default();
    let unexpected_5xx = all.iter().filter(|s| s.2 >= 500 && s.2 != 503).count();
    let transport_errors = all.iter().filter(|s| s.2 == 0).count();
    let p99 = |phase: &str| {
        routes
            .iter()
            .find(|r| r.phase == phase && r.route == "relocalize")
            .map_or(0.0, |r| r.p99_ms)
    };
    let load_p99_over_idle_p99 = p99("load") / p99("idle").max(1e-9);
    let second_half: Vec<f64> = rss[rss.len() / 2..].iter().map(|(_, m)| *m).collect();
    let rss_second_half_mb = [
        second_half.first().copied().unwrap_or(0.0),
        second_half.last().copied().unwrap_or(0.0),
        second_half.iter().copied().fold(0.0, f64::max),
    ];
    Ok(SoakReport {
        setup_seconds,
        routes,
        unexpected_5xx,
        transport_errors,
        rss_start_mb: rss_start,
        rss_end_mb: rss_end,
        rss_second_half_mb,
        jobs,
        shutdown_seconds,
        load_p99_over_idle_p99,
    })
}

impl std::fmt::Display for SoakReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "soak: setup {:.0} s (simulate, upload 2 sessions, vocabulary)",
            self.setup_seconds
        )?;
        for r in &self.routes {
            let statuses: Vec<String> = r
                .statuses
                .iter()
                .map(|(s, n)| {
                    format!("{}: {n}", if *s == 0 { "err".into() } else { s.to_string() })
                })
                .collect();
            writeln!(
                f,
                "{:5} {:10} {:6} requests {:7.1}/s  answered p50 {:7.1} ms  p99 {:7.1} ms  p99.9 \
                 {:7.1} ms  [{}]  503 p50 {:.0} ms",
                r.phase,
                r.route,
                r.requests,
                r.per_second,
                r.p50_ms,
                r.p99_ms,
                r.p999_ms,
                statuses.join(", "),
                r.refused_p50_ms
            )?;
        }
        let [h0, h1, peak] = self.rss_second_half_mb;
        writeln!(
            f,
            "RSS {:.0} MB at start, {:.0} MB at end; load phase second half {h0:.0} → {h1:.0} MB (peak {peak:.0})",
            self.rss_start_mb, self.rss_end_mb
        )?;
        writeln!(f, "jobs at the end: {}", serde_json::to_string(&self.jobs).unwrap_or_default())?;
        match self.shutdown_seconds {
            Some(s) => writeln!(f, "SIGTERM to exit: {s:.2} s")?,
            None => writeln!(f, "SIGTERM to exit: did not exit within 120 s (killed)")?,
        }
        write!(
            f,
            "targets: 5xx other than 503: {} (target 0), transport errors {}; relocalize p99 load / \
             idle = {:.2} (target <= 3)",
            self.unexpected_5xx, self.transport_errors, self.load_p99_over_idle_p99
        )
    }
}
