//! `MergeStore` for SQLite: a merge's write-back.

use super::*;
use crate::store::MergeStore;

#[async_trait]
impl MergeStore for SqliteStore {
    async fn apply_merge(&self, map: MapId, write: &MergeWrite) -> StoreResult<()> {
        let started = std::time::Instant::now();
        // New poses and positions are staged on this connection before the writer lock: under
        // it, one keyed UPDATE per column applies them, so other maps' writes wait only for that.
        let poses: Vec<_> =
            write.keyframes.iter().map(|(id, pose)| (id.0, codec::pose_to_blob(pose))).collect();
        let positions: Vec<_> = (write.points.iter())
            .map(|(id, p)| (i64::from(*id), codec::position_to_blob(p)))
            .collect();
        let mut conn = self.pool.acquire().await?;
        stage_by_key(&mut conn, KeyedColumn::KeyframePose, &poses).await?;
        stage_by_key(&mut conn, KeyedColumn::PointPosition, &positions).await?;
        let _w = self.writer.lock().await;
        let mut tx = sqlx::Connection::begin_with(&mut *conn, "BEGIN IMMEDIATE").await?;
        Self::require_map(&mut tx, map).await?;
        for (session, frame) in &write.frames {
            let done = sqlx::query(
                "UPDATE sessions SET map_from_session = ? WHERE map_id = ? AND session_id = ?",
            )
            .bind(codec::pose_to_blob(frame))
            .bind(map.0)
            .bind(session.0)
            .execute(&mut *tx)
            .await?;
            if done.rows_affected() == 0 {
                return Err(StoreError::NotFound { what: "session" });
            }
        }
        for session in &write.merged {
            sqlx::query("UPDATE sessions SET state = 'merged' WHERE map_id = ? AND session_id = ?")
                .bind(map.0)
                .bind(session.0)
                .execute(&mut *tx)
                .await?;
        }
        apply_staged(&mut tx, map, KeyedColumn::KeyframePose).await?;
        apply_staged(&mut tx, map, KeyedColumn::PointPosition).await?;
        let at = now();
        let mut place_ids = lifelong::PlaceIds::default();
        let mut experiences: HashMap<(i64, SessionId), i64> = HashMap::new();
        for (keyframe, session, key) in &write.places {
            let place_id = place_ids.get(&mut tx, map, key).await?;
            let experience = match experiences.get(&(place_id, *session)) {
                Some(e) => *e,
                None => {
                    let e = lifelong::create_experience(
                        &mut tx, map, place_id, keyframe.0, *session, at,
                    )
                    .await?
                    .0 as i64;
                    experiences.insert((place_id, *session), e);
                    e
                }
            };
            sqlx::query(
                "UPDATE keyframes SET place_id = ?, experience_id = ? WHERE map_id = ? \
                 AND keyframe_id = ?",
            )
            .bind(place_id)
            .bind(experience)
            .bind(map.0)
            .bind(keyframe.0)
            .execute(&mut *tx)
            .await?;
        }
        if let Some(end) = &write.job {
            super::jobs::complete_in(&mut tx, map, end.job, &end.report_after(started)).await?;
        }
        tx.commit().await?;
        Ok(())
    }
}
