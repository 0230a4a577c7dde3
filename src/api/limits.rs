//! Time limits, caps and overload answers: what keeps slow, idle or too many clients from
//! stopping the others being served.
//!
//! - [`Limits`]: every setting (connection-level ones are applied by `crate::server`).
//! - [`deadline`]: the per-route handler time limit. The handler runs as its own task, so a
//!   timed-out write still finishes whole (engine and store stay in step; a retry is idempotent)
//!   and a timed-out relocalization keeps its CPU slot until its RANSAC ends; the client gets
//!   `503 timeout` with `Retry-After` at the limit.
//! - [`RelocAdmission`]: relocalizations run on at most `slots` threads with at most `queue`
//!   waiting; beyond that, or after waiting `queue_wait`, a robot gets `503 overloaded` with
//!   `Retry-After` at once instead of seconds of queueing.

use std::time::Duration;

use axum::extract::{MatchedPath, Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tokio::sync::{Semaphore, SemaphorePermit};

use super::AppState;
use super::error::ApiError;

/// Every time limit and cap of serving (flags and environment in `src/main.rs`, README's table).
#[derive(Debug, Clone)]
pub struct Limits {
    /// A request's headers must arrive within this, counted from the connection's first byte
    /// wait — its opening or the end of the previous response — so it also closes idle
    /// keep-alive connections (Apache's `KeepAliveTimeout` default is 5 s too).
    pub header_timeout: Duration,
    /// The longest the request body may stall (no bytes) before `408 body_timeout`.
    pub body_timeout: Duration,
    /// Handler time limit of `relocalize` and `retrieve` (a robot waits on these).
    pub reloc_timeout: Duration,
    /// Handler time limit of keyframe uploads and vocabulary imports (large bodies, the
    /// novelty gate, one write transaction).
    pub upload_timeout: Duration,
    /// Handler time limit of every other route.
    pub request_timeout: Duration,
    /// Open connections at most (further ones wait in the kernel's backlog); lowered at start
    /// to stay below the file-descriptor limit.
    pub max_connections: usize,
    /// Relocalizations computing at once (0: one per core).
    pub reloc_slots: usize,
    /// Relocalizations waiting for a slot at most; beyond, `503 overloaded`.
    pub reloc_queue: usize,
    /// The longest a relocalization waits for a slot before `503 overloaded`.
    pub reloc_queue_wait: Duration,
    /// Keypoints per relocalize / retrieve query and per uploaded keyframe (`422
    /// too_many_keypoints` beyond).
    pub max_keypoints: usize,
    /// On SIGTERM: how long in-flight requests and a running job may take to finish before
    /// connections are closed and the job is left for the next start.
    pub shutdown_grace: Duration,
}

/// ORB-SLAM extracts 1 000–2 000 features a frame (OpenCV's ORB 500 by default); 10 000 leaves
/// room for high-resolution cameras while bounding a query's matching cost.
pub const DEFAULT_MAX_KEYPOINTS: usize = 10_000;

impl Default for Limits {
    fn default() -> Self {
        Limits {
            header_timeout: Duration::from_secs(5),
            body_timeout: Duration::from_secs(10),
            reloc_timeout: Duration::from_secs(5),
            upload_timeout: Duration::from_secs(120),
            request_timeout: Duration::from_secs(30),
            max_connections: 1024,
            reloc_slots: 0,
            reloc_queue: 32,
            reloc_queue_wait: Duration::from_secs(1),
            max_keypoints: DEFAULT_MAX_KEYPOINTS,
            shutdown_grace: Duration::from_secs(10),
        }
    }
}

impl Limits {
    /// The handler time limit of a route (`route` as matched, in OpenAPI path syntax).
    pub fn handler_timeout(&self, method: &Method, route: &str) -> Duration {
        match (method, route) {
            (&Method::POST, "/v1/maps/{map}/relocalize" | "/v1/maps/{map}/retrieve") => {
                self.reloc_timeout
            }
            (&Method::POST, "/v1/maps/{map}/sessions/{session}/keyframes")
            | (&Method::PUT, "/v1/maps/{map}/vocabulary") => self.upload_timeout,
            _ => self.request_timeout,
        }
    }
}

/// Seconds a client should wait before retrying after a `503`.
pub const RETRY_AFTER_SECONDS: u64 = 1;

/// `503 overloaded` with `Retry-After`.
pub fn overloaded(message: impl Into<String>) -> ApiError {
    ApiError::unavailable("overloaded", message, RETRY_AFTER_SECONDS)
}

/// Middleware: the route's handler time limit (see the module doc).
pub async fn deadline(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().map(|p| p.as_str().to_owned());
    let limit = state.config.limits.handler_timeout(req.method(), route.as_deref().unwrap_or(""));
    let guard = state.inflight.enter();
    let handler = tokio::spawn(async move {
        let res = next.run(req).await;
        drop(guard);
        res
    });
    match tokio::time::timeout(limit, handler).await {
        Ok(Ok(res)) => res,
        Ok(Err(e)) => {
            tracing::error!(error = %e, "handler task failed");
            ApiError::internal("the server hit an internal error").into_response()
        }
        Err(_) => {
            tracing::warn!(?route, ?limit, "handler time limit reached");
            let message = format!(
                "not answered within the time limit of {:.1} s; a write under way completes or \
                 rolls back whole (retrying a batch is idempotent)",
                limit.as_secs_f64()
            );
            ApiError::unavailable("timeout", message, RETRY_AFTER_SECONDS).into_response()
        }
    }
}

/// The bounded relocalization queue (see the module doc).
#[derive(Debug)]
pub struct RelocAdmission {
    computing: Semaphore,
    admitted: Semaphore,
    queue_wait: Duration,
    slots: usize,
    queue: usize,
}

/// A relocalization's right to compute; frees its slot and queue place when dropped.
pub struct RelocSlot<'a> {
    _computing: SemaphorePermit<'a>,
    _admitted: SemaphorePermit<'a>,
}

impl RelocAdmission {
    pub fn new(slots: usize, queue: usize, queue_wait: Duration) -> RelocAdmission {
        let slots = slots.max(1);
        RelocAdmission {
            computing: Semaphore::new(slots),
            admitted: Semaphore::new(slots + queue),
            queue_wait,
            slots,
            queue,
        }
    }

    /// From [`Limits`]: `reloc_slots` 0 means one per core.
    pub fn from_limits(limits: &Limits) -> RelocAdmission {
        let slots = match limits.reloc_slots {
            0 => std::thread::available_parallelism().map_or(2, |n| n.get()),
            n => n,
        };
        RelocAdmission::new(slots, limits.reloc_queue, limits.reloc_queue_wait)
    }

    /// Relocalizations computing and waiting now.
    pub fn load(&self) -> (usize, usize) {
        let computing = self.slots - self.computing.available_permits();
        let admitted = self.slots + self.queue - self.admitted.available_permits();
        (computing, admitted.saturating_sub(computing))
    }

    /// A place in the queue at once, then a slot within `queue_wait`; otherwise `503
    /// overloaded`.
    pub async fn admit(&self) -> Result<RelocSlot<'_>, ApiError> {
        let admitted = self.admitted.try_acquire().map_err(|_| {
            overloaded(format!(
                "{} relocalizations are computing and {} waiting; retry shortly",
                self.slots, self.queue
            ))
        })?;
        match tokio::time::timeout(self.queue_wait, self.computing.acquire()).await {
            Ok(Ok(computing)) => Ok(RelocSlot { _computing: computing, _admitted: admitted }),
            Ok(Err(_)) => Err(ApiError::internal("the relocalization queue is closed")),
            Err(_) => Err(overloaded(format!(
                "no relocalization slot freed within {:.1} s; retry shortly",
                self.queue_wait.as_secs_f64()
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_full_queue_answers_overloaded_at_once_with_retry_after() {
        let admission = RelocAdmission::new(1, 1, Duration::from_secs(60));
        let first = admission.admit().await.map_err(|_| ()).expect("a free slot");
        // The second waits in the queue (its place taken, no slot yet); the third finds it full.
        let waiting = admission.admit();
        tokio::pin!(waiting);
        assert!(futures_poll_once(waiting.as_mut()).await.is_none(), "the second waits");
        let started = std::time::Instant::now();
        let Err(e) = admission.admit().await else { panic!("the third must be refused") };
        assert!(started.elapsed() < Duration::from_secs(30), "refused without waiting");
        let res = e.into_response();
        assert_eq!(res.status(), axum::http::StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(res.headers()[axum::http::header::RETRY_AFTER], "1");
        drop(first);
        assert!(waiting.await.is_ok(), "the queued one gets the freed slot");
    }

    #[tokio::test(start_paused = true)]
    async fn waiting_longer_than_the_queue_wait_is_overloaded() {
        let admission = RelocAdmission::new(1, 4, Duration::from_millis(200));
        let _busy = admission.admit().await.map_err(|_| ()).expect("a free slot");
        let Err(e) = admission.admit().await else { panic!("no slot within the wait") };
        assert_eq!((e.status.as_u16(), e.code), (503, "overloaded"));
    }

    #[test]
    fn routes_get_their_own_time_limits() {
        let l = Limits::default();
        let t = |m: Method, r: &str| l.handler_timeout(&m, r);
        assert_eq!(t(Method::POST, "/v1/maps/{map}/relocalize"), l.reloc_timeout);
        assert_eq!(
            t(Method::POST, "/v1/maps/{map}/sessions/{session}/keyframes"),
            l.upload_timeout
        );
        assert_eq!(t(Method::PUT, "/v1/maps/{map}/vocabulary"), l.upload_timeout);
        assert_eq!(t(Method::GET, "/v1/maps/{map}/vocabulary"), l.request_timeout);
        assert_eq!(t(Method::GET, ""), l.request_timeout);
    }

    /// Poll a future once: `Some` if it finished.
    async fn futures_poll_once<F: std::future::Future + Unpin>(f: F) -> Option<F::Output> {
        let mut f = f;
        std::future::poll_fn(|cx| {
            std::task::Poll::Ready(match std::pin::Pin::new(&mut f).poll(cx) {
                std::task::Poll::Ready(v) => Some(v),
                std::task::Poll::Pending => None,
            })
        })
        .await
    }
}
