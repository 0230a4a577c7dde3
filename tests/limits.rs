//! Time limits, connection cap, overload and shutdown, against a real server on loopback: slow
//! or idle clients do not stop others being served, an overloaded relocalization queue answers
//! `503 overloaded` with `Retry-After` at once, shutdown completes while half-open connections
//! exist, and keypoint caps are `422 too_many_keypoints`. Timeouts are configured small; every
//! wait on the server is bounded by a generous limit, so a loaded machine is slower, not flaky.

mod common;

use std::time::{Duration, Instant};

use common::TestServer;
use lifemap::api::{ApiConfig, Limits};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// The most any single wait on the server may take before the test fails.
const BOUND: Duration = Duration::from_secs(30);

async fn start(limits: Limits) -> TestServer {
    TestServer::start_with(ApiConfig { limits, ..ApiConfig::default() }).await
}

/// `GET /healthz` on a connection of its own.
async fn healthz(t: &TestServer) -> u16 {
    let http = reqwest::Client::builder().pool_max_idle_per_host(0).build().expect("client");
    let res = tokio::time::timeout(BOUND, http.get(format!("{}/healthz", t.url())).send())
        .await
        .expect("answered within the bound")
        .expect("healthz");
    res.status().as_u16()
}

async fn connect(t: &TestServer) -> TcpStream {
    TcpStream::connect(t.server.as_ref().expect("running").addr).await.expect("connect")
}

/// Read until the server closes the connection; what it sent (panics past the bound).
async fn until_closed(stream: &mut TcpStream) -> Vec<u8> {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match tokio::time::timeout(BOUND, stream.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return out,
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
            Err(_) => panic!("the server kept the connection open past {BOUND:?}"),
        }
    }
}

#[tokio::test]
async fn slow_headers_are_dropped_after_the_header_timeout_and_do_not_block_others() {
    let header_timeout = Duration::from_millis(500);
    let t = start(Limits { header_timeout, ..Limits::default() }).await;
    let started = Instant::now();
    let mut slow = Vec::new();
    for _ in 0..20 {
        let mut s = connect(&t).await;
        s.write_all(b"GET /healthz HTTP/1.1\r\nHost: lifemap\r\n").await.expect("write");
        slow.push(s);
    }
    assert_eq!(healthz(&t).await, 200, "another client is served meanwhile");
    for s in &mut slow {
        until_closed(s).await;
    }
    assert!(started.elapsed() >= header_timeout, "closed no earlier than the header timeout");
    assert_eq!(healthz(&t).await, 200);
}

/// Open-file room of this process for test sockets (client and server end each take one).
fn socket_room() -> usize {
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes the one struct passed.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } == 0;
    if ok { (lim.rlim_cur as usize).saturating_sub(256) / 2 } else { 100 }
}

#[tokio::test]
async fn hundreds_of_idle_connections_do_not_stop_another_client() {
    // Idle connections stay open for the whole test (long header timeout).
    let t = start(Limits { header_timeout: Duration::from_secs(600), ..Limits::default() }).await;
    let n = 500.min(socket_room());
    assert!(n >= 100, "the open-file limit leaves room for only {n} test connections");
    let mut idle = Vec::with_capacity(n);
    for _ in 0..n {
        idle.push(connect(&t).await);
    }
    for _ in 0..5 {
        assert_eq!(healthz(&t).await, 200);
    }
    drop(idle);
}

#[tokio::test]
async fn at_the_connection_cap_a_new_client_is_served_once_idle_ones_time_out() {
    let t = start(Limits {
        max_connections: 4,
        header_timeout: Duration::from_millis(300),
        ..Limits::default()
    })
    .await;
    let mut idle = Vec::new();
    for _ in 0..4 {
        idle.push(connect(&t).await);
    }
    assert_eq!(healthz(&t).await, 200, "served after the idle connections were closed");
    for s in &mut idle {
        until_closed(s).await;
    }
}

#[tokio::test]
async fn a_stalled_body_is_answered_408_body_timeout() {
    let t = start(Limits { body_timeout: Duration::from_millis(300), ..Limits::default() }).await;
    let mut s = connect(&t).await;
    let head = format!(
        "POST /v1/maps HTTP/1.1\r\nHost: lifemap\r\nAuthorization: Bearer {}\r\n\
         Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"name\"",
        t.admin
    );
    s.write_all(head.as_bytes()).await.expect("write");
    let mut buf = vec![0u8; 4096];
    let n = tokio::time::timeout(BOUND, s.read(&mut buf)).await.expect("answered").expect("read");
    let text = String::from_utf8_lossy(&buf[..n]);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("\"body_timeout\""), "{text}");
}

#[tokio::test]
async fn shutdown_completes_while_half_open_connections_exist() {
    let t = start(Limits {
        header_timeout: Duration::from_secs(600),
        body_timeout: Duration::from_secs(600),
        shutdown_grace: Duration::from_millis(500),
        ..Limits::default()
    })
    .await;
    let mut partial_headers = connect(&t).await;
    partial_headers.write_all(b"GET /healthz HTTP/1.1\r\nHost: li").await.expect("write");
    let mut stalled_body = connect(&t).await;
    let head = format!(
        "POST /v1/maps HTTP/1.1\r\nHost: lifemap\r\nAuthorization: Bearer {}\r\n\
         Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"na",
        t.admin
    );
    stalled_body.write_all(head.as_bytes()).await.expect("write");
    let idle = connect(&t).await;
    assert_eq!(healthz(&t).await, 200, "the server is up and has accepted them");

    let mut t = t;
    let server = t.server.take().expect("running");
    tokio::time::timeout(BOUND, server.stop())
        .await
        .expect("shutdown completes within the bound")
        .expect("clean stop");
    until_closed(&mut partial_headers).await;
    until_closed(&mut stalled_body).await;
    drop(idle);
}

/// A map with a vocabulary, so relocalizations reach the queue.
async fn map_with_vocabulary(t: &TestServer) -> String {
    let client = t.client();
    let (map, session) = common::map_and_session(&client, "limits").await;
    let batch = common::batch(1, 20, 200);
    client.upload(&map, &session, &batch, lifemap::client::WireFormat::Json).await.expect("upload");
    client.train_vocabulary(&map, 8, 2).await.expect("vocabulary");
    map
}

fn query(keypoints: usize) -> Value {
    let batch = common::batch(7, 1, keypoints);
    let k = &batch.keyframes[0];
    json!({"camera": k.camera, "keypoints": k.keypoints, "descriptors": k.descriptors})
}

async fn relocalize(t: &TestServer, map: &str, body: &Value) -> reqwest::Response {
    let url = format!("{}/v1/maps/{map}/relocalize", t.url());
    tokio::time::timeout(BOUND, t.http().post(url).json(body).send())
        .await
        .expect("answered within the bound")
        .expect("relocalize")
}

async fn error_code(res: reqwest::Response) -> (u16, Option<String>, String) {
    let status = res.status().as_u16();
    let retry = res
        .headers()
        .get(reqwest::header::RETRY_AFTER)
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    let body: Value = res.json().await.expect("json");
    (status, retry, body["error"]["code"].as_str().unwrap_or_default().to_owned())
}

#[tokio::test]
async fn an_overloaded_relocalization_queue_answers_503_with_retry_after() {
    let t = start(Limits {
        reloc_slots: 1,
        reloc_queue: 1,
        reloc_queue_wait: Duration::from_secs(600),
        reloc_timeout: Duration::from_secs(600),
        ..Limits::default()
    })
    .await;
    let map = map_with_vocabulary(&t).await;
    let reloc = t.server.as_ref().expect("running").reloc.clone();
    // Hold the only slot, so the queue's state is known.
    let held = reloc.admit().await.map_err(|e| e.to_string()).expect("the slot");
    let queued = tokio::spawn({
        let (url, body) = (format!("{}/v1/maps/{map}/relocalize", t.url()), query(200));
        let http = t.http();
        async move { http.post(url).json(&body).send().await }
    });
    let waited = Instant::now();
    while reloc.load() != (1, 1) {
        assert!(waited.elapsed() < BOUND, "the request never queued: {:?}", reloc.load());
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // The queue is full: the next robot is refused at once.
    let (status, retry, code) = error_code(relocalize(&t, &map, &query(200)).await).await;
    assert_eq!((status, code.as_str()), (503, "overloaded"));
    assert_eq!(retry.as_deref(), Some("1"));
    drop(held);
    let res = tokio::time::timeout(BOUND, queued).await.expect("answered").expect("task");
    assert_eq!(res.expect("relocalize").status(), 200, "the queued one is served");
}

#[tokio::test]
async fn no_slot_within_the_queue_wait_is_overloaded_and_past_the_time_limit_is_timeout() {
    let t = start(Limits {
        reloc_slots: 1,
        reloc_queue_wait: Duration::from_millis(200),
        ..Limits::default()
    })
    .await;
    let map = map_with_vocabulary(&t).await;
    let reloc = t.server.as_ref().expect("running").reloc.clone();
    let held = reloc.admit().await.map_err(|e| e.to_string()).expect("the slot");
    let (status, retry, code) = error_code(relocalize(&t, &map, &query(200)).await).await;
    assert_eq!((status, code.as_str(), retry.as_deref()), (503, "overloaded", Some("1")));
    drop(held);

    let t = start(Limits {
        reloc_slots: 1,
        reloc_queue_wait: Duration::from_secs(600),
        reloc_timeout: Duration::from_millis(300),
        ..Limits::default()
    })
    .await;
    let map = map_with_vocabulary(&t).await;
    let reloc = t.server.as_ref().expect("running").reloc.clone();
    let held = reloc.admit().await.map_err(|e| e.to_string()).expect("the slot");
    let (status, retry, code) = error_code(relocalize(&t, &map, &query(200)).await).await;
    assert_eq!((status, code.as_str(), retry.as_deref()), (503, "timeout", Some("1")));
    drop(held);
    assert_eq!(relocalize(&t, &map, &query(200)).await.status(), 200);
}

#[tokio::test]
async fn keypoints_beyond_the_cap_are_422_too_many_keypoints() {
    let t = start(Limits { max_keypoints: 50, ..Limits::default() }).await;
    let client = t.client();
    let (map, session) = common::map_and_session(&client, "caps").await;
    let url = format!("{}/v1/maps/{map}/sessions/{session}/keyframes", t.url());
    let http = t.http();
    let res = http.post(&url).json(&common::batch(1, 2, 51)).send().await.expect("upload");
    assert_eq!(error_code(res).await.2, "too_many_keypoints");
    let res = http.post(&url).json(&common::batch(1, 2, 50)).send().await.expect("upload");
    assert_eq!(res.status(), 200, "at the cap is accepted");

    let res = relocalize(&t, &map, &query(51)).await;
    let (status, _, code) = error_code(res).await;
    assert_eq!((status, code.as_str()), (422, "too_many_keypoints"));
    // Retrieval without keypoints: the descriptors count.
    let mut body = query(51);
    body["keypoints"] = json!([]);
    let res = http
        .post(format!("{}/v1/maps/{map}/retrieve", t.url()))
        .json(&body)
        .send()
        .await
        .expect("retrieve");
    let (status, _, code) = error_code(res).await;
    assert_eq!((status, code.as_str()), (422, "too_many_keypoints"));
}
