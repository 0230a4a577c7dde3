//! The `lifemap` command line: the server, the simulator, the uploader, the demo and the benches.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use lifemap::api::{ApiConfig, Limits};
use lifemap::auth::AuthConfig;
use lifemap::auth::rate::RateLimit;
use lifemap::cli;
use lifemap::client::WireFormat;
use lifemap::server::{Server, ServerConfig, shutdown_signal};

#[derive(Parser)]
#[command(
    name = "lifemap",
    version,
    about = "A shared, persistent visual map service for robot fleets"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP server on an embedded SQLite database or a shared PostgreSQL database
    /// (created or migrated on start).
    Serve {
        /// SQLite database file, or a PostgreSQL URL (`postgres://user@host:port/db`; a
        /// password is better given as PGPASSWORD or in ~/.pgpass than in the URL).
        #[arg(long, env = "LIFEMAP_DB", default_value = "./lifemap.db")]
        db: lifemap::store::Database,
        /// Address to listen on.
        #[arg(long, env = "LIFEMAP_LISTEN", default_value = "127.0.0.1:7878")]
        listen: SocketAddr,
        /// Largest accepted request body in bytes (larger bodies get 413).
        #[arg(long, env = "LIFEMAP_BODY_LIMIT", default_value_t = 16 * 1024 * 1024)]
        body_limit: usize,
        /// Most keyframes per upload batch.
        #[arg(long, env = "LIFEMAP_MAX_BATCH", default_value_t = 1000)]
        max_batch: usize,
        #[command(flatten)]
        limits: LimitArgs,
        /// Cap on the database file's size in bytes (writes beyond answer 507 storage_full).
        #[arg(long, env = "LIFEMAP_DB_MAX_BYTES")]
        db_max_bytes: Option<u64>,
        #[command(flatten)]
        access: AccessArgs,
        /// Maps without a vocabulary and with at most this many keyframes are relocalized by
        /// verifying every keyframe (no retrieval).
        #[arg(long, env = "LIFEMAP_VERIFY_ALL_MAX_KEYFRAMES", default_value_t = lifemap::api::DEFAULT_VERIFY_ALL_MAX_KEYFRAMES)]
        verify_all_max_keyframes: usize,
        /// New maps start on the generic vocabulary lifemap ships, until automatic training or
        /// an import gives them their own (`false`: they answer 409 until then).
        #[arg(long, env = "LIFEMAP_GENERIC_VOCABULARY", default_value_t = true, action = clap::ArgAction::Set)]
        generic_vocabulary: bool,
    },
    /// Upload session files (as `lifemap sim` writes them) to a server, one session per file.
    Upload(cli::upload::UploadArgs),
    /// Maps on a server: list, create, delete.
    Maps(cli::maps::MapsArgs),
    /// A map's sessions: list, close.
    Sessions(cli::maps::SessionsArgs),
    /// Merge sessions into the map frame (a job; --wait prints its report).
    Merge(cli::jobs::MergeArgs),
    /// Cull redundant keyframes (--dry-run: report only).
    Cull(cli::jobs::CullArgs),
    /// A map's sizes and relocalization health.
    Stats(cli::stats::StatsArgs),
    /// Relocalize one image against a map (ORB extracted here, or --server-side).
    Relocalize(cli::relocalize::RelocalizeArgs),
    /// Access tokens: on the server's database (--db, the bootstrap), or over the API with
    /// --server (an admin token).
    Token(cli::tokens::TokenArgs),
    /// Copy a whole map store between a SQLite file and a PostgreSQL database (either way)
    /// into an empty destination, then verify every table's rows and checksum.
    Migrate(cli::migrate::MigrateArgs),
    /// Simulate an aliased warehouse: session files (upload schema + ground truth) and queries.
    Sim {
        /// Seed: the same seed gives byte-identical output.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory for `session-<i>.json` and `queries.json`.
        #[arg(long, default_value = "./sim")]
        out: PathBuf,
        /// `full` (4 aisles × 20 bays, 1000 features) or `small` (for tests and demos).
        #[arg(long, value_enum, default_value_t = lifemap::sim::Preset::Full)]
        preset: lifemap::sim::Preset,
        #[arg(long)]
        aisles: Option<usize>,
        #[arg(long)]
        bays: Option<usize>,
        /// Fraction of each rack's landmarks unique to it; the rest repeat the rack template.
        #[arg(long)]
        unique_fraction: Option<f64>,
        /// Appearances of the sessions, e.g. `day,night,pallets_moved`.
        #[arg(long, value_delimiter = ',')]
        sessions: Vec<lifemap::sim::Appearance>,
        #[arg(long)]
        laps: Option<usize>,
        /// Kidnapped query frames to write.
        #[arg(long)]
        queries: Option<usize>,
        #[arg(long)]
        features: Option<usize>,
        /// Metres between keyframes.
        #[arg(long)]
        keyframe_spacing: Option<f64>,
        /// Leave per-keypoint depth out (visual-SLAM robots).
        #[arg(long)]
        no_depth: bool,
        /// Leave landmarks and points out (RGB-D robots).
        #[arg(long)]
        no_landmarks: bool,
    },
    /// The end-to-end demo: in-process server, simulated warehouse; map, a second lap through
    /// the novelty gate, a night session merged, relocalization before and after, the stats.
    Demo {
        #[arg(long, default_value_t = 7)]
        seed: u64,
    },
    /// Pose-graph tools.
    Graph {
        #[command(subcommand)]
        command: GraphCommand,
    },
    /// Benchmarks (they print what they measured).
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Download a map export: points (ply), trajectories (tum), floor plan (geojson), pose graph
    /// (g2o) or keyframes (kapture tar).
    Export {
        #[command(flatten)]
        remote: lifemap::cli::Remote,
        /// Map id or name.
        #[arg(long)]
        map: String,
        /// ply, tum, geojson, g2o or kapture.
        #[arg(long)]
        format: String,
        /// Only this session (tum).
        #[arg(long)]
        session: Option<String>,
        /// session or experience (ply).
        #[arg(long)]
        color: Option<String>,
        /// Output file (written as FILE.partial until complete).
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
    },
    /// Save a consistent copy of the server's whole database while it runs (admin token).
    Backup {
        #[command(flatten)]
        remote: lifemap::cli::Remote,
        /// Output file (checked with PRAGMA integrity_check before it takes this name).
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
    },
    /// Put a backup into place as the database of a stopped server (refused while the
    /// database is open elsewhere).
    Restore {
        /// The database file to replace (or create).
        #[arg(long, env = "LIFEMAP_DB", default_value = "./lifemap.db")]
        db: PathBuf,
        /// The backup file (from `lifemap backup`).
        backup: PathBuf,
    },
    /// Train the generic vocabulary every new map starts with (the file lifemap ships) from
    /// public images, deterministically; `--check` compares it with the shipped one instead.
    GenericVocabulary {
        /// The data directory holding the training image folders.
        #[arg(long, default_value = "../shared/data")]
        data: PathBuf,
        /// Where to write the DBoW2 text.
        #[arg(long, default_value = "src/generic_vocabulary/k10-l4.dbow2")]
        out: PathBuf,
        /// Do not write: exit 1 unless the trained vocabulary equals the shipped one.
        #[arg(long)]
        check: bool,
    },
}

/// Access control of `serve`. `LIFEMAP_ADMIN_TOKEN` (environment only, so it is not in the
/// process list) is accepted as an admin token.
#[derive(Args)]
struct AccessArgs {
    /// Serve without access control (every request is an admin); refused unless --listen is a
    /// loopback address.
    #[arg(long)]
    insecure_no_auth: bool,
    /// Serve GET /metrics without a token.
    #[arg(long, env = "LIFEMAP_METRICS_PUBLIC")]
    metrics_public: bool,
    /// Requests per second per token (token bucket; 429 rate_limited beyond; 0: no limit).
    #[arg(long, env = "LIFEMAP_RATE_LIMIT", default_value_t = RateLimit::default().per_second)]
    rate_limit: u32,
    /// Requests a token may send at once above its rate (the bucket's size).
    #[arg(long, env = "LIFEMAP_RATE_BURST", default_value_t = RateLimit::default().burst)]
    rate_burst: u32,
}

impl AccessArgs {
    fn config(&self) -> anyhow::Result<AuthConfig> {
        let config = AuthConfig {
            enabled: !self.insecure_no_auth,
            metrics_public: self.metrics_public,
            rate: RateLimit { per_second: self.rate_limit, burst: self.rate_burst },
            ..AuthConfig::default()
        };
        match std::env::var("LIFEMAP_ADMIN_TOKEN") {
            Ok(secret) if !secret.is_empty() => {
                config.with_admin_token(&secret).map_err(anyhow::Error::msg)
            }
            _ => Ok(config),
        }
    }
}

/// Time limits and caps of `serve` (`lifemap::api::Limits`; times in seconds).
#[derive(Args)]
struct LimitArgs {
    /// Seconds a request's headers may take to arrive; also closes idle keep-alive connections.
    #[arg(long, env = "LIFEMAP_HEADER_TIMEOUT", default_value_t = Limits::default().header_timeout.as_secs_f64())]
    header_timeout: f64,
    /// Seconds a request body may stall before 408 body_timeout.
    #[arg(long, env = "LIFEMAP_BODY_TIMEOUT", default_value_t = Limits::default().body_timeout.as_secs_f64())]
    body_timeout: f64,
    /// Handler time limit of relocalize and retrieve (503 timeout beyond).
    #[arg(long, env = "LIFEMAP_RELOC_TIMEOUT", default_value_t = Limits::default().reloc_timeout.as_secs_f64())]
    reloc_timeout: f64,
    /// Handler time limit of keyframe uploads and vocabulary imports.
    #[arg(long, env = "LIFEMAP_UPLOAD_TIMEOUT", default_value_t = Limits::default().upload_timeout.as_secs_f64())]
    upload_timeout: f64,
    /// Handler time limit of every other route.
    #[arg(long, env = "LIFEMAP_REQUEST_TIMEOUT", default_value_t = Limits::default().request_timeout.as_secs_f64())]
    request_timeout: f64,
    /// Open connections at most (kept below the open-file limit).
    #[arg(long, env = "LIFEMAP_MAX_CONNECTIONS", default_value_t = Limits::default().max_connections)]
    max_connections: usize,
    /// Relocalizations computing at once (0: one per core).
    #[arg(long, env = "LIFEMAP_RELOC_SLOTS", default_value_t = Limits::default().reloc_slots)]
    reloc_slots: usize,
    /// Relocalizations waiting for a slot at most (503 overloaded beyond).
    #[arg(long, env = "LIFEMAP_RELOC_QUEUE", default_value_t = Limits::default().reloc_queue)]
    reloc_queue: usize,
    /// Seconds a relocalization may wait for a slot (503 overloaded beyond).
    #[arg(long, env = "LIFEMAP_RELOC_QUEUE_WAIT", default_value_t = Limits::default().reloc_queue_wait.as_secs_f64())]
    reloc_queue_wait: f64,
    /// Keypoints per query or keyframe at most (422 too_many_keypoints beyond).
    #[arg(long, env = "LIFEMAP_MAX_KEYPOINTS", default_value_t = Limits::default().max_keypoints)]
    max_keypoints: usize,
    /// Seconds SIGTERM gives in-flight requests and a running job before closing.
    #[arg(long, env = "LIFEMAP_SHUTDOWN_GRACE", default_value_t = Limits::default().shutdown_grace.as_secs_f64())]
    shutdown_grace: f64,
}

impl LimitArgs {
    fn limits(&self) -> anyhow::Result<Limits> {
        let seconds = |name: &str, s: f64| {
            std::time::Duration::try_from_secs_f64(s)
                .ok()
                .filter(|d| !d.is_zero())
                .ok_or_else(|| anyhow::anyhow!("--{name} must be a positive number of seconds"))
        };
        Ok(Limits {
            header_timeout: seconds("header-timeout", self.header_timeout)?,
            body_timeout: seconds("body-timeout", self.body_timeout)?,
            reloc_timeout: seconds("reloc-timeout", self.reloc_timeout)?,
            upload_timeout: seconds("upload-timeout", self.upload_timeout)?,
            request_timeout: seconds("request-timeout", self.request_timeout)?,
            max_connections: self.max_connections.max(1),
            reloc_slots: self.reloc_slots,
            reloc_queue: self.reloc_queue,
            reloc_queue_wait: seconds("reloc-queue-wait", self.reloc_queue_wait)?,
            max_keypoints: self.max_keypoints,
            shutdown_grace: seconds("shutdown-grace", self.shutdown_grace)?,
        })
    }
}

#[derive(Subcommand)]
enum GraphCommand {
    /// Optimise a g2o pose graph; prints the cost per iteration and a JSON summary last.
    Optimize {
        input: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = GraphInit::Chordal)]
        init: GraphInit,
        #[arg(long, value_enum, default_value_t = GraphWeights::File)]
        weights: GraphWeights,
    },
}

/// `graph optimize --init` (the pose-graph crate knows nothing of the CLI).
#[derive(Clone, Copy, clap::ValueEnum)]
enum GraphInit {
    /// Chordal relaxation (Carlone et al. 2015).
    Chordal,
    /// The file's vertices.
    Odometry,
}

/// `graph optimize --weights`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum GraphWeights {
    /// GTSAM's cost with the file's information matrices.
    File,
    /// SE-Sync's objective.
    Isotropic,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// What a map's dashboard page costs at a size: its API calls and a headless page load.
    Dashboard {
        #[arg(long, default_value_t = 100_000)]
        keyframes: usize,
        /// Relocalization attempts in the log (spread over the last day).
        #[arg(long, default_value_t = 100_000)]
        attempts: usize,
        /// Chromium for the page load (skipped when not found).
        #[arg(long, env = "LIFEMAP_CHROMIUM", default_value = "/usr/bin/chromium")]
        chromium: PathBuf,
    },
    /// Keyframe upload throughput over HTTP and on-disk bytes per keyframe.
    Upload {
        #[arg(long, default_value_t = 1000)]
        keyframes: usize,
        #[arg(long, default_value_t = 50)]
        batch: usize,
        #[arg(long, default_value_t = 1000)]
        features: usize,
        #[arg(long, value_enum, default_value_t = WireFormat::Bincode)]
        format: WireFormat,
        #[arg(long, value_enum, default_value_t = lifemap::bench::upload::PointMode::Depth)]
        points: lifemap::bench::upload::PointMode,
        /// Upload without a vocabulary (no BoW vectors or postings written).
        #[arg(long)]
        no_vocabulary: bool,
        /// Run on a fresh database of this PostgreSQL server (`postgres://user@host:port`)
        /// instead of a SQLite file.
        #[arg(long)]
        postgres: Option<String>,
    },
    /// PnP + RANSAC on the ANCHORS.md problems, or on a problems file (one JSON line each).
    Pnp {
        /// `{"camera", "threshold_px", "problems": [{"points", "pixels"}]}`.
        #[arg(long)]
        problems: Option<PathBuf>,
        /// Problems per cell when generating.
        #[arg(long, default_value_t = 200)]
        per_cell: usize,
    },
    /// Bag of words: training (~130 k and ~1 M descriptors), transform, query at 1 k / 10 k / 100 k
    /// keyframes, memory per keyframe (real ORB features of ../shared/data), then simulator
    /// retrieval recall with and without covisibility grouping.
    Bow {
        /// The public datasets (their images are ORB-extracted first).
        #[arg(long, default_value = "../shared/data")]
        data: PathBuf,
        /// Skip the ~1 M-descriptor training run.
        #[arg(long)]
        no_large: bool,
        /// Largest database size to query (1 000, 10 000 and 100 000 by default).
        #[arg(long, default_value_t = 100_000)]
        max_keyframes: usize,
    },
    /// Relocalization on the simulator (≥ 2000 queries, aliased racks, appearance change,
    /// out-of-map): precision, recall, latency at 1 k / 10 k keyframes, per-stage times.
    Reloc {
        /// Map sizes in keyframes (replicas of the mapping session with descriptor bit flips).
        #[arg(long, value_delimiter = ',', default_value = "1000,10000")]
        sizes: Vec<usize>,
    },
    /// Relocalization throughput and latency over HTTP: in-process nodes on SQLite (one) or on
    /// one PostgreSQL database (one or two), closed-loop clients round-robin over the nodes.
    RelocHttp {
        /// 1, or 2 (on one database: needs --postgres).
        #[arg(long, default_value_t = 1)]
        nodes: usize,
        /// Run on a fresh database of this PostgreSQL server (`postgres://user@host:port`)
        /// instead of a SQLite file.
        #[arg(long)]
        postgres: Option<String>,
        /// Client tasks sending back to back; a comma list (`1,2,4,8`) runs each in turn.
        #[arg(long, value_delimiter = ',', default_value = "8")]
        concurrency: Vec<usize>,
        /// Seconds measured per concurrency (after a 2 s warm-up).
        #[arg(long, default_value_t = 20)]
        seconds: u64,
        /// Simulated sessions uploaded (full warehouse, day and night alternating; only the
        /// first is in the map frame, the others are not merged).
        #[arg(long, default_value_t = 2)]
        sessions: usize,
    },
    /// Relocalization time against map size, retrieval vs verifying every keyframe (the
    /// break-even behind `--verify-all-max-keyframes`), with both paths' precision.
    SmallMaps {
        #[arg(long, value_delimiter = ',', default_value = "1,10,25,50,75,100,150,200,300,400")]
        sizes: Vec<usize>,
        #[arg(long, default_value_t = 300)]
        queries: usize,
        /// Simulator preset: `full` (also `default`: 1000 features per keyframe) or `small` (300).
        #[arg(long, value_enum, default_value_t = lifemap::sim::Preset::Full)]
        preset: lifemap::sim::Preset,
    },
    /// Start-up rebuild of the in-memory index from SQLite (time per 100 k keyframes).
    Rebuild {
        #[arg(long, default_value_t = 10_000)]
        keyframes: usize,
        #[arg(long, default_value_t = 1000)]
        words: usize,
        /// Keyframes per fill transaction (the fill is not what is measured; larger
        /// transactions rewrite the postings B-tree fewer times).
        #[arg(long, default_value_t = 100)]
        per_transaction: usize,
        /// Run on a fresh database of this PostgreSQL server instead of a SQLite file.
        #[arg(long)]
        postgres: Option<String>,
    },
    /// kill -9 the server at random moments during uploads, jobs, merges and culls, and check
    /// what the store promises after every restart (seeded; prints the seed).
    Crash {
        #[arg(long, default_value_t = 20)]
        rounds: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Robots uploading concurrently.
        #[arg(long, default_value_t = 3)]
        robots: usize,
        /// Keep the database and the server log here.
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// Lifelong growth: a ~200 m patrol lap after lap, day/night alternating, uploaded over
    /// HTTP to an unbounded map and to one with the novelty gate and culling.
    Lifelong {
        #[arg(long, default_value_t = 50)]
        laps: usize,
        /// Fraction of landmarks that look different at night.
        #[arg(long, default_value_t = 0.9)]
        night_changed_fraction: f64,
        #[arg(long, default_value = "lifelong-growth.png")]
        plot: PathBuf,
        /// The patrol robot's runs, all bounded: a session per lap, one session for every lap,
        /// and a session closed and reopened every 10 laps.
        #[arg(long)]
        single_session: bool,
    },
    /// Merge time for two simulated ~2000-keyframe drifting sessions (closure search,
    /// consensus, graph solve) and the ATE before / after.
    Merge {
        /// The same sessions uploaded to a server, merged through `POST /merge` while another
        /// map takes uploads: merge wall time and those uploads' latency.
        #[arg(long)]
        http: bool,
    },
    /// The server under a fleet's load on loopback: robots relocalizing alone, then with
    /// uploaders, a training and a merge job; latency per route, status counts, RSS, shutdown.
    Soak {
        /// Seconds of the load phase.
        #[arg(long, default_value_t = 60)]
        seconds: u64,
        /// Seconds of the relocalization-only phase before it.
        #[arg(long, default_value_t = 20)]
        idle_seconds: u64,
        #[arg(long, default_value_t = 32)]
        robots: usize,
        #[arg(long, default_value_t = 4)]
        uploaders: usize,
        /// The lifemap binary to run as the server (default: this one), e.g. an older build.
        #[arg(long)]
        server_binary: Option<PathBuf>,
        /// Arguments passed on to `serve` (after `--`), e.g. `-- --reloc-queue 64`.
        #[arg(last = true)]
        server_args: Vec<String>,
    },
    /// Time to the optimum on the public pose-graph sets against GTSAM's anchors.
    Graph {
        /// The folder with the `.g2o` files.
        #[arg(long, default_value = "../shared/data/posegraph")]
        data: PathBuf,
    },
}

fn init_tracing() {
    init_tracing_at("info");
}

/// Logs to stderr at `LIFEMAP_LOG` (else `default`); one JSON object per line when
/// `LIFEMAP_LOG_FORMAT=json` (for log shippers), human-readable otherwise.
fn init_tracing_at(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("LIFEMAP_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let logs = tracing_subscriber::fmt().with_env_filter(filter).with_target(false);
    if std::env::var("LIFEMAP_LOG_FORMAT").is_ok_and(|f| f.eq_ignore_ascii_case("json")) {
        logs.json().init();
    } else {
        logs.init();
    }
}

#[tokio::main]
async fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli.command).await {
        eprintln!("{}", cli::error_line(&e));
        std::process::exit(1);
    }
}

async fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Serve {
            db,
            listen,
            body_limit,
            max_batch,
            limits,
            db_max_bytes,
            access,
            verify_all_max_keyframes,
            generic_vocabulary,
        } => {
            init_tracing();
            let limits = limits.limits()?;
            let auth = access.config()?;
            let config = ServerConfig {
                db,
                listen,
                api: ApiConfig {
                    body_limit,
                    max_batch,
                    limits,
                    auth,
                    verify_all_max_keyframes,
                    generic_vocabulary,
                    ..ApiConfig::default()
                },
                db_max_bytes,
            };
            let server = Server::bind(&config).await?;
            server.run(shutdown_signal()).await?;
            // Within the grace period or not, stop now: a job's thread still computing must
            // not hold the process (the runtime would wait for blocking tasks).
            std::process::exit(0);
        }
        Command::Upload(args) => cli::upload::run_upload(args).await?,
        Command::Maps(args) => cli::maps::run_maps(args).await?,
        Command::Sessions(args) => cli::maps::run_sessions(args).await?,
        Command::Merge(args) => cli::jobs::run_merge(args).await?,
        Command::Cull(args) => cli::jobs::run_cull(args).await?,
        Command::Stats(args) => cli::stats::run_stats(args).await?,
        Command::Relocalize(args) => cli::relocalize::run_relocalize(args).await?,
        Command::Sim {
            seed,
            out,
            preset,
            aisles,
            bays,
            unique_fraction,
            sessions,
            laps,
            queries,
            features,
            keyframe_spacing,
            no_depth,
            no_landmarks,
        } => {
            let args = lifemap::sim::SimArgs {
                seed,
                out_dir: out,
                preset,
                aisles,
                bays,
                unique_fraction,
                sessions,
                laps,
                queries,
                features_per_frame: features,
                keyframe_spacing,
                omit_depth: no_depth,
                omit_landmarks: no_landmarks,
            };
            println!("{}", lifemap::sim::run(&args)?);
        }
        Command::Demo { seed } => lifemap::demo::run(seed).await?,
        Command::GenericVocabulary { data, out, check } => {
            let started = std::time::Instant::now();
            let trained = lifemap::generic_vocabulary::train(&data).map_err(anyhow::Error::msg)?;
            let text = trained.vocabulary.to_dbow2_text();
            println!(
                "generic vocabulary k{} L{}: {} words from {} descriptors of {} images ({:.2} s)",
                lifemap::generic_vocabulary::K,
                lifemap::generic_vocabulary::LEVELS,
                trained.vocabulary.num_words(),
                trained.descriptors,
                trained.images,
                started.elapsed().as_secs_f64()
            );
            if check {
                if text != lifemap::generic_vocabulary::TEXT {
                    anyhow::bail!("the trained vocabulary differs from the shipped one");
                }
                println!("equal to the shipped vocabulary");
            } else {
                std::fs::write(&out, text)?;
                println!("written to {}", out.display());
            }
        }
        Command::Token(args) => cli::tokens::run_token(args).await?,
        Command::Migrate(args) => cli::migrate::run_migrate(args).await?,
        Command::Graph { command: GraphCommand::Optimize { input, out, init, weights } } => {
            use lifemap::graph::{InitMethod, OptimizeOptions, WeightMode};
            let mut opts = OptimizeOptions::new(input);
            opts.output = out;
            opts.init = match init {
                GraphInit::Chordal => InitMethod::Chordal,
                GraphInit::Odometry => InitMethod::Odometry,
            };
            opts.weights = match weights {
                GraphWeights::File => WeightMode::File,
                GraphWeights::Isotropic => WeightMode::Isotropic,
            };
            let summary = lifemap::graph::optimize_command(&opts, &mut std::io::stdout().lock())?;
            println!("{}", serde_json::to_string(&summary)?);
        }
        Command::Export { remote, map, format, session, color, out } => {
            use lifemap::export::{Colour, Format};
            let format = Format::from_name(&format).ok_or_else(|| {
                anyhow::anyhow!("--format must be ply, tum, geojson, g2o or kapture")
            })?;
            let colour = match color.as_deref() {
                None => None,
                Some("session") => Some(Colour::Session),
                Some("experience") => Some(Colour::Experience),
                Some(_) => anyhow::bail!("--color must be session or experience"),
            };
            let client = remote.client()?;
            let map = lifemap::cli::resolve_map(&client, &map).await?;
            let bytes =
                lifemap::transfer::export(&client, &map, format, session.as_deref(), colour, &out)
                    .await?;
            println!("{}: {bytes} bytes", out.display());
        }
        Command::Backup { remote, out } => {
            let client = remote.client()?;
            let (bytes, info) = lifemap::transfer::backup(&client, &out).await?;
            println!(
                "{}: {bytes} bytes, integrity ok, migration {} ({} maps, {} keyframes)",
                out.display(),
                info.version,
                info.maps,
                info.keyframes
            );
        }
        Command::Restore { db, backup } => {
            let info = lifemap::transfer::restore(&backup, &db).await?;
            println!(
                "{} restored from {}: integrity ok, migration {} of {} ({} maps, {} keyframes)",
                db.display(),
                backup.display(),
                info.version,
                info.latest,
                info.maps,
                info.keyframes
            );
        }
        Command::Bench { command } => {
            init_tracing_at("warn");
            run_bench(command).await?
        }
    }
    Ok(())
}

async fn run_bench(command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::Dashboard { keyframes, attempts, chromium } => {
            use lifemap::bench::dashboard::{DashboardBenchConfig, run};
            let chromium = chromium.exists().then_some(chromium);
            let r = run(&DashboardBenchConfig { keyframes, attempts, chromium }).await?;
            println!("{r}\n{}", serde_json::to_string(&r)?);
        }
        BenchCommand::Upload {
            keyframes,
            batch,
            features,
            format,
            points,
            no_vocabulary,
            postgres,
        } => {
            use lifemap::bench::upload::UploadBenchConfig;
            let config = UploadBenchConfig {
                keyframes,
                batch,
                features,
                format,
                points,
                with_vocabulary: !no_vocabulary,
                seed: 1,
            };
            let report = lifemap::bench::upload::run(&config, postgres.as_deref()).await?;
            println!("{report}\n{}", serde_json::to_string(&report)?);
        }
        BenchCommand::Pnp { problems: Some(path), .. } => {
            let text = std::fs::read_to_string(&path)?;
            for line in lifemap::bench::pnp::run_pnp_problems(&text)? {
                println!("{line}");
            }
        }
        BenchCommand::Pnp { problems: None, per_cell } => {
            let options = lifemap::bench::pnp::default_bench_options();
            let cells = lifemap::bench::pnp::pnp_benchmark(per_cell, 1, &options);
            println!("{}", lifemap::bench::pnp::format_pnp_table(&cells));
        }
        BenchCommand::Bow { data, no_large, max_keyframes } => {
            bench_bow(&data, no_large, max_keyframes).await?
        }
        BenchCommand::Reloc { sizes } => {
            let config =
                lifemap::bench::reloc::RelocBenchConfig { map_sizes: sizes, ..Default::default() };
            let report =
                tokio::task::spawn_blocking(move || lifemap::bench::reloc::bench_reloc(&config))
                    .await?
                    .map_err(anyhow::Error::msg)?;
            println!("{report}");
        }
        BenchCommand::RelocHttp { nodes, postgres, concurrency, seconds, sessions } => {
            let config = lifemap::bench::reloc_http::RelocHttpConfig {
                nodes,
                postgres,
                concurrency,
                seconds,
                sessions,
            };
            lifemap::bench::reloc_http::run(&config, |r| {
                println!("{r}");
                println!("{}", serde_json::to_string(r)?);
                Ok(())
            })
            .await?;
        }
        BenchCommand::SmallMaps { sizes, queries, preset } => {
            bench_small_maps(sizes, queries, preset).await?
        }
        BenchCommand::Rebuild { keyframes, words, per_transaction, postgres } => {
            let r = lifemap::bench::rebuild::run(
                keyframes,
                words,
                per_transaction,
                postgres.as_deref(),
            )
            .await?;
            println!("{r}\n{}", serde_json::to_string(&r)?);
        }
        BenchCommand::Crash { rounds, seed, robots, dir } => {
            let mut config = lifemap::bench::crash::CrashConfig::new(std::env::current_exe()?);
            (config.rounds, config.seed, config.robots, config.dir) = (rounds, seed, robots, dir);
            println!("crash: seed {seed}, {rounds} rounds, {robots} robots");
            let r = lifemap::bench::crash::run(&config).await?;
            println!("{r}\n{}", serde_json::to_string(&r)?);
            if !r.failures.is_empty() {
                anyhow::bail!("{} checks failed (seed {seed})", r.failures.len());
            }
        }
        BenchCommand::Lifelong { laps, night_changed_fraction, plot, single_session } => {
            let config = lifemap::bench::lifelong::LifelongBenchConfig {
                laps,
                night_changed_fraction,
                plot,
                single_session,
                ..Default::default()
            };
            let r = lifemap::bench::lifelong::run(&config).await?;
            println!("{r}\n{}", serde_json::to_string(&r)?);
        }
        BenchCommand::Merge { http: true } => {
            let config = lifemap::bench::merge::HttpMergeConfig::default();
            let report = lifemap::bench::merge::run(&config).await?;
            println!("{report}");
            println!("{}", serde_json::to_string(&report)?);
        }
        BenchCommand::Merge { http: false } => {
            let config = lifemap::bench::merge_in_memory::BenchMergeConfig::default();
            let report = tokio::task::spawn_blocking(move || {
                lifemap::bench::merge_in_memory::bench_merge(&config)
            })
            .await?
            .map_err(anyhow::Error::msg)?;
            println!("{report}");
        }
        BenchCommand::Soak {
            seconds,
            idle_seconds,
            robots,
            uploaders,
            server_binary,
            server_args,
        } => {
            let config = lifemap::bench::soak::SoakConfig {
                seconds,
                idle_seconds,
                robots,
                uploaders,
                server_binary,
                server_args,
            };
            let report = lifemap::bench::soak::run(&config).await?;
            println!("{report}");
            println!("{}", serde_json::to_string(&report)?);
        }
        BenchCommand::Graph { data } => {
            let report = lifemap::graph::bench_graph(&data)?;
            println!("{report}");
        }
    }
    Ok(())
}

/// `bench bow`: ORB features of a dataset, then the BoW bench and retrieval recall over them.
async fn bench_bow(
    data: &std::path::Path,
    no_large: bool,
    max_keyframes: usize,
) -> anyhow::Result<()> {
    use lifemap::bench::bow::{BowBenchConfig, run_bow_bench};
    use lifemap::orb::{OrbConfig, OrbExtractor, dump_dataset_features};
    let dumps = tempfile::tempdir()?;
    let started = std::time::Instant::now();
    let extractor = OrbExtractor::new(OrbConfig::default())?;
    let dump = dump_dataset_features(&extractor, data, dumps.path(), 2)?;
    println!(
        "ORB features of {}: {} images, {} features in {:.1} s",
        data.display(),
        dump.images,
        dump.features,
        started.elapsed().as_secs_f64()
    );
    let config = BowBenchConfig {
        features_dir: Some(dumps.path().to_path_buf()),
        train_large: !no_large,
        database_sizes: [1_000, 10_000, 100_000]
            .into_iter()
            .filter(|&m| m <= max_keyframes)
            .collect(),
        ..BowBenchConfig::default()
    };
    let report = tokio::task::spawn_blocking(move || run_bow_bench(&config)).await??;
    println!("{report}");
    let recall = tokio::task::spawn_blocking(|| {
        lifemap::bench::recall::retrieval_recall(&lifemap::bench::recall::RecallConfig::full())
    })
    .await??;
    println!("{recall}");
    Ok(())
}

/// `bench small-maps`: relocalization on maps of a few keyframes, without a vocabulary.
async fn bench_small_maps(
    sizes: Vec<usize>,
    queries: usize,
    preset: lifemap::sim::Preset,
) -> anyhow::Result<()> {
    let mut config =
        lifemap::bench::reloc::SmallMapsConfig { map_sizes: sizes, queries, ..Default::default() };
    // The full preset keeps the bench's own default (one lap, its query count).
    if preset == lifemap::sim::Preset::Small {
        config.sim = lifemap::sim::SimConfig::small();
    }
    config.sim.queries.count = config.sim.queries.count.max(queries);
    let report =
        tokio::task::spawn_blocking(move || lifemap::bench::reloc::bench_small_maps(&config))
            .await?
            .map_err(anyhow::Error::msg)?;
    println!("{report}");
    Ok(())
}
