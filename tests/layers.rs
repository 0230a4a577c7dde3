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
