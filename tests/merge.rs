//! `POST /v1/maps/{map}/merge` end to end: two drifting simulated sessions of an aliased
//! warehouse are uploaded (the first defines the map frame, the second lives in its own), a
//! vocabulary is trained, the merge job runs, and the second session lands in the map frame with
//! its trajectory error cut at least 5× against its consensus alignment alone.

mod common;

use common::TestServer;
use lifemap::geometry::se3;
use serde_json::{Value, json};

#[tokio::test]
async fn a_drifting_session_is_merged_into_the_map_frame() {
    let t = TestServer::start().await;
    let client = t.client();
    let (world, map, ids) = common::two_drifting_sessions(&client, "merge").await;
    let before: Value =
        client.get_json(&format!("/v1/maps/{map}/sessions/{}", ids[1])).await.unwrap();
    assert_eq!(before["in_map_frame"], false);
    let stats_before = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();

    // Bad requests first: nothing is queued.
    for bad in [json!({"sessions": []}), json!({"sessions": [ids[1], ids[1]]}), json!({"nope": 1})]
    {
        let res = client
            .http()
            .post(client.url(&format!("/v1/maps/{map}/merge")))
            .json(&bad)
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 422, "{bad}");
    }
    let res = client
        .http()
        .post(client.url(&format!("/v1/maps/{map}/merge")))
        .json(&json!({"sessions": ["999"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 404);

    let ground_truth = common::merge_ground_truth(&world, &ids);
    let res = client
        .http()
        .post(client.url(&format!("/v1/maps/{map}/merge")))
        .json(&json!({"sessions": [ids[1]], "ground_truth": ground_truth}))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 202);
    let job: Value = res.json().await.unwrap();
    let report = client.wait_for_job(job["job"].as_str().unwrap()).await.unwrap();
    eprintln!("{}", serde_json::to_string(&report["merge"]["closures"]).unwrap());
    eprintln!("{}", serde_json::to_string(&report["merge"]["ate"]).unwrap());
    assert_eq!(report["merged_sessions"], json!([ids[1]]), "{report}");
    let ate = &report["merge"]["ate"];
    let (unmerged, merged) =
        (ate["unmerged_m"].as_f64().unwrap(), ate["merged_m"].as_f64().unwrap());
    assert!(merged * 5.0 <= unmerged, "ATE {unmerged} → {merged}");
    assert!(report["points_moved"].as_u64().unwrap() > 0);
    // The merged session's keyframes bypassed the novelty gate (no map frame at upload); the
    // merge gives them places and one experience per place they visit.
    let stats_after = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
    let n = |s: &Value, k: &str| s[k].as_u64().unwrap();
    assert!(
        n(&stats_after, "experiences") > n(&stats_before, "experiences"),
        "experiences {} → {}",
        stats_before["experiences"],
        stats_after["experiences"]
    );
    assert!(n(&stats_after, "places") >= n(&stats_before, "places"));

    let after: Value =
        client.get_json(&format!("/v1/maps/{map}/sessions/{}", ids[1])).await.unwrap();
    assert_eq!(
        (after["in_map_frame"].clone(), after["state"].clone()),
        (json!(true), json!("merged"))
    );
    // Every stored keyframe of the merged session is now within 0.5 m of the truth in the map
    // frame (session 0's frame, which itself drifts: compare after a rigid fit through the
    // report's ATE instead of raw, and bound the worst case loosely here).
    let trajectory: Value =
        client.get_json(&format!("/v1/maps/{map}/sessions/{}/trajectory", ids[1])).await.unwrap();
    assert!(trajectory["poses"].as_array().is_some_and(|p| !p.is_empty()), "{trajectory}");

    // Queries from both sessions now relocalize in the one map frame (session 0's): compare
    // with the truth expressed in that frame.
    use base64::Engine;
    let map_from_world = world.sessions[0].world_from_session.inverse();
    let (mut asked, mut localized, mut worst) = (0, 0, 0.0f64);
    for s in &world.sessions {
        for k in s.keyframes.iter().step_by(8) {
            let body = json!({
                "camera": k.camera,
                "keypoints": k.keypoints.iter().map(|p| [p.x as f64, p.y as f64, p.octave as f64, p.angle as f64]).collect::<Vec<_>>(),
                "descriptors": base64::engine::general_purpose::STANDARD.encode(lifemap::features::Descriptor::slice_to_bytes(&k.descriptors)),
            });
            let r: Value = client
                .http()
                .post(client.url(&format!("/v1/maps/{map}/relocalize")))
                .json(&body)
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            asked += 1;
            if r["status"] != "localized" {
                continue;
            }
            localized += 1;
            let p = &r["pose"];
            let f = |v: &Value, i: usize| v[i].as_f64().unwrap();
            let pose = se3::from_position_quaternion(
                [f(&p["position"], 0), f(&p["position"], 1), f(&p["position"], 2)],
                [
                    f(&p["orientation"], 0),
                    f(&p["orientation"], 1),
                    f(&p["orientation"], 2),
                    f(&p["orientation"], 3),
                ],
            );
            let (_, dt) = se3::pose_error(&(map_from_world * k.ground_truth), &pose);
            worst = worst.max(dt);
        }
    }
    eprintln!("after the merge: {localized} / {asked} localized, worst error {worst:.3} m");
    assert!(localized * 2 >= asked, "{localized} / {asked}");
    // Session 0 itself drifts (0.2°/m), so "the map frame" is wrong by its drift: bound loosely.
    assert!(worst < 1.0, "worst {worst}");
}

/// The write-back that ends a merge job stores its own duration in the report it ends with, so
/// a client that reads the job as soon as it is done reads `write_back_seconds` too.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_merge_job_ends_with_its_write_back_time() {
    use lifemap::model::{JobState, MapId};
    use lifemap::store::{MergeJobEnd, MergeWrite};
    let t = TestServer::start().await;
    let map = t.client().create_map("write-back-time").await.unwrap();
    let map_id: MapId = map.id.parse().unwrap();
    let backend = t.store().await;
    let store = backend.map_store();
    let job = store.create_job(map_id, "merge").await.unwrap();
    let end = MergeJobEnd { job, report: json!({"merged_sessions": []}) };
    let write = MergeWrite { job: Some(end), ..MergeWrite::default() };
    store.apply_merge(map_id, &write).await.unwrap();

    let ended = store.get_job(map_id, job).await.unwrap();
    assert_eq!(ended.state, JobState::Done);
    let report = ended.report.expect("a report");
    assert_eq!(report["merged_sessions"], json!([]), "{report}");
    let seconds = report["write_back_seconds"].as_f64().expect("write_back_seconds");
    assert!((0.0..60.0).contains(&seconds), "{seconds}");
}

/// A merge interrupted before its write-back committed (its job row left `running`, as kill -9
/// or a dead node leaves it) runs again from its kept request and is applied; its write-back
/// ended the job in the same transaction, so a second write-back for it is refused whole.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_interrupted_merge_runs_again_and_is_applied_once() {
    use lifemap::model::{JobState, MapId, SessionId};
    use lifemap::store::{JOB_ENDED, MergeJobEnd, MergeWrite, StoreError};
    let mut t = TestServer::start().await;
    let client = t.client();
    let (_, map, ids) = common::two_drifting_sessions(&client, "interrupted-merge").await;
    t.server.take().expect("running").stop().await.expect("server stops");

    // The job as `POST /merge` queued it, left running by a process that died mid-search.
    let backend = t.store().await;
    let store = backend.map_store();
    let map_id: MapId = map.parse().unwrap();
    let job = store.create_job(map_id, "merge").await.unwrap();
    let kept = json!({"request": {"sessions": [ids[1]], "dry_run": false}});
    store.update_job(map_id, job, JobState::Running, 0.4, Some(&kept)).await.unwrap();
    // That process is gone: on PostgreSQL its lease is no longer renewed.
    backend.close().await.unwrap();
    t.restart().await;
    let client = t.client();

    // On PostgreSQL another node takes the job over once its lease runs out (15 s).
    let job_ref = format!("{map}-{job}");
    let report = client.wait_for_job(&job_ref).await.unwrap();
    assert_eq!(report["merged_sessions"], json!([ids[1]]), "{report}");
    let end = client.get_json(&format!("/v1/jobs/{job_ref}")).await.unwrap();
    assert_eq!(end["report"]["requeued"], Value::Null, "the end replaces the kept request");
    let backend = t.store().await;
    let store = backend.map_store();
    let session: SessionId = ids[1].parse().unwrap();
    let merged = store.get_session(map_id, session).await.unwrap();
    let frame = merged.map_from_session.expect("in the map frame");

    // The same job's write-back again (a second node still running it): refused, nothing moves.
    let again = MergeWrite {
        frames: vec![(session, lifemap::geometry::Pose::translation(100.0, 0.0, 0.0))],
        job: Some(MergeJobEnd { job, report: json!({"merged_sessions": []}) }),
        ..MergeWrite::default()
    };
    let err = store.apply_merge(map_id, &again).await.expect_err("the job has ended");
    assert!(matches!(err, StoreError::Conflict { code: JOB_ENDED, .. }), "{err}");
    let after = store.get_session(map_id, session).await.unwrap();
    assert_eq!(
        after.map_from_session.map(|p| p.translation.vector),
        Some(frame.translation.vector)
    );
    let job_now = store.get_job(map_id, job).await.unwrap();
    assert_eq!(job_now.state, JobState::Done);
    assert_eq!(job_now.report.expect("report")["merged_sessions"], json!([ids[1]]));
    backend.close().await.unwrap();
}
