//! A small HTTP client for the lifemap API, used by `lifemap upload`, the demo, the benches and
//! the integration tests (so they exercise the real wire formats).

use std::collections::HashSet;

use anyhow::{Context, bail};
use reqwest::Method;
use serde::Deserialize;
use serde::de::DeserializeOwned;

use crate::api::dto::{
    BatchResult, KeyframeBatch, KeyframeDto, KeyframeUpload, MapDto, PointDto, SessionDto,
};
use crate::codec;

/// The wire format of large request bodies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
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
        let positions: std::collections::HashMap<u64, PointDto> =
            self.points.iter().map(|p| (p.id, *p)).collect();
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

/// Why a request failed: the server's error answer, or an answer that is not one.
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
}

impl ClientError {
    fn from_answer(status: u16, body: &str, retry_after: Option<u64>) -> ClientError {
        match serde_json::from_str::<crate::api::dto::ErrorBody>(body) {
            Ok(e) => ClientError::Api {
                status,
                code: e.error.code,
                message: e.error.message,
                retry_after,
            },
            Err(_) => ClientError::Unexpected { status, body: body.chars().take(2000).collect() },
        }
    }

    /// The API error code (`unauthorized`, `not_found`, …), when the server sent one.
    pub fn code(&self) -> Option<&str> {
        match self {
            ClientError::Api { code, .. } => Some(code),
            ClientError::Unexpected { .. } => None,
        }
    }
}

#[derive(Clone)]
pub struct Client {
    base: String,
    http: reqwest::Client,
}

/// An HTTP client that sends `Authorization: Bearer <token>` with every request (none without a
/// token). The header is marked sensitive, so reqwest never shows it in logs or `Debug`.
pub fn http_with_token(
    token: Option<&str>,
    builder: reqwest::ClientBuilder,
) -> anyhow::Result<reqwest::Client> {
    let mut headers = reqwest::header::HeaderMap::new();
    if let Some(token) = token {
        let mut value = reqwest::header::HeaderValue::from_str(&format!("Bearer {token}"))
            .map_err(|_| anyhow::anyhow!("the access token is not valid header text"))?;
        value.set_sensitive(true);
        headers.insert(reqwest::header::AUTHORIZATION, value);
    }
    Ok(builder.default_headers(headers).build()?)
}

impl Client {
    /// A client without an access token (for servers run with `--insecure-no-auth`, and the
    /// endpoints that need none).
    pub fn new(base: &str) -> Client {
        Client { base: base.trim_end_matches('/').to_owned(), http: reqwest::Client::new() }
    }

    /// A client sending `token` as its bearer token with every request.
    pub fn with_token(base: &str, token: Option<&str>) -> anyhow::Result<Client> {
        let http = http_with_token(token, reqwest::Client::builder())?;
        Ok(Client { base: base.trim_end_matches('/').to_owned(), http })
    }

    /// `POST /v1/tokens` (admin): a new token; its secret is in `token`, shown only here.
    pub async fn create_token(
        &self,
        role: &str,
        maps: serde_json::Value,
        name: &str,
        expires_at: Option<f64>,
    ) -> anyhow::Result<crate::api::access::CreatedToken> {
        let body =
            serde_json::json!({"role": role, "maps": maps, "name": name, "expires_at": expires_at});
        Self::parse(self.http.post(self.url("/v1/tokens")).json(&body).send().await?).await
    }

    pub fn http(&self) -> &reqwest::Client {
        &self.http
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    async fn parse<T: DeserializeOwned>(res: reqwest::Response) -> anyhow::Result<T> {
        let status = res.status();
        let retry_after = res
            .headers()
            .get(reqwest::header::RETRY_AFTER)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse().ok());
        let text = res.text().await?;
        if !status.is_success() {
            return Err(ClientError::from_answer(status.as_u16(), &text, retry_after).into());
        }
        serde_json::from_str(&text).with_context(|| format!("unexpected response: {text}"))
    }

    pub async fn create_map(&self, name: &str) -> anyhow::Result<MapDto> {
        let res = self
            .http
            .post(self.url("/v1/maps"))
            .json(&serde_json::json!({ "name": name }))
            .send()
            .await?;
        Self::parse(res).await
    }

    pub async fn create_session(
        &self,
        map: &str,
        robot: &str,
        label: Option<&str>,
    ) -> anyhow::Result<SessionDto> {
        self.create_session_in(map, robot, label, false).await
    }

    /// A session whose poses are already in the map frame (`in_map_frame`), or its own frame.
    pub async fn create_session_in(
        &self,
        map: &str,
        robot: &str,
        label: Option<&str>,
        in_map_frame: bool,
    ) -> anyhow::Result<SessionDto> {
        let res = self
            .http
            .post(self.url(&format!("/v1/maps/{map}/sessions")))
            .json(&serde_json::json!({ "robot": robot, "label": label, "in_map_frame": in_map_frame }))
            .send()
            .await?;
        Self::parse(res).await
    }

    pub async fn get_session(&self, map: &str, session: &str) -> anyhow::Result<SessionDto> {
        let res =
            self.http.get(self.url(&format!("/v1/maps/{map}/sessions/{session}"))).send().await?;
        Self::parse(res).await
    }

    pub async fn upload(
        &self,
        map: &str,
        session: &str,
        batch: &KeyframeBatch,
        format: WireFormat,
    ) -> anyhow::Result<BatchResult> {
        let req = self.http.post(self.url(&format!("/v1/maps/{map}/sessions/{session}/keyframes")));
        let req = match format {
            WireFormat::Json => req.json(batch),
            WireFormat::Bincode => req
                .header(reqwest::header::CONTENT_TYPE, crate::api::extract::BINCODE)
                .body(codec::encode_bincode(batch)?),
        };
        Self::parse(req.send().await?).await
    }

    pub async fn get_keyframe(&self, map: &str, id: &str) -> anyhow::Result<KeyframeDto> {
        let res = self.http.get(self.url(&format!("/v1/maps/{map}/keyframes/{id}"))).send().await?;
        Self::parse(res).await
    }

    pub async fn get_json(&self, path: &str) -> anyhow::Result<serde_json::Value> {
        Self::parse(self.http.get(self.url(path)).send().await?).await
    }

    /// Poll `GET /v1/jobs/{job}` until the job ends; returns its report, or the failure as an error.
    pub async fn wait_for_job(&self, job: &str) -> anyhow::Result<serde_json::Value> {
        loop {
            let j = self.get_json(&format!("/v1/jobs/{job}")).await?;
            match j["state"].as_str() {
                Some("done") => return Ok(j["report"].clone()),
                Some("failed") => bail!("job {job} failed: {}", j["report"]),
                _ => tokio::time::sleep(std::time::Duration::from_millis(50)).await,
            }
        }
    }

    /// Start vocabulary training on a map (`k`, `levels`) and wait for it; returns the report.
    pub async fn train_vocabulary(
        &self,
        map: &str,
        k: u32,
        levels: u32,
    ) -> anyhow::Result<serde_json::Value> {
        let res = self
            .http
            .post(self.url(&format!("/v1/maps/{map}/vocabulary/train")))
            .json(&serde_json::json!({"k": k, "levels": levels}))
            .send()
            .await?;
        let accepted: serde_json::Value = Self::parse(res).await?;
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
    ) -> anyhow::Result<(String, usize)> {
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
    ) -> anyhow::Result<(String, usize)> {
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
    /// e.g. 204). Errors are [`ClientError`]s.
    pub async fn call(
        &self,
        method: Method,
        path: &str,
        body: Option<&serde_json::Value>,
    ) -> anyhow::Result<serde_json::Value> {
        let mut req = self.http.request(method, self.url(path));
        if let Some(body) = body {
            req = req.json(body);
        }
        Self::parse_or_empty(req.send().await?).await
    }

    async fn parse_or_empty(res: reqwest::Response) -> anyhow::Result<serde_json::Value> {
        if res.status().is_success() && res.content_length() == Some(0) {
            return Ok(serde_json::Value::Null);
        }
        Self::parse(res).await
    }

    /// `GET /v1/maps`.
    pub async fn list_maps(&self) -> anyhow::Result<serde_json::Value> {
        self.call(Method::GET, "/v1/maps", None).await
    }

    /// `DELETE /v1/maps/{map}`.
    pub async fn delete_map(&self, map: &str) -> anyhow::Result<serde_json::Value> {
        self.call(Method::DELETE, &format!("/v1/maps/{map}"), None).await
    }

    /// `GET /v1/maps/{map}/sessions`.
    pub async fn list_sessions(&self, map: &str) -> anyhow::Result<serde_json::Value> {
        self.call(Method::GET, &format!("/v1/maps/{map}/sessions"), None).await
    }

    /// `POST /v1/maps/{map}/sessions/{session}/close`.
    pub async fn close_session(
        &self,
        map: &str,
        session: &str,
    ) -> anyhow::Result<serde_json::Value> {
        self.call(Method::POST, &format!("/v1/maps/{map}/sessions/{session}/close"), None).await
    }

    /// `POST /v1/maps/{map}/merge` → `{"job"}`.
    pub async fn merge(
        &self,
        map: &str,
        sessions: &[String],
        dry_run: bool,
        ground_truth: Option<serde_json::Value>,
    ) -> anyhow::Result<serde_json::Value> {
        let mut body = serde_json::json!({"sessions": sessions, "dry_run": dry_run});
        if let Some(g) = ground_truth {
            body["ground_truth"] = g;
        }
        self.call(Method::POST, &format!("/v1/maps/{map}/merge"), Some(&body)).await
    }

    /// `POST /v1/maps/{map}/cull` (a full pass under the map's settings).
    pub async fn cull(&self, map: &str, dry_run: bool) -> anyhow::Result<serde_json::Value> {
        let body = serde_json::json!({"dry_run": dry_run});
        self.call(Method::POST, &format!("/v1/maps/{map}/cull"), Some(&body)).await
    }

    /// `GET /v1/maps/{map}/stats`.
    pub async fn stats(&self, map: &str) -> anyhow::Result<serde_json::Value> {
        self.call(Method::GET, &format!("/v1/maps/{map}/stats"), None).await
    }

    /// `GET /v1/jobs/{job}`.
    pub async fn job(&self, job: &str) -> anyhow::Result<serde_json::Value> {
        self.call(Method::GET, &format!("/v1/jobs/{job}"), None).await
    }

    /// `POST /v1/maps/{map}/relocalize` with features (`RelocalizeRequest` as JSON).
    pub async fn relocalize(
        &self,
        map: &str,
        request: &crate::api::dto::RelocalizeRequest,
    ) -> anyhow::Result<serde_json::Value> {
        let res =
            self.http.post(self.url(&format!("/v1/maps/{map}/relocalize"))).json(request).send();
        Self::parse(res.await?).await
    }

    /// `POST /v1/maps/{map}/relocalize` with a PNG or JPEG (`content_type`) and the camera,
    /// distortion, timestamp and session as query parameters (`name=value` pairs).
    pub async fn relocalize_image(
        &self,
        map: &str,
        content_type: &str,
        image: Vec<u8>,
        query: &[(&str, String)],
    ) -> anyhow::Result<serde_json::Value> {
        let query: Vec<String> =
            query.iter().map(|(k, v)| format!("{}={}", percent(k), percent(v))).collect();
        let res = self
            .http
            .post(self.url(&format!("/v1/maps/{map}/relocalize?{}", query.join("&"))))
            .header(reqwest::header::CONTENT_TYPE, content_type)
            .body(image)
            .send();
        Self::parse(res.await?).await
    }

    /// `GET /v1/tokens` (admin).
    pub async fn list_tokens(&self) -> anyhow::Result<serde_json::Value> {
        self.call(Method::GET, "/v1/tokens", None).await
    }

    /// `DELETE /v1/tokens/{token}` (admin).
    pub async fn revoke_token(&self, token: &str) -> anyhow::Result<serde_json::Value> {
        self.call(Method::DELETE, &format!("/v1/tokens/{token}"), None).await
    }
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
