//! `/docs/`: the interactive API page (Swagger UI, embedded in the binary) over the checked-in
//! `/openapi.yaml`. Public, like the spec: it holds no data, and its "Try it out" requests carry
//! the token the user types into "Authorize" (kept in the tab's local storage).

use std::sync::{Arc, LazyLock};

use axum::extract::Path;
use axum::http::header::{
    CACHE_CONTROL, CONTENT_ENCODING, CONTENT_SECURITY_POLICY, CONTENT_TYPE, LOCATION,
    X_CONTENT_TYPE_OPTIONS,
};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use utoipa_swagger_ui::Config;

use super::error::ApiError;

/// Swagger UI styles itself inline and draws icons as data: URIs; everything else is same-origin.
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; \
    img-src 'self' data:; font-src 'self' data:; connect-src 'self'; form-action 'self'; \
    base-uri 'none'; frame-ancestors 'none'";

static CONFIG: LazyLock<Arc<Config<'static>>> = LazyLock::new(|| {
    Arc::new(
        Config::new(["/openapi.yaml"])
            .try_it_out_enabled(true)
            .persist_authorization(true)
            .display_operation_id(true)
            // No badge fetched from validator.swagger.io: the page works offline.
            .validator_url("none"),
    )
});

/// `/docs`: the page lives at `/docs/` (its assets are relative to it).
pub async fn redirect() -> Response {
    (StatusCode::PERMANENT_REDIRECT, [(LOCATION, "/docs/")]).into_response()
}

/// `/docs/`: the page.
pub async fn index() -> Response {
    file("index.html")
}

/// `/docs/{file}`: its scripts and styles.
pub async fn asset(Path(name): Path<String>) -> Response {
    file(&name)
}

fn file(name: &str) -> Response {
    match utoipa_swagger_ui::serve(name, CONFIG.clone()) {
        Ok(Some(file)) => {
            let mut response = (
                [
                    (CONTENT_TYPE, file.content_type),
                    (CONTENT_SECURITY_POLICY, CSP.to_owned()),
                    (X_CONTENT_TYPE_OPTIONS, "nosniff".to_owned()),
                    (CACHE_CONTROL, "no-cache".to_owned()),
                ],
                file.bytes.into_owned(),
            )
                .into_response();
            if file.gzpipped {
                response.headers_mut().insert(CONTENT_ENCODING, HeaderValue::from_static("gzip"));
            }
            response
        }
        Ok(None) => {
            ApiError::new(StatusCode::NOT_FOUND, "route_not_found", "no such file").into_response()
        }
        Err(error) => {
            tracing::error!(%error, "the API page could not be rendered");
            ApiError::internal("the API page could not be rendered").into_response()
        }
    }
}
