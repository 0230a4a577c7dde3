//! The PostgreSQL backend (sqlx's postgres driver): the shared store when several lifemap nodes
//! serve the same maps (`--db postgres://…`; SQLite stays the embedded default).
//!
//! Writes to one map take a transaction-level advisory lock on the map id ([`begin_write`]), so
//! writes to a map are serialised by PostgreSQL across every node, and commit or roll back with
//! their transaction; reads run beside them (MVCC). Bulk rows go as one array per column through
//! `UNNEST`, so a batch is a few statements whatever its size. Each write that changes what an
//! in-memory index holds appends to the per-map change log `map_changes` and notifies
//! `lifemap_changes` in the same transaction.
//!
//! Lookups by many keys probe an index once per key, `UNNEST($n) AS u CROSS JOIN LATERAL (…
//! WHERE key = u.id LIMIT 1)`, not `key = ANY($n)`: a generic plan cached while a table was small
//! can read the map's whole index range and search the (unhashed) array for every row. Where
//! another index also leads with `map_id`, the key is written `key >= u.id AND key <= u.id ORDER
//! BY key`: only the key's own index yields that order, so no plan filters the other one. Deletes
//! and updates join `UNNEST($n)` (an index probe per key, or one hash join over the map).
//!
//! [`begin_write`]: PostgresStore::begin_write

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use async_trait::async_trait;
use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions, PgRow};
use sqlx::{PgConnection, Postgres, Row, Transaction};

use super::plan::{self, BatchPlan};
use super::rows::{depth_blob, is_unique_violation, now};
use super::{
    LifelongCounts, MapStore, MergeWrite, StoreError, StoreResult, StoredExperience, TrajectoryPose,
};
use crate::codec;
use crate::features::Descriptor;
use crate::geometry::Pose;
use crate::lifelong::{CullPlan, CullPolicy, MapSettings, PlaceKey};
use crate::model::{
    BatchOutcome, GateLineage, JobId, JobInfo, JobState, KeyframeId, LineageUpdate, MapCounts,
    MapId, MapInfo, NewBatch, PointId, RelocAttempt, Retirement, SessionId, SessionInfo,
    SessionState, StoredKeyframe, StoredPoint, VocabularyId, VocabularyInfo, VocabularySource,
};

mod access;
mod catalog;
mod dashboard;
mod export;
mod ingest;
mod jobs;
mod keyframes;
mod lifelong;
mod merge;
mod places;
mod vocabulary;

/// The advisory-lock key of writes that are not to one map (creating a map, tokens). Map ids
/// start at 1, so no map's key is 0.
const CATALOG_LOCK: i64 = 0;

/// What changed in a map, for the change log other nodes catch up from: the keyframes a change
/// is about when a node can apply it to its index without reloading the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change<'a> {
    /// A batch stored these keyframes.
    Keyframes(&'a [KeyframeId]),
    /// These keyframes' BoW vectors were written under the active vocabulary.
    Indexed(&'a [KeyframeId]),
    /// A cull removed these keyframes.
    Culled(&'a [KeyframeId]),
    Merged,
    /// Another vocabulary became the active one.
    Vocabulary,
    Deleted,
}

impl Change<'_> {
    pub fn as_str(self) -> &'static str {
        match self {
            Change::Keyframes(_) => "keyframes",
            Change::Indexed(_) => "indexed",
            Change::Culled(_) => "culled",
            Change::Merged => "merged",
            Change::Vocabulary => "vocabulary",
            Change::Deleted => "deleted",
        }
    }

    fn keyframes(self) -> Option<Vec<i64>> {
        match self {
            Change::Keyframes(k) | Change::Indexed(k) | Change::Culled(k) => {
                Some(k.iter().map(|k| k.0).collect())
            }
            Change::Merged | Change::Vocabulary | Change::Deleted => None,
        }
    }

    /// The entry read back: `kind` and `keyframes` as [`record_change`] wrote them.
    fn parse(kind: &str, keyframes: Option<Vec<i64>>) -> super::ChangeKind {
        use super::ChangeKind;
        let ids = |k: Vec<i64>| k.into_iter().map(KeyframeId).collect();
        match (kind, keyframes) {
            ("keyframes", Some(k)) => ChangeKind::Added(ids(k)),
            ("indexed", Some(k)) => ChangeKind::Indexed(ids(k)),
            ("culled", Some(k)) => ChangeKind::Culled(ids(k)),
            (kind, _) => ChangeKind::Reload(kind.to_owned()),
        }
    }
}

pub struct PostgresStore {
    pool: PgPool,
    /// This store's name in the change log and on job leases.
    node: String,
}

/// Whether `target` names a PostgreSQL database rather than a SQLite file.
pub fn is_postgres_url(target: &str) -> bool {
    target.starts_with("postgres://") || target.starts_with("postgresql://")
}

/// `url` without its password (`postgres://user:***@host/db`), for logs and messages.
pub fn redacted(url: &str) -> String {
    match url.parse::<url::Url>() {
        Ok(mut parsed) if parsed.password().is_some() => {
            let _ = parsed.set_password(Some("***"));
            parsed.to_string()
        }
        Ok(parsed) => parsed.to_string(),
        Err(_) => "postgres://(unparsable url)".to_owned(),
    }
}

impl PostgresStore {
    /// Connect to `url` and migrate the schema (`migrations/postgres/`). Several nodes may do
    /// this at once: sqlx takes an advisory lock around migrations.
    pub async fn open(url: &str) -> StoreResult<PostgresStore> {
        let options: PgConnectOptions = url.parse()?;
        let pool = PgPoolOptions::new()
            .max_connections(16)
            .min_connections(1)
            // While the server cannot be reached a request waits this long for a connection
            // before it answers 503 `storage_unavailable`; longer only delays that answer.
            .acquire_timeout(Duration::from_secs(2))
            .connect_with(options)
            .await?;
        sqlx::migrate!("./migrations/postgres")
            .run(&pool)
            .await
            .map_err(|e| StoreError::Backend(format!("migration failed: {e}")))?;
        let node = new_node_id();
        tokio::spawn(jobs::renew_leases(pool.clone(), node.clone()));
        Ok(PostgresStore { pool, node })
    }

    pub fn pool(&self) -> &PgPool {
        &self.pool
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// A write transaction on `map`: it holds the map's advisory lock until it commits or rolls
    /// back, so writes to one map never interleave, on this node or any other.
    async fn begin_write(&self, map: MapId) -> StoreResult<Transaction<'static, Postgres>> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("SELECT pg_advisory_xact_lock($1)").bind(map.0).execute(&mut *tx).await?;
        Ok(tx)
    }

    /// A write transaction outside any one map (the catalog of maps, tokens).
    async fn begin_catalog_write(&self) -> StoreResult<Transaction<'static, Postgres>> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("SELECT pg_advisory_xact_lock($1)")
            .bind(CATALOG_LOCK)
            .execute(&mut *tx)
            .await?;
        Ok(tx)
    }

    /// The map's id counters `(next_session, next_keyframe, next_point)`; `NotFound` when the
    /// map does not exist.
    async fn require_map(tx: &mut PgConnection, map: MapId) -> StoreResult<(i64, i64, i64)> {
        let row = sqlx::query(
            "SELECT next_session, next_keyframe, next_point FROM maps WHERE map_id = $1",
        )
        .bind(map.0)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::NotFound { what: "map" })?;
        Ok((row.get(0), row.get(1), row.get(2)))
    }

    async fn map_exists(&self, map: MapId) -> StoreResult<bool> {
        let found: Option<i64> = sqlx::query_scalar("SELECT map_id FROM maps WHERE map_id = $1")
            .bind(map.0)
            .fetch_optional(&self.pool)
            .await?;
        Ok(found.is_some())
    }

    fn session_from_row(map: MapId, row: &PgRow) -> StoreResult<SessionInfo> {
        let state: String = row.get("state");
        let frame: Option<Vec<u8>> = row.get("map_from_session");
        Ok(SessionInfo {
            id: SessionId(row.get("session_id")),
            map,
            robot: row.get("robot"),
            label: row.get("label"),
            state: SessionState::parse(&state)
                .ok_or_else(|| StoreError::Backend(format!("bad session state {state}")))?,
            map_from_session: frame.as_deref().map(codec::pose_from_blob).transpose()?,
            keyframes: row.get::<i64, _>("keyframes").max(0) as u64,
            created_at: row.get("created_at"),
            gate_lineage: row.get::<Option<i64>, _>("gate_owner").map(|owner| GateLineage {
                owner: SessionId(owner),
                misses: row.get::<i64, _>("gate_misses").max(0) as usize,
            }),
        })
    }

    const SESSION_COLUMNS: &'static str = "s.session_id, s.robot, s.label, s.state, \
        s.map_from_session, s.created_at, s.gate_owner, s.gate_misses, (SELECT COUNT(*) FROM keyframes k \
        WHERE k.map_id = s.map_id AND k.session_id = s.session_id) AS keyframes";
}

/// A new node name for the change log and job leases: host, pid and a random suffix, so two
/// stores opened by one process (tests, benches) are two nodes too.
fn new_node_id() -> String {
    let mut bytes = [0u8; 4];
    let _ = getrandom::fill(&mut bytes);
    let host = std::fs::read_to_string("/etc/hostname").unwrap_or_default();
    let host = host.trim();
    let suffix: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    format!("{}-{}-{suffix}", if host.is_empty() { "lifemap" } else { host }, std::process::id())
}

/// Append `change` to `map`'s change log and wake the other nodes, inside the writing
/// transaction (both take effect only if it commits). The map's sequence is bumped under its
/// write lock, so other nodes see its changes in commit order. A map already deleted in this
/// transaction only notifies (followers then find it gone).
async fn record_change(
    conn: &mut PgConnection,
    node: &str,
    map: MapId,
    change: Change<'_>,
) -> StoreResult<()> {
    sqlx::query(
        "WITH bumped AS (UPDATE maps SET change_seq = change_seq + 1 WHERE map_id = $1 \
         RETURNING change_seq) \
         INSERT INTO map_changes (map_id, seq, node, kind, at, keyframes) \
         SELECT $1, change_seq, $2, $3, $4, $5 FROM bumped",
    )
    .bind(map.0)
    .bind(node)
    .bind(change.as_str())
    .bind(now())
    .bind(change.keyframes())
    .execute(&mut *conn)
    .await?;
    sqlx::query("SELECT pg_notify($1, $2::text)")
        .bind(CHANGES_CHANNEL)
        .bind(map.0)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// The NOTIFY channel of the change log.
pub const CHANGES_CHANNEL: &str = "lifemap_changes";

/// Change-log entries older than this are pruned (a node that was away longer reloads the map).
const CHANGE_LOG_KEEP_S: f64 = 600.0;

#[async_trait]
impl super::ChangeFeed for PostgresStore {
    async fn map_versions(&self) -> StoreResult<Vec<(MapId, u64)>> {
        let rows = sqlx::query("SELECT map_id, change_seq FROM maps ORDER BY map_id")
            .fetch_all(&self.pool)
            .await?;
        Ok(rows.iter().map(|r| (MapId(r.get(0)), r.get::<i64, _>(1).max(0) as u64)).collect())
    }

    async fn changes_since(&self, map: MapId, after: u64) -> StoreResult<Vec<super::MapChange>> {
        let rows = sqlx::query(
            "SELECT seq, node, kind, keyframes FROM map_changes WHERE map_id = $1 AND seq > $2 \
             ORDER BY seq",
        )
        .bind(map.0)
        .bind(i64::try_from(after).unwrap_or(i64::MAX))
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .iter()
            .map(|r| super::MapChange {
                seq: r.get::<i64, _>(0).max(0) as u64,
                by_this_node: r.get::<String, _>(1) == self.node,
                kind: Change::parse(r.get(2), r.get(3)),
            })
            .collect())
    }

    async fn index_entries(
        &self,
        map: MapId,
        keyframes: &[KeyframeId],
    ) -> StoreResult<super::IndexEntries> {
        let active: Option<i64> = sqlx::query_scalar(
            "SELECT vocabulary_id FROM vocabularies WHERE map_id = $1 AND active = 1",
        )
        .bind(map.0)
        .fetch_optional(&self.pool)
        .await?;
        let mut ids: Vec<i64> = keyframes.iter().map(|k| k.0).collect();
        ids.sort_unstable();
        ids.dedup();
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.session_id, k.observations, b.words \
             FROM UNNEST($2::bigint[]) AS u(id) CROSS JOIN LATERAL (SELECT keyframe_id, \
             session_id, observations FROM keyframes WHERE map_id = $1 AND keyframe_id >= u.id \
             AND keyframe_id <= u.id ORDER BY keyframe_id LIMIT 1) AS k \
             LEFT JOIN LATERAL (SELECT words FROM bow_vectors WHERE map_id = $1 \
             AND keyframe_id = u.id AND vocabulary_id = $3 LIMIT 1) AS b ON true \
             ORDER BY k.keyframe_id",
        )
        .bind(map.0)
        .bind(&ids)
        .bind(active)
        .fetch_all(&self.pool)
        .await?;
        let entries = rows
            .iter()
            .map(|r| {
                let bow = match r.get::<Option<&[u8]>, _>(3) {
                    Some(blob) => Some(codec::bow_from_blob(blob)?),
                    None => None,
                };
                Ok(super::IndexEntry {
                    keyframe: KeyframeId(r.get(0)),
                    session: SessionId(r.get(1)),
                    points: codec::observed_points(r.get::<&[u8], _>(2))?,
                    bow,
                })
            })
            .collect::<StoreResult<Vec<_>>>()?;
        Ok(super::IndexEntries { vocabulary: active.map(VocabularyId), entries })
    }

    async fn prune_changes(&self) -> StoreResult<u64> {
        let done = sqlx::query("DELETE FROM map_changes WHERE at < $1")
            .bind(now() - CHANGE_LOG_KEEP_S)
            .execute(&self.pool)
            .await?;
        Ok(done.rows_affected())
    }

    async fn listener(&self) -> StoreResult<Option<Box<dyn super::ChangeListener>>> {
        let mut listener = sqlx::postgres::PgListener::connect_with(&self.pool).await?;
        listener.listen(CHANGES_CHANNEL).await?;
        Ok(Some(Box::new(PgChangeListener(listener))))
    }
}

struct PgChangeListener(sqlx::postgres::PgListener);

#[async_trait]
impl super::ChangeListener for PgChangeListener {
    async fn wake(&mut self) -> StoreResult<()> {
        self.0.recv().await?;
        Ok(())
    }
}

/// The client ids among `client_ids` that `session` already used: stored keyframes and retired
/// ones (culled, or dropped by the novelty gate).
async fn select_known_client_ids(
    conn: &mut PgConnection,
    map: MapId,
    session: SessionId,
    client_ids: &[&str],
) -> StoreResult<HashSet<String>> {
    let ids: Vec<&str> = client_ids.to_vec();
    let known: Vec<String> = sqlx::query_scalar(
        "SELECT k.client_id FROM UNNEST($3::text[]) AS u(c) CROSS JOIN LATERAL (SELECT client_id \
         FROM keyframes WHERE map_id = $1 AND session_id = $2 AND client_id >= u.c \
         AND client_id <= u.c ORDER BY client_id LIMIT 1) AS k \
         UNION SELECT r.client_id FROM UNNEST($3::text[]) AS u(c) CROSS JOIN LATERAL (SELECT \
         client_id FROM retired_client_ids WHERE map_id = $1 AND session_id = $2 \
         AND client_id = u.c LIMIT 1) AS r",
    )
    .bind(map.0)
    .bind(session.0)
    .bind(&ids)
    .fetch_all(&mut *conn)
    .await?;
    Ok(known.into_iter().collect())
}

/// Remember client ids whose keyframes the map does not hold (see [`Retirement`]).
async fn retire_client_ids<'a>(
    conn: &mut PgConnection,
    map: MapId,
    session: SessionId,
    ids: impl Iterator<Item = &'a (String, Retirement)>,
) -> StoreResult<()> {
    let (clients, reasons): (Vec<&str>, Vec<&str>) =
        ids.map(|(client, why)| (client.as_str(), why.as_str())).unzip();
    if clients.is_empty() {
        return Ok(());
    }
    sqlx::query(
        "INSERT INTO retired_client_ids (map_id, session_id, client_id, reason) \
         SELECT $1, $2, c, r FROM UNNEST($3::text[], $4::text[]) AS u(c, r) \
         ON CONFLICT DO NOTHING",
    )
    .bind(map.0)
    .bind(session.0)
    .bind(&clients)
    .bind(&reasons)
    .execute(&mut *conn)
    .await?;
    Ok(())
}

/// A `jobs` row selected as `map_id, job_id, kind, state, progress, report, created_at,
/// updated_at`.
fn job_from_row(r: &PgRow) -> StoreResult<JobInfo> {
    let state: String = r.get(3);
    let report: Option<String> = r.get(5);
    Ok(JobInfo {
        map: MapId(r.get(0)),
        id: JobId(r.get(1)),
        kind: r.get(2),
        state: JobState::parse(&state)
            .ok_or_else(|| StoreError::Backend(format!("bad job state {state}")))?,
        progress: r.get(4),
        report: report.and_then(|t| serde_json::from_str(&t).ok()),
        created_at: r.get(6),
        updated_at: r.get(7),
    })
}

/// Insert BoW rows and their postings for `rows` inside `tx`.
async fn insert_bows(
    conn: &mut PgConnection,
    map: MapId,
    vocabulary: VocabularyId,
    rows: &[(KeyframeId, &[(u32, f32)])],
) -> StoreResult<()> {
    if rows.is_empty() {
        return Ok(());
    }
    let keyframes: Vec<i64> = rows.iter().map(|(kf, _)| kf.0).collect();
    let blobs: Vec<Vec<u8>> = rows.iter().map(|(_, words)| codec::bow_to_blob(words)).collect();
    sqlx::query(
        "INSERT INTO bow_vectors (map_id, keyframe_id, vocabulary_id, words) \
         SELECT $1, k, $2, w FROM UNNEST($3::bigint[], $4::bytea[]) AS u(k, w)",
    )
    .bind(map.0)
    .bind(vocabulary.0)
    .bind(&keyframes)
    .bind(&blobs)
    .execute(&mut *conn)
    .await?;
    let mut postings: Vec<(i64, i64, f32)> = rows
        .iter()
        .flat_map(|(kf, words)| words.iter().map(move |(w, v)| (kf.0, i64::from(*w), *v)))
        .collect();
    postings.sort_unstable_by_key(|&(kf, w, _)| (kf, w));
    copy_postings(conn, map, vocabulary, &postings).await
}

/// `(keyframe, word, weight)` rows into `postings` through `COPY … FROM STDIN` in PostgreSQL's
/// binary format: one stream, no statement per chunk of rows (the postings are most of an
/// upload's rows, ~1000 per keyframe).
async fn copy_postings(
    conn: &mut PgConnection,
    map: MapId,
    vocabulary: VocabularyId,
    postings: &[(i64, i64, f32)],
) -> StoreResult<()> {
    // Header: signature, flags, header extension length; per row: field count, then each
    // field's length and big-endian value; trailer: -1.
    let mut data = Vec::with_capacity(19 + postings.len() * 58 + 2);
    data.extend_from_slice(b"PGCOPY\n\xff\r\n\0");
    data.extend_from_slice(&0i32.to_be_bytes());
    data.extend_from_slice(&0i32.to_be_bytes());
    for &(keyframe, word, weight) in postings {
        data.extend_from_slice(&5i16.to_be_bytes());
        for value in [map.0, vocabulary.0, word, keyframe] {
            data.extend_from_slice(&8i32.to_be_bytes());
            data.extend_from_slice(&value.to_be_bytes());
        }
        data.extend_from_slice(&4i32.to_be_bytes());
        data.extend_from_slice(&weight.to_be_bytes());
    }
    data.extend_from_slice(&(-1i16).to_be_bytes());
    let mut copy = conn
        .copy_in_raw(
            "COPY postings (map_id, vocabulary_id, word, keyframe_id, weight) \
             FROM STDIN (FORMAT binary)",
        )
        .await?;
    // On an error the dropped `copy` fails the COPY, and the caller's transaction rolls back.
    copy.send(data).await?;
    copy.finish().await?;
    Ok(())
}

/// Rows per `UNNEST` statement (bounds the size of one bound array).
const ROWS_PER_STATEMENT: usize = 50_000;

async fn vocabulary_is_active(
    conn: &mut PgConnection,
    map: MapId,
    vocabulary: VocabularyId,
) -> StoreResult<bool> {
    let active: Option<i64> = sqlx::query_scalar(
        "SELECT active FROM vocabularies WHERE map_id = $1 AND vocabulary_id = $2",
    )
    .bind(map.0)
    .bind(vocabulary.0)
    .fetch_optional(&mut *conn)
    .await?;
    Ok(active == Some(1))
}

fn vocabulary_from_row(r: &PgRow) -> StoreResult<VocabularyInfo> {
    let source: String = r.get("source");
    Ok(VocabularyInfo {
        id: VocabularyId(r.get("vocabulary_id")),
        k: r.get::<i64, _>("k") as u32,
        levels: r.get::<i64, _>("levels") as u32,
        words: r.get::<i64, _>("words") as u64,
        source: match source.as_str() {
            "trained" => VocabularySource::Trained,
            "imported" => VocabularySource::Imported,
            "generic" => VocabularySource::Generic,
            other => return Err(StoreError::Backend(format!("bad vocabulary source {other}"))),
        },
        active: r.get::<i64, _>("active") == 1,
        created_at: r.get("created_at"),
    })
}

#[async_trait]
impl MapStore for PostgresStore {
    async fn probe_write(&self) -> StoreResult<()> {
        // A committed write: succeeds once PostgreSQL takes writes again (space returned, a
        // primary promoted after failover).
        let mut tx = self.pool.begin().await?;
        sqlx::query("CREATE TEMP TABLE lifemap_probe (b bytea) ON COMMIT DROP")
            .execute(&mut *tx)
            .await?;
        sqlx::query("INSERT INTO lifemap_probe VALUES (decode(repeat('00', 65536), 'hex'))")
            .execute(&mut *tx)
            .await?;
        sqlx::query("SELECT txid_current()").execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(())
    }
    fn exports(&self) -> &dyn super::export::ExportStore {
        self
    }
}

/// Throwaway databases for tests: `LIFEMAP_TEST_POSTGRES` names a server
/// (`postgres://user@127.0.0.1:port`, as `.ci/run` starts one); each call creates a fresh
/// database on it. Without the variable the PostgreSQL tests have nothing to run against.
pub mod testing {
    use sqlx::Connection;

    use super::PostgresStore;
    use crate::store::StoreResult;

    pub const SERVER_VAR: &str = "LIFEMAP_TEST_POSTGRES";

    /// The server URL from [`SERVER_VAR`], if set.
    pub fn server() -> Option<String> {
        std::env::var(SERVER_VAR).ok().filter(|s| !s.is_empty())
    }

    /// The CA that signed the test server's TLS certificate, and one that did not
    /// (`.ci/postgres` makes both), when the test server speaks TLS.
    pub fn tls_authorities() -> Option<(String, String)> {
        let var = |v: &str| std::env::var(v).ok().filter(|s| !s.is_empty());
        Some((var("LIFEMAP_TEST_POSTGRES_CA")?, var("LIFEMAP_TEST_POSTGRES_OTHER_CA")?))
    }

    /// A new, empty database on `server`, named after `prefix` and a random suffix; its URL.
    pub async fn fresh_database(server: &str, prefix: &str) -> StoreResult<String> {
        let base = server.trim_end_matches('/');
        let mut admin = sqlx::PgConnection::connect(&format!("{base}/postgres")).await?;
        let mut bytes = [0u8; 8];
        getrandom::fill(&mut bytes)
            .map_err(|e| crate::store::StoreError::Backend(format!("os random: {e}")))?;
        let suffix: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let name: String = format!("{prefix}_{suffix}")
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' })
            .collect();
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE \"{name}\"")))
            .execute(&mut admin)
            .await?;
        admin.close().await?;
        Ok(format!("{base}/{name}"))
    }

    /// A migrated store on a fresh database, or `None` when no test server is configured.
    pub async fn fresh_store(prefix: &str) -> Option<PostgresStore> {
        let server = server()?;
        let url = fresh_database(&server, prefix).await.expect("create test database");
        Some(PostgresStore::open(&url).await.expect("open test database"))
    }
}

#[cfg(test)]
mod tls_tests {
    use super::{PostgresStore, testing};

    /// With `sslmode=verify-full` the store connects over TLS to a server whose certificate
    /// the given CA signed, and refuses one that another CA signed.
    #[tokio::test]
    async fn the_store_verifies_the_servers_certificate() {
        let (Some(server), Some((ca, other))) = (testing::server(), testing::tls_authorities())
        else {
            return;
        };
        let url = testing::fresh_database(&server, "tls").await.expect("database");
        let verified = format!("{url}?sslmode=verify-full&sslrootcert={ca}");
        let store = PostgresStore::open(&verified).await.expect("a verified TLS connection");
        let ssl: bool =
            sqlx::query_scalar("SELECT ssl FROM pg_stat_ssl WHERE pid = pg_backend_pid()")
                .fetch_one(store.pool())
                .await
                .expect("pg_stat_ssl");
        assert!(ssl, "the connection is not encrypted");
        store.close().await;
        let forged = format!("{url}?sslmode=verify-full&sslrootcert={other}");
        let refused = PostgresStore::open(&forged).await.err().expect("an unverifiable server");
        assert!(refused.to_string().contains("certificate"), "refused for: {refused}");
    }
}

#[cfg(test)]
mod follower_tests {
    use std::sync::Arc;

    use super::lifelong::test_support::{batch, keyframe, textbook};
    use super::{PostgresStore, testing};
    use crate::features::Descriptor;
    use crate::indexes::Indexes;
    use crate::lifelong::CullPolicy;
    use crate::store::ChangeFeed;
    use crate::store::prelude::*;
    use crate::tasks::follow::{CatchUp, Follower};

    /// Two nodes on one database: a node's follower reloads only the maps the other node
    /// wrote, never one it created and wrote itself (a reload racing its own uploads could
    /// install a snapshot missing them).
    #[tokio::test]
    async fn a_follower_reloads_only_what_another_node_wrote() {
        let Some((a, b, _, mut follower)) = two_nodes().await else { return };

        let own = a.create_map("own").await.expect("map").id;
        let session = a.create_session(own, "s", None, false).await.expect("session").id;
        a.insert_keyframes(own, session, batch(vec![keyframe("1", &[1, 2])])).await.expect("kf");
        let done = follower.catch_up().await.expect("catch up");
        assert!(done.reloaded.is_empty(), "its own map was reloaded: {done:?}");

        let theirs = b.create_map("theirs").await.expect("map").id;
        let done = follower.catch_up().await.expect("catch up");
        assert!(done.reloaded.is_empty(), "a map without writes has nothing to load: {done:?}");
        let session = b.create_session(theirs, "s", None, false).await.expect("session").id;
        b.insert_keyframes(theirs, session, batch(vec![keyframe("1", &[1])])).await.expect("kf");
        a.insert_keyframes(own, session_of(&a, own).await, batch(vec![keyframe("2", &[2])]))
            .await
            .expect("kf");
        let done = follower.catch_up().await.expect("catch up");
        assert_eq!(done.applied, vec![theirs], "only the other node's map");
        assert!(done.reloaded.is_empty(), "added keyframes need no reload: {done:?}");
        let done = follower.catch_up().await.expect("catch up");
        assert_eq!(done, CatchUp::default(), "nothing moved since");
        a.close().await;
        b.close().await;
    }

    /// Another node's uploads, re-indexing and cull reach this node's index entry by entry,
    /// and leave it as a fresh load of the map would be; a vocabulary switch reloads the map.
    #[tokio::test]
    async fn a_follower_applies_another_nodes_keyframes_and_culls_without_a_reload() {
        let Some((a, b, indexes, mut follower)) = two_nodes().await else { return };

        let map = b.create_map("theirs").await.expect("map").id;
        let session = b.create_session(map, "s", None, false).await.expect("session").id;
        let vocabulary = activate_a_vocabulary(&b, map).await;
        let done = follower.catch_up().await.expect("catch up");
        assert_eq!((done.reloaded, done.applied), (vec![map], vec![]), "a vocabulary switch");

        // KF2 is redundant (each of its points is seen by three others); KF5 has no BoW yet.
        let mut upload = textbook();
        upload.keyframes[5].bow = None;
        upload.vocabulary = Some(vocabulary);
        let ids = b.insert_keyframes(map, session, upload).await.expect("kfs").accepted;
        let done = follower.catch_up().await.expect("catch up");
        assert_eq!((done.applied, done.reloaded), (vec![map], vec![]));
        let index = indexes.map(map);
        assert_eq!((index.keyframe_count().expect("count"), index.indexed_keyframes()), (6, 5));

        b.write_bows(map, vocabulary, &[(ids[5], vec![(3, 1.0)])]).await.expect("bows");
        assert_eq!(follower.catch_up().await.expect("catch up").applied, vec![map]);
        assert_eq!(index.indexed_keyframes(), 6, "the re-indexed keyframe");

        let policy = CullPolicy { cull_unplaced: true, ..CullPolicy::default() };
        let culled = b.cull(map, Some(ids.clone()), &policy, false).await.expect("cull").remove;
        assert_eq!(culled, vec![ids[2]]);
        assert_eq!(follower.catch_up().await.expect("catch up").applied, vec![map]);

        let fresh = Indexes::load(b.as_ref()).await.expect("fresh load").0.map(map);
        let (followed, fresh) = (index.read().expect("read"), fresh.read().expect("read"));
        let keyframes = |r: &crate::indexes::MapRead<'_>| {
            let mut k: Vec<_> = r.covisibility().keyframes().collect();
            k.sort();
            k
        };
        assert_eq!(keyframes(&followed), keyframes(&fresh));
        for k in keyframes(&fresh) {
            assert_eq!(followed.covisibility().neighbours(k), fresh.covisibility().neighbours(k));
            let indexed = |r: &crate::indexes::MapRead<'_>| {
                r.vocabulary_index().is_some_and(|v| v.index.contains(k))
            };
            assert_eq!(indexed(&followed), indexed(&fresh), "{k:?} indexed");
        }
        drop((followed, fresh));
        a.close().await;
        b.close().await;
    }

    /// Nodes a and b on a fresh database, and a follower on a with its index.
    async fn two_nodes() -> Option<(Arc<PostgresStore>, Arc<PostgresStore>, Arc<Indexes>, Follower)>
    {
        let server = testing::server()?;
        let url = testing::fresh_database(&server, "follower").await.expect("database");
        let (a, b) = (
            Arc::new(PostgresStore::open(&url).await.expect("node a")),
            Arc::new(PostgresStore::open(&url).await.expect("node b")),
        );
        let versions = a.map_versions().await.expect("versions");
        let indexes = Arc::new(Indexes::load(a.as_ref()).await.expect("indexes").0);
        let follower = Follower::new(a.clone(), a.clone(), indexes.clone(), versions);
        Some((a, b, indexes, follower))
    }

    /// Train a tiny vocabulary and make it `map`'s active one.
    async fn activate_a_vocabulary(
        store: &PostgresStore,
        map: crate::model::MapId,
    ) -> crate::model::VocabularyId {
        let docs: Vec<Vec<Descriptor>> = (0..4)
            .map(|i| (0..64).map(|j| Descriptor([(i * 64 + j) as u8; 32])).collect())
            .collect();
        let params = crate::vocab::TrainParams { depth: 2, ..Default::default() };
        let vocab = crate::vocab::train(&docs, &params).expect("vocabulary");
        let v = store
            .save_vocabulary(
                map,
                crate::model::VocabularySource::Trained,
                10,
                2,
                vocab.num_words() as u64,
                &vocab.to_dbow2_text(),
            )
            .await
            .expect("save");
        store.activate_vocabulary(map, v.id).await.expect("activate");
        v.id
    }

    async fn session_of(
        store: &PostgresStore,
        map: crate::model::MapId,
    ) -> crate::model::SessionId {
        store.list_sessions(map).await.expect("sessions")[0].id
    }
}
