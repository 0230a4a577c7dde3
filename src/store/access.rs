//! The access-control side of the store: API tokens (only their hashes), session owners and the
//! audit log. A trait of its own so the map store's interface stays about maps.

use async_trait::async_trait;

use super::StoreResult;
use crate::auth::policy::{Role, Scope};
use crate::auth::secret::TokenHash;
use crate::model::{MapId, SessionId};

/// A stored token (never its secret).
#[derive(Debug, Clone, PartialEq)]
pub struct TokenInfo {
    pub id: i64,
    pub name: String,
    pub role: Role,
    pub scope: Scope,
    pub created_at: f64,
    pub expires_at: Option<f64>,
    pub revoked_at: Option<f64>,
}

impl TokenInfo {
    /// Neither revoked nor expired at `now` (unix seconds).
    pub fn is_live(&self, now: f64) -> bool {
        self.revoked_at.is_none() && self.expires_at.is_none_or(|t| now < t)
    }
}

/// A token to store: everything but its id, and the hash of its secret.
#[derive(Debug, Clone)]
pub struct NewToken {
    pub name: String,
    pub role: Role,
    pub scope: Scope,
    pub expires_at: Option<f64>,
    pub hash: TokenHash,
}

/// One operator or admin action and its outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct AuditEntry {
    /// Unix seconds.
    pub at: f64,
    /// `None`: the server's `LIFEMAP_ADMIN_TOKEN` (or access control off).
    pub token_id: Option<i64>,
    pub token_name: String,
    pub role: Role,
    pub method: String,
    /// The route template, e.g. `/v1/maps/{map}`.
    pub route: String,
    pub map: Option<MapId>,
    pub request_id: Option<String>,
    pub status: u16,
}

#[derive(Debug, Clone, PartialEq)]
pub struct AuditRecord {
    pub id: i64,
    pub entry: AuditEntry,
}

#[async_trait]
pub trait AccessStore: Send + Sync + 'static {
    async fn create_token(&self, token: &NewToken) -> StoreResult<TokenInfo>;
    /// Every token, oldest first.
    async fn list_tokens(&self) -> StoreResult<Vec<TokenInfo>>;
    /// Set `revoked_at` (kept if already revoked); `NotFound { what: "token" }` if unknown.
    async fn revoke_token(&self, id: i64, at: f64) -> StoreResult<TokenInfo>;
    /// The token whose secret hashes to `hash`, with the stored hash.
    async fn token_by_hash(&self, hash: &TokenHash) -> StoreResult<Option<(TokenInfo, TokenHash)>>;
    /// The token that created the session (`None`: none recorded); `NotFound` for no session.
    async fn session_owner(&self, map: MapId, session: SessionId) -> StoreResult<Option<i64>>;
    async fn append_audit(&self, entry: &AuditEntry) -> StoreResult<()>;
    /// Newest first: at most `limit` entries with ids below `before`.
    async fn audit_log(&self, limit: u32, before: Option<i64>) -> StoreResult<Vec<AuditRecord>>;
}
