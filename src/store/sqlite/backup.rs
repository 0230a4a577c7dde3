//! Backups on the database file: checking one (`PRAGMA integrity_check` and the migrations it
//! carries) and restoring one into place for a stopped server. Taking one while the server runs
//! is `ExportStore::snapshot` (`POST /v1/admin/backup`).

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use sqlx::ConnectOptions;
use sqlx::sqlite::{SqliteConnectOptions, SqliteLockingMode};

use crate::store::{StoreError, StoreResult};

/// What a checked backup holds.
#[derive(Debug, Clone, PartialEq)]
pub struct BackupInfo {
    /// The highest migration applied to it.
    pub version: i64,
    /// The highest migration this binary knows.
    pub latest: i64,
    pub maps: i64,
    pub keyframes: i64,
}

fn backend(context: &str, e: impl std::fmt::Display) -> StoreError {
    StoreError::Backend(format!("{context}: {e}"))
}

/// The newest migration this binary applies.
pub fn latest_migration() -> i64 {
    sqlx::migrate!("./migrations").iter().map(|m| m.version).max().unwrap_or(0)
}

fn options(path: &Path) -> StoreResult<SqliteConnectOptions> {
    Ok(SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
        .create_if_missing(false))
}

/// Checks the database file at `path`: `integrity_check` is `ok`, and every migration it
/// records is one this binary knows (a server started on it migrates it forward, never back).
pub async fn verify(path: &Path) -> StoreResult<BackupInfo> {
    if !path.is_file() {
        return Err(StoreError::Invalid {
            code: "backup_missing",
            message: format!("{} is not a file", path.display()),
        });
    }
    let mut conn = options(path)?.connect().await?;
    let checks: Vec<String> =
        sqlx::query_scalar("PRAGMA integrity_check").fetch_all(&mut conn).await?;
    if checks != ["ok"] {
        return Err(StoreError::Invalid {
            code: "backup_corrupt",
            message: format!("integrity_check: {}", checks.join("; ")),
        });
    }
    let applied: Vec<i64> = sqlx::query_scalar(
        "SELECT version FROM _sqlx_migrations WHERE success = 1 ORDER BY version",
    )
    .fetch_all(&mut conn)
    .await
    .map_err(|e| StoreError::Invalid {
        code: "backup_not_lifemap",
        message: format!("no lifemap migrations table: {e}"),
    })?;
    let known: Vec<i64> = sqlx::migrate!("./migrations").iter().map(|m| m.version).collect();
    if let Some(v) = applied.iter().find(|v| !known.contains(v)) {
        return Err(StoreError::Invalid {
            code: "backup_too_new",
            message: format!("the backup has migration {v}, which this lifemap does not know"),
        });
    }
    let maps: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM maps").fetch_one(&mut conn).await?;
    let keyframes: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM keyframes").fetch_one(&mut conn).await?;
    drop(conn);
    Ok(BackupInfo {
        version: applied.last().copied().unwrap_or(0),
        latest: latest_migration(),
        maps,
        keyframes,
    })
}

fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(suffix);
    PathBuf::from(name)
}

/// Writes the backup at `backup` into place at `target` for a stopped server: checks the
/// backup, takes SQLite's exclusive lock on `target` (refused while any connection — a running
/// server — has it open), copies the backup next to it, renames it over `target` under the
/// lock, removes the old WAL and shared-memory files, and checks the result.
pub async fn restore(backup: &Path, target: &Path) -> StoreResult<BackupInfo> {
    let info = verify(backup).await?;
    let lock = if target.exists() {
        let options = options(target)?
            .locking_mode(SqliteLockingMode::Exclusive)
            .busy_timeout(Duration::from_millis(200));
        let in_use = |e: sqlx::Error| StoreError::Conflict {
            code: "database_in_use",
            message: format!(
                "{} is in use (is a server running on it? stop it first): {e}",
                target.display()
            ),
        };
        let mut conn = options.connect().await.map_err(in_use)?;
        sqlx::raw_sql("BEGIN EXCLUSIVE; SELECT COUNT(*) FROM sqlite_master;")
            .execute(&mut conn)
            .await
            .map_err(in_use)?;
        Some(conn)
    } else {
        None
    };
    let staged = sibling(target, ".restoring");
    std::fs::copy(backup, &staged).map_err(|e| backend("copy the backup", e))?;
    std::fs::File::open(&staged)
        .and_then(|f| f.sync_all())
        .map_err(|e| backend("sync the copy", e))?;
    std::fs::rename(&staged, target).map_err(|e| backend("move the copy into place", e))?;
    if let Some(conn) = lock {
        // The old file is gone from the directory; closing releases its lock.
        let _ = sqlx::Connection::close(conn).await;
    }
    for stale in [sibling(target, "-wal"), sibling(target, "-shm")] {
        match std::fs::remove_file(&stale) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(backend(&format!("remove {}", stale.display()), e)),
        }
    }
    let restored = verify(target).await?;
    if restored != info {
        return Err(StoreError::Backend(format!(
            "the restored file differs from the backup: {restored:?} vs {info:?}"
        )));
    }
    Ok(restored)
}
