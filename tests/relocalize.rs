//! `POST /v1/maps/{map}/relocalize` end to end: a simulated aliased warehouse is uploaded, a
//! vocabulary trained, and kidnapped queries (in the map and in an aliased area outside it) are
//! answered over HTTP. Precision first: no out-of-map query may be localized and every localized
//! answer must be within 0.5 m / 5° of the truth.

mod common;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use common::TestServer;
use lifemap::client::WireFormat;
use lifemap::features::Descriptor;
use lifemap::geometry::se3;
use lifemap::sim::{self, Appearance, SimConfig};
use serde_json::{Value, json};

#[tokio::test]
async fn kidnapped_queries_are_answered_precision_first() {
    let t = TestServer::start().await;
    let client = t.client();
    let mut config = SimConfig::small();
    config.sessions = vec![Appearance::Day];
    let world = sim::simulate(&config).unwrap();
    let session = &world.sessions[0];
    let file = lifemap::demo::upload_file(session, config.seed).unwrap();
    let map = client.create_map("reloc").await.unwrap();
    let (sid, _) = client.upload_session(&map.id, &file, 30, WireFormat::Bincode).await.unwrap();
    client.train_vocabulary(&map.id, 10, 4).await.unwrap();

    let truth_of: std::collections::HashMap<&str, &lifemap::sim::SimKeyframe> =
        session.keyframes.iter().map(|k| (k.client_id.as_str(), k)).collect();
    let (mut localized, mut in_map_day, mut attempts) = (0, 0, 0);
    let mut a_localized_query: Option<Value> = None;
    for q in world.queries.iter().filter(|q| q.appearance == Appearance::Day) {
        let body = json!({
            "camera": q.camera,
            "keypoints": q.keypoints.iter().map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64]).collect::<Vec<_>>(),
            "descriptors": BASE64.encode(Descriptor::slice_to_bytes(&q.descriptors)),
            "session": sid,
        });
        let res = client
            .http()
            .post(client.url(&format!("/v1/maps/{}/relocalize", map.id)))
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 200);
        let r: Value = res.json().await.unwrap();
        attempts += 1;
        assert!(r["timings_us"]["total"].as_u64().is_some(), "{r}");
        if q.in_map {
            in_map_day += 1;
        }
        if r["status"] != "localized" {
            assert!(r["pose"].is_null());
            continue;
        }
        assert!(q.in_map, "an out-of-map query was localized: {r}");
        assert!(!r["reason"].as_str().unwrap().contains("anchored"), "a framed session: {r}");
        localized += 1;
        a_localized_query.get_or_insert_with(|| body.clone());
        assert!(r["false_accept_probability"].as_f64().unwrap() < 1e-3);
        assert_eq!(r["covariance"].as_array().unwrap().len(), 36);
        // The session drifts, so judge the answer locally: T_kf←cam estimated vs true.
        let kf = client.get_keyframe(&map.id, r["keyframe"].as_str().unwrap()).await.unwrap();
        let map_kf = kf.map_pose.unwrap();
        let t_map_kf = se3::from_position_quaternion(map_kf.position, map_kf.orientation);
        let pose: lifemap::api::dto::PoseDto = serde_json::from_value(r["pose"].clone()).unwrap();
        let t_map_cam = se3::from_position_quaternion(pose.position, pose.orientation);
        let truth = truth_of[kf.client_id.as_str()];
        let est = t_map_kf.inverse() * t_map_cam;
        let want = truth.ground_truth.inverse() * q.ground_truth;
        let (dr, dt) = se3::pose_error(&est, &want);
        assert!(
            dt < 0.5 && dr.to_degrees() < 5.0,
            "wrong answer: {dt:.3} m, {:.2}°",
            dr.to_degrees()
        );
    }
    eprintln!("day queries: {localized} of {in_map_day} in-map localized, {attempts} attempts");
    assert!(in_map_day > 0);
    assert!(localized * 2 >= in_map_day, "recall {localized}/{in_map_day} below one half");
    let logged = t.row_counts().await.into_iter().find(|(n, _)| n == "reloc_attempts").unwrap().1;
    assert_eq!(logged, attempts);

    // A robot that boots relocalizes before it uploads: its new session (not in the map frame,
    // no keyframes) is anchored by the fix, once.
    let boot = client.create_session(&map.id, "boot-robot", None).await.unwrap();
    assert!(!boot.in_map_frame);
    let mut body = a_localized_query.expect("no localized query");
    body["session"] = json!(boot.id);
    let reloc = |body: Value| {
        let client = &client;
        let url = client.url(&format!("/v1/maps/{}/relocalize", map.id));
        async move {
            client.http().post(url).json(&body).send().await.unwrap().json::<Value>().await.unwrap()
        }
    };
    let r = reloc(body.clone()).await;
    assert_eq!(r["status"], "localized", "{r}");
    assert!(r["reason"].as_str().unwrap().contains("session anchored"), "{r}");
    let anchored = client.get_session(&map.id, &boot.id).await.unwrap();
    assert!(anchored.in_map_frame);
    let frame = anchored.map_from_session.unwrap();
    let pose: lifemap::api::dto::PoseDto = serde_json::from_value(r["pose"].clone()).unwrap();
    let (dr, dt) = se3::pose_error(
        &se3::from_position_quaternion(frame.position, frame.orientation),
        &se3::from_position_quaternion(pose.position, pose.orientation),
    );
    assert!(dt < 1e-9 && dr < 1e-9, "anchor {frame:?} is not the fix {pose:?}");
    let again = reloc(body).await;
    assert!(!again["reason"].as_str().unwrap().contains("anchored"), "anchored twice: {again}");

    // Bad input: a covariance of the wrong size.
    let q = &world.queries[0];
    let body = json!({
        "camera": q.camera,
        "keypoints": q.keypoints.iter().map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64]).collect::<Vec<_>>(),
        "descriptors": BASE64.encode(Descriptor::slice_to_bytes(&q.descriptors)),
        "prior": {"pose": {"position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]}, "covariance": [1.0, 2.0]},
    });
    let res = client
        .http()
        .post(client.url(&format!("/v1/maps/{}/relocalize", map.id)))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 422);
    let err: Value = res.json().await.unwrap();
    assert_eq!(err["error"]["code"], "invalid_covariance");
}
