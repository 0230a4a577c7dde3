//! The use cases, between the HTTP adapter (`api`) and the store + in-memory index: what the
//! server does, callable and testable without HTTP.
//!
//! Each use case loads what it needs from the store and the in-memory index, runs the pure
//! pipeline off the reactor, writes through the store (one transaction per write) and updates
//! the in-memory index after the commit. Handlers parse and validate the wire form, call one function here and map
//! its result to a DTO; reads that are one store call (a map, a session) call the store
//! directly.
//!
//! ```text
//! create map:  store: map row ─► generic vocabulary adopted (unless off)
//! ingest:      validated batch ─► BoW ─► novelty gate ─► store: insert ─► index ─► cull ─► training due?
//! relocalize:  query ─► retrieval (in-memory index) ─► load candidates (cache, store) ─► reloc pipeline ─► log attempt
//! retrieve:    descriptors ─► BoW ─► inverted index (flat and grouped by covisibility)
//! cull:        policy ─► store: plan + apply in one transaction ─► indexes: drop culled keyframes
//! merge:       sessions checked ─► merge job queued (`tasks::merge`)
//! ```

pub mod admission;
pub mod cull;
pub mod ingest;
pub mod maps;
pub mod merge;
pub mod novelty;
pub mod relocalize;
pub mod retrieve;
pub mod stats;
pub mod vocabulary;

use std::sync::Arc;

pub use admission::{RelocAdmission, RelocSlot};

use crate::indexes::{IndexError, Indexes};
use crate::reloc::Relocalizer;
use crate::store::{MapStore, StoreError};
use crate::tasks::TaskQueue;

/// What the use cases work on.
#[derive(Clone)]
pub struct App {
    pub store: Arc<dyn MapStore>,
    /// Per map, the in-memory vocabulary, inverted index, covisibility graph and keyframe cache.
    pub indexes: Arc<Indexes>,
    pub tasks: TaskQueue,
    pub relocalizer: Arc<Relocalizer>,
    /// Relocalizations computing at once and waiting (bounded).
    pub admission: Arc<RelocAdmission>,
    /// Maps without a vocabulary and with at most this many keyframes are relocalized by
    /// verifying every keyframe (0: off; see `api::ApiConfig::verify_all_max_keyframes`).
    pub verify_all_max_keyframes: usize,
}

/// Why a use case did not complete. Nothing it was asked to write is half-stored.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The in-memory index failed (a bug of this process; the store holds everything).
    #[error(transparent)]
    Index(#[from] IndexError),
    /// Retrieval, relocalization and merges need the map's vocabulary.
    #[error("the map has no vocabulary yet")]
    VocabularyMissing,
    /// A request the use case refuses; `code` names the rule.
    #[error("{message}")]
    Invalid { code: &'static str, message: String },
    /// Input that does not decode (an image that is not one).
    #[error("{message}")]
    Malformed { code: &'static str, message: String },
    /// No capacity now: the same request may succeed after `retry_after` seconds.
    #[error("{message}")]
    Overloaded { message: String, retry_after: u64 },
    /// A worker thread could not start, panicked or was cancelled.
    #[error("{0}")]
    Worker(String),
}

impl ServiceError {
    pub fn invalid(code: &'static str, message: impl Into<String>) -> ServiceError {
        ServiceError::Invalid { code, message: message.into() }
    }

    fn worker(what: &str, e: impl std::fmt::Display) -> ServiceError {
        ServiceError::Worker(format!("{what} failed: {e}"))
    }
}

pub type ServiceResult<T> = Result<T, ServiceError>;

/// Run CPU work on tokio's blocking pool (relocalization's: it competes for the cores first).
async fn blocking<T: Send + 'static>(
    what: &'static str,
    work: impl FnOnce() -> ServiceResult<T> + Send + 'static,
) -> ServiceResult<T> {
    tokio::task::spawn_blocking(work).await.map_err(|e| ServiceError::worker(what, e))?
}

/// Run CPU work on a low-priority background thread (uploads' and jobs').
async fn background<T: Send + 'static>(
    what: &'static str,
    work: impl FnOnce() -> ServiceResult<T> + Send + 'static,
) -> ServiceResult<T> {
    crate::background::spawn(work).await.map_err(|e| ServiceError::worker(what, e))?
}
