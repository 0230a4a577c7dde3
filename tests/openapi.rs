//! `openapi/openapi.yaml` is the machine-readable contract: the server serves it verbatim, it
//! lists exactly the routes of `lifemap::api::ROUTES`, it names every error code the source can
//! return, its `$ref`s resolve and its schemas compile. Every response of every `TestServer` is
//! checked against it (`common::spec`); the checker itself is tested here.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use axum::http::{Method, StatusCode};
use common::spec::{SPEC, check};
use lifemap::api::observe::ObservedResponse;
use serde_json::{Value, json};

const METHODS: &[&str] = &["get", "put", "post", "delete", "options", "head", "patch", "trace"];

fn spec_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.yaml")
}

fn spec() -> String {
    std::fs::read_to_string(spec_path()).expect("read openapi/openapi.yaml")
}

/// `(method, path)` of every operation under `paths:`.
fn operations(spec: &Value) -> Vec<(String, String)> {
    let paths = spec["paths"].as_object().expect("`paths` is a map");
    let mut out = Vec::new();
    for (path, item) in paths {
        for key in item.as_object().expect("a path item is a map").keys() {
            if METHODS.contains(&key.as_str()) {
                out.push((key.clone(), path.clone()));
            } else {
                assert!(
                    ["parameters", "summary", "description"].contains(&key.as_str()),
                    "{path}: unexpected key {key:?}"
                );
            }
        }
    }
    out
}

#[tokio::test]
async fn served_spec_is_the_checked_in_file() {
    let t = common::TestServer::start().await;
    let res = reqwest::get(format!("{}/openapi.yaml", t.url())).await.expect("GET /openapi.yaml");
    assert_eq!(res.status(), 200);
    let content_type = res
        .headers()
        .get(reqwest::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    assert!(content_type.contains("yaml"), "content type {content_type:?}");
    let served = res.bytes().await.expect("body");
    let file = std::fs::read(spec_path()).expect("read openapi/openapi.yaml");
    assert!(
        served[..] == file[..],
        "GET /openapi.yaml ({} bytes) differs from openapi/openapi.yaml ({} bytes): rebuild",
        served.len(),
        file.len()
    );
}

#[test]
fn spec_operations_are_exactly_the_routes() {
    let ops = operations(&SPEC);
    let in_yaml: BTreeSet<(String, String)> = ops.iter().cloned().collect();
    assert_eq!(in_yaml.len(), ops.len(), "an operation appears twice in the yaml: {ops:?}");
    let routes: BTreeSet<(String, String)> =
        lifemap::api::ROUTES.iter().map(|(m, p)| (m.to_string(), p.to_string())).collect();
    assert_eq!(routes.len(), lifemap::api::ROUTES.len(), "ROUTES lists a route twice");
    let undocumented: Vec<_> = routes.difference(&in_yaml).collect();
    let unserved: Vec<_> = in_yaml.difference(&routes).collect();
    assert!(
        undocumented.is_empty() && unserved.is_empty(),
        "routes missing from openapi.yaml: {undocumented:?}\n\
         operations in openapi.yaml that ROUTES lacks: {unserved:?}"
    );
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("read {}: {e}", dir.display())) {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The string literal at the start of `s` (after whitespace), if it is a snake_case code.
fn code_literal(s: &str) -> Option<&str> {
    let s = s.trim_start().strip_prefix('"')?;
    let code = &s[..s.find('"')?];
    let snake = code.starts_with(|c: char| c.is_ascii_lowercase())
        && code.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
    snake.then_some(code)
}

/// Error codes passed as literals to `ApiError` / `StoreError` constructors in `text`.
fn codes_in(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for pattern in ["ApiError::invalid(", "ApiError::bad_request(", "ApiError::new(", "code: "] {
        for (at, _) in text.match_indices(pattern) {
            let mut rest = &text[at + pattern.len()..];
            if pattern == "ApiError::new(" {
                // Skip the status argument: `StatusCode::NAME,`.
                let Some(r) = rest.trim_start().strip_prefix("StatusCode::") else {
                    continue;
                };
                let Some(comma) = r.find(',') else { continue };
                rest = &r[comma + 1..];
            }
            if let Some(code) = code_literal(rest) {
                out.push(code.to_owned());
            }
        }
    }
    out
}

/// Whether `word` occurs in `text` as a whole snake_case word.
fn mentions(text: &str, word: &str) -> bool {
    let part = |c: char| c.is_ascii_alphanumeric() || c == '_';
    text.match_indices(word)
        .any(|(at, _)| !text[..at].ends_with(part) && !text[at + word.len()..].starts_with(part))
}

#[test]
fn every_error_code_in_the_source_is_documented() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("src/api"), &mut files);
    rust_files(&root.join("src/store"), &mut files);
    let mut codes: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for file in &files {
        let text = std::fs::read_to_string(file).expect("read source");
        let name = file.strip_prefix(root).unwrap_or(file).display().to_string();
        for code in codes_in(&text) {
            codes.entry(code).or_default().insert(name.clone());
        }
    }
    // Guard the scan itself: these are known to exist, one per pattern and directory.
    for known in ["invalid_quaternion", "invalid_base64", "method_not_allowed", "map_name_taken"] {
        assert!(codes.contains_key(known), "the source scan missed {known:?}: found {codes:?}");
    }
    let yaml = spec();
    let missing: Vec<String> = codes
        .iter()
        .filter(|(code, _)| !mentions(&yaml, code))
        .map(|(code, files)| format!("{code} (in {})", Vec::from_iter(files.clone()).join(", ")))
        .collect();
    assert!(
        missing.is_empty(),
        "error codes returned by the server but not named in openapi/openapi.yaml:\n  {}",
        missing.join("\n  ")
    );
}

/// Every `$ref` value in `value`, with the pointer where it stands.
fn refs(value: &Value, at: String, out: &mut Vec<(String, String)>) {
    match value {
        Value::Object(map) => {
            for (key, v) in map {
                match (key.as_str(), v) {
                    ("$ref", Value::String(target)) => out.push((at.clone(), target.clone())),
                    _ => refs(v, format!("{at}/{key}"), out),
                }
            }
        }
        Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                refs(v, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
}

#[test]
fn a_key_given_twice_is_refused() {
    // The spec is loaded through the YAML crate's value for this (`common::spec::SPEC`).
    let twice = "responses:\n  '503': {}\n  '500': {}\n  '503': {}\n";
    assert!(yaml_serde::from_str::<yaml_serde::Value>(twice).is_err());
    assert!(SPEC.is_object());
}

#[test]
fn every_ref_points_to_a_defined_component() {
    assert_eq!(SPEC["openapi"], "3.1.0");
    let mut found = Vec::new();
    refs(&SPEC, String::new(), &mut found);
    assert!(found.len() > 100, "only {} $refs: is the walk broken?", found.len());
    let dangling: Vec<String> = found
        .iter()
        .filter(|(_, target)| {
            !target.starts_with("#/components/")
                || SPEC.pointer(target.trim_start_matches('#')).is_none()
        })
        .map(|(at, target)| format!("{at}: {target}"))
        .collect();
    assert!(SPEC.pointer("/components/schemas/Error").is_some(), "no shared Error schema");
    assert!(dangling.is_empty(), "$refs to undefined components:\n  {}", dangling.join("\n  "));
}

/// A JSON response of `route` as the server would send it.
fn response<'a>(
    method: &'a Method,
    route: &'a str,
    status: u16,
    body: &'a [u8],
) -> ObservedResponse<'a> {
    ObservedResponse {
        method,
        route: Some(route),
        status: StatusCode::from_u16(status).expect("status"),
        content_type: Some("application/json"),
        body,
    }
}

#[test]
fn the_response_checker_refuses_what_the_spec_does_not_allow() {
    let get = Method::GET;
    let stats = "/v1/maps/{map}/stats";
    let error = serde_json::to_vec(&json!({"error": {"code": "map_not_found", "message": "no"}}))
        .expect("json");
    assert_eq!(check(&SPEC, &response(&get, stats, 404, &error)), Ok(()));
    // A status the operation does not document.
    let refused = check(&SPEC, &response(&get, stats, 418, &error)).expect_err("418");
    assert!(refused.contains("not documented"), "{refused}");
    // A body of the wrong shape for its status.
    let refused = check(&SPEC, &response(&get, stats, 200, &error)).expect_err("200 error body");
    assert!(refused.contains("breaks"), "{refused}");
    let wrong_type =
        serde_json::to_vec(&json!({"error": {"code": 7, "message": "no"}})).expect("json");
    check(&SPEC, &response(&get, stats, 404, &wrong_type)).expect_err("numeric code");
    // A content type it does not list, a body that is not JSON, an operation not in the spec.
    let mut html = response(&get, stats, 404, b"<p>no</p>");
    html.content_type = Some("text/html");
    check(&SPEC, &html).expect_err("text/html");
    check(&SPEC, &response(&get, stats, 404, b"{")).expect_err("not JSON");
    check(&SPEC, &response(&Method::PATCH, stats, 200, &error)).expect_err("PATCH");
    // Unrouted answers must still be the error shape.
    let unrouted = ObservedResponse { route: None, ..response(&get, stats, 404, b"[]") };
    check(&SPEC, &unrouted).expect_err("unrouted non-error");
}

#[test]
fn every_response_schema_compiles() {
    let mut checked = 0;
    for (method, path) in operations(&SPEC) {
        let responses = &SPEC["paths"][&path][&method]["responses"];
        for status in responses.as_object().expect("responses").keys() {
            let Ok(code) = status.parse::<u16>() else { continue };
            // An empty object reaches the compile step; whether it is valid is not the point.
            let method =
                Method::from_bytes(method.to_ascii_uppercase().as_bytes()).expect("method");
            if let Err(e) = check(&SPEC, &response(&method, &path, code, b"{}")) {
                assert!(!e.contains("does not compile") && !e.contains("not in the spec"), "{e}");
            }
            checked += 1;
        }
    }
    assert!(checked > 200, "only {checked} responses");
}

#[test]
fn the_example_vocabulary_is_accepted() {
    let text = SPEC
        .pointer("/paths/~1v1~1maps~1{map}~1vocabulary/put/requestBody/content/text~1plain/example")
        .and_then(Value::as_str)
        .expect("importVocabulary has a text example")
        .to_owned();
    let vocabulary = lifemap::vocab::Vocabulary::from_dbow2_text(&text)
        .unwrap_or_else(|e| panic!("the spec's example vocabulary is rejected: {e}\n{text}"));
    assert!(vocabulary.num_words() >= 2);
    // And it is in the exact form export writes.
    assert_eq!(vocabulary.to_dbow2_text(), text);
}
