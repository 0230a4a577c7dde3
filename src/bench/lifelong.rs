//! `lifemap bench lifelong`: the growth benchmark of issue 5, run against the real server.
//!
//! A ~200 m patrol loop (keyframe every 0.5 m, ~400 per lap) is driven lap after lap, the
//! appearance alternating day / night; each lap is one session uploaded over HTTP in batches of
//! 50 with map-frame poses (the patrol is drift-free, as a robot that relocalized on boot). Two
//! maps, two policies:
//! - `unbounded`: no novelty gate, no culling — the map grows by a lap every lap;
//! - `bounded`: the defaults — novelty gate (verification by the relocalization pipeline) and
//!   the cull pass after each batch.
//!
//! With `--single-session` the laps are driven as a patrol robot drives them (one session per
//! boot), all three bounded: a session per lap (the reference), one session for every lap, and
//! a session closed and reopened every 10 laps.
//!
//! After every lap the stored keyframes are read from `GET /stats`. At the end, held-out
//! queries (every 5th keyframe of two further laps, one per appearance, never uploaded) are
//! relocalized over HTTP against each map: recall of correct poses (< 10 cm, < 2°), wrong
//! answers (> 0.5 m or 5°), and latency. Keyframes against laps for each run are drawn to a
//! PNG.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use serde::Serialize;
use serde_json::{Value, json};

use super::plot::{LineChart, Series};
use crate::api::ApiConfig;
use crate::client::{Client, WireFormat};
use crate::features::Descriptor;
use crate::fixtures::patrol::{PatrolConfig, PatrolLoop};
use crate::geometry::{Pose, se3};
use crate::server::{RunningServer, ServerConfig};

#[derive(Debug, Clone)]
pub struct LifelongBenchConfig {
    pub laps: usize,
    pub batch: usize,
    /// Fraction of landmarks whose descriptor changes at night (the sim's default is 0.4; a
    /// stronger night makes the second appearance one the day experience cannot verify).
    pub night_changed_fraction: f64,
    pub plot: PathBuf,
    pub query_every: usize,
    /// The patrol robot's runs (see the module doc) instead of unbounded against bounded.
    pub single_session: bool,
}

impl Default for LifelongBenchConfig {
    fn default() -> Self {
        LifelongBenchConfig {
            laps: 50,
            batch: 50,
            night_changed_fraction: 0.9,
            plot: PathBuf::from("lifelong-growth.png"),
            query_every: 5,
            single_session: false,
        }
    }
}

/// Which map policy a run uses and how its laps are split into sessions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    pub bounded: bool,
    /// A new session every this many laps (1: one per lap; `usize::MAX`: one session).
    pub laps_per_session: usize,
}

impl Run {
    fn label(&self) -> String {
        let policy = if self.bounded { "bounded" } else { "unbounded" };
        match self.laps_per_session {
            1 => policy.to_string(),
            usize::MAX => format!("{policy}, one session"),
            n => format!("{policy}, a session per {n} laps"),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct PolicyReport {
    pub policy: String,
    /// Stored keyframes after each lap.
    pub keyframes_after_lap: Vec<u64>,
    pub experiences: u64,
    pub places: u64,
    pub experiences_per_place: Value,
    pub database_bytes: u64,
    pub upload_seconds: f64,
    pub queries: usize,
    pub correct: usize,
    pub wrong: usize,
    pub recall: f64,
    pub latency_ms_p50: f64,
    pub latency_ms_p99: f64,
    /// Keyframes after the last lap / after lap 2, counting laps from 1 (target for bounded
    /// runs ≤ 1.25).
    pub growth_ratio: f64,
    /// Recall minus the first run's, percentage points (target ≥ −2).
    pub recall_delta_pp: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LifelongBenchReport {
    pub lap_length_m: f64,
    pub laps: usize,
    /// The first is the recall reference: unbounded, or with `--single-session` bounded with a
    /// session per lap.
    pub runs: Vec<PolicyReport>,
    pub plot: PathBuf,
}

struct HeldOut {
    camera: Value,
    keypoints: Vec<[f64; 4]>,
    descriptors: String,
    truth: Pose,
}

fn held_out(patrol: &PatrolLoop, laps: usize, every: usize) -> anyhow::Result<Vec<HeldOut>> {
    let mut out = Vec::new();
    for lap in [laps, laps + 1] {
        let l = patrol.lap(lap)?;
        for (k, truth) in l.session.keyframes.iter().zip(&l.map_poses).step_by(every.max(1)) {
            out.push(HeldOut {
                camera: serde_json::to_value(k.camera)?,
                keypoints: k
                    .keypoints
                    .iter()
                    .map(|p| [p.x as f64, p.y as f64, p.octave as f64, p.angle as f64])
                    .collect(),
                descriptors: BASE64.encode(Descriptor::slice_to_bytes(&k.descriptors)),
                truth: *truth,
            });
        }
    }
    Ok(out)
}

async fn stats(client: &Client, map: &str) -> anyhow::Result<Value> {
    Ok(client.get_json(&format!("/v1/maps/{map}/stats")).await?)
}

/// Wait for the automatic vocabulary, then train the k10 L6 one (retrying while a job runs).
async fn vocabulary(client: &Client, map: &str) -> anyhow::Result<()> {
    for attempt in 0..600 {
        match client.train_vocabulary(map, 10, 6).await {
            Ok(_) => return Ok(()),
            Err(e) if attempt < 599 && e.to_string().contains("job") => {
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
            }
            Err(e) => return Err(e.into()),
        }
    }
    anyhow::bail!("vocabulary training never started")
}

async fn run_policy(
    run: Run,
    patrol: &PatrolLoop,
    config: &LifelongBenchConfig,
    queries: &[HeldOut],
) -> anyhow::Result<PolicyReport> {
    let dir = tempfile::tempdir()?;
    let (auth, admin) = crate::auth::AuthConfig::with_generated_admin()?;
    let server_config = ServerConfig {
        db: dir.path().join("lifelong.db").into(),
        listen: "127.0.0.1:0".parse()?,
        api: ApiConfig { auth, ..ApiConfig::default() },
        db_max_bytes: None,
    };
    let server = RunningServer::start(&server_config).await?;
    let client = Client::with_token(&server.url(), Some(admin.expose()))?;
    let policy = run.label();
    let map = client.create_map(&policy).await?.id;
    if !run.bounded {
        let res = client
            .http()
            .put(client.url(&format!("/v1/maps/{map}/settings")))
            .json(&json!({"novelty_gate": false, "cull_on_upload": false}))
            .send()
            .await?;
        anyhow::ensure!(res.status().is_success(), "settings: {}", res.text().await?);
    }
    let started = Instant::now();
    let mut keyframes_after_lap = Vec::with_capacity(config.laps);
    let mut session = String::new();
    for lap in 0..config.laps {
        let l = patrol.lap(lap)?;
        let mut file = crate::demo::upload_file(&l.session, lap as u64)?;
        let part = lap % run.laps_per_session;
        if part == 0 {
            if !session.is_empty() {
                client.close_session(&map, &session).await?;
            }
            let label = format!("from lap {lap}");
            session = client.create_session_in(&map, "patrol", Some(&label), true).await?.id;
        }
        crate::demo::continue_session(&mut file, part);
        for batch in file.batches(config.batch) {
            client.upload(&map, &session, &batch, WireFormat::Bincode).await?;
        }
        if lap == 0 {
            vocabulary(&client, &map).await?;
        }
        let s = stats(&client, &map).await?;
        let kf = s["keyframes"].as_u64().unwrap_or(0);
        println!(
            "  {policy:30} lap {lap:3} ({:5}): {kf:6} keyframes, {:5} experiences",
            patrol.appearance_of(lap).label(),
            s["experiences"]
        );
        keyframes_after_lap.push(kf);
    }
    let upload_seconds = started.elapsed().as_secs_f64();

    let (mut correct, mut wrong) = (0, 0);
    let mut latencies = Vec::with_capacity(queries.len());
    for q in queries {
        let body =
            json!({"camera": q.camera, "keypoints": q.keypoints, "descriptors": q.descriptors});
        let t = Instant::now();
        let r: Value = client
            .http()
            .post(client.url(&format!("/v1/maps/{map}/relocalize")))
            .json(&body)
            .send()
            .await?
            .json()
            .await?;
        latencies.push(t.elapsed().as_secs_f64() * 1e3);
        if r["status"] != "localized" {
            continue;
        }
        let p = &r["pose"];
        let parse = |v: &Value, n: usize| -> Vec<f64> {
            (0..n).map(|i| v[i].as_f64().unwrap_or(f64::NAN)).collect()
        };
        let (t3, q4) = (parse(&p["position"], 3), parse(&p["orientation"], 4));
        let pose =
            se3::from_position_quaternion([t3[0], t3[1], t3[2]], [q4[0], q4[1], q4[2], q4[3]]);
        let (dr, dt) = se3::pose_error(&q.truth, &pose);
        if dt < 0.10 && dr.to_degrees() < 2.0 {
            correct += 1;
        } else if dt > crate::fixtures::WRONG_M || dr.to_degrees() > crate::fixtures::WRONG_DEG {
            wrong += 1;
            let t = q.truth.translation.vector;
            println!(
                "  {policy} WRONG answer: truth ({:.2}, {:.2}) answer ({:.2}, {:.2}) off {dt:.2} m \
                 {:.1}°, keyframe {}, {} of {} inliers, false-accept {:e}",
                t.x,
                t.y,
                t3[0],
                t3[1],
                dr.to_degrees(),
                r["keyframe"],
                r["inliers"],
                r["correspondences"],
                r["false_accept_probability"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    latencies.sort_by(f64::total_cmp);
    let pct = |p: f64| {
        latencies.get(((latencies.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(0.0)
    };
    let s = stats(&client, &map).await?;
    server.stop().await?;
    let database_bytes = server_config
        .db
        .sqlite_path()
        .and_then(|p| std::fs::metadata(p).ok())
        .map_or(0, |m| m.len());
    // Laps count from 1 here and in the target: lap 2 is index 1.
    let lap2 = keyframes_after_lap.get(1.min(config.laps.saturating_sub(1))).copied().unwrap_or(0);
    let last = keyframes_after_lap.last().copied().unwrap_or(0);
    Ok(PolicyReport {
        policy,
        growth_ratio: last as f64 / lap2.max(1) as f64,
        recall_delta_pp: 0.0,
        keyframes_after_lap,
        experiences: s["experiences"].as_u64().unwrap_or(0),
        places: s["places"].as_u64().unwrap_or(0),
        experiences_per_place: s["experiences_per_place"].clone(),
        database_bytes,
        upload_seconds,
        queries: queries.len(),
        correct,
        wrong,
        recall: correct as f64 / queries.len().max(1) as f64,
        latency_ms_p50: pct(0.5),
        latency_ms_p99: pct(0.99),
    })
}

pub async fn run(config: &LifelongBenchConfig) -> anyhow::Result<LifelongBenchReport> {
    let appearance = crate::sim::config::AppearanceConfig {
        night_changed_fraction: config.night_changed_fraction,
        ..Default::default()
    };
    let patrol = PatrolLoop::new(&PatrolConfig { appearance, ..PatrolConfig::default() })?;
    println!(
        "patrol: {:.1} m per lap, {} laps, {} keyframes in lap 0",
        patrol.lap_length(),
        config.laps,
        patrol.lap(0)?.session.keyframes.len()
    );
    let queries = held_out(&patrol, config.laps, config.query_every)?;
    let plan = if config.single_session {
        vec![
            Run { bounded: true, laps_per_session: 1 },
            Run { bounded: true, laps_per_session: usize::MAX },
            Run { bounded: true, laps_per_session: 10 },
        ]
    } else {
        vec![
            Run { bounded: false, laps_per_session: 1 },
            Run { bounded: true, laps_per_session: 1 },
        ]
    };
    let mut runs = Vec::with_capacity(plan.len());
    for run in plan {
        runs.push(run_policy(run, &patrol, config, &queries).await?);
    }
    let reference = runs.first().map_or(0.0, |r| r.recall);
    for r in &mut runs {
        r.recall_delta_pp = 100.0 * (r.recall - reference);
    }
    draw_plot(&config.plot, &runs).context("drawing the plot")?;
    Ok(LifelongBenchReport {
        lap_length_m: patrol.lap_length(),
        laps: config.laps,
        runs,
        plot: config.plot.clone(),
    })
}

/// Stored keyframes (y) against laps (x), a line per run.
fn draw_plot(path: &Path, runs: &[PolicyReport]) -> anyhow::Result<()> {
    const COLOURS: [[u8; 3]; 3] = [[200, 30, 30], [30, 60, 200], [30, 150, 60]];
    let series = runs
        .iter()
        .zip(COLOURS.iter().cycle())
        .map(|(r, &colour)| Series { label: &r.policy, colour, values: &r.keyframes_after_lap })
        .collect();
    let chart = LineChart { x_label: "laps", y_label: "keyframes", series };
    chart.save(path).with_context(|| format!("writing {}", path.display()))
}

impl std::fmt::Display for LifelongBenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for p in &self.runs {
            writeln!(
                f,
                "{}: keyframes after lap 1/2/last {}/{}/{} (last / lap 2 {:.3}), experiences {} \
                 over {} places (per place {}), database {:.1} MB, recall {:.1} % ({} / {} \
                 correct, {} wrong, {:+.1} pp against the first run), latency p50 {:.1} ms p99 \
                 {:.1} ms, upload {:.0} s",
                p.policy,
                p.keyframes_after_lap.first().unwrap_or(&0),
                p.keyframes_after_lap.get(1).unwrap_or(&0),
                p.keyframes_after_lap.last().unwrap_or(&0),
                p.growth_ratio,
                p.experiences,
                p.places,
                p.experiences_per_place,
                p.database_bytes as f64 / 1e6,
                100.0 * p.recall,
                p.correct,
                p.queries,
                p.wrong,
                p.recall_delta_pp,
                p.latency_ms_p50,
                p.latency_ms_p99,
                p.upload_seconds
            )?;
        }
        write!(
            f,
            "{} laps; targets: bounded last / lap 2 <= 1.25, recall >= -2 pp, 0 wrong; plot {}",
            self.laps,
            self.plot.display()
        )
    }
}
