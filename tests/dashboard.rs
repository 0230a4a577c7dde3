//! The dashboard in a real browser: a server with two simulated sessions (one merged into the map
//! frame), relocalization attempts and a merge job; headless Chromium opens every page with a
//! viewer token, the test reads the rendered DOM and checks the numbers shown against the API,
//! and saves a screenshot of each page under `$CARGO_TARGET_TMPDIR/dashboard/`.
//!
//! Needs Chromium: `LIFEMAP_CHROMIUM`, else `/usr/bin/chromium` (`.ci/run` installs Debian's).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use base64::Engine;
use common::TestServer;
use lifemap::client::WireFormat;
use lifemap::sim::{self, Appearance, SimConfig};
use serde_json::{Value, json};

fn chromium() -> PathBuf {
    let candidates = std::env::var_os("LIFEMAP_CHROMIUM")
        .map(PathBuf::from)
        .into_iter()
        .chain(["/usr/bin/chromium", "/usr/bin/chromium-browser"].map(PathBuf::from));
    for c in candidates {
        if c.exists() {
            return c;
        }
    }
    panic!("Chromium is needed: apt-get install chromium, or set LIFEMAP_CHROMIUM");
}

/// Headless Chromium with a fresh profile, run once per page.
struct Browser {
    bin: PathBuf,
    profile: tempfile::TempDir,
    shots: PathBuf,
}

impl Browser {
    fn new() -> Browser {
        let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard");
        std::fs::create_dir_all(&shots).expect("screenshot dir");
        Browser { bin: chromium(), profile: tempfile::tempdir().expect("profile"), shots }
    }

    fn command(&self) -> Command {
        let mut c = Command::new(&self.bin);
        c.args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--virtual-time-budget=20000",
        ])
        .arg(format!("--user-data-dir={}", self.profile.path().display()));
        c
    }

    /// The DOM after the page's scripts ran.
    async fn dom(&self, url: &str) -> String {
        let mut c = self.command();
        c.arg("--dump-dom").arg(url);
        let out = tokio::task::spawn_blocking(move || c.output()).await.expect("join");
        let out = out.expect("chromium runs");
        assert!(out.status.success(), "chromium: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).expect("utf-8 DOM")
    }

    /// Saves `name.png` (1400 px wide) and returns its path.
    async fn screenshot(&self, url: &str, name: &str, height: u32) -> PathBuf {
        let path = self.shots.join(format!("{name}.png"));
        let mut c = self.command();
        c.arg(format!("--window-size=1400,{height}"))
            .arg(format!("--screenshot={}", path.display()))
            .arg(url);
        let out = tokio::task::spawn_blocking(move || c.output()).await.expect("join");
        let out = out.expect("chromium runs");
        assert!(out.status.success(), "chromium: {}", String::from_utf8_lossy(&out.stderr));
        path
    }
}

/// The opening tag of the first element carrying `marker` (e.g. `data-testid="x"`).
fn tag_with<'a>(dom: &'a str, marker: &str) -> &'a str {
    let at = dom.find(marker).unwrap_or_else(|| panic!("{marker} not on the page"));
    let start = dom[..at].rfind('<').expect("tag start");
    let end = at + dom[at..].find('>').expect("tag end");
    &dom[start..=end]
}

fn attr(tag: &str, name: &str) -> String {
    let key = format!(" {name}=\"");
    let at = tag.find(&key).unwrap_or_else(|| panic!("{name} missing in {tag}")) + key.len();
    let len = tag[at..].find('"').expect("attribute end");
    tag[at..at + len].to_owned()
}

fn value_of(dom: &str, testid: &str) -> f64 {
    let tag = tag_with(dom, &format!("data-testid=\"{testid}\""));
    attr(tag, "data-value").parse().unwrap_or_else(|_| panic!("{testid}: {tag}"))
}

fn state(dom: &str) -> String {
    attr(tag_with(dom, "<body"), "data-state")
}

fn png_size(path: &Path) -> u64 {
    let bytes = std::fs::read(path).expect("screenshot written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is a PNG", path.display());
    bytes.len() as u64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_dashboard_page_shows_what_the_api_says() {
    let browser = Browser::new();
    let t = TestServer::start().await;
    let client = t.client();
    let mut config = SimConfig::small();
    config.route.laps = 2;
    config.sessions = vec![Appearance::Day, Appearance::Day];
    let world = sim::simulate(&config).unwrap();
    let map = client.create_map("warehouse").await.unwrap().id;
    let empty_map = client.create_map("empty").await.unwrap().id;
    let mut sessions = Vec::new();
    for (i, s) in world.sessions.iter().enumerate() {
        let file = lifemap::demo::upload_file(s, config.seed).unwrap();
        let (sid, _) = client.upload_session(&map, &file, 40, WireFormat::Bincode).await.unwrap();
        sessions.push(sid);
        if i == 0 {
            client.train_vocabulary(&map, 10, 4).await.unwrap();
        }
    }
    for q in &world.queries {
        let body = json!({
            "camera": q.camera,
            "keypoints": q.keypoints.iter().map(|k| [k.x as f64, k.y as f64, k.octave as f64, k.angle as f64]).collect::<Vec<_>>(),
            "descriptors": base64::engine::general_purpose::STANDARD.encode(lifemap::features::Descriptor::slice_to_bytes(&q.descriptors)),
        });
        let res = client
            .http()
            .post(client.url(&format!("/v1/maps/{map}/relocalize")))
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 200);
    }
    let ground_truth = common::merge_ground_truth(&world, &sessions);
    let res = client
        .http()
        .post(client.url(&format!("/v1/maps/{map}/merge")))
        .json(&json!({"sessions": [sessions[1]], "ground_truth": ground_truth}))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 202);
    let job = res.json::<Value>().await.unwrap()["job"].as_str().unwrap().to_owned();
    let report = client.wait_for_job(&job).await.unwrap();

    let stats = client.get_json(&format!("/v1/maps/{map}/stats")).await.unwrap();
    let page = client.get_json(&format!("/v1/maps/{map}/dashboard")).await.unwrap();
    let viewer = client.create_token("viewer", json!("*"), "dashboard", None).await.unwrap().token;
    let base = t.url();
    let open = |path: &str| format!("{base}{path}#token={viewer}");

    // The fleet: one row per map, its numbers those of /stats.
    let dom = browser.dom(&open("/dashboard")).await;
    assert_eq!(state(&dom), "ready", "{dom}");
    let row = |m: &str, field: &str| -> f64 {
        let start = dom.find(&format!("data-map=\"{m}\"")).expect("map row");
        let rest = &dom[start..];
        attr(tag_with(rest, &format!("data-field=\"{field}\"")), "data-value").parse().unwrap()
    };
    assert_eq!(row(&map, "keyframes"), stats["keyframes"].as_f64().unwrap());
    assert_eq!(row(&map, "places"), stats["places"].as_f64().unwrap());
    assert_eq!(row(&map, "experiences"), stats["experiences"].as_f64().unwrap());
    assert_eq!(row(&empty_map, "keyframes"), 0.0);
    assert_eq!(value_of(&dom, "fleet-maps"), 2.0);
    png_size(&browser.screenshot(&open("/dashboard"), "fleet", 700).await);

    // One map: the cards equal /stats, the floor plan draws every keyframe (well under the cap,
    // and after the merge every session is in the map frame), regions carry their rates.
    let url = open(&format!("/dashboard/maps/{map}"));
    let dom = browser.dom(&url).await;
    assert_eq!(state(&dom), "ready", "{dom}");
    for (card, key) in [
        ("stat-keyframes", "keyframes"),
        ("stat-places", "places"),
        ("stat-experiences", "experiences"),
        ("stat-sessions", "sessions"),
        ("stat-map-points", "map_points"),
    ] {
        assert_eq!(value_of(&dom, card), stats[key].as_f64().unwrap(), "{card}");
    }
    let success = stats["relocalization"]["success_rate"].as_f64().unwrap();
    assert!((value_of(&dom, "stat-success") - success).abs() < 1e-12);
    let plan = tag_with(&dom, "data-testid=\"floor-plan\"");
    let keyframes = stats["keyframes"].as_u64().unwrap();
    assert_eq!(page["floor_plan"]["stride"], 1);
    assert_eq!(attr(plan, "data-points"), keyframes.to_string());
    assert_eq!(dom.matches("class=\"kf\"").count() as u64, keyframes);
    let regions = stats["relocalization"]["regions"].as_array().unwrap();
    assert!(!regions.is_empty(), "the queries were logged by region");
    assert_eq!(dom.matches("data-testid=\"region\"").count(), regions.len());
    let first = &regions[0];
    let cell = format!("data-cell=\"{},{}\"", first["cell"][0], first["cell"][1]);
    let shown: f64 = attr(tag_with(&dom, &cell), "data-success").parse().unwrap();
    assert!((shown - first["success_rate"].as_f64().unwrap()).abs() < 1e-12);
    let few = first["attempts"].as_u64().unwrap() < 10;
    assert_eq!(attr(tag_with(&dom, &cell), "data-few"), if few { "1" } else { "0" });
    let growth = tag_with(&dom, "data-testid=\"growth\"");
    assert_eq!(attr(growth, "data-series"), "2", "one growth curve per session");
    assert_eq!(attr(tag_with(&dom, "data-testid=\"latency\""), "data-series"), "3");
    assert!(dom.contains("data-testid=\"experiences-histogram\""));
    assert!(dom.contains(&format!("data-job=\"{job}\"")), "the merge job is listed");
    png_size(&browser.screenshot(&url, "map", 2000).await);

    // The merge report: the cards equal the job's report, both trajectory plots are drawn.
    let url = open(&format!("/dashboard/maps/{map}/jobs/{job}"));
    let dom = browser.dom(&url).await;
    assert_eq!(state(&dom), "ready", "{dom}");
    let merge = &report["merge"];
    assert_eq!(value_of(&dom, "closures-used"), merge["closures"]["used"].as_f64().unwrap());
    assert_eq!(value_of(&dom, "keyframes-moved"), report["keyframes_moved"].as_f64().unwrap());
    let ate = merge["ate"]["merged_m"].as_f64().expect("truth was given");
    assert!((value_of(&dom, "ate-after") - ate).abs() < 1e-12);
    for plot in ["trajectories-before", "trajectories-after"] {
        let points: usize = attr(tag_with(&dom, &format!("data-testid=\"{plot}\"")), "data-points")
            .parse()
            .unwrap();
        assert!(points > 0, "{plot}");
    }
    assert_eq!(
        dom.matches("data-field=\"status\"").count(),
        merge["sessions"].as_array().unwrap().len()
    );
    png_size(&browser.screenshot(&url, "merge", 1500).await);

    // An empty map says so instead of drawing empty axes; an unknown map is "not found".
    let url = open(&format!("/dashboard/maps/{empty_map}"));
    let dom = browser.dom(&url).await;
    assert_eq!(state(&dom), "ready", "{dom}");
    assert_eq!(value_of(&dom, "stat-keyframes"), 0.0);
    assert!(dom.contains("No keyframe of this map is in the map frame yet."));
    assert!(dom.contains("No relocalization attempts in the last 24 h."));
    png_size(&browser.screenshot(&url, "empty-map", 900).await);
    let url = open("/dashboard/maps/987654");
    let dom = browser.dom(&url).await;
    assert_eq!(state(&dom), "not-found", "{dom}");
    png_size(&browser.screenshot(&url, "unknown-map", 500).await);

    // Without a token the page asks for one and shows no data.
    let dom = browser.dom(&format!("{base}/dashboard/maps/{map}")).await;
    assert_eq!(state(&dom), "unauthorized", "{dom}");
    assert!(!dom.contains("data-testid=\"stat-keyframes\""));
}

#[tokio::test]
async fn the_page_shell_is_public_but_its_data_needs_a_viewer_token() {
    let t = TestServer::start().await;
    let anonymous = reqwest::Client::new();
    for path in ["/dashboard", "/dashboard/maps/1", "/dashboard/app.js", "/dashboard/app.css"] {
        let res = anonymous.get(format!("{}{path}", t.url())).send().await.unwrap();
        assert_eq!(res.status(), 200, "{path}");
        let csp = res.headers()["content-security-policy"].to_str().unwrap().to_owned();
        assert!(csp.contains("script-src 'self'"), "{path}: {csp}");
    }
    for path in ["/v1/dashboard", "/v1/maps/1/dashboard"] {
        let res = anonymous.get(format!("{}{path}", t.url())).send().await.unwrap();
        assert_eq!(res.status(), 401, "{path}");
    }
    // A viewer scoped to one map sees only that map in the fleet and is refused the other.
    let client = t.client();
    let a = client.create_map("a").await.unwrap().id;
    let b = client.create_map("b").await.unwrap().id;
    let viewer = client.create_token("viewer", json!([a]), "a-only", None).await.unwrap().token;
    let v = t.client_with(&viewer);
    let fleet = v.get_json("/v1/dashboard").await.unwrap();
    let maps: Vec<&str> =
        fleet["maps"].as_array().unwrap().iter().map(|m| m["map"].as_str().unwrap()).collect();
    assert_eq!(maps, vec![a.as_str()]);
    let res = v.http().get(v.url(&format!("/v1/maps/{b}/dashboard"))).send().await.unwrap();
    assert_eq!(res.status(), 403);
    let page = v.get_json(&format!("/v1/maps/{a}/dashboard")).await.unwrap();
    assert_eq!(page["floor_plan"]["shown"], 0);
    assert_eq!(page["relocalization"].as_array().unwrap().len(), 48);
}

/// `/docs/` is Swagger UI over the served spec, drawn offline from assets in the binary: every
/// operation of the router is on the page.
#[tokio::test]
async fn the_api_page_lists_every_operation() {
    let t = TestServer::start().await;
    let anonymous = reqwest::Client::new();
    let res = anonymous.get(format!("{}/docs", t.url())).send().await.unwrap();
    assert_eq!(res.status(), 200, "/docs redirects to /docs/");
    assert_eq!(res.url().path(), "/docs/");
    let res = anonymous.get(format!("{}/docs/no-such-file.js", t.url())).send().await.unwrap();
    assert_eq!(res.status(), 404);

    let browser = Browser::new();
    let dom = browser.dom(&format!("{}/docs/", t.url())).await;
    let shown = dom.matches("class=\"opblock-summary-method\"").count();
    assert_eq!(
        shown,
        lifemap::api::ROUTES.len(),
        "operations on the page: {}",
        dom.get(dom.len().saturating_sub(4000)..).unwrap_or(&dom)
    );
    for (method, path) in [("POST", "/v1/maps/{map}/relocalize"), ("GET", "/v1/maps/{map}/stats")] {
        assert!(dom.contains(&format!("data-path=\"{path}\"")), "{method} {path} on the page");
    }
    png_size(&browser.screenshot(&format!("{}/docs/", t.url()), "api-docs", 2400).await);
}
