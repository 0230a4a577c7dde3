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

/// Day queries against a map over HTTP: (in-map queries, localized, wrong answers). A wrong
/// answer is > 0.5 m or > 5° from the truth at the answering keyframe, or any localized
/// out-of-map query.
async fn score_queries(
    client: &lifemap::client::Client,
    map: &str,
    world: &lifemap::sim::SimOutput,
    exhaustive: bool,
) -> (usize, usize, usize) {
    let session = &world.sessions[0];
    let truth_of: std::collections::HashMap<&str, &lifemap::sim::SimKeyframe> =
        session.keyframes.iter().map(|k| (k.client_id.as_str(), k)).collect();
    let (mut in_map, mut localized, mut wrong) = (0, 0, 0);
    for q in world.queries.iter().filter(|q| q.appearance == Appearance::Day) {
        let body = json!({
            "camera": q.camera,
            "keypoints": q.keypoints.iter().map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64]).collect::<Vec<_>>(),
            "descriptors": BASE64.encode(Descriptor::slice_to_bytes(&q.descriptors)),
        });
        let res = client
            .http()
            .post(client.url(&format!("/v1/maps/{map}/relocalize")))
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 200);
        let r: Value = res.json().await.unwrap();
        assert_eq!(r["retrieval"]["exhaustive"], exhaustive, "{r}");
        in_map += usize::from(q.in_map);
        if r["status"] != "localized" {
            continue;
        }
        localized += 1;
        if !q.in_map {
            wrong += 1;
            continue;
        }
        let kf = client.get_keyframe(map, r["keyframe"].as_str().unwrap()).await.unwrap();
        let map_kf = kf.map_pose.unwrap();
        let t_map_kf = se3::from_position_quaternion(map_kf.position, map_kf.orientation);
        let pose: lifemap::api::dto::PoseDto = serde_json::from_value(r["pose"].clone()).unwrap();
        let t_map_cam = se3::from_position_quaternion(pose.position, pose.orientation);
        let truth = truth_of[kf.client_id.as_str()];
        let (dr, dt) = se3::pose_error(
            &(t_map_kf.inverse() * t_map_cam),
            &(truth.ground_truth.inverse() * q.ground_truth),
        );
        if dt > 0.5 || dr.to_degrees() > 5.0 {
            wrong += 1;
        }
    }
    (in_map, localized, wrong)
}

/// A freshly mapped building: the small preset's day session (59 keyframes of ≤ 300 features,
/// too few descriptors for automatic training) answers without any vocabulary by verifying every
/// keyframe — no wrong answer, and recall comparable to retrieval under a trained vocabulary
/// (a second server whose cap is 0, so its map needs the vocabulary).
#[tokio::test]
#[ignore = "fails: the exhaustive search gives 2 wrong answers of 38 localized (retrieval 0 of 47); \
            the precision gap is open, see docs/BENCHMARKS.md (small maps)"]
async fn a_small_map_without_vocabulary_relocalizes_by_verifying_every_keyframe() {
    let mut config = SimConfig::small();
    config.sessions = vec![Appearance::Day];
    config.queries.count = 60;
    let world = sim::simulate(&config).unwrap();
    let file = lifemap::demo::upload_file(&world.sessions[0], config.seed).unwrap();
    assert_eq!(file.keyframes.len(), 59, "the small preset's day session");

    let exhaustive = lifemap::api::ApiConfig {
        verify_all_max_keyframes: 150,
        generic_vocabulary: false,
        ..lifemap::api::ApiConfig::default()
    };
    let t = TestServer::start_with(exhaustive).await;
    let client = t.client();
    let map = client.create_map("fresh").await.unwrap();
    client.upload_session(&map.id, &file, 30, WireFormat::Bincode).await.unwrap();
    let vocab = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await;
    assert!(vocab.is_err(), "no vocabulary expected: {vocab:?}");
    let (in_map, exhaustive_hits, exhaustive_wrong) =
        score_queries(&client, &map.id, &world, true).await;

    // A server without the generic vocabulary and with the exhaustive search off: this map
    // needs a vocabulary of its own.
    let without_generic =
        lifemap::api::ApiConfig { generic_vocabulary: false, ..lifemap::api::ApiConfig::default() };
    let t2 = TestServer::start_with(without_generic).await;
    let client2 = t2.client();
    let map2 = client2.create_map("trained").await.unwrap();
    client2.upload_session(&map2.id, &file, 30, WireFormat::Bincode).await.unwrap();
    // Without a vocabulary a map above the threshold still needs one.
    let res = client2
        .http()
        .post(client2.url(&format!("/v1/maps/{}/relocalize", map2.id)))
        .json(&json!({
            "camera": world.queries[0].camera,
            "keypoints": [[1.0, 1.0, 0.0, 0.0]],
            "descriptors": BASE64.encode([0u8; 32]),
        }))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 409);
    client2.train_vocabulary(&map2.id, 10, 4).await.unwrap();
    let (in_map2, retrieval_hits, retrieval_wrong) =
        score_queries(&client2, &map2.id, &world, false).await;
    assert_eq!(in_map, in_map2);
    eprintln!(
        "{in_map} in-map day queries: exhaustive {exhaustive_hits} localized ({exhaustive_wrong} \
         wrong), retrieval {retrieval_hits} ({retrieval_wrong} wrong)"
    );
    assert_eq!(exhaustive_wrong, 0, "the exhaustive search gave a wrong answer");
    assert_eq!(retrieval_wrong, 0, "retrieval gave a wrong answer");
    assert!(in_map >= 10, "too few in-map queries to compare ({in_map})");
    assert!(
        exhaustive_hits * 10 >= retrieval_hits * 9,
        "exhaustive recall {exhaustive_hits}/{in_map} well below retrieval's {retrieval_hits}"
    );
    assert!(exhaustive_hits * 2 >= in_map, "recall {exhaustive_hits}/{in_map} below one half");
}

/// A freshly mapped building answers on the generic vocabulary a new map starts with: the small
/// preset's day patrol driven twice (117 keyframes of ≤ 300 features, too few descriptors for
/// automatic training) localizes its kidnapped day queries with no wrong answer, as it does once
/// a vocabulary is trained on it (which replaces the generic one and re-indexes every keyframe).
#[tokio::test]
async fn a_new_map_answers_on_the_generic_vocabulary_as_precisely_as_on_its_own() {
    let mut config = SimConfig::small();
    config.sessions = vec![Appearance::Day];
    config.route.laps = 2;
    config.queries.count = 60;
    let world = sim::simulate(&config).unwrap();
    let file = lifemap::demo::upload_file(&world.sessions[0], config.seed).unwrap();
    assert_eq!(file.keyframes.len(), 117, "the small preset's day patrol, two laps");

    let t = TestServer::start().await;
    let client = t.client();
    let map = client.create_map("fresh").await.unwrap();
    let vocabulary = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!(vocabulary["source"], "generic", "{vocabulary}");
    client.upload_session(&map.id, &file, 30, WireFormat::Bincode).await.unwrap();
    let stats = client.get_json(&format!("/v1/maps/{}/stats", map.id)).await.unwrap();
    let stored = stats["keyframes"].as_u64().unwrap();
    let (in_map, generic_hits, generic_wrong) =
        score_queries(&client, &map.id, &world, false).await;

    let job = client.train_vocabulary(&map.id, 10, 4).await.unwrap();
    assert_eq!(job["keyframes_indexed"].as_u64(), Some(stored), "{job}");
    let vocabulary = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!(vocabulary["source"], "trained", "{vocabulary}");
    let (_, trained_hits, trained_wrong) = score_queries(&client, &map.id, &world, false).await;
    eprintln!(
        "{in_map} in-map day queries, {stored} keyframes: generic vocabulary {generic_hits} \
         localized ({generic_wrong} wrong), trained {trained_hits} ({trained_wrong} wrong)"
    );
    assert!(in_map >= 10, "too few in-map queries to compare ({in_map})");
    assert_eq!(generic_wrong, 0, "a wrong answer on the generic vocabulary");
    assert_eq!(trained_wrong, 0, "a wrong answer on the trained vocabulary");
    assert!(generic_hits * 2 >= in_map, "generic recall {generic_hits}/{in_map} below one half");
}
