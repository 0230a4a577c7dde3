//! The `lifemap` command line: the server, the simulator, the uploader, the demo and the benches.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Parser, Subcommand};

use lifemap::api::ApiConfig;
use lifemap::client::{Client, SessionFile, WireFormat};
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
    /// Run the HTTP server on an embedded SQLite database (created and migrated on start).
    Serve {
        /// SQLite database file.
        #[arg(long, env = "LIFEMAP_DB", default_value = "./lifemap.db")]
        db: PathBuf,
        /// Address to listen on.
        #[arg(long, env = "LIFEMAP_LISTEN", default_value = "127.0.0.1:7878")]
        listen: SocketAddr,
        /// Largest accepted request body in bytes (larger bodies get 413).
        #[arg(long, env = "LIFEMAP_BODY_LIMIT", default_value_t = 16 * 1024 * 1024)]
        body_limit: usize,
        /// Most keyframes per upload batch.
        #[arg(long, env = "LIFEMAP_MAX_BATCH", default_value_t = 1000)]
        max_batch: usize,
    },
    /// Upload session files (as `lifemap sim` writes them) to a server, one session per file.
    Upload {
        /// Server base URL.
        #[arg(long, env = "LIFEMAP_URL", default_value = "http://127.0.0.1:7878")]
        server: String,
        /// Map name; created when it does not exist.
        #[arg(long)]
        map: String,
        /// Keyframes per batch.
        #[arg(long, default_value_t = 50)]
        batch: usize,
        /// Wire format of the upload bodies.
        #[arg(long, default_value = "json")]
        format: WireFormat,
        files: Vec<PathBuf>,
    },
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("LIFEMAP_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .init();
}

async fn find_or_create_map(client: &Client, name: &str) -> anyhow::Result<String> {
    let maps = client.get_json("/v1/maps").await?;
    let found = maps["maps"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|m| m["name"] == name)
        .and_then(|m| m["id"].as_str().map(str::to_owned));
    match found {
        Some(id) => Ok(id),
        None => Ok(client.create_map(name).await?.id),
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve {
            db,
            listen,
            body_limit,
            max_batch,
        } => {
            init_tracing();
            let config = ServerConfig {
                db,
                listen,
                api: ApiConfig {
                    body_limit,
                    max_batch,
                },
            };
            let server = Server::bind(&config).await?;
            server.run(shutdown_signal()).await?;
        }
        Command::Upload {
            server,
            map,
            batch,
            format,
            files,
        } => {
            let client = Client::new(&server);
            let map_id = find_or_create_map(&client, &map).await?;
            for path in files {
                let text = std::fs::read_to_string(&path)?;
                let file: SessionFile = serde_json::from_str(&text)?;
                let (session, n) = client.upload_session(&map_id, &file, batch, format).await?;
                println!(
                    "{}: session {session}, {n} keyframes accepted",
                    path.display()
                );
            }
        }
    }
    Ok(())
}
