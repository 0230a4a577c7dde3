//! Request extractors: the body in either wire format, with the size limit and content-type rules
//! of the API, and path ids. Rejections are `ApiError`s, so clients always get a code.

use axum::extract::{FromRequest, Request};
use axum::http::header::{CONTENT_LENGTH, CONTENT_TYPE};
use axum::http::{HeaderMap, StatusCode};
use serde::de::DeserializeOwned;

use super::AppState;
use super::error::ApiError;
use crate::codec;

pub const JSON: &str = "application/json";
pub const BINCODE: &str = lifemap_wire::BINCODE;

/// A request body decoded from `application/json` or `application/x-bincode` (same schema).
pub struct WireBody<T>(pub T);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Json,
    Bincode,
}

fn media_type(headers: &HeaderMap) -> Option<String> {
    let raw = headers.get(CONTENT_TYPE)?.to_str().ok()?;
    Some(raw.split(';').next().unwrap_or("").trim().to_ascii_lowercase())
}

fn payload_too_large(limit: usize) -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        "payload_too_large",
        format!("request body exceeds the limit of {limit} bytes"),
    )
}

/// Read the whole body, enforcing the configured limit (413) before and while reading; a body
/// that stalls past the body timeout (`api::limits`) is 408.
pub async fn read_limited(req: Request, limit: usize) -> Result<bytes::Bytes, ApiError> {
    let declared = req
        .headers()
        .get(CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(payload_too_large(limit));
    }
    axum::body::to_bytes(req.into_body(), limit).await.map_err(|e| {
        let mut source: Option<&(dyn std::error::Error + 'static)> = Some(&e);
        while let Some(s) = source {
            if s.is::<http_body_util::LengthLimitError>() {
                return payload_too_large(limit);
            }
            if s.is::<tower_http::timeout::TimeoutError>() {
                return ApiError::new(
                    StatusCode::REQUEST_TIMEOUT,
                    "body_timeout",
                    "the request body stalled longer than the body timeout",
                );
            }
            source = s.source();
        }
        ApiError::bad_request("unreadable_body", format!("could not read the body: {e}"))
    })
}

/// Decode a JSON request body (always an object), telling syntax errors (400) from schema errors
/// (422).
///
/// JSON Schema counts `3.0` as an integer, serde does not: a body that fails only because an
/// integer field holds a whole float is decoded again with such floats written as integers (only
/// then, so well-formed bodies pay nothing).
pub fn decode_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let is_object = bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{');
    match serde_json::from_slice(bytes).map_err(json_error) {
        // serde reads a struct from an array of its fields too; the schema does not.
        Ok(_) if !is_object => {
            Err(ApiError::invalid("invalid_body", "the body must be a JSON object"))
        }
        Err(e) if is_object && e.code == "invalid_body" => {
            decode_with_integral_floats_as_integers(bytes).ok_or(e)
        }
        decoded => decoded,
    }
}

fn json_error(e: serde_json::Error) -> ApiError {
    match e.classify() {
        serde_json::error::Category::Data => {
            ApiError::invalid("invalid_body", format!("body does not match the schema: {e}"))
        }
        _ => ApiError::bad_request("malformed_json", format!("malformed JSON: {e}")),
    }
}

fn decode_with_integral_floats_as_integers<T: DeserializeOwned>(bytes: &[u8]) -> Option<T> {
    let mut value: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    integral_floats_to_integers(&mut value).then(|| serde_json::from_value(value).ok()).flatten()
}

/// Rewrites every whole float that fits `i64`/`u64` (`3.0`, `-0.0`, `1e3`) as an integer;
/// whether any was rewritten.
fn integral_floats_to_integers(value: &mut serde_json::Value) -> bool {
    use serde_json::{Number, Value};
    match value {
        Value::Number(n) if n.is_f64() => {
            let Some(x) = n.as_f64().filter(|x| x.fract() == 0.0) else { return false };
            let int = if x < 0.0 {
                (x >= i64::MIN as f64).then(|| Number::from(x as i64))
            } else {
                (x < u64::MAX as f64).then(|| Number::from(x as u64))
            };
            int.map(|i| *n = i).is_some()
        }
        Value::Array(items) => {
            items.iter_mut().fold(false, |any, v| integral_floats_to_integers(v) | any)
        }
        Value::Object(fields) => {
            fields.values_mut().fold(false, |any, v| integral_floats_to_integers(v) | any)
        }
        _ => false,
    }
}

impl<T: DeserializeOwned + Send> FromRequest<AppState> for WireBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        let format = match media_type(req.headers()).as_deref() {
            Some(JSON) => Format::Json,
            Some(BINCODE) => Format::Bincode,
            other => {
                return Err(ApiError::new(
                    StatusCode::UNSUPPORTED_MEDIA_TYPE,
                    "unsupported_media_type",
                    format!(
                        "content type {:?} is not supported: send {JSON} or {BINCODE}",
                        other.unwrap_or("(none)")
                    ),
                ));
            }
        };
        let bytes = read_limited(req, state.config.body_limit).await?;
        let value = match format {
            Format::Json => decode_json(&bytes)?,
            Format::Bincode => codec::decode_bincode(&bytes)
                .map_err(|e| ApiError::bad_request("malformed_bincode", e.to_string()))?,
        };
        Ok(WireBody(value))
    }
}

/// Parse a path id; an id that cannot exist is simply not found.
pub fn parse_id<T: std::str::FromStr>(raw: &str, what: &'static str) -> Result<T, ApiError> {
    raw.parse::<T>().map_err(|_| ApiError::not_found(what))
}
