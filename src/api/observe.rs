//! A hook that sees every routed response as it leaves the router: the integration tests use it
//! to check each one against `openapi/openapi.yaml`. Off (no buffering, no cost) unless
//! [`super::ApiConfig::observer`] is set.

use std::fmt;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::Response;

/// One response: the operation that produced it and what it sent.
pub struct ObservedResponse<'a> {
    pub method: &'a Method,
    /// The route template in OpenAPI syntax (`/v1/maps/{map}`), `None` when no route matched.
    pub route: Option<&'a str>,
    pub status: StatusCode,
    pub content_type: Option<&'a str>,
    pub body: &'a [u8],
}

/// Receives every response the router sends while it is installed.
pub trait ResponseObserver: Send + Sync {
    fn observe(&self, response: &ObservedResponse<'_>);
}

/// The installed observer, if any (a newtype so `ApiConfig` stays `Debug`).
#[derive(Clone, Default)]
pub struct Observer(pub Option<Arc<dyn ResponseObserver>>);

impl fmt::Debug for Observer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(if self.0.is_some() { "Observer(installed)" } else { "Observer(none)" })
    }
}

/// Buffers the body of each response (only when an observer is installed), shows it to the
/// observer and sends it on unchanged.
pub async fn observe(State(state): State<super::AppState>, req: Request, next: Next) -> Response {
    let Some(observer) = state.config.observer.0.clone() else {
        return next.run(req).await;
    };
    let method = req.method().clone();
    let route = req.extensions().get::<MatchedPath>().map(|p| p.as_str().to_owned());
    let response = next.run(req).await;
    let (parts, body) = response.into_parts();
    let bytes = match axum::body::to_bytes(body, usize::MAX).await {
        Ok(bytes) => bytes,
        Err(error) => {
            tracing::warn!(%error, "observer: the response body failed");
            return Response::from_parts(parts, Body::empty());
        }
    };
    let content_type = parts.headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok());
    observer.observe(&ObservedResponse {
        method: &method,
        route: route.as_deref(),
        status: parts.status,
        content_type,
        body: &bytes,
    });
    Response::from_parts(parts, Body::from(bytes))
}
