//! `GET /metrics` read by a Prometheus text-format parser, its numbers against the API, and the
//! per-map size counters (kept by triggers) against the tables they count after every kind of
//! write.

mod common;

use std::collections::HashMap;

use common::{TestServer, batch, map_and_session};
use lifemap::client::WireFormat;
use prometheus_parse::{Scrape, Value};
use serde_json::json;
use sqlx::Row;

async fn scrape(t: &TestServer) -> Scrape {
    let text = t.http().get(format!("{}/metrics", t.url())).send().await.unwrap();
    assert_eq!(text.status(), 200);
    let text = text.text().await.unwrap();
    Scrape::parse(text.lines().map(|l| Ok(l.to_owned()))).expect("Prometheus text format")
}

fn value(s: &Scrape, metric: &str, labels: &[(&str, &str)]) -> Option<f64> {
    s.samples
        .iter()
        .find(|x| x.metric == metric && labels.iter().all(|(k, v)| x.labels.get(k) == Some(*v)))
        .map(|x| match &x.value {
            Value::Counter(v) | Value::Gauge(v) | Value::Untyped(v) => *v,
            Value::Histogram(h) => h.last().map_or(0.0, |b| b.count),
            Value::Summary(_) => f64::NAN,
        })
}

#[tokio::test]
async fn metrics_parse_and_agree_with_the_api() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "metrics").await;
    client.upload(&map, &session, &batch(1, 6, 40), WireFormat::Json).await.unwrap();
    // A retry: all six are duplicates.
    client.upload(&map, &session, &batch(1, 6, 40), WireFormat::Json).await.unwrap();
    let http = t.http();
    assert_eq!(http.get(format!("{}/nope", t.url())).send().await.unwrap().status(), 404);
    // A method the route does not have: refused before any handler (not in the access rules).
    let refused = http.delete(format!("{}/healthz", t.url())).send().await.unwrap().status();
    assert!(refused == 405 || refused == 403, "{refused}");

    let s = scrape(&t).await;
    let stats = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
    let on_map = [("map", map.as_str())];
    for (metric, key) in [
        ("lifemap_keyframes", "keyframes"),
        ("lifemap_map_points", "map_points"),
        ("lifemap_sessions", "sessions"),
        ("lifemap_places", "places"),
        ("lifemap_experiences", "experiences"),
    ] {
        assert_eq!(value(&s, metric, &on_map), stats[key].as_f64(), "{metric}");
    }
    assert_eq!(value(&s, "lifemap_keyframe_bytes", &on_map), stats["bytes"]["keyframes"].as_f64());
    assert_eq!(value(&s, "lifemap_build_info", &[]), Some(1.0));
    let uploaded = |outcome| {
        value(
            &s,
            "lifemap_uploaded_keyframes_total",
            &[("map", map.as_str()), ("outcome", outcome)],
        )
    };
    assert_eq!(uploaded("stored"), Some(6.0));
    assert_eq!(uploaded("duplicate"), Some(6.0));
    let requests = |status| {
        value(
            &s,
            "lifemap_http_request_duration_seconds",
            &[("route", "unmatched"), ("status", status)],
        )
    };
    assert_eq!(requests("404"), Some(1.0), "a 404 is recorded");
    let refusals = value(
        &s,
        "lifemap_http_request_duration_seconds",
        &[("method", "DELETE"), ("status", refused.as_str())],
    );
    assert_eq!(refusals, Some(1.0), "the refused method is recorded");
    assert!(value(&s, "process_resident_memory_bytes", &[]).is_some_and(|v| v > 1e6));
    assert!(value(&s, "process_open_fds", &[]).is_some_and(|v| v > 0.0));
    assert_eq!(value(&s, "lifemap_jobs", &[("state", "running")]), Some(0.0));
    assert_eq!(s.docs.get("lifemap_distance_driven_meters").map(String::is_empty), Some(false));
}

/// `map_sizes` and `map_attempts` (migration 0007) equal counting the tables.
async fn assert_counters_exact(t: &TestServer) {
    let pool =
        sqlx::SqlitePool::connect(&format!("sqlite://{}", t.db_path().display())).await.unwrap();
    let counted = sqlx::query(
        "SELECT m.map_id, \
         (SELECT COUNT(*) FROM sessions x WHERE x.map_id = m.map_id), \
         (SELECT COUNT(*) FROM keyframes x WHERE x.map_id = m.map_id), \
         (SELECT COALESCE(SUM(length(pose) + length(camera) + length(keypoints) + \
          length(descriptors) + length(observations)), 0) FROM keyframes x WHERE x.map_id = m.map_id), \
         (SELECT COUNT(*) FROM map_points x WHERE x.map_id = m.map_id), \
         (SELECT COUNT(*) FROM places x WHERE x.map_id = m.map_id), \
         (SELECT COUNT(*) FROM experiences x WHERE x.map_id = m.map_id) \
         FROM maps m ORDER BY m.map_id",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    let kept = sqlx::query(
        "SELECT map_id, sessions, keyframes, keyframe_bytes, map_points, places, experiences \
         FROM map_sizes ORDER BY map_id",
    )
    .fetch_all(&pool)
    .await
    .unwrap();
    let rows = |rs: &[sqlx::sqlite::SqliteRow]| -> Vec<Vec<i64>> {
        rs.iter().map(|r| (0..7).map(|i| r.get::<i64, _>(i)).collect()).collect()
    };
    assert_eq!(rows(&kept), rows(&counted));
    let attempts = |sql: &str| {
        let pool = pool.clone();
        let sql = sql.to_owned();
        async move {
            sqlx::query(sqlx::AssertSqlSafe(sql))
                .fetch_all(&pool)
                .await
                .unwrap()
                .iter()
                .map(|r| ((r.get::<i64, _>(0), r.get::<String, _>(1)), r.get::<i64, _>(2)))
                .collect::<HashMap<_, _>>()
        }
    };
    assert_eq!(
        attempts("SELECT map_id, status, attempts FROM map_attempts WHERE attempts > 0").await,
        attempts("SELECT map_id, status, COUNT(*) FROM reloc_attempts GROUP BY map_id, status")
            .await
    );
    pool.close().await;
}

#[tokio::test]
async fn the_size_counters_follow_every_write() {
    let t = TestServer::start().await;
    let client = t.client();
    let (a, sa) = map_and_session(&client, "a").await;
    let (b, sb) = map_and_session(&client, "b").await;
    assert_counters_exact(&t).await;
    for seed in 1..=3 {
        client.upload(&a, &sa, &batch(seed, 8, 40), WireFormat::Bincode).await.unwrap();
    }
    client.upload(&b, &sb, &batch(9, 5, 40), WireFormat::Json).await.unwrap();
    assert_counters_exact(&t).await;
    // A cull removes keyframes and points.
    let res = t
        .http()
        .post(format!("{}/v1/maps/{a}/cull", t.url()))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert_counters_exact(&t).await;
    // A relocalization attempt (no vocabulary yet: 409, not logged) and a refused upload
    // (rolled back: the counters too).
    let bad = json!({"keyframes": [{"client_id": "x"}]});
    let res = t
        .http()
        .post(format!("{}/v1/maps/{a}/sessions/{sa}/keyframes", t.url()))
        .json(&bad)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status().as_u16() / 100, 4);
    assert_counters_exact(&t).await;
    // Every decrementing trigger, row by row (what culls and merges do through the store).
    let pool =
        sqlx::SqlitePool::connect(&format!("sqlite://{}", t.db_path().display())).await.unwrap();
    for sql in [
        "DELETE FROM keyframes WHERE keyframe_id IN (SELECT keyframe_id FROM keyframes LIMIT 2)",
        "DELETE FROM map_points WHERE point_id IN (SELECT point_id FROM map_points LIMIT 3)",
        "DELETE FROM experiences WHERE experience_id IN (SELECT experience_id FROM experiences LIMIT 1)",
        "UPDATE keyframes SET descriptors = x'00' WHERE keyframe_id = (SELECT MAX(keyframe_id) FROM keyframes)",
    ] {
        sqlx::query(sql).execute(&pool).await.unwrap();
    }
    pool.close().await;
    assert_counters_exact(&t).await;
    // Deleting a map removes its counters.
    assert_eq!(
        t.http().delete(format!("{}/v1/maps/{b}", t.url())).send().await.unwrap().status(),
        204
    );
    assert_counters_exact(&t).await;
    let s = scrape(&t).await;
    assert!(value(&s, "lifemap_keyframes", &[("map", b.as_str())]).is_none());
}

/// Every `lifemap_*` series the shipped alert rules and Grafana dashboard query is one the
/// server exports (histograms through their `_bucket` / `_count` / `_sum` series).
#[tokio::test]
async fn deploy_rules_and_dashboard_query_exported_metrics() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, session) = map_and_session(&client, "deploy").await;
    client.upload(&map, &session, &batch(3, 2, 20), WireFormat::Json).await.unwrap();
    let text = t.http().get(format!("{}/metrics", t.url())).send().await.unwrap().text();
    let text = text.await.unwrap();
    let exported: std::collections::HashSet<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("# TYPE "))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    let root = env!("CARGO_MANIFEST_DIR");
    for file in ["deploy/prometheus/lifemap-alerts.yml", "deploy/grafana/lifemap-dashboard.json"] {
        let body = std::fs::read_to_string(format!("{root}/{file}")).unwrap();
        let mut names = Vec::new();
        let mut rest = body.as_str();
        while let Some(at) = rest.find("lifemap_") {
            let tail = &rest[at..];
            let end =
                tail.find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).unwrap_or(tail.len());
            names.push(&tail[..end]);
            rest = &tail[end..];
        }
        assert!(!names.is_empty(), "{file} queries lifemap metrics");
        for name in names {
            let family = ["_bucket", "_count", "_sum"]
                .iter()
                .find_map(|s| name.strip_suffix(s).filter(|f| exported.contains(f)))
                .unwrap_or(name);
            assert!(exported.contains(family), "{file} queries {name}, which /metrics lacks");
        }
    }
}
