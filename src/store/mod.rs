//! The map store: one interface, two backends. `sqlite::SqliteStore` is the embedded default
//! (one node); `postgres::PostgresStore` is the shared store of several nodes. [`Backend`] opens
//! either from a [`Database`].
//!
//! Invariants every backend keeps:
//! - every write is one transaction: a rejected request stores nothing;
//! - `map_points.observers` equals the number of distinct stored keyframes observing the point;
//! - ids are allocated per map inside the writing transaction.

pub mod access;
pub mod dashboard;
pub mod export;
pub mod health;
pub mod plan;
pub mod postgres;
mod rows;
pub mod sqlite;

use async_trait::async_trait;

use crate::features::Descriptor;
use crate::geometry::Pose;
use crate::model::{
    BatchOutcome, JobId, JobInfo, JobState, KeyframeId, MapCounts, MapId, MapInfo, NewBatch,
    PointId, RelocAttempt, SessionId, SessionInfo, StoredKeyframe, VocabularyId, VocabularyInfo,
    VocabularySource,
};

pub use postgres::PostgresStore;
pub use sqlite::SqliteStore;

use crate::lifelong::{CullPlan, CullPolicy, ExperienceId, MapSettings, PlaceKey};

/// What a merge writes back (see [`MapStore::apply_merge`]).
#[derive(Debug, Clone, Default)]
pub struct MergeWrite {
    pub frames: Vec<(SessionId, Pose)>,
    pub merged: Vec<SessionId>,
    pub keyframes: Vec<(KeyframeId, Pose)>,
    pub points: Vec<(PointId, [f64; 3])>,
    /// Keyframes of newly merged sessions that had no place (they bypassed the novelty gate,
    /// being in no map frame when uploaded): their place from the merged map pose. Each
    /// (place, session) pair becomes one experience of that place.
    pub places: Vec<(KeyframeId, SessionId, crate::lifelong::PlaceKey)>,
    /// The merge job this write-back completes: ended `done` with this report in the same
    /// transaction, so a merge whose write committed is never applied twice (a restart or
    /// another node finds the job done). A job already ended refuses the whole write
    /// ([`JOB_ENDED`]).
    pub job: Option<MergeJobEnd>,
}

/// The merge job a write-back ends, and the report it ends with.
#[derive(Debug, Clone)]
pub struct MergeJobEnd {
    pub job: JobId,
    pub report: serde_json::Value,
}

impl MergeJobEnd {
    /// The report as stored: with `write_back_seconds`, the write-back's time from `started`
    /// to the job's end inside its transaction (the commit excluded), so whoever reads the job
    /// as done reads the figure too.
    pub fn report_after(&self, started: std::time::Instant) -> serde_json::Value {
        let mut report = self.report.clone();
        if let Some(r) = report.as_object_mut() {
            r.insert("write_back_seconds".into(), started.elapsed().as_secs_f64().into());
        }
        report
    }
}

/// The `Conflict` code of a write that would complete a job already ended (failed at a restart,
/// or completed by another node that took the job over).
pub const JOB_ENDED: &str = "job_ended";

/// One experience of a place as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredExperience {
    pub id: ExperienceId,
    /// The session whose keyframe created it.
    pub session: SessionId,
    pub visits: u64,
    pub keyframes: Vec<KeyframeId>,
}

/// Relocalization attempts of one floor-plan cell.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionAttempts {
    pub cell_x: i64,
    pub cell_y: i64,
    pub attempts: u64,
    pub localized: u64,
}

/// What the dashboard reads besides [`MapCounts`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LifelongCounts {
    pub places: u64,
    pub experiences: u64,
    /// Per place, its number of experiences.
    pub experiences_per_place: Vec<u32>,
    pub place_visits: u64,
    /// Attempts by status (`localized`, `not_localized`, ...).
    pub attempts_by_status: Vec<(String, u64)>,
    pub regions: Vec<RegionAttempts>,
    /// `(map keyframes, seconds)` of the most recent attempts, for the query cost per keyframe.
    pub cost_samples: Vec<(u64, f64)>,
    /// `(distance driven on the map, stored keyframes)` after each upload batch.
    pub growth: Vec<(f64, u64)>,
    /// Total distance driven by every session (metres).
    pub distance_m: f64,
    /// Size of the database file (all maps; SQLite pages × page size).
    pub database_bytes: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The addressed entity does not exist (`what` is e.g. "map", "session").
    #[error("{what} not found")]
    NotFound { what: &'static str },
    /// The request conflicts with stored state (duplicate name, closed session).
    #[error("{message}")]
    Conflict { code: &'static str, message: String },
    /// The request is well-formed but refers to something that cannot be resolved.
    #[error("{message}")]
    Invalid { code: &'static str, message: String },
    /// The database cannot grow (disk full, or its size cap `max_page_count`): SQLITE_FULL.
    #[error("storage full: {0}")]
    Full(String),
    /// The database refuses writes (read-only file, file system or connection): SQLITE_READONLY.
    #[error("storage read-only: {0}")]
    ReadOnly(String),
    /// The database cannot be reached now (a PostgreSQL server down, restarting or failing
    /// over; the pool timed out): the same request may succeed in a moment.
    #[error("storage unavailable: {0}")]
    Unavailable(String),
    #[error("storage backend: {0}")]
    Backend(String),
}

impl StoreError {
    /// A write that would complete `job`, which has already ended ([`JOB_ENDED`]).
    pub fn job_ended(job: JobId) -> StoreError {
        StoreError::Conflict { code: JOB_ENDED, message: format!("job {job} has already ended") }
    }

    pub fn is_job_ended(&self) -> bool {
        matches!(self, StoreError::Conflict { code, .. } if *code == JOB_ENDED)
    }

    /// The storage fault behind this error, if it is one (disk full, read-only).
    pub fn fault(&self) -> Option<health::Fault> {
        match self {
            StoreError::Full(_) => Some(health::Fault::Full),
            StoreError::ReadOnly(_) => Some(health::Fault::ReadOnly),
            _ => None,
        }
    }
}

/// SQLite's primary result codes that mean "storage fault", not "bug".
const SQLITE_READONLY: i32 = 8;
const SQLITE_FULL: i32 = 13;

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        match &e {
            sqlx::Error::Io(_)
            | sqlx::Error::Tls(_)
            | sqlx::Error::PoolTimedOut
            | sqlx::Error::PoolClosed
            | sqlx::Error::WorkerCrashed => return StoreError::Unavailable(e.to_string()),
            _ => {}
        }
        let Some(db) = e.as_database_error() else { return StoreError::Backend(e.to_string()) };
        if let Some(pg) = db.try_downcast_ref::<sqlx::postgres::PgDatabaseError>() {
            return postgres_error(pg.code(), e.to_string());
        }
        // sqlx reports SQLite's extended result code; its low byte is the primary code.
        let primary = db.code().and_then(|c| c.parse::<i32>().ok()).map(|c| c & 0xff);
        match primary {
            Some(SQLITE_FULL) => StoreError::Full(e.to_string()),
            Some(SQLITE_READONLY) => StoreError::ReadOnly(e.to_string()),
            _ => StoreError::Backend(e.to_string()),
        }
    }
}

/// PostgreSQL's SQLSTATEs that mean "storage fault" or "not reachable now", not "bug".
fn postgres_error(sqlstate: &str, message: String) -> StoreError {
    match sqlstate {
        // disk_full, out_of_memory's sibling 53xxx insufficient_resources
        "53100" => StoreError::Full(message),
        // read_only_sql_transaction: a standby (after a failover, before the new primary)
        "25006" => StoreError::ReadOnly(message),
        // admin_shutdown, crash_shutdown, cannot_connect_now, connection exceptions
        "57P01" | "57P02" | "57P03" => StoreError::Unavailable(message),
        s if s.starts_with("08") => StoreError::Unavailable(message),
        _ => StoreError::Backend(message),
    }
}

impl From<crate::codec::CodecError> for StoreError {
    fn from(e: crate::codec::CodecError) -> Self {
        StoreError::Backend(e.to_string())
    }
}

pub type StoreResult<T> = Result<T, StoreError>;

/// Where the store lives: a SQLite file (the embedded default, one node) or a PostgreSQL
/// database (`postgres://…`, shared by several nodes). Parsed from `--db` / `LIFEMAP_DB`.
#[derive(Clone, PartialEq, Eq)]
pub enum Database {
    Sqlite(std::path::PathBuf),
    Postgres(String),
}

impl Database {
    pub fn sqlite_path(&self) -> Option<&std::path::Path> {
        match self {
            Database::Sqlite(path) => Some(path),
            Database::Postgres(_) => None,
        }
    }
}

impl std::str::FromStr for Database {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(if postgres::is_postgres_url(s) {
            Database::Postgres(s.to_owned())
        } else {
            Database::Sqlite(s.into())
        })
    }
}

impl From<std::path::PathBuf> for Database {
    fn from(path: std::path::PathBuf) -> Self {
        Database::Sqlite(path)
    }
}

/// Shown without the password of a PostgreSQL URL (logs and messages never carry it).
impl std::fmt::Display for Database {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Database::Sqlite(path) => write!(f, "{}", path.display()),
            Database::Postgres(url) => f.write_str(&postgres::redacted(url)),
        }
    }
}

impl std::fmt::Debug for Database {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Database({self})")
    }
}

/// An open store of either backend, with the interfaces the server needs of it.
#[derive(Clone)]
pub enum Backend {
    Sqlite(std::sync::Arc<SqliteStore>),
    Postgres(std::sync::Arc<PostgresStore>),
}

impl Backend {
    /// Open (creating a SQLite file if missing) and migrate `db`; `max_bytes` caps a SQLite
    /// file (PostgreSQL's space is its operator's: a full disk answers 507 there too).
    pub async fn open(db: &Database, max_bytes: Option<u64>) -> StoreResult<Backend> {
        Ok(match db {
            Database::Sqlite(path) => Backend::Sqlite(std::sync::Arc::new(
                SqliteStore::open_capped(path, max_bytes).await?,
            )),
            Database::Postgres(url) => {
                Backend::Postgres(std::sync::Arc::new(PostgresStore::open(url).await?))
            }
        })
    }

    pub fn map_store(&self) -> std::sync::Arc<dyn MapStore> {
        match self {
            Backend::Sqlite(s) => s.clone(),
            Backend::Postgres(s) => s.clone(),
        }
    }

    pub fn access(&self) -> std::sync::Arc<dyn access::AccessStore> {
        match self {
            Backend::Sqlite(s) => s.clone(),
            Backend::Postgres(s) => s.clone(),
        }
    }

    /// The change log other nodes write, when the store is shared (PostgreSQL).
    pub fn change_feed(&self) -> Option<std::sync::Arc<dyn ChangeFeed>> {
        match self {
            Backend::Sqlite(_) => None,
            Backend::Postgres(s) => Some(s.clone()),
        }
    }

    pub fn dashboard(&self) -> std::sync::Arc<dyn dashboard::DashboardStore> {
        match self {
            Backend::Sqlite(s) => s.clone(),
            Backend::Postgres(s) => s.clone(),
        }
    }

    /// Close the store at shutdown. SQLite first writes its WAL back: a checkpoint refused for
    /// lack of space loses nothing (SQLite replays the WAL on the next open), so it is no failure.
    pub async fn close(&self) -> StoreResult<()> {
        match self {
            Backend::Sqlite(s) => {
                match s.checkpoint().await {
                    Err(e) if e.fault().is_some() => {
                        tracing::warn!(error = %e, "final WAL checkpoint refused; the WAL is kept")
                    }
                    other => other?,
                }
                s.close().await;
            }
            Backend::Postgres(s) => s.close().await,
        }
        Ok(())
    }
}

/// A keyframe pose on a session's trajectory.
#[derive(Debug, Clone)]
pub struct TrajectoryPose {
    pub keyframe: KeyframeId,
    pub timestamp: f64,
    /// `T_session←camera`.
    pub pose: Pose,
}

/// Maps, their sessions and settings.
#[async_trait]
pub trait CatalogStore: Send + Sync {
    async fn create_map(&self, name: &str) -> StoreResult<MapInfo>;
    async fn list_maps(&self) -> StoreResult<Vec<MapInfo>>;
    async fn get_map(&self, map: MapId) -> StoreResult<MapInfo>;
    async fn delete_map(&self, map: MapId) -> StoreResult<()>;
    /// The first session of a map defines the map frame (`T_map←session` = identity).
    /// A new open session. It lives in the map frame when it is the map's first session or when
    /// `in_map_frame` (a robot that relocalized on boot and uploads map-frame poses).
    async fn create_session(
        &self,
        map: MapId,
        robot: &str,
        label: Option<&str>,
        in_map_frame: bool,
    ) -> StoreResult<SessionInfo> {
        self.create_session_owned(map, robot, label, in_map_frame, None).await
    }
    /// [`MapStore::create_session`], recording the access token that created it (a robot token
    /// may upload only into its own sessions).
    async fn create_session_owned(
        &self,
        map: MapId,
        robot: &str,
        label: Option<&str>,
        in_map_frame: bool,
        owner: Option<i64>,
    ) -> StoreResult<SessionInfo>;
    async fn list_sessions(&self, map: MapId) -> StoreResult<Vec<SessionInfo>>;
    async fn get_session(&self, map: MapId, session: SessionId) -> StoreResult<SessionInfo>;
    async fn close_session(&self, map: MapId, session: SessionId) -> StoreResult<SessionInfo>;
    /// The map's lifelong settings (`{}` in the row gives the defaults).
    async fn map_settings(&self, map: MapId) -> StoreResult<MapSettings>;
    async fn set_map_settings(&self, map: MapId, settings: &MapSettings) -> StoreResult<()>;
    async fn map_counts(&self, map: MapId) -> StoreResult<MapCounts>;
}

/// Upload batches: one transaction per batch (`store::plan` says what it writes).
#[async_trait]
pub trait IngestStore: Send + Sync {
    /// Store a batch in one transaction. Keyframes whose `client_id` the session already used
    /// (see [`MapStore::known_client_ids`]) are reported as duplicates and not stored again
    /// (idempotent retry); the gate's dropped client ids are remembered with the batch.
    async fn insert_keyframes(
        &self,
        map: MapId,
        session: SessionId,
        batch: NewBatch,
    ) -> StoreResult<BatchOutcome>;
    /// The client ids among `client_ids` that `session` already used: its stored keyframes and
    /// the retired ones (culled, or dropped by the novelty gate). Sending them again is a retry.
    async fn known_client_ids(
        &self,
        map: MapId,
        session: SessionId,
        client_ids: &[&str],
    ) -> StoreResult<std::collections::HashSet<String>>;
}

/// Reading stored keyframes.
#[async_trait]
pub trait KeyframeStore: Send + Sync {
    async fn get_keyframe(&self, map: MapId, keyframe: KeyframeId) -> StoreResult<StoredKeyframe>;
    /// Several keyframes as stored, in the order asked for; unknown ids are left out (two
    /// statements however many: what a relocalization's candidate set needs).
    async fn get_keyframes(
        &self,
        map: MapId,
        keyframes: &[KeyframeId],
    ) -> StoreResult<Vec<StoredKeyframe>>;
    async fn trajectory(&self, map: MapId, session: SessionId) -> StoreResult<Vec<TrajectoryPose>>;
    /// Every keyframe's distinct observed map points (for the covisibility graph).
    async fn load_observations(&self, map: MapId) -> StoreResult<Vec<(KeyframeId, Vec<PointId>)>>;
    /// Descriptor sets of up to `max_keyframes` keyframes spread evenly over the map, for training.
    async fn training_documents(
        &self,
        map: MapId,
        max_keyframes: usize,
    ) -> StoreResult<Vec<Vec<Descriptor>>>;
}

/// Vocabularies, BoW vectors and posting lists.
#[async_trait]
pub trait VocabularyStore: Send + Sync {
    // --- place recognition: vocabularies, BoW vectors and postings
    /// Store a vocabulary (as DBoW2 text), inactive until [`MapStore::activate_vocabulary`].
    async fn save_vocabulary(
        &self,
        map: MapId,
        source: VocabularySource,
        k: u32,
        levels: u32,
        words: u64,
        text: &str,
    ) -> StoreResult<VocabularyInfo>;
    /// The active vocabulary and its DBoW2 text.
    async fn active_vocabulary(&self, map: MapId) -> StoreResult<Option<(VocabularyInfo, String)>>;
    /// The active vocabulary's id (without its text).
    async fn active_vocabulary_id(&self, map: MapId) -> StoreResult<Option<VocabularyId>>;
    /// Make `vocabulary` the active one; the other vocabularies' BoW rows and postings go.
    async fn activate_vocabulary(&self, map: MapId, vocabulary: VocabularyId) -> StoreResult<()>;
    /// Up to `limit` keyframes after `after` (in id order) that have no BoW vector under
    /// `vocabulary`, with their descriptors.
    async fn keyframes_to_index(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
        after: KeyframeId,
        limit: usize,
    ) -> StoreResult<Vec<(KeyframeId, Vec<Descriptor>)>>;
    /// Write BoW vectors and their postings in one transaction (keyframes deleted meanwhile are
    /// skipped).
    async fn write_bows(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
        rows: &[(KeyframeId, Vec<(u32, f32)>)],
    ) -> StoreResult<usize>;
    /// Every stored BoW vector under `vocabulary`, in keyframe order.
    async fn load_bows(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
    ) -> StoreResult<Vec<(KeyframeId, Vec<(u32, f32)>)>>;
}

/// Places, experiences, the cull, relocalization attempts and the lifelong statistics.
#[async_trait]
pub trait LifelongStore: Send + Sync {
    /// The stored experiences of one place, each with the keyframes that witness it.
    async fn place_experiences(
        &self,
        map: MapId,
        place: &PlaceKey,
    ) -> StoreResult<Vec<StoredExperience>>;
    /// A cull pass over `candidates` (every keyframe when `None`), planned and — unless
    /// `dry_run` — applied in one write transaction.
    async fn cull(
        &self,
        map: MapId,
        candidates: Option<Vec<KeyframeId>>,
        policy: &CullPolicy,
        dry_run: bool,
    ) -> StoreResult<CullPlan>;
    /// Places, experiences, attempt log and growth samples, for the dashboard.
    async fn lifelong_stats(&self, map: MapId) -> StoreResult<LifelongCounts>;
    /// Points whose stored `observers` differs from a recount over every keyframe's
    /// observations: `(point, stored, recounted)`. Empty when the invariant holds.
    async fn observer_audit(&self, map: MapId) -> StoreResult<Vec<(PointId, u32, u32)>>;
    /// Append to the relocalization attempt log.
    /// Log an attempt and, in the same transaction, anchor its session from the fix (see
    /// [`RelocAttempt::fix`]). Returns whether the session was anchored by this attempt.
    async fn log_reloc_attempt(&self, map: MapId, attempt: &RelocAttempt) -> StoreResult<bool>;
}

/// A merge's write-back.
#[async_trait]
pub trait MergeStore: Send + Sync {
    /// Write a merge's result in one transaction: each session's new `T_map←session` (sessions
    /// listed in `merged` also change state to `merged`), keyframes' new `T_session←camera`
    /// and landmarks' new session-frame positions.
    async fn apply_merge(&self, map: MapId, write: &MergeWrite) -> StoreResult<()>;
}

/// The job table.
#[async_trait]
pub trait JobStore: Send + Sync {
    // --- jobs
    async fn create_job(&self, map: MapId, kind: &str) -> StoreResult<JobId>;
    async fn update_job(
        &self,
        map: MapId,
        job: JobId,
        state: JobState,
        progress: f64,
        report: Option<&serde_json::Value>,
    ) -> StoreResult<()>;
    async fn get_job(&self, map: MapId, job: JobId) -> StoreResult<JobInfo>;
    /// Whether a job of `kind` is queued or running for `map`.
    async fn job_active(&self, map: MapId, kind: &str) -> StoreResult<bool>;
    /// Jobs left queued or running (at start: by a previous process), oldest first.
    async fn unfinished_jobs(&self) -> StoreResult<Vec<JobInfo>>;
}

/// The whole store, one trait per aggregate: a backend implements each (`SqliteStore` in
/// `store::sqlite`, one file per aggregate). Callers bring the aggregates' methods into scope
/// with `use crate::store::prelude::*`.
#[async_trait]
pub trait MapStore:
    CatalogStore
    + IngestStore
    + KeyframeStore
    + VocabularyStore
    + LifelongStore
    + MergeStore
    + JobStore
    + Send
    + Sync
    + 'static
{
    /// A committed write that allocates pages: succeeds only when the database can grow (used
    /// to find out that space has returned after a storage fault).
    async fn probe_write(&self) -> StoreResult<()>;
    /// Export scans and database snapshots (`store::export`).
    fn exports(&self) -> &dyn export::ExportStore;
}

/// One entry of a map's change log (written by the PostgreSQL backend, where several nodes
/// share the store).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapChange {
    pub seq: u64,
    /// Written by this process (its own index already holds the change).
    pub by_this_node: bool,
    pub kind: ChangeKind,
}

/// What a change-log entry says changed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChangeKind {
    /// A batch stored these keyframes.
    Added(Vec<KeyframeId>),
    /// These keyframes' BoW vectors were written under the active vocabulary.
    Indexed(Vec<KeyframeId>),
    /// A cull removed these keyframes.
    Culled(Vec<KeyframeId>),
    /// A change only a reload of the map catches up with (a merge, a vocabulary switch, the
    /// map deleted, an entry that does not name its keyframes); the log's kind.
    Reload(String),
}

/// What the in-memory index holds of some keyframes, as stored now.
#[derive(Debug, Clone, Default)]
pub struct IndexEntries {
    /// The map's active vocabulary, which `bow` is under.
    pub vocabulary: Option<VocabularyId>,
    /// The keyframes still stored, in id order.
    pub entries: Vec<IndexEntry>,
}

#[derive(Debug, Clone)]
pub struct IndexEntry {
    pub keyframe: KeyframeId,
    pub session: SessionId,
    /// Its distinct observed map points.
    pub points: Vec<PointId>,
    /// Its BoW vector under the active vocabulary, once computed.
    pub bow: Option<Vec<(u32, f32)>>,
}

/// The per-map change log other nodes catch up from (`tasks::follow`): a per-map sequence that
/// grows in commit order, the entries after a sequence number, and a wake-up on new entries.
#[async_trait]
pub trait ChangeFeed: Send + Sync {
    /// Every map with its last change sequence number.
    async fn map_versions(&self) -> StoreResult<Vec<(MapId, u64)>>;
    /// `map`'s change-log entries after `after`, oldest first (pruned ones are absent).
    async fn changes_since(&self, map: MapId, after: u64) -> StoreResult<Vec<MapChange>>;
    /// What the index needs of `keyframes` (the ones still stored), in one read.
    async fn index_entries(
        &self,
        map: MapId,
        keyframes: &[KeyframeId],
    ) -> StoreResult<IndexEntries>;
    /// Delete old entries; how many went.
    async fn prune_changes(&self) -> StoreResult<u64>;
    /// A wake-up on new entries (`None`: poll only).
    async fn listener(&self) -> StoreResult<Option<Box<dyn ChangeListener>>>;
}

#[async_trait]
pub trait ChangeListener: Send {
    /// Resolves at the next notification (an error: the connection dropped; reconnects).
    async fn wake(&mut self) -> StoreResult<()>;
}

/// The aggregate traits, to call a [`MapStore`]'s methods.
pub mod prelude {
    pub use super::{
        CatalogStore as _, IngestStore as _, JobStore as _, KeyframeStore as _, LifelongStore as _,
        MapStore, MergeStore as _, VocabularyStore as _,
    };
}
