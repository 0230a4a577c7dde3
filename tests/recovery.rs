//! No keyframe drops out of the index: keyframes uploaded while a vocabulary is trained (and
//! swapped) end up indexed under the vocabulary that ends up active, and a restart after an
//! interruption completes the index before `/readyz` answers and re-queues a map's first
//! training (later jobs fail with a reason).

mod common;

use std::time::Duration;

use common::{TestServer, batch, map_and_session};
use lifemap::client::{Client, WireFormat};
use serde_json::{Value, json};

async fn post(client: &Client, path: &str, body: Value) -> (u16, Value) {
    let res = client.http().post(client.url(path)).json(&body).send().await.expect("request");
    let status = res.status().as_u16();
    (status, res.json().await.unwrap_or(Value::Null))
}

/// Poll a job until it is done or failed; returns its JSON.
async fn job_end(client: &Client, job: &str) -> Value {
    for _ in 0..3000 {
        let j = client.get_json(&format!("/v1/jobs/{job}")).await.expect("job");
        if matches!(j["state"].as_str(), Some("done" | "failed")) {
            return j;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("job {job} did not end within 150 s");
}

async fn train(client: &Client, map: &str) -> String {
    let path = format!("/v1/maps/{map}/vocabulary/train");
    let (status, accepted) = post(client, &path, json!({"k": 8, "levels": 3})).await;
    assert_eq!(status, 202, "{accepted}");
    accepted["job"].as_str().expect("job id").to_owned()
}

/// Every stored keyframe of the map, by id.
async fn keyframe_ids(t: &TestServer, map: &str) -> Vec<i64> {
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", t.db_path().display()))
        .await
        .expect("open db");
    let ids = sqlx::query_scalar("SELECT keyframe_id FROM keyframes WHERE map_id = ? ORDER BY 1")
        .bind(map.parse::<i64>().expect("map id"))
        .fetch_all(&pool)
        .await
        .expect("keyframes");
    pool.close().await;
    ids
}

/// `POST /retrieve` with a keyframe's own features ranks it in the top 10: for every one.
async fn assert_all_retrievable(client: &Client, map: &str, ids: &[i64]) {
    let mut missing = Vec::new();
    for id in ids {
        let kf = client.get_keyframe(map, &id.to_string()).await.expect("keyframe");
        let body = json!({"keypoints": kf.keypoints, "descriptors": kf.descriptors, "top": 10});
        let (status, v) = post(client, &format!("/v1/maps/{map}/retrieve"), body).await;
        assert_eq!(status, 200, "{v}");
        let candidates = v["candidates"].as_array().expect("candidates");
        if !candidates.iter().any(|c| c["keyframe"].as_str() == Some(id.to_string().as_str())) {
            missing.push(*id);
        }
    }
    assert!(
        missing.is_empty(),
        "{} of {} keyframes not retrievable: {missing:?}",
        missing.len(),
        ids.len()
    );
}

/// Upload one-keyframe batches into `session` (seeds `first`, `first + 1`, … at most 100 of
/// them) until `done` says so; returns how many batches went in.
async fn upload_until(
    client: Client,
    map: String,
    session: String,
    first: u64,
    done: tokio::sync::watch::Receiver<bool>,
) -> u64 {
    let mut next = first;
    while !*done.borrow() && next < first + 100 {
        let b = batch(next, 1, 200);
        let r = client.upload(&map, &session, &b, WireFormat::Json).await.expect("upload");
        assert_eq!(r.accepted.len(), 1);
        next += 1;
    }
    next - first
}

/// Four robots (in their own frames, so no novelty gate slows them) upload while a training
/// runs: batches land before, during and after its activation and index swap.
async fn train_while_robots_upload(t: &TestServer, map: &str, sessions: &[String], first: u64) {
    let client = t.client();
    let (tx, rx) = tokio::sync::watch::channel(false);
    let robots: Vec<_> = (0..sessions.len())
        .map(|r| {
            let (c, m, s) = (t.client(), map.to_owned(), sessions[r].clone());
            tokio::spawn(upload_until(c, m, s, first + 200 * r as u64, rx.clone()))
        })
        .collect();
    let job = train(&client, map).await;
    let end = job_end(&client, &job).await;
    assert_eq!(end["state"], "done", "{end}");
    // A little longer, so uploads also race the index sweep after the job.
    tokio::time::sleep(Duration::from_millis(100)).await;
    tx.send(true).expect("stop");
    for r in robots {
        assert!(r.await.expect("robot") > 0, "the robots uploaded during the training");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keyframes_uploaded_during_trainings_are_all_retrievable_after_the_jobs() {
    let t = TestServer::start().await;
    let client = t.client();
    // Three maps' first trainings (the race is per swap, and only the last swap of a map can
    // leave keyframes out for good), then a second training replacing one map's vocabulary.
    for m in 0..3u64 {
        let (map, session) = map_and_session(&client, &format!("racing-{m}")).await;
        for seed in 1..=10 {
            let b = batch(seed, 4, 200);
            client.upload(&map, &session, &b, WireFormat::Json).await.expect("upload");
        }
        let mut sessions = Vec::new();
        for r in 0..4 {
            let s = client.create_session(&map, &format!("amr-{r}"), None).await.expect("session");
            sessions.push(s.id);
        }
        train_while_robots_upload(&t, &map, &sessions, 1000).await;
        if m == 2 {
            train_while_robots_upload(&t, &map, &sessions, 2000).await;
        }
        let ids = keyframe_ids(&t, &map).await;
        let v = client.get_json(&format!("/v1/maps/{map}/vocabulary")).await.expect("vocabulary");
        assert_eq!(v["indexed_keyframes"].as_u64(), Some(ids.len() as u64), "map {m}: {v}");
        assert_all_retrievable(&client, &map, &ids).await;
    }
}

/// Run SQL on the database file while the server is stopped.
async fn with_db(t: &TestServer, statements: &[&str]) {
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", t.db_path().display()))
        .await
        .expect("open db");
    for s in statements {
        sqlx::query(sqlx::AssertSqlSafe(s.to_string())).execute(&pool).await.expect(s);
    }
    pool.close().await;
}

async fn stop(t: &mut TestServer) {
    t.server.take().expect("running").stop().await.expect("server stops");
}

async fn start(t: &mut TestServer) {
    t.server = Some(lifemap::server::RunningServer::start(&t.config).await.expect("server starts"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_requeues_the_first_training_and_completes_the_index_before_ready() {
    let mut t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "interrupted").await;
    for seed in 1..=12 {
        client
            .upload(&map, &session, &batch(seed, 5, 200), WireFormat::Json)
            .await
            .expect("upload");
    }
    // The first training was killed while running (its row left `running`, as kill -9 leaves
    // it): the restart must queue it again with its request, not leave the map without a
    // vocabulary.
    stop(&mut t).await;
    with_db(&t, &[&format!(
        "INSERT INTO jobs (map_id, job_id, kind, state, progress, report, created_at, updated_at) \
         VALUES ({map}, 1, 'vocabulary_train', 'running', 0.4, \
         '{{\"request\": {{\"k\": 8, \"levels\": 3}}}}', 0, 0)"
    )])
    .await;
    start(&mut t).await;
    let client = t.client();
    let end = job_end(&client, &format!("{map}-1")).await;
    assert_eq!(end["state"], "done", "{end}");
    let v = client.get_json(&format!("/v1/maps/{map}/vocabulary")).await.expect("vocabulary");
    assert_eq!((v["k"].as_u64(), v["levels"].as_u64()), (Some(8), Some(3)), "its own request");
    let ids = keyframe_ids(&t, &map).await;
    assert_eq!(ids.len(), 60);
    assert_all_retrievable(&client, &map, &ids).await;

    // A later training interrupted after keyframes were stored but before they were indexed
    // (their BoW rows and postings missing, as a killed re-index leaves them): at start, before
    // the server answers, they are indexed; the training itself fails with a reason.
    stop(&mut t).await;
    let unindexed = "SELECT keyframe_id FROM keyframes WHERE keyframe_id % 3 = 0";
    with_db(
        &t,
        &[
            &format!("DELETE FROM postings WHERE keyframe_id IN ({unindexed})"),
            &format!("DELETE FROM bow_vectors WHERE keyframe_id IN ({unindexed})"),
            &format!(
                "INSERT INTO jobs (map_id, job_id, kind, state, progress, created_at, updated_at) \
             VALUES ({map}, 2, 'vocabulary_train', 'running', 0.95, 0, 0)"
            ),
        ],
    )
    .await;
    start(&mut t).await;
    let client = t.client();
    let v = client.get_json(&format!("/v1/maps/{map}/vocabulary")).await.expect("vocabulary");
    assert_eq!(v["indexed_keyframes"].as_u64(), Some(60), "complete before the first request");
    let job = client.get_json(&format!("/v1/jobs/{map}-2")).await.expect("job");
    assert_eq!((job["state"].as_str(), job["progress"].as_f64()), (Some("failed"), Some(0.0)));
    let reason = job["report"]["error"].as_str().expect("a reason");
    assert!(reason.starts_with("interrupted when its node stopped"), "{reason}");
    assert_eq!(job["report"]["code"], "interrupted");
    assert_all_retrievable(&client, &map, &ids).await;
    let counts = t.row_counts().await;
    let rows = |name: &str| counts.iter().find(|(t, _)| t == name).map(|c| c.1);
    assert_eq!(rows("bow_vectors"), Some(60), "one BoW row per keyframe, none stale");
}
