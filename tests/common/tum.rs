//! A one-keyframe RGB-D map on a server: TUM fr1/xyz frame 0 (ORB features, registered depth,
//! ground-truth pose), relocalized by frame 1 (0.1 s later: 3.7 cm, 2.2° away). The server must
//! verify small maps exhaustively ([`api`]): a vocabulary cannot be trained on one image.

use std::path::PathBuf;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use lifemap::api::ApiConfig;
use lifemap::api::dto::{CameraDto, KeyframeBatch, KeyframeUpload, PoseDto};
use lifemap::client::{Client, WireFormat};
use lifemap::features::Descriptor;
use lifemap::geometry::{Pose, se3};
use lifemap::orb::{GrayImage, OrbConfig, OrbExtractor};
use nalgebra::UnitQuaternion;

pub fn data_dir() -> PathBuf {
    let dir = std::env::var_os("LIFEMAP_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    assert!(dir.is_dir(), "shared data not found at {} (set LIFEMAP_DATA)", dir.display());
    dir
}

/// Server settings under which a one-keyframe map without a vocabulary relocalizes.
pub fn api() -> ApiConfig {
    ApiConfig { verify_all_max_keyframes: 150, ..ApiConfig::default() }
}

/// The fr1 camera with its distortion.
pub fn camera() -> CameraDto {
    CameraDto {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
        width: 640,
        height: 480,
        distortion: Some([0.2624, -0.9531, -0.0054, 0.0026, 1.1633]),
    }
}

/// `--camera` of the CLI for [`camera`].
pub const CAMERA_ARG: &str = "517.3,516.5,318.6,255.3,0.2624,-0.9531,-0.0054,0.0026,1.1633";

/// TUM ground truth (camera-to-world) interpolated at `t`.
pub fn truth(t: f64) -> Pose {
    let text = std::fs::read_to_string(data_dir().join("tum_fr1_xyz/groundtruth.txt"))
        .expect("groundtruth.txt");
    let rows: Vec<Vec<f64>> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|x| x.parse().expect("number")).collect())
        .collect();
    let k = rows.iter().position(|r| r[0] > t).expect("t inside the trajectory");
    let (a, b) = (&rows[k - 1], &rows[k]);
    let s = (t - a[0]) / (b[0] - a[0]);
    let pa = se3::from_position_quaternion([a[1], a[2], a[3]], [a[4], a[5], a[6], a[7]]);
    let pb = se3::from_position_quaternion([b[1], b[2], b[3]], [b[4], b[5], b[6], b[7]]);
    let pos = pa.translation.vector.lerp(&pb.translation.vector, s);
    let rot: UnitQuaternion<f64> = pa.rotation.slerp(&pb.rotation, s);
    Pose::from_parts(pos.into(), rot)
}

/// Frame 1's PNG (the query) and its true pose.
pub fn query() -> (PathBuf, Pose) {
    let path = data_dir().join("tum_fr1_xyz/rgb/1305031102.275326.png");
    (path, truth(1305031102.275326))
}

/// Creates map `name` holding frame 0 as one keyframe with depth, in the map frame; its id.
pub async fn one_keyframe_map(client: &Client, name: &str) -> String {
    let dir = data_dir().join("tum_fr1_xyz");
    let img = GrayImage::open(dir.join("rgb/1305031102.175304.png")).expect("frame 0");
    let f = OrbExtractor::new(OrbConfig::default()).expect("ORB").extract(&img);
    let depth = image::open(dir.join("depth/1305031102.160407.png")).expect("depth").into_luma16();
    let z: Vec<Option<f64>> = f
        .keypoints
        .iter()
        .map(|k| {
            let (u, v) = (k.x.round() as u32, k.y.round() as u32);
            let z = f64::from(depth.get_pixel_checked(u, v)?.0[0]) / 5000.0;
            (0.3..6.0).contains(&z).then_some(z)
        })
        .collect();
    let t = truth(1305031102.175304);
    let q = t.rotation.into_inner().coords;
    let upload = KeyframeUpload {
        client_id: "frame-0".into(),
        timestamp: 1305031102.175304,
        pose: PoseDto {
            position: [t.translation.x, t.translation.y, t.translation.z],
            orientation: [q.x, q.y, q.z, q.w],
        },
        camera: camera(),
        keypoints: f
            .keypoints
            .iter()
            .map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64])
            .collect(),
        descriptors: BASE64.encode(Descriptor::slice_to_bytes(&f.descriptors)),
        landmarks: None,
        depth: Some(z),
    };
    let map = client.create_map(name).await.expect("map").id;
    let session = client.create_session_in(&map, "rgbd", None, true).await.expect("session");
    let batch = KeyframeBatch { keyframes: vec![upload], points: vec![] };
    client.upload(&map, &session.id, &batch, WireFormat::Json).await.expect("upload");
    map
}

/// Position (m) and rotation (°) error of a relocalize answer's pose against `truth`.
pub fn pose_error(answer: &serde_json::Value, truth: &Pose) -> (f64, f64) {
    let pose: PoseDto = serde_json::from_value(answer["pose"].clone()).expect("a pose");
    let est = se3::from_position_quaternion(pose.position, pose.orientation);
    let (rot, dist) = se3::pose_error(&est, truth);
    (dist, rot.to_degrees())
}
