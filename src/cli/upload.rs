//! `lifemap upload`: session files (as `lifemap sim` writes them) into a map, one session per
//! file, with a progress bar over the keyframes.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use super::{Remote, print_json};
use crate::client::{Client, SessionFile, WireFormat};

#[derive(Debug, Args)]
pub struct UploadArgs {
    #[command(flatten)]
    pub remote: Remote,
    /// Map name; created when it does not exist.
    #[arg(long)]
    pub map: String,
    /// Keyframes per batch.
    #[arg(long, default_value_t = 50)]
    pub batch: usize,
    /// Wire format of the upload bodies.
    #[arg(long, default_value = "json")]
    pub format: WireFormat,
    pub files: Vec<PathBuf>,
}

/// The id of the map called `name`, created when there is none.
pub async fn find_or_create_map(client: &Client, name: &str) -> anyhow::Result<String> {
    let maps = client.list_maps().await?;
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

pub async fn run_upload(args: UploadArgs) -> anyhow::Result<()> {
    let client = args.remote.client()?;
    let map = find_or_create_map(&client, &args.map).await?;
    for path in &args.files {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let file: SessionFile = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a session file", path.display()))?;
        let bar = indicatif::ProgressBar::new(file.keyframes.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{msg} [{bar:40}] {pos}/{len} keyframes {per_sec} {eta}",
            )
            .context("progress style")?
            .progress_chars("=> "),
        );
        bar.set_message(path.display().to_string());
        let (session, n) = client
            .upload_session_with(&map, &file, args.batch, args.format, |sent| bar.inc(sent as u64))
            .await?;
        bar.finish_and_clear();
        if args.remote.json {
            print_json(&serde_json::json!({
                "file": path.display().to_string(), "map": map, "session": session, "accepted": n,
            }))?;
        } else {
            println!("{}: session {session}, {n} keyframes accepted", path.display());
        }
    }
    Ok(())
}
