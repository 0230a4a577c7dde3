//! Time limits, caps and overload answers: what keeps slow, idle or too many clients from
//! stopping the others being served.
//!
//! - [`Limits`]: every setting (connection-level ones are applied by `crate::server`).
//! - [`deadline`]: the per-route handler time limit. The handler runs as its own task, so a
//!   timed-out write still finishes whole (in-memory index and store stay in step; a retry is idempotent)
//!   and a timed-out relocalization keeps its CPU slot until its RANSAC ends; the client gets
//!   `503 timeout` with `Retry-After` at the limit.
//! - The relocalization queue is `crate::service::RelocAdmission`; its refusal is
//!   `503 overloaded` with `Retry-After`.

use std::time::Duration;

use axum::extract::{MatchedPath, Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
