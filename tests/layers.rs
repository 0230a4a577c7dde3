//! The layering ARCHITECTURE.md promises, checked on the manifests: the core crates name no
//! service, storage, wire-format or simulator crate, and depend only on crates below them; the
//! client-side crates (wire schema, client) depend on exactly what they list and on no core or
//! server crate.

use std::path::Path;

/// Each core crate and the lifemap crates it may depend on (its layer and below).
const CORE: &[(&str, &[&str])] = &[
    ("geometry", &[]),
    ("vision", &["lifemap-geometry"]),
    ("graph", &["lifemap-geometry"]),
    ("sim", &["lifemap-geometry"]),
    // The simulator only behind the `fixtures` feature (checked below).
    ("pipeline", &["lifemap-geometry", "lifemap-vision", "lifemap-graph", "lifemap-sim"]),
];

/// The crates a client builds from, and every crate each may depend on: a robot's client pulls
/// in no server, storage or pipeline code.
const CLIENT_SIDE: &[(&str, &[&str])] = &[
    ("wire", &["serde", "serde_json", "bincode", "thiserror"]),
    (
        "client",
        &["lifemap-wire", "serde", "serde_json", "thiserror", "reqwest", "tokio", "bytes", "clap"],
    ),
];

/// Crates that belong to the adapters (HTTP, SQL, async runtime, JSON, CLI, client).
const FORBIDDEN: &[&str] = &[
    "tokio",
    "axum",
    "sqlx",
    "serde_json",
    "tower",
    "tower-http",
    "hyper",
    "reqwest",
    "clap",
    "tracing",
    "bincode",
    "anyhow",
];

/// The names in a manifest's `[dependencies]` table (not dev- or build-dependencies).
fn normal_dependencies(manifest: &str) -> Vec<String> {
    let mut in_deps = false;
    let mut names = Vec::new();
    for line in manifest.lines().map(str::trim) {
        if line.starts_with('[') {
            in_deps = line == "[dependencies]";
            continue;
        }
        if in_deps && !line.is_empty() && !line.starts_with('#') {
            let name = line.split(['=', '.', ' ']).next().unwrap_or("").trim();
            names.push(name.to_string());
        }
    }
    names
}

#[test]
fn core_crates_depend_only_downwards_and_on_no_adapter_crate() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (dir, allowed) in CORE {
        let path = root.join("crates").join(dir).join("Cargo.toml");
        let manifest = std::fs::read_to_string(&path).expect("core crate manifest");
        let deps = normal_dependencies(&manifest);
        assert!(!deps.is_empty() || *dir == "geometry", "{}: no dependencies parsed", dir);
        for dep in &deps {
            assert!(!FORBIDDEN.contains(&dep.as_str()), "crates/{dir} depends on {dep}");
            if dep.starts_with("lifemap") {
                assert!(allowed.contains(&dep.as_str()), "crates/{dir} depends upwards on {dep}");
            }
        }
    }
}

#[test]
fn the_pipeline_sees_the_simulator_only_behind_its_fixtures_feature() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/pipeline/Cargo.toml");
    let manifest = std::fs::read_to_string(path).expect("pipeline manifest");
    let sim = manifest
        .lines()
        .skip_while(|l| l.trim() != "[dependencies]")
        .take_while(|l| !l.starts_with("[features]") && !l.starts_with("[dev-"))
        .find(|l| l.starts_with("lifemap-sim"))
        .expect("lifemap-sim among the dependencies");
    assert!(sim.contains("optional = true"), "lifemap-sim must be optional: {sim}");
    assert!(manifest.contains("fixtures = [\"dep:lifemap-sim\"]"));
}

#[test]
fn client_side_crates_depend_only_on_what_they_list() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (dir, allowed) in CLIENT_SIDE {
        let path = root.join("crates").join(dir).join("Cargo.toml");
        let manifest = std::fs::read_to_string(&path).expect("client-side crate manifest");
        for dep in normal_dependencies(&manifest) {
            assert!(allowed.contains(&dep.as_str()), "crates/{dir} depends on {dep}");
        }
    }
}

#[test]
fn the_manifest_parser_sees_dependencies() {
    let deps = normal_dependencies(
        "[package]\nname = \"x\"\n[dependencies]\nserde_json = \"1\"\nlifemap-sim.workspace = true\n\
         # a comment\n[dev-dependencies]\ntokio = \"1\"\n",
    );
    assert_eq!(deps, ["serde_json", "lifemap-sim"]);
}

#[test]
fn every_core_crate_is_checked() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates");
    let mut dirs: Vec<String> = std::fs::read_dir(&root)
        .expect("crates/")
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("Cargo.toml").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    dirs.sort();
    let mut listed: Vec<String> =
        CORE.iter().chain(CLIENT_SIDE).map(|(d, _)| d.to_string()).collect();
    listed.sort();
    assert_eq!(dirs, listed, "a crate under crates/ is missing from CORE or CLIENT_SIDE");
}

/// The root package's modules by layer: a module may import only modules of a lower layer, so
/// the modules form no cycle (and the workspace crates none either: cargo refuses cycles). `auth` and `export` are split into their pure parts (policy,
/// secrets, rate buckets; the format writers) and their adapters (`auth`: token lookup in the
/// store; `export::service`: the store scan), which sit above `store`.
#[rustfmt::skip]
const LAYERS: &[&[&str]] = &[
    // Workspace crates re-exported under their old paths: the core, the pipelines, the client.
    &[
        "features", "geometry", "rng", "estimation", "matching", "orb", "retrieval", "vocab",
        "graph", "loop_detection", "lifelong", "reloc", "merge", "fixtures", "client",
    ],
    // `model` adds the job rows to the pipeline's model; `sim` the simulator's upload files;
    // `generic_vocabulary` the vocabulary lifemap ships.
    &["model", "sim", "generic_vocabulary"],
    &["codec", "auth::policy", "auth::secret", "auth::rate", "export", "background", "shutdown"],
    &["store"],
    &["indexes", "auth"],
    &["tasks"],
    &["service", "export::service"],
    &["dashboard"],
    &["api"],
    &["server"],
    &["cli", "transfer", "demo"],
    &["bench"],
];

/// Modules split into nodes by submodule (see [`LAYERS`]).
const SPLIT: &[(&str, &[&str])] =
    &[("auth", &["policy", "secret", "rate"]), ("export", &["service"])];

fn node(module: &str, sub: Option<&str>) -> String {
    match (SPLIT.iter().find(|(m, _)| *m == module), sub) {
        (Some((_, subs)), Some(s)) if subs.contains(&s) => format!("{module}::{s}"),
        _ => module.to_string(),
    }
}

/// The pipeline crate's modules by layer, as [`LAYERS`].
const PIPELINE_LAYERS: &[&[&str]] = &[
    &["features", "geometry", "estimation", "matching", "retrieval", "vocab", "graph", "sim"],
    &["model"],
    &["lifelong", "reloc"],
    &["merge"],
    &["fixtures"],
];

fn layer(node: &str) -> Option<usize> {
    layer_in(LAYERS, node)
}

fn layer_in(layers: &[&[&str]], node: &str) -> Option<usize> {
    layers.iter().position(|l| l.contains(&node))
}

/// `(file, importing node, imported node)` for every `crate::…` path outside comments and
/// test code (a `#[cfg(test)]` item runs to the end of its file by this code's convention;
/// `tests.rs` files are test code).
fn crate_imports(src: &Path) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("src dir").filter_map(|e| e.ok()) {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let rel = path.strip_prefix(src).expect("under src").to_string_lossy().into_owned();
            if !rel.ends_with(".rs") || rel.ends_with("tests.rs") || rel == "main.rs" {
                continue;
            }
            let parts: Vec<&str> = rel.trim_end_matches(".rs").split('/').collect();
            if parts[0] == "lib" {
                continue;
            }
            let from = node(parts[0], parts.get(1).copied().filter(|s| *s != "mod"));
            let text = std::fs::read_to_string(&path).expect("source file");
            let code = text.split("#[cfg(test)]").next().unwrap_or("");
            for line in code.lines().filter(|l| !l.trim_start().starts_with("//")) {
                for path in crate_paths(line) {
                    let mut segs = path.split("::");
                    let module = segs.next().unwrap_or("");
                    let to = node(module, segs.next());
                    if module != parts[0] {
                        out.push((rel.clone(), from.clone(), to));
                    }
                }
            }
        }
    }
    out
}

/// The paths after each `crate::` in `line` (`crate::{a::b, c}` gives `a::b` and `c`).
fn crate_paths(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, _) in line.match_indices("crate::") {
        let rest = &line[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let inner = group.split('}').next().unwrap_or("");
            out.extend(inner.split(',').map(|p| p.trim().to_string()).filter(|p| !p.is_empty()));
        } else {
            let end = rest.find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'));
            out.push(rest[..end.unwrap_or(rest.len())].trim_end_matches(':').to_string());
        }
    }
    out
}

#[test]
fn the_crate_path_scanner_sees_grouped_and_nested_paths() {
    assert_eq!(crate_paths("use crate::store::{MapStore, StoreError};"), ["store"]);
    assert_eq!(crate_paths("use crate::{model::SessionId, reloc};"), ["model::SessionId", "reloc"]);
    assert_eq!(crate_paths("let x = crate::auth::policy::decide(a);"), ["auth::policy::decide"]);
    assert_eq!(node("auth", Some("policy")), "auth::policy");
    assert_eq!(node("auth", Some("Caller")), "auth");
    assert_eq!(node("store", Some("sqlite")), "store");
    assert!(layer("api") > layer("service") && layer("service") > layer("store"));
    assert_eq!(layer("a_module_nobody_ranked"), None);
}

/// Every import of the sources under `src` that does not go to a lower layer.
fn imports_not_downwards(src: &Path, layers: &[&[&str]]) -> Vec<String> {
    let imports = crate_imports(src);
    assert!(imports.len() > 50, "the scanner found only {} imports", imports.len());
    let mut upward = Vec::new();
    for (file, from, to) in &imports {
        let (Some(a), Some(b)) = (layer_in(layers, from), layer_in(layers, to)) else {
            panic!("{}/{file}: `{from}` or `{to}` is in no layer", src.display());
        };
        if b >= a && from != to {
            upward.push(format!("{file}: {from} (layer {a}) imports {to} (layer {b})"));
        }
    }
    upward.sort();
    upward.dedup();
    upward
}

#[test]
fn root_modules_import_only_lower_layers() {
    let upward = imports_not_downwards(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"), LAYERS);
    assert!(upward.is_empty(), "imports that are not downwards:\n{}", upward.join("\n"));
}

#[test]
fn pipeline_modules_import_only_lower_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/pipeline/src");
    let upward = imports_not_downwards(&src, PIPELINE_LAYERS);
    assert!(upward.is_empty(), "imports that are not downwards:\n{}", upward.join("\n"));
}
