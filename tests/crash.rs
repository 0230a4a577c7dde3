//! The crash harness with few rounds (the same code as `lifemap bench crash --rounds N`): the
//! real binary is killed with SIGKILL at random moments while robots upload and vocabulary
//! jobs, merges and culls run; every promise is checked after each restart (see
//! `lifemap::bench::crash`). Seeded: `LIFEMAP_CRASH_SEED` replays a run.

use std::path::PathBuf;

use lifemap::bench::crash::{CrashConfig, run};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_kill_9_during_uploads_jobs_merges_and_culls_breaks_no_promise() {
    let mut config = CrashConfig::new(PathBuf::from(env!("CARGO_BIN_EXE_lifemap")));
    config.rounds = 4;
    config.seed =
        std::env::var("LIFEMAP_CRASH_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(13);
    println!("crash harness seed {}", config.seed);
    let report = run(&config).await.expect("the harness runs");
    println!("{}", serde_json::to_string_pretty(&report).expect("json"));
    assert!(report.failures.is_empty(), "seed {}: {:#?}", config.seed, report.failures);
    assert_eq!((report.rounds, report.kills), (4, 4));
    assert!(report.batches_acknowledged > 0 && report.keyframes_stored > 0);
    assert!(report.retrievals_checked >= report.keyframes_stored, "every keyframe was queried");
}
