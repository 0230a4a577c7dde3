//! `POST /v1/maps/{map}/relocalize` with a PNG / JPEG and the camera as query parameters: the
//! server extracts ORB and answers as for features. A one-keyframe TUM fr1/xyz map (frame 0
//! with depth) relocalizes frame 1's PNG to ≤ 5 cm / 2°; bad images, a missing camera, unknown
//! parameters and oversized bodies are refused with a code and store nothing.

mod common;

use common::{TestServer, tum};
use serde_json::Value;

fn query(extra: &str) -> String {
    let c = tum::camera();
    let d = c.distortion.expect("fr1 has distortion");
    format!(
        "fx={}&fy={}&cx={}&cy={}&k1={}&k2={}&p1={}&p2={}&k3={}{extra}",
        c.fx, c.fy, c.cx, c.cy, d[0], d[1], d[2], d[3], d[4]
    )
}

async fn post(t: &TestServer, map: &str, q: &str, kind: &str, body: Vec<u8>) -> (u16, Value) {
    let res = t
        .http()
        .post(format!("{}/v1/maps/{map}/relocalize?{q}", t.url()))
        .header("content-type", kind)
        .body(body)
        .send()
        .await
        .expect("request");
    let status = res.status().as_u16();
    (status, res.json().await.unwrap_or(Value::Null))
}

/// A refused request: what it is, query, content type, body, status, error code.
type Case = (&'static str, String, &'static str, Vec<u8>, u16, &'static str);

#[tokio::test]
async fn a_png_frame_relocalizes_on_the_server_and_bad_images_are_refused() {
    let t = TestServer::start_with(tum::api()).await;
    let client = t.client();
    let map = tum::one_keyframe_map(&client, "tum").await;
    let (png, truth) = tum::query();
    let bytes = std::fs::read(&png).expect("frame 1");

    let (status, r) =
        post(&t, &map, &query("&timestamp=1305031102.275326"), "image/png", bytes.clone()).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["status"], "localized", "{r}");
    let (m, deg) = tum::pose_error(&r, &truth);
    eprintln!(
        "server-side PNG: {} inliers, {:.2} cm, {deg:.3}°, orb {} µs",
        r["inliers"],
        m * 100.0,
        r["timings_us"]["orb"]
    );
    assert!(m < 0.05 && deg < 2.0, "{m} m {deg}°");
    assert!(r["features"].as_u64().is_some_and(|n| n > 500), "{r}");
    assert!(r["timings_us"]["orb"].as_u64().is_some(), "{r}");
    assert_eq!(r["timestamp"], 1305031102.275326);
    assert!(r["false_accept_probability"].as_f64().is_some_and(|p| p < 1e-3), "{r}");
    let metrics = t.http().get(format!("{}/metrics", t.url())).send().await.unwrap();
    let metrics = metrics.text().await.unwrap();
    assert!(
        metrics.contains("lifemap_relocalization_stage_duration_seconds_count{stage=\"orb\"} 1"),
        "the extraction is a stage of /metrics: {metrics}"
    );

    // The same frame as a JPEG (re-encoded at quality 95) is decoded too.
    let rgb = image::load_from_memory(&bytes).expect("png").to_rgb8();
    let mut jpeg = std::io::Cursor::new(Vec::new());
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .encode_image(&rgb)
        .expect("jpeg");
    let (status, r) = post(&t, &map, &query(""), "image/jpeg", jpeg.into_inner()).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["status"], "localized", "{r}");
    assert!(r.get("timestamp").is_none(), "{r}");

    // Refusals: nothing is stored (not even a logged attempt).
    let before = t.row_counts().await;
    let depth16 = {
        let img = image::ImageBuffer::<image::Luma<u16>, _>::new(64, 48);
        let mut out = std::io::Cursor::new(Vec::new());
        image::DynamicImage::from(img).write_to(&mut out, image::ImageFormat::Png).expect("png");
        out.into_inner()
    };
    let cases: Vec<Case> = vec![
        ("garbage", query(""), "image/png", b"definitely not a png".to_vec(), 400, "invalid_image"),
        ("empty", query(""), "image/jpeg", Vec::new(), 400, "invalid_image"),
        ("16-bit depth", query(""), "image/png", depth16, 400, "invalid_image"),
        ("no camera", String::new(), "image/png", bytes.clone(), 400, "missing_camera"),
        ("no cy", "fx=1&fy=1&cx=1".into(), "image/png", bytes.clone(), 400, "missing_camera"),
        ("not a number", query("&fx=abc"), "image/png", bytes.clone(), 400, "invalid_query"),
        ("unknown parameter", query("&zoom=2"), "image/png", bytes.clone(), 400, "invalid_query"),
        (
            "bad timestamp",
            query("&timestamp=NaN"),
            "image/png",
            bytes.clone(),
            400,
            "invalid_query",
        ),
        (
            "zero focal length",
            "fx=0&fy=1&cx=1&cy=1".into(),
            "image/png",
            bytes.clone(),
            422,
            "invalid_camera",
        ),
        ("unsupported type", query(""), "image/gif", bytes.clone(), 415, "unsupported_media_type"),
    ];
    for (what, q, kind, body, want, code) in cases {
        let (status, r) = post(&t, &map, &q, kind, body).await;
        assert_eq!((status, r["error"]["code"].as_str()), (want, Some(code)), "{what}: {r}");
    }
    let (status, r) = post(&t, "999", &query(""), "image/png", bytes.clone()).await;
    assert_eq!(status, 404, "{r}");
    assert_eq!(t.row_counts().await, before, "a refused image changed the store");

    // Larger than the body limit: 413.
    drop(t);
    let api = lifemap::api::ApiConfig { body_limit: 64 * 1024, ..tum::api() };
    let t = TestServer::start_with(api).await;
    let map = t.client().create_map("small").await.expect("map").id;
    let (status, r) = post(&t, &map, &query(""), "image/png", bytes).await;
    assert_eq!((status, r["error"]["code"].as_str()), (413, Some("payload_too_large")), "{r}");
}
