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

/// Database page size (fewer overflow pages for 32 KB descriptor BLOBs).
const PAGE_SIZE: u64 = 16384;

/// Rows per multi-row statement: well under SQLite's 32766 bound parameters.
const ROWS_PER_STATEMENT: usize = 500;

pub struct SqliteStore {
    pool: SqlitePool,
    writer: Mutex<()>,
}

/// `(?,?,…),(?,?,…)` for `rows` rows of `cols` parameters.
mod access;
pub mod backup;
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
            "generic" => VocabularySource::Generic,
            other => return Err(StoreError::Backend(format!("bad vocabulary source {other}"))),
        },
        active: r.get::<i64, _>("active") == 1,
        created_at: r.get("created_at"),
    })
}

#[async_trait]
impl MapStore for SqliteStore {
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
    fn exports(&self) -> &dyn super::export::ExportStore {
        self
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
