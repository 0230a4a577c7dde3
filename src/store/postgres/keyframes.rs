//! `KeyframeStore` for PostgreSQL: reading stored keyframes.

use super::*;
use crate::store::KeyframeStore;
use crate::store::prelude::*;

/// The next row of a streamed query (`None` at the end).
async fn next_row(
    rows: &mut futures_core::stream::BoxStream<'_, Result<PgRow, sqlx::Error>>,
) -> StoreResult<Option<PgRow>> {
    Ok(std::future::poll_fn(|cx| rows.as_mut().poll_next(cx)).await.transpose()?)
}

/// Keyframes of `map` (to size the start-up loads).
async fn count_keyframes(pool: &PgPool, map: MapId) -> StoreResult<usize> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM keyframes WHERE map_id = $1")
        .bind(map.0)
        .fetch_one(pool)
        .await?;
    Ok(usize::try_from(n).unwrap_or(0))
}

#[async_trait]
impl KeyframeStore for PostgresStore {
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
        if keyframes.is_empty() {
            return Ok(Vec::new());
        }
        // Two statements for any number of keyframes: the rows, then the union of their points.
        // Both probe an index once per id (the `store::postgres` module doc says why).
        let mut ids: Vec<i64> = keyframes.iter().map(|k| k.0).collect();
        ids.sort_unstable();
        ids.dedup();
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.session_id, k.client_id, k.timestamp, k.pose, k.camera, \
             k.keypoints, k.descriptors, k.observations, k.depth, k.experience_id, \
             s.map_from_session FROM UNNEST($2::bigint[]) AS u(id) \
             CROSS JOIN LATERAL (SELECT keyframe_id, session_id, client_id, timestamp, pose, \
             camera, keypoints, descriptors, observations, depth, experience_id FROM keyframes \
             WHERE map_id = $1 AND keyframe_id >= u.id AND keyframe_id <= u.id \
             ORDER BY keyframe_id LIMIT 1) AS k \
             CROSS JOIN LATERAL (SELECT map_from_session FROM sessions WHERE map_id = $1 \
             AND session_id = k.session_id LIMIT 1) AS s",
        )
        .bind(map.0)
        .bind(&ids)
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::with_capacity(rows.len());
        let mut wanted: Vec<PointId> = Vec::new();
        for row in &rows {
            let pose = codec::pose_from_blob(row.get::<&[u8], _>("pose"))?;
            let frame: Option<&[u8]> = row.get("map_from_session");
            let map_pose = frame.map(codec::pose_from_blob).transpose()?.map(|t| t * pose);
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
        for chunk in wanted.chunks(ROWS_PER_STATEMENT) {
            let ids: Vec<i64> = chunk.iter().map(|&p| i64::from(p)).collect();
            let rows = sqlx::query(
                "SELECT p.point_id, p.local_id, p.position, p.observers \
                 FROM UNNEST($2::bigint[]) AS u(id) CROSS JOIN LATERAL (SELECT point_id, \
                 local_id, position, observers FROM map_points WHERE map_id = $1 \
                 AND point_id = u.id LIMIT 1) AS p",
            )
            .bind(map.0)
            .bind(&ids)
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
                        observers: r.get::<i64, _>(3).max(0) as u32,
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
            "SELECT keyframe_id, timestamp, pose FROM keyframes WHERE map_id = $1 \
             AND session_id = $2 ORDER BY timestamp, keyframe_id",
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
        let n = count_keyframes(&self.pool, map).await?;
        let mut out = Vec::with_capacity(n);
        let mut rows = sqlx::query(
            "SELECT keyframe_id, observations FROM keyframes WHERE map_id = $1 \
             ORDER BY keyframe_id",
        )
        .bind(map.0)
        .fetch(&self.pool);
        // Streamed: each row is decoded as it arrives and never held twice.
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
        let n = count_keyframes(&self.pool, map).await?;
        // Every `stride`-th keyframe: an even spread over the map's sessions and places.
        let stride = i64::try_from(n.div_ceil(max_keyframes.max(1)).max(1)).unwrap_or(i64::MAX);
        let rows = sqlx::query(
            "SELECT descriptors FROM (SELECT descriptors, ROW_NUMBER() OVER \
             (ORDER BY keyframe_id) AS rn FROM keyframes WHERE map_id = $1) AS t \
             WHERE (rn - 1) % $2 = 0 ORDER BY rn",
        )
        .bind(map.0)
        .bind(stride)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| Ok(codec::descriptors_from_blob(r.get::<&[u8], _>(0))?)).collect()
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::features::Keypoint;
    use crate::geometry::Camera;

    /// A keyframe row written directly (uploads are the ingest module's): keypoint `i` observes
    /// `observations[i]` and has depth `depth[i]` when given; descriptors are `[id as u8; 32]`.
    #[allow(clippy::too_many_arguments)] // a test fixture: one argument per column it sets
    pub(in crate::store::postgres) async fn insert_keyframe(
        store: &PostgresStore,
        map: MapId,
        session: SessionId,
        id: i64,
        timestamp: f64,
        pose: Pose,
        observations: &[Option<PointId>],
        depth: Option<&[Option<f32>]>,
    ) {
        let n = observations.len();
        let keypoints: Vec<Keypoint> = (0..n)
            .map(|i| Keypoint { x: i as f32, y: 2.0 * i as f32, octave: 1, angle: 0.5 })
            .collect();
        let descriptors = vec![Descriptor([id as u8; 32]); n];
        sqlx::query(
            "INSERT INTO keyframes (map_id, keyframe_id, session_id, client_id, timestamp, pose, \
             camera, n_features, keypoints, descriptors, observations, depth) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)",
        )
        .bind(map.0)
        .bind(id)
        .bind(session.0)
        .bind(format!("kf-{id}"))
        .bind(timestamp)
        .bind(codec::pose_to_blob(&pose))
        .bind(codec::camera_to_blob(&camera()))
        .bind(n as i64)
        .bind(codec::keypoints_to_blob(&keypoints))
        .bind(Descriptor::slice_to_bytes(&descriptors))
        .bind(codec::observations_to_blob(observations))
        .bind(depth.map(codec::depth_to_blob))
        .execute(store.pool())
        .await
        .expect("insert keyframe");
    }

    /// A map point row written directly.
    pub(in crate::store::postgres) async fn insert_point(
        store: &PostgresStore,
        map: MapId,
        session: SessionId,
        id: PointId,
        local_id: Option<i64>,
        position: [f64; 3],
        observers: i64,
    ) {
        sqlx::query(
            "INSERT INTO map_points (map_id, point_id, session_id, local_id, position, observers) \
             VALUES ($1, $2, $3, $4, $5, $6)",
        )
        .bind(map.0)
        .bind(i64::from(id))
        .bind(session.0)
        .bind(local_id)
        .bind(codec::position_to_blob(&position))
        .bind(observers)
        .execute(store.pool())
        .await
        .expect("insert point");
    }

    pub(in crate::store::postgres) fn camera() -> Camera {
        Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480)
    }

    #[tokio::test]
    async fn keyframes_read_back_with_their_points_in_the_order_asked() {
        let Some(store) = super::super::testing::fresh_store("keyframes").await else { return };
        let map = store.create_map("m").await.expect("map").id;
        let first = store.create_session(map, "r1", None, false).await.expect("session");
        let second = store.create_session(map, "r2", None, false).await.expect("session");
        insert_point(&store, map, first.id, 1, Some(10), [1.0, 2.0, 3.0], 2).await;
        insert_point(&store, map, first.id, 2, None, [4.0, 5.0, 6.0], 1).await;
        let pose = Pose::translation(0.5, -1.0, 2.0);
        insert_keyframe(&store, map, first.id, 1, 1.0, pose, &[Some(1), None, Some(2)], None).await;
        let depth = [None, Some(1.5)];
        insert_keyframe(
            &store,
            map,
            second.id,
            2,
            2.0,
            Pose::identity(),
            &[Some(1), None],
            Some(&depth),
        )
        .await;

        let got = store
            .get_keyframes(map, &[KeyframeId(2), KeyframeId(99), KeyframeId(1)])
            .await
            .expect("keyframes");
        assert_eq!(got.iter().map(|k| k.id).collect::<Vec<_>>(), [KeyframeId(2), KeyframeId(1)]);
        let (k2, k1) = (&got[0], &got[1]);
        assert_eq!(k1.session, first.id);
        assert_eq!(k1.client_id, "kf-1");
        assert_eq!(k1.timestamp, 1.0);
        assert_eq!(k1.pose, pose);
        // The first session defines the map frame; the second is not in it.
        assert_eq!(k1.map_pose, Some(pose));
        assert_eq!(k2.map_pose, None);
        assert_eq!(k1.camera, camera());
        assert_eq!(k1.keypoints.len(), 3);
        assert_eq!(k1.keypoints[2], Keypoint { x: 2.0, y: 4.0, octave: 1, angle: 0.5 });
        assert_eq!(k1.descriptors, vec![Descriptor([1; 32]); 3]);
        assert_eq!(k1.observations, [Some(1), None, Some(2)]);
        assert_eq!(k1.depth, [None, None, None]);
        assert_eq!(k2.depth, [None, Some(1.5)]);
        assert_eq!(
            k1.points,
            [
                StoredPoint { id: 1, local_id: Some(10), position: [1.0, 2.0, 3.0], observers: 2 },
                StoredPoint { id: 2, local_id: None, position: [4.0, 5.0, 6.0], observers: 1 },
            ]
        );
        assert_eq!(k2.points.iter().map(|p| p.id).collect::<Vec<_>>(), [1]);
        let twice = store
            .get_keyframes(map, &[KeyframeId(1), KeyframeId(2), KeyframeId(1)])
            .await
            .expect("keyframes");
        assert_eq!(twice.iter().map(|k| k.id).collect::<Vec<_>>(), [KeyframeId(2), KeyframeId(1)]);
        assert!(store.get_keyframes(map, &[]).await.expect("none").is_empty());

        let one = store.get_keyframe(map, KeyframeId(1)).await.expect("keyframe");
        assert_eq!(one.id, KeyframeId(1));
        assert!(matches!(
            store.get_keyframe(map, KeyframeId(3)).await,
            Err(StoreError::NotFound { what: "keyframe" })
        ));
        assert!(matches!(
            store.get_keyframe(MapId(map.0 + 100), KeyframeId(1)).await,
            Err(StoreError::NotFound { what: "map" })
        ));
        // Keyframes of another map are not visible under this one.
        let other = store.create_map("other").await.expect("map").id;
        assert!(store.get_keyframes(other, &[KeyframeId(1)]).await.expect("none").is_empty());
    }

    #[tokio::test]
    async fn trajectory_observations_and_training_documents() {
        let Some(store) = super::super::testing::fresh_store("keyframes").await else { return };
        let map = store.create_map("m").await.expect("map").id;
        let s = store.create_session(map, "r", None, false).await.expect("session").id;
        let other = store.create_session(map, "r2", None, false).await.expect("session").id;
        for p in 1..=3 {
            insert_point(&store, map, s, p, Some(i64::from(p)), [0.0, 0.0, 1.0], 1).await;
        }
        // Inserted out of time order: the trajectory sorts by timestamp.
        let poses: Vec<Pose> = (0..6).map(|i| Pose::translation(i as f64, 0.0, 0.0)).collect();
        for (id, t) in [(1, 3.0), (2, 1.0), (3, 2.0), (4, 4.0), (5, 5.0)] {
            let obs = [Some(3), None, Some(1), Some(3)];
            insert_keyframe(&store, map, s, id, t, poses[id as usize], &obs, None).await;
        }
        insert_keyframe(&store, map, other, 6, 0.5, poses[0], &[None], None).await;

        let tr = store.trajectory(map, s).await.expect("trajectory");
        assert_eq!(
            tr.iter().map(|p| (p.keyframe.0, p.timestamp)).collect::<Vec<_>>(),
            [(2, 1.0), (3, 2.0), (1, 3.0), (4, 4.0), (5, 5.0)]
        );
        assert_eq!(tr[0].pose, poses[2]);
        assert!(matches!(
            store.trajectory(map, SessionId(99)).await,
            Err(StoreError::NotFound { what: "session" })
        ));

        let obs = store.load_observations(map).await.expect("observations");
        assert_eq!(obs.len(), 6);
        assert_eq!(obs[0], (KeyframeId(1), vec![1, 3]));
        assert_eq!(obs[5], (KeyframeId(6), vec![]));

        // 6 keyframes, at most 3 documents: every second keyframe (1, 3, 5).
        let docs = store.training_documents(map, 3).await.expect("documents");
        assert_eq!(docs.len(), 3);
        assert_eq!(docs.iter().map(|d| d[0].0[0]).collect::<Vec<_>>(), [1, 3, 5]);
        let all = store.training_documents(map, 100).await.expect("documents");
        assert_eq!(all.len(), 6);
        let empty = store.create_map("empty").await.expect("map").id;
        assert!(store.training_documents(empty, 10).await.expect("documents").is_empty());
        assert!(store.load_observations(empty).await.expect("observations").is_empty());
    }
}
