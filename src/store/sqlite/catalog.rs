//! `CatalogStore` for SQLite: maps, their sessions and settings.

use super::*;
use crate::store::CatalogStore;

#[async_trait]
impl CatalogStore for SqliteStore {
    async fn create_map(&self, name: &str) -> StoreResult<MapInfo> {
        let _w = self.writer.lock().await;
        let created_at = now();
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO maps (name, created_at) VALUES (?, ?) RETURNING map_id",
        )
        .bind(name)
        .bind(created_at)
        .fetch_one(&self.pool)
        .await
        .map_err(|e| {
            if is_unique_violation(&e) {
                StoreError::Conflict {
                    code: "map_name_taken",
                    message: format!("a map named {name:?} already exists"),
                }
            } else {
                e.into()
            }
        })?;
        Ok(MapInfo { id: MapId(id), name: name.to_owned(), created_at })
    }

    async fn list_maps(&self) -> StoreResult<Vec<MapInfo>> {
        let rows = sqlx::query("SELECT map_id, name, created_at FROM maps ORDER BY map_id")
            .fetch_all(&self.pool)
            .await?;
        Ok(rows
            .iter()
            .map(|r| MapInfo { id: MapId(r.get(0)), name: r.get(1), created_at: r.get(2) })
            .collect())
    }

    async fn get_map(&self, map: MapId) -> StoreResult<MapInfo> {
        let r = sqlx::query("SELECT map_id, name, created_at FROM maps WHERE map_id = ?")
            .bind(map.0)
            .fetch_optional(&self.pool)
            .await?
            .ok_or(StoreError::NotFound { what: "map" })?;
        Ok(MapInfo { id: MapId(r.get(0)), name: r.get(1), created_at: r.get(2) })
    }

    async fn delete_map(&self, map: MapId) -> StoreResult<()> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        // Tables without a foreign key to `maps` (kept FK-free for insert speed) go explicitly;
        // the rest cascades from `maps` and `sessions`.
        for sql in [
            "DELETE FROM postings WHERE map_id = ?",
            "DELETE FROM bow_vectors WHERE map_id = ?",
            "DELETE FROM retired_client_ids WHERE map_id = ?",
            "DELETE FROM experiences WHERE map_id = ?",
            "DELETE FROM map_points WHERE map_id = ?",
            "DELETE FROM keyframes WHERE map_id = ?",
            "DELETE FROM maps WHERE map_id = ?",
        ] {
            sqlx::query(sql).bind(map.0).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    async fn create_session_owned(
        &self,
        map: MapId,
        robot: &str,
        label: Option<&str>,
        in_map_frame: bool,
        owner: Option<i64>,
    ) -> StoreResult<SessionInfo> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        let (next_session, _, _) = Self::require_map(&mut tx, map).await?;
        let framed: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM sessions WHERE map_id = ? AND map_from_session IS NOT NULL",
        )
        .bind(map.0)
        .fetch_one(&mut *tx)
        .await?;
        // The first session of a map defines the map frame.
        let map_from_session = (framed == 0 || in_map_frame).then(Pose::identity);
        let created_at = now();
        sqlx::query(
            "INSERT INTO sessions (map_id, session_id, robot, label, state, map_from_session, \
             created_at, owner_token) VALUES (?, ?, ?, ?, 'open', ?, ?, ?)",
        )
        .bind(map.0)
        .bind(next_session)
        .bind(robot)
        .bind(label)
        .bind(map_from_session.as_ref().map(codec::pose_to_blob))
        .bind(created_at)
        .bind(owner)
        .execute(&mut *tx)
        .await?;
        sqlx::query("UPDATE maps SET next_session = next_session + 1 WHERE map_id = ?")
            .bind(map.0)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(SessionInfo {
            id: SessionId(next_session),
            map,
            robot: robot.to_owned(),
            label: label.map(str::to_owned),
            state: SessionState::Open,
            map_from_session,
            keyframes: 0,
            created_at,
            gate_lineage: None,
        })
    }

    async fn list_sessions(&self, map: MapId) -> StoreResult<Vec<SessionInfo>> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        let sql = format!(
            "SELECT {} FROM sessions s WHERE s.map_id = ? ORDER BY s.session_id",
            Self::SESSION_COLUMNS
        );
        let rows = sqlx::query(AssertSqlSafe(sql)).bind(map.0).fetch_all(&self.pool).await?;
        rows.iter().map(|r| Self::session_from_row(map, r)).collect()
    }

    async fn get_session(&self, map: MapId, session: SessionId) -> StoreResult<SessionInfo> {
        let sql = format!(
            "SELECT {} FROM sessions s WHERE s.map_id = ? AND s.session_id = ?",
            Self::SESSION_COLUMNS
        );
        let row = sqlx::query(AssertSqlSafe(sql))
            .bind(map.0)
            .bind(session.0)
            .fetch_optional(&self.pool)
            .await?;
        match row {
            Some(r) => Self::session_from_row(map, &r),
            None if self.map_exists(map).await? => Err(StoreError::NotFound { what: "session" }),
            None => Err(StoreError::NotFound { what: "map" }),
        }
    }

    async fn close_session(&self, map: MapId, session: SessionId) -> StoreResult<SessionInfo> {
        {
            // Closing is idempotent; a merged session stays merged.
            let _w = self.writer.lock().await;
            sqlx::query(
                "UPDATE sessions SET state = 'closed' WHERE map_id = ? AND session_id = ? \
                 AND state = 'open'",
            )
            .bind(map.0)
            .bind(session.0)
            .execute(&self.pool)
            .await?;
        }
        self.get_session(map, session).await
    }

    async fn map_settings(&self, map: MapId) -> StoreResult<MapSettings> {
        let text: Option<String> = sqlx::query_scalar("SELECT settings FROM maps WHERE map_id = ?")
            .bind(map.0)
            .fetch_optional(&self.pool)
            .await?;
        let text = text.ok_or(StoreError::NotFound { what: "map" })?;
        // `{}` gives the defaults; a setting added later takes its default in older rows.
        let settings: MapSettings = serde_json::from_str(&text)
            .map_err(|e| StoreError::Backend(format!("stored settings of map {map}: {e}")))?;
        settings
            .validate()
            .map_err(|e| StoreError::Backend(format!("stored settings of map {map}: {e}")))?;
        Ok(settings)
    }

    async fn set_map_settings(&self, map: MapId, settings: &MapSettings) -> StoreResult<()> {
        settings.validate().map_err(|e| StoreError::Invalid {
            code: "invalid_settings",
            message: e.to_string(),
        })?;
        let text =
            serde_json::to_string(settings).map_err(|e| StoreError::Backend(e.to_string()))?;
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        sqlx::query("UPDATE maps SET settings = ? WHERE map_id = ?")
            .bind(text)
            .bind(map.0)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn map_counts(&self, map: MapId) -> StoreResult<MapCounts> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        let count = |sql: &'static str| {
            let pool = &self.pool;
            async move {
                let n: i64 = sqlx::query_scalar(sql).bind(map.0).fetch_one(pool).await?;
                Ok::<u64, StoreError>(n.max(0) as u64)
            }
        };
        Ok(MapCounts {
            sessions: count("SELECT COUNT(*) FROM sessions WHERE map_id = ?").await?,
            keyframes: count("SELECT COUNT(*) FROM keyframes WHERE map_id = ?").await?,
            map_points: count("SELECT COUNT(*) FROM map_points WHERE map_id = ?").await?,
            observations: count(
                "SELECT COALESCE(SUM(observers), 0) FROM map_points WHERE map_id = ?",
            )
            .await?,
            postings: count("SELECT COUNT(*) FROM postings WHERE map_id = ?").await?,
            descriptors: count(
                "SELECT COALESCE(SUM(n_features), 0) FROM keyframes WHERE map_id = ?",
            )
            .await?,
            bytes_keyframes: count(
                "SELECT COALESCE(SUM(length(keypoints) + length(descriptors) + \
                 length(observations) + length(pose) + length(camera)), 0) FROM keyframes \
                 WHERE map_id = ?",
            )
            .await?,
        })
    }
}
