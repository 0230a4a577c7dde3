//! The dashboard: its static pages (public: they hold no data) and the two read-model routes
//! they call with the viewer's token.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::header::{
    CACHE_CONTROL, CONTENT_SECURITY_POLICY, CONTENT_TYPE, X_CONTENT_TYPE_OPTIONS,
};
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::error::ApiResult;
use super::extract::parse_id;
use crate::auth::policy::Role;
use crate::auth::{Caller, unix_now};
use crate::dashboard::assets::{self, Asset, CONTENT_SECURITY_POLICY as CSP};
use crate::dashboard::{self, Fleet, MapPage};
use crate::model::MapId;

fn serve(asset: Asset) -> Response {
    (
        [
            (CONTENT_TYPE, asset.content_type),
            (CONTENT_SECURITY_POLICY, CSP),
            (X_CONTENT_TYPE_OPTIONS, "nosniff"),
            (CACHE_CONTROL, "no-cache"),
        ],
        asset.body,
    )
        .into_response()
}

/// `/dashboard`, `/dashboard/maps/{map}`, `/dashboard/maps/{map}/jobs/{job}`: the page shell.
pub async fn page() -> Response {
    serve(assets::SHELL)
}

pub async fn script() -> Response {
    serve(assets::SCRIPT)
}

pub async fn style() -> Response {
    serve(assets::STYLE)
}

/// `GET /v1/dashboard`: the maps the caller may see, with sizes and recent success.
pub async fn fleet(State(state): State<AppState>, caller: Caller) -> ApiResult<Json<Fleet>> {
    let sees = |m: MapId| caller.role == Role::Admin || caller.scope.sees(m);
    Ok(Json(dashboard::fleet(state.dashboard.as_ref(), unix_now(), sees).await?))
}

/// `GET /v1/maps/{map}/dashboard`: what the map's page draws besides `/stats`.
pub async fn map_page(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<MapPage>> {
    let map: MapId = parse_id(&raw, "map")?;
    Ok(Json(dashboard::map_page(state.dashboard.as_ref(), map, unix_now()).await?))
}
