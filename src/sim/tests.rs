//! The simulator's files: session and query files round-trip through JSON, `run` writes them.

use std::sync::OnceLock;

use super::file::{FileOptions, QueriesFile, SessionFile};
use super::run::{Preset, RunError, SimArgs, run};
use super::*;

fn small() -> &'static SimOutput {
    static OUT: OnceLock<SimOutput> = OnceLock::new();
    OUT.get_or_init(|| simulate(&SimConfig::small()).expect("the small preset is valid"))
}

#[test]
fn session_file_round_trips_through_json() {
    let out = small();
    let s = &out.sessions[1];
    let file = SessionFile::from_session(s, out.config.seed, FileOptions::default());
    let json = serde_json::to_string(&file).expect("serialises");
    let back: SessionFile = serde_json::from_str(&json).expect("parses");
    assert_eq!(back.name, "session-1");
    assert_eq!(back.label, "night");
    assert_eq!(back.keyframes.len(), s.keyframes.len());
    assert_eq!(back.points.len(), s.points.len());
    assert_eq!(back.ground_truth.len(), s.keyframes.len());
    for (kf, k) in back.keyframes.iter().zip(&s.keyframes) {
        let d = kf.decode().expect("consistent");
        assert_eq!(d.client_id, k.client_id);
        assert_eq!(d.descriptors, k.descriptors);
        assert_eq!(d.landmarks.as_ref(), Some(&k.landmarks));
        assert_eq!(d.keypoints.len(), k.keypoints.len());
        for (a, b) in d.keypoints.iter().zip(&k.keypoints) {
            assert!(
                (a.x - b.x).abs() < 1e-4
                    && (a.y - b.y).abs() < 1e-4
                    && a.octave == b.octave
                    && (a.angle - b.angle).abs() < 1e-3
            );
        }
        let (dr, dt) = crate::geometry::se3::pose_error(&d.pose, &k.pose);
        assert!(dr < 1e-12 && dt < 1e-12);
        assert!((d.timestamp - k.timestamp).abs() < 1e-6);
    }
    // The body has exactly the documented field names.
    let v: serde_json::Value = serde_json::from_str(&json).expect("json");
    let kf = &v["keyframes"][0];
    for key in [
        "client_id",
        "timestamp",
        "pose",
        "camera",
        "keypoints",
        "descriptors",
        "landmarks",
        "depth",
    ] {
        assert!(kf.get(key).is_some(), "missing {key}");
    }
    assert_eq!(kf["camera"]["width"], 640);
    assert!(kf["camera"].get("distortion").is_none());
    assert_eq!(kf["keypoints"][0].as_array().map(Vec::len), Some(4));
    assert!(v["points"][0].get("id").is_some() && v["ground_truth"][0].get("pose").is_some());
}

#[test]
fn file_options_omit_depth_and_landmarks() {
    let out = small();
    let s = &out.sessions[0];
    let lean = SessionFile::from_session(
        s,
        1,
        FileOptions { include_depth: false, include_landmarks: false },
    );
    let json = serde_json::to_string(&lean).expect("serialises");
    assert!(!json.contains("\"depth\"") && !json.contains("\"landmarks\""));
    assert!(lean.points.is_empty());
    let back: SessionFile = serde_json::from_str(&json).expect("parses");
    assert!(back.keyframes[0].decode().expect("consistent").depth.is_none());
}

#[test]
fn queries_file_round_trips_and_inconsistent_files_are_rejected() {
    let out = small();
    let file = QueriesFile::from_queries(&out.queries, 1, &out.sessions[0].world_from_session);
    let json = serde_json::to_string(&file).expect("serialises");
    let back: QueriesFile = serde_json::from_str(&json).expect("parses");
    assert_eq!(back.queries.len(), out.queries.len());
    for (qf, q) in back.queries.iter().zip(&out.queries) {
        let d = qf.decode().expect("consistent");
        assert_eq!(
            (d.id.as_str(), d.appearance, d.in_map),
            (q.id.as_str(), q.appearance, q.in_map)
        );
        assert_eq!(d.descriptors, q.descriptors);
        let (dr, dt) = crate::geometry::se3::pose_error(&d.ground_truth, &q.ground_truth);
        assert!(dr < 1e-12 && dt < 1e-12);
    }
    let mut bad = back.queries[0].clone();
    bad.keypoints.pop();
    assert!(matches!(bad.decode(), Err(FileError::DescriptorCount { .. })));
    let mut bad = back.queries[0].clone();
    bad.descriptors.push('!');
    assert!(matches!(bad.decode(), Err(FileError::Base64 { .. })));
    let mut bad = back.queries[0].clone();
    bad.appearance = "dusk".into();
    assert!(matches!(bad.decode(), Err(FileError::Appearance { .. })));
}

#[test]
fn run_writes_the_files_and_rejects_bad_arguments() {
    let dir = std::env::temp_dir().join(format!("lifemap-sim-test-{}", std::process::id()));
    let args = SimArgs {
        seed: 9,
        out_dir: dir.clone(),
        preset: Preset::Small,
        bays: Some(4),
        sessions: vec![Appearance::Day, Appearance::PalletsMoved],
        queries: Some(10),
        omit_depth: true,
        ..SimArgs::default()
    };
    let summary = run(&args).expect("runs");
    assert_eq!(summary.sessions.len(), 2);
    assert_eq!(summary.queries_in_map + summary.queries_out_of_map, 10);
    let text = std::fs::read_to_string(dir.join("session-1.json")).expect("written");
    let file: SessionFile = serde_json::from_str(&text).expect("parses");
    assert_eq!(file.label, "pallets_moved");
    assert_eq!(file.keyframes.len(), summary.sessions[1].keyframes);
    assert!(file.keyframes[0].depth.is_none() && file.keyframes[0].landmarks.is_some());
    let q: QueriesFile =
        serde_json::from_str(&std::fs::read_to_string(dir.join("queries.json")).expect("written"))
            .expect("parses");
    assert_eq!(q.queries.len(), 10);
    std::fs::remove_dir_all(&dir).expect("cleanup");

    let bad = SimArgs { unique_fraction: Some(1.5), ..args.clone() };
    assert!(matches!(run(&bad), Err(RunError::Sim(SimError::InvalidConfig(_)))));
    let bad = SimArgs { aisles: Some(0), ..args };
    assert!(matches!(bad.config(), Err(SimError::InvalidConfig(_))));
}
