//! `LifelongStore` for SQLite: places, experiences, the cull, relocalization attempts and the lifelong statistics.

use super::*;
use crate::store::LifelongStore;

#[async_trait]
impl LifelongStore for SqliteStore {
    async fn place_experiences(
        &self,
        map: MapId,
        place: &PlaceKey,
    ) -> StoreResult<Vec<StoredExperience>> {
        lifelong::place_experiences(&self.pool, map, place).await
    }

    async fn cull(
        &self,
        map: MapId,
        candidates: Option<Vec<KeyframeId>>,
        policy: &CullPolicy,
        dry_run: bool,
    ) -> StoreResult<CullPlan> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        Self::require_map(&mut tx, map).await?;
        let plan = lifelong::cull(&mut tx, map, candidates.as_deref(), policy, dry_run).await?;
        if dry_run {
            tx.rollback().await?;
        } else {
            tx.commit().await?;
        }
        Ok(plan)
    }

    async fn lifelong_stats(&self, map: MapId) -> StoreResult<LifelongCounts> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        lifelong::stats(&self.pool, map).await
    }

    async fn observer_audit(&self, map: MapId) -> StoreResult<Vec<(PointId, u32, u32)>> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        lifelong::observer_audit(&self.pool, map).await
    }

    async fn log_reloc_attempt(&self, map: MapId, a: &RelocAttempt) -> StoreResult<bool> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO reloc_attempts (map_id, attempt_id, at, session_id, status, keyframe_id, \
             region_x, region_y, inliers, correspondences, latency_us, map_keyframes) \
             SELECT ?1, COALESCE(MAX(attempt_id), 0) + 1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11 \
             FROM reloc_attempts WHERE map_id = ?1",
        )
        .bind(map.0)
        .bind(now())
        .bind(a.session.map(|s| s.0))
        .bind(&a.status)
        .bind(a.keyframe.map(|k| k.0))
        .bind(a.region.map(|r| r.0))
        .bind(a.region.map(|r| r.1))
        .bind(a.inliers as i64)
        .bind(a.correspondences as i64)
        .bind(a.latency_us as i64)
        .bind(a.map_keyframes as i64)
        .execute(&mut *tx)
        .await?;
        let mut anchored = false;
        if let (Some(session), Some(fix)) = (a.session, a.fix.as_ref()) {
            // Only a session with no frame and no keyframes yet: its keyframes' poses would
            // otherwise be in a frame this fix says nothing about.
            anchored = sqlx::query(
                "UPDATE sessions SET map_from_session = ?1 WHERE map_id = ?2 AND session_id = ?3 \
                 AND map_from_session IS NULL AND state = 'open' AND NOT EXISTS \
                 (SELECT 1 FROM keyframes k WHERE k.map_id = ?2 AND k.session_id = ?3)",
            )
            .bind(codec::pose_to_blob(fix))
            .bind(map.0)
            .bind(session.0)
            .execute(&mut *tx)
            .await?
            .rows_affected()
                == 1;
        }
        tx.commit().await?;
        Ok(anchored)
    }
}
