//! The relocalization request's optional `timestamp` and `frame_id`: echoed in the answer when
//! sent (JSON and bincode bodies, image query parameters), absent otherwise; old bincode bodies
//! without them still decode; a bad `frame_id` is refused before anything is recorded.

mod common;

use common::TestServer;
use lifemap::api::dto::{RelocalizeRequest, RelocalizeRequestV1};
use lifemap::client::WireFormat;
use lifemap::sim::{self, Appearance, SimConfig};
use serde_json::{Value, json};

async fn attempts(t: &TestServer) -> i64 {
    t.row_counts().await.into_iter().find(|(n, _)| n == "reloc_attempts").map_or(0, |c| c.1)
}

#[tokio::test]
async fn timestamp_and_frame_id_are_echoed_and_old_bodies_still_work() {
    let t = TestServer::start().await;
    let client = t.client();
    let mut config = SimConfig::small();
    config.sessions = vec![Appearance::Day];
    let world = sim::simulate(&config).unwrap();
    let file = lifemap::demo::upload_file(&world.sessions[0], config.seed).unwrap();
    let map = client.create_map("echo").await.unwrap();
    client.upload_session(&map.id, &file, 30, WireFormat::Json).await.unwrap();
    client.train_vocabulary(&map.id, 10, 4).await.unwrap();
    // A stored keyframe's own features: it localizes.
    let kf = &file.keyframes[file.keyframes.len() / 2];
    let old = RelocalizeRequestV1 {
        camera: kf.camera,
        keypoints: kf.keypoints.clone(),
        descriptors: kf.descriptors.clone(),
        prior: None,
        session: None,
    };
    let url = client.url(&format!("/v1/maps/{}/relocalize", map.id));
    let send = |content_type: &'static str, body: Vec<u8>| {
        let (http, url) = (client.http().clone(), url.clone());
        async move {
            let res = http
                .post(url)
                .header("content-type", content_type)
                .body(body)
                .send()
                .await
                .unwrap();
            let status = res.status().as_u16();
            (status, res.json::<Value>().await.unwrap())
        }
    };
    let json_body = |v: &RelocalizeRequest| serde_json::to_vec(v).unwrap();
    let bincode_body = |v: &RelocalizeRequest| lifemap::codec::encode_bincode(v).unwrap();

    // JSON without the fields (an old client): no echo.
    let plain = RelocalizeRequest::from(old.clone());
    let (status, without) = send("application/json", json_body(&plain)).await;
    assert_eq!(status, 200);
    assert_eq!(without["status"], "localized", "{without}");
    assert!(without.get("timestamp").is_none() && without.get("frame_id").is_none());

    // JSON with them: echoed, and nothing else about the answer changes.
    let mut tagged = plain.clone();
    tagged.timestamp = Some(1718000000.125);
    tagged.frame_id = Some("cam0/frame 17 ✓".into());
    let (status, with) = send("application/json", json_body(&tagged)).await;
    assert_eq!(status, 200);
    assert_eq!(with["timestamp"], json!(1718000000.125));
    assert_eq!(with["frame_id"], "cam0/frame 17 ✓");
    let keys = |v: &Value| {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.retain(|k| k != "timestamp" && k != "frame_id");
        k.sort();
        k
    };
    assert_eq!(keys(&with), keys(&without));
    assert_eq!((&with["pose"], &with["keyframe"]), (&without["pose"], &without["keyframe"]));

    // bincode: the old layout (ends after `session`) and the new one.
    let (status, r) =
        send("application/x-bincode", lifemap::codec::encode_bincode(&old).unwrap()).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["status"], "localized");
    assert!(r.get("timestamp").is_none() && r.get("frame_id").is_none());
    let (status, r) = send("application/x-bincode", bincode_body(&tagged)).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!((&r["timestamp"], &r["frame_id"]), (&with["timestamp"], &with["frame_id"]));
    let mut cut = bincode_body(&tagged);
    cut.pop();
    let (status, r) = send("application/x-bincode", cut).await;
    assert_eq!((status, r["error"]["code"].as_str()), (400, Some("malformed_bincode")));

    // Refused before anything is recorded.
    let before = attempts(&t).await;
    for bad in ["", "tab\there", "line\nbreak", "bidi\u{202e}", "zero\u{200b}width"]
        .into_iter()
        .map(String::from)
        .chain([("x".repeat(129))])
    {
        let mut b = plain.clone();
        b.frame_id = Some(bad.clone());
        for (ct, body) in
            [("application/json", json_body(&b)), ("application/x-bincode", bincode_body(&b))]
        {
            let (status, r) = send(ct, body).await;
            assert_eq!(
                (status, r["error"]["code"].as_str()),
                (422, Some("invalid_frame_id")),
                "{bad:?}"
            );
        }
    }
    let mut nan = plain.clone();
    nan.timestamp = Some(f64::NAN);
    let (status, r) = send("application/x-bincode", bincode_body(&nan)).await;
    assert_eq!((status, r["error"]["code"].as_str()), (422, Some("non_finite_number")));
    let mut longest = plain.clone();
    longest.frame_id = Some("é".repeat(128));
    let (status, r) = send("application/json", json_body(&longest)).await;
    assert_eq!((status, r["frame_id"].as_str().map(|s| s.chars().count())), (200, Some(128)));
    assert_eq!(attempts(&t).await, before + 1, "only the valid request was recorded");

    // The image form checks its frame_id before reading the image.
    let res = client
        .http()
        .post(format!("{url}?fx=500&fy=500&cx=320&cy=240&frame_id=a%0Ab"))
        .header("content-type", "image/png")
        .body(vec![0u8; 16])
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 422);
    let r: Value = res.json().await.unwrap();
    assert_eq!(r["error"]["code"], "invalid_frame_id");
}
