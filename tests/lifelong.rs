//! Lifelong bounds over HTTP and SQLite: the textbook cull, observer counts against a recount
//! after random uploads and culls, and the novelty gate on simulated day / night sessions.

mod common;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use common::{Rng, TestServer, camera};
use lifemap::api::dto::{KeyframeBatch, KeyframeUpload, PointDto, PoseDto};
use lifemap::client::{SessionFile, WireFormat};
use lifemap::geometry::Pose;
use lifemap::model::MapId;
use lifemap::sim::{self, Appearance, SimConfig};
use serde_json::{Value, json};

/// A keyframe observing exactly `landmarks` (one keypoint each) at a pose looking along +x.
fn keyframe_seeing(rng: &mut Rng, client_id: &str, landmarks: &[u64]) -> KeyframeUpload {
    let n = landmarks.len();
    let desc: Vec<u8> = (0..n * 32).map(|_| rng.next_u64() as u8).collect();
    KeyframeUpload {
        client_id: client_id.to_owned(),
        timestamp: 1.0 + rng.uniform(),
        pose: PoseDto { position: [0.0, 0.0, 1.0], orientation: [0.0, 0.0, 0.0, 1.0] },
        camera: camera(),
        keypoints: (0..n).map(|i| [10.0 + 20.0 * i as f64, 240.0, 0.0, -1.0]).collect(),
        descriptors: BASE64.encode(&desc),
        landmarks: Some(landmarks.iter().map(|&l| Some(l)).collect()),
        depth: None,
    }
}

fn points(ids: impl Iterator<Item = u64>) -> Vec<PointDto> {
    ids.map(|id| PointDto { id, position: [id as f64 * 0.1, 0.5, 4.0] }).collect()
}

async fn put_settings(t: &TestServer, map: &str, settings: Value) {
    let res = t
        .client()
        .http()
        .put(t.client().url(&format!("/v1/maps/{map}/settings")))
        .json(&settings)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200, "{}", res.text().await.unwrap());
}

async fn post_cull(t: &TestServer, map: &str, body: Value) -> Value {
    let res = t
        .client()
        .http()
        .post(t.client().url(&format!("/v1/maps/{map}/cull")))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    res.json().await.unwrap()
}

async fn audit(t: &TestServer, map: &str) -> Vec<(u32, u32, u32)> {
    let store = t.store().await;
    let out = store.map_store().observer_audit(MapId(map.parse().unwrap())).await.unwrap();
    store.close().await.unwrap();
    out
}

/// The textbook's six keyframes (KF2 is redundant: each of its points is seen by three others)
/// uploaded as one batch to a new map whose gate and upload culling are off, so a pass may cull
/// the unplaced keyframes. Returns the map, session, batch and accepted ids.
async fn upload_textbook(
    t: &TestServer,
    name: &str,
    seed: u64,
) -> (String, String, KeyframeBatch, Vec<String>) {
    let client = t.client();
    let (map, session) = common::map_and_session(&client, name).await;
    put_settings(
        t,
        &map,
        json!({"novelty_gate": false, "cull_on_upload": false, "cull": {"cull_unplaced": true}}),
    )
    .await;
    let sets: [&[u64]; 6] = [
        &[1, 2, 3, 4, 5],
        &[2, 3, 4, 5, 6],
        &[3, 4, 5, 6],
        &[3, 4, 5, 6, 7],
        &[4, 5, 6, 7, 8],
        &[20, 21, 22, 23, 24],
    ];
    let mut rng = Rng::new(seed);
    let batch = KeyframeBatch {
        keyframes: sets
            .iter()
            .enumerate()
            .map(|(i, s)| keyframe_seeing(&mut rng, &format!("KF{i}"), s))
            .collect(),
        points: points((1..=8).chain(20..=24)),
    };
    let ids = client.upload(&map, &session, &batch, WireFormat::Json).await.unwrap().accepted;
    (map, session, batch, ids)
}

#[tokio::test]
async fn textbook_six_keyframes_cull_to_five() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, _, _, ids) = upload_textbook(&t, "textbook", 5).await;
    assert_eq!(ids.len(), 6);

    let before = t.row_counts().await;
    let dry = post_cull(&t, &map, json!({"dry_run": true, "keyframes": ids})).await;
    assert_eq!(dry["culled"], json!([ids[2]]), "{dry}");
    assert_eq!(t.row_counts().await, before, "a dry run changes nothing");
    let verdicts = dry["keyframes"].as_array().unwrap();
    assert_eq!(verdicts[2]["redundancy"], json!(1.0));
    assert_eq!(verdicts[5]["redundancy"], json!(0.0));
    assert_eq!(verdicts[5]["reason"], "not_redundant");

    let done = post_cull(&t, &map, json!({"keyframes": ids})).await;
    assert_eq!(done["culled"], dry["culled"], "the plan is the same applied or not");
    let stats: Value = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
    assert_eq!(stats["keyframes"], 5);
    assert_eq!(stats["map_points"], 13, "every map point still has an observer");
    let res =
        client.http().get(client.url(&format!("/v1/maps/{map}/keyframes/{}", ids[2]))).send().await;
    assert_eq!(res.unwrap().status(), 404);
    assert!(audit(&t, &map).await.is_empty());
    // A second pass finds nothing more to remove.
    let again = post_cull(&t, &map, json!({})).await;
    assert_eq!(again["culled"], json!([]));

    // The dashboard and the Prometheus export agree on the sizes.
    assert_eq!(stats["relocalization"]["attempts"], 0);
    assert!(stats["posting_lengths"].is_object() && stats["growth"].is_object(), "{stats}");
    let metrics = client.http().get(client.url("/metrics")).send().await.unwrap();
    assert_eq!(metrics.status(), 200);
    let text = metrics.text().await.unwrap();
    assert!(text.contains(&format!("lifemap_keyframes{{map=\"{map}\"}} 5")), "{text}");
    assert!(text.contains("lifemap_http_request_duration_seconds_count{method=\"POST\",route=\"/v1/maps/{map}/cull\",status=\"200\"} 3"), "{text}");
}

/// Random uploads (landmark sets drawn from a small pool, so counts overlap), culls with random
/// thresholds, map deletes: after each step the stored observer counts equal a recount.
/// A retry of an acknowledged batch stores nothing, whatever happened since: here a cull removed
/// one of its keyframes (which a retry used to store again).
#[tokio::test]
async fn a_retry_after_a_cull_stores_nothing() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, session, batch, ids) = upload_textbook(&t, "retry-cull", 9).await;
    let done = post_cull(&t, &map, json!({"keyframes": ids})).await;
    assert_eq!(done["culled"], json!([ids[2]]), "{done}");
    let before = t.row_counts().await;
    for format in [WireFormat::Json, WireFormat::Bincode] {
        let retry = client.upload(&map, &session, &batch, format).await.unwrap();
        assert!(retry.accepted.is_empty(), "{retry:?}");
        assert_eq!(retry.duplicates, ["KF0", "KF1", "KF2", "KF3", "KF4", "KF5"]);
    }
    assert_eq!(t.row_counts().await, before, "a retry changes nothing");
    let stats: Value = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
    assert_eq!(stats["keyframes"], 5);
    assert!(audit(&t, &map).await.is_empty());
}

/// Keyframes the novelty gate dropped as revisits are remembered too: re-sending their batches
/// stores nothing, records no second visit and drives no further distance.
#[tokio::test]
async fn a_retry_of_gated_batches_stores_nothing() {
    let t = TestServer::start().await;
    let client = t.client();
    let config = patrol_config(vec![Appearance::Day, Appearance::Day]);
    let world = sim::simulate(&config).unwrap();
    let map = client.create_map("retry-gate").await.unwrap().id;
    let map_from_world = world.sessions[0].world_from_session.inverse();
    let (mut second, mut dropped) = (Vec::new(), 0);
    for (i, s) in world.sessions.iter().enumerate() {
        let mut file = lifemap::demo::upload_file(s, config.seed).unwrap();
        in_map_frame(&mut file, &(map_from_world * s.world_from_session));
        let session = client.create_session_in(&map, "amr", Some(&s.name), true).await.unwrap().id;
        for batch in file.batches(40) {
            let res = client.upload(&map, &session, &batch, WireFormat::Bincode).await.unwrap();
            if i == 1 {
                dropped += res.revisits.len() + res.saturated.len();
                second.push((session.clone(), batch));
            }
        }
        if i == 0 {
            client.train_vocabulary(&map, 10, 4).await.unwrap();
        }
    }
    // PostgreSQL's database size moves with its MVCC bookkeeping (row versions a transaction
    // rewrote, vacuum), whatever the rows: compared on SQLite only.
    let stats_of = |mut s: Value| {
        if common::on_postgres() {
            s["bytes"]["database_file"] = Value::Null;
        }
        s
    };
    let stats = stats_of(client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap());
    let before = t.row_counts().await;
    assert!(dropped > 0, "the second day session revisits the first one's places");
    for (session, batch) in &second {
        let retry = client.upload(&map, session, batch, WireFormat::Bincode).await.unwrap();
        assert!(retry.accepted.is_empty() && retry.revisits.is_empty(), "{retry:?}");
        assert_eq!(retry.duplicates.len(), batch.keyframes.len());
    }
    assert_eq!(t.row_counts().await, before, "a retry changes nothing");
    let again = stats_of(client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap());
    assert_eq!(again, stats, "stats (visits, distance, sizes) are unchanged");
}

#[tokio::test]
async fn observer_counts_equal_a_recount_after_any_sequence() {
    let t = TestServer::start().await;
    let client = t.client();
    let mut rng = Rng::new(42);
    for case in 0..4 {
        let (map, session) = common::map_and_session(&client, &format!("prop-{case}")).await;
        put_settings(&t, &map, json!({"novelty_gate": false, "cull": {"cull_unplaced": true}}))
            .await;
        let mut next_kf = 0;
        for step in 0..8 {
            match rng.next_u64() % 3 {
                0 | 1 => {
                    let n = 1 + (rng.next_u64() % 6) as usize;
                    let keyframes: Vec<KeyframeUpload> = (0..n)
                        .map(|_| {
                            let k = 2 + (rng.next_u64() % 10) as usize;
                            let mut ids: Vec<u64> =
                                (0..k).map(|_| 1 + rng.next_u64() % 25).collect();
                            ids.sort_unstable();
                            ids.dedup();
                            next_kf += 1;
                            keyframe_seeing(&mut rng, &format!("kf{next_kf}"), &ids)
                        })
                        .collect();
                    let batch = KeyframeBatch { keyframes, points: points(1..=25) };
                    client.upload(&map, &session, &batch, WireFormat::Bincode).await.unwrap();
                }
                _ => {
                    let threshold = 0.3 + 0.7 * rng.uniform();
                    let others = 1 + rng.next_u64() % 3;
                    post_cull(
                        &t,
                        &map,
                        json!({"policy": {"redundancy_threshold": threshold,
                                          "min_other_observers": others, "cull_unplaced": true}}),
                    )
                    .await;
                }
            }
            assert_eq!(audit(&t, &map).await, vec![], "case {case} step {step}");
        }
        if case % 2 == 1 {
            client.http().delete(client.url(&format!("/v1/maps/{map}"))).send().await.unwrap();
        }
    }
}

#[tokio::test]
async fn bad_settings_and_policies_are_rejected_without_change() {
    let t = TestServer::start().await;
    let client = t.client();
    let (map, _) = common::map_and_session(&client, "settings").await;
    let url = client.url(&format!("/v1/maps/{map}/settings"));
    let before: Value = client.get_json(&format!("/v1/maps/{map}/settings")).await.unwrap();
    for bad in [
        json!({"cull": {"redundancy_threshold": 0}}),
        json!({"query_budget_seconds": -1}),
        json!({"places": {"cell_size": 0, "heading_bins": 8}}),
    ] {
        let res = client.http().put(&url).json(&bad).send().await.unwrap();
        assert_eq!(res.status(), 422, "{bad}");
        let e: Value = res.json().await.unwrap();
        assert!(
            ["invalid_settings", "invalid_body"].contains(&e["error"]["code"].as_str().unwrap())
        );
    }
    let res = client.http().put(&url).json(&json!({"nope": 1})).send().await.unwrap();
    assert_eq!(res.status(), 422);
    let after: Value = client.get_json(&format!("/v1/maps/{map}/settings")).await.unwrap();
    assert_eq!(before, after);
    let res = client
        .http()
        .post(client.url(&format!("/v1/maps/{map}/cull")))
        .json(&json!({"policy": {"min_other_observers": 0}}))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 422);
}

/// Sessions whose poses and points are expressed in the map frame (session 0's frame), as a
/// robot that relocalized on boot would upload them.
fn in_map_frame(file: &mut SessionFile, map_from_session: &Pose) {
    for k in &mut file.keyframes {
        let p = &k.pose;
        let pose = lifemap::geometry::se3::from_position_quaternion(p.position, p.orientation);
        let t = map_from_session * pose;
        let (position, orientation) = lifemap::geometry::se3::to_position_quaternion(&t);
        k.pose = PoseDto { position, orientation };
    }
    for p in &mut file.points {
        let q = map_from_session * nalgebra::Point3::from(p.position);
        p.position = [q.x, q.y, q.z];
    }
}

/// A drift-free simulator run in which every session drives the same route (so later sessions
/// revisit the first one's places), with a night that changes 90 % of the landmarks.
fn patrol_config(sessions: Vec<Appearance>) -> SimConfig {
    let mut config = SimConfig::small();
    config.sessions = sessions;
    config.drift.heading_bias_deg_per_m = 0.0;
    config.drift.scale_error = 0.0;
    config.drift.heading_noise_deg_per_sqrt_m = 0.0;
    config.drift.turn_noise_deg_per_sqrt_rad = 0.0;
    config.drift.distance_noise_per_sqrt_m = 0.0;
    // Every session drives the same route, so the day sessions visit the first one's places.
    config.route.stagger_starts = false;
    // A night that changes most of the scene: 90 % of the landmarks look different. (With the
    // simulator's default 40 % the day experience still verifies most night keyframes, and
    // then the gate rightly adds nothing: the map already localizes them.)
    config.appearance.night_changed_fraction = 0.9;
    config
}

/// What the novelty gate did to each session of a simulator run uploaded in map-frame batches
/// of `batch` keyframes.
struct GateRun {
    novel: Vec<u64>,
    revisits: Vec<usize>,
    saturated: Vec<usize>,
    stats: Value,
}

/// `split_first`: the first session's keyframes are uploaded as that many parts each
/// ([`split_keyframes`]; 1 uploads them whole).
async fn run_gate(
    t: &mut TestServer,
    name: &str,
    config: &SimConfig,
    batch: usize,
    split_first: usize,
) -> GateRun {
    run_gate_edited(t, name, config, batch, split_first, false, &|_, _| {}).await
}

/// [`run_gate`] with `edit(session index, file)` applied to each session's upload first, and,
/// with `restart`, the server restarted on its database after every batch.
async fn run_gate_edited(
    t: &mut TestServer,
    name: &str,
    config: &SimConfig,
    batch: usize,
    split_first: usize,
    restart: bool,
    edit: &dyn Fn(usize, &mut SessionFile),
) -> GateRun {
    let mut client = t.client();
    let world = sim::simulate(config).unwrap();
    let map = client.create_map(name).await.unwrap().id;
    if split_first > 1 {
        // Culling would thin the parts out; this is about verification alone.
        put_settings(t, &map, json!({"cull_on_upload": false})).await;
    }
    let map_from_world = world.sessions[0].world_from_session.inverse();
    let mut run = GateRun { novel: vec![], revisits: vec![], saturated: vec![], stats: json!({}) };
    for (i, s) in world.sessions.iter().enumerate() {
        let mut file = lifemap::demo::upload_file(s, config.seed).unwrap();
        in_map_frame(&mut file, &(map_from_world * s.world_from_session));
        if i == 0 {
            split_keyframes(&mut file, split_first);
        }
        edit(i, &mut file);
        let session = client.create_session_in(&map, "amr", Some(&s.name), true).await.unwrap().id;
        let (mut n, mut r, mut z) = (0, 0, 0);
        for batch in file.batches(batch) {
            let res = client.upload(&map, &session, &batch, WireFormat::Bincode).await.unwrap();
            n += res.novel_experiences;
            r += res.revisits.len();
            z += res.saturated.len();
            if restart {
                t.restart().await;
                client = t.client();
            }
        }
        run.novel.push(n);
        run.revisits.push(r);
        run.saturated.push(z);
        if i == 0 {
            client.train_vocabulary(&map, 10, 4).await.unwrap();
        }
    }
    run.stats = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
    eprintln!(
        "{name}: novel experiences per session {:?}, revisits {:?}, saturated {:?}, places {}, \
         experiences per place {}",
        run.novel,
        run.revisits,
        run.saturated,
        run.stats["places"],
        run.stats["experiences_per_place"]
    );
    run
}

#[tokio::test]
async fn novelty_gate_learns_one_experience_per_appearance() {
    let mut t = TestServer::start().await;
    let config =
        patrol_config(vec![Appearance::Day, Appearance::Day, Appearance::Night, Appearance::Day]);
    let GateRun { novel, revisits, stats, .. } =
        run_gate(&mut t, "experiences", &config, 40, 1).await;
    let places = stats["places"].as_u64().unwrap();
    assert!(novel[0] > 10, "the first session creates the places");
    // Same appearance: no new experiences. (Measured [20, 0, 20, 0]; without the gate's
    // hysteresis two places, where two keyframes in a row miss verification at a turn, got a
    // second day experience: [20, 2, 20, 2].)
    assert_eq!(novel[1], 0, "second day session: {novel:?}");
    assert_eq!(novel[3], 0, "third day session: {novel:?}");
    // Night: about one experience per place visited.
    assert!(novel[2] * 10 >= novel[0] * 9, "night session adds its appearance: {novel:?}");
    assert!(novel[2] <= places, "at most one night experience per place");
    assert!(revisits[1] > 0 && revisits[3] > 0, "known appearances are not stored again");
    // Two appearances: two experiences at every place.
    assert_eq!(stats["experiences_per_place"]["max"], 2, "{}", stats["experiences_per_place"]);
}

/// The gate's hysteresis runs over a session's keyframe sequence, not over one upload batch: the
/// same sessions uploaded one keyframe per batch give the same answer as in batches of 40 (each
/// batch used to start without the lineage of the one before, so a missed verification at the
/// start of a batch started an experience).
#[tokio::test]
async fn novelty_gate_does_not_depend_on_the_batch_size() {
    let mut t = TestServer::start().await;
    let config =
        patrol_config(vec![Appearance::Day, Appearance::Day, Appearance::Night, Appearance::Day]);
    let GateRun { novel, stats, .. } = run_gate(&mut t, "single", &config, 1, 1).await;
    assert_eq!(novel[1..], [0, novel[2], 0], "{novel:?}");
    assert_eq!(stats["experiences_per_place"]["max"], 2, "{}", stats["experiences_per_place"]);
}

/// The hysteresis state is stored with the session: the server restarted after every
/// one-keyframe batch gives the same answer (in memory only it was lost at each restart, and
/// every missed verification at a turn started an experience).
#[tokio::test]
async fn novelty_gate_survives_a_restart_between_batches() {
    let mut t = TestServer::start().await;
    let config = patrol_config(vec![Appearance::Day, Appearance::Day]);
    let GateRun { novel, stats, .. } =
        run_gate_edited(&mut t, "restarts", &config, 1, 1, true, &|_, _| {}).await;
    assert!(novel[0] > 10, "the first session creates the places");
    assert_eq!(novel[1], 0, "{novel:?}");
    assert_eq!(stats["experiences_per_place"]["max"], 1, "{}", stats["experiences_per_place"]);
}

/// One session that drives the route lap after lap (a patrol robot's day: one session per
/// boot) stays bounded: a lap of an appearance the session has already driven is a revisit of
/// its own earlier pass, not a new experience (the gate used to exclude the whole session, and
/// every lap added its keyframes). Culling is off: the gate alone must bound it.
#[tokio::test]
async fn one_session_driving_lap_after_lap_stays_bounded() {
    use Appearance::{Day, Night};
    let t = TestServer::start().await;
    let config = patrol_config(vec![Day, Day, Night, Day, Night]);
    let world = sim::simulate(&config).unwrap();
    let client = t.client();
    let map = client.create_map("one-session").await.unwrap().id;
    put_settings(&t, &map, json!({"cull_on_upload": false})).await;
    let session = client.create_session_in(&map, "amr", Some("patrol"), true).await.unwrap().id;
    let map_from_world = world.sessions[0].world_from_session.inverse();
    let (mut novel, mut stored) = (vec![], vec![]);
    for (lap, s) in world.sessions.iter().enumerate() {
        let mut file = lifemap::demo::upload_file(s, config.seed).unwrap();
        in_map_frame(&mut file, &(map_from_world * s.world_from_session));
        lifemap::demo::continue_session(&mut file, lap);
        let mut n = 0;
        for batch in file.batches(40) {
            n += client
                .upload(&map, &session, &batch, WireFormat::Bincode)
                .await
                .unwrap()
                .novel_experiences;
        }
        if lap == 0 {
            client.train_vocabulary(&map, 10, 4).await.unwrap();
        }
        let stats = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
        novel.push(n);
        stored.push(stats["keyframes"].as_u64().unwrap());
    }
    let stats = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
    eprintln!(
        "one session: novel experiences per lap {novel:?}, keyframes after each lap {stored:?}, \
         experiences per place {}",
        stats["experiences_per_place"]
    );
    assert!(novel[0] > 10, "the first lap creates the places");
    assert_eq!([novel[1], novel[3], novel[4]], [0, 0, 0], "known appearances: {novel:?}");
    assert!(novel[2] * 10 >= novel[0] * 9, "the night lap adds its appearance: {novel:?}");
    assert!(stored[4] * 4 <= stored[2] * 5, "keyframes after lap 5 / after lap 3: {stored:?}");
    assert_eq!(stats["experiences_per_place"]["max"], 2, "{}", stats["experiences_per_place"]);
}

/// Keyframe `k` as `parts` keyframes at its pose, part `j` holding the features `i ≡ j (mod parts)`:
/// each part shows a different subset of the same view, as keyframes of a view with more
/// features than the frame's feature cap keeps do.
fn split_keyframes(file: &mut SessionFile, parts: usize) {
    let mut out = Vec::with_capacity(file.keyframes.len() * parts);
    for k in &file.keyframes {
        let desc = BASE64.decode(&k.descriptors).unwrap();
        for j in 0..parts {
            let keep: Vec<usize> = (j..k.keypoints.len()).step_by(parts).collect();
            let mut part = k.clone();
            part.client_id = format!("{}-part{j}", k.client_id);
            part.timestamp = k.timestamp + j as f64 * 1e-3;
            part.keypoints = keep.iter().map(|&i| k.keypoints[i]).collect();
            part.descriptors = BASE64.encode(
                keep.iter()
                    .flat_map(|&i| desc[32 * i..32 * (i + 1)].iter().copied())
                    .collect::<Vec<u8>>(),
            );
            part.landmarks = k.landmarks.as_ref().map(|l| keep.iter().map(|&i| l[i]).collect());
            part.depth = k.depth.as_ref().map(|d| keep.iter().map(|&i| d[i]).collect());
            out.push(part);
        }
    }
    file.keyframes = out;
}

/// A view with more features than a keyframe keeps (the corners of the 200 m patrol, looking
/// across rack ends) is stored as keyframes that each hold a different subset of it, and no
/// single one of them explains enough of a revisit under the same appearance (measured at the
/// patrol's corners: 8–9 % of the features, under the 10 % minimum, so every such pass started
/// an experience). The experience's keyframes together do: the second day session adds nothing.
#[tokio::test]
async fn an_experience_verifies_as_a_whole() {
    let mut t = TestServer::start().await;
    let config = patrol_config(vec![Appearance::Day, Appearance::Day]);
    let GateRun { novel, revisits, stats, .. } = run_gate(&mut t, "parts", &config, 40, 4).await;
    assert!(novel[0] > 10, "the first session creates the places");
    assert_eq!(novel[1], 0, "the second day session: {novel:?}");
    assert!(revisits[1] > 0, "known appearances are not stored again");
    assert_eq!(stats["experiences_per_place"]["max"], 1, "{}", stats["experiences_per_place"]);
}

/// Keeps the first `keep` features of keyframes `range` (a bare wall at a turn).
fn thin_keyframes(file: &mut SessionFile, range: std::ops::Range<usize>, keep: usize) {
    for k in &mut file.keyframes[range] {
        let desc = BASE64.decode(&k.descriptors).unwrap();
        k.keypoints.truncate(keep);
        k.descriptors = BASE64.encode(&desc[..32 * k.keypoints.len()]);
        if let Some(l) = &mut k.landmarks {
            l.truncate(keep);
        }
        if let Some(d) = &mut k.depth {
            d.truncate(keep);
        }
    }
}

/// Keyframes too sparse to verify under any appearance (30 keypoints: the pipeline's 15-inlier
/// floor would need half of them) are no evidence of an appearance change. Four of them in a
/// row in the middle of the second day session used to exhaust the hysteresis' two misses and
/// start an experience; now they are bridged, and a night session still adds its appearance.
#[tokio::test]
async fn sparse_keyframes_do_not_start_an_experience() {
    let mut t = TestServer::start().await;
    let config = patrol_config(vec![Appearance::Day, Appearance::Day, Appearance::Night]);
    let edit = |session: usize, file: &mut SessionFile| {
        if session >= 1 {
            let mid = file.keyframes.len() / 2;
            thin_keyframes(file, mid..mid + 4, 30);
        }
    };
    let GateRun { novel, revisits, stats, .. } =
        run_gate_edited(&mut t, "sparse", &config, 40, 1, false, &edit).await;
    assert!(novel[0] > 10, "the first session creates the places");
    assert_eq!(novel[1], 0, "the second day session, with a sparse stretch: {novel:?}");
    assert!(revisits[1] > 0, "known appearances are not stored again");
    assert!(novel[2] * 10 >= novel[0] * 8, "night still adds its appearance: {novel:?}");
    assert_eq!(stats["experiences_per_place"]["max"], 2, "{}", stats["experiences_per_place"]);
}
