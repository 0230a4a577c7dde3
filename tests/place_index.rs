//! Place recognition through the server: vocabulary training as a background job, BoW vectors and
//! postings written with the keyframes, the in-memory index rebuilt on restart, retrieval, and the
//! DBoW2 text export / import round trip.

mod common;

use std::time::Duration;

use common::TestServer;
use lifemap::api::ApiConfig;
use lifemap::client::{Client, WireFormat};
use lifemap::sim::{self, Appearance, SimConfig};
use serde_json::Value;

async fn wait_for_job(client: &Client, job: &str) -> Value {
    for _ in 0..600 {
        let j = client.get_json(&format!("/v1/jobs/{job}")).await.unwrap();
        match j["state"].as_str() {
            Some("done") => return j,
            Some("failed") => panic!("job failed: {j}"),
            _ => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
    panic!("job {job} did not finish");
}

/// `GET /v1/maps/{map}/vocabulary/export`: the active vocabulary as DBoW2 text.
async fn export_text(client: &Client, map: &str) -> String {
    let url = client.url(&format!("/v1/maps/{map}/vocabulary/export"));
    client.http().get(url).send().await.unwrap().text().await.unwrap()
}

async fn post(client: &Client, path: &str, body: Value) -> (u16, Value) {
    let res = client.http().post(client.url(path)).json(&body).send().await.unwrap();
    let status = res.status().as_u16();
    (status, res.json().await.unwrap_or(Value::Null))
}

fn descriptors_of(kf: &lifemap::api::dto::KeyframeDto) -> Value {
    serde_json::json!({"keypoints": kf.keypoints, "descriptors": kf.descriptors, "top": 5})
}

/// A map without any vocabulary (the server runs without the generic one): uploads are stored
/// unindexed, training indexes them all.
#[tokio::test]
async fn vocabulary_training_indexing_retrieval_and_restart() {
    let without_generic = ApiConfig { generic_vocabulary: false, ..ApiConfig::default() };
    let mut t = TestServer::start_with(without_generic).await;
    let client = t.client();
    let mut config = SimConfig::small();
    config.sessions = vec![Appearance::Day];
    let world = sim::simulate(&config).unwrap();
    let file = lifemap::demo::upload_file(&world.sessions[0], config.seed).unwrap();
    let half = file.keyframes.len() / 2;
    let mut first = file.clone();
    first.keyframes.truncate(half);
    let map = client.create_map("aisles").await.unwrap();
    let (session, n) = client.upload_session(&map.id, &first, 20, WireFormat::Json).await.unwrap();
    assert_eq!(n, half);

    // No vocabulary yet: retrieval says so with a code; uploads were stored all the same.
    let (status, err) = post(
        &client,
        &format!("/v1/maps/{}/retrieve", map.id),
        descriptors_of(&client.get_keyframe(&map.id, "1").await.unwrap()),
    )
    .await;
    assert_eq!((status, err["error"]["code"].as_str()), (409, Some("vocabulary_missing")));
    let res = client
        .http()
        .get(client.url(&format!("/v1/maps/{}/vocabulary", map.id)))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 404);

    let (status, accepted) = post(
        &client,
        &format!("/v1/maps/{}/vocabulary/train", map.id),
        serde_json::json!({"k": 8, "levels": 3}),
    )
    .await;
    assert_eq!(status, 202);
    let job = wait_for_job(&client, accepted["job"].as_str().unwrap()).await;
    assert_eq!(job["report"]["keyframes_indexed"], half);
    let v = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!(
        (v["k"].as_u64(), v["levels"].as_u64(), v["source"].as_str()),
        (Some(8), Some(3), Some("trained"))
    );
    assert_eq!(v["indexed_keyframes"], half);

    // Keyframes uploaded from now on are indexed in their own transaction.
    let postings_before =
        t.row_counts().await.into_iter().find(|(n, _)| n == "postings").unwrap().1;
    assert!(postings_before > 0);
    let mut rest = file.clone();
    rest.keyframes.drain(..half);
    for b in rest.batches(20) {
        client.upload(&map.id, &session, &b, WireFormat::Bincode).await.unwrap();
    }
    let v = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!(v["indexed_keyframes"], file.keyframes.len());
    let counts = t.row_counts().await;
    let get = |name: &str| counts.iter().find(|(n, _)| n == name).unwrap().1;
    assert!(get("postings") > postings_before);
    assert_eq!(get("bow_vectors") as usize, file.keyframes.len());

    // A stored keyframe's own features retrieve it first.
    let probe = client.get_keyframe(&map.id, "7").await.unwrap();
    let (status, r) =
        post(&client, &format!("/v1/maps/{}/retrieve", map.id), descriptors_of(&probe)).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["candidates"][0]["keyframe"], "7", "{r}");
    assert!(r["candidates"][0]["score"].as_f64().unwrap() > 0.99);
    assert!(r["margin"].as_f64().unwrap() > 0.0);
    assert!(!r["places"].as_array().unwrap().is_empty());

    // Restart: the index is rebuilt from SQLite and answers the same.
    let exported = export_text(&client, &map.id).await;
    t.restart().await;
    let client = t.client();
    let (_, r2) =
        post(&client, &format!("/v1/maps/{}/retrieve", map.id), descriptors_of(&probe)).await;
    assert_eq!(r2["candidates"][0], r["candidates"][0]);

    // Export → import round-trips the DBoW2 text, and the map is re-indexed under it.
    let res = client
        .http()
        .put(client.url(&format!("/v1/maps/{}/vocabulary", map.id)))
        .header("content-type", "text/plain")
        .body(exported.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 202);
    let accepted: Value = res.json().await.unwrap();
    wait_for_job(&client, accepted["job"].as_str().unwrap()).await;
    let v = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!((v["source"].as_str(), v["id"].as_str()), (Some("imported"), Some("2")));
    assert_eq!(v["indexed_keyframes"], file.keyframes.len());
    let again = export_text(&client, &map.id).await;
    assert_eq!(again, exported);
    let (_, r3) =
        post(&client, &format!("/v1/maps/{}/retrieve", map.id), descriptors_of(&probe)).await;
    assert_eq!(r3["candidates"][0]["keyframe"], "7");
    let counts = t.row_counts().await;
    let get = |name: &str| counts.iter().find(|(n, _)| n == name).unwrap().1;
    assert_eq!(get("vocabularies"), 1, "the replaced vocabulary and its postings are gone");
    assert_eq!(get("bow_vectors") as usize, file.keyframes.len());

    // A malformed vocabulary is a 4xx before any job is queued; deleting the map removes postings.
    let res = client
        .http()
        .put(client.url(&format!("/v1/maps/{}/vocabulary", map.id)))
        .header("content-type", "text/plain")
        .body("10 6 0 0\n1 0 x\n")
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 422);
    let body: Value = res.json().await.unwrap();
    assert_eq!(body["error"]["code"], "invalid_vocabulary");
    // A well-formed vocabulary whose TF-IDF weights are all 0 (trained on one image) cannot
    // rank anything: refused, and the active vocabulary stays.
    let zero_word = |b: u8| format!("0 1 {} 0\n", vec![b.to_string(); 32].join(" "));
    let degenerate = format!("2 1  0 0\n{}{}", zero_word(3), zero_word(252));
    let res = client
        .http()
        .put(client.url(&format!("/v1/maps/{}/vocabulary", map.id)))
        .header("content-type", "text/plain")
        .body(degenerate)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 422);
    let body: Value = res.json().await.unwrap();
    assert_eq!(body["error"]["code"], "degenerate_vocabulary", "{body}");
    let counts = t.row_counts().await;
    assert_eq!(counts.iter().find(|(n, _)| n == "vocabularies").unwrap().1, 1);
    client.http().delete(client.url(&format!("/v1/maps/{}", map.id))).send().await.unwrap();
    let counts = t.row_counts().await;
    assert!(counts.iter().all(|(_, n)| *n == 0), "{counts:?}");
}

/// A new map starts on the generic vocabulary: its keyframes are indexed as they arrive and
/// retrieve themselves; a trained vocabulary replaces it and re-indexes every keyframe, and no
/// restart brings the generic one back. A map from a server without it adopts it at start.
#[tokio::test]
async fn a_new_map_is_indexed_under_the_generic_vocabulary_until_it_has_its_own() {
    let mut t = TestServer::start().await;
    let client = t.client();
    let mut config = SimConfig::small();
    config.sessions = vec![Appearance::Day];
    let world = sim::simulate(&config).unwrap();
    let file = lifemap::demo::upload_file(&world.sessions[0], config.seed).unwrap();
    let map = client.create_map("generic").await.unwrap();
    let v = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    let generic = lifemap::generic_vocabulary::shipped();
    assert_eq!(
        (v["source"].as_str(), v["k"].as_u64(), v["levels"].as_u64(), v["words"].as_u64()),
        (Some("generic"), Some(10), Some(4), Some(generic.num_words() as u64)),
        "{v}"
    );
    assert_eq!(v["indexed_keyframes"], 0);
    // The store keeps the shipped text exactly (so every map on it shares one parsed copy).
    let exported = export_text(&client, &map.id).await;
    assert!(exported == lifemap::generic_vocabulary::TEXT, "the stored generic text differs");

    let (_, n) = client.upload_session(&map.id, &file, 20, WireFormat::Bincode).await.unwrap();
    let v = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!(v["indexed_keyframes"], n, "{v}");
    let probe = client.get_keyframe(&map.id, "7").await.unwrap();
    let (status, r) =
        post(&client, &format!("/v1/maps/{}/retrieve", map.id), descriptors_of(&probe)).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["candidates"][0]["keyframe"], "7", "{r}");

    let job = client.train_vocabulary(&map.id, 10, 3).await.unwrap();
    assert_eq!(job["keyframes_indexed"], n, "{job}");
    t.restart().await;
    let client = t.client();
    let v = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!((v["source"].as_str(), v["levels"].as_u64()), (Some("trained"), Some(3)), "{v}");
    assert_eq!(v["indexed_keyframes"], n);
    let counts = t.row_counts().await;
    let get = |name: &str| counts.iter().find(|(c, _)| c == name).unwrap().1;
    assert_eq!(get("vocabularies"), 1, "the generic vocabulary and its postings are gone");
    assert_eq!(get("bow_vectors") as usize, n);

    // A map a server without the generic vocabulary created adopts it when one with it starts.
    let without_generic = ApiConfig { generic_vocabulary: false, ..ApiConfig::default() };
    let mut old = TestServer::start_with(without_generic).await;
    let client = old.client();
    let map = client.create_map("older").await.unwrap();
    let (_, n) = client.upload_session(&map.id, &file, 20, WireFormat::Bincode).await.unwrap();
    let res = client
        .http()
        .get(client.url(&format!("/v1/maps/{}/vocabulary", map.id)))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 404);
    old.config.api.generic_vocabulary = true;
    old.restart().await;
    let client = old.client();
    let v = client.get_json(&format!("/v1/maps/{}/vocabulary", map.id)).await.unwrap();
    assert_eq!(
        (v["source"].as_str(), v["indexed_keyframes"].as_u64()),
        (Some("generic"), Some(n as u64))
    );
    let (status, r) =
        post(&client, &format!("/v1/maps/{}/retrieve", map.id), descriptors_of(&probe)).await;
    assert_eq!((status, &r["candidates"][0]["keyframe"]), (200, &Value::from("7")), "{r}");
}
