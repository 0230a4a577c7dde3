//! Access control over HTTP: [`RULES`] names the permission of every route; [`authorize`] (a
//! route layer over the whole router) resolves the caller from `Authorization: Bearer`, applies
//! its rate limit and the rule, hands the handler a [`Caller`], and records operator and admin
//! writes in the audit log with their outcome. A route missing from `RULES` is refused to everyone
//! (and a test fails), so a forgotten check cannot open a route.
//!
//! Order of the checks: 401 (no valid token) → 429 (the token's bucket is empty) → 403 (role or
//! scope, decided without looking the map up) → robots' own-session check → the handler.

use axum::Json;
use axum::extract::{FromRequestParts, MatchedPath, Path, Query, RawPathParams, Request, State};
use axum::http::header::{AUTHORIZATION, CONTENT_TYPE, WWW_AUTHENTICATE};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::AppState;
use super::error::{ApiError, ApiResult};
use super::extract::{JSON, decode_json, parse_id, read_limited};
use super::validate;
use crate::auth::policy::{Decision, Permission, Role, Scope, Target, canonical_map_id, decide};
use crate::auth::secret::Secret;
use crate::auth::{Caller, Rejected, unix_now};
use crate::model::{MapId, SessionId};
use crate::store::access::{AuditEntry, AuditRecord, NewToken, TokenInfo};
use crate::tasks::parse_job_ref;

/// Where a route names its map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapIn {
    None,
    /// The `{map}` path segment.
    Path,
    /// The map part of the `{job}` path segment (`<map>-<n>`).
    Job,
}

/// The permission one route needs.
#[derive(Debug, Clone, Copy)]
pub struct Rule {
    pub method: &'static str,
    pub path: &'static str,
    pub permission: Permission,
    pub map: MapIn,
}

const fn rule(method: &'static str, path: &'static str, permission: Permission) -> Rule {
    Rule { method, path, permission, map: MapIn::None }
}

const fn on_map(method: &'static str, path: &'static str, permission: Permission) -> Rule {
    Rule { method, path, permission, map: MapIn::Path }
}

/// Every route's permission (`ROUTES` and this table are equal; tested).
pub const RULES: &[Rule] = {
    use Permission as P;
    &[
        rule("get", "/healthz", P::Public),
        rule("get", "/readyz", P::Public),
        rule("get", "/openapi.yaml", P::Public),
        rule("get", "/docs", P::Public),
        rule("get", "/docs/", P::Public),
        rule("get", "/docs/{file}", P::Public),
        rule("get", "/metrics", P::Metrics),
        rule("post", "/v1/maps", P::CreateMap),
        rule("get", "/v1/maps", P::ListMaps),
        on_map("get", "/v1/maps/{map}", P::Read),
        on_map("delete", "/v1/maps/{map}", P::Manage),
        on_map("get", "/v1/maps/{map}/dashboard", P::Read),
        rule("get", "/v1/dashboard", P::ListMaps),
        rule("get", "/dashboard", P::Public),
        rule("get", "/dashboard/app.js", P::Public),
        rule("get", "/dashboard/app.css", P::Public),
        rule("get", "/dashboard/maps/{map}", P::Public),
        rule("get", "/dashboard/maps/{map}/jobs/{job}", P::Public),
        on_map("get", "/v1/maps/{map}/stats", P::Read),
        on_map("get", "/v1/maps/{map}/settings", P::Read),
        on_map("put", "/v1/maps/{map}/settings", P::Manage),
        on_map("post", "/v1/maps/{map}/cull", P::Manage),
        on_map("post", "/v1/maps/{map}/merge", P::Manage),
        on_map("post", "/v1/maps/{map}/sessions", P::CreateSession),
        on_map("get", "/v1/maps/{map}/sessions", P::Read),
        on_map("get", "/v1/maps/{map}/sessions/{session}", P::Read),
        on_map("post", "/v1/maps/{map}/sessions/{session}/close", P::Manage),
        on_map("post", "/v1/maps/{map}/sessions/{session}/keyframes", P::Upload),
        on_map("get", "/v1/maps/{map}/sessions/{session}/trajectory", P::Read),
        on_map("get", "/v1/maps/{map}/keyframes/{keyframe}", P::Read),
        on_map("get", "/v1/maps/{map}/vocabulary", P::Read),
        on_map("put", "/v1/maps/{map}/vocabulary", P::Manage),
        on_map("post", "/v1/maps/{map}/vocabulary/train", P::Manage),
        on_map("get", "/v1/maps/{map}/vocabulary/export", P::Read),
        on_map("post", "/v1/maps/{map}/retrieve", P::Relocalize),
        Rule { method: "get", path: "/v1/jobs/{job}", permission: P::Read, map: MapIn::Job },
        on_map("post", "/v1/maps/{map}/relocalize", P::Relocalize),
        rule("post", "/v1/tokens", P::Admin),
        rule("get", "/v1/tokens", P::Admin),
        rule("delete", "/v1/tokens/{token}", P::Admin),
        rule("get", "/v1/audit", P::Admin),
        on_map("get", "/v1/maps/{map}/export/points.ply", P::Read),
        on_map("get", "/v1/maps/{map}/export/trajectories.tum", P::Read),
        on_map("get", "/v1/maps/{map}/export/floorplan.geojson", P::Read),
        on_map("get", "/v1/maps/{map}/export/posegraph.g2o", P::Read),
        on_map("get", "/v1/maps/{map}/export/kapture.tar", P::Read),
        rule("post", "/v1/admin/backup", P::Admin),
    ]
};

pub fn rule_for(method: &Method, path: &str) -> Option<&'static Rule> {
    let method = if method == Method::HEAD { "get" } else { method.as_str() };
    RULES.iter().find(|r| r.path == path && r.method.eq_ignore_ascii_case(method))
}

pub fn unauthorized(message: &str) -> Response {
    let mut res =
        ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", message.to_owned()).into_response();
    res.headers_mut().insert(WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    res
}

fn forbidden() -> ApiError {
    ApiError::new(
        StatusCode::FORBIDDEN,
        "forbidden",
        "this access token may not do this (its role, or the maps it is scoped to)",
    )
}

fn rate_limited(seconds: u64) -> ApiError {
    ApiError {
        retry_after: Some(seconds),
        ..ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "rate_limited",
            format!("this access token sent too many requests; retry after {seconds} s"),
        )
    }
}

/// The token of `Authorization: Bearer <token>`: `Ok(None)` without the header, `Err` for
/// another scheme or a value that is not text.
fn bearer(headers: &HeaderMap) -> Result<Option<&str>, &'static str> {
    let Some(value) = headers.get(AUTHORIZATION) else { return Ok(None) };
    let text = value.to_str().map_err(|_| "the Authorization header is not valid text")?;
    let (scheme, token) = text.trim().split_once(' ').ok_or("use Authorization: Bearer <token>")?;
    if !scheme.eq_ignore_ascii_case("bearer") {
        return Err("use Authorization: Bearer <token>");
    }
    Ok(Some(token.trim()))
}

/// Operator and admin requests that may change data are audited (queries are not).
fn audited(method: &Method, role: Role, permission: Permission) -> bool {
    matches!(role, Role::Operator | Role::Admin)
        && !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
        && permission != Permission::Relocalize
}

fn param<'a>(params: &'a Option<RawPathParams>, name: &str) -> Option<&'a str> {
    params.as_ref()?.iter().find(|(k, _)| *k == name).map(|(_, v)| v)
}

/// The route layer of the module doc.
pub async fn authorize(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().map(|p| p.as_str().to_owned());
    let Some(rule) = route.as_deref().and_then(|r| rule_for(req.method(), r)) else {
        tracing::error!(?route, method = %req.method(), "route without an access rule: refused");
        return forbidden().into_response();
    };
    let config = state.auth.config();
    if rule.permission == Permission::Public
        || (rule.permission == Permission::Metrics && config.metrics_public)
    {
        return next.run(req).await;
    }
    let caller = match bearer(req.headers()) {
        Err(message) if config.enabled => return unauthorized(message),
        presented => match state.auth.resolve(presented.ok().flatten()).await {
            Ok(caller) => caller,
            Err(Rejected::Unauthorized(message)) => return unauthorized(message),
            Err(Rejected::Store(e)) => return ApiError::from(e).into_response(),
        },
    };
    if let Err(seconds) = state.auth.rate().check(caller.bucket()) {
        return rate_limited(seconds).into_response();
    }
    let method = req.method().clone();
    let request_id =
        req.headers().get("x-request-id").and_then(|v| v.to_str().ok()).map(str::to_owned);
    let (mut parts, body) = req.into_parts();
    let params = RawPathParams::from_request_parts(&mut parts, &state).await.ok();
    let target = match rule.map {
        MapIn::None => Target::None,
        MapIn::Path => {
            param(&params, "map").and_then(canonical_map_id).map_or(Target::Malformed, Target::Map)
        }
        MapIn::Job => param(&params, "job")
            .and_then(parse_job_ref)
            .map_or(Target::Malformed, |(map, _)| Target::Map(map)),
    };
    let checked = match decide(caller.role, &caller.scope, rule.permission, target) {
        Decision::Allow => Ok(()),
        Decision::Deny => Err(forbidden()),
        Decision::AllowOwnSession => own_session(&state, &caller, target, &params).await,
    };
    let response = match checked {
        Ok(()) => {
            parts.extensions.insert(caller.clone());
            next.run(Request::from_parts(parts, body)).await
        }
        Err(e) => e.into_response(),
    };
    if audited(&method, caller.role, rule.permission) {
        let entry = AuditEntry {
            at: unix_now(),
            token_id: caller.token,
            token_name: caller.name,
            role: caller.role,
            method: method.as_str().to_owned(),
            route: rule.path.to_owned(),
            map: match target {
                Target::Map(map) => Some(map),
                _ => None,
            },
            request_id,
            status: response.status().as_u16(),
        };
        // A 503 means the store cannot take the entry either: waiting for it would only delay
        // the answer, so the attempt goes to the log instead.
        if entry.status == 503 {
            tracing::warn!(route = rule.path, request = ?entry.request_id, "not audited: 503");
        } else if let Err(e) = state.access.append_audit(&entry).await {
            tracing::warn!(error = %e, route = rule.path, "could not record the audit entry");
        }
    }
    response
}

/// A robot uploads only into sessions its token created.
async fn own_session(
    state: &AppState,
    caller: &Caller,
    target: Target,
    params: &Option<RawPathParams>,
) -> ApiResult<()> {
    let Target::Map(map) = target else { return Err(ApiError::not_found("map")) };
    let session: SessionId = parse_id(param(params, "session").unwrap_or(""), "session")?;
    require_owner(state, caller, map, session).await
}

/// 403 unless `caller` created the session (admins and operators always pass).
pub async fn require_owner(
    state: &AppState,
    caller: &Caller,
    map: MapId,
    session: SessionId,
) -> ApiResult<()> {
    if caller.role != Role::Robot {
        return Ok(());
    }
    let owner = state.access.session_owner(map, session).await?;
    if owner.is_some() && owner == caller.token { Ok(()) } else { Err(forbidden()) }
}

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Caller, ApiError> {
        parts.extensions.get::<Caller>().cloned().ok_or_else(|| {
            tracing::error!("a handler asked for the caller of a route without access control");
            ApiError::internal("the server hit an internal error")
        })
    }
}

// --- /v1/tokens and /v1/audit

/// `"*"` or a list of map ids, as in the API.
fn scope_json(scope: &Scope) -> serde_json::Value {
    match scope {
        Scope::All => serde_json::Value::from("*"),
        Scope::Maps(maps) => maps.iter().map(|m| serde_json::Value::from(m.to_string())).collect(),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    pub role: String,
    pub maps: serde_json::Value,
    pub name: String,
    #[serde(default)]
    pub expires_at: Option<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct TokenDto {
    pub id: String,
    pub name: String,
    pub role: String,
    pub maps: serde_json::Value,
    pub created_at: f64,
    pub expires_at: Option<f64>,
    pub revoked_at: Option<f64>,
    /// `active`, `expired` or `revoked`.
    pub state: String,
}

pub use super::dto::CreatedToken;

#[derive(Debug, Serialize, Deserialize)]
pub struct TokenList {
    pub tokens: Vec<TokenDto>,
}

pub fn token_dto(t: TokenInfo) -> TokenDto {
    let state = if t.revoked_at.is_some() {
        "revoked"
    } else if t.is_live(unix_now()) {
        "active"
    } else {
        "expired"
    };
    TokenDto {
        id: t.id.to_string(),
        maps: scope_json(&t.scope),
        name: t.name,
        role: t.role.as_str().to_owned(),
        created_at: t.created_at,
        expires_at: t.expires_at,
        revoked_at: t.revoked_at,
        state: state.to_owned(),
    }
}

/// A JSON-only body (the token schema's `maps` is a string or a list, which bincode cannot say).
pub struct JsonBody<T>(pub T);

impl<T: serde::de::DeserializeOwned + Send> axum::extract::FromRequest<AppState> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, ApiError> {
        let media = req
            .headers()
            .get(CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .map(|v| v.split(';').next().unwrap_or("").trim().to_ascii_lowercase());
        if media.as_deref() != Some(JSON) {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                format!("send {JSON}"),
            ));
        }
        let bytes = read_limited(req, state.config.body_limit).await?;
        Ok(JsonBody(decode_json(&bytes)?))
    }
}

/// Check a token request: role, scope (`"*"` or canonical map ids; admins only `"*"`), name,
/// expiry in the future.
pub fn validate_token(body: &CreateToken, now: f64) -> ApiResult<(Role, Scope)> {
    let role = body.role.parse::<Role>().map_err(|m| ApiError::invalid("invalid_role", m))?;
    validate::name("name", &body.name)?;
    let bad_scope = || {
        ApiError::invalid(
            "invalid_scope",
            "maps must be \"*\" or a non-empty list of map ids such as [\"1\", \"4\"]",
        )
    };
    let scope = match &body.maps {
        serde_json::Value::String(s) if s == "*" => Scope::All,
        serde_json::Value::Array(ids) if !ids.is_empty() => Scope::Maps(
            ids.iter()
                .map(|v| v.as_str().and_then(canonical_map_id))
                .collect::<Option<_>>()
                .ok_or_else(bad_scope)?,
        ),
        _ => return Err(bad_scope()),
    };
    if role == Role::Admin && scope != Scope::All {
        return Err(ApiError::invalid("invalid_scope", "an admin token's maps must be \"*\""));
    }
    if let Some(t) = body.expires_at
        && !(t.is_finite() && t > now)
    {
        return Err(ApiError::invalid(
            "invalid_expiry",
            "expires_at must be a time in the future (unix seconds)",
        ));
    }
    Ok((role, scope))
}

pub async fn create_token(
    State(state): State<AppState>,
    JsonBody(body): JsonBody<CreateToken>,
) -> ApiResult<(StatusCode, Json<CreatedToken>)> {
    let (role, scope) = validate_token(&body, unix_now())?;
    let secret = Secret::generate().map_err(|e| {
        tracing::error!(error = %e, "the operating system's random source failed");
        ApiError::internal("could not generate a token")
    })?;
    let new =
        NewToken { name: body.name, role, scope, expires_at: body.expires_at, hash: secret.hash() };
    let t = state.access.create_token(&new).await?;
    let created = CreatedToken {
        id: t.id.to_string(),
        token: secret.expose().to_owned(),
        role: t.role.as_str().to_owned(),
        maps: scope_json(&t.scope),
        name: t.name,
        expires_at: t.expires_at,
        created_at: t.created_at,
    };
    Ok((StatusCode::CREATED, Json(created)))
}

pub async fn list_tokens(State(state): State<AppState>) -> ApiResult<Json<TokenList>> {
    let tokens = state.access.list_tokens().await?;
    Ok(Json(TokenList { tokens: tokens.into_iter().map(token_dto).collect() }))
}

pub async fn revoke_token(
    State(state): State<AppState>,
    Path(token): Path<String>,
) -> ApiResult<StatusCode> {
    let id = canonical_map_id(&token).ok_or_else(|| ApiError::not_found("token"))?.0;
    state.access.revoke_token(id, unix_now()).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Entries per audit page by default, and at most.
const AUDIT_PAGE: u32 = 100;
const AUDIT_PAGE_MAX: u32 = 1000;

#[derive(Debug, Deserialize)]
pub struct AuditQuery {
    pub limit: Option<u32>,
    pub before: Option<i64>,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct AuditDto {
    pub id: String,
    pub at: f64,
    /// The token's id; `null` for `LIFEMAP_ADMIN_TOKEN`.
    pub token: Option<String>,
    pub token_name: String,
    pub role: String,
    pub method: String,
    pub route: String,
    pub map: Option<String>,
    pub request_id: Option<String>,
    pub status: u16,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct AuditPage {
    pub entries: Vec<AuditDto>,
    /// Pass as `before` for the next (older) page; absent on the last page.
    pub next_before: Option<String>,
}

fn audit_dto(r: AuditRecord) -> AuditDto {
    let e = r.entry;
    AuditDto {
        id: r.id.to_string(),
        at: e.at,
        token: e.token_id.map(|t| t.to_string()),
        token_name: e.token_name,
        role: e.role.as_str().to_owned(),
        method: e.method,
        route: e.route,
        map: e.map.map(|m| m.to_string()),
        request_id: e.request_id,
        status: e.status,
    }
}

pub async fn audit_log(
    State(state): State<AppState>,
    query: Result<Query<AuditQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Json<AuditPage>> {
    let Query(q) = query.map_err(|e| {
        ApiError::bad_request("invalid_query", format!("limit and before must be integers: {e}"))
    })?;
    let limit = q.limit.unwrap_or(AUDIT_PAGE);
    if !(1..=AUDIT_PAGE_MAX).contains(&limit) {
        return Err(ApiError::invalid(
            "invalid_limit",
            format!("limit must be 1–{AUDIT_PAGE_MAX}"),
        ));
    }
    let records = state.access.audit_log(limit, q.before).await?;
    let next_before = (records.len() == limit as usize)
        .then(|| records.last().map(|r| r.id.to_string()))
        .flatten();
    Ok(Json(AuditPage { entries: records.into_iter().map(audit_dto).collect(), next_before }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_route_has_exactly_one_rule_and_every_rule_a_route() {
        for (method, path) in super::super::ROUTES {
            let n = RULES.iter().filter(|r| r.method == *method && r.path == *path).count();
            assert_eq!(n, 1, "{method} {path} has {n} access rules");
        }
        for r in RULES {
            assert!(
                super::super::ROUTES.contains(&(r.method, r.path)),
                "rule for {} {} names no route",
                r.method,
                r.path
            );
            // Public routes (the dashboard's page shells) hold no data, whatever their path.
            let names_map = (r.path.contains("{map}") || r.path.contains("{job}"))
                && r.permission != Permission::Public;
            assert_eq!(r.permission.is_per_map(), names_map, "{} {}", r.method, r.path);
            assert_eq!(r.map != MapIn::None, names_map, "{} {}", r.method, r.path);
        }
        assert!(rule_for(&Method::HEAD, "/v1/maps").is_some());
        assert!(rule_for(&Method::PATCH, "/v1/maps").is_none());
    }

    #[test]
    fn bearer_tokens_parse() {
        let mut h = HeaderMap::new();
        assert_eq!(bearer(&h), Ok(None));
        h.insert(AUTHORIZATION, HeaderValue::from_static("Bearer lm_abc"));
        assert_eq!(bearer(&h), Ok(Some("lm_abc")));
        h.insert(AUTHORIZATION, HeaderValue::from_static("bearer  lm_abc "));
        assert_eq!(bearer(&h), Ok(Some("lm_abc")));
        h.insert(AUTHORIZATION, HeaderValue::from_static("Basic dXNlcg=="));
        assert!(bearer(&h).is_err());
        h.insert(AUTHORIZATION, HeaderValue::from_static("lm_abc"));
        assert!(bearer(&h).is_err());
    }

    #[test]
    fn token_requests_are_validated() {
        let body = |role: &str, maps: serde_json::Value, expires_at: Option<f64>| CreateToken {
            role: role.into(),
            maps,
            name: "amr-7".into(),
            expires_at,
        };
        let ok = validate_token(&body("robot", serde_json::json!(["1", "4"]), Some(20.0)), 10.0);
        assert_eq!(ok.expect("valid"), (Role::Robot, Scope::Maps([MapId(1), MapId(4)].into())));
        let ok = validate_token(&body("admin", serde_json::json!("*"), None), 10.0);
        assert_eq!(ok.expect("valid"), (Role::Admin, Scope::All));
        for (b, code) in [
            (body("root", serde_json::json!("*"), None), "invalid_role"),
            (body("robot", serde_json::json!([]), None), "invalid_scope"),
            (body("robot", serde_json::json!(["01"]), None), "invalid_scope"),
            (body("robot", serde_json::json!([1]), None), "invalid_scope"),
            (body("robot", serde_json::json!("all"), None), "invalid_scope"),
            (body("admin", serde_json::json!(["1"]), None), "invalid_scope"),
            (body("viewer", serde_json::json!("*"), Some(5.0)), "invalid_expiry"),
        ] {
            let e = validate_token(&b, 10.0).expect_err("invalid");
            assert_eq!((e.status, e.code), (StatusCode::UNPROCESSABLE_ENTITY, code), "{b:?}");
        }
    }
}
