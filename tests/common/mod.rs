//! Shared test harness: a real server on an ephemeral port over a temporary SQLite file — or, when
//! `LIFEMAP_TEST_POSTGRES` names a PostgreSQL server, over a fresh database on it (one harness,
//! both backends; `.ci/run` runs the HTTP suites once per backend) — and synthetic keyframes in
//! the upload schema.
#![allow(dead_code)]

use std::path::PathBuf;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use lifemap::api::ApiConfig;
use lifemap::api::dto::{CameraDto, KeyframeBatch, KeyframeUpload, PointDto, PoseDto};
use lifemap::auth::AuthConfig;
use lifemap::client::{Client, WireFormat};
use lifemap::server::{RunningServer, ServerConfig};
use lifemap::store::postgres::testing;
use lifemap::store::{Backend, Database};
use sqlx::Row;

pub mod spec;
pub mod tum;

pub struct TestServer {
    pub server: Option<RunningServer>,
    pub dir: tempfile::TempDir,
    pub config: ServerConfig,
    /// The server's admin secret (its `LIFEMAP_ADMIN_TOKEN`), sent by [`TestServer::client`].
    pub admin: String,
    /// What the server sent that the spec does not allow (checked when the server is dropped).
    pub spec: std::sync::Arc<spec::SpecCheck>,
}

/// Access control with a fresh admin secret, unless `api` brings its own settings.
pub fn with_admin(mut api: ApiConfig) -> (ApiConfig, String) {
    let (auth, secret) = AuthConfig::with_generated_admin().expect("os random");
    if api.auth.admin_token.is_none() {
        api.auth.admin_token = auth.admin_token;
    }
    (api, secret.expose().to_owned())
}

impl Drop for TestServer {
    /// Fails the test if any response broke the spec (unless it is failing already).
    fn drop(&mut self) {
        let violations = self.spec.take();
        if !violations.is_empty() && !std::thread::panicking() {
            panic!(
                "{} response(s) disagree with openapi/openapi.yaml:\n{}",
                violations.len(),
                violations.join("\n")
            );
        }
    }
}

impl TestServer {
    pub async fn start() -> TestServer {
        Self::start_with(ApiConfig::default()).await
    }

    pub async fn start_with(api: ApiConfig) -> TestServer {
        let (mut api, admin) = with_admin(api);
        let spec = std::sync::Arc::new(spec::SpecCheck::default());
        api.observer = spec.observer();
        let dir = tempfile::tempdir().expect("tempdir");
        let config = ServerConfig {
            db: test_database(&dir).await,
            listen: "127.0.0.1:0".parse().expect("addr"),
            api,
            db_max_bytes: None,
        };
        let server = RunningServer::start(&config).await.expect("server starts");
        TestServer { server: Some(server), dir, config, admin, spec }
    }

    pub fn url(&self) -> String {
        self.server.as_ref().expect("running").url()
    }

    /// A client sending the admin token.
    pub fn client(&self) -> Client {
        self.client_with(&self.admin)
    }

    /// A client sending `token`.
    pub fn client_with(&self, token: &str) -> Client {
        Client::with_token(&self.url(), Some(token)).expect("client")
    }

    /// A plain HTTP client sending the admin token with every request.
    pub fn http(&self) -> reqwest::Client {
        self.http_builder(reqwest::Client::builder())
    }

    pub fn http_builder(&self, builder: reqwest::ClientBuilder) -> reqwest::Client {
        lifemap::client::http_with_token(Some(&self.admin), builder).expect("client")
    }

    /// The SQLite file (for the tests of SQLite's own behaviour: file faults, backups, crashes).
    pub fn db_path(&self) -> PathBuf {
        match &self.config.db {
            Database::Sqlite(path) => path.clone(),
            Database::Postgres(_) => panic!("this test reads the SQLite file: run it on SQLite"),
        }
    }

    /// The server's store, opened a second time (either backend).
    pub async fn store(&self) -> Backend {
        Backend::open(&self.config.db, None).await.expect("open the store")
    }

    /// Stop the server (gracefully) and start a new one on the same database file.
    pub async fn restart(&mut self) {
        if let Some(s) = self.server.take() {
            s.stop().await.expect("server stops");
        }
        self.server = Some(RunningServer::start(&self.config).await.expect("server restarts"));
    }

    /// Row counts of every table, read straight from the database. The audit log is left out:
    /// it records refused requests too.
    pub async fn row_counts(&self) -> Vec<(String, i64)> {
        match &self.config.db {
            Database::Sqlite(path) => sqlite_row_counts(path).await,
            Database::Postgres(url) => postgres_row_counts(url).await,
        }
    }
}

/// A fresh database for one test server: on the PostgreSQL server `LIFEMAP_TEST_POSTGRES`
/// names, else a SQLite file in `dir`.
pub async fn test_database(dir: &tempfile::TempDir) -> Database {
    match testing::server() {
        Some(server) => Database::Postgres(
            testing::fresh_database(&server, "lifemap_test").await.expect("test database"),
        ),
        None => Database::Sqlite(dir.path().join("lifemap.db")),
    }
}

/// Whether the tests run on PostgreSQL (`LIFEMAP_TEST_POSTGRES` is set).
pub fn on_postgres() -> bool {
    testing::server().is_some()
}

async fn sqlite_row_counts(path: &std::path::Path) -> Vec<(String, i64)> {
    let pool =
        sqlx::SqlitePool::connect(&format!("sqlite://{}", path.display())).await.expect("open db");
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' \
         AND name NOT LIKE '_sqlx%' AND name != 'audit_log' ORDER BY name",
    )
    .fetch_all(&pool)
    .await
    .expect("tables");
    let mut out = Vec::new();
    for t in tables {
        let row = sqlx::query(sqlx::AssertSqlSafe(format!("SELECT COUNT(*) FROM \"{t}\"")))
            .fetch_one(&pool)
            .await
            .expect("count");
        out.push((t, row.get::<i64, _>(0)));
    }
    // Also fold in the sum of observer counts, so an UPDATE-only change is seen too.
    let obs: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(observers), 0) FROM map_points")
        .fetch_one(&pool)
        .await
        .expect("observers");
    out.push(("sum(observers)".into(), obs));
    pool.close().await;
    out
}

async fn postgres_row_counts(url: &str) -> Vec<(String, i64)> {
    let pool = sqlx::PgPool::connect(url).await.expect("open db");
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT table_name::text FROM information_schema.tables WHERE table_schema = 'public' \
         AND table_type = 'BASE TABLE' AND table_name NOT LIKE '_sqlx%' \
         AND table_name != 'audit_log' ORDER BY table_name",
    )
    .fetch_all(&pool)
    .await
    .expect("tables");
    let mut out = Vec::new();
    for t in tables {
        let row = sqlx::query(sqlx::AssertSqlSafe(format!("SELECT COUNT(*) FROM \"{t}\"")))
            .fetch_one(&pool)
            .await
            .expect("count");
        out.push((t, row.get::<i64, _>(0)));
    }
    let obs: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(observers), 0)::bigint FROM map_points")
        .fetch_one(&pool)
        .await
        .expect("observers");
    out.push(("sum(observers)".into(), obs));
    pool.close().await;
    out
}

/// The crate's deterministic generator, so tests need no RNG crate.
pub use lifemap::rng::SplitMix64 as Rng;

pub fn camera() -> CameraDto {
    CameraDto {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
        width: 640,
        height: 480,
        distortion: None,
    }
}

/// A keyframe of `n` features; the first half observe landmarks `landmark_base + i`, the rest
/// have depth.
pub fn keyframe(rng: &mut Rng, client_id: &str, n: usize, landmark_base: u64) -> KeyframeUpload {
    let mut desc = vec![0u8; n * 32];
    for b in desc.iter_mut() {
        *b = rng.next_u64() as u8;
    }
    let keypoints = (0..n)
        .map(|_| {
            [
                rng.uniform() * 639.0,
                rng.uniform() * 479.0,
                (rng.next_u64() % 8) as f64,
                (rng.uniform() * 359.0).floor(),
            ]
        })
        .collect();
    let half = n / 2;
    KeyframeUpload {
        client_id: client_id.to_owned(),
        timestamp: 1_305_031_102.175_304 + rng.uniform(),
        pose: PoseDto {
            position: [rng.uniform(), rng.uniform(), 0.3],
            orientation: [0.0, 0.0, 0.382_683_432_365_089_8, 0.923_879_532_511_286_7],
        },
        camera: camera(),
        keypoints,
        descriptors: BASE64.encode(&desc),
        landmarks: Some((0..n).map(|i| (i < half).then_some(landmark_base + i as u64)).collect()),
        depth: Some((0..n).map(|i| (i >= half).then_some(0.5 + 4.0 * rng.uniform())).collect()),
    }
}

/// A batch of keyframes sharing landmarks `base..base + n/2` with `base = 10⁶ · seed` (so
/// observer counts are > 1 and batches of different seeds observe different landmarks).
pub fn batch(seed: u64, keyframes: usize, features: usize) -> KeyframeBatch {
    let mut rng = Rng::new(seed);
    let base = 1_000_000 * seed;
    let kfs: Vec<KeyframeUpload> = (0..keyframes)
        .map(|i| keyframe(&mut rng, &format!("kf-{seed}-{i:04}"), features, base))
        .collect();
    let points = (base..base + (features / 2) as u64)
        .map(|id| PointDto { id, position: [rng.uniform(), rng.uniform(), 2.0 + rng.uniform()] })
        .collect();
    KeyframeBatch { keyframes: kfs, points }
}

pub async fn map_and_session(client: &Client, name: &str) -> (String, String) {
    let map = client.create_map(name).await.expect("map");
    let session = client.create_session(&map.id, "amr-17", Some("day")).await.expect("session");
    (map.id, session.id)
}

/// The `ground_truth` of a merge request: every simulated keyframe's true pose, by the stored
/// session it was uploaded as (`sessions[i]` for `world.sessions[i]`).
pub fn merge_ground_truth(
    world: &lifemap::sim::SimOutput,
    sessions: &[String],
) -> Vec<serde_json::Value> {
    world
        .sessions
        .iter()
        .zip(sessions)
        .flat_map(|(s, sid)| {
            s.keyframes.iter().map(move |k| {
                let (position, orientation) =
                    lifemap::geometry::se3::to_position_quaternion(&k.ground_truth);
                serde_json::json!({"session": sid, "client_id": k.client_id,
                       "pose": {"position": position, "orientation": orientation}})
            })
        })
        .collect()
}

/// Two simulated two-lap sessions uploaded to a new map `name`, a vocabulary trained after the
/// first (which defines the map frame): the world, the map's id and the sessions' ids.
pub async fn two_drifting_sessions(
    client: &Client,
    name: &str,
) -> (lifemap::sim::SimOutput, String, Vec<String>) {
    let mut config = lifemap::sim::SimConfig::small();
    config.route.laps = 2;
    config.sessions = vec![lifemap::sim::Appearance::Day; 2];
    config.queries.count = 0;
    let world = lifemap::sim::simulate(&config).unwrap();
    let map = client.create_map(name).await.unwrap().id;
    let mut ids = Vec::new();
    for (i, s) in world.sessions.iter().enumerate() {
        let file = lifemap::demo::upload_file(s, config.seed).unwrap();
        let (sid, _) = client.upload_session(&map, &file, 40, WireFormat::Bincode).await.unwrap();
        ids.push(sid);
        if i == 0 {
            client.train_vocabulary(&map, 10, 4).await.unwrap();
        }
    }
    (world, map, ids)
}
