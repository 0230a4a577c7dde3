//! The embedded SQLite backend (sqlx, bundled SQLite, WAL).
//!
//! Writes go through one in-process writer lock and `BEGIN IMMEDIATE`, because SQLite allows one
//! writer at a time: queueing in-process is cheaper and fairer than retrying on `SQLITE_BUSY`.
//! Reads use the pool concurrently (WAL readers never block the writer).
//!
//! Rows per keyframe are kept small on purpose (see `migrations/0001_init.sql`): a keyframe's
//! per-feature arrays are BLOBs in its one row, and multi-row `INSERT`/`UPDATE … FROM (VALUES …)`
//! statements carry the per-point rows, so a batch of 50 keyframes is a few dozen statements.

use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use async_trait::async_trait;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::{AssertSqlSafe, Row, Sqlite, Transaction};
use tokio::sync::Mutex;

use super::plan::{self, BatchPlan};
use super::{
    LifelongCounts, MapStore, MergeWrite, StoreError, StoreResult, StoredExperience, TrajectoryPose,
};
use crate::codec;
use crate::features::Descriptor;
use crate::geometry::Pose;
use crate::lifelong::{CullPlan, CullPolicy, MapSettings, PlaceKey};
use crate::model::{
    BatchOutcome, GateLineage, JobId, JobInfo, JobState, KeyframeId, LineageUpdate, MapCounts,
    MapId, MapInfo, NewBatch, PointId, PointSource, RelocAttempt, Retirement, SessionId,
    SessionInfo, SessionState, StoredKeyframe, StoredPoint, VocabularyId, VocabularyInfo,
    VocabularySource,
};

/// Database page size (fewer overflow pages for 32 KB descriptor BLOBs).
const PAGE_SIZE: u64 = 16384;

/// Rows per multi-row statement: well under SQLite's 32766 bound parameters.
const ROWS_PER_STATEMENT: usize = 500;

pub struct SqliteStore {
    pool: SqlitePool,
    writer: Mutex<()>,
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// `(?,?,…),(?,?,…)` for `rows` rows of `cols` parameters.
mod access;
pub mod backup;
mod dashboard;
mod export;
mod lifelong;

/// Integers as a JSON array, for `IN (SELECT value FROM json_each(?))` (one bound value).
fn json_ids(ids: impl Iterator<Item = i64>) -> String {
    let mut s = String::from("[");
    for (i, id) in ids.enumerate() {
        if i > 0 {
            s.push(',');
        }
        s.push_str(&id.to_string());
    }
    s.push(']');
    s
}

fn placeholders(rows: usize, cols: usize) -> String {
    let one = format!("({})", vec!["?"; cols].join(","));
    vec![one; rows].join(",")
}

/// The next row of a streamed query (`None` at the end).
async fn next_row<'a>(
    rows: &mut futures_core::stream::BoxStream<'a, Result<sqlx::sqlite::SqliteRow, sqlx::Error>>,
) -> StoreResult<Option<sqlx::sqlite::SqliteRow>> {
    Ok(std::future::poll_fn(|cx| rows.as_mut().poll_next(cx)).await.transpose()?)
}

fn is_unique_violation(e: &sqlx::Error) -> bool {
    e.as_database_error().is_some_and(|d| d.is_unique_violation())
}

impl SqliteStore {
    /// Open (creating if missing) and migrate the database at `path`.
    pub async fn open(path: &Path) -> StoreResult<SqliteStore> {
        Self::open_capped(path, None).await
    }

    /// [`SqliteStore::open`] with the database file capped at about `max_bytes` (SQLite's
    /// `max_page_count`, never below the current size): a write that would grow it beyond fails
    /// as [`StoreError::Full`], as on a full disk.
    pub async fn open_capped(path: &Path, max_bytes: Option<u64>) -> StoreResult<SqliteStore> {
        let mut options = SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true)
            .pragma("cache_size", "-262144")
            .page_size(PAGE_SIZE as u32)
            .pragma("wal_autocheckpoint", "4096")
            .pragma("temp_store", "memory");
        if let Some(bytes) = max_bytes {
            options = options.pragma("max_page_count", (bytes / PAGE_SIZE).max(1).to_string());
        }
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .min_connections(1)
            .connect_with(options)
            .await?;
        sqlx::migrate!("./migrations")
            .run(&pool)
            .await
            .map_err(|e| StoreError::Backend(format!("migration failed: {e}")))?;
        Ok(SqliteStore { pool, writer: Mutex::new(()) })
    }

    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Bytes the database occupies (pages in use × page size), for size dashboards and benches.
    pub async fn database_bytes(&self) -> StoreResult<u64> {
        let pages: i64 = sqlx::query_scalar("PRAGMA page_count").fetch_one(&self.pool).await?;
        let free: i64 = sqlx::query_scalar("PRAGMA freelist_count").fetch_one(&self.pool).await?;
        let size: i64 = sqlx::query_scalar("PRAGMA page_size").fetch_one(&self.pool).await?;
        Ok(((pages - free).max(0) * size) as u64)
    }

    /// Write the WAL back into the main file (for honest on-disk sizes and clean shutdown).
    pub async fn checkpoint(&self) -> StoreResult<()> {
        sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)").execute(&self.pool).await?;
        Ok(())
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    async fn begin_write(&self) -> StoreResult<Transaction<'static, Sqlite>> {
        Ok(self.pool.begin_with("BEGIN IMMEDIATE").await?)
    }

    async fn require_map(
        tx: &mut sqlx::SqliteConnection,
        map: MapId,
    ) -> StoreResult<(i64, i64, i64)> {
        let row = sqlx::query(
            "SELECT next_session, next_keyframe, next_point FROM maps WHERE map_id = ?",
        )
        .bind(map.0)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::NotFound { what: "map" })?;
        Ok((row.get(0), row.get(1), row.get(2)))
    }

    /// Keyframes of `map` (to size the start-up loads).
    async fn count_keyframes(&self, map: MapId) -> StoreResult<usize> {
        let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM keyframes WHERE map_id = ?")
            .bind(map.0)
            .fetch_one(&self.pool)
            .await?;
        Ok(usize::try_from(n).unwrap_or(0))
    }

    async fn map_exists(&self, map: MapId) -> StoreResult<bool> {
        let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM maps WHERE map_id = ?")
            .bind(map.0)
            .fetch_one(&self.pool)
            .await?;
        Ok(n > 0)
    }

    fn session_from_row(map: MapId, row: &sqlx::sqlite::SqliteRow) -> StoreResult<SessionInfo> {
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
            keyframes: row.get::<i64, _>("keyframes") as u64,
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

    /// Look up the map points of `(session, local id)` pairs that already exist.
    async fn existing_local_points(
        tx: &mut Transaction<'static, Sqlite>,
        map: MapId,
        session: SessionId,
        local_ids: &[u64],
    ) -> StoreResult<HashMap<u64, PointId>> {
        let mut found = HashMap::with_capacity(local_ids.len());
        for chunk in local_ids.chunks(ROWS_PER_STATEMENT) {
            let sql = format!(
                "SELECT local_id, point_id FROM map_points WHERE map_id = ? AND session_id = ? \
                 AND local_id IN ({})",
                vec!["?"; chunk.len()].join(",")
            );
            let mut q = sqlx::query(AssertSqlSafe(sql)).bind(map.0).bind(session.0);
            for id in chunk {
                q = q.bind(*id as i64);
            }
            for row in q.fetch_all(&mut **tx).await? {
                found.insert(row.get::<i64, _>(0) as u64, row.get::<i64, _>(1) as PointId);
            }
        }
        Ok(found)
    }
}

/// The client ids among `client_ids` that `session` already used: stored keyframes and retired
/// ones (culled, or dropped by the novelty gate).
async fn select_known_client_ids(
    conn: &mut sqlx::SqliteConnection,
    map: MapId,
    session: SessionId,
    client_ids: &[&str],
) -> StoreResult<HashSet<String>> {
    let mut known = HashSet::new();
    for chunk in client_ids.chunks(ROWS_PER_STATEMENT) {
        let list = vec!["?"; chunk.len()].join(",");
        for table in ["keyframes", "retired_client_ids"] {
            let sql = format!(
                "SELECT client_id FROM {table} WHERE map_id = ? AND session_id = ? \
                 AND client_id IN ({list})"
            );
            let mut q =
                sqlx::query_scalar::<_, String>(AssertSqlSafe(sql)).bind(map.0).bind(session.0);
            for c in chunk {
                q = q.bind(*c);
            }
            known.extend(q.fetch_all(&mut *conn).await?);
        }
    }
    Ok(known)
}

/// Remember client ids whose keyframes the map does not hold (see [`Retirement`]).
async fn retire_client_ids<'a>(
    conn: &mut sqlx::SqliteConnection,
    map: MapId,
    session: SessionId,
    ids: impl Iterator<Item = &'a (String, Retirement)>,
) -> StoreResult<()> {
    let rows: Vec<&(String, Retirement)> = ids.collect();
    for chunk in rows.chunks(ROWS_PER_STATEMENT) {
        let sql = format!(
            "INSERT OR IGNORE INTO retired_client_ids (map_id, session_id, client_id, reason) \
             VALUES {}",
            placeholders(chunk.len(), 4)
        );
        let mut q = sqlx::query(AssertSqlSafe(sql));
        for (client_id, why) in chunk {
            q = q.bind(map.0).bind(session.0).bind(client_id.as_str()).bind(why.as_str());
        }
        q.execute(&mut *conn).await?;
    }
    Ok(())
}

/// Rows of numbers (or SQL NULL / hex strings) as one JSON array, bound as a single parameter and
/// expanded by SQLite's `json_each`: one bound value per statement instead of one per column,
/// which is what makes tens of thousands of rows per batch cheap through sqlx.
struct JsonRows(String);

impl JsonRows {
    fn new() -> JsonRows {
        JsonRows(String::from("["))
    }

    fn row(&mut self, fields: std::fmt::Arguments<'_>) {
        use std::fmt::Write;
        if self.0.len() > 1 {
            self.0.push(',');
        }
        let _ = write!(self.0, "[{fields}]");
    }

    fn finish(mut self) -> String {
        self.0.push(']');
        self.0
    }
}

/// A `jobs` row selected as `map_id, job_id, kind, state, progress, report, created_at,
/// updated_at`.
fn job_from_row(r: &sqlx::sqlite::SqliteRow) -> StoreResult<JobInfo> {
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

fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Rows per `json_each` statement (bounds the size of one bound JSON text).
const JSON_ROWS_PER_STATEMENT: usize = 20_000;

/// Insert BoW rows and their postings for `rows` inside `tx`.
async fn insert_bows(
    tx: &mut Transaction<'static, Sqlite>,
    map: MapId,
    vocabulary: VocabularyId,
    rows: &[(KeyframeId, &[(u32, f32)])],
) -> StoreResult<()> {
    for chunk in rows.chunks(ROWS_PER_STATEMENT) {
        let sql = format!(
            "INSERT INTO bow_vectors (map_id, keyframe_id, vocabulary_id, words) VALUES {}",
            placeholders(chunk.len(), 4)
        );
        let mut q = sqlx::query(AssertSqlSafe(sql));
        for (kf, words) in chunk {
            q = q.bind(map.0).bind(kf.0).bind(vocabulary.0).bind(codec::bow_to_blob(words));
        }
        q.execute(&mut **tx).await?;
    }
    let mut postings: Vec<(KeyframeId, u32, f32)> =
        rows.iter().flat_map(|(kf, words)| words.iter().map(move |(w, v)| (*kf, *w, *v))).collect();
    // In key order, so the B-tree inserts walk forward through the index instead of jumping to
    // a random page per posting (2-3× faster once the postings outgrow the page cache).
    postings.sort_unstable_by_key(|&(kf, w, _)| (w, kf));
    for chunk in postings.chunks(JSON_ROWS_PER_STATEMENT) {
        let mut json = JsonRows::new();
        for (kf, w, v) in chunk {
            json.row(format_args!("{},{},{}", w, kf.0, v));
        }
        sqlx::query(
            "INSERT INTO postings (map_id, vocabulary_id, word, keyframe_id, weight) \
             SELECT ?, ?, j.value ->> 0, j.value ->> 1, j.value ->> 2 FROM json_each(?) AS j",
        )
        .bind(map.0)
        .bind(vocabulary.0)
        .bind(json.finish())
        .execute(&mut **tx)
        .await?;
    }
    Ok(())
}

async fn vocabulary_is_active(
    tx: &mut Transaction<'static, Sqlite>,
    map: MapId,
    vocabulary: VocabularyId,
) -> StoreResult<bool> {
    let active: Option<i64> = sqlx::query_scalar(
        "SELECT active FROM vocabularies WHERE map_id = ? AND vocabulary_id = ?",
    )
    .bind(map.0)
    .bind(vocabulary.0)
    .fetch_optional(&mut **tx)
    .await?;
    Ok(active == Some(1))
}

fn vocabulary_from_row(r: &sqlx::sqlite::SqliteRow) -> StoreResult<VocabularyInfo> {
    let source: String = r.get("source");
    Ok(VocabularyInfo {
        id: VocabularyId(r.get("vocabulary_id")),
        k: r.get::<i64, _>("k") as u32,
        levels: r.get::<i64, _>("levels") as u32,
        words: r.get::<i64, _>("words") as u64,
        source: match source.as_str() {
            "trained" => VocabularySource::Trained,
            "imported" => VocabularySource::Imported,
            other => return Err(StoreError::Backend(format!("bad vocabulary source {other}"))),
        },
        active: r.get::<i64, _>("active") == 1,
        created_at: r.get("created_at"),
    })
}

/// The keyframe's depth BLOB, or NULL when no keypoint has depth.
fn depth_blob(points: &[PointSource]) -> Option<Vec<u8>> {
    let depth: Vec<Option<f32>> = points
        .iter()
        .map(|p| match p {
            PointSource::Depth(z) => Some(*z as f32),
            _ => None,
        })
        .collect();
    depth.iter().any(Option::is_some).then(|| codec::depth_to_blob(&depth))
}

/// The plan's map points: new rows, moved positions, observer increments (in the batch's
/// transaction).
async fn apply_points(
    tx: &mut Transaction<'_, Sqlite>,
    map: MapId,
    session: SessionId,
    plan: &BatchPlan,
) -> StoreResult<()> {
    for chunk in plan.new_points.chunks(JSON_ROWS_PER_STATEMENT) {
        let mut json = JsonRows::new();
        for p in chunk {
            let pos = hex(&codec::position_to_blob(&p.position));
            json.row(format_args!("{},{},\"{}\",{}", p.id, p.local_id, pos, p.observers));
        }
        sqlx::query(
            "INSERT INTO map_points (map_id, point_id, session_id, local_id, position, \
             observers) SELECT ?, j.value ->> 0, ?, j.value ->> 1, unhex(j.value ->> 2), \
             j.value ->> 3 FROM json_each(?) AS j",
        )
        .bind(map.0)
        .bind(session.0)
        .bind(json.finish())
        .execute(&mut **tx)
        .await?;
    }
    let positions: Vec<_> = plan
        .moved_points
        .iter()
        .map(|(id, p)| (i64::from(*id), codec::position_to_blob(p)))
        .collect();
    if !positions.is_empty() {
        stage_by_key(tx, KeyedColumn::PointPosition, &positions).await?;
        apply_staged(tx, map, KeyedColumn::PointPosition).await?;
    }
    // One statement per distinct increment (at most the batch size).
    for (n, ids) in &plan.observer_increments {
        for chunk in ids.chunks(JSON_ROWS_PER_STATEMENT) {
            let list =
                format!("[{}]", chunk.iter().map(u32::to_string).collect::<Vec<_>>().join(","));
            sqlx::query(
                "UPDATE map_points SET observers = observers + ? WHERE map_id = ? \
                 AND point_id IN (SELECT value FROM json_each(?))",
            )
            .bind(n)
            .bind(map.0)
            .bind(list)
            .execute(&mut **tx)
            .await?;
        }
    }
    Ok(())
}

#[async_trait]
impl MapStore for SqliteStore {
    async fn create_map(&self, name: &str) -> StoreResult<MapInfo> {
        let _w = self.writer.lock().await;
        let created_at = now();
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO maps (name, created_at) VALUES (?, ?) RETURNING map_id",
        )
        .bind(name)
        .bind(created_at)
        .fetch_one(&self.pool)
        .await
        .map_err(|e| {
            if is_unique_violation(&e) {
                StoreError::Conflict {
                    code: "map_name_taken",
                    message: format!("a map named {name:?} already exists"),
                }
            } else {
                e.into()
            }
        })?;
        Ok(MapInfo { id: MapId(id), name: name.to_owned(), created_at })
    }

    async fn list_maps(&self) -> StoreResult<Vec<MapInfo>> {
        let rows = sqlx::query("SELECT map_id, name, created_at FROM maps ORDER BY map_id")
            .fetch_all(&self.pool)
            .await?;
        Ok(rows
            .iter()
            .map(|r| MapInfo { id: MapId(r.get(0)), name: r.get(1), created_at: r.get(2) })
            .collect())
    }

    async fn get_map(&self, map: MapId) -> StoreResult<MapInfo> {
        let r = sqlx::query("SELECT map_id, name, created_at FROM maps WHERE map_id = ?")
            .bind(map.0)
            .fetch_optional(&self.pool)
            .await?
            .ok_or(StoreError::NotFound { what: "map" })?;
        Ok(MapInfo { id: MapId(r.get(0)), name: r.get(1), created_at: r.get(2) })
    }

    async fn delete_map(&self, map: MapId) -> StoreResult<()> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        // Tables without a foreign key to `maps` (kept FK-free for insert speed) go explicitly;
        // the rest cascades from `maps` and `sessions`.
        for sql in [
            "DELETE FROM postings WHERE map_id = ?",
            "DELETE FROM bow_vectors WHERE map_id = ?",
            "DELETE FROM retired_client_ids WHERE map_id = ?",
            "DELETE FROM experiences WHERE map_id = ?",
            "DELETE FROM map_points WHERE map_id = ?",
            "DELETE FROM keyframes WHERE map_id = ?",
            "DELETE FROM maps WHERE map_id = ?",
        ] {
            sqlx::query(sql).bind(map.0).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    async fn create_session_owned(
        &self,
        map: MapId,
        robot: &str,
        label: Option<&str>,
        in_map_frame: bool,
        owner: Option<i64>,
    ) -> StoreResult<SessionInfo> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        let (next_session, _, _) = Self::require_map(&mut tx, map).await?;
        let framed: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM sessions WHERE map_id = ? AND map_from_session IS NOT NULL",
        )
        .bind(map.0)
        .fetch_one(&mut *tx)
        .await?;
        // The first session of a map defines the map frame.
        let map_from_session = (framed == 0 || in_map_frame).then(Pose::identity);
        let created_at = now();
        sqlx::query(
            "INSERT INTO sessions (map_id, session_id, robot, label, state, map_from_session, \
             created_at, owner_token) VALUES (?, ?, ?, ?, 'open', ?, ?, ?)",
        )
        .bind(map.0)
        .bind(next_session)
        .bind(robot)
        .bind(label)
        .bind(map_from_session.as_ref().map(codec::pose_to_blob))
        .bind(created_at)
        .bind(owner)
        .execute(&mut *tx)
        .await?;
        sqlx::query("UPDATE maps SET next_session = next_session + 1 WHERE map_id = ?")
            .bind(map.0)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(SessionInfo {
            id: SessionId(next_session),
            map,
            robot: robot.to_owned(),
            label: label.map(str::to_owned),
            state: SessionState::Open,
            map_from_session,
            keyframes: 0,
            created_at,
            gate_lineage: None,
        })
    }

    async fn list_sessions(&self, map: MapId) -> StoreResult<Vec<SessionInfo>> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        let sql = format!(
            "SELECT {} FROM sessions s WHERE s.map_id = ? ORDER BY s.session_id",
            Self::SESSION_COLUMNS
        );
        let rows = sqlx::query(AssertSqlSafe(sql)).bind(map.0).fetch_all(&self.pool).await?;
        rows.iter().map(|r| Self::session_from_row(map, r)).collect()
    }

    async fn get_session(&self, map: MapId, session: SessionId) -> StoreResult<SessionInfo> {
        let sql = format!(
            "SELECT {} FROM sessions s WHERE s.map_id = ? AND s.session_id = ?",
            Self::SESSION_COLUMNS
        );
        let row = sqlx::query(AssertSqlSafe(sql))
            .bind(map.0)
            .bind(session.0)
            .fetch_optional(&self.pool)
            .await?;
        match row {
            Some(r) => Self::session_from_row(map, &r),
            None if self.map_exists(map).await? => Err(StoreError::NotFound { what: "session" }),
            None => Err(StoreError::NotFound { what: "map" }),
        }
    }

    async fn close_session(&self, map: MapId, session: SessionId) -> StoreResult<SessionInfo> {
        {
            // Closing is idempotent; a merged session stays merged.
            let _w = self.writer.lock().await;
            sqlx::query(
                "UPDATE sessions SET state = 'closed' WHERE map_id = ? AND session_id = ? \
                 AND state = 'open'",
            )
            .bind(map.0)
            .bind(session.0)
            .execute(&self.pool)
            .await?;
        }
        self.get_session(map, session).await
    }

    async fn insert_keyframes(
        &self,
        map: MapId,
        session: SessionId,
        batch: NewBatch,
    ) -> StoreResult<BatchOutcome> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        let (_, next_keyframe, next_point) = Self::require_map(&mut tx, map).await?;
        let state: Option<String> =
            sqlx::query_scalar("SELECT state FROM sessions WHERE map_id = ? AND session_id = ?")
                .bind(map.0)
                .bind(session.0)
                .fetch_optional(&mut *tx)
                .await?;
        match state.as_deref() {
            None => return Err(StoreError::NotFound { what: "session" }),
            Some("open") => {}
            Some(other) => {
                return Err(StoreError::Conflict {
                    code: "session_not_open",
                    message: format!("session {session} is {other}: it accepts no keyframes"),
                });
            }
        }

        // Idempotency: client ids this session already stored, or had dropped or culled since,
        // are duplicates, not errors.
        let client_ids: Vec<&str> = (batch.keyframes.iter().map(|k| k.client_id.as_str()))
            .chain(batch.dropped.iter().map(|(c, _)| c.as_str()))
            .collect();
        let stored_ids = select_known_client_ids(&mut tx, map, session, &client_ids).await?;
        let (fresh, duplicates) = plan::split_duplicates(batch.keyframes, &stored_ids);
        // Landmarks resolve to the session's stored points or to points this batch positions.
        let wanted = plan::wanted_landmarks(&batch.points, &fresh);
        let existing = Self::existing_local_points(&mut tx, map, session, &wanted).await?;
        let plan = BatchPlan::new(&fresh, &batch.points, existing, next_keyframe, next_point)?;
        let mut outcome = BatchOutcome {
            accepted: plan.keyframes.iter().map(|k| k.id).collect(),
            observed: plan.keyframes.iter().map(|k| k.observed.clone()).collect(),
            duplicates,
            moved_points: plan.moved_points.len(),
            ..BatchOutcome::default()
        };
        apply_points(&mut tx, map, session, &plan).await?;
        // Places and experiences the novelty gate assigned: a batch's new experiences are
        // created by their first stored keyframe (a duplicate retry creates none).
        let at = now();
        let mut place_ids = lifelong::PlaceIds::default();
        let mut created: HashMap<usize, crate::lifelong::ExperienceId> = HashMap::new();
        let mut assigned: Vec<(Option<i64>, Option<i64>)> = Vec::with_capacity(fresh.len());
        for (kf, row) in fresh.iter().zip(&plan.keyframes) {
            let Some(a) = kf.place else {
                assigned.push((None, None));
                continue;
            };
            let place_id = place_ids.get(&mut tx, map, &a.place).await?;
            let experience = match a.experience {
                crate::model::ExperienceSlot::Existing(e) => e,
                crate::model::ExperienceSlot::New(n) => match created.get(&n) {
                    Some(e) => *e,
                    None => {
                        let e = lifelong::create_experience(
                            &mut tx, map, place_id, row.id.0, session, at,
                        )
                        .await?;
                        created.insert(n, e);
                        e
                    }
                },
            };
            assigned.push((Some(place_id), Some(experience.0 as i64)));
        }
        outcome.novel_experiences = created.len() as u64;
        lifelong::record_visits(&mut tx, map, &batch.visits).await?;
        for ((kf, row), (place_id, experience_id)) in
            fresh.iter().zip(&plan.keyframes).zip(&assigned)
        {
            sqlx::query(
                "INSERT INTO keyframes (map_id, keyframe_id, session_id, client_id, timestamp, \
                 pose, camera, n_features, keypoints, descriptors, observations, depth, \
                 place_id, experience_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(map.0)
            .bind(row.id.0)
            .bind(session.0)
            .bind(&kf.client_id)
            .bind(kf.timestamp)
            .bind(codec::pose_to_blob(&kf.pose))
            .bind(codec::camera_to_blob(&kf.camera))
            .bind(kf.keypoints.len() as i64)
            .bind(codec::keypoints_to_blob(&kf.keypoints))
            .bind(crate::features::Descriptor::slice_to_bytes(&kf.descriptors))
            .bind(codec::observations_to_blob(&row.observations))
            .bind(depth_blob(&kf.points))
            .bind(place_id)
            .bind(experience_id)
            .execute(&mut *tx)
            .await?;
        }
        if let Some(vocabulary) = batch.vocabulary
            && vocabulary_is_active(&mut tx, map, vocabulary).await?
        {
            let rows: Vec<(KeyframeId, &[(u32, f32)])> = fresh
                .iter()
                .zip(&plan.keyframes)
                .filter_map(|(kf, row)| kf.bow.as_deref().map(|b| (row.id, b)))
                .collect();
            insert_bows(&mut tx, map, vocabulary, &rows).await?;
            outcome.indexed = rows.len() == fresh.len();
        }
        retire_client_ids(
            &mut tx,
            map,
            session,
            batch.dropped.iter().filter(|(c, _)| !stored_ids.contains(c)),
        )
        .await?;
        let travelled: Vec<[f64; 3]> = batch
            .travelled
            .iter()
            .filter(|(c, _)| !stored_ids.contains(c))
            .map(|(_, p)| *p)
            .collect();
        // A pure retry (nothing new stored, nothing driven) changes no session state.
        if !(travelled.is_empty() && fresh.is_empty()) {
            lifelong::record_travel(&mut tx, map, session, &travelled, at).await?;
            if let LineageUpdate::Set(lineage) = batch.gate_lineage {
                lifelong::record_lineage(&mut tx, map, session, lineage).await?;
            }
        }
        sqlx::query("UPDATE maps SET next_keyframe = ?, next_point = ? WHERE map_id = ?")
            .bind(plan.next_keyframe)
            .bind(plan.next_point)
            .bind(map.0)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(outcome)
    }

    async fn known_client_ids(
        &self,
        map: MapId,
        session: SessionId,
        client_ids: &[&str],
    ) -> StoreResult<HashSet<String>> {
        let mut conn = self.pool.acquire().await?;
        select_known_client_ids(&mut conn, map, session, client_ids).await
    }

    async fn get_keyframe(&self, map: MapId, keyframe: KeyframeId) -> StoreResult<StoredKeyframe> {
        match self.get_keyframes(map, &[keyframe]).await?.pop() {
            Some(k) => Ok(k),
            None => Err(if self.map_exists(map).await? {
                StoreError::NotFound { what: "keyframe" }
            } else {
                StoreError::NotFound { what: "map" }
            }),
        }
    }

    async fn get_keyframes(
        &self,
        map: MapId,
        keyframes: &[KeyframeId],
    ) -> StoreResult<Vec<StoredKeyframe>> {
        // Two statements for any number of keyframes: the rows, then the union of their points.
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.session_id, k.client_id, k.timestamp, k.pose, k.camera, \
             k.keypoints, k.descriptors, k.observations, k.depth, k.experience_id, \
             s.map_from_session FROM keyframes k JOIN sessions s ON s.map_id = k.map_id \
             AND s.session_id = k.session_id WHERE k.map_id = ? \
             AND k.keyframe_id IN (SELECT value FROM json_each(?))",
        )
        .bind(map.0)
        .bind(json_ids(keyframes.iter().map(|k| k.0)))
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::with_capacity(rows.len());
        let mut wanted: Vec<PointId> = Vec::new();
        for row in &rows {
            let pose = codec::pose_from_blob(row.get::<&[u8], _>("pose"))?;
            let frame: Option<Vec<u8>> = row.get("map_from_session");
            let map_pose =
                frame.as_deref().map(codec::pose_from_blob).transpose()?.map(|t| t * pose);
            let observations = codec::observations_from_blob(row.get::<&[u8], _>("observations"))?;
            let depth = match row.get::<Option<&[u8]>, _>("depth") {
                Some(b) => codec::depth_from_blob(b)?,
                None => vec![None; observations.len()],
            };
            wanted.extend(observations.iter().flatten().copied());
            out.push(StoredKeyframe {
                id: KeyframeId(row.get("keyframe_id")),
                session: SessionId(row.get("session_id")),
                client_id: row.get("client_id"),
                timestamp: row.get("timestamp"),
                pose,
                map_pose,
                camera: codec::camera_from_blob(row.get::<&[u8], _>("camera"))?,
                keypoints: codec::keypoints_from_blob(row.get::<&[u8], _>("keypoints"))?,
                descriptors: codec::descriptors_from_blob(row.get::<&[u8], _>("descriptors"))?,
                observations,
                depth,
                points: Vec::new(),
                experience: row
                    .get::<Option<i64>, _>("experience_id")
                    .map(|e| crate::lifelong::ExperienceId(e as u64)),
            });
        }
        wanted.sort_unstable();
        wanted.dedup();
        let mut points: HashMap<PointId, StoredPoint> = HashMap::with_capacity(wanted.len());
        for chunk in wanted.chunks(JSON_ROWS_PER_STATEMENT) {
            let rows = sqlx::query(
                "SELECT point_id, local_id, position, observers FROM map_points \
                 WHERE map_id = ? AND point_id IN (SELECT value FROM json_each(?))",
            )
            .bind(map.0)
            .bind(json_ids(chunk.iter().map(|&p| p as i64)))
            .fetch_all(&self.pool)
            .await?;
            for r in rows {
                let id = r.get::<i64, _>(0) as PointId;
                points.insert(
                    id,
                    StoredPoint {
                        id,
                        local_id: r.get::<Option<i64>, _>(1).map(|l| l as u64),
                        position: codec::position_from_blob(r.get::<&[u8], _>(2))?,
                        observers: r.get::<i64, _>(3) as u32,
                    },
                );
            }
        }
        for kf in &mut out {
            let mut ids: Vec<PointId> = kf.observations.iter().flatten().copied().collect();
            ids.sort_unstable();
            ids.dedup();
            kf.points = ids.iter().filter_map(|id| points.get(id).cloned()).collect();
        }
        // In the order asked for (the pipeline's candidate order).
        let order: HashMap<i64, usize> =
            keyframes.iter().enumerate().map(|(i, k)| (k.0, i)).collect();
        out.sort_unstable_by_key(|k| order.get(&k.id.0).copied().unwrap_or(usize::MAX));
        Ok(out)
    }

    async fn trajectory(&self, map: MapId, session: SessionId) -> StoreResult<Vec<TrajectoryPose>> {
        self.get_session(map, session).await?;
        let rows = sqlx::query(
            "SELECT keyframe_id, timestamp, pose FROM keyframes WHERE map_id = ? \
             AND session_id = ? ORDER BY timestamp, keyframe_id",
        )
        .bind(map.0)
        .bind(session.0)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(TrajectoryPose {
                    keyframe: KeyframeId(r.get(0)),
                    timestamp: r.get(1),
                    pose: codec::pose_from_blob(r.get::<&[u8], _>(2))?,
                })
            })
            .collect()
    }

    async fn map_counts(&self, map: MapId) -> StoreResult<MapCounts> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        let count = |sql: &'static str| {
            let pool = &self.pool;
            async move {
                let n: i64 = sqlx::query_scalar(sql).bind(map.0).fetch_one(pool).await?;
                Ok::<u64, StoreError>(n.max(0) as u64)
            }
        };
        Ok(MapCounts {
            sessions: count("SELECT COUNT(*) FROM sessions WHERE map_id = ?").await?,
            keyframes: count("SELECT COUNT(*) FROM keyframes WHERE map_id = ?").await?,
            map_points: count("SELECT COUNT(*) FROM map_points WHERE map_id = ?").await?,
            observations: count(
                "SELECT COALESCE(SUM(observers), 0) FROM map_points WHERE map_id = ?",
            )
            .await?,
            postings: count("SELECT COUNT(*) FROM postings WHERE map_id = ?").await?,
            descriptors: count(
                "SELECT COALESCE(SUM(n_features), 0) FROM keyframes WHERE map_id = ?",
            )
            .await?,
            bytes_keyframes: count(
                "SELECT COALESCE(SUM(length(keypoints) + length(descriptors) + \
                 length(observations) + length(pose) + length(camera)), 0) FROM keyframes \
                 WHERE map_id = ?",
            )
            .await?,
        })
    }

    async fn save_vocabulary(
        &self,
        map: MapId,
        source: VocabularySource,
        k: u32,
        levels: u32,
        words: u64,
        text: &str,
    ) -> StoreResult<VocabularyInfo> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        let next: i64 = sqlx::query_scalar(
            "SELECT COALESCE(MAX(vocabulary_id), 0) + 1 FROM vocabularies WHERE map_id = ?",
        )
        .bind(map.0)
        .fetch_one(&mut *tx)
        .await?;
        let created_at = now();
        sqlx::query(
            "INSERT INTO vocabularies (map_id, vocabulary_id, k, levels, words, source, active, \
             created_at, tree) VALUES (?, ?, ?, ?, ?, ?, 0, ?, ?)",
        )
        .bind(map.0)
        .bind(next)
        .bind(k as i64)
        .bind(levels as i64)
        .bind(words as i64)
        .bind(source.as_str())
        .bind(created_at)
        .bind(text.as_bytes())
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(VocabularyInfo {
            id: VocabularyId(next),
            k,
            levels,
            words,
            source,
            active: false,
            created_at,
        })
    }

    async fn active_vocabulary(&self, map: MapId) -> StoreResult<Option<(VocabularyInfo, String)>> {
        let row = sqlx::query(
            "SELECT vocabulary_id, k, levels, words, source, active, created_at, tree \
             FROM vocabularies WHERE map_id = ? AND active = 1",
        )
        .bind(map.0)
        .fetch_optional(&self.pool)
        .await?;
        match row {
            None if !self.map_exists(map).await? => Err(StoreError::NotFound { what: "map" }),
            None => Ok(None),
            Some(r) => {
                let text = String::from_utf8(r.get::<Vec<u8>, _>("tree"))
                    .map_err(|_| StoreError::Backend("vocabulary text is not UTF-8".into()))?;
                Ok(Some((vocabulary_from_row(&r)?, text)))
            }
        }
    }

    async fn active_vocabulary_id(&self, map: MapId) -> StoreResult<Option<VocabularyId>> {
        let id: Option<i64> = sqlx::query_scalar(
            "SELECT vocabulary_id FROM vocabularies WHERE map_id = ? AND active = 1",
        )
        .bind(map.0)
        .fetch_optional(&self.pool)
        .await?;
        Ok(id.map(VocabularyId))
    }

    async fn activate_vocabulary(&self, map: MapId, vocabulary: VocabularyId) -> StoreResult<()> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        let done =
            sqlx::query("UPDATE vocabularies SET active = (vocabulary_id = ?) WHERE map_id = ?")
                .bind(vocabulary.0)
                .bind(map.0)
                .execute(&mut *tx)
                .await?;
        if done.rows_affected() == 0 {
            return Err(StoreError::NotFound { what: "vocabulary" });
        }
        for sql in [
            "DELETE FROM postings WHERE map_id = ? AND vocabulary_id != ?",
            "DELETE FROM bow_vectors WHERE map_id = ? AND vocabulary_id != ?",
            "DELETE FROM vocabularies WHERE map_id = ? AND vocabulary_id != ?",
        ] {
            sqlx::query(sql).bind(map.0).bind(vocabulary.0).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    async fn keyframes_to_index(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
        after: KeyframeId,
        limit: usize,
    ) -> StoreResult<Vec<(KeyframeId, Vec<Descriptor>)>> {
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.descriptors FROM keyframes k WHERE k.map_id = ? \
             AND k.keyframe_id > ? AND NOT EXISTS (SELECT 1 FROM bow_vectors b \
             WHERE b.map_id = k.map_id AND b.keyframe_id = k.keyframe_id \
             AND b.vocabulary_id = ?) ORDER BY k.keyframe_id LIMIT ?",
        )
        .bind(map.0)
        .bind(after.0)
        .bind(vocabulary.0)
        .bind(limit as i64)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok((KeyframeId(r.get(0)), codec::descriptors_from_blob(r.get::<&[u8], _>(1))?))
            })
            .collect()
    }

    async fn write_bows(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
        rows: &[(KeyframeId, Vec<(u32, f32)>)],
    ) -> StoreResult<usize> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        // Only keyframes that still exist and are not indexed yet (idempotent re-runs).
        let mut live = Vec::with_capacity(rows.len());
        for (kf, words) in rows {
            let exists: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM keyframes k WHERE k.map_id = ? AND k.keyframe_id = ? \
                 AND NOT EXISTS (SELECT 1 FROM bow_vectors b WHERE b.map_id = k.map_id \
                 AND b.keyframe_id = k.keyframe_id AND b.vocabulary_id = ?)",
            )
            .bind(map.0)
            .bind(kf.0)
            .bind(vocabulary.0)
            .fetch_one(&mut *tx)
            .await?;
            if exists > 0 {
                live.push((*kf, words.as_slice()));
            }
        }
        insert_bows(&mut tx, map, vocabulary, &live).await?;
        tx.commit().await?;
        Ok(live.len())
    }

    async fn load_bows(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
    ) -> StoreResult<Vec<(KeyframeId, Vec<(u32, f32)>)>> {
        let n = self.count_keyframes(map).await?;
        let mut out = Vec::with_capacity(n);
        let mut rows = sqlx::query(
            "SELECT keyframe_id, words FROM bow_vectors WHERE map_id = ? AND vocabulary_id = ? \
             ORDER BY keyframe_id",
        )
        .bind(map.0)
        .bind(vocabulary.0)
        .fetch(&self.pool);
        // Streamed: each row is decoded as it arrives (SQLite steps on its worker thread
        // meanwhile) and never held twice.
        while let Some(r) = next_row(&mut rows).await? {
            out.push((KeyframeId(r.get(0)), codec::bow_from_blob(r.get::<&[u8], _>(1))?));
        }
        Ok(out)
    }

    async fn load_observations(&self, map: MapId) -> StoreResult<Vec<(KeyframeId, Vec<PointId>)>> {
        let n = self.count_keyframes(map).await?;
        let mut out = Vec::with_capacity(n);
        let mut rows = sqlx::query(
            "SELECT keyframe_id, observations FROM keyframes WHERE map_id = ? ORDER BY keyframe_id",
        )
        .bind(map.0)
        .fetch(&self.pool);
        while let Some(r) = next_row(&mut rows).await? {
            out.push((KeyframeId(r.get(0)), codec::observed_points(r.get::<&[u8], _>(1))?));
        }
        Ok(out)
    }

    async fn training_documents(
        &self,
        map: MapId,
        max_keyframes: usize,
    ) -> StoreResult<Vec<Vec<Descriptor>>> {
        let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM keyframes WHERE map_id = ?")
            .bind(map.0)
            .fetch_one(&self.pool)
            .await?;
        // Every `stride`-th keyframe: an even spread over the map's sessions and places.
        let stride = (n as usize).div_ceil(max_keyframes.max(1)).max(1) as i64;
        let rows = sqlx::query(
            "SELECT descriptors FROM (SELECT descriptors, ROW_NUMBER() OVER \
             (ORDER BY keyframe_id) AS rn FROM keyframes WHERE map_id = ?) WHERE (rn - 1) % ? = 0",
        )
        .bind(map.0)
        .bind(stride)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| Ok(codec::descriptors_from_blob(r.get::<&[u8], _>(0))?)).collect()
    }

    async fn create_job(&self, map: MapId, kind: &str) -> StoreResult<JobId> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        let next: i64 =
            sqlx::query_scalar("SELECT COALESCE(MAX(job_id), 0) + 1 FROM jobs WHERE map_id = ?")
                .bind(map.0)
                .fetch_one(&mut *tx)
                .await?;
        let t = now();
        sqlx::query(
            "INSERT INTO jobs (map_id, job_id, kind, state, progress, created_at, updated_at) \
             VALUES (?, ?, ?, 'queued', 0, ?, ?)",
        )
        .bind(map.0)
        .bind(next)
        .bind(kind)
        .bind(t)
        .bind(t)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(JobId(next))
    }

    async fn update_job(
        &self,
        map: MapId,
        job: JobId,
        state: JobState,
        progress: f64,
        report: Option<&serde_json::Value>,
    ) -> StoreResult<()> {
        let _w = self.writer.lock().await;
        sqlx::query(
            "UPDATE jobs SET state = ?, progress = ?, report = COALESCE(?, report), \
             updated_at = ? WHERE map_id = ? AND job_id = ?",
        )
        .bind(state.as_str())
        .bind(progress.clamp(0.0, 1.0))
        .bind(report.map(|r| r.to_string()))
        .bind(now())
        .bind(map.0)
        .bind(job.0)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    async fn get_job(&self, map: MapId, job: JobId) -> StoreResult<JobInfo> {
        let r = sqlx::query(
            "SELECT map_id, job_id, kind, state, progress, report, created_at, updated_at \
             FROM jobs WHERE map_id = ? AND job_id = ?",
        )
        .bind(map.0)
        .bind(job.0)
        .fetch_optional(&self.pool)
        .await?
        .ok_or(StoreError::NotFound { what: "job" })?;
        job_from_row(&r)
    }

    async fn unfinished_jobs(&self) -> StoreResult<Vec<JobInfo>> {
        let rows = sqlx::query(
            "SELECT map_id, job_id, kind, state, progress, report, created_at, updated_at \
             FROM jobs WHERE state IN ('queued', 'running') ORDER BY created_at, map_id, job_id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(job_from_row).collect()
    }

    fn exports(&self) -> &dyn super::export::ExportStore {
        self
    }

    async fn probe_write(&self) -> StoreResult<()> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        // Four pages' worth of data in a table created and dropped in one transaction: it
        // commits only when the file (and its WAL) can take new pages; it leaves no trace but
        // free pages that later writes reuse.
        for statement in [
            "CREATE TABLE lifemap_probe (b BLOB)",
            "INSERT INTO lifemap_probe VALUES (zeroblob(65536))",
            "DROP TABLE lifemap_probe",
        ] {
            sqlx::query(statement).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    async fn job_active(&self, map: MapId, kind: &str) -> StoreResult<bool> {
        let n: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM jobs WHERE map_id = ? AND kind = ? \
             AND state IN ('queued', 'running')",
        )
        .bind(map.0)
        .bind(kind)
        .fetch_one(&self.pool)
        .await?;
        Ok(n > 0)
    }

    async fn map_settings(&self, map: MapId) -> StoreResult<MapSettings> {
        let text: Option<String> = sqlx::query_scalar("SELECT settings FROM maps WHERE map_id = ?")
            .bind(map.0)
            .fetch_optional(&self.pool)
            .await?;
        let text = text.ok_or(StoreError::NotFound { what: "map" })?;
        // `{}` gives the defaults; a setting added later takes its default in older rows.
        let settings: MapSettings = serde_json::from_str(&text)
            .map_err(|e| StoreError::Backend(format!("stored settings of map {map}: {e}")))?;
        settings
            .validate()
            .map_err(|e| StoreError::Backend(format!("stored settings of map {map}: {e}")))?;
        Ok(settings)
    }

    async fn set_map_settings(&self, map: MapId, settings: &MapSettings) -> StoreResult<()> {
        settings.validate().map_err(|e| StoreError::Invalid {
            code: "invalid_settings",
            message: e.to_string(),
        })?;
        let text =
            serde_json::to_string(settings).map_err(|e| StoreError::Backend(e.to_string()))?;
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        sqlx::query("UPDATE maps SET settings = ? WHERE map_id = ?")
            .bind(text)
            .bind(map.0)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn place_experiences(
        &self,
        map: MapId,
        place: &PlaceKey,
    ) -> StoreResult<Vec<StoredExperience>> {
        lifelong::place_experiences(&self.pool, map, place).await
    }

    async fn cull(
        &self,
        map: MapId,
        candidates: Option<Vec<KeyframeId>>,
        policy: &CullPolicy,
        dry_run: bool,
    ) -> StoreResult<CullPlan> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        let plan = lifelong::cull(&mut tx, map, candidates.as_deref(), policy, dry_run).await?;
        if dry_run {
            tx.rollback().await?;
        } else {
            tx.commit().await?;
        }
        Ok(plan)
    }

    async fn lifelong_stats(&self, map: MapId) -> StoreResult<LifelongCounts> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        lifelong::stats(&self.pool, map).await
    }

    async fn observer_audit(&self, map: MapId) -> StoreResult<Vec<(PointId, u32, u32)>> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        lifelong::observer_audit(&self.pool, map).await
    }

    async fn apply_merge(&self, map: MapId, write: &MergeWrite) -> StoreResult<()> {
        // New poses and positions are staged on this connection before the writer lock: under
        // it, one keyed UPDATE per column applies them, so other maps' writes wait only for that.
        let poses: Vec<_> =
            write.keyframes.iter().map(|(id, pose)| (id.0, codec::pose_to_blob(pose))).collect();
        let positions: Vec<_> = (write.points.iter())
            .map(|(id, p)| (i64::from(*id), codec::position_to_blob(p)))
            .collect();
        let mut conn = self.pool.acquire().await?;
        stage_by_key(&mut conn, KeyedColumn::KeyframePose, &poses).await?;
        stage_by_key(&mut conn, KeyedColumn::PointPosition, &positions).await?;
        let _w = self.writer.lock().await;
        let mut tx = sqlx::Connection::begin_with(&mut *conn, "BEGIN IMMEDIATE").await?;
        Self::require_map(&mut tx, map).await?;
        for (session, frame) in &write.frames {
            let done = sqlx::query(
                "UPDATE sessions SET map_from_session = ? WHERE map_id = ? AND session_id = ?",
            )
            .bind(codec::pose_to_blob(frame))
            .bind(map.0)
            .bind(session.0)
            .execute(&mut *tx)
            .await?;
            if done.rows_affected() == 0 {
                return Err(StoreError::NotFound { what: "session" });
            }
        }
        for session in &write.merged {
            sqlx::query("UPDATE sessions SET state = 'merged' WHERE map_id = ? AND session_id = ?")
                .bind(map.0)
                .bind(session.0)
                .execute(&mut *tx)
                .await?;
        }
        apply_staged(&mut tx, map, KeyedColumn::KeyframePose).await?;
        apply_staged(&mut tx, map, KeyedColumn::PointPosition).await?;
        let at = now();
        let mut place_ids = lifelong::PlaceIds::default();
        let mut experiences: HashMap<(i64, SessionId), i64> = HashMap::new();
        for (keyframe, session, key) in &write.places {
            let place_id = place_ids.get(&mut tx, map, key).await?;
            let experience = match experiences.get(&(place_id, *session)) {
                Some(e) => *e,
                None => {
                    let e = lifelong::create_experience(
                        &mut tx, map, place_id, keyframe.0, *session, at,
                    )
                    .await?
                    .0 as i64;
                    experiences.insert((place_id, *session), e);
                    e
                }
            };
            sqlx::query(
                "UPDATE keyframes SET place_id = ?, experience_id = ? WHERE map_id = ? \
                 AND keyframe_id = ?",
            )
            .bind(place_id)
            .bind(experience)
            .bind(map.0)
            .bind(keyframe.0)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    async fn log_reloc_attempt(&self, map: MapId, a: &RelocAttempt) -> StoreResult<bool> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO reloc_attempts (map_id, attempt_id, at, session_id, status, keyframe_id, \
             region_x, region_y, inliers, correspondences, latency_us, map_keyframes) \
             SELECT ?1, COALESCE(MAX(attempt_id), 0) + 1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11 \
             FROM reloc_attempts WHERE map_id = ?1",
        )
        .bind(map.0)
        .bind(now())
        .bind(a.session.map(|s| s.0))
        .bind(&a.status)
        .bind(a.keyframe.map(|k| k.0))
        .bind(a.region.map(|r| r.0))
        .bind(a.region.map(|r| r.1))
        .bind(a.inliers as i64)
        .bind(a.correspondences as i64)
        .bind(a.latency_us as i64)
        .bind(a.map_keyframes as i64)
        .execute(&mut *tx)
        .await?;
        let mut anchored = false;
        if let (Some(session), Some(fix)) = (a.session, a.fix.as_ref()) {
            // Only a session with no frame and no keyframes yet: its keyframes' poses would
            // otherwise be in a frame this fix says nothing about.
            anchored = sqlx::query(
                "UPDATE sessions SET map_from_session = ?1 WHERE map_id = ?2 AND session_id = ?3 \
                 AND map_from_session IS NULL AND state = 'open' AND NOT EXISTS \
                 (SELECT 1 FROM keyframes k WHERE k.map_id = ?2 AND k.session_id = ?3)",
            )
            .bind(codec::pose_to_blob(fix))
            .bind(map.0)
            .bind(session.0)
            .execute(&mut *tx)
            .await?
            .rows_affected()
                == 1;
        }
        tx.commit().await?;
        Ok(anchored)
    }
}

/// A column that [`stage_by_key`] and [`apply_staged`] rewrite in bulk, with the table and key it
/// lives under.
#[derive(Debug, Clone, Copy)]
enum KeyedColumn {
    KeyframePose,
    PointPosition,
}

impl KeyedColumn {
    fn staging_table(self) -> &'static str {
        match self {
            KeyedColumn::KeyframePose => "staged_keyframe_poses",
            KeyedColumn::PointPosition => "staged_point_positions",
        }
    }

    /// `UPDATE` reading the new values from the staging table: the `IN (…)` drives one
    /// primary-key lookup per row and the correlated subquery is a primary-key lookup too, so
    /// the statement is linear in the rows (a correlated scan of `json_each` is quadratic).
    fn update_sql(self) -> &'static str {
        match self {
            KeyedColumn::KeyframePose => {
                "UPDATE keyframes SET pose = (SELECT v.value FROM temp.staged_keyframe_poses AS v \
                 WHERE v.id = keyframes.keyframe_id) WHERE map_id = ? \
                 AND keyframe_id IN (SELECT id FROM temp.staged_keyframe_poses)"
            }
            KeyedColumn::PointPosition => {
                "UPDATE map_points SET position = (SELECT v.value \
                 FROM temp.staged_point_positions AS v WHERE v.id = map_points.point_id) \
                 WHERE map_id = ? AND point_id IN (SELECT id FROM temp.staged_point_positions)"
            }
        }
    }
}

/// Put `(id, blob)` rows into `column`'s staging table on `conn`, replacing what it held. The
/// table is temporary (connection-local, in memory): filling it takes no lock on the database,
/// so a bulk update can stage its rows before the writer lock and only apply them under it.
async fn stage_by_key(
    conn: &mut sqlx::SqliteConnection,
    column: KeyedColumn,
    rows: &[(i64, Vec<u8>)],
) -> StoreResult<()> {
    let table = column.staging_table();
    let create = format!(
        "CREATE TEMP TABLE IF NOT EXISTS {table} (id INTEGER PRIMARY KEY, value BLOB NOT NULL)"
    );
    sqlx::query(AssertSqlSafe(create)).execute(&mut *conn).await?;
    sqlx::query(AssertSqlSafe(format!("DELETE FROM temp.{table}"))).execute(&mut *conn).await?;
    for chunk in rows.chunks(JSON_ROWS_PER_STATEMENT) {
        let mut json = JsonRows::new();
        for (id, blob) in chunk {
            json.row(format_args!("{id},\"{}\"", hex(blob)));
        }
        let insert = format!(
            "INSERT OR REPLACE INTO temp.{table} (id, value) \
             SELECT j.value ->> 0, unhex(j.value ->> 1) FROM json_each(?) AS j"
        );
        sqlx::query(AssertSqlSafe(insert)).bind(json.finish()).execute(&mut *conn).await?;
    }
    Ok(())
}

/// Apply the rows [`stage_by_key`] staged for `column` to `map` (inside the caller's write
/// transaction on the same connection), then empty the staging table. Unknown ids are ignored.
async fn apply_staged(
    conn: &mut sqlx::SqliteConnection,
    map: MapId,
    column: KeyedColumn,
) -> StoreResult<()> {
    sqlx::query(column.update_sql()).bind(map.0).execute(&mut *conn).await?;
    let table = column.staging_table();
    sqlx::query(AssertSqlSafe(format!("DELETE FROM temp.{table}"))).execute(&mut *conn).await?;
    Ok(())
}
