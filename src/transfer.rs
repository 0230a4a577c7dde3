//! The client side of exports and backups (`lifemap export`, `lifemap backup`, `lifemap
//! restore`): download a streamed file to disk (under a `.partial` name until it is complete
//! and checked), and put a backup into place for a stopped server.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

use crate::client::Client;
use crate::export::{Colour, Format};
use crate::store::sqlite::backup::{self, BackupInfo};

fn partial(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

/// Streams the body of `request` into `path`; returns the bytes written. Fails on an HTTP
/// error (with the server's error body) or a transfer that ends early.
async fn download(request: reqwest::RequestBuilder, path: &Path) -> anyhow::Result<u64> {
    let mut res = request.send().await?;
    let status = res.status();
    if !status.is_success() {
        let text = res.text().await.unwrap_or_default();
        bail!("HTTP {status}: {text}");
    }
    let mut file = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("create {}", path.display()))?,
    );
    let mut bytes = 0u64;
    while let Some(chunk) =
        res.chunk().await.context("the transfer ended early (the server reported an error)")?
    {
        file.write_all(&chunk)?;
        bytes += chunk.len() as u64;
    }
    file.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok(bytes)
}

/// `GET /v1/maps/{map}/export/<file>` into `out`.
pub async fn export(
    client: &Client,
    map: &str,
    format: Format,
    session: Option<&str>,
    colour: Option<Colour>,
    out: &Path,
) -> anyhow::Result<u64> {
    let mut query: Vec<(&str, &str)> = Vec::new();
    if let Some(s) = session {
        if format != Format::Tum {
            bail!("--session is for --format tum");
        }
        query.push(("session", s));
    }
    if let Some(c) = colour {
        if format != Format::Ply {
            bail!("--color is for --format ply");
        }
        query.push(("color", if c == Colour::Experience { "experience" } else { "session" }));
    }
    let mut url =
        reqwest::Url::parse(&client.url(&format!("/v1/maps/{map}/export/{}", format.file_name())))?;
    if !query.is_empty() {
        url.query_pairs_mut().extend_pairs(query);
    }
    let staged = partial(out);
    let bytes = download(client.http().get(url), &staged).await?;
    std::fs::rename(&staged, out)?;
    Ok(bytes)
}

/// `POST /v1/admin/backup` into `out`, checked (`PRAGMA integrity_check`, migrations) before it
/// takes its name.
pub async fn backup(client: &Client, out: &Path) -> anyhow::Result<(u64, BackupInfo)> {
    let staged = partial(out);
    let bytes = download(client.http().post(client.url("/v1/admin/backup")), &staged).await?;
    let info = match backup::verify(&staged).await {
        Ok(info) => info,
        Err(e) => {
            let _ = std::fs::remove_file(&staged);
            bail!("the downloaded backup does not check out: {e}");
        }
    };
    std::fs::rename(&staged, out)?;
    Ok((bytes, info))
}

/// Puts the backup at `from` into place at `db` (the server must be stopped).
pub async fn restore(from: &Path, db: &Path) -> anyhow::Result<BackupInfo> {
    Ok(backup::restore(from, db).await?)
}
