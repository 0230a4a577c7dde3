//! Relocalization on real RGB-D frames with ground truth: build a map from some frames (ORB +
//! depth → 3-D points in the ground-truth world frame), relocalize another frame, and require
//! the accuracy (≤ 5 cm, ≤ 2°) against its ground truth.
//!
//! Datasets where this is physically achievable (overlapping views, registered depth):
//! * TUM fr1/xyz: two frames 0.1 s apart (3.7 cm, 2.2°), depth registered to RGB, mocap truth,
//!   distorted RGB (the camera's distortion model is used). Both directions are tested.
//! * slambook2 ch5: frame 4 against a map of frames 3 and 5 (72 cm / 23 cm away); the poses are
//!   the repo's reconstruction (consistent to ~1–2 cm on 3↔4↔5), so 5 cm / 2° is meaningful.
//!
//! Not used: 7-Scenes stairs (re-compressed JPEGs and unregistered depth: ORB+PnP fails even in
//! OpenCV, see its README) and ICL-NUIM (low texture, wide baselines: 6–38 ORB matches).
//! The vocabulary is trained on TUM fr2/desk images, which none of the queries come from.
//!
//! Data: `LIFEMAP_DATA` or `$CARGO_MANIFEST_DIR/../shared/data`; the tests fail if it is missing.

mod common;

use std::path::{Path, PathBuf};

use lifemap::features::{Descriptor, Keypoint};
use lifemap::geometry::{Camera, Pose, se3};
use lifemap::orb::{GrayImage, OrbConfig, OrbExtractor};
use lifemap::reloc::{InMemoryMap, Query, RelocConfig, RelocStatus, Relocalizer};
use lifemap::retrieval::{KeyframeId, Scoring};
use lifemap::vocab::{TrainParams, Vocabulary, train};
use nalgebra::UnitQuaternion;

fn data_dir() -> PathBuf {
    let dir = std::env::var_os("LIFEMAP_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    assert!(dir.is_dir(), "shared data not found at {} (set LIFEMAP_DATA)", dir.display());
    dir
}

fn features(path: &Path) -> (Vec<Keypoint>, Vec<Descriptor>) {
    let img = GrayImage::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let f = OrbExtractor::new(OrbConfig::default()).expect("default ORB config").extract(&img);
    (f.keypoints, f.descriptors)
}

/// A 16-bit depth image as metres per pixel (0 = invalid).
struct Depth {
    width: usize,
    height: usize,
    metres: Vec<f32>,
}

impl Depth {
    fn png(path: &Path, scale: f32) -> Depth {
        let img =
            image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_luma16();
        let (w, h) = img.dimensions();
        Depth {
            width: w as usize,
            height: h as usize,
            metres: img.as_raw().iter().map(|&v| v as f32 / scale).collect(),
        }
    }

    /// Binary PGM (P5), 16-bit big-endian samples.
    fn pgm(path: &Path, scale: f32) -> Depth {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut fields = Vec::new();
        let mut pos = 0;
        while fields.len() < 4 {
            while bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            let start = pos;
            while !bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            fields.push(String::from_utf8_lossy(&bytes[start..pos]).to_string());
        }
        pos += 1;
        assert_eq!(fields[0], "P5");
        let (w, h): (usize, usize) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
        assert_eq!(fields[3], "65535");
        let metres = bytes[pos..pos + 2 * w * h]
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]) as f32 / scale)
            .collect();
        Depth { width: w, height: h, metres }
    }

    /// Depth at the nearest pixel, `None` when invalid or out of range (0.3–6 m).
    fn at(&self, kp: &Keypoint) -> Option<f32> {
        let (u, v) = (kp.x.round() as i64, kp.y.round() as i64);
        if u < 0 || v < 0 || u as usize >= self.width || v as usize >= self.height {
            return None;
        }
        let z = self.metres[v as usize * self.width + u as usize];
        (0.3..6.0).contains(&z).then_some(z)
    }
}

fn vocabulary() -> Vocabulary {
    let dir = data_dir().join("tum_fr2_desk/rgb");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("fr2/desk images")
        .map(|e| e.expect("dir entry").path())
        .collect();
    files.sort();
    let docs: Vec<Vec<Descriptor>> = files.iter().step_by(2).map(|p| features(p).1).collect();
    assert!(docs.len() >= 8);
    train(&docs, &TrainParams { branching: 10, depth: 4, ..TrainParams::default() })
        .expect("vocabulary trains")
}

struct Frame {
    rgb: PathBuf,
    depth: Option<Depth>,
    truth: Pose,
}

/// Map from `map_frames` (in the world frame of the ground truth), relocalize `query`; returns
/// (rotation error °, position error m).
fn relocalize(camera: &Camera, map_frames: &[Frame], query: &Frame) -> (f64, f64) {
    let vocab = vocabulary();
    let config = RelocConfig::default();
    let mut map = InMemoryMap::new(config.levels_up);
    let world = map.add_session(Some(Pose::identity()));
    let mut next_point = 0;
    for (i, f) in map_frames.iter().enumerate() {
        let (kps, ds) = features(&f.rgb);
        let depth = f.depth.as_ref().expect("map frames have depth");
        let z: Vec<Option<f32>> = kps.iter().map(|k| depth.at(k)).collect();
        assert!(z.iter().flatten().count() > 300, "too little depth");
        next_point = map
            .add_rgbd_keyframe(
                world,
                KeyframeId(i as i64),
                f.truth,
                camera,
                kps,
                ds,
                &z,
                next_point,
                &vocab,
            )
            .expect("keyframe");
    }
    let index = map.build_index(Scoring::L1).expect("index");
    let (kps, ds) = features(&query.rgb);
    let out = Relocalizer::new(config)
        .unwrap()
        .relocalize(
            &map,
            &index,
            &vocab,
            &Query { camera: *camera, keypoints: &kps, descriptors: &ds, prior: None },
        )
        .expect("valid query");
    assert_eq!(out.status, RelocStatus::Localized, "{}", out.reason);
    let (rot, dist) = se3::pose_error(&out.pose.unwrap(), &query.truth);
    eprintln!(
        "{}: {} inliers / {} correspondences, error {:.2} cm {:.3}°, {} µs total",
        query.rgb.display(),
        out.inliers,
        out.correspondences,
        dist * 100.0,
        rot.to_degrees(),
        out.timings_us.total
    );
    assert!(out.covariance.is_some());
    (rot.to_degrees(), dist)
}

/// TUM ground truth (`t tx ty tz qx qy qz qw`, camera-to-world) interpolated at `t`.
fn tum_truth(t: f64) -> Pose {
    let text = std::fs::read_to_string(data_dir().join("tum_fr1_xyz/groundtruth.txt"))
        .expect("groundtruth.txt");
    let rows: Vec<[f64; 8]> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]]
        })
        .collect();
    let k = rows.iter().position(|r| r[0] > t).expect("t inside the trajectory");
    let (a, b) = (rows[k - 1], rows[k]);
    let s = (t - a[0]) / (b[0] - a[0]);
    let pa = se3::from_position_quaternion([a[1], a[2], a[3]], [a[4], a[5], a[6], a[7]]);
    let pb = se3::from_position_quaternion([b[1], b[2], b[3]], [b[4], b[5], b[6], b[7]]);
    let pos = pa.translation.vector.lerp(&pb.translation.vector, s);
    let rot: UnitQuaternion<f64> = pa.rotation.slerp(&pb.rotation, s);
    Pose::from_parts(pos.into(), rot)
}

fn tum_camera() -> Camera {
    let mut cam = Camera::pinhole(517.3, 516.5, 318.6, 255.3, 640, 480);
    cam.distortion = Some([0.2624, -0.9531, -0.0054, 0.0026, 1.1633]);
    cam
}

fn tum_frame(rgb: &str, depth: &str) -> Frame {
    let d = data_dir().join("tum_fr1_xyz");
    Frame {
        rgb: d.join(format!("rgb/{rgb}.png")),
        depth: Some(Depth::png(&d.join(format!("depth/{depth}.png")), 5000.0)),
        // Depth is captured ~13 ms before the RGB image; the RGB time is the frame's.
        truth: tum_truth(rgb.parse().unwrap()),
    }
}

#[test]
fn tum_fr1_xyz_relocalizes_within_5_cm_and_2_degrees_both_ways() {
    let a = tum_frame("1305031102.175304", "1305031102.160407");
    let b = tum_frame("1305031102.275326", "1305031102.262886");
    let cam = tum_camera();
    for (map, query) in [(&a, &b), (&b, &a)] {
        let frames = [Frame {
            rgb: map.rgb.clone(),
            depth: map.depth.as_ref().map(|d| Depth {
                width: d.width,
                height: d.height,
                metres: d.metres.clone(),
            }),
            truth: map.truth,
        }];
        let q = Frame { rgb: query.rgb.clone(), depth: None, truth: query.truth };
        let (deg, m) = relocalize(&cam, &frames, &q);
        assert!(deg < 2.0 && m < 0.05, "{deg}° {m} m");
    }
}

fn slambook_frame(i: usize, with_depth: bool) -> Frame {
    let d = data_dir().join("slambook2_ch5_rgbd");
    let text = std::fs::read_to_string(d.join("pose.txt")).expect("pose.txt");
    let v: Vec<f64> = text
        .lines()
        .nth(i - 1)
        .expect("pose line")
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    Frame {
        rgb: d.join(format!("color/{i}.png")),
        depth: with_depth.then(|| Depth::pgm(&d.join(format!("depth/{i}.pgm")), 1000.0)),
        truth: se3::from_position_quaternion([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]]),
    }
}

#[test]
fn slambook2_frame_4_relocalizes_against_frames_3_and_5() {
    let cam = Camera::pinhole(518.0, 519.0, 325.5, 253.5, 640, 480);
    let map = [slambook_frame(3, true), slambook_frame(5, true)];
    let (deg, m) = relocalize(&cam, &map, &slambook_frame(4, false));
    assert!(deg < 2.0 && m < 0.05, "{deg}° {m} m");
    // Sanity of the frame convention: the query is ~23 cm from frame 5, so a 5 cm answer is
    // not "the keyframe's own pose".
    let d = (slambook_frame(4, false).truth.translation.vector
        - slambook_frame(5, false).truth.translation.vector)
        .norm();
    assert!(d > 0.15, "{d}");
}

/// The smallest map there is: one RGB-D keyframe (TUM fr1/xyz frame 0 with depth) uploaded to a
/// server relocalizes frame 1 to ≤ 5 cm / 2°: on the generic vocabulary a new map starts with
/// (retrieval), and on a server without it by verifying its one keyframe. Training a vocabulary
/// on its single image is refused (every idf would be 0).
#[tokio::test]
async fn a_one_keyframe_map_relocalizes_the_next_frame() {
    one_keyframe_map_relocalizes_the_next_frame(lifemap::api::ApiConfig::default(), false).await;
    // The exhaustive search is off by default (not yet precise on aliased maps): enabled here.
    let api = lifemap::api::ApiConfig {
        generic_vocabulary: false,
        verify_all_max_keyframes: 150,
        ..Default::default()
    };
    one_keyframe_map_relocalizes_the_next_frame(api, true).await;
}

async fn one_keyframe_map_relocalizes_the_next_frame(
    api: lifemap::api::ApiConfig,
    exhaustive: bool,
) {
    use base64::Engine;
    use base64::engine::general_purpose::STANDARD as BASE64;
    use lifemap::api::dto::{CameraDto, KeyframeBatch, KeyframeUpload, PoseDto};
    use lifemap::client::WireFormat;
    use serde_json::{Value, json};

    let frame0 = tum_frame("1305031102.175304", "1305031102.160407");
    let frame1 = tum_frame("1305031102.275326", "1305031102.262886");
    let cam = tum_camera();
    let camera = CameraDto {
        fx: cam.fx,
        fy: cam.fy,
        cx: cam.cx,
        cy: cam.cy,
        width: cam.width,
        height: cam.height,
        distortion: cam.distortion,
    };
    let keypoints = |kps: &[Keypoint]| -> Vec<[f64; 4]> {
        kps.iter().map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64]).collect()
    };
    let (kps, ds) = features(&frame0.rgb);
    let depth = frame0.depth.as_ref().expect("frame 0 has depth");
    let z: Vec<Option<f64>> = kps.iter().map(|k| depth.at(k).map(f64::from)).collect();
    assert!(z.iter().flatten().count() > 300, "too little depth");
    let t = frame0.truth;
    let q = t.rotation.into_inner().coords;
    let upload = KeyframeUpload {
        client_id: "frame-0".into(),
        timestamp: 1305031102.175304,
        pose: PoseDto {
            position: [t.translation.x, t.translation.y, t.translation.z],
            orientation: [q.x, q.y, q.z, q.w],
        },
        camera,
        keypoints: keypoints(&kps),
        descriptors: BASE64.encode(Descriptor::slice_to_bytes(&ds)),
        landmarks: None,
        depth: Some(z),
    };

    let server = common::TestServer::start_with(api).await;
    let client = server.client();
    let map = client.create_map("one-keyframe").await.unwrap();
    let session = client.create_session_in(&map.id, "rgbd", None, true).await.unwrap();
    let batch = KeyframeBatch { keyframes: vec![upload], points: vec![] };
    client.upload(&map.id, &session.id, &batch, WireFormat::Json).await.unwrap();
    let trained = client.train_vocabulary(&map.id, 10, 4).await;
    let err = trained.expect_err("a one-image vocabulary is refused").to_string();
    assert!(err.contains("at least 2"), "{err}");

    let (kps1, ds1) = features(&frame1.rgb);
    let res = client
        .http()
        .post(client.url(&format!("/v1/maps/{}/relocalize", map.id)))
        .json(&json!({
            "camera": camera,
            "keypoints": keypoints(&kps1),
            "descriptors": BASE64.encode(Descriptor::slice_to_bytes(&ds1)),
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    let r: Value = res.json().await.unwrap();
    assert_eq!(r["status"], "localized", "{r}");
    assert_eq!(r["retrieval"]["exhaustive"], exhaustive, "{r}");
    assert_eq!(r["retrieval"]["candidates"], 1, "{r}");
    let pose: PoseDto = serde_json::from_value(r["pose"].clone()).unwrap();
    let est = se3::from_position_quaternion(pose.position, pose.orientation);
    let (rot, dist) = se3::pose_error(&est, &frame1.truth);
    eprintln!(
        "one-keyframe map ({}): {} inliers, {:.2} cm, {:.3}°",
        if exhaustive { "every keyframe verified" } else { "generic vocabulary" },
        r["inliers"],
        dist * 100.0,
        rot.to_degrees()
    );
    assert!(rot.to_degrees() < 2.0 && dist < 0.05, "{}° {} m", rot.to_degrees(), dist);
}
