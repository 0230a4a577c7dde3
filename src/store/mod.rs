//! The map store: one interface, so a second backend (PostgreSQL, for fleets that outgrow one
//! node) can be added without touching the pipeline. The SQLite backend is `sqlite::SqliteStore`.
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
pub mod sqlite;

use async_trait::async_trait;

use crate::features::Descriptor;
use crate::geometry::Pose;
use crate::model::{
    BatchOutcome, JobId, JobInfo, JobState, KeyframeId, MapCounts, MapId, MapInfo, NewBatch,
    PointId, RelocAttempt, SessionId, SessionInfo, StoredKeyframe, VocabularyId, VocabularyInfo,
    VocabularySource,
};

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
}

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
    #[error("storage backend: {0}")]
    Backend(String),
}

impl StoreError {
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
        // sqlx reports SQLite's extended result code; its low byte is the primary code.
        let primary = e
            .as_database_error()
            .and_then(|d| d.code())
            .and_then(|c| c.parse::<i32>().ok())
            .map(|c| c & 0xff);
        match primary {
            Some(SQLITE_FULL) => StoreError::Full(e.to_string()),
            Some(SQLITE_READONLY) => StoreError::ReadOnly(e.to_string()),
            _ => StoreError::Backend(e.to_string()),
        }
    }
}

impl From<crate::codec::CodecError> for StoreError {
    fn from(e: crate::codec::CodecError) -> Self {
        StoreError::Backend(e.to_string())
    }
}

pub type StoreResult<T> = Result<T, StoreError>;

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

/// The aggregate traits, to call a [`MapStore`]'s methods.
pub mod prelude {
    pub use super::{
        CatalogStore as _, IngestStore as _, JobStore as _, KeyframeStore as _, LifelongStore as _,
        MapStore, MergeStore as _, VocabularyStore as _,
    };
}
