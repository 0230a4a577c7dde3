//! Keyframe ingest over real HTTP against a real server and SQLite file: round trips in both wire
//! formats, idempotency, restart durability, and every bad-input case leaving the database as it was.

mod common;

use common::{TestServer, batch, map_and_session};
use lifemap::api::ApiConfig;
use lifemap::api::dto::{KeyframeBatch, KeyframeDto};
use lifemap::client::WireFormat;
use lifemap::store::prelude::*;
use serde_json::{Value, json};

fn assert_keyframe_matches(
    sent: &lifemap::api::dto::KeyframeUpload,
    got: &KeyframeDto,
    b: &KeyframeBatch,
) {
    assert_eq!(got.client_id, sent.client_id);
    assert_eq!(got.descriptors, sent.descriptors, "descriptors must round-trip byte-exact");
    assert_eq!(got.keypoints.len(), sent.keypoints.len());
    for (g, s) in got.keypoints.iter().zip(&sent.keypoints) {
        for i in 0..4 {
            assert!((g[i] - s[i]).abs() < 1e-3, "keypoint {g:?} vs {s:?}");
        }
    }
    assert!((got.timestamp - sent.timestamp).abs() < 1e-9);
    for i in 0..3 {
        assert!((got.pose.position[i] - sent.pose.position[i]).abs() < 1e-12);
    }
    for i in 0..4 {
        assert!((got.pose.orientation[i] - sent.pose.orientation[i]).abs() < 1e-12);
    }
    assert_eq!(got.camera, sent.camera);
    // Landmark keypoints point at stored points carrying the client's id and position; depth
    // keypoints at server-made points at pose · back_project(u, v, z).
    let landmarks = sent.landmarks.as_ref().expect("landmarks");
    let depth = sent.depth.as_ref().expect("depth");
    let got_depth = got.depth.as_ref().expect("depth comes back");
    for (i, obs) in got.landmarks.iter().enumerate() {
        match (landmarks[i], depth[i]) {
            (Some(local), _) => {
                let id = obs.expect("a landmark keypoint observes a point");
                let p = got.points.iter().find(|p| p.id == id).expect("observed point is listed");
                assert_eq!(p.local_id, Some(local));
                let want = b.points.iter().find(|q| q.id == local).expect("sent point").position;
                assert_eq!(p.position, want);
            }
            (None, Some(z)) => {
                // Depth points are kept as the depth itself, relative to their keyframe.
                assert_eq!(*obs, None);
                let stored = got_depth[i].expect("depth kept");
                assert!((stored - z).abs() < 1e-6 * z, "{stored} vs {z}");
            }
            (None, None) => panic!("test data gives every keypoint a point"),
        }
    }
}

async fn check(
    client: &lifemap::client::Client,
    map: &str,
    sent: &[(&Vec<String>, &KeyframeBatch)],
) {
    for (ids, b) in sent {
        for (id, kf) in ids.iter().zip(&b.keyframes) {
            let got = client.get_keyframe(map, id).await.unwrap();
            assert_keyframe_matches(kf, &got, b);
            // The first session defines the map frame: map pose = session pose.
            assert_eq!(got.map_pose.map(|p| p.position), Some(got.pose.position));
        }
    }
}

#[tokio::test]
async fn upload_round_trips_in_both_wire_formats_and_survives_restart() {
    let mut t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "warehouse-a").await;
    let mut json_batch = batch(1, 3, 40);
    let res = client.upload(&map, &session, &json_batch, WireFormat::Json).await.unwrap();
    assert_eq!(res.accepted.len(), 3);
    assert!(res.duplicates.is_empty() && res.culled.is_empty());
    let bincode_batch = batch(2, 3, 40);
    let res2 = client.upload(&map, &session, &bincode_batch, WireFormat::Bincode).await.unwrap();
    assert_eq!(res2.accepted.len(), 3);

    check(&client, &map, &[(&res.accepted, &json_batch), (&res2.accepted, &bincode_batch)]).await;
    // Landmark 10⁶ is shared by the first batch's three keyframes.
    let first = client.get_keyframe(&map, &res.accepted[0]).await.unwrap();
    let shared = first.points.iter().find(|p| p.local_id == Some(1_000_000)).unwrap();
    assert_eq!(shared.observers, 3);
    // A later batch may update a landmark's position (here with no keyframes at all).
    let moved = KeyframeBatch {
        keyframes: vec![],
        points: vec![lifemap::api::dto::PointDto { id: 1_000_000, position: [9.0, 8.0, 7.0] }],
    };
    client.upload(&map, &session, &moved, WireFormat::Json).await.unwrap();
    let again = client.get_keyframe(&map, &res.accepted[2]).await.unwrap();
    let p = again.points.iter().find(|p| p.local_id == Some(1_000_000)).unwrap();
    assert_eq!((p.position, p.observers), ([9.0, 8.0, 7.0], 3));
    json_batch
        .points
        .iter_mut()
        .filter(|p| p.id == 1_000_000)
        .for_each(|p| p.position = [9.0, 8.0, 7.0]);

    let before = t.row_counts().await;
    t.restart().await;
    assert_eq!(t.row_counts().await, before);
    check(&t.client(), &map, &[(&res.accepted, &json_batch), (&res2.accepted, &bincode_batch)])
        .await;
    let s = t.client().get_session(&map, &session).await.unwrap();
    assert_eq!((s.keyframes, s.state.as_str(), s.in_map_frame), (6, "open", true));
}

#[tokio::test]
async fn retrying_a_batch_is_idempotent() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "retry").await;
    let b = batch(7, 4, 20);
    let first = client.upload(&map, &session, &b, WireFormat::Json).await.unwrap();
    assert_eq!(first.accepted.len(), 4);
    let counts = t.row_counts().await;
    let again = client.upload(&map, &session, &b, WireFormat::Bincode).await.unwrap();
    assert!(again.accepted.is_empty());
    let ids: Vec<&str> = b.keyframes.iter().map(|k| k.client_id.as_str()).collect();
    assert_eq!(again.duplicates, ids);
    assert_eq!(t.row_counts().await, counts, "a retry stores nothing new");
    // A batch mixing old and new keyframes stores only the new ones.
    let mut mixed = batch(7, 5, 20);
    mixed.points.clear();
    let res = client.upload(&map, &session, &mixed, WireFormat::Json).await.unwrap();
    assert_eq!(res.accepted.len(), 1);
    assert_eq!(res.duplicates.len(), 4);
}

/// (name, path, content type, body, expected status, expected code)
type BadCase = (&'static str, String, &'static str, Vec<u8>, u16, &'static str);

async fn post_raw(t: &TestServer, path: &str, content_type: &str, body: Vec<u8>) -> (u16, Value) {
    let res = t
        .client()
        .http()
        .post(t.client().url(path))
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .unwrap();
    let status = res.status().as_u16();
    let text = res.text().await.unwrap();
    (status, serde_json::from_str(&text).unwrap_or(Value::String(text)))
}

/// Length prefixes that claim gigabytes once aborted the process (allocation failure) or panicked
/// (capacity overflow); every bincode route must answer 400 and keep serving.
#[tokio::test]
async fn hostile_bincode_length_prefixes_get_400_on_every_route() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "hostile").await;
    let routes = [
        "/v1/maps".to_string(),
        format!("/v1/maps/{map}/sessions"),
        format!("/v1/maps/{map}/sessions/{session}/keyframes"),
        format!("/v1/maps/{map}/relocalize"),
        format!("/v1/maps/{map}/retrieve"),
        format!("/v1/maps/{map}/merge"),
    ];
    let bodies: [&[u8]; 3] = [
        &[0xfd, 0, 0, 0, 0, 0x10, 0, 0, 0],
        &[0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff],
        &[0x01, 0xfd, 0, 0, 0, 0, 0x10, 0, 0, 0],
    ];
    let before = t.row_counts().await;
    for route in &routes {
        for body in bodies {
            let (status, got) = post_raw(&t, route, "application/x-bincode", body.to_vec()).await;
            assert_eq!(status, 400, "{route} {body:02x?}: {got}");
            assert_eq!(got["error"]["code"], "malformed_bincode", "{route}: {got}");
        }
    }
    assert_eq!(t.row_counts().await, before);
    let health = client.http().get(client.url("/healthz")).send().await.unwrap();
    assert_eq!(health.status(), 200, "the server must survive every hostile body");
}

#[tokio::test]
async fn bad_input_gets_a_coded_4xx_and_stores_nothing() {
    let t = TestServer::start_with(ApiConfig {
        body_limit: 256 * 1024,
        max_batch: 100,
        ..ApiConfig::default()
    })
    .await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "strict").await;
    client.upload(&map, &session, &batch(3, 2, 30), WireFormat::Json).await.unwrap();
    let path = format!("/v1/maps/{map}/sessions/{session}/keyframes");
    let good = || serde_json::to_value(batch(4, 2, 30)).unwrap();
    let with = |f: &dyn Fn(&mut Value)| {
        let mut v = good();
        f(&mut v);
        serde_json::to_vec(&v).unwrap()
    };
    let big = serde_json::to_vec(&batch(5, 20, 400)).unwrap();
    assert!(big.len() > 256 * 1024);

    let cases: Vec<BadCase> = vec![
        (
            "malformed json",
            path.clone(),
            "application/json",
            b"{\"keyframes\": [".to_vec(),
            400,
            "malformed_json",
        ),
        (
            "wrong schema",
            path.clone(),
            "application/json",
            b"{\"keyframes\": 3}".to_vec(),
            422,
            "invalid_body",
        ),
        (
            "bad base64",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["descriptors"] = json!("@@not base64@@")),
            400,
            "invalid_base64",
        ),
        (
            "descriptor length",
            path.clone(),
            "application/json",
            with(&|v| {
                let kps = v["keyframes"][1]["keypoints"].as_array_mut().unwrap();
                kps.pop();
                v["keyframes"][1]["landmarks"].as_array_mut().unwrap().pop();
                v["keyframes"][1]["depth"].as_array_mut().unwrap().pop();
            }),
            422,
            "descriptor_length_mismatch",
        ),
        (
            "landmarks length",
            path.clone(),
            "application/json",
            with(&|v| {
                v["keyframes"][0]["landmarks"].as_array_mut().unwrap().pop();
            }),
            422,
            "landmarks_length_mismatch",
        ),
        (
            "depth length",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][0]["depth"].as_array_mut().unwrap().push(json!(1.0))),
            422,
            "depth_length_mismatch",
        ),
        (
            "non-unit quaternion",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["pose"]["orientation"] = json!([0.0, 0.0, 0.0, 1.01])),
            422,
            "invalid_quaternion",
        ),
        (
            "zero quaternion",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["pose"]["orientation"] = json!([0.0, 0.0, 0.0, 0.0])),
            422,
            "invalid_quaternion",
        ),
        (
            "infinite number",
            path.clone(),
            "application/json",
            {
                let s = String::from_utf8(with(&|_| {})).unwrap();
                s.replacen("\"timestamp\":", "\"timestamp\":1e999,\"x\":", 1).into_bytes()
            },
            400,
            "malformed_json",
        ),
        (
            "zero focal length",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["camera"]["fx"] = json!(0.0)),
            422,
            "invalid_camera",
        ),
        (
            "negative focal length",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][0]["camera"]["fy"] = json!(-500.0)),
            422,
            "invalid_camera",
        ),
        (
            "keypoint outside image",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["keypoints"][3][0] = json!(640.2)),
            422,
            "keypoint_outside_image",
        ),
        (
            "negative depth",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["depth"][29] = json!(-1.0)),
            422,
            "invalid_depth",
        ),
        (
            "unknown landmark",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["landmarks"][0] = json!(999_999)),
            422,
            "unknown_landmark",
        ),
        (
            "client id twice in a batch",
            path.clone(),
            "application/json",
            with(&|v| v["keyframes"][1]["client_id"] = v["keyframes"][0]["client_id"].clone()),
            422,
            "duplicate_client_id",
        ),
        ("body over the limit", path.clone(), "application/json", big, 413, "payload_too_large"),
        (
            "unsupported content type",
            path.clone(),
            "text/csv",
            with(&|_| {}),
            415,
            "unsupported_media_type",
        ),
        (
            "garbage bincode",
            path.clone(),
            "application/x-bincode",
            vec![0xff; 64],
            400,
            "malformed_bincode",
        ),
        (
            "unknown map",
            "/v1/maps/424242/sessions/1/keyframes".into(),
            "application/json",
            with(&|_| {}),
            404,
            "map_not_found",
        ),
        (
            "unknown session",
            format!("/v1/maps/{map}/sessions/99/keyframes"),
            "application/json",
            with(&|_| {}),
            404,
            "session_not_found",
        ),
        (
            "non-numeric map id",
            "/v1/maps/xyz/sessions".into(),
            "application/json",
            b"{\"robot\": \"r\"}".to_vec(),
            404,
            "map_not_found",
        ),
        (
            "duplicate map name",
            "/v1/maps".into(),
            "application/json",
            b"{\"name\": \"strict\"}".to_vec(),
            409,
            "map_name_taken",
        ),
        (
            "blank map name",
            "/v1/maps".into(),
            "application/json",
            b"{\"name\": \"  \"}".to_vec(),
            422,
            "invalid_name",
        ),
        (
            "map name of 201 characters",
            "/v1/maps".into(),
            "application/json",
            serde_json::to_vec(&json!({"name": "é".repeat(201)})).unwrap(),
            422,
            "invalid_name",
        ),
        (
            "map name with NUL",
            "/v1/maps".into(),
            "application/json",
            serde_json::to_vec(&json!({"name": "aisle\u{0}3"})).unwrap(),
            422,
            "invalid_name_character",
        ),
        (
            "map name with a right-to-left override",
            "/v1/maps".into(),
            "application/json",
            serde_json::to_vec(&json!({"name": "warehouse-\u{202E}a"})).unwrap(),
            422,
            "invalid_name_character",
        ),
        (
            "map name with a zero-width space",
            "/v1/maps".into(),
            "application/json",
            serde_json::to_vec(&json!({"name": "strict\u{200B}"})).unwrap(),
            422,
            "invalid_name_character",
        ),
        (
            "map name with a newline",
            "/v1/maps".into(),
            "application/json",
            serde_json::to_vec(&json!({"name": "line\nbreak"})).unwrap(),
            422,
            "invalid_name_character",
        ),
        (
            "robot with a bidi isolate",
            format!("/v1/maps/{map}/sessions"),
            "application/json",
            serde_json::to_vec(&json!({"robot": "amr-\u{2066}17"})).unwrap(),
            422,
            "invalid_name_character",
        ),
        (
            "empty label",
            format!("/v1/maps/{map}/sessions"),
            "application/json",
            b"{\"robot\": \"r\", \"label\": \"\"}".to_vec(),
            422,
            "invalid_name",
        ),
        (
            "map body as an array of its fields",
            "/v1/maps".into(),
            "application/json",
            b"[\"from-an-array\"]".to_vec(),
            422,
            "invalid_body",
        ),
        (
            "training body as an array",
            format!("/v1/maps/{map}/vocabulary/train"),
            "application/json",
            b"[null, null]".to_vec(),
            422,
            "invalid_body",
        ),
        (
            "fractional levels",
            format!("/v1/maps/{map}/vocabulary/train"),
            "application/json",
            b"{\"levels\": 3.5}".to_vec(),
            422,
            "invalid_body",
        ),
        (
            "map id with a leading zero",
            format!("/v1/maps/0{map}/sessions/{session}/keyframes"),
            "application/json",
            with(&|_| {}),
            404,
            "map_not_found",
        ),
        (
            "session id with a plus sign",
            format!("/v1/maps/{map}/sessions/+{session}/keyframes"),
            "application/json",
            with(&|_| {}),
            404,
            "session_not_found",
        ),
    ];
    let before = t.row_counts().await;
    for (name, path, ct, body, status, code) in cases {
        let (got_status, got) = post_raw(&t, &path, ct, body).await;
        assert_eq!(got_status, status, "{name}: {got}");
        assert_eq!(got["error"]["code"], code, "{name}: {got}");
        assert!(got["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "{name}");
        assert_eq!(t.row_counts().await, before, "{name} changed the database");
    }

    // NaN cannot be written in JSON, but bincode carries it.
    let mut nan = batch(6, 1, 10);
    nan.keyframes[0].pose.position[1] = f64::NAN;
    let body = lifemap::codec::encode_bincode(&nan).unwrap();
    let (status, got) = post_raw(&t, &path, "application/x-bincode", body).await;
    assert_eq!((status, got["error"]["code"].as_str()), (422, Some("non_finite_number")));
    assert_eq!(t.row_counts().await, before);

    // A quaternion within 1e-3 of unit norm is normalised and accepted.
    let mut near = batch(8, 1, 10);
    near.keyframes[0].pose.orientation = [0.0, 0.0, 0.0, 1.0005];
    let res = client.upload(&map, &session, &near, WireFormat::Json).await.unwrap();
    let got = client.get_keyframe(&map, &res.accepted[0]).await.unwrap();
    assert!((got.pose.orientation[3] - 1.0).abs() < 1e-12);
}

#[tokio::test]
async fn maps_and_sessions_follow_the_contract() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, first) = map_and_session(&client, "contract").await;
    let second = client.create_session(&map, "amr-18", None).await.unwrap();
    assert!(client.get_session(&map, &first).await.unwrap().in_map_frame);
    assert!(!second.in_map_frame, "later sessions live in their own frame until merged");
    let listed = client.get_json(&format!("/v1/maps/{map}/sessions")).await.unwrap();
    assert_eq!(listed["sessions"].as_array().unwrap().len(), 2);

    let res = client
        .http()
        .post(client.url(&format!("/v1/maps/{map}/sessions/{}/close", second.id)))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(client.get_session(&map, &second.id).await.unwrap().state, "closed");
    let err =
        client.upload(&map, &second.id, &batch(9, 1, 10), WireFormat::Json).await.unwrap_err();
    assert!(err.to_string().contains("session_not_open"), "{err}");

    let res = client
        .http()
        .get(client.url(&format!("/v1/maps/{map}/sessions/{first}/trajectory")))
        .header("accept", "text/plain")
        .send()
        .await
        .unwrap();
    assert!(res.text().await.unwrap().starts_with("# timestamp tx ty tz qx qy qz qw"));

    let del = client.http().delete(client.url(&format!("/v1/maps/{map}"))).send().await.unwrap();
    assert_eq!(del.status(), 204);
    let gone = client.http().get(client.url(&format!("/v1/maps/{map}"))).send().await.unwrap();
    assert_eq!(gone.status(), 404);
    let counts = t.row_counts().await;
    assert!(counts.iter().all(|(_, n)| *n == 0), "map delete leaves nothing: {counts:?}");
}

#[tokio::test]
async fn graceful_shutdown_finishes_in_flight_uploads() {
    let mut t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "shutdown").await;
    let b = batch(10, 50, 1000);
    let upload = {
        let client = client.clone();
        let (map, session) = (map.clone(), session.clone());
        tokio::spawn(async move { client.upload(&map, &session, &b, WireFormat::Bincode).await })
    };
    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    if let Some(s) = t.server.take() {
        s.stop().await.unwrap();
    }
    // Either the request got in before shutdown and completed, or it was refused outright;
    // it is never cut off halfway (which would leave a partial batch).
    let result = upload.await.unwrap();
    t.restart().await;
    let s = t.client().get_session(&map, &session).await.unwrap();
    match result {
        Ok(r) => assert_eq!((r.accepted.len(), s.keyframes), (50, 50)),
        Err(_) => assert_eq!(s.keyframes, 0),
    }
}

/// Where the spec and the server once disagreed: whole floats are integers, null optional
/// fields are absent, only canonical ids name resources, failed jobs report progress 0.
#[tokio::test]
async fn the_server_accepts_what_the_spec_allows_and_only_canonical_ids() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "hygiene").await;
    client.upload(&map, &session, &batch(11, 2, 30), WireFormat::Json).await.unwrap();

    // JSON Schema's integers include 1e1 and 3.0.
    let (status, got) = post_raw(
        &t,
        &format!("/v1/maps/{map}/vocabulary/train"),
        "application/json",
        b"{\"k\": 1e1, \"levels\": 3.0}".to_vec(),
    )
    .await;
    assert_eq!(status, 202, "{got}");
    let job = got["job"].as_str().unwrap().to_owned();
    let res = client
        .http()
        .put(client.url(&format!("/v1/maps/{map}/settings")))
        .json(&json!({"places": {"cell_size": 2, "heading_bins": 8.0}, "max_experiences_per_place": 1e1}))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let settings: Value = res.json().await.unwrap();
    assert_eq!(
        (settings["places"]["heading_bins"].clone(), settings["max_experiences_per_place"].clone()),
        (json!(8), json!(10))
    );

    // `null` optional fields mean absent (as in bincode, where they are `None`).
    let (status, got) = post_raw(
        &t,
        &format!("/v1/maps/{map}/cull"),
        "application/json",
        b"{\"dry_run\": true, \"keyframes\": null, \"policy\": null}".to_vec(),
    )
    .await;
    assert_eq!(status, 200, "{got}");
    assert_eq!(got["dry_run"], true);

    // Only the id as the server wrote it names a resource.
    for (path, code) in [
        (format!("/v1/maps/0{map}"), "map_not_found"),
        (format!("/v1/maps/+{map}"), "map_not_found"),
        (format!("/v1/maps/{map}/sessions/+{session}"), "session_not_found"),
        (format!("/v1/maps/{map}/sessions/0{session}/trajectory"), "session_not_found"),
        (format!("/v1/jobs/0{job}"), "job_not_found"),
        (format!("/v1/jobs/{}", job.replace('-', "-0")), "job_not_found"),
    ] {
        let res = client.http().get(client.url(&path)).send().await.unwrap();
        assert_eq!(res.status(), 404, "{path}");
        let body: Value = res.json().await.unwrap();
        assert_eq!(body["error"]["code"], code, "{path}");
    }
    assert_eq!(
        client.get_json(&format!("/v1/maps/{map}/sessions/{session}")).await.unwrap()["id"],
        json!(session)
    );

    // Two keyframes of 30 descriptors are too few for k = 10 (100 needed): the job fails, with
    // progress 0.
    assert!(client.wait_for_job(&job).await.is_err(), "the job fails");
    let failed = client.get_json(&format!("/v1/jobs/{job}")).await.unwrap();
    assert_eq!(
        (failed["state"].as_str(), failed["progress"].as_f64()),
        (Some("failed"), Some(0.0)),
        "{failed}"
    );
}

/// A job a killed process left running is failed at the next start with progress 0 (the spec's
/// value for failed jobs), not the fraction it had reached.
#[tokio::test]
async fn interrupted_jobs_are_failed_with_progress_zero() {
    use lifemap::model::JobState;
    use lifemap::store::SqliteStore;
    use std::sync::Arc;
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(SqliteStore::open(&dir.path().join("jobs.db")).await.unwrap());
    let map = store.create_map("jobs").await.unwrap().id;
    let job = store.create_job(map, "merge").await.unwrap();
    store.update_job(map, job, JobState::Running, 0.95, None).await.unwrap();
    let (indexes, _) = lifemap::indexes::Indexes::load(store.as_ref()).await.unwrap();
    let tasks = lifemap::tasks::TaskQueue::new(store.clone(), Arc::new(indexes), Arc::default());
    let recovered = lifemap::tasks::recovery::recover_at_start(&tasks).await.unwrap();
    assert_eq!(recovered.failed, 1);
    let failed = store.get_job(map, job).await.unwrap();
    assert_eq!((failed.state, failed.progress), (JobState::Failed, 0.0));
    assert!(failed.report.is_some_and(|r| r["error"].as_str().is_some_and(|e| !e.is_empty())));
}
