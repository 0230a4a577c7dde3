//! `lifemap relocalize --map M --camera fx,fy,cx,cy[,k1,k2,p1,p2,k3] IMAGE`: ORB features
//! extracted here (the server's default extractor settings) and sent as the normal relocalize
//! request, or with `--server-side` the image itself for the server to extract.

use std::fmt::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use base64::Engine;
use clap::Args;
use serde_json::Value;

use super::{Remote, cell, num, print_json, resolve_map};
use crate::api::dto::{CameraDto, RelocalizeRequest};

#[derive(Debug, Args)]
pub struct RelocalizeArgs {
    #[command(flatten)]
    pub remote: Remote,
    /// Map id or name.
    #[arg(long)]
    pub map: String,
    /// Intrinsics in pixels and optional OpenCV distortion: `fx,fy,cx,cy[,k1,k2,p1,p2,k3]`
    /// (missing distortion coefficients are 0).
    #[arg(long, value_delimiter = ',', required = true, allow_negative_numbers = true)]
    pub camera: Vec<f64>,
    /// Record the attempt for this session (a robot's own session).
    #[arg(long)]
    pub session: Option<String>,
    /// Send the image and let the server extract the features.
    #[arg(long)]
    pub server_side: bool,
    /// The frame's timestamp (echoed back).
    #[arg(long)]
    pub timestamp: Option<f64>,
    /// The client's id of the frame (echoed back).
    #[arg(long)]
    pub frame_id: Option<String>,
    /// A PNG or JPEG.
    pub image: PathBuf,
}

/// The camera of `--camera` for an image of `width × height`.
pub fn camera(values: &[f64], width: u32, height: u32) -> anyhow::Result<CameraDto> {
    if !(4..=9).contains(&values.len()) {
        bail!("--camera takes fx,fy,cx,cy and up to 5 distortion coefficients k1,k2,p1,p2,k3");
    }
    let mut distortion = [0.0; 5];
    distortion[..values.len() - 4].copy_from_slice(&values[4..]);
    Ok(CameraDto {
        fx: values[0],
        fy: values[1],
        cx: values[2],
        cy: values[3],
        width,
        height,
        distortion: (values.len() > 4).then_some(distortion),
    })
}

/// `image/png` or `image/jpeg` from the file's first bytes.
fn content_type(bytes: &[u8]) -> anyhow::Result<&'static str> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Ok("image/png")
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Ok("image/jpeg")
    } else {
        bail!("the image is neither PNG nor JPEG")
    }
}

pub async fn run_relocalize(args: RelocalizeArgs) -> anyhow::Result<()> {
    let client = args.remote.client()?;
    let map = resolve_map(&client, &args.map).await?;
    let answer = if args.server_side {
        let bytes = std::fs::read(&args.image)
            .with_context(|| format!("reading {}", args.image.display()))?;
        let kind = content_type(&bytes)?;
        // The server takes width and height from the image.
        let cam = camera(&args.camera, 0, 0)?;
        let mut query = vec![
            ("fx", cam.fx.to_string()),
            ("fy", cam.fy.to_string()),
            ("cx", cam.cx.to_string()),
            ("cy", cam.cy.to_string()),
        ];
        if let Some(d) = cam.distortion {
            for (name, k) in ["k1", "k2", "p1", "p2", "k3"].into_iter().zip(d) {
                query.push((name, k.to_string()));
            }
        }
        if let Some(t) = args.timestamp {
            query.push(("timestamp", t.to_string()));
        }
        if let Some(id) = &args.frame_id {
            query.push(("frame_id", id.clone()));
        }
        if let Some(s) = &args.session {
            query.push(("session", s.clone()));
        }
        client.relocalize_image(&map, kind, bytes, &query).await?
    } else {
        let path = args.image.clone();
        let (width, height, features) = tokio::task::spawn_blocking(move || {
            use crate::orb::{GrayImage, OrbConfig, OrbExtractor};
            let image = GrayImage::open(&path)?;
            let extractor = OrbExtractor::new(OrbConfig::default())?;
            anyhow::Ok((image.width() as u32, image.height() as u32, extractor.extract(&image)))
        })
        .await??;
        let request = RelocalizeRequest {
            camera: camera(&args.camera, width, height)?,
            keypoints: features
                .keypoints
                .iter()
                .map(|k| [f64::from(k.x), f64::from(k.y), f64::from(k.octave), f64::from(k.angle)])
                .collect(),
            descriptors: base64::engine::general_purpose::STANDARD
                .encode(crate::features::Descriptor::slice_to_bytes(&features.descriptors)),
            prior: None,
            session: args.session.clone(),
            timestamp: args.timestamp,
            frame_id: args.frame_id.clone(),
        };
        let mut answer = client.relocalize(&map, &request).await?;
        answer["features"] = features.keypoints.len().into();
        answer
    };
    if args.remote.json {
        return print_json(&answer);
    }
    print!("{}", relocalize_summary(&answer));
    Ok(())
}

/// A relocalize answer as text: status and reason, pose (t and quaternion) when localized,
/// inliers, false-accept probability, matched keyframe.
pub fn relocalize_summary(r: &Value) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "status: {} ({})", cell(&r["status"]), cell(&r["reason"]));
    let list = |v: &Value, d: usize| -> String {
        v.as_array().into_iter().flatten().map(|x| num(x, d)).collect::<Vec<_>>().join(" ")
    };
    if !r["pose"].is_null() {
        let _ = writeln!(out, "position (m):     {}", list(&r["pose"]["position"], 4));
        let _ = writeln!(out, "quaternion xyzw:  {}", list(&r["pose"]["orientation"], 6));
    }
    let _ = writeln!(
        out,
        "inliers: {} of {} correspondences (threshold {}){}",
        cell(&r["inliers"]),
        cell(&r["correspondences"]),
        cell(&r["inlier_threshold"]),
        r["features"].as_u64().map_or_else(String::new, |n| format!("; {n} features")),
    );
    let p = r["false_accept_probability"]
        .as_f64()
        .map_or_else(|| "-".to_owned(), |p| format!("{p:.3e}"));
    let _ = writeln!(out, "false-accept probability: {p}");
    let _ = writeln!(
        out,
        "keyframe: {}; time {} ms",
        cell(&r["keyframe"]),
        r["timings_us"]["total"].as_f64().map_or_else(|| "-".into(), |t| format!("{:.1}", t / 1e3)),
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn cameras_take_four_to_nine_numbers() {
        let c = camera(&[500.0, 501.0, 320.0, 240.0], 640, 480).unwrap();
        assert_eq!(
            (c.fx, c.fy, c.cx, c.cy, c.width, c.height),
            (500.0, 501.0, 320.0, 240.0, 640, 480)
        );
        assert!(c.distortion.is_none());
        let c = camera(&[1.0, 1.0, 1.0, 1.0, 0.1, -0.2], 2, 2).unwrap();
        assert_eq!(c.distortion, Some([0.1, -0.2, 0.0, 0.0, 0.0]));
        assert!(camera(&[1.0, 2.0, 3.0], 2, 2).is_err());
        assert_eq!(content_type(b"\x89PNG\r\n\x1a\nrest").unwrap(), "image/png");
        assert_eq!(content_type(&[0xFF, 0xD8, 0xFF, 0xE0]).unwrap(), "image/jpeg");
        assert!(content_type(b"GIF89a").is_err());
    }

    #[test]
    fn a_fix_prints_pose_inliers_and_false_accept_probability() {
        let r = json!({"status": "localized", "reason": "57 inliers", "keyframe": "3",
            "pose": {"position": [1.0, 2.0, 3.0], "orientation": [0.0, 0.0, 0.0, 1.0]},
            "inliers": 57, "correspondences": 210, "inlier_threshold": 9,
            "false_accept_probability": 3.1e-12, "timings_us": {"total": 12345}});
        let t = relocalize_summary(&r);
        assert!(t.contains("status: localized (57 inliers)"), "{t}");
        assert!(t.contains("position (m):     1.0000 2.0000 3.0000"), "{t}");
        assert!(t.contains("quaternion xyzw:  0.000000 0.000000 0.000000 1.000000"), "{t}");
        assert!(t.contains("inliers: 57 of 210 correspondences (threshold 9)"), "{t}");
        assert!(t.contains("false-accept probability: 3.100e-12"), "{t}");
        let t = relocalize_summary(&json!({"status": "not_localized", "reason": "no candidates"}));
        assert!(!t.contains("position"), "{t}");
    }
}
