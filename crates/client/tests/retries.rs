//! The client against tiny local stub servers: which requests are retried, how long it waits,
//! and how failures are reported.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Router;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use lifemap_client::dto::{BatchResult, KeyframeBatch};
use lifemap_client::{Client, ClientError, RetryPolicy, WireFormat};

/// When each request reached the stub.
#[derive(Clone, Default)]
struct Hits(Arc<Mutex<Vec<Instant>>>);

impl Hits {
    fn record(&self) -> usize {
        let mut hits = self.0.lock().unwrap();
        hits.push(Instant::now());
        hits.len()
    }
    fn times(&self) -> Vec<Instant> {
        self.0.lock().unwrap().clone()
    }
}

async fn serve(router: Router) -> String {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(listener, router).await.unwrap() });
    format!("http://{addr}")
}

fn unavailable(retry_after: &str) -> Response {
    let body = r#"{"error":{"code":"overloaded","message":"try later"}}"#;
    (StatusCode::SERVICE_UNAVAILABLE, [("retry-after", retry_after)], body).into_response()
}

fn fast_retries() -> RetryPolicy {
    RetryPolicy {
        max_retries: 3,
        initial_backoff: Duration::from_millis(10),
        max_backoff: Duration::from_millis(50),
        max_retry_after: Duration::from_secs(5),
    }
}

#[tokio::test]
async fn a_get_is_retried_after_503_and_waits_the_retry_after() {
    let hits = Hits::default();
    let h = hits.clone();
    let router = Router::new().route(
        "/v1/maps",
        get(move || {
            let h = h.clone();
            async move {
                if h.record() <= 2 {
                    unavailable("1")
                } else {
                    ([("content-type", "application/json")], r#"{"maps":[]}"#).into_response()
                }
            }
        }),
    );
    let client = Client::builder(&serve(router).await).retry(fast_retries()).build().unwrap();
    let maps = client.list_maps().await.expect("answered after two 503s");
    assert_eq!(maps, serde_json::json!({"maps": []}));
    let times = hits.times();
    assert_eq!(times.len(), 3);
    for pair in times.windows(2) {
        // Retry-After: 1 wins over the 10–50 ms backoff.
        assert!(pair[1] - pair[0] >= Duration::from_millis(950), "{:?}", pair[1] - pair[0]);
    }
}

#[tokio::test]
async fn retries_stop_after_the_policy_and_return_the_last_error() {
    let hits = Hits::default();
    let h = hits.clone();
    let router = Router::new().route(
        "/v1/maps/1/stats",
        get(move || {
            let h = h.clone();
            async move {
                h.record();
                // No Retry-After: the backoff applies.
                (StatusCode::BAD_GATEWAY, "upstream down").into_response()
            }
        }),
    );
    let client = Client::builder(&serve(router).await).retry(fast_retries()).build().unwrap();
    let err = client.stats("1").await.unwrap_err();
    assert_eq!(err, ClientError::Unexpected { status: 502, body: "upstream down".into() });
    assert_eq!(hits.times().len(), 4, "1 attempt + 3 retries");
}

#[tokio::test]
async fn a_merge_or_token_creation_is_never_retried() {
    let hits = Hits::default();
    let (h1, h2) = (hits.clone(), hits.clone());
    let router = Router::new()
        .route(
            "/v1/maps/1/merge",
            post(move || {
                let h = h1.clone();
                async move {
                    h.record();
                    unavailable("0")
                }
            }),
        )
        .route(
            "/v1/tokens",
            post(move || {
                let h = h2.clone();
                async move {
                    h.record();
                    unavailable("0")
                }
            }),
        );
    let client = Client::builder(&serve(router).await).retry(fast_retries()).build().unwrap();
    let err = client.merge("1", &["1".into(), "2".into()], false, None).await.unwrap_err();
    assert_eq!(err.status(), Some(503));
    assert_eq!(err.code(), Some("overloaded"));
    assert!(matches!(err, ClientError::Api { retry_after: Some(0), .. }));
    assert_eq!(hits.times().len(), 1, "POST /merge sent once");
    let err = client.create_token("robot", serde_json::json!("*"), "r", None).await.unwrap_err();
    assert_eq!(err.code(), Some("overloaded"));
    assert_eq!(hits.times().len(), 2, "POST /v1/tokens sent once");
}

#[tokio::test]
async fn a_keyframe_upload_is_retried_with_the_same_body() {
    let bodies = Arc::new(Mutex::new(Vec::<(String, Vec<u8>)>::new()));
    let b = bodies.clone();
    let router = Router::new().route(
        "/v1/maps/1/sessions/2/keyframes",
        post(move |headers: axum::http::HeaderMap, body: axum::body::Bytes| {
            let b = b.clone();
            async move {
                let ct = headers["content-type"].to_str().unwrap().to_owned();
                let n = {
                    let mut bodies = b.lock().unwrap();
                    bodies.push((ct, body.to_vec()));
                    bodies.len()
                };
                if n == 1 {
                    return unavailable("0");
                }
                let answer = BatchResult {
                    accepted: vec![],
                    duplicates: vec!["kf-0".into()],
                    culled: vec![],
                    novel_experiences: 0,
                    revisits: vec![],
                    saturated: vec![],
                };
                axum::Json(answer).into_response()
            }
        }),
    );
    let client = Client::builder(&serve(router).await).retry(fast_retries()).build().unwrap();
    let batch = KeyframeBatch { keyframes: vec![], points: vec![] };
    let result = client.upload("1", "2", &batch, WireFormat::Bincode).await.unwrap();
    assert_eq!(result.duplicates, ["kf-0"]);
    let bodies = bodies.lock().unwrap();
    assert_eq!(bodies.len(), 2);
    assert_eq!(bodies[0], bodies[1], "the retry sends the same bytes");
    assert_eq!(bodies[0].0, "application/x-bincode");
    assert_eq!(bodies[0].1, lifemap_wire::bincode::encode(&batch).unwrap());
}

#[tokio::test]
async fn an_api_error_is_typed_and_not_retried() {
    let hits = Hits::default();
    let h = hits.clone();
    let router = Router::new().route(
        "/v1/maps/9/sessions/1",
        get(move || {
            let h = h.clone();
            async move {
                h.record();
                let body = r#"{"error":{"code":"not_found","message":"no such map"}}"#;
                (StatusCode::NOT_FOUND, body).into_response()
            }
        }),
    );
    let client = Client::builder(&serve(router).await).retry(fast_retries()).build().unwrap();
    let err = client.get_session("9", "1").await.unwrap_err();
    assert_eq!(
        err,
        ClientError::Api {
            status: 404,
            code: "not_found".into(),
            message: "no such map".into(),
            retry_after: None
        }
    );
    assert_eq!(hits.times().len(), 1);
}

#[tokio::test]
async fn a_slow_answer_is_a_timeout() {
    let hits = Hits::default();
    let h = hits.clone();
    let router = Router::new().route(
        "/v1/maps",
        get(move || {
            let h = h.clone();
            async move {
                h.record();
                tokio::time::sleep(Duration::from_secs(5)).await;
                r#"{"maps":[]}"#
            }
        }),
    );
    let base = serve(router).await;
    let once = Client::builder(&base)
        .timeout(Duration::from_millis(200))
        .retry(RetryPolicy::none())
        .build()
        .unwrap();
    let err = once.list_maps().await.unwrap_err();
    assert!(err.is_timeout(), "{err:?}");
    assert_eq!(hits.times().len(), 1);
    // A GET that timed out is retried.
    let retried = Client::builder(&base)
        .timeout(Duration::from_millis(200))
        .retry(RetryPolicy { max_retries: 1, ..fast_retries() })
        .build()
        .unwrap();
    assert!(retried.list_maps().await.unwrap_err().is_timeout());
    assert_eq!(hits.times().len(), 3);
}

#[tokio::test]
async fn a_refused_connection_is_a_connect_error_and_a_bad_body_a_decode_error() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    let client =
        Client::builder(&format!("http://{addr}")).retry(RetryPolicy::none()).build().unwrap();
    let err = client.list_maps().await.unwrap_err();
    assert!(matches!(err, ClientError::Connect { .. }), "{err:?}");

    let router = Router::new().route("/v1/maps/1/sessions/2", get(|| async { "not json" }));
    let client = Client::builder(&serve(router).await).build().unwrap();
    let err = client.get_session("1", "2").await.unwrap_err();
    assert!(matches!(err, ClientError::Decode { status: 200, .. }), "{err:?}");
}
