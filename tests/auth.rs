//! Access control against a real server: every route with no token, a wrong, an expired and a
//! revoked token (401), a token of each role (403 or served), a token scoped to other maps (403
//! whether or not the map exists), nothing stored changing on refusal, robots' own sessions, the
//! audit log and per-token rate limits.

mod common;

use std::collections::BTreeSet;
use std::time::Duration;

use common::TestServer;
use lifemap::api::ApiConfig;
use lifemap::auth::rate::RateLimit;
use lifemap::client::{Client, WireFormat};
use serde_json::{Value, json};

const PUBLIC: &[&str] = &[
    "/healthz",
    "/readyz",
    "/openapi.yaml",
    // The interactive API page (`/docs` redirects to it) and its assets.
    "/docs",
    "/docs/",
    "/docs/{file}",
    // The dashboard's static page shells (their data routes need a viewer token).
    "/dashboard",
    "/dashboard/app.js",
    "/dashboard/app.css",
    "/dashboard/maps/{map}",
    "/dashboard/maps/{map}/jobs/{job}",
];

/// `path` with its template segments filled in.
fn fill(path: &str, map: &str, session: &str) -> String {
    path.replace("{map}", map)
        .replace("{session}", session)
        .replace("{keyframe}", "1")
        .replace("{job}", &format!("{map}-1"))
        .replace("{token}", "999")
        .replace("{file}", "swagger-ui.css")
}

async fn send(http: &reqwest::Client, url: &str, method: &str, path: &str) -> (u16, Value) {
    let url = format!("{url}{path}");
    let req = match method {
        "get" => http.get(url),
        "post" => http.post(url),
        "put" => http.put(url),
        "delete" => http.delete(url),
        other => panic!("method {other}"),
    };
    // An empty object: the handlers that are reached answer a validation error (or, for bodies
    // that are all optional, work on a map that does not exist), so the sweep changes nothing.
    let req = if path.ends_with("/vocabulary") && method == "put" {
        req.header("content-type", "text/plain").body("not a vocabulary")
    } else if method == "post" || method == "put" {
        req.json(&json!({}))
    } else {
        req
    };
    let res = req.send().await.expect("request");
    let status = res.status().as_u16();
    let body = res.json().await.unwrap_or(Value::Null);
    (status, body)
}

fn code(body: &Value) -> &str {
    body["error"]["code"].as_str().unwrap_or("")
}

fn bearer(token: &str) -> reqwest::Client {
    lifemap::client::http_with_token(Some(token), reqwest::Client::builder()).expect("client")
}

struct Fixture {
    t: TestServer,
    admin: Client,
    /// A map that exists (`a`) and one outside every scoped token's scope (`b`).
    a: String,
    b: String,
    /// A map id in the scoped tokens' scope that does not exist (reaching its handler is 404).
    ghost: String,
    /// A session of map `a` created by `robot`.
    session: String,
    /// Secrets by role, all scoped to `[a, ghost]` except `admin`.
    robot: String,
    other_robot: String,
    operator: String,
    viewer: String,
    token_admin: String,
}

async fn token(admin: &Client, role: &str, maps: Value, name: &str) -> (String, String) {
    let t = admin.create_token(role, maps, name, None).await.expect("create token");
    (t.id, t.token)
}

async fn fixture_with(api: ApiConfig) -> Fixture {
    let t = TestServer::start_with(api).await;
    let admin = t.client();
    let a = admin.create_map("a").await.expect("map a").id;
    let b = admin.create_map("b").await.expect("map b").id;
    let ghost = "999".to_owned();
    let scope = json!([a, ghost]);
    let (_, robot) = token(&admin, "robot", scope.clone(), "amr-1").await;
    let (_, other_robot) = token(&admin, "robot", scope.clone(), "amr-2").await;
    let (_, operator) = token(&admin, "operator", scope.clone(), "ops").await;
    let (_, viewer) = token(&admin, "viewer", scope, "dashboard").await;
    let (_, token_admin) = token(&admin, "admin", json!("*"), "root").await;
    let session = t
        .client_with(&robot)
        .create_session(&a, "amr-1", Some("day"))
        .await
        .expect("robot creates its session")
        .id;
    Fixture { t, admin, a, b, ghost, session, robot, other_robot, operator, viewer, token_admin }
}

async fn fixture() -> Fixture {
    fixture_with(ApiConfig::default()).await
}

/// The roles allowed on each route (for a map in scope), written out by hand from API.md.
fn allowed(method: &str, path: &str) -> &'static [&'static str] {
    const ALL: &[&str] = &["robot", "operator", "viewer", "admin"];
    const READERS: &[&str] = ALL;
    const MANAGERS: &[&str] = &["operator", "admin"];
    match (method, path) {
        ("get", "/metrics") => &["operator", "viewer", "admin"],
        ("post", "/v1/maps") => &[], // scoped operators may not create maps; see below
        ("get", "/v1/maps") => ALL,
        ("post", "/v1/maps/{map}/sessions") => &["robot", "operator", "admin"],
        // A robot's own-session check comes after; on a map that does not exist it is 404.
        ("post", "/v1/maps/{map}/sessions/{session}/keyframes") => &["robot", "operator", "admin"],
        ("post", "/v1/maps/{map}/relocalize" | "/v1/maps/{map}/retrieve") => {
            &["robot", "operator", "admin"]
        }
        (_, "/v1/tokens" | "/v1/tokens/{token}" | "/v1/audit") => &[],
        ("post", "/v1/admin/backup") => &[],
        ("get", _) => READERS,
        _ => MANAGERS,
    }
}

#[tokio::test]
async fn every_route_refuses_missing_wrong_expired_and_revoked_tokens_with_401() {
    let f = fixture().await;
    let expiring = f
        .admin
        .create_token("operator", json!("*"), "short", Some(lifemap::auth::unix_now() + 1.0))
        .await
        .expect("expiring token");
    let (revoked_id, revoked) = token(&f.admin, "admin", json!("*"), "gone").await;
    let res = f
        .admin
        .http()
        .delete(f.admin.url(&format!("/v1/tokens/{revoked_id}")))
        .send()
        .await
        .expect("revoke");
    assert_eq!(res.status(), 204);
    // Wait out the expiry (the server compares with its clock).
    tokio::time::sleep(Duration::from_millis(1300)).await;

    let before = f.t.row_counts().await;
    let url = f.t.url();
    let clients: [(&str, reqwest::Client); 5] = [
        ("no token", reqwest::Client::new()),
        ("a wrong token", bearer("lm_AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA")),
        ("another scheme", {
            let mut h = reqwest::header::HeaderMap::new();
            h.insert("authorization", format!("Basic {}", f.t.admin).parse().expect("header"));
            reqwest::Client::builder().default_headers(h).build().expect("client")
        }),
        ("an expired token", bearer(&expiring.token)),
        ("a revoked token", bearer(&revoked)),
    ];
    for (method, path) in lifemap::api::ROUTES {
        let concrete = fill(path, &f.a, &f.session);
        for (what, http) in &clients {
            let (status, body) = send(http, &url, method, &concrete).await;
            if PUBLIC.contains(path) {
                assert_eq!(status, 200, "{method} {path} needs no token ({what})");
            } else {
                assert_eq!(
                    (status, code(&body)),
                    (401, "unauthorized"),
                    "{method} {path} with {what}: {body}"
                );
            }
        }
    }
    assert_eq!(f.t.row_counts().await, before, "a refused request changed the store");
    // The listing says which are revoked and expired, and shows no secret.
    let list = f.admin.get_json("/v1/tokens").await.expect("list");
    let text = list.to_string();
    for secret in [&f.robot, &f.operator, &revoked, &expiring.token] {
        assert!(!text.contains(secret.as_str()), "a secret in the token list");
    }
    let states: BTreeSet<(String, String)> = list["tokens"]
        .as_array()
        .expect("tokens")
        .iter()
        .map(|t| (t["name"].as_str().unwrap_or("").to_owned(), t["state"].to_string()))
        .collect();
    assert!(states.contains(&("gone".into(), "\"revoked\"".into())), "{states:?}");
    assert!(states.contains(&("short".into(), "\"expired\"".into())), "{states:?}");
    assert!(states.contains(&("ops".into(), "\"active\"".into())), "{states:?}");
}

#[tokio::test]
async fn each_role_gets_exactly_its_routes_and_refusals_change_nothing() {
    let f = fixture().await;
    let url = f.t.url();
    let roles = [
        ("robot", bearer(&f.robot)),
        ("operator", bearer(&f.operator)),
        ("viewer", bearer(&f.viewer)),
        ("admin", bearer(&f.token_admin)),
    ];
    let before = f.t.row_counts().await;
    for (method, path) in lifemap::api::ROUTES {
        if PUBLIC.contains(path) {
            continue;
        }
        // The map in scope that does not exist: a served request reaches its handler (404 or a
        // validation error), so nothing is stored either way.
        let concrete = fill(path, &f.ghost, "1");
        for (role, http) in &roles {
            let (status, body) = send(http, &url, method, &concrete).await;
            let admin_route = path.starts_with("/v1/tokens") || path.starts_with("/v1/audit");
            let may = allowed(method, path).contains(role) || *role == "admin";
            if may {
                assert!(
                    !matches!(status, 401 | 403 | 429) && status < 500,
                    "{role} {method} {path}: {status} {body}"
                );
            } else {
                assert_eq!(
                    (status, code(&body)),
                    (403, "forbidden"),
                    "{role} {method} {path} (admin route: {admin_route}): {body}"
                );
            }
        }
    }
    assert_eq!(f.t.row_counts().await, before, "the role sweep changed the store");
    // Creating a map needs a token for all maps: a scoped operator may not, an unscoped may.
    let (_, all_maps_operator) = token(&f.admin, "operator", json!("*"), "ops-all").await;
    let (status, _) = send(&bearer(&f.operator), &url, "post", "/v1/maps").await;
    assert_eq!(status, 403);
    let made = f.t.client_with(&all_maps_operator).create_map("c").await.expect("create map");
    assert!(!made.id.is_empty());
}

#[tokio::test]
async fn a_map_outside_the_scope_is_403_whether_or_not_it_exists() {
    let f = fixture().await;
    let url = f.t.url();
    let before = f.t.row_counts().await;
    for secret in [&f.robot, &f.operator, &f.viewer] {
        let http = bearer(secret);
        for (method, path) in lifemap::api::ROUTES {
            if (!path.contains("{map}") && !path.contains("{job}")) || PUBLIC.contains(path) {
                continue;
            }
            // Map b exists, map 12345 does not: the same answer, byte for byte.
            let (s1, b1) = send(&http, &url, method, &fill(path, &f.b, "1")).await;
            let (s2, b2) = send(&http, &url, method, &fill(path, "12345", "1")).await;
            assert_eq!((s1, code(&b1)), (403, "forbidden"), "{method} {path}: {b1}");
            assert_eq!((s1, &b1), (s2, &b2), "{method} {path} tells maps apart");
            // A malformed id outside the scope is no different.
            let (s3, _) = send(&http, &url, method, &fill(path, "01", "1")).await;
            assert_eq!(s3, 403, "{method} {path} with map 01");
        }
    }
    assert_eq!(f.t.row_counts().await, before);
    // Listing maps shows only those in scope; an admin sees all.
    let listed = f.t.client_with(&f.viewer).get_json("/v1/maps").await.expect("list");
    let ids: Vec<&str> =
        listed["maps"].as_array().expect("maps").iter().filter_map(|m| m["id"].as_str()).collect();
    assert_eq!(ids, [f.a.as_str()]);
    let all = f.admin.get_json("/v1/maps").await.expect("list");
    assert_eq!(all["maps"].as_array().map(Vec::len), Some(2));
}

#[tokio::test]
async fn a_robot_uploads_only_into_its_own_sessions() {
    let f = fixture().await;
    let robot = f.t.client_with(&f.robot);
    let other = f.t.client_with(&f.other_robot);
    let batch = common::batch(1, 2, 40);
    let done = robot.upload(&f.a, &f.session, &batch, WireFormat::Json).await.expect("own");
    assert_eq!(done.accepted.len(), 2);

    let before = f.t.row_counts().await;
    let theirs = common::batch(2, 2, 40);
    let refused = other.upload(&f.a, &f.session, &theirs, WireFormat::Bincode).await;
    let e = refused.expect_err("another robot's session");
    assert!(e.to_string().contains("403") && e.to_string().contains("forbidden"), "{e}");
    assert_eq!(f.t.row_counts().await, before, "a refused upload stored something");
    // A session created by the admin (no owner robot) is not the robot's either.
    let admin_session = f.admin.create_session(&f.a, "amr-9", None).await.expect("session").id;
    let before_admin = f.t.row_counts().await;
    let e = robot
        .upload(&f.a, &admin_session, &common::batch(3, 1, 40), WireFormat::Json)
        .await
        .expect_err("admin's session");
    assert!(e.to_string().contains("403"), "{e}");
    assert_eq!(f.t.row_counts().await, before_admin);
    // Its own session on the other robot's token is still its own: the other robot's works.
    let own = other.create_session(&f.a, "amr-2", None).await.expect("session").id;
    let done = other.upload(&f.a, &own, &common::batch(4, 1, 40), WireFormat::Json).await;
    assert_eq!(done.expect("own session").accepted.len(), 1);
    // A session that does not exist on a visible map is simply not found.
    let (status, body) = send(
        &bearer(&f.robot),
        &f.t.url(),
        "post",
        &format!("/v1/maps/{}/sessions/77/keyframes", f.a),
    )
    .await;
    assert_eq!((status, code(&body)), (404, "session_not_found"));
    // Operators upload into any session of their maps.
    let ops = f.t.client_with(&f.operator);
    let done = ops.upload(&f.a, &f.session, &common::batch(5, 1, 40), WireFormat::Json).await;
    assert_eq!(done.expect("operator").accepted.len(), 1);
    // A robot may not anchor another robot's session with a fix.
    let k = &common::batch(6, 1, 40).keyframes[0];
    let body = json!({"camera": k.camera, "keypoints": k.keypoints, "descriptors": k.descriptors,
                      "session": own});
    let res = robot
        .http()
        .post(robot.url(&format!("/v1/maps/{}/relocalize", f.a)))
        .json(&body)
        .send()
        .await
        .expect("relocalize");
    assert_eq!(res.status(), 403);
}

#[tokio::test]
async fn operator_and_admin_writes_are_audited_newest_first_with_their_outcome() {
    let f = fixture().await;
    let ops = bearer(&f.operator);
    let res = ops
        .put(format!("{}/v1/maps/{}/settings", f.t.url(), f.a))
        .json(&json!({}))
        .send()
        .await
        .expect("settings");
    let request_id = res
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .expect("request id")
        .to_owned();
    let settings_status = res.status().as_u16();
    // Refused: outside the scope; and a robot's upload and every read are not audited.
    let (refused, _) = send(&ops, &f.t.url(), "post", &format!("/v1/maps/{}/cull", f.b)).await;
    assert_eq!(refused, 403);
    let robot = f.t.client_with(&f.robot);
    robot.upload(&f.a, &f.session, &common::batch(1, 1, 40), WireFormat::Json).await.expect("up");
    robot.get_json("/v1/maps").await.expect("read");

    let page = f.admin.get_json("/v1/audit?limit=3").await.expect("audit");
    let entries = page["entries"].as_array().expect("entries");
    assert_eq!(entries.len(), 3, "{page}");
    let cull = &entries[0];
    assert_eq!(cull["route"], "/v1/maps/{map}/cull");
    assert_eq!(cull["status"], 403);
    assert_eq!(cull["map"], f.b.as_str());
    assert_eq!(cull["token_name"], "ops");
    assert_eq!(cull["role"], "operator");
    let settings = &entries[1];
    assert_eq!(settings["method"], "PUT");
    assert_eq!(settings["route"], "/v1/maps/{map}/settings");
    assert_eq!(settings["status"], settings_status);
    assert_eq!(settings["request_id"], request_id.as_str());
    assert!(settings["token"].is_string());
    // Before those: the robot's session (not audited) and the fixture's token creations by the
    // server's admin secret.
    let created = &entries[2];
    assert_eq!(created["route"], "/v1/tokens");
    assert_eq!(created["status"], 201);
    assert_eq!(created["token"], Value::Null);
    assert_eq!(created["token_name"], "LIFEMAP_ADMIN_TOKEN");
    let text = page.to_string();
    assert!(!text.contains(&f.operator) && !text.contains(&f.t.admin), "a secret in the log");
    // Paging goes further back, oldest last, and ends.
    let before = page["next_before"].as_str().expect("more");
    let older = f.admin.get_json(&format!("/v1/audit?before={before}")).await.expect("older");
    let older = older["entries"].as_array().expect("entries").clone();
    assert!(older.iter().all(|e| e["route"] != "/v1/maps/{map}/sessions/{session}/keyframes"));
    let ids: Vec<i64> =
        older.iter().filter_map(|e| e["id"].as_str().and_then(|i| i.parse().ok())).collect();
    assert!(ids.windows(2).all(|w| w[0] > w[1]), "newest first: {ids:?}");
    // Only admins read it.
    let (status, _) = send(&ops, &f.t.url(), "get", "/v1/audit").await;
    assert_eq!(status, 403);
    let (status, body) =
        send(&bearer(&f.token_admin), &f.t.url(), "get", "/v1/audit?limit=0").await;
    assert_eq!((status, code(&body)), (422, "invalid_limit"));
}

#[tokio::test]
async fn a_burst_over_the_rate_limit_gets_429_while_another_token_is_served() {
    let mut api = ApiConfig::default();
    api.auth.rate = RateLimit { per_second: 1, burst: 5 };
    // Three requests of the server's admin secret: within its own burst.
    let t = TestServer::start_with(api).await;
    let admin = t.client();
    let a = admin.create_map("a").await.expect("map").id;
    let (_, viewer) = token(&admin, "viewer", json!([a]), "dashboard").await;
    let (_, operator) = token(&admin, "operator", json!([a]), "ops").await;
    let hasty = bearer(&viewer);
    let url = format!("{}/v1/maps/{a}", t.url());
    let mut limited = None;
    for _ in 0..30 {
        let res = hasty.get(&url).send().await.expect("request");
        if res.status() == 429 {
            limited = Some(res);
            break;
        }
        assert_eq!(res.status(), 200);
    }
    let res = limited.expect("a burst of 30 at 1/s with a burst of 5 is limited");
    let retry: u64 = res
        .headers()
        .get("retry-after")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse().ok())
        .expect("Retry-After in whole seconds");
    assert!(retry >= 1);
    let body: Value = res.json().await.expect("body");
    assert_eq!(code(&body), "rate_limited");
    // Another token's bucket is untouched.
    let res = bearer(&operator).get(&url).send().await.expect("request");
    assert_eq!(res.status(), 200);
}

#[tokio::test]
async fn metrics_need_a_viewer_unless_public_and_health_needs_nothing() {
    let f = fixture().await;
    let plain = reqwest::Client::new();
    let url = f.t.url();
    assert_eq!(send(&plain, &url, "get", "/metrics").await.0, 401);
    assert_eq!(send(&bearer(&f.robot), &url, "get", "/metrics").await.0, 403);
    assert_eq!(send(&bearer(&f.viewer), &url, "get", "/metrics").await.0, 200);
    let mut api = ApiConfig::default();
    api.auth.metrics_public = true;
    let open = TestServer::start_with(api).await;
    assert_eq!(send(&plain, &open.url(), "get", "/metrics").await.0, 200);
    assert_eq!(send(&plain, &open.url(), "get", "/v1/maps").await.0, 401);
}
