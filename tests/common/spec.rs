//! Every response a test server sends is checked against `openapi/openapi.yaml`: the status is
//! documented for the operation, the content type is one it lists, and a JSON body is valid
//! against the schema given for that status. A server with violations fails its test when it is
//! dropped (see `TestServer`'s `Drop`).

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, LazyLock, Mutex};

use lifemap::api::observe::{ObservedResponse, Observer, ResponseObserver};
use serde_json::Value;

/// The spec as JSON, parsed once per test binary.
pub static SPEC: LazyLock<Value> = LazyLock::new(|| {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.yaml");
    let text = std::fs::read_to_string(&path).expect("read openapi/openapi.yaml");
    // Through the YAML crate's own value, which refuses a key given twice in one mapping (a
    // JSON map would keep the last silently, and browsers' parsers refuse the file).
    let yaml: yaml_serde::Value =
        yaml_serde::from_str(&text).unwrap_or_else(|e| panic!("openapi/openapi.yaml: {e}"));
    serde_json::to_value(yaml).expect("the spec maps to JSON")
});

/// Compiled validators by JSON pointer of their schema (shared by every server of the binary).
static VALIDATORS: LazyLock<Mutex<HashMap<String, Arc<jsonschema::Validator>>>> =
    LazyLock::new(Mutex::default);

/// Collects the violations of one server's responses.
#[derive(Default)]
pub struct SpecCheck {
    violations: Mutex<Vec<String>>,
}

impl SpecCheck {
    pub fn observer(self: &Arc<Self>) -> Observer {
        Observer(Some(self.clone()))
    }

    /// The violations so far, emptied.
    pub fn take(&self) -> Vec<String> {
        std::mem::take(&mut *self.violations.lock().expect("violations"))
    }
}

impl ResponseObserver for SpecCheck {
    fn observe(&self, response: &ObservedResponse<'_>) {
        if let Err(violation) = check(&SPEC, response) {
            let what = format!(
                "{} {} → {}: {violation}",
                response.method,
                response.route.unwrap_or("(no route)"),
                response.status.as_u16()
            );
            self.violations.lock().expect("violations").push(what);
        }
    }
}

/// Escapes one JSON-pointer segment (RFC 6901).
fn escape(segment: &str) -> String {
    segment.replace('~', "~0").replace('/', "~1")
}

/// Follows `$ref`s (local ones only, as the spec uses) to the object and its pointer.
fn resolve(spec: &Value, mut pointer: String) -> Result<(&Value, String), String> {
    for _ in 0..8 {
        let value =
            spec.pointer(&pointer).ok_or_else(|| format!("{pointer} is not in the spec"))?;
        match value.get("$ref").and_then(Value::as_str) {
            Some(target) => {
                pointer = target.strip_prefix('#').ok_or("a non-local $ref")?.to_owned();
            }
            None => return Ok((value, pointer)),
        }
    }
    Err(format!("$ref chain too long at {pointer}"))
}

/// Whether a documented media range (`image/*`, `*/*`, exact) covers `media`.
fn covers(range: &str, media: &str) -> bool {
    match range.split_once('/') {
        Some(("*", "*")) => true,
        Some((kind, "*")) => media.split_once('/').is_some_and(|(k, _)| k == kind),
        _ => range == media,
    }
}

/// Checks one response against the spec; the error says what disagrees.
pub fn check(spec: &Value, response: &ObservedResponse<'_>) -> Result<(), String> {
    // HEAD answers are GET answers without a body; the spec lists GET.
    if response.method == axum::http::Method::HEAD {
        return Ok(());
    }
    let status = response.status.as_u16();
    let responses = match response.route {
        Some(route) => {
            let method = response.method.as_str().to_ascii_lowercase();
            let path = format!("/paths/{}", escape(route));
            if spec.pointer(&path).is_none() {
                return Err("the path is not in the spec".into());
            }
            let pointer = format!("{path}/{method}/responses");
            if spec.pointer(&pointer).is_none() {
                // A method the path does not take: the access rules refuse it (403), or the
                // router does (405), with the documented error shape.
                if ![403, 405].contains(&status) {
                    return Err("the operation is not in the spec".into());
                }
                return validate_json(spec, response, "/components/schemas/Error".into());
            }
            pointer
        }
        // No route matched (404, 405): the body must still be the documented error shape.
        None => return validate_json(spec, response, "/components/schemas/Error".into()),
    };
    let documented = [status.to_string(), format!("{}XX", status / 100), "default".into()]
        .into_iter()
        .map(|key| format!("{responses}/{key}"))
        .find(|p| spec.pointer(p).is_some())
        .ok_or_else(|| format!("status {status} is not documented"))?;
    let (object, pointer) = resolve(spec, documented)?;
    let Some(content) = object.get("content").and_then(Value::as_object) else {
        return if response.body.is_empty() {
            Ok(())
        } else {
            Err(format!("a body of {} bytes where the spec documents none", response.body.len()))
        };
    };
    let media = response
        .content_type
        .ok_or("no Content-Type")?
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase();
    let range = content.keys().find(|range| covers(range, &media)).ok_or_else(|| {
        format!("Content-Type {media} is not among {:?}", content.keys().collect::<Vec<_>>())
    })?;
    if media == "application/json" || media.ends_with("+json") {
        let schema = format!("{pointer}/content/{}/schema", escape(range));
        if spec.pointer(&schema).is_some() {
            return validate_json(spec, response, schema);
        }
    }
    Ok(())
}

fn validate_json(
    spec: &Value,
    response: &ObservedResponse<'_>,
    schema: String,
) -> Result<(), String> {
    let body: Value = serde_json::from_slice(response.body)
        .map_err(|e| format!("the body is not JSON ({e}): {}", preview(response.body)))?;
    let validator = validator(spec, &schema)?;
    let errors: Vec<String> = validator
        .iter_errors(&body)
        .take(5)
        .map(|e| format!("at {}: {e}", e.instance_path()))
        .collect();
    if errors.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "the body breaks {schema}: {}; body {}",
            errors.join("; "),
            preview(response.body)
        ))
    }
}

/// The validator of the schema at `pointer`: the whole spec as the root resource (so its
/// `#/components/...` references resolve) with a root `$ref` to that schema.
fn validator(spec: &Value, pointer: &str) -> Result<Arc<jsonschema::Validator>, String> {
    let mut cache = VALIDATORS.lock().expect("validators");
    if let Some(v) = cache.get(pointer) {
        return Ok(v.clone());
    }
    let mut root = spec.clone();
    let object = root.as_object_mut().ok_or("the spec is not an object")?;
    object.insert("$ref".into(), Value::String(format!("#{}", uri_fragment(pointer))));
    let compiled = jsonschema::options()
        .with_draft(jsonschema::Draft::Draft202012)
        .build(&root)
        .map_err(|e| format!("the schema at {pointer} does not compile: {e}"))?;
    let compiled = Arc::new(compiled);
    cache.insert(pointer.to_owned(), compiled.clone());
    Ok(compiled)
}

/// A JSON pointer as a URI fragment: characters a URI may not hold (`{`, `}` of path templates)
/// percent-encoded.
fn uri_fragment(pointer: &str) -> String {
    let mut out = String::with_capacity(pointer.len());
    for c in pointer.chars() {
        match c {
            'A'..='Z'
            | 'a'..='z'
            | '0'..='9'
            | '-'
            | '.'
            | '_'
            | '~'
            | '/'
            | '!'
            | '$'
            | '&'
            | '\''
            | '('
            | ')'
            | '*'
            | '+'
            | ','
            | ';'
            | '='
            | ':'
            | '@' => out.push(c),
            _ => {
                let mut buf = [0u8; 4];
                for b in c.encode_utf8(&mut buf).bytes() {
                    out.push_str(&format!("%{b:02X}"));
                }
            }
        }
    }
    out
}

fn preview(body: &[u8]) -> String {
    let text = String::from_utf8_lossy(body);
    let mut cut: String = text.chars().take(300).collect();
    if cut.len() < text.len() {
        cut.push('…');
    }
    cut
}
