//! Several lifemap nodes serving one map from one PostgreSQL store: writes through both keep the
//! store's invariants (distinct ids, every batch once, exact observer counts), and what is
//! written through one node is served by the other. Runs when `LIFEMAP_TEST_POSTGRES` names a
//! PostgreSQL server (`.ci/test` starts one); on SQLite there is one node per file, so these
//! tests have nothing to check and return at once.

mod common;

use std::collections::HashSet;
use std::time::{Duration, Instant};

use common::TestServer;
use lifemap::api::dto::RelocalizeRequest;
use lifemap::client::{Client, WireFormat};
use lifemap::model::MapId;
use lifemap::server::RunningServer;
use lifemap::sim::{self, Appearance, SimConfig};

/// Node A (the test server) and node B, a second server on A's database.
async fn two_nodes() -> Option<(TestServer, RunningServer)> {
    if !common::on_postgres() {
        eprintln!("skipped: LIFEMAP_TEST_POSTGRES is not set (one node per SQLite file)");
        return None;
    }
    let a = TestServer::start().await;
    let b = RunningServer::start(&a.config).await.expect("node B starts on A's database");
    Some((a, b))
}

fn client(a: &TestServer, node: &RunningServer) -> Client {
    Client::with_token(&node.url(), Some(&a.admin)).expect("client")
}

fn world(sessions: usize) -> (SimConfig, sim::SimOutput) {
    let mut config = SimConfig::small();
    config.sessions = vec![Appearance::Day; sessions];
    let world = sim::simulate(&config).expect("simulate");
    (config, world)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn keyframes_written_through_one_node_are_relocalized_through_the_other() {
    let Some((a, b)) = two_nodes().await else { return };
    let (via_a, via_b) = (a.client(), client(&a, &b));
    let (config, world) = world(1);
    let file = lifemap::demo::upload_file(&world.sessions[0], config.seed).unwrap();
    let map = via_a.create_map("shared").await.unwrap();
    // B learns of the map from the change log, not from a request of its own.
    let session = via_a.create_session(&map.id, "robot", None).await.unwrap().id;
    let batches = file.batches(30);
    let (last, first) = batches.split_last().unwrap();
    for batch in first {
        via_a.upload(&map.id, &session, batch, WireFormat::Bincode).await.unwrap();
    }
    via_a.train_vocabulary(&map.id, 10, 4).await.unwrap();
    let kf = &file.keyframes[file.keyframes.len() / 2];
    let (answer, after) = localized_through(&via_b, &map.id, kf, |_| true).await;
    eprintln!("node B localized against A's upload {after:?} after training finished");
    assert_eq!(answer["status"], "localized");

    // A batch uploaded once the map has its vocabulary reaches B by its change-log entry: B
    // answers with one of the batch's own keyframes.
    let stored = via_a.upload(&map.id, &session, last, WireFormat::Bincode).await.unwrap();
    let kf = last.keyframes.last().unwrap();
    let (answer, after) =
        localized_through(&via_b, &map.id, kf, |k| stored.accepted.iter().any(|a| a == k)).await;
    eprintln!("node B localized against A's new batch {after:?} after it was acknowledged");
    assert_eq!(answer["status"], "localized");
    let (sa, sb) = (via_a.stats(&map.id).await.unwrap(), via_b.stats(&map.id).await.unwrap());
    assert_eq!(sa["keyframes"], sb["keyframes"], "A: {sa}\nB: {sb}");
    b.stop().await.unwrap();
}

/// Relocalize `kf`'s own features through `node` until it answers localized at a keyframe
/// `wanted` accepts (20 s at most); the answer and how long it took.
async fn localized_through(
    node: &Client,
    map: &str,
    kf: &lifemap::client::dto::KeyframeUpload,
    wanted: impl Fn(&str) -> bool,
) -> (serde_json::Value, Duration) {
    let query = RelocalizeRequest {
        camera: kf.camera,
        keypoints: kf.keypoints.clone(),
        descriptors: kf.descriptors.clone(),
        prior: None,
        session: None,
        timestamp: None,
        frame_id: None,
    };
    let started = Instant::now();
    loop {
        let answer = node.relocalize(map, &query).await;
        if let Ok(a) = &answer
            && a["status"] == "localized"
            && a["keyframe"].as_str().is_some_and(&wanted)
        {
            return (answer.unwrap(), started.elapsed());
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "node B never localized a keyframe uploaded through A: {answer:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn uploads_through_both_nodes_keep_ids_distinct_and_observer_counts_exact() {
    let Some((a, b)) = two_nodes().await else { return };
    let (via_a, via_b) = (a.client(), client(&a, &b));
    let (config, world) = world(2);
    let files: Vec<_> = (world.sessions.iter())
        .map(|s| lifemap::demo::upload_file(s, config.seed).unwrap())
        .collect();
    let map = via_a.create_map("both").await.unwrap();
    let sa = via_a.create_session(&map.id, "robot-a", None).await.unwrap();
    let sb = via_b.create_session(&map.id, "robot-b", None).await.unwrap();
    let send = |client: Client, session: String, file: lifemap::client::SessionFile| {
        let map = map.id.clone();
        async move {
            let mut accepted = 0;
            for batch in file.batches(10) {
                accepted += client
                    .upload(&map, &session, &batch, WireFormat::Bincode)
                    .await?
                    .accepted
                    .len();
            }
            Ok::<_, lifemap::client::ClientError>(accepted)
        }
    };
    let (na, nb) = tokio::join!(
        send(via_a.clone(), sa.id.clone(), files[0].clone()),
        send(via_b.clone(), sb.id.clone(), files[1].clone())
    );
    let (na, nb) = (na.unwrap(), nb.unwrap());
    assert_eq!(na, files[0].keyframes.len());
    assert_eq!(nb, files[1].keyframes.len());
    // A retry of A's first batch through B is a duplicate there too.
    let first = files[0].batches(10).into_iter().next().unwrap();
    let retry = via_b.upload(&map.id, &sa.id, &first, WireFormat::Bincode).await.unwrap();
    assert!(retry.accepted.is_empty(), "{retry:?}");
    assert_eq!(retry.duplicates.len(), first.keyframes.len());

    let backend = a.store().await;
    let store = backend.map_store();
    let map_id = MapId(map.id.parse().unwrap());
    let mut ids = HashSet::new();
    for session in [&sa.id, &sb.id] {
        let session = lifemap::model::SessionId(session.parse().unwrap());
        for pose in store.trajectory(map_id, session).await.unwrap() {
            assert!(ids.insert(pose.keyframe), "keyframe id {} stored twice", pose.keyframe);
        }
    }
    assert_eq!(ids.len(), na + nb, "every acknowledged keyframe is stored once");
    assert_eq!(store.observer_audit(map_id).await.unwrap(), vec![]);
    backend.close().await.unwrap();
    b.stop().await.unwrap();
}

/// A `lifemap serve` process on `db` (a PostgreSQL URL), killed with SIGKILL when dropped.
struct Process {
    child: std::process::Child,
    url: String,
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Process {
    async fn serve(db: &str, admin: &str, log: &std::path::Path) -> Process {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .expect("port")
            .local_addr()
            .expect("addr")
            .port();
        let log = std::fs::File::create(log).expect("log");
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_lifemap"))
            .args(["serve", "--db", db, "--listen", &format!("127.0.0.1:{port}")])
            .env("LIFEMAP_ADMIN_TOKEN", admin)
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .spawn()
            .expect("serve");
        let process = Process { child, url: format!("http://127.0.0.1:{port}") };
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(60) {
            if let Ok(r) = reqwest::get(format!("{}/readyz", process.url)).await
                && r.status().is_success()
            {
                return process;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("lifemap serve did not become ready");
    }

    fn client(&self, admin: &str) -> Client {
        Client::with_token(&self.url, Some(admin)).expect("client")
    }
}

/// Two `lifemap serve` processes on a fresh database, and an admin client of each.
struct TwoProcesses {
    db: String,
    /// Holds the nodes' logs until the test ends.
    _logs: tempfile::TempDir,
    a: Process,
    b: Process,
    via_a: Client,
    via_b: Client,
}

/// [`TwoProcesses`] on a fresh database named after `prefix`, or `None` (skipped) without a
/// test server.
async fn two_processes(prefix: &str) -> Option<TwoProcesses> {
    let Some(server) = lifemap::store::postgres::testing::server() else {
        eprintln!("skipped: LIFEMAP_TEST_POSTGRES is not set");
        return None;
    };
    let db =
        lifemap::store::postgres::testing::fresh_database(&server, prefix).await.expect("database");
    let logs = tempfile::tempdir().expect("tempdir");
    let admin = lifemap::auth::secret::Secret::generate().expect("secret");
    let admin = admin.expose().to_owned();
    let a = Process::serve(&db, &admin, &logs.path().join("a.log")).await;
    let b = Process::serve(&db, &admin, &logs.path().join("b.log")).await;
    let (via_a, via_b) = (a.client(&admin), b.client(&admin));
    Some(TwoProcesses { db, _logs: logs, a, b, via_a, via_b })
}

/// Node A is killed with SIGKILL while a robot uploads through it and another through node B:
/// B carries on, every batch A acknowledged is stored, and the robot finishes its session by
/// retrying through B (each keyframe stored once, observer counts exact).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn killing_a_node_mid_upload_loses_no_acknowledged_batch() {
    let Some(TwoProcesses { db, _logs, a, b: _b, via_a, via_b }) =
        two_processes("lifemap_kill").await
    else {
        return;
    };
    let (config, world) = world(2);
    let files: Vec<_> = (world.sessions.iter())
        .map(|s| lifemap::demo::upload_file(s, config.seed).unwrap())
        .collect();
    let map = via_a.create_map("killed").await.unwrap();
    let sa = via_a.create_session(&map.id, "robot-a", None).await.unwrap();
    let sb = via_b.create_session(&map.id, "robot-b", None).await.unwrap();

    let batches_a = files[0].batches(5);
    let upload_b = {
        let (client, map, session, file) =
            (via_b.clone(), map.id.clone(), sb.id.clone(), files[1].clone());
        tokio::spawn(async move {
            let mut stored = 0;
            for batch in file.batches(5) {
                stored += client
                    .upload(&map, &session, &batch, WireFormat::Bincode)
                    .await?
                    .accepted
                    .len();
            }
            Ok::<_, lifemap::client::ClientError>(stored)
        })
    };
    // Through A until it is killed; a batch counts as acknowledged once its answer arrived.
    let mut acknowledged: Vec<String> = Vec::new();
    let mut a = Some(a);
    let mut next = 0;
    while next < batches_a.len() {
        if next == batches_a.len() / 2 {
            // Killed with its next batch in flight.
            let in_flight = via_a.upload(&map.id, &sa.id, &batches_a[next], WireFormat::Bincode);
            let kill = async {
                tokio::time::sleep(Duration::from_millis(2)).await;
                drop(a.take());
            };
            let (answer, ()) = tokio::join!(in_flight, kill);
            if answer.is_ok() {
                acknowledged.extend(batches_a[next].keyframes.iter().map(|k| k.client_id.clone()));
            }
            break;
        }
        via_a.upload(&map.id, &sa.id, &batches_a[next], WireFormat::Bincode).await.unwrap();
        acknowledged.extend(batches_a[next].keyframes.iter().map(|k| k.client_id.clone()));
        next += 1;
    }
    assert!(a.is_none() && !acknowledged.is_empty());
    let stored_b = upload_b.await.unwrap().expect("node B carries on while A is killed");
    assert_eq!(stored_b, files[1].keyframes.len());

    let backend = lifemap::store::Backend::open(&lifemap::store::Database::Postgres(db), None)
        .await
        .expect("store");
    let store = backend.map_store();
    let map_id = MapId(map.id.parse().unwrap());
    let session_a = lifemap::model::SessionId(sa.id.parse().unwrap());
    let ids: Vec<&str> = acknowledged.iter().map(String::as_str).collect();
    let known = store.known_client_ids(map_id, session_a, &ids).await.unwrap();
    assert_eq!(known.len(), acknowledged.len(), "an acknowledged keyframe is missing");
    // The robot resends everything from the batch that was in flight on, through B.
    for batch in &batches_a[next..] {
        via_b.upload(&map.id, &sa.id, batch, WireFormat::Bincode).await.unwrap();
    }
    let mut ids = HashSet::new();
    for session in [&sa.id, &sb.id] {
        let session = lifemap::model::SessionId(session.parse().unwrap());
        for pose in store.trajectory(map_id, session).await.unwrap() {
            assert!(ids.insert(pose.keyframe), "keyframe id {} stored twice", pose.keyframe);
        }
    }
    assert_eq!(ids.len(), files[0].keyframes.len() + files[1].keyframes.len());
    assert_eq!(store.observer_audit(map_id).await.unwrap(), vec![]);
    backend.close().await.unwrap();
}

/// Node A is killed with SIGKILL while it runs a merge, before the merge's write-back: node B
/// answers throughout, takes the job over once A's lease runs out (`postgres::jobs::LEASE`),
/// runs it again from its kept request and applies it once (one `merged` change, written by
/// B), and the map keeps every keyframe, point and observation it had.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn killing_a_node_mid_merge_hands_the_job_to_the_other_node_which_applies_it_once() {
    let Some(TwoProcesses { db, _logs, a, b: _b, via_a, via_b }) =
        two_processes("lifemap_kill_merge").await
    else {
        return;
    };
    let (_, map, ids) = common::two_drifting_sessions(&via_a, "killed-merge").await;
    let before = via_a.stats(&map).await.unwrap();

    let job = via_a.merge(&map, &ids[1..], false, None).await.unwrap();
    let job = job["job"].as_str().expect("a job id").to_owned();
    // Killed once A has loaded the sessions and searches for closures (progress 0.05; the
    // search and the write-back take over a second more).
    let started = Instant::now();
    loop {
        let j = via_a.job(&job).await.unwrap();
        match j["state"].as_str() {
            Some("running") if j["progress"].as_f64().is_some_and(|p| p > 0.0) => break,
            Some("queued" | "running") => {}
            _ => panic!("the merge ended before node A could be killed: {j}"),
        }
        assert!(started.elapsed() < Duration::from_secs(60), "the merge never got going: {j}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    drop(a); // SIGKILL
    let killed = Instant::now();
    eprintln!("node A killed mid-merge, {:?} after it was queued", started.elapsed());

    // Through B until the job is done: every answer a success, job and map alike.
    let mut states: Vec<String> = Vec::new();
    let end = loop {
        let j = via_b.job(&job).await.expect("node B answers while A is gone");
        let stats = via_b.stats(&map).await.expect("node B answers while A is gone");
        assert_eq!(stats["keyframes"], before["keyframes"], "{stats}");
        let state = j["state"].as_str().unwrap_or_default().to_owned();
        if states.last() != Some(&state) {
            eprintln!("{:>6.1} s after the kill: {state}", killed.elapsed().as_secs_f64());
            states.push(state.clone());
        }
        match state.as_str() {
            "done" => break j,
            "queued" | "running" => {}
            _ => panic!("the merge did not end done: {j}"),
        }
        assert!(
            killed.elapsed() < Duration::from_secs(90),
            "node B never completed the merge A was running: {j}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    eprintln!("done {:?} after the kill; states through B: {states:?}", killed.elapsed());
    let report = &end["report"];
    assert_eq!(report["merged_sessions"], serde_json::json!([ids[1]]), "{report}");
    assert_eq!(report["dry_run"], false, "{report}");
    assert_eq!(report["requeued"], serde_json::Value::Null, "the end replaces the kept request");
    let session = via_b.get_json(&format!("/v1/maps/{map}/sessions/{}", ids[1])).await.unwrap();
    assert_eq!(
        (&session["in_map_frame"], &session["state"]),
        (&serde_json::json!(true), &serde_json::json!("merged")),
        "{session}"
    );
    // One merge job, no other queued behind it, and B ended it once.
    let next = via_b.job(&format!("{map}-{}", job_number(&job) + 1)).await;
    assert_eq!(next.err().and_then(|e| e.status()), Some(404));
    let metrics = via_b.http().get(via_b.url("/metrics")).send().await.unwrap();
    let metrics = metrics.text().await.unwrap();
    let ended: Vec<&str> =
        metrics.lines().filter(|l| l.starts_with("lifemap_jobs_ended_total{")).collect();
    assert_eq!(ended, [r#"lifemap_jobs_ended_total{kind="merge",state="done"} 1"#]);

    // Applied once, by B: one `merged` entry in the change log, by another node than the one
    // that wrote the uploads (A).
    let pool = sqlx::PgPool::connect(&db).await.expect("database");
    let changes: Vec<(String, String)> =
        sqlx::query_as("SELECT node, kind FROM map_changes WHERE map_id = $1 ORDER BY seq")
            .bind(map.parse::<i64>().expect("map id"))
            .fetch_all(&pool)
            .await
            .expect("change log");
    pool.close().await;
    let node_a = (changes.iter().find(|(_, kind)| kind == "keyframes"))
        .map(|(node, _)| node.clone())
        .expect("uploads in the change log");
    let merged: Vec<&String> =
        changes.iter().filter(|(_, kind)| kind == "merged").map(|(node, _)| node).collect();
    assert_eq!(merged.len(), 1, "the merge was applied {} times: {changes:?}", merged.len());
    assert_ne!(merged[0], &node_a, "the merge was written by the killed node");

    // Nothing added or lost: the same keyframes, points and observations, counted exactly.
    let after = via_b.stats(&map).await.unwrap();
    for key in ["sessions", "keyframes", "map_points", "observations", "posting_entries"] {
        assert_eq!(after[key], before[key], "{key}: before {before}\nafter {after}");
    }
    let backend = lifemap::store::Backend::open(&lifemap::store::Database::Postgres(db), None)
        .await
        .expect("store");
    let store = backend.map_store();
    let map_id = MapId(map.parse().unwrap());
    let mut keyframes = HashSet::new();
    for session in &ids {
        let session = lifemap::model::SessionId(session.parse().unwrap());
        for pose in store.trajectory(map_id, session).await.unwrap() {
            assert!(keyframes.insert(pose.keyframe), "keyframe id {} stored twice", pose.keyframe);
        }
    }
    assert_eq!(serde_json::json!(keyframes.len()), before["keyframes"]);
    assert_eq!(store.observer_audit(map_id).await.unwrap(), vec![]);
    backend.close().await.unwrap();
}

/// The job number of an external job id (`"<map>-<job>"`).
fn job_number(job: &str) -> u64 {
    job.split_once('-').and_then(|(_, j)| j.parse().ok()).expect("a job id")
}

/// A TCP proxy in front of PostgreSQL that the test can cut: while cut, its live connections
/// are closed and new ones are dropped at accept, as a node sees a database restart or a
/// failover.
/// A TCP proxy in front of PostgreSQL that can drop every connection and refuse new ones.
struct Outage {
    port: u16,
    cut: tokio::sync::watch::Sender<bool>,
}

impl Outage {
    async fn to(upstream: String) -> Outage {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let port = listener.local_addr().expect("addr").port();
        let (cut, _) = tokio::sync::watch::channel(false);
        let watch = cut.clone();
        tokio::spawn(async move {
            while let Ok((mut inbound, _)) = listener.accept().await {
                let mut down = watch.subscribe();
                if *down.borrow() {
                    continue;
                }
                let upstream = upstream.clone();
                tokio::spawn(async move {
                    let Ok(mut outbound) = tokio::net::TcpStream::connect(&upstream).await else {
                        return;
                    };
                    tokio::select! {
                        _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound) => {}
                        _ = down.wait_for(|d| *d) => {}
                    }
                });
            }
        });
        Outage { port, cut }
    }

    fn set_down(&self, down: bool) {
        self.cut.send_replace(down);
    }
}

/// How the database goes away and comes back.
enum Cut {
    Proxy(Outage),
    /// The PostgreSQL server itself stopped and started again by this command (`stop` /
    /// `start`; `.ci/postgres` writes it).
    Restart(String),
}

impl Cut {
    async fn set_down(&self, down: bool) {
        match self {
            Cut::Proxy(outage) => outage.set_down(down),
            Cut::Restart(ctl) => {
                if down {
                    // After a long test run the shutdown checkpoint alone can outlast
                    // pg_ctl's wait: take it before the clock starts.
                    checkpoint().await;
                }
                let action = if down { "stop" } else { "start" };
                let command = ctl.clone();
                let status = tokio::task::spawn_blocking(move || {
                    std::process::Command::new(command).arg(action).status()
                })
                .await
                .expect("join")
                .expect("run the PostgreSQL control command");
                assert!(status.success(), "{ctl} {action}: {status}");
            }
        }
    }
}

/// `CHECKPOINT` on the test server.
async fn checkpoint() {
    use sqlx::Connection;
    let server = lifemap::store::postgres::testing::server().expect("test server");
    let mut admin =
        sqlx::PgConnection::connect(&format!("{server}/postgres")).await.expect("connect");
    sqlx::query("CHECKPOINT").execute(&mut admin).await.expect("checkpoint");
    admin.close().await.expect("close");
}

/// The database goes away for 3 s under a robot's uploads and comes back: while it is away
/// the node answers 503 (`storage_unavailable`, with `Retry-After`) and nothing else, every
/// batch it acknowledged is stored once, and it serves again without a restart.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_database_outage_under_load_answers_503_and_loses_nothing() {
    let Some(server) = lifemap::store::postgres::testing::server() else {
        eprintln!("skipped: LIFEMAP_TEST_POSTGRES is not set");
        return;
    };
    let db = lifemap::store::postgres::testing::fresh_database(&server, "lifemap_outage")
        .await
        .expect("database");
    let mut via_proxy = url::Url::parse(&db).expect("database URL");
    let upstream = format!(
        "{}:{}",
        via_proxy.host_str().expect("host"),
        via_proxy.port_or_known_default().expect("port")
    );
    let outage = Outage::to(upstream).await;
    via_proxy.set_host(Some("127.0.0.1")).expect("host");
    via_proxy.set_port(Some(outage.port)).expect("port");
    uploads_through_an_outage(Cut::Proxy(outage), via_proxy.as_str(), db).await;
}

/// The same with the PostgreSQL server itself stopped (`pg_ctl stop -m fast`: every
/// connection is closed) and started again. It stops the whole test server, so `.ci/test` runs
/// it alone, with `LIFEMAP_TEST_POSTGRES_CTL` naming the control command.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_postgresql_restart_under_load_answers_503_and_loses_nothing() {
    let (Some(server), Ok(ctl)) =
        (lifemap::store::postgres::testing::server(), std::env::var("LIFEMAP_TEST_POSTGRES_CTL"))
    else {
        eprintln!("skipped: LIFEMAP_TEST_POSTGRES or LIFEMAP_TEST_POSTGRES_CTL is not set");
        return;
    };
    let db = lifemap::store::postgres::testing::fresh_database(&server, "lifemap_restart")
        .await
        .expect("database");
    uploads_through_an_outage(Cut::Restart(ctl), &db.clone(), db).await;
}

/// A robot uploads a session through a node on `node_db`; a third of the way in the database
/// is cut for 3 s. `db` reaches the database directly, for the checks.
async fn uploads_through_an_outage(cut: Cut, node_db: &str, db: String) {
    let dir = tempfile::tempdir().expect("tempdir");
    let admin = lifemap::auth::secret::Secret::generate().expect("secret");
    let admin = admin.expose().to_owned();
    let node = Process::serve(node_db, &admin, &dir.path().join("node.log")).await;
    // No retries of its own: the test sees every answer.
    let robot = Client::builder(&node.url)
        .token(Some(&admin))
        .retry(lifemap::client::RetryPolicy::none())
        .build()
        .expect("client");
    let (config, world) = world(1);
    let file = lifemap::demo::upload_file(&world.sessions[0], config.seed).unwrap();
    let map = robot.create_map("outage").await.unwrap();
    let session = robot.create_session(&map.id, "robot", None).await.unwrap();

    let batches = file.batches(5);
    let (mut unavailable, mut other, mut slowest) = (0, Vec::new(), Duration::ZERO);
    let mut cut_at = None;
    let started = Instant::now();
    for (i, batch) in batches.iter().enumerate() {
        if i == batches.len() / 3 {
            cut.set_down(true).await;
            cut_at = Some(Instant::now());
        }
        loop {
            if cut_at.is_some_and(|t| t.elapsed() > Duration::from_secs(3)) {
                cut.set_down(false).await;
                cut_at = None;
            }
            let sent = Instant::now();
            match robot.upload(&map.id, &session.id, batch, WireFormat::Bincode).await {
                Ok(_) => break,
                Err(lifemap::client::ClientError::Api {
                    status: 503, code, retry_after, ..
                }) => {
                    slowest = slowest.max(sent.elapsed());
                    if code == "storage_unavailable" {
                        assert!(
                            retry_after.is_some(),
                            "503 storage_unavailable without Retry-After"
                        );
                        unavailable += 1;
                    } else {
                        other.push(format!("503 {code}"));
                    }
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => {
                    other.push(e.to_string());
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
            }
            assert!(started.elapsed() < Duration::from_secs(120), "uploads never recovered");
        }
    }
    eprintln!(
        "{unavailable} answers 503 storage_unavailable during the outage (the slowest after \
         {slowest:?}); others: {other:?}"
    );
    assert!(unavailable > 0, "the outage was never seen");
    assert!(other.is_empty(), "answers other than 503 storage_unavailable: {other:?}");

    let backend = lifemap::store::Backend::open(&lifemap::store::Database::Postgres(db), None)
        .await
        .expect("store");
    let store = backend.map_store();
    let map_id = MapId(map.id.parse().unwrap());
    let session_id = lifemap::model::SessionId(session.id.parse().unwrap());
    let trajectory = store.trajectory(map_id, session_id).await.unwrap();
    let ids: HashSet<_> = trajectory.iter().map(|p| p.keyframe).collect();
    assert_eq!((trajectory.len(), ids.len()), (file.keyframes.len(), file.keyframes.len()));
    assert_eq!(store.observer_audit(map_id).await.unwrap(), vec![]);
    let ready = reqwest::get(format!("{}/readyz", node.url)).await.expect("readyz");
    assert!(ready.status().is_success(), "the node is not ready after the outage");
    backend.close().await.unwrap();
}
