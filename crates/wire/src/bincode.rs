//! The `application/x-bincode` wire format: the single place the `bincode` crate is used.
//!
//! The same schema as the JSON bodies (the serde types of this crate), encoded with bincode
//! 2.0.1's serde adapter and `bincode::config::standard()`:
//! - integers are variable-length (bincode "varint": `< 251` is one byte; `251` + u16 LE,
//!   `252` + u32 LE, `253` + u64 LE), signed integers zig-zag encoded first;
//! - `f32`/`f64` are 4/8 bytes IEEE-754 little-endian;
//! - `bool` one byte 0/1; `Option<T>` one byte 0 (None) or 1 followed by `T`;
//! - strings and sequences: varint length, then UTF-8 bytes / elements; fixed arrays `[T; N]`
//!   have no length prefix;
//! - structs: their fields in declaration order, no names, no tags. Unknown fields cannot exist,
//!   so a bincode client must send every field of the schema (use `None` for optional ones).
//!   Fields added later go last, and the server also accepts the body without them where the
//!   API says so ([`decode_relocalize`]).
//!
//! Descriptors stay base64 strings inside bincode too ("the same schema"): the wire contract has
//! one shape, and base64 costs ~10 µs per 1000-feature keyframe.
//!
//! bincode is unmaintained (RUSTSEC-2025-0141) and 3.0.0 is a non-compiling placeholder, so the
//! crate is pinned `=2.0.1` and used only here: replacing it means changing these functions.

use crate::{RelocalizeRequest, RelocalizeRequestV1};

/// A body that is not valid bincode for the expected type.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct BincodeError(pub String);

/// Decode an `application/x-bincode` body into the request type `T`.
///
/// Decoding is bounded by the body's own size: a length prefix cannot make the decoder allocate
/// more than [`claim_limit`] bytes, so a 9-byte body claiming a 64 GiB string is an error, not an
/// allocation failure. Trailing bytes are an error.
pub fn decode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, BincodeError> {
    // bincode's limit is a const generic; the smallest class that admits the body is used.
    let claim = claim_limit(bytes.len());
    let decoded = if claim <= 1 << 16 {
        decode_with_limit::<T, { 1 << 16 }>(bytes)
    } else if claim <= 1 << 20 {
        decode_with_limit::<T, { 1 << 20 }>(bytes)
    } else if claim <= 1 << 24 {
        decode_with_limit::<T, { 1 << 24 }>(bytes)
    } else if claim <= 1 << 28 {
        decode_with_limit::<T, { 1 << 28 }>(bytes)
    } else if claim <= 1 << 32 {
        decode_with_limit::<T, { 1 << 32 }>(bytes)
    } else {
        return Err(BincodeError(format!("a body of {} bytes is too large", bytes.len())));
    };
    let (value, used) = decoded?;
    if used != bytes.len() {
        return Err(BincodeError(format!("{} trailing bytes after the body", bytes.len() - used)));
    }
    Ok(value)
}

/// A relocalization body: the full layout, or the one before `timestamp` and `frame_id` (an old
/// client's body ends after `session`). The two cannot be confused: a V1 body is too short for
/// the full layout and a full body leaves trailing bytes after V1. A body that is neither is
/// reported with the full layout's error.
pub fn decode_relocalize(bytes: &[u8]) -> Result<RelocalizeRequest, BincodeError> {
    decode::<RelocalizeRequest>(bytes).or_else(|full| {
        decode::<RelocalizeRequestV1>(bytes).map(RelocalizeRequest::from).map_err(|_| full)
    })
}

/// The most memory a valid body of `len` bytes can claim while decoding: every wire byte decodes
/// to at most 8 bytes (a one-byte varint becomes a `u64`/`usize`), and strings and byte arrays
/// claim exactly their wire length.
pub fn claim_limit(len: usize) -> usize {
    len.saturating_mul(8).max(64)
}

fn decode_with_limit<T: serde::de::DeserializeOwned, const LIMIT: usize>(
    bytes: &[u8],
) -> Result<(T, usize), BincodeError> {
    let config = bincode::config::standard().with_limit::<LIMIT>();
    bincode::serde::decode_from_slice::<T, _>(bytes, config).map_err(|e| match e {
        bincode::error::DecodeError::LimitExceeded => BincodeError(format!(
            "a length prefix claims more than the {} bytes of the body can hold",
            bytes.len()
        )),
        e => BincodeError(e.to_string()),
    })
}

/// Encode a value as an `application/x-bincode` body.
pub fn encode<T: serde::Serialize>(value: &T) -> Result<Vec<u8>, BincodeError> {
    bincode::serde::encode_to_vec(value, bincode::config::standard())
        .map_err(|e| BincodeError(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CameraDto;

    fn v1() -> RelocalizeRequestV1 {
        RelocalizeRequestV1 {
            camera: CameraDto {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
                width: 640,
                height: 480,
                distortion: None,
            },
            keypoints: vec![[1.0, 2.0, 0.0, 90.0]],
            descriptors: "AAAA".into(),
            prior: None,
            session: Some("3".into()),
        }
    }

    #[test]
    fn an_old_relocalize_body_decodes_without_the_new_fields() {
        let old = encode(&v1()).unwrap();
        let r = decode_relocalize(&old).unwrap();
        assert_eq!(r.session.as_deref(), Some("3"));
        assert_eq!((r.timestamp, r.frame_id), (None, None));
        // The strict decoder refuses it: the fallback is what makes it work.
        assert!(decode::<RelocalizeRequest>(&old).is_err());
    }

    #[test]
    fn a_new_relocalize_body_keeps_its_fields_and_garbage_is_refused() {
        let mut new = RelocalizeRequest::from(v1());
        new.timestamp = Some(12.5);
        new.frame_id = Some("cam0/17".into());
        let bytes = encode(&new).unwrap();
        let r = decode_relocalize(&bytes).unwrap();
        assert_eq!((r.timestamp, r.frame_id.as_deref()), (Some(12.5), Some("cam0/17")));
        assert!(decode_relocalize(&bytes[..bytes.len() - 1]).is_err());
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(decode_relocalize(&longer).is_err());
    }
}
