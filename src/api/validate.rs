//! Wire → domain: every check the API promises (`../shared/API.md`), so the store and the pipeline
//! only ever see finite numbers, unit quaternions, positive focal lengths and consistent lengths.

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;

use super::dto::{
    CameraDto, KeyframeBatch, KeyframeUpload, PoseDto, PriorDto, RelocalizeRequest, RetrieveRequest,
};
use super::error::ApiError;
use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose, se3};
use crate::model::{NewBatch, NewKeyframe, PointSource};
use crate::reloc::PosePrior;
use crate::service::relocalize::FrameQuery;

/// How far a quaternion's norm may be from 1 before it is rejected rather than normalised.
pub const QUATERNION_TOLERANCE: f64 = 1e-3;
pub const MAX_CLIENT_ID_BYTES: usize = 128;
/// Longest map name, robot or label, in characters (Unicode scalar values, as JSON Schema's
/// `maxLength` counts them).
pub const MAX_NAME_CHARS: usize = 200;

fn finite(values: &[f64], what: &str) -> Result<(), ApiError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ApiError::invalid("non_finite_number", format!("{what} contains NaN or infinity")))
    }
}

/// Characters a name may not contain: they are invisible or reorder what an operator reads
/// (Unicode controls including newlines, line and paragraph separators, bidirectional embeddings,
/// overrides, isolates and marks, zero-width spaces and joiners, the BOM, soft hyphen and the
/// invisible operators), so two names that look the same could name different maps.
pub fn is_forbidden_in_name(c: char) -> bool {
    c.is_control()
        || matches!(
            c,
            '\u{00AD}'
                | '\u{061C}'
                | '\u{180E}'
                | '\u{200B}'..='\u{200F}'
                | '\u{2028}'..='\u{202E}'
                | '\u{2060}'..='\u{2064}'
                | '\u{2066}'..='\u{206F}'
                | '\u{FEFF}'
                | '\u{FFF9}'..='\u{FFFB}'
        )
}

/// A map name, robot or label: 1–[`MAX_NAME_CHARS`] characters, not blank, none of them
/// [forbidden](is_forbidden_in_name).
pub fn name(field: &str, value: &str) -> Result<(), ApiError> {
    if value.trim().is_empty() || value.chars().count() > MAX_NAME_CHARS {
        return Err(ApiError::invalid(
            "invalid_name",
            format!("{field} must be 1–{MAX_NAME_CHARS} characters and not blank"),
        ));
    }
    if let Some((at, c)) = value.chars().enumerate().find(|&(_, c)| is_forbidden_in_name(c)) {
        return Err(ApiError::invalid(
            "invalid_name_character",
            format!(
                "{field} contains U+{:04X} at character {at}: control, bidirectional and \
                 zero-width characters are not allowed in names",
                c as u32
            ),
        ));
    }
    Ok(())
}

/// A relocalization's echoed frame fields: a finite `timestamp`, and a `frame_id` of
/// 1–[`lifemap_wire::MAX_FRAME_ID_CHARS`] characters none of which is
/// [forbidden](is_forbidden_in_name) (control, bidirectional, zero-width).
pub fn frame_echo(timestamp: Option<f64>, frame_id: Option<&str>) -> Result<(), ApiError> {
    if let Some(t) = timestamp {
        finite(&[t], "timestamp")?;
    }
    let Some(id) = frame_id else { return Ok(()) };
    let max = lifemap_wire::MAX_FRAME_ID_CHARS;
    if id.is_empty() || id.chars().count() > max {
        return Err(ApiError::invalid(
            "invalid_frame_id",
            format!("frame_id must be 1–{max} characters"),
        ));
    }
    if let Some((at, c)) = id.chars().enumerate().find(|&(_, c)| is_forbidden_in_name(c)) {
        return Err(ApiError::invalid(
            "invalid_frame_id",
            format!(
                "frame_id contains U+{:04X} at character {at}: control, bidirectional and \
                 zero-width characters are not allowed",
                c as u32
            ),
        ));
    }
    Ok(())
}

pub fn pose(p: &PoseDto, what: &str) -> Result<Pose, ApiError> {
    finite(&p.position, &format!("{what}.position"))?;
    finite(&p.orientation, &format!("{what}.orientation"))?;
    let norm = p.orientation.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(ApiError::invalid(
            "invalid_quaternion",
            format!(
                "{what}.orientation has norm {norm:.6}; a unit quaternion [qx, qy, qz, qw] is \
                 required (within {QUATERNION_TOLERANCE})"
            ),
        ));
    }
    Ok(se3::from_position_quaternion(p.position, p.orientation))
}

pub fn camera(c: &CameraDto) -> Result<Camera, ApiError> {
    finite(&[c.fx, c.fy, c.cx, c.cy], "camera")?;
    if let Some(d) = &c.distortion {
        finite(d, "camera.distortion")?;
    }
    if c.fx <= 0.0 || c.fy <= 0.0 {
        return Err(ApiError::invalid(
            "invalid_camera",
            format!("focal lengths must be positive (fx = {}, fy = {})", c.fx, c.fy),
        ));
    }
    if c.width == 0 || c.height == 0 {
        return Err(ApiError::invalid("invalid_camera", "image width and height must be positive"));
    }
    Ok(Camera {
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
        width: c.width,
        height: c.height,
        distortion: c.distortion,
    })
}

/// At most `max` keypoints (or descriptors) in one query or keyframe (`Limits::max_keypoints`).
pub fn keypoint_count(n: usize, max: usize, what: &str) -> Result<(), ApiError> {
    if n > max {
        return Err(ApiError::invalid(
            "too_many_keypoints",
            format!("{what} has {n} keypoints (at most {max})"),
        ));
    }
    Ok(())
}

/// At most `max` keypoints `[x, y, octave, angle]`, inside the image, octave an integer 0–255,
/// angle −1 or within [0, 360].
pub fn keypoints(
    raw: &[[f64; 4]],
    cam: &Camera,
    max: usize,
    what: &str,
) -> Result<Vec<Keypoint>, ApiError> {
    keypoint_count(raw.len(), max, what)?;
    raw.iter()
        .enumerate()
        .map(|(i, k)| {
            finite(k, &format!("{what}.keypoints[{i}]"))?;
            let [x, y, octave, angle] = *k;
            if !cam.contains(x, y) {
                return Err(ApiError::invalid(
                    "keypoint_outside_image",
                    format!(
                        "{what}.keypoints[{i}] = ({x}, {y}) lies outside the {}×{} image",
                        cam.width, cam.height
                    ),
                ));
            }
            if octave.fract() != 0.0 || !(0.0..=255.0).contains(&octave) {
                return Err(ApiError::invalid(
                    "invalid_keypoint",
                    format!("{what}.keypoints[{i}] octave {octave} is not an integer 0–255"),
                ));
            }
            if angle != -1.0 && !(0.0..=360.0).contains(&angle) {
                return Err(ApiError::invalid(
                    "invalid_keypoint",
                    format!("{what}.keypoints[{i}] angle {angle} is not −1 or within [0, 360]"),
                ));
            }
            Ok(Keypoint { x: x as f32, y: y as f32, octave: octave as u8, angle: angle as f32 })
        })
        .collect()
}

/// Standard base64 of exactly `32 × n` bytes.
pub fn descriptors(b64: &str, n: usize, what: &str) -> Result<Vec<Descriptor>, ApiError> {
    let bytes = BASE64.decode(b64.as_bytes()).map_err(|e| {
        ApiError::bad_request("invalid_base64", format!("{what}.descriptors is not base64: {e}"))
    })?;
    if bytes.len() != n * Descriptor::BYTES {
        return Err(ApiError::invalid(
            "descriptor_length_mismatch",
            format!(
                "{what}.descriptors has {} bytes; {n} keypoints need {}",
                bytes.len(),
                n * Descriptor::BYTES
            ),
        ));
    }
    Descriptor::vec_from_bytes(&bytes)
        .ok_or_else(|| ApiError::internal("descriptor bytes of checked length did not split"))
}

/// A retrieval query's descriptors: `32 × keypoints` bytes, or any multiple of 32 when no
/// keypoints are sent; either count is capped at `max_keypoints`.
pub fn retrieval_descriptors(
    body: &RetrieveRequest,
    max_keypoints: usize,
) -> Result<Vec<Descriptor>, ApiError> {
    // Base64 length × 3/4 bounds the decoded bytes: cap before decoding.
    let sent = body.keypoints.len().max(body.descriptors.len() / 4 * 3 / 32);
    keypoint_count(sent, max_keypoints, "query")?;
    if !body.keypoints.is_empty() {
        return descriptors(&body.descriptors, body.keypoints.len(), "query");
    }
    let bytes = BASE64
        .decode(body.descriptors.as_bytes())
        .map_err(|e| ApiError::bad_request("invalid_base64", format!("query.descriptors: {e}")))?;
    Descriptor::vec_from_bytes(&bytes).ok_or_else(|| {
        ApiError::invalid("descriptor_length_mismatch", "descriptor bytes are not a multiple of 32")
    })
}

fn keyframe(
    k: &KeyframeUpload,
    index: usize,
    max_keypoints: usize,
) -> Result<NewKeyframe, ApiError> {
    let what = format!("keyframes[{index}]");
    if k.client_id.is_empty() || k.client_id.len() > MAX_CLIENT_ID_BYTES {
        return Err(ApiError::invalid(
            "invalid_client_id",
            format!("{what}.client_id must be 1–{MAX_CLIENT_ID_BYTES} bytes"),
        ));
    }
    finite(&[k.timestamp], &format!("{what}.timestamp"))?;
    let pose = pose(&k.pose, &format!("{what}.pose"))?;
    let camera = camera(&k.camera)?;
    let keypoints = keypoints(&k.keypoints, &camera, max_keypoints, &what)?;
    let n = keypoints.len();
    let descriptors = descriptors(&k.descriptors, n, &what)?;
    if let Some(l) = &k.landmarks {
        if l.len() != n {
            return Err(ApiError::invalid(
                "landmarks_length_mismatch",
                format!("{what}.landmarks has {} entries for {n} keypoints", l.len()),
            ));
        }
        if let Some(bad) = l.iter().flatten().find(|&&id| id > i64::MAX as u64) {
            return Err(ApiError::invalid(
                "invalid_landmark",
                format!("{what}.landmarks has id {bad} beyond 2^63 − 1"),
            ));
        }
    }
    if let Some(d) = &k.depth {
        if d.len() != n {
            return Err(ApiError::invalid(
                "depth_length_mismatch",
                format!("{what}.depth has {} entries for {n} keypoints", d.len()),
            ));
        }
        for (i, z) in d.iter().enumerate() {
            if let Some(z) = z {
                finite(&[*z], &format!("{what}.depth[{i}]"))?;
                if *z <= 0.0 {
                    return Err(ApiError::invalid(
                        "invalid_depth",
                        format!("{what}.depth[{i}] = {z} must be positive"),
                    ));
                }
            }
        }
    }
    // A keypoint's point: its landmark if given, else a point made from its depth, else none.
    let points = (0..n)
        .map(|i| {
            if let Some(id) = k.landmarks.as_ref().and_then(|l| l[i]) {
                return PointSource::Landmark(id);
            }
            match k.depth.as_ref().and_then(|d| d[i]) {
                Some(z) => PointSource::Depth(z),
                None => PointSource::None,
            }
        })
        .collect();
    Ok(NewKeyframe {
        client_id: k.client_id.clone(),
        timestamp: k.timestamp,
        pose,
        camera,
        keypoints,
        descriptors,
        points,
        bow: None,
        place: None,
    })
}

/// A whole upload batch: at most `max_keyframes` keyframes of at most `max_keypoints` each.
pub fn batch(
    b: &KeyframeBatch,
    max_keyframes: usize,
    max_keypoints: usize,
) -> Result<NewBatch, ApiError> {
    if b.keyframes.len() > max_keyframes {
        return Err(ApiError::invalid(
            "batch_too_large",
            format!("{} keyframes in one batch (at most {max_keyframes})", b.keyframes.len()),
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for k in &b.keyframes {
        if !seen.insert(k.client_id.as_str()) {
            return Err(ApiError::invalid(
                "duplicate_client_id",
                format!("client_id {:?} appears twice in one batch", k.client_id),
            ));
        }
    }
    let keyframes = b
        .keyframes
        .iter()
        .enumerate()
        .map(|(i, k)| keyframe(k, i, max_keypoints))
        .collect::<Result<_, _>>()?;
    let mut ids = std::collections::HashSet::new();
    let mut points = Vec::with_capacity(b.points.len());
    for (i, p) in b.points.iter().enumerate() {
        finite(&p.position, &format!("points[{i}].position"))?;
        if p.id > i64::MAX as u64 {
            return Err(ApiError::invalid("invalid_landmark", format!("points[{i}].id too large")));
        }
        if !ids.insert(p.id) {
            return Err(ApiError::invalid(
                "duplicate_point",
                format!("point {} appears twice in `points`", p.id),
            ));
        }
        points.push((p.id, p.position));
    }
    Ok(NewBatch { keyframes, points, ..NewBatch::default() })
}

/// One frame's query for `POST /relocalize`, validated.
/// The frame of a relocalization body; its `session` is the caller's to resolve (`None` here).
pub fn relocalize_query(
    body: &RelocalizeRequest,
    max_keypoints: usize,
) -> Result<FrameQuery, ApiError> {
    let camera = camera(&body.camera)?;
    let keypoints = keypoints(&body.keypoints, &camera, max_keypoints, "query")?;
    let descriptors = descriptors(&body.descriptors, keypoints.len(), "query")?;
    let prior = body.prior.as_ref().map(prior).transpose()?;
    Ok(FrameQuery { camera, keypoints, descriptors, prior, session: None })
}

fn prior(p: &PriorDto) -> Result<PosePrior, ApiError> {
    let t_map_camera = pose(&p.pose, "prior.pose")?;
    if p.covariance.len() != 36 {
        return Err(ApiError::invalid(
            "invalid_covariance",
            format!("prior.covariance has {} numbers; 36 are required", p.covariance.len()),
        ));
    }
    finite(&p.covariance, "prior.covariance")?;
    Ok(PosePrior { t_map_camera, covariance: nalgebra::Matrix6::from_row_slice(&p.covariance) })
}
