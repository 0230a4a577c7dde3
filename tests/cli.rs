//! The operator CLI: the real `lifemap` binary against a real server (in this process, over
//! HTTP): maps and sessions, merge --wait on simulator data, cull --dry-run, relocalize an
//! image against a TUM map (ORB here and --server-side), tokens over the API, --json output,
//! and a wrong token exiting non-zero with the server's error code.

mod common;

use std::process::{Command, Output};

use common::{TestServer, tum};
use lifemap::client::WireFormat;
use lifemap::sim::{self, Appearance, SimConfig};
use serde_json::{Value, json};

const BIN: &str = env!("CARGO_BIN_EXE_lifemap");

/// `lifemap <args> --server <url> --token <token>` on a blocking thread (the server shares
/// this test's runtime).
async fn run(url: &str, token: &str, args: &[&str]) -> Output {
    let mut cmd = Command::new(BIN);
    cmd.args(args)
        .args(["--server", url, "--token", token])
        .env_remove("LIFEMAP_TOKEN")
        .env_remove("LIFEMAP_URL")
        .env_remove("LIFEMAP_DB");
    tokio::task::spawn_blocking(move || cmd.output().expect("run lifemap")).await.expect("join")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs, asserts success, returns stdout.
async fn ok(url: &str, token: &str, args: &[&str]) -> String {
    let o = run(url, token, args).await;
    assert!(o.status.success(), "lifemap {args:?} failed: {}{}", stderr(&o), stdout(&o));
    stdout(&o)
}

/// Runs with `--json`, asserts success, parses stdout.
async fn ok_json(url: &str, token: &str, args: &[&str]) -> Value {
    let mut args = args.to_vec();
    args.push("--json");
    let out = ok(url, token, &args).await;
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("lifemap {args:?}: not JSON ({e}): {out}"))
}

#[tokio::test]
async fn maps_sessions_tokens_and_a_wrong_token() {
    let t = TestServer::start().await;
    let (url, admin) = (t.url(), t.admin.clone());
    let created = ok(&url, &admin, &["maps", "create", "warehouse-a"]).await;
    assert!(created.contains("warehouse-a") && created.contains("created"), "{created}");
    let listed = ok(&url, &admin, &["maps", "list"]).await;
    assert!(listed.lines().next().is_some_and(|h| h.starts_with("id")), "{listed}");
    assert!(listed.contains("warehouse-a"), "{listed}");
    let maps = ok_json(&url, &admin, &["maps", "list"]).await;
    let map = maps["maps"][0]["id"].as_str().expect("id").to_owned();

    // Sessions: one uploaded by the library client, listed and closed by the CLI (by map name).
    let client = t.client();
    let batch = common::batch(1, 3, 40);
    let session = client.create_session(&map, "amr-7", Some("night")).await.expect("session");
    client.upload(&map, &session.id, &batch, WireFormat::Json).await.expect("upload");
    let sessions = ok(&url, &admin, &["sessions", "list", "--map", "warehouse-a"]).await;
    assert!(sessions.contains("amr-7") && sessions.contains("open"), "{sessions}");
    let closed = ok_json(&url, &admin, &["sessions", "close", "--map", &map, &session.id]).await;
    assert_eq!(closed["state"], "closed", "{closed}");
    let sessions = ok_json(&url, &admin, &["sessions", "list", "--map", &map]).await;
    assert_eq!(sessions["sessions"][0]["state"], "closed", "{sessions}");
    assert_eq!(sessions["sessions"][0]["keyframes"], 3, "{sessions}");

    // A wrong token: non-zero exit, the server's code on stderr, nothing on stdout.
    let wrong = run(&url, "lm_not-a-real-token", &["maps", "list"]).await;
    assert!(!wrong.status.success());
    assert!(stderr(&wrong).starts_with("error: unauthorized: "), "{}", stderr(&wrong));
    assert!(stdout(&wrong).is_empty(), "{}", stdout(&wrong));
    let unknown = run(&url, &admin, &["sessions", "list", "--map", "999"]).await;
    assert!(!unknown.status.success());
    assert!(stderr(&unknown).contains("error: map_not_found: "), "{}", stderr(&unknown));

    // Tokens over the API: create a viewer, it can list but not delete; list; revoke.
    let made = ok(&url, &admin, &["token", "create", "--role", "viewer", "--name", "dash"]).await;
    let viewer = made.trim().to_owned();
    assert!(viewer.starts_with("lm_"), "{made}");
    assert!(ok(&url, &viewer, &["maps", "list"]).await.contains("warehouse-a"));
    let refused = run(&url, &viewer, &["maps", "delete", &map]).await;
    assert!(!refused.status.success());
    assert!(stderr(&refused).starts_with("error: forbidden: "), "{}", stderr(&refused));
    let tokens = ok(&url, &admin, &["token", "list"]).await;
    assert!(tokens.contains("dash") && tokens.contains("viewer") && !tokens.contains(&viewer));
    let listed = ok_json(&url, &admin, &["token", "list"]).await;
    let id = listed["tokens"][0]["id"].as_str().expect("token id").to_owned();
    ok(&url, &admin, &["token", "revoke", &id]).await;
    let revoked = run(&url, &viewer, &["maps", "list"]).await;
    assert!(stderr(&revoked).starts_with("error: unauthorized: "), "{}", stderr(&revoked));

    let deleted = ok(&url, &admin, &["maps", "delete", "warehouse-a"]).await;
    assert!(deleted.contains(&format!("map {map} deleted")), "{deleted}");
    let maps = ok_json(&url, &admin, &["maps", "list"]).await;
    assert_eq!(maps["maps"], json!([]), "{maps}");
}

/// Two drifting simulated sessions (small preset): `merge --dry-run --wait` reports and writes
/// nothing; `merge --wait --ground-truth` merges and prints the report with ATE.
#[tokio::test]
async fn merge_waits_and_prints_the_report_and_dry_runs_change_nothing() {
    let t = TestServer::start().await;
    let (url, admin) = (t.url(), t.admin.clone());
    let client = t.client();
    let mut config = SimConfig::small();
    config.route.laps = 2;
    config.sessions = vec![Appearance::Day, Appearance::Day];
    config.queries.count = 0;
    let world = sim::simulate(&config).expect("simulate");
    let map = client.create_map("merge").await.expect("map").id;
    let mut ids = Vec::new();
    for (i, s) in world.sessions.iter().enumerate() {
        let file = lifemap::demo::upload_file(s, config.seed).expect("file");
        let (sid, _) =
            client.upload_session(&map, &file, 40, WireFormat::Bincode).await.expect("upload");
        ids.push(sid);
        if i == 0 {
            client.train_vocabulary(&map, 10, 4).await.expect("vocabulary");
        }
    }

    // cull --dry-run: a report, and not one row or observer count changes.
    let before = t.row_counts().await;
    let cull = ok_json(&url, &admin, &["cull", "--map", "merge", "--dry-run"]).await;
    assert_eq!(cull["dry_run"], true, "{cull}");
    assert!(cull["checked"].as_u64().is_some_and(|n| n > 0), "{cull}");
    let text = ok(&url, &admin, &["cull", "--map", "merge", "--dry-run"]).await;
    assert!(
        text.starts_with("checked ") && text.contains("dry run: nothing was removed"),
        "{text}"
    );
    assert_eq!(t.row_counts().await, before, "cull --dry-run changed the store");

    let dry =
        ok(&url, &admin, &["merge", "--map", &map, "--sessions", &ids[1], "--dry-run", "--wait"])
            .await;
    eprintln!("{dry}");
    assert!(dry.contains("dry run: nothing was written"), "{dry}");
    assert!(dry.contains(&format!("would merge sessions: {}", ids[1])), "{dry}");
    // The dry run's only row is its own job's.
    let without_jobs = |counts: Vec<(String, i64)>| -> Vec<(String, i64)> {
        counts.into_iter().filter(|(table, _)| table != "jobs").collect()
    };
    assert_eq!(
        without_jobs(t.row_counts().await),
        without_jobs(before.clone()),
        "merge --dry-run changed the store"
    );
    let s = client.get_session(&map, &ids[1]).await.expect("session");
    assert!(!s.in_map_frame, "a dry run anchored the session");

    let truth = common::merge_ground_truth(&world, &ids);
    let truth_file = t.dir.path().join("truth.json");
    std::fs::write(&truth_file, serde_json::to_string(&truth).expect("json")).expect("write");
    let truth_arg = truth_file.to_str().expect("path");
    let report = ok(
        &url,
        &admin,
        &["merge", "--map", "merge", "--sessions", &ids[1], "--wait", "--ground-truth", truth_arg],
    )
    .await;
    eprintln!("{report}");
    for want in [
        format!("merged sessions: {}", ids[1]),
        "closures: ".into(),
        "rejected ".into(),
        "session  keyframes  verified  used  consensus  seam gap".into(),
        "merged".into(),
        "graph: ".into(),
        "ATE: ".into(),
    ] {
        assert!(report.contains(&want), "{want:?} missing from\n{report}");
    }
    let s = client.get_session(&map, &ids[1]).await.expect("session");
    assert!(s.in_map_frame && s.state == "merged", "{s:?}");

    // Without --wait: the job id; --json: the raw answer.
    let queued =
        ok_json(&url, &admin, &["merge", "--map", &map, "--sessions", &ids[1], "--dry-run"]).await;
    let job = queued["job"].as_str().expect("job").to_owned();
    let done = client.wait_for_job(&job).await.expect("job");
    assert_eq!(done["dry_run"], true, "{done}");
    // Stats are readable.
    let stats = ok(&url, &admin, &["stats", "--map", "merge"]).await;
    assert!(stats.contains(&format!("map {map}: 2 sessions")), "{stats}");
    let stats = ok_json(&url, &admin, &["stats", "--map", &map]).await;
    assert_eq!(stats["sessions"], 2, "{stats}");
}

#[tokio::test]
async fn relocalize_an_image_against_a_tum_map_here_and_on_the_server() {
    let t = TestServer::start_with(tum::api()).await;
    let (url, admin) = (t.url(), t.admin.clone());
    let map = tum::one_keyframe_map(&t.client(), "tum").await;
    let (png, truth) = tum::query();
    let png = png.to_str().expect("path");

    let text =
        ok(&url, &admin, &["relocalize", "--map", "tum", "--camera", tum::CAMERA_ARG, png]).await;
    eprintln!("{text}");
    assert!(text.starts_with("status: localized"), "{text}");
    for want in ["position (m):", "quaternion xyzw:", "inliers: ", "false-accept probability: "] {
        assert!(text.contains(want), "{want:?} missing from\n{text}");
    }
    for server_side in [false, true] {
        let mut args = vec!["relocalize", "--map", &map, "--camera", tum::CAMERA_ARG, png];
        if server_side {
            args.extend(["--server-side", "--timestamp", "1305031102.275326"]);
        }
        let r = ok_json(&url, &admin, &args).await;
        assert_eq!(r["status"], "localized", "{r}");
        let (m, deg) = tum::pose_error(&r, &truth);
        eprintln!(
            "server side {server_side}: {} inliers, {:.2} cm, {deg:.3}°",
            r["inliers"],
            m * 100.0
        );
        assert!(m < 0.05 && deg < 2.0, "{m} m {deg}°");
        assert!(r["features"].as_u64().is_some_and(|n| n > 500), "{r}");
        if server_side {
            assert_eq!(r["timestamp"], 1305031102.275326, "{r}");
        }
    }
    let bad = run(&url, &admin, &["relocalize", "--map", &map, "--camera", "1,2,3", png]).await;
    assert!(!bad.status.success());
    assert!(stderr(&bad).contains("--camera"), "{}", stderr(&bad));
}
