//! The HTTP adapter: routes of `../shared/API.md`, thin handlers that parse, validate, call the
//! domain and map errors. State lives in one place, [`AppState`].

pub mod access;
mod dashboard;
mod docs;
/// The wire schema: the `lifemap-wire` crate (`crates/wire`), shared with the Rust client.
pub use lifemap_wire as dto;
pub mod error;
mod export;
pub mod extract;
mod handlers;
pub mod limits;
mod merge;
pub mod metrics;
pub mod observe;
mod relocalize;
mod upkeep;
pub mod validate;

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{HeaderName, Request, StatusCode};
use axum::routing::{get, post};
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::RequestBodyTimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::store::health::StorageHealth;
pub use error::{ApiError, ApiResult};
pub use limits::Limits;

/// Server settings the handlers need.
#[derive(Debug, Clone)]
pub struct ApiConfig {
    /// Largest accepted request body in bytes (413 beyond).
    pub body_limit: usize,
    /// Most keyframes in one upload batch.
    pub max_batch: usize,
    /// Largest accepted text vocabulary (ORB-SLAM's ORBvoc.txt is ~145 MB).
    pub vocabulary_limit: usize,
    /// Time limits, connection cap, relocalization queue, keypoint cap, shutdown grace.
    pub limits: Limits,
    /// Tokens, `LIFEMAP_ADMIN_TOKEN`, public metrics, rate limits.
    pub auth: crate::auth::AuthConfig,
    /// Maps without a vocabulary and with at most this many keyframes are relocalized by
    /// verifying every keyframe in the map frame (no retrieval); larger ones answer 409
    /// `vocabulary_missing`. Maps with a vocabulary always use retrieval, which
    /// `lifemap bench small-maps` measured cheaper at every size. 0 (the default): off.
    pub verify_all_max_keyframes: usize,
    /// New maps (and maps without any vocabulary, at start) adopt the generic vocabulary
    /// lifemap ships until they have their own, so they answer from their first keyframe. On
    /// by default; off, such maps answer 409 `vocabulary_missing` until trained.
    pub generic_vocabulary: bool,
    /// Sees every routed response (the tests check them against the spec); none by default.
    pub observer: observe::Observer,
}

/// Default of [`ApiConfig::verify_all_max_keyframes`]: off, because the exhaustive search is not
/// yet precise enough (2 wrong of 38 localized on the small preset's aliased warehouse, where
/// retrieval gives none: docs/BENCHMARKS.md). 150 keyframes is its latency cap (≈ 58 ms CPU p50
/// at 1000 features) for those who enable it.
pub const DEFAULT_VERIFY_ALL_MAX_KEYFRAMES: usize = 0;

impl Default for ApiConfig {
    fn default() -> Self {
        ApiConfig {
            body_limit: 16 * 1024 * 1024,
            max_batch: 1000,
            vocabulary_limit: 256 * 1024 * 1024,
            limits: Limits::default(),
            auth: crate::auth::AuthConfig::default(),
            verify_all_max_keyframes: DEFAULT_VERIFY_ALL_MAX_KEYFRAMES,
            generic_vocabulary: true,
            observer: observe::Observer::default(),
        }
    }
}

#[derive(Clone)]
pub struct AppState {
    /// The use cases and what they work on: the store, the in-memory index, the job queue, the
    /// relocalizer and its admission queue.
    pub app: crate::service::App,
    /// Tokens, session owners and the audit log (the same database).
    pub access: Arc<dyn crate::store::access::AccessStore>,
    /// The dashboard's read side (the same database).
    pub dashboard: Arc<dyn crate::store::dashboard::DashboardStore>,
    /// Resolves bearer tokens to callers; the per-token rate limits.
    pub auth: Arc<crate::auth::Authenticator>,
    /// Whether the store refuses writes (disk full, read-only); `/readyz` reports it.
    pub health: Arc<StorageHealth>,
    pub config: Arc<ApiConfig>,
    /// Handler tasks still running, so shutdown can wait for them.
    pub inflight: Arc<crate::shutdown::InFlight>,
    /// Request latency histograms for `/metrics`.
    pub metrics: Arc<metrics::RequestMetrics>,
}

/// The checked-in OpenAPI description, served verbatim at `/openapi.yaml`.
pub const OPENAPI_YAML: &str = include_str!("../../openapi/openapi.yaml");

/// Every route the server answers, as `(method, path)` in OpenAPI path syntax. The router is built
/// from the same handlers; a test checks this list against `openapi/openapi.yaml` both ways.
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/healthz"),
    ("get", "/readyz"),
    ("get", "/openapi.yaml"),
    ("get", "/docs"),
    ("get", "/docs/"),
    ("get", "/docs/{file}"),
    ("get", "/metrics"),
    ("post", "/v1/maps"),
    ("get", "/v1/maps"),
    ("get", "/v1/maps/{map}"),
    ("delete", "/v1/maps/{map}"),
    ("get", "/v1/maps/{map}/stats"),
    ("get", "/v1/maps/{map}/settings"),
    ("put", "/v1/maps/{map}/settings"),
    ("post", "/v1/maps/{map}/cull"),
    ("post", "/v1/maps/{map}/merge"),
    ("post", "/v1/maps/{map}/sessions"),
    ("get", "/v1/maps/{map}/sessions"),
    ("get", "/v1/maps/{map}/sessions/{session}"),
    ("post", "/v1/maps/{map}/sessions/{session}/close"),
    ("post", "/v1/maps/{map}/sessions/{session}/keyframes"),
    ("get", "/v1/maps/{map}/sessions/{session}/trajectory"),
    ("get", "/v1/maps/{map}/keyframes/{keyframe}"),
    ("get", "/v1/maps/{map}/vocabulary"),
    ("put", "/v1/maps/{map}/vocabulary"),
    ("post", "/v1/maps/{map}/vocabulary/train"),
    ("get", "/v1/maps/{map}/vocabulary/export"),
    ("post", "/v1/maps/{map}/retrieve"),
    ("get", "/v1/jobs/{job}"),
    ("post", "/v1/maps/{map}/relocalize"),
    ("post", "/v1/tokens"),
    ("get", "/v1/tokens"),
    ("delete", "/v1/tokens/{token}"),
    ("get", "/v1/audit"),
    ("get", "/v1/dashboard"),
    ("get", "/v1/maps/{map}/dashboard"),
    ("get", "/dashboard"),
    ("get", "/dashboard/app.js"),
    ("get", "/dashboard/app.css"),
    ("get", "/dashboard/maps/{map}"),
    ("get", "/dashboard/maps/{map}/jobs/{job}"),
    ("get", "/v1/maps/{map}/export/points.ply"),
    ("get", "/v1/maps/{map}/export/trajectories.tum"),
    ("get", "/v1/maps/{map}/export/floorplan.geojson"),
    ("get", "/v1/maps/{map}/export/posegraph.g2o"),
    ("get", "/v1/maps/{map}/export/kapture.tar"),
    ("post", "/v1/admin/backup"),
];

const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

pub fn router(state: AppState) -> Router {
    use handlers::*;
    let body_timeout = state.config.limits.body_timeout;
    let api = Router::new()
        .route("/maps", post(create_map).get(list_maps))
        .route("/maps/{map}", get(get_map).delete(delete_map))
        .route("/maps/{map}/stats", get(upkeep::map_stats))
        .route("/maps/{map}/settings", get(upkeep::get_settings).put(upkeep::put_settings))
        .route("/maps/{map}/cull", post(upkeep::cull))
        .route("/maps/{map}/merge", post(merge::merge))
        .route("/maps/{map}/sessions", post(create_session).get(list_sessions))
        .route("/maps/{map}/sessions/{session}", get(get_session))
        .route("/maps/{map}/sessions/{session}/close", post(close_session))
        .route("/maps/{map}/sessions/{session}/keyframes", post(upload_keyframes))
        .route("/maps/{map}/sessions/{session}/trajectory", get(trajectory))
        .route("/maps/{map}/keyframes/{keyframe}", get(get_keyframe))
        .route("/maps/{map}/vocabulary", get(get_vocabulary).put(import_vocabulary))
        .route("/maps/{map}/vocabulary/train", post(train_vocabulary))
        .route("/maps/{map}/vocabulary/export", get(export_vocabulary))
        .route("/maps/{map}/retrieve", post(retrieve))
        .route("/maps/{map}/relocalize", post(relocalize::relocalize))
        .route("/jobs/{job}", get(get_job))
        .route("/tokens", post(access::create_token).get(access::list_tokens))
        .route("/tokens/{token}", axum::routing::delete(access::revoke_token))
        .route("/audit", get(access::audit_log))
        .route("/dashboard", get(dashboard::fleet))
        .route("/maps/{map}/dashboard", get(dashboard::map_page))
        .route("/maps/{map}/export/points.ply", get(export::points))
        .route("/maps/{map}/export/trajectories.tum", get(export::trajectories))
        .route("/maps/{map}/export/floorplan.geojson", get(export::floorplan))
        .route("/maps/{map}/export/posegraph.g2o", get(export::posegraph))
        .route("/maps/{map}/export/kapture.tar", get(export::kapture))
        .route("/admin/backup", post(export::backup));
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/openapi.yaml", get(openapi))
        .route("/docs", get(docs::redirect))
        .route("/docs/", get(docs::index))
        .route("/docs/{file}", get(docs::asset))
        .route("/metrics", get(metrics::scrape))
        .route("/dashboard", get(dashboard::page))
        .route("/dashboard/app.js", get(dashboard::script))
        .route("/dashboard/app.css", get(dashboard::style))
        .route("/dashboard/maps/{map}", get(dashboard::page))
        .route("/dashboard/maps/{map}/jobs/{job}", get(dashboard::page))
        .nest("/v1", api)
        .fallback(route_not_found)
        .method_not_allowed_fallback(method_not_allowed)
        // Innermost, so the handler time limit covers the token lookup and the audit entry is
        // written with the handler's real outcome even after a 503 timeout.
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), access::authorize))
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), limits::deadline))
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), watch_storage))
        // Layers, not route layers: 404 and 405 are observed and recorded too.
        .layer(axum::middleware::from_fn_with_state(state.clone(), observe::observe))
        .layer(axum::middleware::from_fn_with_state(state.clone(), metrics::record))
        .with_state(state)
        // Bodies are read (and limited) by `extract::WireBody`, which answers 413 with a code,
        // and 408 when the body stalls past the body timeout.
        .layer(DefaultBodyLimit::disable())
        .layer(RequestBodyTimeoutLayer::new(body_timeout))
        .layer(CatchPanicLayer::custom(|_| {
            axum::response::IntoResponse::into_response(ApiError::internal(
                "the server hit an internal error",
            ))
        }))
        .layer(PropagateRequestIdLayer::new(REQUEST_ID))
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request<_>| {
                    let id =
                        req.headers().get(&REQUEST_ID).and_then(|v| v.to_str().ok()).unwrap_or("-");
                    tracing::info_span!("request", id, method = %req.method(), uri = %req.uri())
                })
                .on_response(
                    |res: &axum::response::Response, latency: Duration, _span: &tracing::Span| {
                        tracing::info!(status = res.status().as_u16(), ?latency, "served");
                    },
                ),
        )
        .layer(SetRequestIdLayer::new(REQUEST_ID, MakeRequestUuid))
}

/// Report writes refused by a storage fault (see [`ApiError::storage`]) to the storage health.
async fn watch_storage(
    axum::extract::State(state): axum::extract::State<AppState>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    let response = next.run(request).await;
    if let Some(refused) = response.extensions().get::<error::RefusedWrite>() {
        state.health.report(refused.fault, &refused.detail);
    }
    response
}

async fn route_not_found() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "route_not_found", "no such route")
}

async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "this route does not take that method",
    )
}
