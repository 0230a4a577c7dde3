//! `KeyframeStore` for SQLite: reading stored keyframes.

use super::*;
use crate::store::KeyframeStore;
use crate::store::prelude::*;

#[async_trait]
impl KeyframeStore for SqliteStore {
    async fn get_keyframe(&self, map: MapId, keyframe: KeyframeId) -> StoreResult<StoredKeyframe> {
        match self.get_keyframes(map, &[keyframe]).await?.pop() {
            Some(k) => Ok(k),
            None => Err(if self.map_exists(map).await? {
                StoreError::NotFound { what: "keyframe" }
            } else {
                StoreError::NotFound { what: "map" }
            }),
        }
    }

    async fn get_keyframes(
        &self,
        map: MapId,
        keyframes: &[KeyframeId],
    ) -> StoreResult<Vec<StoredKeyframe>> {
        // Two statements for any number of keyframes: the rows, then the union of their points.
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.session_id, k.client_id, k.timestamp, k.pose, k.camera, \
             k.keypoints, k.descriptors, k.observations, k.depth, k.experience_id, \
             s.map_from_session FROM keyframes k JOIN sessions s ON s.map_id = k.map_id \
             AND s.session_id = k.session_id WHERE k.map_id = ? \
             AND k.keyframe_id IN (SELECT value FROM json_each(?))",
        )
        .bind(map.0)
        .bind(json_ids(keyframes.iter().map(|k| k.0)))
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::with_capacity(rows.len());
        let mut wanted: Vec<PointId> = Vec::new();
        for row in &rows {
            let pose = codec::pose_from_blob(row.get::<&[u8], _>("pose"))?;
            let frame: Option<Vec<u8>> = row.get("map_from_session");
            let map_pose =
                frame.as_deref().map(codec::pose_from_blob).transpose()?.map(|t| t * pose);
            let observations = codec::observations_from_blob(row.get::<&[u8], _>("observations"))?;
            let depth = match row.get::<Option<&[u8]>, _>("depth") {
                Some(b) => codec::depth_from_blob(b)?,
                None => vec![None; observations.len()],
            };
            wanted.extend(observations.iter().flatten().copied());
            out.push(StoredKeyframe {
                id: KeyframeId(row.get("keyframe_id")),
                session: SessionId(row.get("session_id")),
                client_id: row.get("client_id"),
                timestamp: row.get("timestamp"),
                pose,
                map_pose,
                camera: codec::camera_from_blob(row.get::<&[u8], _>("camera"))?,
                keypoints: codec::keypoints_from_blob(row.get::<&[u8], _>("keypoints"))?,
                descriptors: codec::descriptors_from_blob(row.get::<&[u8], _>("descriptors"))?,
                observations,
                depth,
                points: Vec::new(),
                experience: row
                    .get::<Option<i64>, _>("experience_id")
                    .map(|e| crate::lifelong::ExperienceId(e as u64)),
            });
        }
        wanted.sort_unstable();
        wanted.dedup();
        let mut points: HashMap<PointId, StoredPoint> = HashMap::with_capacity(wanted.len());
        for chunk in wanted.chunks(JSON_ROWS_PER_STATEMENT) {
            let rows = sqlx::query(
                "SELECT point_id, local_id, position, observers FROM map_points \
                 WHERE map_id = ? AND point_id IN (SELECT value FROM json_each(?))",
            )
            .bind(map.0)
            .bind(json_ids(chunk.iter().map(|&p| p as i64)))
            .fetch_all(&self.pool)
            .await?;
            for r in rows {
                let id = r.get::<i64, _>(0) as PointId;
                points.insert(
                    id,
                    StoredPoint {
                        id,
                        local_id: r.get::<Option<i64>, _>(1).map(|l| l as u64),
                        position: codec::position_from_blob(r.get::<&[u8], _>(2))?,
                        observers: r.get::<i64, _>(3) as u32,
                    },
                );
            }
        }
        for kf in &mut out {
            let mut ids: Vec<PointId> = kf.observations.iter().flatten().copied().collect();
            ids.sort_unstable();
            ids.dedup();
            kf.points = ids.iter().filter_map(|id| points.get(id).cloned()).collect();
        }
        // In the order asked for (the pipeline's candidate order).
        let order: HashMap<i64, usize> =
            keyframes.iter().enumerate().map(|(i, k)| (k.0, i)).collect();
        out.sort_unstable_by_key(|k| order.get(&k.id.0).copied().unwrap_or(usize::MAX));
        Ok(out)
    }

    async fn trajectory(&self, map: MapId, session: SessionId) -> StoreResult<Vec<TrajectoryPose>> {
        self.get_session(map, session).await?;
        let rows = sqlx::query(
            "SELECT keyframe_id, timestamp, pose FROM keyframes WHERE map_id = ? \
             AND session_id = ? ORDER BY timestamp, keyframe_id",
        )
        .bind(map.0)
        .bind(session.0)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(TrajectoryPose {
                    keyframe: KeyframeId(r.get(0)),
                    timestamp: r.get(1),
                    pose: codec::pose_from_blob(r.get::<&[u8], _>(2))?,
                })
            })
            .collect()
    }

    async fn load_observations(&self, map: MapId) -> StoreResult<Vec<(KeyframeId, Vec<PointId>)>> {
        let n = self.count_keyframes(map).await?;
        let mut out = Vec::with_capacity(n);
        let mut rows = sqlx::query(
            "SELECT keyframe_id, observations FROM keyframes WHERE map_id = ? ORDER BY keyframe_id",
        )
        .bind(map.0)
        .fetch(&self.pool);
        while let Some(r) = next_row(&mut rows).await? {
            out.push((KeyframeId(r.get(0)), codec::observed_points(r.get::<&[u8], _>(1))?));
        }
        Ok(out)
    }

    async fn training_documents(
        &self,
        map: MapId,
        max_keyframes: usize,
    ) -> StoreResult<Vec<Vec<Descriptor>>> {
        let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM keyframes WHERE map_id = ?")
            .bind(map.0)
            .fetch_one(&self.pool)
            .await?;
        // Every `stride`-th keyframe: an even spread over the map's sessions and places.
        let stride = (n as usize).div_ceil(max_keyframes.max(1)).max(1) as i64;
        let rows = sqlx::query(
            "SELECT descriptors FROM (SELECT descriptors, ROW_NUMBER() OVER \
             (ORDER BY keyframe_id) AS rn FROM keyframes WHERE map_id = ?) WHERE (rn - 1) % ? = 0",
        )
        .bind(map.0)
        .bind(stride)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| Ok(codec::descriptors_from_blob(r.get::<&[u8], _>(0))?)).collect()
    }
}
