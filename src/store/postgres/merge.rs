//! `MergeStore` for PostgreSQL: a merge's write-back, in one write transaction of array UPDATEs.

use std::collections::BTreeMap;

use super::*;
use crate::store::MergeStore;

#[async_trait]
impl MergeStore for PostgresStore {
    async fn apply_merge(&self, map: MapId, write: &MergeWrite) -> StoreResult<()> {
        let started = std::time::Instant::now();
        // An id listed twice takes its last value, as when the rows are applied in order.
        let frames: BTreeMap<i64, Vec<u8>> =
            write.frames.iter().map(|(s, f)| (s.0, codec::pose_to_blob(f))).collect();
        let poses: BTreeMap<i64, Vec<u8>> =
            write.keyframes.iter().map(|(k, p)| (k.0, codec::pose_to_blob(p))).collect();
        let positions: BTreeMap<i64, Vec<u8>> = (write.points.iter())
            .map(|(id, p)| (i64::from(*id), codec::position_to_blob(p)))
            .collect();
        let merged: Vec<i64> = write.merged.iter().map(|s| s.0).collect();

        let mut tx = self.begin_write(map).await?;
        Self::require_map(&mut tx, map).await?;
        if !frames.is_empty() {
            let (ids, blobs): (Vec<i64>, Vec<Vec<u8>>) = frames.into_iter().unzip();
            let done = sqlx::query(
                "UPDATE sessions SET map_from_session = u.f FROM UNNEST($2::bigint[], \
                 $3::bytea[]) AS u(id, f) WHERE sessions.map_id = $1 AND sessions.session_id = u.id",
            )
            .bind(map.0)
            .bind(&ids)
            .bind(&blobs)
            .execute(&mut *tx)
            .await?;
            if done.rows_affected() != ids.len() as u64 {
                return Err(StoreError::NotFound { what: "session" });
            }
        }
        if !merged.is_empty() {
            sqlx::query(
                "UPDATE sessions SET state = 'merged' WHERE map_id = $1 AND session_id = ANY($2)",
            )
            .bind(map.0)
            .bind(&merged)
            .execute(&mut *tx)
            .await?;
        }
        // Unknown keyframe and point ids are ignored.
        let poses: Vec<(i64, Vec<u8>)> = poses.into_iter().collect();
        for chunk in poses.chunks(ROWS_PER_STATEMENT) {
            let ids: Vec<i64> = chunk.iter().map(|(id, _)| *id).collect();
            let blobs: Vec<&[u8]> = chunk.iter().map(|(_, b)| b.as_slice()).collect();
            sqlx::query(
                "UPDATE keyframes SET pose = u.p FROM UNNEST($2::bigint[], $3::bytea[]) \
                 AS u(id, p) WHERE keyframes.map_id = $1 AND keyframes.keyframe_id = u.id",
            )
            .bind(map.0)
            .bind(&ids)
            .bind(&blobs)
            .execute(&mut *tx)
            .await?;
        }
        let positions: Vec<(i64, Vec<u8>)> = positions.into_iter().collect();
        for chunk in positions.chunks(ROWS_PER_STATEMENT) {
            let ids: Vec<i64> = chunk.iter().map(|(id, _)| *id).collect();
            let blobs: Vec<&[u8]> = chunk.iter().map(|(_, b)| b.as_slice()).collect();
            sqlx::query(
                "UPDATE map_points SET position = u.p FROM UNNEST($2::bigint[], $3::bytea[]) \
                 AS u(id, p) WHERE map_points.map_id = $1 AND map_points.point_id = u.id",
            )
            .bind(map.0)
            .bind(&ids)
            .bind(&blobs)
            .execute(&mut *tx)
            .await?;
        }
        assign_places(&mut tx, map, &write.places).await?;
        if let Some(end) = &write.job {
            super::jobs::complete_in(&mut tx, map, end.job, &end.report_after(started)).await?;
        }
        record_change(&mut tx, &self.node, map, Change::Merged).await?;
        tx.commit().await?;
        Ok(())
    }
}

/// Give the newly merged sessions' unplaced keyframes their places: one experience per
/// (place, session) pair, created by its first keyframe (ids in order of first appearance).
async fn assign_places(
    tx: &mut PgConnection,
    map: MapId,
    places: &[(KeyframeId, SessionId, PlaceKey)],
) -> StoreResult<()> {
    if places.is_empty() {
        return Ok(());
    }
    let mut place_ids = lifelong::PlaceIds::default();
    place_ids.resolve(tx, map, places.iter().map(|(_, _, key)| *key)).await?;
    let mut slot_of: HashMap<(i64, SessionId), usize> = HashMap::new();
    let mut to_create: Vec<(i64, KeyframeId, SessionId)> = Vec::new();
    for (keyframe, session, key) in places {
        let place_id = place_ids.get(key)?;
        if let std::collections::hash_map::Entry::Vacant(slot) = slot_of.entry((place_id, *session))
        {
            slot.insert(to_create.len());
            to_create.push((place_id, *keyframe, *session));
        }
    }
    let created = lifelong::create_experiences(tx, map, &to_create, now()).await?;
    // Per keyframe its (place, experience); a keyframe listed twice takes the last.
    let mut rows: BTreeMap<i64, (i64, i64)> = BTreeMap::new();
    for (keyframe, session, key) in places {
        let place_id = place_ids.get(key)?;
        let experience = slot_of
            .get(&(place_id, *session))
            .and_then(|&i| created.get(i))
            .ok_or_else(|| StoreError::Backend(format!("no experience for place {place_id}")))?;
        rows.insert(keyframe.0, (place_id, experience.0 as i64));
    }
    let keyframes: Vec<i64> = rows.keys().copied().collect();
    let place_col: Vec<i64> = rows.values().map(|v| v.0).collect();
    let experience_col: Vec<i64> = rows.values().map(|v| v.1).collect();
    sqlx::query(
        "UPDATE keyframes SET place_id = u.p, experience_id = u.e \
         FROM UNNEST($2::bigint[], $3::bigint[], $4::bigint[]) AS u(id, p, e) \
         WHERE keyframes.map_id = $1 AND keyframes.keyframe_id = u.id",
    )
    .bind(map.0)
    .bind(&keyframes)
    .bind(&place_col)
    .bind(&experience_col)
    .execute(&mut *tx)
    .await?;
    Ok(())
}
