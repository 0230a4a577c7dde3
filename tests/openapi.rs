//! `openapi/openapi.yaml` is the machine-readable contract: the server serves it verbatim, it
//! lists exactly the routes of `lifemap::api::ROUTES`, it names every error code the source can
//! return, and its `$ref`s resolve. The yaml is parsed line by line (no YAML crate) under the
//! formatting rules stated at the top of the file.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const METHODS: &[&str] = &["get", "put", "post", "delete", "options", "head", "patch", "trace"];

fn spec_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.yaml")
}

fn spec() -> String {
    std::fs::read_to_string(spec_path()).expect("read openapi/openapi.yaml")
}

/// Leading spaces of a line and the rest, or `None` for blank and comment lines.
fn indented(line: &str) -> Option<(usize, &str)> {
    let rest = line.trim_start_matches(' ');
    if rest.trim().is_empty() || rest.starts_with('#') {
        return None;
    }
    Some((line.len() - rest.len(), rest.trim_end()))
}

/// The lines of the top-level section `name:` (up to the next top-level key).
fn section<'a>(yaml: &'a str, name: &str) -> Vec<&'a str> {
    let header = format!("{name}:");
    let mut lines = yaml.lines().skip_while(|l| l.trim_end() != header);
    assert!(lines.next().is_some(), "no top-level `{header}` in the yaml");
    lines.take_while(|l| !matches!(indented(l), Some((0, _)))).collect()
}

/// `(method, path)` of every operation under `paths:`.
fn operations(yaml: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut path: Option<String> = None;
    for line in section(yaml, "paths") {
        let Some((indent, text)) = indented(line) else {
            continue;
        };
        match indent {
            2 => {
                assert!(
                    text.starts_with('/') && text.ends_with(':'),
                    "a two-space key under `paths:` must be a path: {line:?}"
                );
                path = Some(text.trim_end_matches(':').trim_matches('\'').to_owned());
            }
            4 => {
                let key = text.trim_end_matches(':');
                let path = path.as_ref().unwrap_or_else(|| panic!("{line:?} outside a path"));
                if METHODS.contains(&key) {
                    out.push((key.to_owned(), path.clone()));
                } else {
                    assert!(
                        ["parameters:", "summary:", "description:", "servers:"]
                            .iter()
                            .any(|k| text.starts_with(k)),
                        "unexpected four-space key under {path}: {line:?}"
                    );
                }
            }
            _ => {}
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
    let yaml = spec();
    let ops = operations(&yaml);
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

#[test]
fn every_ref_points_to_a_defined_component() {
    let yaml = spec();
    assert!(!yaml.contains('\t'), "tabs in openapi.yaml");
    assert!(yaml.lines().any(|l| l.trim_end() == "openapi: 3.1.0"), "not OpenAPI 3.1.0");
    for (i, line) in yaml.lines().enumerate() {
        if let Some((indent, _)) = indented(line) {
            assert!(indent % 2 == 0, "line {}: odd indentation: {line:?}", i + 1);
        }
    }
    // Components defined: `  kind:` then `    Name:`.
    let mut defined: BTreeSet<String> = BTreeSet::new();
    let mut kind: Option<&str> = None;
    for line in section(&yaml, "components") {
        match indented(line) {
            Some((2, text)) => kind = Some(text.trim_end_matches(':')),
            Some((4, text)) if text.ends_with(':') => {
                let kind = kind.unwrap_or_else(|| panic!("{line:?} outside a component kind"));
                let name = text.trim_end_matches(':');
                assert!(
                    defined.insert(format!("#/components/{kind}/{name}")),
                    "{kind}/{name} is defined twice"
                );
            }
            _ => {}
        }
    }
    let mut refs = 0;
    let mut dangling = Vec::new();
    for (i, line) in yaml.lines().enumerate() {
        if indented(line).is_none() {
            continue; // blank or comment
        }
        let Some(at) = line.find("$ref:") else {
            continue;
        };
        let target = line[at + "$ref:".len()..].trim().trim_matches(|c| c == '\'' || c == '"');
        refs += 1;
        if !defined.contains(target) {
            dangling.push(format!("line {}: {target}", i + 1));
        }
    }
    assert!(refs > 0, "no $ref in the yaml: is the scan broken?");
    assert!(defined.contains("#/components/schemas/Error"), "no shared Error schema");
    assert!(dangling.is_empty(), "$refs to undefined components:\n  {}", dangling.join("\n  "));
}

/// The block scalar of the first `example: |` after `operationId: {operation}`, dedented.
fn operation_example(yaml: &str, operation: &str) -> String {
    let mut lines = yaml.lines().skip_while(|l| l.trim() != format!("operationId: {operation}"));
    assert!(lines.next().is_some(), "no operation {operation}");
    let header = lines
        .find(|l| l.trim() == "example: |")
        .unwrap_or_else(|| panic!("{operation} has no block example"));
    let indent = header.len() - header.trim_start().len();
    lines
        .take_while(|l| l.trim().is_empty() || l.len() - l.trim_start().len() > indent)
        .map(|l| format!("{}\n", l.get(indent + 2..).unwrap_or("")))
        .collect::<String>()
        .trim_end_matches('\n')
        .to_owned()
        + "\n"
}

#[test]
fn the_example_vocabulary_is_accepted() {
    let text = operation_example(&spec(), "importVocabulary");
    let vocabulary = lifemap::vocab::Vocabulary::from_dbow2_text(&text)
        .unwrap_or_else(|e| panic!("the spec's example vocabulary is rejected: {e}\n{text}"));
    assert!(vocabulary.num_words() >= 2);
    // And it is in the exact form export writes.
    assert_eq!(vocabulary.to_dbow2_text(), text);
}
