//! `lifemap demo`: the whole mission end to end on the embedded default, in well under a minute.
//! Starts a server in-process on a temporary database and plays one warehouse's mission over
//! HTTP with the crate's client, one printed section per step, poses and answers checked against
//! the simulator's ground truth:
//!
//! 1. a day patrol maps the warehouse (it defines the map frame), answering kidnapped robots on
//!    the generic vocabulary the new map starts with, and a vocabulary is trained on it;
//! 2. a second lap of the same route, uploaded in the map frame, is dropped by the novelty gate
//!    as revisits, and a cull pass runs;
//! 3. kidnapped robots relocalize (day and night frames, inside and outside the mapped area);
//! 4. a night robot's session, uploaded in its own (drifting) frame, is merged into the map
//!    frame: closures used and trajectory error before → after;
//! 5. the kidnapped queries again: the night frames now localize against the night session;
//! 6. the map's stats.
//!
//! Access control is on: the demo's admin secret creates an operator and a robot token, which do
//! the work (the robot uploads and relocalizes, the operator trains, merges and culls).
//!
//! **Two simulator runs, one warehouse.** Both use the same seed and world, so they simulate the
//! same building (checked): the patrol run has drift-free odometry (a robot whose own SLAM
//! closes its loops) and every session starts at the dock, so its second lap lands in the first
//! one's places; the fleet run has the simulator's default wheel-odometry drift and staggered
//! starts, and gives the night session to merge and the kidnapped queries. The map frame is the
//! patrol's first session frame, which (drift-free) is the world up to one known transform, so
//! trajectories in the map frame are compared with the truth directly, without any fit.

use std::collections::HashMap;
use std::time::Instant;

use anyhow::{Context, bail, ensure};
use base64::Engine;
use serde_json::Value;

use crate::api::ApiConfig;
use crate::auth::AuthConfig;
use crate::client::dto::{BatchResult, PoseDto, RelocalizeRequest};
use crate::client::{Client, SessionFile, WireFormat};
use crate::fixtures::{WRONG_DEG, WRONG_M};
use crate::geometry::{Pose, se3};
use crate::server::{RunningServer, ServerConfig};
use crate::sim::{self, Appearance, FileOptions, SimConfig};

/// The day patrol's robot (both laps) and the night robot.
const PATROL_ROBOT: &str = "amr-0";
const NIGHT_ROBOT: &str = "amr-1";
/// Keyframes per upload batch.
const BATCH: usize = 40;
/// Kidnapped queries (spread evenly over day and night; a fifth outside the mapped area).
const QUERIES: usize = 40;

/// Convert a simulator session into the upload schema through its JSON form (the same bytes
/// `lifemap sim` writes and `lifemap upload` reads).
pub fn upload_file(s: &sim::SimSession, seed: u64) -> anyhow::Result<SessionFile> {
    let file = sim::SessionFile::from_session(s, seed, FileOptions::default());
    Ok(serde_json::from_value(serde_json::to_value(&file)?)?)
}

/// Make `file` (a simulator session) the `part`-th stretch of one longer session: its client
/// ids and session-local point ids renamed so they follow the earlier parts' instead of
/// repeating them (each simulated lap numbers its keyframes and points from 0).
pub fn continue_session(file: &mut SessionFile, part: usize) {
    const POINTS_PER_PART: u64 = 1 << 32;
    let offset = POINTS_PER_PART * part as u64;
    for k in &mut file.keyframes {
        k.client_id = format!("part{part}-{}", k.client_id);
        for id in k.landmarks.iter_mut().flatten().flatten() {
            *id += offset;
        }
    }
    for p in &mut file.points {
        p.id += offset;
    }
}

/// True `T_map←camera` of every uploaded keyframe, by (stored session id, client id).
type Truth = HashMap<(String, String), Pose>;

pub async fn run(seed: u64) -> anyhow::Result<()> {
    let started = Instant::now();
    let dir = tempfile::tempdir().context("creating the demo's temporary directory")?;
    // Access control as in production: the server accepts a generated admin secret, which
    // creates an operator token (maps, vocabulary, merge, cull) and a robot token (uploads,
    // relocalization).
    let (auth, admin_secret) = AuthConfig::with_generated_admin()?;
    let config = ServerConfig {
        db: dir.path().join("demo.db").into(),
        listen: "127.0.0.1:0".parse()?,
        api: ApiConfig { auth, ..ApiConfig::default() },
        db_max_bytes: None,
    };
    let server = RunningServer::start(&config).await.context("starting the demo's server")?;
    println!("lifemap demo: server on {} with database {}", server.url(), config.db);
    let outcome = mission(&server.url(), admin_secret.expose(), seed).await;
    server.stop().await.context("stopping the demo's server")?;
    outcome?;
    println!("demo finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

async fn mission(url: &str, admin_secret: &str, seed: u64) -> anyhow::Result<()> {
    let admin = Client::with_token(url, Some(admin_secret))?;
    let operator_token = admin
        .create_token("operator", serde_json::json!("*"), "demo-operator", None)
        .await
        .context("creating the operator token")?;
    let operator = Client::with_token(url, Some(&operator_token.token))?;

    let (patrol, fleet) = simulate(seed)?;
    let (day, lap2, night) = (nth(&patrol, 0)?, nth(&patrol, 1)?, nth(&fleet, 1)?);
    let w = &patrol.config.world;
    println!(
        "simulated warehouse (seed {seed}): {} aisles × {} bays, {} landmarks ({:.0} % unique per \
         rack); a day patrol drives the route twice from the dock (drift-free odometry), a \
         night robot once from elsewhere (odometry drift {:+.2}°/m, scale {:+.1} %); {} \
         kidnapped queries",
        w.aisles,
        w.bays,
        patrol.world.landmarks.len(),
        100.0 * w.unique_fraction,
        night.heading_bias.to_degrees(),
        100.0 * night.scale_error,
        fleet.queries.len()
    );

    let map = operator.create_map("demo-warehouse").await.context("creating the map")?.id;
    let robot_token = admin
        .create_token("robot", serde_json::json!([map]), "demo-robot", None)
        .await
        .context("creating the robot token")?;
    let robot = Client::with_token(url, Some(&robot_token.token))?;
    println!(
        "access tokens: operator {} (all maps), robot {} (map {map} only)",
        operator_token.id, robot_token.id
    );
    // The map frame is the day patrol's session frame: drift-free, so the truth in it is the
    // world truth moved by one known transform.
    let map_from_world = day.world_from_session.inverse();
    let mut truth = Truth::new();

    // 1. Mapping.
    section(1, "mapping: the day patrol's first lap defines the map frame");
    let t = Instant::now();
    let (day_id, first) =
        upload(&robot, &map, day, PATROL_ROBOT, None, seed, &mut truth, &map_from_world).await?;
    println!(
        "  session {day_id} (robot {PATROL_ROBOT}): {} keyframes sent, {} stored, {} culled on \
         upload, {} experiences created, in {:.2} s",
        first.sent,
        first.accepted,
        first.culled,
        first.novel,
        t.elapsed().as_secs_f64()
    );
    let generic = relocalize(&robot, &map, &fleet.queries, &truth, &map_from_world).await?;
    let (d, o) = (&generic.day_in_map, &generic.outside);
    println!(
        "  already answering on the generic vocabulary a new map starts with: day, in the map \
         {} / {} localized, {} wrong; outside the mapped area {} / {} localized",
        d.localized, d.asked, d.wrong, o.localized, o.asked
    );
    let t = Instant::now();
    let vocabulary =
        operator.train_vocabulary(&map, 10, 4).await.context("training the vocabulary")?;
    println!(
        "  vocabulary trained on the map (it replaces the generic one): {} words (k 10, 4 \
         levels), {} keyframes re-indexed, in {:.2} s",
        vocabulary["words"],
        vocabulary["keyframes_indexed"],
        t.elapsed().as_secs_f64()
    );

    // 2. The second lap.
    section(2, "lifelong: a second lap of the same route, uploaded in the map frame");
    let settings = operator.get_json(&format!("/v1/maps/{map}/settings")).await?;
    println!(
        "  map settings: novelty gate {}, an experience verifies a keyframe at ≥ {:.0} % \
         inliers and keeps {} keyframes; cull on upload {} (redundant: ≥ {:.0} % of its points \
         seen by ≥ {} others)",
        on_off(&settings["novelty_gate"]),
        100.0 * num(&settings, "/novelty_min_inlier_fraction")?,
        settings["novelty"]["keyframes_per_experience"],
        on_off(&settings["cull_on_upload"]),
        100.0 * num(&settings, "/cull/redundancy_threshold")?,
        settings["cull"]["min_other_observers"]
    );
    let keyframes_before = num(&robot.stats(&map).await?, "/keyframes")?;
    let lap_frame = map_from_world * lap2.world_from_session;
    let (lap_id, s) = upload(
        &robot,
        &map,
        lap2,
        PATROL_ROBOT,
        Some(&lap_frame),
        seed,
        &mut truth,
        &map_from_world,
    )
    .await?;
    println!(
        "  session {lap_id} (robot {PATROL_ROBOT}): {} keyframes sent: {} dropped as revisits, {} \
         as saturated places, {} stored (into known experiences still short of their \
         keyframes), {} new experiences, {} culled on upload",
        s.sent, s.revisits, s.saturated, s.accepted, s.novel, s.culled
    );
    ensure!(s.revisits > 0, "the novelty gate dropped none of the second lap's keyframes");
    let cull = operator.cull(&map, false).await.context("the cull pass")?;
    let culled = cull["culled"].as_array().map_or(0, Vec::len);
    let most_redundant = (cull["keyframes"].as_array().into_iter().flatten())
        .filter_map(|k| k["redundancy"].as_f64())
        .fold(0.0, f64::max);
    let keyframes_after = num(&robot.stats(&map).await?, "/keyframes")?;
    println!(
        "  cull pass (POST /cull): {} keyframes checked, {culled} culled, {} map points deleted \
         (the most redundant keyframe has {:.0} % of its points seen by enough others)",
        cull["checked"],
        cull["points_deleted"],
        100.0 * most_redundant
    );
    println!(
        "  the map holds {keyframes_after} keyframes after two laps ({} sent; {keyframes_before} \
         after the first)",
        first.sent + s.sent
    );

    // 3. Kidnapped robots.
    section(3, "relocalization: kidnapped robots, day and night, inside and outside the map");
    let before = relocalize(&robot, &map, &fleet.queries, &truth, &map_from_world).await?;
    before.print(None);

    // 4. The merge.
    section(4, "merge: the night robot's session, uploaded in its own frame");
    let (night_id, s) =
        upload(&robot, &map, night, NIGHT_ROBOT, None, seed, &mut truth, &map_from_world).await?;
    let info = robot.get_session(&map, &night_id).await?;
    println!(
        "  session {night_id} (robot {NIGHT_ROBOT}): {} keyframes stored, in map frame: {} \
         (the novelty gate skips it: it has no places yet)",
        s.accepted, info.in_map_frame
    );
    let ground_truth: Vec<Value> = truth
        .iter()
        .map(|((session, client_id), pose)| {
            let (position, orientation) = se3::to_position_quaternion(pose);
            serde_json::json!({"session": session, "client_id": client_id,
                               "pose": {"position": position, "orientation": orientation}})
        })
        .collect();
    let t = Instant::now();
    let job = operator
        .merge(&map, std::slice::from_ref(&night_id), false, Some(Value::Array(ground_truth)))
        .await
        .context("queueing the merge")?;
    let job = job["job"].as_str().context("the merge answer names no job")?;
    let report = operator.wait_for_job(job).await.context("the merge job")?;
    let merge_s = t.elapsed().as_secs_f64();
    print_merge(&report, &night_id, merge_s)?;
    let info = robot.get_session(&map, &night_id).await?;
    ensure!(info.in_map_frame, "session {night_id} is not in the map frame after the merge");
    println!("  session {night_id} now: {}, in map frame: {}", info.state, info.in_map_frame);
    night_in_map_frame(&robot, &map, &night_id, night, &report, &map_from_world).await?;

    // 5. Relocalization after the merge.
    section(5, "relocalization after the merge: the same kidnapped robots");
    let after = relocalize(&robot, &map, &fleet.queries, &truth, &map_from_world).await?;
    after.print(Some((&before, &night_id)));

    // 6. Stats.
    section(6, "the map at the end (GET /stats)");
    print_stats(&robot.stats(&map).await?)?;

    let audit = admin.get_json("/v1/audit?limit=5").await?;
    println!("audit log (newest first):");
    for e in audit["entries"].as_array().into_iter().flatten() {
        println!(
            "  {} {} {} by {} ({}) → {}",
            e["method"].as_str().unwrap_or("?"),
            e["route"].as_str().unwrap_or("?"),
            e["map"].as_str().unwrap_or("-"),
            e["token_name"].as_str().unwrap_or("?"),
            e["role"].as_str().unwrap_or("?"),
            e["status"]
        );
    }
    Ok(())
}

/// The patrol run (drift-free, every session from the dock: the map and its second lap) and
/// the fleet run (default drift, staggered starts: the night session and the queries) of one
/// warehouse.
fn simulate(seed: u64) -> anyhow::Result<(sim::SimOutput, sim::SimOutput)> {
    let mut patrol = SimConfig::small();
    patrol.seed = seed;
    patrol.sessions = vec![Appearance::Day, Appearance::Day];
    patrol.drift = sim::config::DriftConfig::none();
    patrol.route.stagger_starts = false;
    patrol.queries.count = 0;
    let mut fleet = SimConfig::small();
    fleet.seed = seed;
    fleet.sessions = vec![Appearance::Day, Appearance::Night];
    fleet.queries.count = QUERIES;
    let patrol = sim::simulate(&patrol).context("simulating the patrol")?;
    let fleet = sim::simulate(&fleet).context("simulating the fleet")?;
    ensure!(patrol.world == fleet.world, "the two simulator runs built different warehouses");
    Ok((patrol, fleet))
}

fn nth(run: &sim::SimOutput, i: usize) -> anyhow::Result<&sim::SimSession> {
    run.sessions.get(i).with_context(|| format!("the simulator made no session {i}"))
}

fn section(n: usize, title: &str) {
    println!("\n[{n}/6] {title}");
}

fn on_off(v: &Value) -> &'static str {
    if v.as_bool() == Some(true) { "on" } else { "off" }
}

/// The number at JSON pointer `path` of `v`.
fn num(v: &Value, path: &str) -> anyhow::Result<f64> {
    v.pointer(path).and_then(Value::as_f64).with_context(|| format!("no number at {path} in {v}"))
}

/// What the server did with one session's batches.
#[derive(Debug, Default)]
struct Uploaded {
    sent: usize,
    accepted: usize,
    culled: usize,
    revisits: usize,
    saturated: usize,
    novel: u64,
}

impl Uploaded {
    fn add(&mut self, sent: usize, r: &BatchResult) {
        self.sent += sent;
        self.accepted += r.accepted.len();
        self.culled += r.culled.len();
        self.revisits += r.revisits.len();
        self.saturated += r.saturated.len();
        self.novel += r.novel_experiences;
    }
}

/// Create a session for `s` and upload it in batches: in its own frame (`map_from_session`
/// `None`), or, as a robot that relocalized at start would, with poses and points already in
/// the map frame. Records the keyframes' true map-frame poses in `truth`.
#[allow(clippy::too_many_arguments)]
async fn upload(
    robot: &Client,
    map: &str,
    s: &sim::SimSession,
    robot_name: &str,
    map_from_session: Option<&Pose>,
    seed: u64,
    truth: &mut Truth,
    map_from_world: &Pose,
) -> anyhow::Result<(String, Uploaded)> {
    let mut file = upload_file(s, seed)?;
    if let Some(frame) = map_from_session {
        for k in &mut file.keyframes {
            let pose = frame * se3::from_position_quaternion(k.pose.position, k.pose.orientation);
            let (position, orientation) = se3::to_position_quaternion(&pose);
            k.pose = PoseDto { position, orientation };
        }
        for p in &mut file.points {
            let q = frame * nalgebra::Point3::from(p.position);
            p.position = [q.x, q.y, q.z];
        }
    }
    let label = format!("{} {}", s.appearance, s.name);
    let session = robot
        .create_session_in(map, robot_name, Some(&label), map_from_session.is_some())
        .await
        .with_context(|| format!("creating the session of {}", s.name))?
        .id;
    let mut done = Uploaded::default();
    for batch in file.batches(BATCH) {
        let r = robot
            .upload(map, &session, &batch, WireFormat::Bincode)
            .await
            .with_context(|| format!("uploading {} into session {session}", s.name))?;
        done.add(batch.keyframes.len(), &r);
    }
    for k in &s.keyframes {
        truth.insert((session.clone(), k.client_id.clone()), map_from_world * k.ground_truth);
    }
    Ok((session, done))
}

/// Relocalization answers of one group of queries.
#[derive(Debug, Default, Clone)]
struct Group {
    asked: usize,
    localized: usize,
    wrong: usize,
    /// Answers other than `localized`, by status.
    missed: std::collections::BTreeMap<String, usize>,
    /// Localized answers by the session of their answering keyframe.
    by_session: HashMap<String, usize>,
    /// Translation (m) and rotation (°) errors of the correct answers.
    errors: Vec<(f64, f64)>,
}

#[derive(Debug, Default)]
struct Reloc {
    day_in_map: Group,
    night_in_map: Group,
    outside: Group,
    micros: Vec<f64>,
}

impl Reloc {
    fn print(&self, before: Option<(&Reloc, &str)>) {
        let was = |g: fn(&Reloc) -> &Group| {
            before.map_or(String::new(), |(b, _)| format!(" (before the merge {})", g(b).localized))
        };
        let line = |name: &str, g: &Group, was: String| {
            let missed: Vec<String> = g.missed.iter().map(|(s, n)| format!(", {n} {s}")).collect();
            println!(
                "  {name}: {} / {} localized{was}{}, {} wrong",
                g.localized,
                g.asked,
                missed.concat(),
                g.wrong
            )
        };
        line("day, in the map", &self.day_in_map, was(|r| &r.day_in_map));
        line("night, in the map", &self.night_in_map, was(|r| &r.night_in_map));
        if let Some((_, night)) = before {
            let n = self.night_in_map.by_session.get(night).copied().unwrap_or(0);
            println!("    of which {n} answered by a keyframe of the night session {night}");
        }
        let o = &self.outside;
        println!(
            "  outside the mapped area: {} / {} localized (none should: all answered \"not \
             here\"), {} wrong",
            o.localized, o.asked, o.wrong
        );
        let errors: Vec<(f64, f64)> =
            self.day_in_map.errors.iter().chain(&self.night_in_map.errors).copied().collect();
        if let (Some(t), Some(r), Some(worst), Some(us)) = (
            median(errors.iter().map(|e| e.0)),
            median(errors.iter().map(|e| e.1)),
            errors.iter().map(|e| e.0).max_by(f64::total_cmp),
            median(self.micros.iter().copied()),
        ) {
            println!(
                "  pose error vs truth (relative to the answering keyframe): median {:.1} cm / \
                 {r:.2}°, worst {:.1} cm; median {:.1} ms per query",
                100.0 * t,
                100.0 * worst,
                us / 1000.0
            );
        }
    }

    fn wrong(&self) -> usize {
        self.day_in_map.wrong + self.night_in_map.wrong + self.outside.wrong
    }
}

fn median(values: impl Iterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Relocalize every kidnapped query over HTTP and judge each answer against the truth: a
/// localized answer is wrong outside the mapped area, or when its pose relative to the
/// answering keyframe is off the true relative pose by more than [`WRONG_M`] / [`WRONG_DEG`]
/// (relative: the check does not depend on where the map frame is). Fails on a wrong answer.
async fn relocalize(
    robot: &Client,
    map: &str,
    queries: &[sim::SimQuery],
    truth: &Truth,
    map_from_world: &Pose,
) -> anyhow::Result<Reloc> {
    let mut out = Reloc::default();
    for q in queries {
        let request = RelocalizeRequest {
            camera: serde_json::from_value(serde_json::to_value(q.camera)?)?,
            keypoints: (q.keypoints.iter())
                .map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64])
                .collect(),
            descriptors: base64::engine::general_purpose::STANDARD
                .encode(crate::features::Descriptor::slice_to_bytes(&q.descriptors)),
            prior: None,
            session: None,
            timestamp: None,
            frame_id: Some(q.id.clone()),
        };
        let r = robot
            .relocalize(map, &request)
            .await
            .with_context(|| format!("relocalizing query {}", q.id))?;
        out.micros.push(num(&r, "/timings_us/total")?);
        let group = match (q.in_map, q.appearance) {
            (false, _) => &mut out.outside,
            (true, Appearance::Night) => &mut out.night_in_map,
            (true, _) => &mut out.day_in_map,
        };
        group.asked += 1;
        let status = r["status"].as_str().unwrap_or("?");
        if status != "localized" {
            *group.missed.entry(status.to_owned()).or_default() += 1;
            continue;
        }
        group.localized += 1;
        if !q.in_map {
            group.wrong += 1;
            println!("  WRONG: query {} outside the mapped area localized: {r}", q.id);
            continue;
        }
        let kf = r["keyframe"].as_str().with_context(|| format!("no keyframe in {r}"))?;
        let kf = robot.get_keyframe(map, kf).await?;
        let pose: PoseDto = serde_json::from_value(r["pose"].clone())
            .with_context(|| format!("the pose of the answer to {}", q.id))?;
        let (Some(kf_pose), Some(kf_truth)) =
            (kf.map_pose, truth.get(&(kf.session.clone(), kf.client_id.clone())))
        else {
            bail!(
                "query {} was answered by keyframe {} which has no map pose or truth",
                q.id,
                kf.id
            );
        };
        let t_map_kf = se3::from_position_quaternion(kf_pose.position, kf_pose.orientation);
        let t_map_cam = se3::from_position_quaternion(pose.position, pose.orientation);
        let estimate = t_map_kf.inverse() * t_map_cam;
        let want = kf_truth.inverse() * (map_from_world * q.ground_truth);
        let (dr, dt) = se3::pose_error(&estimate, &want);
        *group.by_session.entry(kf.session).or_default() += 1;
        if dt > WRONG_M || dr.to_degrees() > WRONG_DEG {
            group.wrong += 1;
            println!(
                "  WRONG: query {} localized {:.2} m / {:.1}° from the truth",
                q.id,
                dt,
                dr.to_degrees()
            );
        } else {
            group.errors.push((dt, dr.to_degrees()));
        }
    }
    ensure!(out.wrong() == 0, "{} wrong relocalization answers", out.wrong());
    Ok(out)
}

/// The merge report's closures, the merged session's verdict and the ATE it computed from the
/// ground truth the demo supplied.
fn print_merge(report: &Value, night: &str, seconds: f64) -> anyhow::Result<()> {
    let m = &report["merge"];
    let c = &m["closures"];
    let verdict = (m["sessions"].as_array().into_iter().flatten())
        .find(|s| s["session"].as_i64().map(|i| i.to_string()).as_deref() == Some(night))
        .with_context(|| format!("the merge report has no verdict on session {night}: {m}"))?;
    if verdict["status"]["state"] != "merged" {
        bail!("session {night} was not merged: {}", verdict["status"]);
    }
    println!(
        "  merge job in {seconds:.1} s: {} closure queries, {} verified, {} used ({} between \
         sessions, {} within one), {} rejected as inconsistent; alignment consensus of {}",
        c["tried"],
        c["verified"],
        c["used"],
        c["used_inter_session"],
        c["used_intra_session"],
        c["rejected_by_consistency"],
        verdict["consensus_support"]
    );
    let graph = &m["graph"];
    println!(
        "  pose graph: {} keyframes, {} odometry + {} loop factors, cost {:.1} → {:.1} in {} \
         iterations; {} keyframes and {} map points moved",
        graph["keyframes"],
        graph["odometry_factors"],
        graph["loop_factors"],
        num(graph, "/cost_before")?,
        num(graph, "/cost_after")?,
        graph["iterations"],
        report["keyframes_moved"],
        report["points_moved"]
    );
    println!(
        "  ATE (merge report; RMSE of keyframe positions over the {} keyframes in the graph, \
         after one rigid fit to the truth): {:.3} m with the night session placed by its \
         consensus alignment alone → {:.3} m after the pose-graph solve",
        m["ate"]["keyframes"],
        num(m, "/ate/unmerged_m")?,
        num(m, "/ate/merged_m")?
    );
    Ok(())
}

/// The night session's keyframes in the map frame against their true map-frame poses, with no
/// fit (the map frame is the drift-free patrol's): placed by the merge's consensus alignment
/// alone (the report's `alignment` applied to the uploaded poses) and as stored after the merge
/// (`GET /trajectory`).
async fn night_in_map_frame(
    robot: &Client,
    map: &str,
    night_id: &str,
    night: &sim::SimSession,
    report: &Value,
    map_from_world: &Pose,
) -> anyhow::Result<()> {
    let verdict = (report["merge"]["sessions"].as_array().into_iter().flatten())
        .find(|s| s["session"].as_i64().map(|i| i.to_string()).as_deref() == Some(night_id))
        .context("no verdict on the night session")?;
    let a = &verdict["alignment"];
    let f = |p: &str| num(a, p);
    let alignment = se3::from_position_quaternion(
        [f("/position/0")?, f("/position/1")?, f("/position/2")?],
        [f("/quaternion/0")?, f("/quaternion/1")?, f("/quaternion/2")?, f("/quaternion/3")?],
    );
    let trajectory =
        robot.get_json(&format!("/v1/maps/{map}/sessions/{night_id}/trajectory")).await?;
    let (mut before, mut after) = (Vec::new(), Vec::new());
    for p in trajectory["poses"].as_array().into_iter().flatten() {
        let stamp = num(p, "/timestamp")?;
        let Some(k) = night.keyframes.iter().find(|k| (k.timestamp - stamp).abs() < 1e-6) else {
            bail!("trajectory pose at {stamp} matches no keyframe of the night session");
        };
        let pose: PoseDto = serde_json::from_value(p["pose"].clone())?;
        let truth = (map_from_world * k.ground_truth).translation.vector;
        let stored = se3::from_position_quaternion(pose.position, pose.orientation);
        after.push((stored.translation.vector - truth).norm());
        before.push(((alignment * k.pose).translation.vector - truth).norm());
    }
    ensure!(!after.is_empty(), "the night session has no stored keyframes");
    let rmse = |e: &[f64]| (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    let worst = |e: &[f64]| e.iter().copied().fold(0.0, f64::max);
    println!(
        "  night session in the map frame vs truth, no fit ({} stored keyframes): RMSE {:.3} m \
         (worst {:.2} m) by consensus alignment alone → {:.3} m (worst {:.2} m) merged",
        after.len(),
        rmse(&before),
        worst(&before),
        rmse(&after),
        worst(&after)
    );
    Ok(())
}

fn print_stats(s: &Value) -> anyhow::Result<()> {
    let epp = &s["experiences_per_place"];
    println!(
        "  {} sessions, {} keyframes, {} map points, {} observations",
        s["sessions"], s["keyframes"], s["map_points"], s["observations"]
    );
    println!(
        "  {} places, {} experiences (mean {:.1}, max {} per place), {} place visits; {:.0} m \
         driven, {:.2} keyframes per metre",
        s["places"],
        s["experiences"],
        num(epp, "/mean")?,
        epp["max"],
        s["place_visits"],
        num(s, "/distance_m")?,
        num(s, "/keyframes_per_metre")?
    );
    println!(
        "  {:.2} MB of keyframe arrays, {:.2} MB database file, {:.2} MB index in memory, {} \
         posting entries",
        num(s, "/bytes/keyframes")? / 1e6,
        num(s, "/bytes/database_file")? / 1e6,
        num(s, "/bytes/index_memory")? / 1e6,
        s["posting_entries"]
    );
    let r = &s["relocalization"];
    println!(
        "  relocalization: {} attempts, {} localized ({:.0} %), by status {}",
        r["attempts"],
        r["localized"],
        100.0 * num(r, "/success_rate")?,
        r["by_status"]
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    /// The whole mission runs; it fails on a wrong relocalization answer, a second lap the
    /// novelty gate lets through whole, or a night session the merge leaves out.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_demo_runs_the_whole_mission() {
        super::run(7).await.expect("the demo runs");
    }
}
