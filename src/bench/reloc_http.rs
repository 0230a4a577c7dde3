//! `lifemap bench reloc-http`: relocalization throughput and latency over HTTP, on SQLite (one
//! node) or on one PostgreSQL database (one or two nodes), `concurrency` closed-loop clients
//! sending round-robin over the nodes; a list of concurrencies is a sweep. The two nodes are
//! in-process on one machine and share its cores with each other and with the clients, so the
//! two-node figure measures the cost of the shared store, not scale-out.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use bytes::Bytes;
use serde::Serialize;

use crate::api::ApiConfig;
use crate::api::dto::{PoseDto, RelocalizeRequest};
use crate::auth::rate::RateLimit;
use crate::client::{Client, WireFormat};
use crate::fixtures::is_wrong;
use crate::geometry::{Pose, se3};
use crate::server::{RunningServer, ServerConfig};
use crate::sim::rng::SimRng;
use crate::sim::{self, Appearance, SimConfig};

const WARM_UP: Duration = Duration::from_secs(2);

#[derive(Debug, Clone)]
pub struct RelocHttpConfig {
    /// 1, or 2 on one PostgreSQL database.
    pub nodes: usize,
    /// A PostgreSQL server (`postgres://user@host:port`): a fresh database on it, else SQLite.
    pub postgres: Option<String>,
    /// Client tasks per run; one run per entry.
    pub concurrency: Vec<usize>,
    pub seconds: u64,
    /// Simulated sessions of the full warehouse (day, night, day, …) uploaded through node 0.
    /// The first defines the map frame; the others stay in their own frames (not merged), so
    /// retrieval searches them but only the first session's keyframes can answer.
    pub sessions: usize,
}

/// One concurrency level. Latency percentiles and the localized fractions are of the 200
/// answers; `non_200` counts the other answers by status (0: transport error).
#[derive(Debug, Clone, Serialize)]
pub struct RelocHttpReport {
    pub backend: &'static str,
    pub nodes: usize,
    pub concurrency: usize,
    pub seconds: f64,
    pub requests: usize,
    pub requests_per_second: f64,
    pub ok_per_second: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
    pub p99_ms_exact: f64,
    pub p99_ms_perturbed: f64,
    pub localized_fraction: f64,
    /// Of the queries that are a stored keyframe's own features.
    pub localized_fraction_exact: f64,
    /// Of the perturbed copies.
    pub localized_fraction_perturbed: f64,
    /// Localized more than 0.5 m or 5° from the queried keyframe's uploaded pose.
    pub wrong: usize,
    /// Server time (the answer's `timings_us`) of the exact queries and of the perturbed copies.
    pub server_exact: ServerTimes,
    pub server_perturbed: ServerTimes,
    pub non_200: BTreeMap<u16, usize>,
    pub keyframes: usize,
    pub queries: usize,
    pub setup_seconds: f64,
}

/// Server-side figures of one query class, from the answers' `timings_us` (ms): p50 and p99 of
/// the total (request arrival to answer), and the mean of each pipeline stage.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ServerTimes {
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub mean_ms: f64,
    pub bow_ms: f64,
    pub retrieve_ms: f64,
    pub matching_ms: f64,
    pub ransac_ms: f64,
    pub refine_ms: f64,
}

struct Query {
    /// The JSON body.
    body: Bytes,
    perturbed: bool,
    /// The keyframe's uploaded pose (its session defines the map frame): the right answer.
    truth: Pose,
}

struct Sample {
    status: u16,
    ms: f64,
    perturbed: bool,
    localized: bool,
    wrong: bool,
    /// The answer's stage timings (µs): bow, retrieve, matching, ransac, refine, total.
    server_us: [f64; 6],
}

fn pose_of(p: &PoseDto) -> Pose {
    se3::from_position_quaternion(p.position, p.orientation)
}

/// Descriptor bits a perturbed query flips.
const FLIP: f64 = 0.05;

/// The sessions' upload files and the query set: every 3rd keyframe of the first session (the
/// map frame) with its own features, each followed by a perturbed copy (keypoints moved by up
/// to 1 px, each descriptor bit flipped with probability `FLIP`).
fn simulate(sessions: usize) -> anyhow::Result<(Vec<crate::client::SessionFile>, Vec<Query>)> {
    let config = SimConfig {
        sessions: (0..sessions)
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
    let mut rng = SimRng::new(config.seed);
    let mut queries = Vec::new();
    for kf in files.iter().take(1).flat_map(|f| f.keyframes.iter().step_by(3)) {
        let exact = RelocalizeRequest {
            camera: kf.camera,
            keypoints: kf.keypoints.clone(),
            descriptors: kf.descriptors.clone(),
            prior: None,
            session: None,
            timestamp: None,
            frame_id: None,
        };
        let truth = pose_of(&kf.pose);
        queries.push(Query { body: serde_json::to_vec(&exact)?.into(), perturbed: false, truth });
        let (w, h) = (kf.camera.width as f64 - 1.0, kf.camera.height as f64 - 1.0);
        let mut jitter = |x: f64, max: f64| (x + 2.0 * rng.uniform() - 1.0).clamp(0.0, max);
        let keypoints =
            kf.keypoints.iter().map(|k| [jitter(k[0], w), jitter(k[1], h), k[2], k[3]]).collect();
        let mut descriptors = BASE64.decode(&kf.descriptors)?;
        for byte in &mut descriptors {
            for bit in 0..8 {
                if rng.uniform() < FLIP {
                    *byte ^= 1 << bit;
                }
            }
        }
        let descriptors = BASE64.encode(&descriptors);
        let perturbed = RelocalizeRequest { keypoints, descriptors, ..exact };
        queries.push(Query {
            body: serde_json::to_vec(&perturbed)?.into(),
            perturbed: true,
            truth,
        });
    }
    Ok((files, queries))
}

/// One relocalization: the HTTP status (0: transport error), the answer's `status` (or the
/// error's `code`), the `Retry-After` of a refusal, and the answer itself.
async fn relocalize(
    http: &reqwest::Client,
    url: &str,
    body: Bytes,
) -> (u16, String, Option<u64>, serde_json::Value) {
    let sent = http
        .post(url)
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .body(body)
        .send()
        .await;
    let Ok(res) = sent else { return (0, String::new(), None, serde_json::Value::Null) };
    let status = res.status().as_u16();
    let retry =
        res.headers().get(reqwest::header::RETRY_AFTER).and_then(|v| v.to_str().ok()?.parse().ok());
    match res.bytes().await {
        Ok(b) => {
            let v: serde_json::Value = serde_json::from_slice(&b).unwrap_or_default();
            let outcome = v["status"].as_str().or(v["error"]["code"].as_str()).unwrap_or_default();
            (status, outcome.to_owned(), retry, v)
        }
        Err(_) => (0, String::new(), None, serde_json::Value::Null),
    }
}

/// A client task: queries back to back from `first` on, alternating over the nodes, until
/// `until`; a refusal or transport error waits its `Retry-After` (at most 1 s), as a robot does.
async fn worker(
    nodes: Arc<Vec<(reqwest::Client, String)>>,
    queries: Arc<Vec<Query>>,
    first: usize,
    until: Instant,
) -> Vec<Sample> {
    let mut samples = Vec::new();
    let mut n = 0;
    while Instant::now() < until {
        let q = &queries[(first + n) % queries.len()];
        let (http, url) = &nodes[n % nodes.len()];
        n += 1;
        let started = Instant::now();
        let (status, outcome, retry, answer) = relocalize(http, url, q.body.clone()).await;
        let ms = started.elapsed().as_secs_f64() * 1e3;
        let localized = status == 200 && outcome == "localized";
        let answered = serde_json::from_value::<PoseDto>(answer["pose"].clone()).ok();
        let wrong = localized && answered.is_none_or(|p| is_wrong(&pose_of(&p), &q.truth));
        let t = &answer["timings_us"];
        let server_us = ["bow", "retrieve", "match", "ransac", "refine", "total"]
            .map(|k| t[k].as_f64().unwrap_or(0.0));
        samples.push(Sample { status, ms, perturbed: q.perturbed, localized, wrong, server_us });
        if status == 503 || status == 0 {
            tokio::time::sleep(Duration::from_secs(retry.unwrap_or(1).min(1))).await;
        }
    }
    samples
}

/// `concurrency` workers for `length`; every sample and the wall time until the last answer.
async fn load(
    nodes: &Arc<Vec<(reqwest::Client, String)>>,
    queries: &Arc<Vec<Query>>,
    concurrency: usize,
    length: Duration,
) -> anyhow::Result<(Vec<Sample>, f64)> {
    let started = Instant::now();
    let mut workers = tokio::task::JoinSet::new();
    for t in 0..concurrency {
        let first = t * queries.len() / concurrency;
        workers.spawn(worker(nodes.clone(), queries.clone(), first, started + length));
    }
    let mut samples = Vec::new();
    while let Some(s) = workers.join_next().await {
        samples.extend(s?);
    }
    Ok((samples, started.elapsed().as_secs_f64()))
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len().max(1) - 1) as f64 * q).round() as usize;
    sorted.get(i).copied().unwrap_or(0.0)
}

fn server_times(samples: &[&Sample], perturbed: bool) -> ServerTimes {
    let kept: Vec<&[f64; 6]> =
        samples.iter().filter(|s| s.perturbed == perturbed).map(|s| &s.server_us).collect();
    let n = kept.len().max(1) as f64;
    let mean = |i: usize| kept.iter().map(|t| t[i]).sum::<f64>() / n / 1e3;
    let mut total: Vec<f64> = kept.iter().map(|t| t[5] / 1e3).collect();
    total.sort_by(f64::total_cmp);
    ServerTimes {
        p50_ms: percentile(&total, 0.50),
        p99_ms: percentile(&total, 0.99),
        mean_ms: mean(5),
        bow_ms: mean(0),
        retrieve_ms: mean(1),
        matching_ms: mean(2),
        ransac_ms: mean(3),
        refine_ms: mean(4),
    }
}

fn fraction(samples: &[&Sample], keep: impl Fn(&Sample) -> bool) -> f64 {
    let kept: Vec<_> = samples.iter().filter(|s| keep(s)).collect();
    kept.iter().filter(|s| s.localized).count() as f64 / kept.len().max(1) as f64
}

/// Start node A, upload through it and train, start node B (2 nodes), wait until every node
/// localizes a stored keyframe, then run each concurrency level in turn (a 2 s warm-up first);
/// `report` gets each level's figures as they are measured.
pub async fn run(
    c: &RelocHttpConfig,
    mut report: impl FnMut(&RelocHttpReport) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    anyhow::ensure!(matches!(c.nodes, 1 | 2), "--nodes must be 1 or 2");
    anyhow::ensure!(
        c.nodes == 1 || c.postgres.is_some(),
        "--nodes 2 needs --postgres (a SQLite file has one node)"
    );
    anyhow::ensure!(!c.concurrency.contains(&0), "--concurrency must be at least 1");
    anyhow::ensure!(c.sessions > 0, "--sessions must be at least 1");
    let setup_started = Instant::now();
    let sessions = c.sessions;
    let (files, queries) = tokio::task::spawn_blocking(move || simulate(sessions)).await??;
    let dir = tempfile::tempdir()?;
    let (mut auth, admin) = crate::auth::AuthConfig::with_generated_admin()?;
    // The per-token rate limit (1000/s by default) would cap the bench's one token.
    auth.rate = RateLimit { per_second: 0, burst: 0 };
    let db = match &c.postgres {
        Some(server) => crate::store::Database::Postgres(
            crate::store::postgres::testing::fresh_database(server, "lifemap_bench").await?,
        ),
        None => dir.path().join("bench.db").into(),
    };
    let config = ServerConfig {
        db,
        listen: "127.0.0.1:0".parse()?,
        api: ApiConfig { auth, ..ApiConfig::default() },
        db_max_bytes: None,
    };
    let mut servers = vec![RunningServer::start(&config).await?];
    let a = Client::with_token(&servers[0].url(), Some(admin.expose()))?;
    let map = a.create_map("reloc-http").await?.id;
    // Every keyframe is stored: the queries are stored keyframes, their uploaded poses the
    // truth. (A revisit the novelty gate drops is answered from the first pass's keyframes, in
    // their drifted frame, not at its own uploaded pose.)
    let res = a
        .http()
        .put(a.url(&format!("/v1/maps/{map}/settings")))
        .json(&serde_json::json!({"novelty_gate": false}))
        .send()
        .await?;
    anyhow::ensure!(res.status().is_success(), "settings: {}", res.text().await?);
    let mut keyframes = 0;
    for file in &files {
        keyframes += a.upload_session(&map, file, 50, WireFormat::Bincode).await?.1;
    }
    a.train_vocabulary(&map, 10, 4).await?;
    // Node B starts on the loaded store, so its catch-up is not part of what is measured.
    if c.nodes == 2 {
        servers.push(RunningServer::start(&config).await?);
    }
    let clients = servers
        .iter()
        .map(|s| Client::with_token(&s.url(), Some(admin.expose())))
        .collect::<Result<Vec<_>, _>>()?;
    let path = format!("/v1/maps/{map}/relocalize");
    let nodes: Arc<Vec<(reqwest::Client, String)>> =
        Arc::new(clients.iter().map(|c| (c.http().clone(), c.url(&path))).collect());
    // Every node serves what went through node 0: the last keyframe query localizes there.
    let probe = queries
        .iter()
        .rev()
        .find(|q| !q.perturbed)
        .ok_or_else(|| anyhow::anyhow!("no keyframe to query"))?;
    for (i, (http, url)) in nodes.iter().enumerate() {
        let started = Instant::now();
        loop {
            let (status, outcome, _, _) = relocalize(http, url, probe.body.clone()).await;
            if status == 200 && outcome == "localized" {
                break;
            }
            anyhow::ensure!(
                started.elapsed() < Duration::from_secs(120),
                "node {i} did not localize a keyframe uploaded through node 0 within 120 s \
                 (last answer: {status} {outcome})"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    let setup_seconds = setup_started.elapsed().as_secs_f64();
    let queries = Arc::new(queries);
    for &concurrency in &c.concurrency {
        load(&nodes, &queries, concurrency, WARM_UP).await?;
        let (samples, seconds) =
            load(&nodes, &queries, concurrency, Duration::from_secs(c.seconds)).await?;
        let ok: Vec<&Sample> = samples.iter().filter(|s| s.status == 200).collect();
        let sorted_ms = |keep: fn(&Sample) -> bool| {
            let mut ms: Vec<f64> = ok.iter().filter(|s| keep(s)).map(|s| s.ms).collect();
            ms.sort_by(f64::total_cmp);
            ms
        };
        let ms = sorted_ms(|_| true);
        let mut non_200 = BTreeMap::new();
        for s in samples.iter().filter(|s| s.status != 200) {
            *non_200.entry(s.status).or_insert(0) += 1;
        }
        report(&RelocHttpReport {
            backend: if c.postgres.is_some() { "postgres" } else { "sqlite" },
            nodes: c.nodes,
            concurrency,
            seconds,
            requests: samples.len(),
            requests_per_second: samples.len() as f64 / seconds,
            ok_per_second: ok.len() as f64 / seconds,
            p50_ms: percentile(&ms, 0.50),
            p95_ms: percentile(&ms, 0.95),
            p99_ms: percentile(&ms, 0.99),
            p99_ms_exact: percentile(&sorted_ms(|s| !s.perturbed), 0.99),
            p99_ms_perturbed: percentile(&sorted_ms(|s| s.perturbed), 0.99),
            localized_fraction: fraction(&ok, |_| true),
            localized_fraction_exact: fraction(&ok, |s| !s.perturbed),
            localized_fraction_perturbed: fraction(&ok, |s| s.perturbed),
            wrong: ok.iter().filter(|s| s.wrong).count(),
            server_exact: server_times(&ok, false),
            server_perturbed: server_times(&ok, true),
            non_200,
            keyframes,
            queries: queries.len(),
            setup_seconds,
        })?;
    }
    for server in servers.into_iter().rev() {
        server.stop().await?;
    }
    Ok(())
}

impl std::fmt::Display for RelocHttpReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let non_200: Vec<String> = self
            .non_200
            .iter()
            .map(|(s, n)| format!("{}: {n}", if *s == 0 { "err".into() } else { s.to_string() }))
            .collect();
        write!(
            f,
            "reloc-http: {} × {} node(s), concurrency {}: {} requests in {:.1} s, {:.1}/s ({:.1}/s \
             answered 200), p50 {:.1} ms p95 {:.1} ms p99 {:.1} ms \
             (exact {:.1}, perturbed {:.1}), localized {:.1} % \
             (exact {:.1} %, perturbed {:.1} %), wrong {}, non-200 [{}]; {} keyframes, {} queries, \
             setup {:.0} s\n  server time (ms) exact: {}\n  server time (ms) perturbed: {}",
            self.backend,
            self.nodes,
            self.concurrency,
            self.requests,
            self.seconds,
            self.requests_per_second,
            self.ok_per_second,
            self.p50_ms,
            self.p95_ms,
            self.p99_ms,
            self.p99_ms_exact,
            self.p99_ms_perturbed,
            100.0 * self.localized_fraction,
            100.0 * self.localized_fraction_exact,
            100.0 * self.localized_fraction_perturbed,
            self.wrong,
            non_200.join(", "),
            self.keyframes,
            self.queries,
            self.setup_seconds,
            self.server_exact,
            self.server_perturbed,
        )
    }
}

impl std::fmt::Display for ServerTimes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "p50 {:.1} p99 {:.1} mean {:.1} (bow {:.1}, retrieve {:.1}, matching {:.1}, ransac \
             {:.1}, refine {:.1})",
            self.p50_ms,
            self.p99_ms,
            self.mean_ms,
            self.bow_ms,
            self.retrieve_ms,
            self.matching_ms,
            self.ransac_ms,
            self.refine_ms
        )
    }
}
