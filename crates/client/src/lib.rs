//! An HTTP client for the lifemap API (`../shared/API.md`), used by robots, the operator CLI, the
//! demo, the benches and the integration tests (so they exercise the real wire formats).
//!
//! - Timeouts: a connect timeout and a whole-request timeout ([`ClientBuilder`]).
//! - Retries ([`RetryPolicy`]): only requests that are safe to repeat — `GET`, `PUT`, `DELETE`
//!   and keyframe batch uploads (the server dedupes a session's keyframes by `client_id`, so a
//!   repeated batch is acknowledged, not stored twice). Transient failures (connect errors,
//!   timeouts, 408, 429, 502, 503, 504) are retried with exponential backoff and jitter; a
//!   `Retry-After` on 429 / 503 is waited exactly. Merges, token creation and every other `POST`
//!   are sent once.
//! - TLS: rustls with the aws-lc-rs provider (no OpenSSL); extra roots with
//!   [`ClientBuilder::root_certificate_pem`].
//! - Errors: [`ClientError`] — the server's `{"error": {"code", "message"}}` with its status, or
//!   timeout, connect, decode and request failures.

use std::collections::{HashMap, HashSet};
use std::hash::BuildHasher;
use std::time::Duration;

use reqwest::Method;
use reqwest::header::{AUTHORIZATION, CONTENT_TYPE, HeaderMap, HeaderValue, RETRY_AFTER};
use serde::Deserialize;
use serde::de::DeserializeOwned;

use lifemap_wire::{
    BINCODE, BatchResult, CreatedToken, ErrorBody, KeyframeBatch, KeyframeDto, KeyframeUpload,
    MapDto, PointDto, RelocalizeRequest, SessionDto,
};

pub use lifemap_wire as dto;

/// The wire format of large request bodies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum WireFormat {
    Json,
    Bincode,
}

/// A session file as `lifemap sim` writes it (the upload schema plus metadata; ground truth and
/// other fields are ignored here).
#[derive(Debug, Clone, Deserialize)]
pub struct SessionFile {
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub robot: Option<String>,
    #[serde(default)]
    pub label: Option<String>,
    pub keyframes: Vec<KeyframeUpload>,
    #[serde(default)]
    pub points: Vec<PointDto>,
}

impl SessionFile {
    /// Split into upload batches of `size` keyframes; each batch carries the positions of the
    /// landmarks its keyframes observe that no earlier batch carried.
    pub fn batches(&self, size: usize) -> Vec<KeyframeBatch> {
        let size = size.max(1);
        let positions: HashMap<u64, PointDto> = self.points.iter().map(|p| (p.id, *p)).collect();
        let mut sent = HashSet::new();
        self.keyframes
            .chunks(size)
            .map(|chunk| {
                let mut points = Vec::new();
                for kf in chunk {
                    for id in kf.landmarks.iter().flatten().flatten() {
                        if sent.insert(*id)
                            && let Some(p) = positions.get(id)
                        {
                            points.push(*p);
                        }
                    }
                }
                KeyframeBatch { keyframes: chunk.to_vec(), points }
            })
            .collect()
    }
}

/// Why a request failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClientError {
    /// `{"error": {"code", "message"}}` with a 4xx / 5xx status.
    #[error("HTTP {status}: {code}: {message}")]
    Api {
        status: u16,
        code: String,
        message: String,
        /// Seconds, from `Retry-After` (429, 503).
        retry_after: Option<u64>,
    },
    /// An error status without the API's error body (a proxy, a crashed server).
    #[error("HTTP {status}: {body}")]
    Unexpected { status: u16, body: String },
    /// No answer within the request (or connect) timeout.
    #[error("timed out: {message}")]
    Timeout { message: String },
    /// The server could not be reached (refused, DNS, TLS handshake).
    #[error("cannot connect: {message}")]
    Connect { message: String },
    /// A success status whose body is not the expected type.
    #[error("unexpected response (HTTP {status}): {message}")]
    Decode { status: u16, message: String },
    /// The request could not be built or sent (bad URL, bad token text, encoding, I/O).
    #[error("request failed: {message}")]
    Request { message: String },
    /// A job the client waited for ended `failed`; `report` is its report.
    #[error("job {job} failed: {report}")]
    JobFailed { job: String, report: serde_json::Value },
}

impl ClientError {
    fn from_answer(status: u16, body: &str, retry_after: Option<u64>) -> ClientError {
        match serde_json::from_str::<ErrorBody>(body) {
            Ok(e) => ClientError::Api {
                status,
                code: e.error.code,
                message: e.error.message,
                retry_after,
            },
            Err(_) => ClientError::Unexpected { status, body: body.chars().take(2000).collect() },
        }
    }

    fn from_reqwest(e: reqwest::Error) -> ClientError {
        // Without the URL: it may carry query parameters the caller did not mean to log.
        let message = std::error::Error::source(&e)
            .map(|s| format!("{e}: {s}"))
            .unwrap_or_else(|| e.to_string());
        if e.is_timeout() {
            ClientError::Timeout { message }
        } else if e.is_connect() {
            ClientError::Connect { message }
        } else if e.is_decode() {
            ClientError::Decode { status: e.status().map_or(0, |s| s.as_u16()), message }
        } else {
            ClientError::Request { message }
        }
    }

    /// The API error code (`unauthorized`, `not_found`, …), when the server sent one.
    pub fn code(&self) -> Option<&str> {
        match self {
            ClientError::Api { code, .. } => Some(code),
            _ => None,
        }
    }

    /// The HTTP status, when the server answered.
    pub fn status(&self) -> Option<u16> {
        match self {
            ClientError::Api { status, .. }
            | ClientError::Unexpected { status, .. }
            | ClientError::Decode { status, .. } => Some(*status),
            _ => None,
        }
    }

    /// Whether the request timed out.
    pub fn is_timeout(&self) -> bool {
        matches!(self, ClientError::Timeout { .. })
    }
}

/// When and how often a request that is safe to repeat is sent again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetryPolicy {
    /// Retries after the first attempt (0: never retry).
    pub max_retries: u32,
    /// The backoff before the first retry; it doubles per retry up to `max_backoff`. The wait
    /// is drawn uniformly from `[backoff / 2, backoff]` (jitter, so a fleet does not retry in
    /// lockstep).
    pub initial_backoff: Duration,
    pub max_backoff: Duration,
    /// A `Retry-After` longer than this is not waited for: the error is returned.
    pub max_retry_after: Duration,
}

impl Default for RetryPolicy {
    fn default() -> RetryPolicy {
        RetryPolicy {
            max_retries: 3,
            initial_backoff: Duration::from_millis(200),
            max_backoff: Duration::from_secs(5),
            max_retry_after: Duration::from_secs(30),
        }
    }
}

impl RetryPolicy {
    /// No retries.
    pub fn none() -> RetryPolicy {
        RetryPolicy { max_retries: 0, ..RetryPolicy::default() }
    }

    /// The backoff before retry number `retry` (0-based) for a jitter draw `unit` in `[0, 1]`.
    pub fn backoff(&self, retry: u32, unit: f64) -> Duration {
        let base = self
            .initial_backoff
            .saturating_mul(1u32.checked_shl(retry.min(31)).unwrap_or(u32::MAX))
            .min(self.max_backoff);
        base.mul_f64(0.5 + 0.5 * unit.clamp(0.0, 1.0))
    }

    /// How long to wait before retry number `retry` after `failure`, or `None` when it is not
    /// worth retrying (not transient, out of retries, or a `Retry-After` beyond the cap).
    pub fn delay(&self, retry: u32, failure: &ClientError, unit: f64) -> Option<Duration> {
        if retry >= self.max_retries {
            return None;
        }
        let transient = match failure {
            ClientError::Timeout { .. } | ClientError::Connect { .. } => true,
            ClientError::Api { status, .. } | ClientError::Unexpected { status, .. } => {
                matches!(status, 408 | 429 | 502 | 503 | 504)
            }
            _ => false,
        };
        if !transient {
            return None;
        }
        match failure {
            ClientError::Api { retry_after: Some(s), .. } => {
                let wait = Duration::from_secs(*s);
                (wait <= self.max_retry_after).then_some(wait)
            }
            _ => Some(self.backoff(retry, unit)),
        }
    }
}

/// A jitter draw in `[0, 1]` (std's per-instance random hash keys: no RNG crate needed).
fn jitter_unit() -> f64 {
    let bits = std::collections::hash_map::RandomState::new().hash_one(0u8);
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

/// Builds a [`Client`]: base URL, token, timeouts, retries, extra TLS roots.
#[derive(Debug, Clone)]
pub struct ClientBuilder {
    base: String,
    token: Option<String>,
    connect_timeout: Duration,
    timeout: Option<Duration>,
    retry: RetryPolicy,
    roots: Vec<Vec<u8>>,
}

impl ClientBuilder {
    /// The bearer token sent with every request (none: no `Authorization` header).
    pub fn token(mut self, token: Option<&str>) -> ClientBuilder {
        self.token = token.map(str::to_owned);
        self
    }

    /// How long establishing a connection (TCP and TLS) may take; default 10 s.
    pub fn connect_timeout(mut self, timeout: Duration) -> ClientBuilder {
        self.connect_timeout = timeout;
        self
    }

    /// How long a whole request (connect, send, answer) may take; default none, so the server's
    /// own per-route limits (`503 timeout`) answer first.
    pub fn timeout(mut self, timeout: Duration) -> ClientBuilder {
        self.timeout = Some(timeout);
        self
    }

    /// Retries of idempotent requests; default [`RetryPolicy::default`].
    pub fn retry(mut self, retry: RetryPolicy) -> ClientBuilder {
        self.retry = retry;
        self
    }

    /// Trust the PEM certificates in `pem` as roots, besides the platform's (a private CA, or a
    /// self-signed server certificate). `build` fails when `pem` holds none.
    pub fn root_certificate_pem(mut self, pem: &[u8]) -> ClientBuilder {
        self.roots.push(pem.to_vec());
        self
    }

    pub fn build(self) -> Result<Client, ClientError> {
        let mut builder = reqwest::Client::builder().connect_timeout(self.connect_timeout);
        if let Some(t) = self.timeout {
            builder = builder.timeout(t);
        }
        let mut roots = Vec::new();
        for pem in &self.roots {
            let certs = reqwest::Certificate::from_pem_bundle(pem).map_err(|e| {
                ClientError::Request { message: format!("not a PEM certificate: {e}") }
            })?;
            if certs.is_empty() {
                return Err(ClientError::Request {
                    message: "no PEM certificate in the given root".into(),
                });
            }
            roots.extend(certs);
        }
        if !roots.is_empty() {
            builder = builder.tls_certs_merge(roots);
        }
        let http = http_with_token(self.token.as_deref(), builder)?;
        Ok(Client { base: self.base, http, retry: self.retry })
    }
}

/// An HTTP client that sends `Authorization: Bearer <token>` with every request (none without a
/// token). The header is marked sensitive, so reqwest never shows it in logs or `Debug`.
pub fn http_with_token(
    token: Option<&str>,
    builder: reqwest::ClientBuilder,
) -> Result<reqwest::Client, ClientError> {
    let mut headers = HeaderMap::new();
    if let Some(token) = token {
        let mut value = HeaderValue::from_str(&format!("Bearer {token}")).map_err(|_| {
            ClientError::Request { message: "the access token is not valid header text".into() }
        })?;
        value.set_sensitive(true);
        headers.insert(AUTHORIZATION, value);
    }
    builder.default_headers(headers).build().map_err(ClientError::from_reqwest)
}

/// Whether a request may be sent again after a transient failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Repeat {
    Safe,
    Once,
}

impl Repeat {
    fn of(method: &Method) -> Repeat {
        if matches!(*method, Method::GET | Method::HEAD | Method::PUT | Method::DELETE) {
            Repeat::Safe
        } else {
            Repeat::Once
        }
    }
}

/// A request body, kept so the request can be rebuilt for a retry.
enum Body {
    None,
    Bytes { content_type: &'static str, bytes: bytes::Bytes },
}

impl Body {
    fn json<T: serde::Serialize + ?Sized>(value: &T) -> Result<Body, ClientError> {
        let bytes = serde_json::to_vec(value)
            .map_err(|e| ClientError::Request { message: format!("encoding JSON: {e}") })?;
        Ok(Body::Bytes { content_type: "application/json", bytes: bytes.into() })
    }
}

#[derive(Clone)]
pub struct Client {
    base: String,
    http: reqwest::Client,
    retry: RetryPolicy,
}

impl Client {
    /// Start building a client for the server at `base` (`http://host:port` or `https://…`).
    pub fn builder(base: &str) -> ClientBuilder {
        ClientBuilder {
            base: base.trim_end_matches('/').to_owned(),
            token: None,
            connect_timeout: Duration::from_secs(10),
            timeout: None,
            retry: RetryPolicy::default(),
            roots: Vec::new(),
        }
    }

    /// A client without an access token (for servers run with `--insecure-no-auth`, and the
    /// endpoints that need none), with the default timeouts and retries.
    pub fn new(base: &str) -> Client {
        Client {
            base: base.trim_end_matches('/').to_owned(),
            http: reqwest::Client::new(),
            retry: RetryPolicy::default(),
        }
    }

    /// A client sending `token` as its bearer token with every request.
    pub fn with_token(base: &str, token: Option<&str>) -> Result<Client, ClientError> {
        Client::builder(base).token(token).build()
    }

    /// The underlying reqwest client (with the token header), for requests this type lacks.
    pub fn http(&self) -> &reqwest::Client {
        &self.http
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// Send a request, retrying it under the policy when `repeat` allows; the answer's status
    /// is not checked here except to decide on a retry.
    async fn send(
        &self,
        method: Method,
        path: &str,
        body: Body,
        repeat: Repeat,
    ) -> Result<reqwest::Response, ClientError> {
        let url = self.url(path);
        let mut retry = 0;
        loop {
            let mut req = self.http.request(method.clone(), &url);
            if let Body::Bytes { content_type, bytes } = &body {
                req = req.header(CONTENT_TYPE, *content_type).body(bytes.clone());
            }
            let failure = match req.send().await {
                Ok(res) if !is_retryable_status(res.status().as_u16()) => return Ok(res),
                Ok(res) if repeat == Repeat::Once || retry >= self.retry.max_retries => {
                    return Ok(res);
                }
                Ok(res) => answer_error(res).await,
                Err(e) => ClientError::from_reqwest(e),
            };
            let delay = match repeat {
                Repeat::Safe => self.retry.delay(retry, &failure, jitter_unit()),
                Repeat::Once => None,
            };
            match delay {
                Some(wait) => tokio::time::sleep(wait).await,
                None => return Err(failure),
            }
            retry += 1;
        }
    }

    async fn request<T: DeserializeOwned>(
        &self,
        method: Method,
        path: &str,
        body: Body,
        repeat: Repeat,
    ) -> Result<T, ClientError> {
        parse(self.send(method, path, body, repeat).await?).await
    }

    /// `POST /v1/tokens` (admin): a new token; its secret is in `token`, shown only here.
    /// Never retried (a retry could create a second token).
    pub async fn create_token(
        &self,
        role: &str,
        maps: serde_json::Value,
        name: &str,
        expires_at: Option<f64>,
    ) -> Result<CreatedToken, ClientError> {
        let body =
            serde_json::json!({"role": role, "maps": maps, "name": name, "expires_at": expires_at});
        self.request(Method::POST, "/v1/tokens", Body::json(&body)?, Repeat::Once).await
    }

    pub async fn create_map(&self, name: &str) -> Result<MapDto, ClientError> {
        let body = Body::json(&serde_json::json!({ "name": name }))?;
        self.request(Method::POST, "/v1/maps", body, Repeat::Once).await
    }

    pub async fn create_session(
        &self,
        map: &str,
        robot: &str,
        label: Option<&str>,
    ) -> Result<SessionDto, ClientError> {
        self.create_session_in(map, robot, label, false).await
    }

    /// A session whose poses are already in the map frame (`in_map_frame`), or its own frame.
    pub async fn create_session_in(
        &self,
        map: &str,
        robot: &str,
        label: Option<&str>,
        in_map_frame: bool,
    ) -> Result<SessionDto, ClientError> {
        let body = Body::json(
            &serde_json::json!({ "robot": robot, "label": label, "in_map_frame": in_map_frame }),
        )?;
        self.request(Method::POST, &format!("/v1/maps/{map}/sessions"), body, Repeat::Once).await
    }

    pub async fn get_session(&self, map: &str, session: &str) -> Result<SessionDto, ClientError> {
        let path = format!("/v1/maps/{map}/sessions/{session}");
        self.request(Method::GET, &path, Body::None, Repeat::Safe).await
    }

    /// `POST /v1/maps/{map}/sessions/{session}/keyframes`. Retried like a `GET`: the server
    /// acknowledges a keyframe whose `client_id` the session already has (stored, culled or
    /// dropped) as a duplicate instead of storing it again.
    pub async fn upload(
        &self,
        map: &str,
        session: &str,
        batch: &KeyframeBatch,
        format: WireFormat,
    ) -> Result<BatchResult, ClientError> {
        let body = match format {
            WireFormat::Json => Body::json(batch)?,
            WireFormat::Bincode => Body::Bytes {
                content_type: BINCODE,
                bytes: lifemap_wire::bincode::encode(batch)
                    .map_err(|e| ClientError::Request { message: format!("encoding: {e}") })?
                    .into(),
            },
        };
        let path = format!("/v1/maps/{map}/sessions/{session}/keyframes");
        self.request(Method::POST, &path, body, Repeat::Safe).await
    }

    pub async fn get_keyframe(&self, map: &str, id: &str) -> Result<KeyframeDto, ClientError> {
        let path = format!("/v1/maps/{map}/keyframes/{id}");
        self.request(Method::GET, &path, Body::None, Repeat::Safe).await
    }

    pub async fn get_json(&self, path: &str) -> Result<serde_json::Value, ClientError> {
        self.request(Method::GET, path, Body::None, Repeat::Safe).await
    }

    /// Poll `GET /v1/jobs/{job}` until the job ends; returns its report, or
    /// [`ClientError::JobFailed`].
    pub async fn wait_for_job(&self, job: &str) -> Result<serde_json::Value, ClientError> {
        loop {
            let j = self.get_json(&format!("/v1/jobs/{job}")).await?;
            match j["state"].as_str() {
                Some("done") => return Ok(j["report"].clone()),
                Some("failed") => {
                    return Err(ClientError::JobFailed {
                        job: job.to_owned(),
                        report: j["report"].clone(),
                    });
                }
                _ => tokio::time::sleep(Duration::from_millis(50)).await,
            }
        }
    }

    /// Start vocabulary training on a map (`k`, `levels`) and wait for it; returns the report.
    pub async fn train_vocabulary(
        &self,
        map: &str,
        k: u32,
        levels: u32,
    ) -> Result<serde_json::Value, ClientError> {
        let body = Body::json(&serde_json::json!({"k": k, "levels": levels}))?;
        let path = format!("/v1/maps/{map}/vocabulary/train");
        let accepted: serde_json::Value =
            self.request(Method::POST, &path, body, Repeat::Once).await?;
        let job = accepted["job"].as_str().unwrap_or_default().to_owned();
        self.wait_for_job(&job).await
    }

    /// Create a session and upload a whole session file in batches; returns the session id and
    /// the number of keyframes accepted.
    pub async fn upload_session(
        &self,
        map: &str,
        file: &SessionFile,
        batch_size: usize,
        format: WireFormat,
    ) -> Result<(String, usize), ClientError> {
        self.upload_session_with(map, file, batch_size, format, |_| {}).await
    }

    /// [`Client::upload_session`], calling `sent(keyframes)` after each batch is acknowledged.
    pub async fn upload_session_with(
        &self,
        map: &str,
        file: &SessionFile,
        batch_size: usize,
        format: WireFormat,
        mut sent: impl FnMut(usize),
    ) -> Result<(String, usize), ClientError> {
        let robot = file.robot.as_deref().unwrap_or("robot");
        let session = self.create_session(map, robot, file.label.as_deref()).await?;
        let mut accepted = 0;
        for batch in file.batches(batch_size) {
            accepted += self.upload(map, &session.id, &batch, format).await?.accepted.len();
            sent(batch.keyframes.len());
        }
        Ok((session.id, accepted))
    }

    /// One request with an optional JSON body; the answer as JSON (`null` for an empty body,
    /// e.g. 204). `GET`, `PUT` and `DELETE` are retried under the policy, other methods are
    /// sent once.
    pub async fn call(
        &self,
        method: Method,
        path: &str,
        body: Option<&serde_json::Value>,
    ) -> Result<serde_json::Value, ClientError> {
        let repeat = Repeat::of(&method);
        let body = match body {
            Some(b) => Body::json(b)?,
            None => Body::None,
        };
        let res = self.send(method, path, body, repeat).await?;
        if res.status().is_success() && res.content_length() == Some(0) {
            return Ok(serde_json::Value::Null);
        }
        parse(res).await
    }

    /// `GET /v1/maps`.
    pub async fn list_maps(&self) -> Result<serde_json::Value, ClientError> {
        self.call(Method::GET, "/v1/maps", None).await
    }

    /// `DELETE /v1/maps/{map}`.
    pub async fn delete_map(&self, map: &str) -> Result<serde_json::Value, ClientError> {
        self.call(Method::DELETE, &format!("/v1/maps/{map}"), None).await
    }

    /// `GET /v1/maps/{map}/sessions`.
    pub async fn list_sessions(&self, map: &str) -> Result<serde_json::Value, ClientError> {
        self.call(Method::GET, &format!("/v1/maps/{map}/sessions"), None).await
    }

    /// `POST /v1/maps/{map}/sessions/{session}/close`.
    pub async fn close_session(
        &self,
        map: &str,
        session: &str,
    ) -> Result<serde_json::Value, ClientError> {
        self.call(Method::POST, &format!("/v1/maps/{map}/sessions/{session}/close"), None).await
    }

    /// `POST /v1/maps/{map}/merge` → `{"job"}`. Never retried (a retry could queue a second
    /// merge).
    pub async fn merge(
        &self,
        map: &str,
        sessions: &[String],
        dry_run: bool,
        ground_truth: Option<serde_json::Value>,
    ) -> Result<serde_json::Value, ClientError> {
        let mut body = serde_json::json!({"sessions": sessions, "dry_run": dry_run});
        if let Some(g) = ground_truth {
            body["ground_truth"] = g;
        }
        self.call(Method::POST, &format!("/v1/maps/{map}/merge"), Some(&body)).await
    }

    /// `POST /v1/maps/{map}/cull` (a full pass under the map's settings).
    pub async fn cull(&self, map: &str, dry_run: bool) -> Result<serde_json::Value, ClientError> {
        let body = serde_json::json!({"dry_run": dry_run});
        self.call(Method::POST, &format!("/v1/maps/{map}/cull"), Some(&body)).await
    }

    /// `GET /v1/maps/{map}/stats`.
    pub async fn stats(&self, map: &str) -> Result<serde_json::Value, ClientError> {
        self.call(Method::GET, &format!("/v1/maps/{map}/stats"), None).await
    }

    /// `GET /v1/jobs/{job}`.
    pub async fn job(&self, job: &str) -> Result<serde_json::Value, ClientError> {
        self.call(Method::GET, &format!("/v1/jobs/{job}"), None).await
    }

    /// `POST /v1/maps/{map}/relocalize` with features (`RelocalizeRequest` as JSON). Sent once:
    /// every attempt is recorded in the map's statistics.
    pub async fn relocalize(
        &self,
        map: &str,
        request: &RelocalizeRequest,
    ) -> Result<serde_json::Value, ClientError> {
        let path = format!("/v1/maps/{map}/relocalize");
        self.request(Method::POST, &path, Body::json(request)?, Repeat::Once).await
    }

    /// `POST /v1/maps/{map}/relocalize` with a PNG or JPEG (`content_type`) and the camera,
    /// distortion, timestamp, frame id and session as query parameters (`name=value` pairs).
    pub async fn relocalize_image(
        &self,
        map: &str,
        content_type: &'static str,
        image: Vec<u8>,
        query: &[(&str, String)],
    ) -> Result<serde_json::Value, ClientError> {
        let query: Vec<String> =
            query.iter().map(|(k, v)| format!("{}={}", percent(k), percent(v))).collect();
        let path = format!("/v1/maps/{map}/relocalize?{}", query.join("&"));
        let body = Body::Bytes { content_type, bytes: image.into() };
        self.request(Method::POST, &path, body, Repeat::Once).await
    }

    /// `GET /v1/tokens` (admin).
    pub async fn list_tokens(&self) -> Result<serde_json::Value, ClientError> {
        self.call(Method::GET, "/v1/tokens", None).await
    }

    /// `DELETE /v1/tokens/{token}` (admin).
    pub async fn revoke_token(&self, token: &str) -> Result<serde_json::Value, ClientError> {
        self.call(Method::DELETE, &format!("/v1/tokens/{token}"), None).await
    }
}

fn is_retryable_status(status: u16) -> bool {
    matches!(status, 408 | 429 | 502 | 503 | 504)
}

fn retry_after(res: &reqwest::Response) -> Option<u64> {
    res.headers().get(RETRY_AFTER).and_then(|v| v.to_str().ok()).and_then(|v| v.parse().ok())
}

/// The error an unsuccessful answer stands for.
async fn answer_error(res: reqwest::Response) -> ClientError {
    let status = res.status().as_u16();
    let after = retry_after(&res);
    match res.text().await {
        Ok(text) => ClientError::from_answer(status, &text, after),
        Err(e) => ClientError::from_reqwest(e),
    }
}

async fn parse<T: DeserializeOwned>(res: reqwest::Response) -> Result<T, ClientError> {
    let status = res.status();
    if !status.is_success() {
        return Err(answer_error(res).await);
    }
    let text = res.text().await.map_err(ClientError::from_reqwest)?;
    serde_json::from_str(&text).map_err(|e| ClientError::Decode {
        status: status.as_u16(),
        message: format!("{e}: {}", text.chars().take(500).collect::<String>()),
    })
}

/// Percent-encoding of a query component (everything but RFC 3986's unreserved characters).
fn percent(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for b in text.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn api(status: u16, retry_after: Option<u64>) -> ClientError {
        ClientError::Api { status, code: "x".into(), message: "y".into(), retry_after }
    }

    #[test]
    fn backoff_doubles_up_to_the_cap_with_jitter_in_the_upper_half() {
        let p = RetryPolicy {
            max_retries: 10,
            initial_backoff: Duration::from_millis(100),
            max_backoff: Duration::from_millis(700),
            max_retry_after: Duration::from_secs(5),
        };
        assert_eq!(p.backoff(0, 1.0), Duration::from_millis(100));
        assert_eq!(p.backoff(0, 0.0), Duration::from_millis(50));
        assert_eq!(p.backoff(2, 1.0), Duration::from_millis(400));
        assert_eq!(p.backoff(3, 1.0), Duration::from_millis(700));
        assert_eq!(p.backoff(40, 0.0), Duration::from_millis(350));
        for _ in 0..100 {
            let d = p.backoff(1, jitter_unit());
            assert!(d >= Duration::from_millis(100) && d <= Duration::from_millis(200), "{d:?}");
        }
    }

    #[test]
    fn only_transient_failures_are_retried_and_retry_after_wins() {
        let p = RetryPolicy { max_retries: 2, ..RetryPolicy::default() };
        assert_eq!(p.delay(0, &api(503, Some(2)), 0.5), Some(Duration::from_secs(2)));
        assert_eq!(p.delay(0, &api(429, Some(0)), 0.5), Some(Duration::ZERO));
        assert_eq!(p.delay(0, &api(503, Some(31)), 0.5), None, "beyond max_retry_after");
        assert!(p.delay(1, &ClientError::Timeout { message: String::new() }, 0.5).is_some());
        assert!(p.delay(0, &ClientError::Connect { message: String::new() }, 0.5).is_some());
        assert_eq!(p.delay(2, &api(503, None), 0.5), None, "out of retries");
        for status in [400, 401, 403, 404, 409, 413, 422, 500, 507] {
            assert_eq!(p.delay(0, &api(status, None), 0.5), None, "{status}");
        }
        let decode = ClientError::Decode { status: 200, message: String::new() };
        assert_eq!(p.delay(0, &decode, 0.5), None);
        assert_eq!(RetryPolicy::none().delay(0, &api(503, None), 0.5), None);
    }

    #[test]
    fn only_get_put_delete_are_repeatable_by_method() {
        assert_eq!(Repeat::of(&Method::GET), Repeat::Safe);
        assert_eq!(Repeat::of(&Method::PUT), Repeat::Safe);
        assert_eq!(Repeat::of(&Method::DELETE), Repeat::Safe);
        assert_eq!(Repeat::of(&Method::POST), Repeat::Once);
        assert_eq!(Repeat::of(&Method::PATCH), Repeat::Once);
    }

    #[test]
    fn error_answers_keep_the_server_code_and_status() {
        let e =
            ClientError::from_answer(404, r#"{"error":{"code":"not_found","message":"m"}}"#, None);
        assert_eq!((e.code(), e.status()), (Some("not_found"), Some(404)));
        let e = ClientError::from_answer(502, "<html>bad gateway</html>", None);
        assert_eq!((e.code(), e.status()), (None, Some(502)));
    }
}
