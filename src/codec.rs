//! Every byte layout lifemap writes: the `application/x-bincode` wire format and the SQLite BLOBs.
//!
//! # Wire format: `application/x-bincode`
//!
//! Documented and implemented in `lifemap_wire::bincode` (the schema's crate, shared with the
//! Rust client, and the only user of `bincode`); the functions here wrap it with [`CodecError`].
//!
//! # SQLite BLOBs (all little-endian, no serializer: layouts are fixed forever per schema version)
//!
//! | blob | layout | bytes |
//! |---|---|---|
//! | pose | `tx ty tz qx qy qz qw` as f64 | 56 |
//! | camera | `fx fy cx cy` f64, `width height` u32, then optionally `k1 k2 p1 p2 k3` f64 | 40 or 80 |
//! | keypoints | per keypoint `x y angle` f32, `octave` u8 | 13 · n |
//! | descriptors | per keypoint 32 bytes as sent | 32 · n |
//! | observations | per keypoint the map point id as u32 (0 = observes nothing) | 4 · n |
//! | position | `x y z` f64 | 24 |
//! | bow vector | per word `word` u32, `weight` f32, sorted by word | 8 · words |
//! | depth | per keypoint f32 metres along the camera z axis, NaN for none | 4 · n |

use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose, se3};

/// Errors decoding a wire body or a stored BLOB.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("malformed bincode body: {0}")]
    Bincode(String),
    #[error("corrupt {what} blob: {len} bytes")]
    Blob { what: &'static str, len: usize },
}

/// Decode an `application/x-bincode` body into the request type `T`, bounded by the body's own
/// size (see `lifemap_wire::bincode::decode`).
pub fn decode_bincode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    lifemap_wire::bincode::decode(bytes).map_err(|e| CodecError::Bincode(e.0))
}

pub use lifemap_wire::bincode::claim_limit;

/// Encode a request for an `application/x-bincode` body (used by clients and tests).
pub fn encode_bincode<T: serde::Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    lifemap_wire::bincode::encode(value).map_err(|e| CodecError::Bincode(e.0))
}

fn f64s(b: &[u8]) -> impl Iterator<Item = f64> + '_ {
    b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("chunk of 8")))
}

pub fn pose_to_blob(t: &Pose) -> Vec<u8> {
    let (p, q) = se3::to_position_quaternion(t);
    let mut out = Vec::with_capacity(56);
    for v in p.iter().chain(q.iter()) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

pub fn pose_from_blob(b: &[u8]) -> Result<Pose, CodecError> {
    if b.len() != 56 {
        return Err(CodecError::Blob { what: "pose", len: b.len() });
    }
    let v: Vec<f64> = f64s(b).collect();
    Ok(se3::from_position_quaternion([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]]))
}

pub fn position_to_blob(p: &[f64; 3]) -> Vec<u8> {
    p.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub fn position_from_blob(b: &[u8]) -> Result<[f64; 3], CodecError> {
    if b.len() != 24 {
        return Err(CodecError::Blob { what: "position", len: b.len() });
    }
    let v: Vec<f64> = f64s(b).collect();
    Ok([v[0], v[1], v[2]])
}

pub fn camera_to_blob(c: &Camera) -> Vec<u8> {
    let mut out = Vec::with_capacity(80);
    for v in [c.fx, c.fy, c.cx, c.cy] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&c.width.to_le_bytes());
    out.extend_from_slice(&c.height.to_le_bytes());
    if let Some(d) = c.distortion {
        for v in d {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

pub fn camera_from_blob(b: &[u8]) -> Result<Camera, CodecError> {
    if b.len() != 40 && b.len() != 80 {
        return Err(CodecError::Blob { what: "camera", len: b.len() });
    }
    let v: Vec<f64> = f64s(&b[..32]).collect();
    let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
    let distortion = (b.len() == 80).then(|| {
        let d: Vec<f64> = f64s(&b[40..80]).collect();
        [d[0], d[1], d[2], d[3], d[4]]
    });
    Ok(Camera {
        fx: v[0],
        fy: v[1],
        cx: v[2],
        cy: v[3],
        width: u32_at(32),
        height: u32_at(36),
        distortion,
    })
}

pub const KEYPOINT_BYTES: usize = 13;

pub fn keypoints_to_blob(kps: &[Keypoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(kps.len() * KEYPOINT_BYTES);
    for k in kps {
        out.extend_from_slice(&k.x.to_le_bytes());
        out.extend_from_slice(&k.y.to_le_bytes());
        out.extend_from_slice(&k.angle.to_le_bytes());
        out.push(k.octave);
    }
    out
}

pub fn keypoints_from_blob(b: &[u8]) -> Result<Vec<Keypoint>, CodecError> {
    if !b.len().is_multiple_of(KEYPOINT_BYTES) {
        return Err(CodecError::Blob { what: "keypoints", len: b.len() });
    }
    let f = |c: &[u8], i: usize| f32::from_le_bytes(c[i..i + 4].try_into().expect("4 bytes"));
    Ok(b.chunks_exact(KEYPOINT_BYTES)
        .map(|c| Keypoint { x: f(c, 0), y: f(c, 4), angle: f(c, 8), octave: c[12] })
        .collect())
}

pub fn descriptors_from_blob(b: &[u8]) -> Result<Vec<Descriptor>, CodecError> {
    Descriptor::vec_from_bytes(b).ok_or(CodecError::Blob { what: "descriptors", len: b.len() })
}

/// Observations: per keypoint the observed map point id, `None` stored as 0 (point ids start at 1).
pub fn observations_to_blob(obs: &[Option<u32>]) -> Vec<u8> {
    obs.iter().flat_map(|o| o.unwrap_or(0).to_le_bytes()).collect()
}

pub fn observations_from_blob(b: &[u8]) -> Result<Vec<Option<u32>>, CodecError> {
    if !b.len().is_multiple_of(4) {
        return Err(CodecError::Blob { what: "observations", len: b.len() });
    }
    Ok(b.chunks_exact(4)
        .map(|c| {
            let id = u32::from_le_bytes(c.try_into().expect("4 bytes"));
            (id != 0).then_some(id)
        })
        .collect())
}

/// The distinct map points an observations blob names, sorted (what the covisibility graph
/// needs at start-up), decoded without the per-keypoint `Option`s.
pub fn observed_points(b: &[u8]) -> Result<Vec<u32>, CodecError> {
    if !b.len().is_multiple_of(4) {
        return Err(CodecError::Blob { what: "observations", len: b.len() });
    }
    let mut ids: Vec<u32> = b
        .chunks_exact(4)
        .filter_map(|c| {
            let id = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            (id != 0).then_some(id)
        })
        .collect();
    if !ids.is_sorted_by(|a, b| a < b) {
        ids.sort_unstable();
        ids.dedup();
    }
    Ok(ids)
}

pub fn depth_to_blob(depth: &[Option<f32>]) -> Vec<u8> {
    depth.iter().flat_map(|d| d.unwrap_or(f32::NAN).to_le_bytes()).collect()
}

pub fn depth_from_blob(b: &[u8]) -> Result<Vec<Option<f32>>, CodecError> {
    if !b.len().is_multiple_of(4) {
        return Err(CodecError::Blob { what: "depth", len: b.len() });
    }
    Ok(b.chunks_exact(4)
        .map(|c| {
            let z = f32::from_le_bytes(c.try_into().expect("4 bytes"));
            (!z.is_nan()).then_some(z)
        })
        .collect())
}

/// A bag-of-words vector: `(word, weight)` sorted by word.
pub fn bow_to_blob(words: &[(u32, f32)]) -> Vec<u8> {
    let mut out = Vec::with_capacity(words.len() * 8);
    for (w, v) in words {
        out.extend_from_slice(&w.to_le_bytes());
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

pub fn bow_from_blob(b: &[u8]) -> Result<Vec<(u32, f32)>, CodecError> {
    if !b.len().is_multiple_of(8) {
        return Err(CodecError::Blob { what: "bow vector", len: b.len() });
    }
    Ok(b.chunks_exact(8)
        .map(|c| {
            let w = u32::from_le_bytes(c[..4].try_into().expect("4 bytes"));
            let v = f32::from_le_bytes(c[4..].try_into().expect("4 bytes"));
            (w, v)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn keypoints_round_trip(v in proptest::collection::vec((0f32..640.0, 0f32..480.0, 0u8..8, -1f32..360.0), 0..50)) {
            let kps: Vec<Keypoint> = v.iter().map(|&(x, y, octave, angle)| Keypoint { x, y, octave, angle }).collect();
            let blob = keypoints_to_blob(&kps);
            prop_assert_eq!(blob.len(), 13 * kps.len());
            prop_assert_eq!(keypoints_from_blob(&blob).unwrap(), kps);
        }

        #[test]
        fn observations_round_trip(v in proptest::collection::vec(proptest::option::of(1u32..u32::MAX), 0..50)) {
            prop_assert_eq!(observations_from_blob(&observations_to_blob(&v)).unwrap(), v);
        }

        #[test]
        fn observed_points_are_the_distinct_observations(v in proptest::collection::vec(proptest::option::of(1u32..40), 0..50)) {
            let mut expected: Vec<u32> = v.iter().flatten().copied().collect();
            expected.sort_unstable();
            expected.dedup();
            prop_assert_eq!(observed_points(&observations_to_blob(&v)).unwrap(), expected);
        }

        #[test]
        fn bow_round_trip(v in proptest::collection::vec((0u32..1_000_000, 0f32..1.0), 0..50)) {
            prop_assert_eq!(bow_from_blob(&bow_to_blob(&v)).unwrap(), v);
        }
    }

    #[test]
    fn camera_and_pose_round_trip() {
        let mut c = Camera::pinhole(517.3, 516.5, 318.6, 255.3, 640, 480);
        assert_eq!(camera_from_blob(&camera_to_blob(&c)).unwrap(), c);
        c.distortion = Some([0.26, -0.95, -0.005, 0.002, 1.16]);
        assert_eq!(camera_from_blob(&camera_to_blob(&c)).unwrap(), c);
        let t = se3::from_position_quaternion(
            [1.0, -2.0, 3.5],
            [0.1, 0.2, 0.3, 0.927_361_849_549_570_4],
        );
        let back = pose_from_blob(&pose_to_blob(&t)).unwrap();
        let (dr, dt) = se3::pose_error(&t, &back);
        assert!(dr < 1e-12 && dt < 1e-12);
        assert!(pose_from_blob(&[0u8; 55]).is_err());
    }

    #[test]
    fn bincode_length_prefixes_cannot_claim_more_than_the_body() {
        // A string length of 2^36 and of u64::MAX: each used to abort or panic in the allocator.
        for hostile in [
            &[0xfd, 0, 0, 0, 0, 0x10, 0, 0, 0][..],
            &[0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff][..],
            &[0xfc, 0xff, 0xff, 0xff, 0x7f][..],
        ] {
            let err = decode_bincode::<(String, Vec<u32>)>(hostile).unwrap_err();
            assert!(matches!(err, CodecError::Bincode(_)), "{err}");
            assert!(decode_bincode::<Vec<Vec<u8>>>(hostile).is_err());
        }
        // Bodies in every limit class still decode, up to a string of 3 MiB.
        for len in [0usize, 10, 9_000, 200_000, 3 << 20] {
            let value = (len as u64, "d".repeat(len), vec![1u8; len / 3]);
            let bytes = encode_bincode(&value).unwrap();
            assert_eq!(decode_bincode::<(u64, String, Vec<u8>)>(&bytes).unwrap(), value);
        }
    }

    proptest! {
        #[test]
        fn bincode_never_panics_on_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
            let _ = decode_bincode::<(String, Vec<u64>, Option<Vec<String>>)>(&bytes);
        }
    }

    #[test]
    fn bincode_rejects_trailing_bytes() {
        let mut bytes = encode_bincode(&(7u32, String::from("x"))).unwrap();
        assert_eq!(decode_bincode::<(u32, String)>(&bytes).unwrap(), (7, "x".into()));
        bytes.push(0);
        assert!(decode_bincode::<(u32, String)>(&bytes).is_err());
    }
}
