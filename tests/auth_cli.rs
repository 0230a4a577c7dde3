//! The real binary: `lifemap token create|list|revoke` on a server's database, `lifemap serve`
//! honouring them (and never logging a secret), `lifemap upload --token`, and `serve` refusing
//! `--insecure-no-auth` off loopback and a weak `LIFEMAP_ADMIN_TOKEN`.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_lifemap");

fn lifemap(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .env_remove("LIFEMAP_TOKEN")
        .env_remove("LIFEMAP_ADMIN_TOKEN")
        .output()
        .expect("run lifemap")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

struct Served {
    child: std::process::Child,
    url: String,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn serve(db: &Path, log: &Path) -> Served {
    let port =
        std::net::TcpListener::bind("127.0.0.1:0").expect("port").local_addr().expect("a").port();
    let log = std::fs::File::create(log).expect("log");
    let child = Command::new(BIN)
        .args(["serve", "--db"])
        .arg(db)
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .env("LIFEMAP_LOG", "debug")
        .env_remove("LIFEMAP_ADMIN_TOKEN")
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .spawn()
        .expect("serve");
    let served = Served { child, url: format!("http://127.0.0.1:{port}") };
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(60) {
        if let Ok(r) = reqwest::get(format!("{}/readyz", served.url)).await
            && r.status().is_success()
        {
            return served;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("the server did not become ready");
}

async fn status(url: &str, token: Option<&str>) -> u16 {
    let http = lifemap::client::http_with_token(token, reqwest::Client::builder()).expect("http");
    http.get(format!("{url}/v1/maps")).send().await.expect("request").status().as_u16()
}

#[tokio::test]
async fn tokens_made_on_the_database_are_honoured_revoked_and_never_logged() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("lifemap.db");
    let db_arg = db.to_str().expect("path");
    let made = lifemap(&["token", "create", "--db", db_arg, "--role", "admin", "--name", "boot"]);
    assert!(made.status.success(), "{}", text(&made.stderr));
    let secret = text(&made.stdout).trim().to_owned();
    assert!(secret.starts_with("lm_") && secret.len() >= 46, "{secret:?}");
    let listed = lifemap(&["token", "list", "--db", db_arg]);
    assert!(listed.status.success(), "{}", text(&listed.stderr));
    let listing = text(&listed.stdout);
    assert!(listing.contains("boot") && listing.contains("admin") && !listing.contains(&secret));

    let log = dir.path().join("server.log");
    let server = serve(&db, &log).await;
    assert_eq!(status(&server.url, None).await, 401);
    assert_eq!(status(&server.url, Some(&secret)).await, 200);

    // `lifemap upload` sends --token (or LIFEMAP_TOKEN).
    let batch = common::batch(1, 3, 40);
    let file =
        serde_json::json!({"robot": "amr-1", "keyframes": batch.keyframes, "points": batch.points});
    let session_file = dir.path().join("session.json");
    std::fs::write(&session_file, file.to_string()).expect("write session");
    let upload = |token: Option<&str>| {
        let mut c = Command::new(BIN);
        c.args(["upload", "--server", &server.url, "--map", "m"]).arg(&session_file);
        c.env_remove("LIFEMAP_TOKEN");
        if let Some(t) = token {
            c.env("LIFEMAP_TOKEN", t);
        }
        c.stdin(Stdio::null()).output().expect("upload")
    };
    let refused = upload(None);
    assert!(!refused.status.success());
    assert!(text(&refused.stderr).contains("401"), "{}", text(&refused.stderr));
    let uploaded = upload(Some(&secret));
    assert!(uploaded.status.success(), "{}", text(&uploaded.stderr));
    assert!(text(&uploaded.stdout).contains("3 keyframes accepted"), "{}", text(&uploaded.stdout));

    let revoked = lifemap(&["token", "revoke", "--db", db_arg, "1"]);
    assert!(revoked.status.success(), "{}", text(&revoked.stderr));
    assert_eq!(status(&server.url, Some(&secret)).await, 401, "revoked on the database");
    drop(server);
    let logged = std::fs::read_to_string(&log).expect("log");
    assert!(logged.contains("served"), "the request log is on: {logged}");
    assert!(!logged.contains(&secret), "the server logged a secret");
    assert!(!logged.to_ascii_lowercase().contains("bearer lm_"), "the server logged a header");
}

#[test]
fn serve_refuses_no_auth_off_loopback_and_a_weak_admin_token() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("x.db");
    let db_arg = db.to_str().expect("path");
    let out = lifemap(&["serve", "--db", db_arg, "--listen", "0.0.0.0:0", "--insecure-no-auth"]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("loopback"), "{}", text(&out.stderr));
    let out = Command::new(BIN)
        .args(["serve", "--db", db_arg, "--listen", "127.0.0.1:0"])
        .env("LIFEMAP_ADMIN_TOKEN", "short")
        .output()
        .expect("serve");
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("LIFEMAP_ADMIN_TOKEN"), "{}", text(&out.stderr));
    let bad = lifemap(&[
        "token", "create", "--db", db_arg, "--role", "admin", "--name", "x", "--maps", "1",
    ]);
    assert!(!bad.status.success());
    assert!(text(&bad.stderr).contains("invalid_scope"), "{}", text(&bad.stderr));
}
