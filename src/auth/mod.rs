//! Access control: who a request comes from ([`Caller`], resolved once per request from its bearer
//! token by [`Authenticator`]), what it may do (`policy`, pure), token secrets (`secret`) and
//! per-token rate limits (`rate`). The HTTP side (routes → permissions, 401/403/429, the audit
//! log) is `api::access`.

pub mod policy;
pub mod rate;
pub mod secret;

use std::sync::Arc;

use policy::{Role, Scope};
use rate::{BucketKey, RateLimit, RateLimiterSet};
use secret::TokenHash;

use crate::store::StoreError;
use crate::store::access::AccessStore;

/// Shortest `LIFEMAP_ADMIN_TOKEN` accepted (a generated secret is 46 characters).
pub const MIN_ADMIN_TOKEN_CHARS: usize = 32;

/// Access-control settings of the server.
#[derive(Debug, Clone)]
pub struct AuthConfig {
    /// `false` only for `serve --insecure-no-auth` (loopback only): every request is an admin.
    pub enabled: bool,
    /// The hash of `LIFEMAP_ADMIN_TOKEN`, accepted as an admin token (never stored).
    pub admin_token: Option<TokenHash>,
    /// `GET /metrics` without a token.
    pub metrics_public: bool,
    pub rate: RateLimit,
}

impl Default for AuthConfig {
    fn default() -> Self {
        AuthConfig {
            enabled: true,
            admin_token: None,
            metrics_public: false,
            rate: RateLimit::default(),
        }
    }
}

impl AuthConfig {
    /// Accept `secret` as an admin token. Refuses secrets too short to resist guessing or that
    /// cannot travel in an `Authorization` header.
    pub fn with_admin_token(mut self, secret: &str) -> Result<AuthConfig, String> {
        if secret.chars().count() < MIN_ADMIN_TOKEN_CHARS {
            return Err(format!(
                "LIFEMAP_ADMIN_TOKEN must be at least {MIN_ADMIN_TOKEN_CHARS} characters (e.g. \
                 the output of `lifemap token generate`)"
            ));
        }
        if !secret.bytes().all(|b| b.is_ascii_graphic()) {
            return Err("LIFEMAP_ADMIN_TOKEN must be printable ASCII without spaces".into());
        }
        self.admin_token = Some(TokenHash::of(secret));
        Ok(self)
    }
}

impl AuthConfig {
    /// Access control with a fresh admin secret, for a server the caller runs itself (the demo,
    /// benches, tests).
    pub fn with_generated_admin() -> std::io::Result<(AuthConfig, secret::Secret)> {
        let secret = secret::Secret::generate()?;
        Ok((AuthConfig { admin_token: Some(secret.hash()), ..AuthConfig::default() }, secret))
    }
}

/// Who sent a request, resolved from its token.
#[derive(Debug, Clone, PartialEq)]
pub struct Caller {
    /// The stored token; `None` for `LIFEMAP_ADMIN_TOKEN` or with access control off.
    pub token: Option<i64>,
    pub name: String,
    pub role: Role,
    pub scope: Scope,
}

impl Caller {
    /// The server's own admin token (`LIFEMAP_ADMIN_TOKEN`).
    pub fn env_admin() -> Caller {
        Caller {
            token: None,
            name: "LIFEMAP_ADMIN_TOKEN".into(),
            role: Role::Admin,
            scope: Scope::All,
        }
    }

    /// Every request when access control is off (`--insecure-no-auth`).
    pub fn unauthenticated() -> Caller {
        Caller {
            token: None,
            name: "no access control".into(),
            role: Role::Admin,
            scope: Scope::All,
        }
    }

    pub fn bucket(&self) -> BucketKey {
        self.token.map_or(BucketKey::EnvAdmin, BucketKey::Token)
    }
}

/// Why a request has no caller.
#[derive(Debug)]
pub enum Rejected {
    /// 401: the message says which of missing, unknown, expired, revoked (never the secret).
    Unauthorized(&'static str),
    /// The token lookup failed.
    Store(StoreError),
}

/// Resolves a bearer token to its [`Caller`]; holds the rate limiter.
pub struct Authenticator {
    config: AuthConfig,
    store: Arc<dyn AccessStore>,
    rate: RateLimiterSet,
}

impl std::fmt::Debug for Authenticator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Authenticator").field("config", &self.config).finish_non_exhaustive()
    }
}

pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

impl Authenticator {
    pub fn new(config: AuthConfig, store: Arc<dyn AccessStore>) -> Authenticator {
        let rate = RateLimiterSet::new(config.rate);
        Authenticator { config, store, rate }
    }

    pub fn config(&self) -> &AuthConfig {
        &self.config
    }

    pub fn rate(&self) -> &RateLimiterSet {
        &self.rate
    }

    /// The caller presenting `bearer` (the token after `Bearer `; `None` when the request has
    /// none). Every secret is hashed once and compared in constant time.
    pub async fn resolve(&self, bearer: Option<&str>) -> Result<Caller, Rejected> {
        if !self.config.enabled {
            return Ok(Caller::unauthenticated());
        }
        let Some(presented) = bearer.filter(|s| !s.is_empty()) else {
            return Err(Rejected::Unauthorized(
                "this request needs an access token: Authorization: Bearer <token>",
            ));
        };
        let hash = TokenHash::of(presented);
        if let Some(admin) = &self.config.admin_token
            && secret::matches(&hash, admin)
        {
            return Ok(Caller::env_admin());
        }
        let unknown = Rejected::Unauthorized("the access token is not valid");
        let Some((token, stored)) =
            self.store.token_by_hash(&hash).await.map_err(Rejected::Store)?
        else {
            return Err(unknown);
        };
        if !secret::matches(&hash, &stored) {
            return Err(unknown);
        }
        if token.revoked_at.is_some() {
            return Err(Rejected::Unauthorized("the access token was revoked"));
        }
        if !token.is_live(unix_now()) {
            return Err(Rejected::Unauthorized("the access token has expired"));
        }
        Ok(Caller { token: Some(token.id), name: token.name, role: token.role, scope: token.scope })
    }
}
