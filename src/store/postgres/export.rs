//! [`ExportStore`] for PostgreSQL: every scan is one `REPEATABLE READ READ ONLY` transaction (one
//! MVCC snapshot for all its statements; writers go on meanwhile). As on SQLite, keyframe poses
//! are read first (≈ 100 B per keyframe) to order them; per-keypoint arrays are then read in
//! pages of [`PAGE`] keyframes, and descriptors only for the formats that write them.
//!
//! There is no [`ExportStore::snapshot`] here: a PostgreSQL database is backed up with
//! PostgreSQL's own tools (`pg_dump`, or the cluster's continuous backups), so
//! [`ExportStore::snapshot_supported`] is false and the backup route refuses before streaming.

use std::collections::HashMap;

use async_trait::async_trait;
use sqlx::postgres::PgRow;
use sqlx::{PgConnection, Row};

use super::PostgresStore;
use crate::codec;
use crate::export::{
    FeatureSet, Features, Item, KeyframeRecord, PlaceRecord, PointRecord, Scan, SessionFrame,
};
use crate::geometry::Pose;
use crate::model::MapId;
use crate::store::export::{ExportSink, ExportStore};
use crate::store::{StoreError, StoreResult};

/// Keyframes per page of feature or point reads.
const PAGE: usize = 128;

/// Points per [`Item::Points`].
const POINTS_PER_ITEM: usize = 16_384;

/// A growable bit set over point ids.
#[derive(Default)]
struct Seen(Vec<u64>);

impl Seen {
    /// Sets `id`; whether it was new.
    fn insert(&mut self, id: u32) -> bool {
        let (word, bit) = ((id / 64) as usize, id % 64);
        if word >= self.0.len() {
            self.0.resize(word + 1, 0);
        }
        let fresh = self.0[word] & (1 << bit) == 0;
        self.0[word] |= 1 << bit;
        fresh
    }
}

fn frame_of(sessions: &[SessionFrame], session: i64) -> Option<Pose> {
    sessions.iter().find(|s| s.session == session as u64).and_then(|s| s.map_from_session)
}

async fn keyframes_of_session(
    conn: &mut PgConnection,
    map: MapId,
    frame: &SessionFrame,
    features: FeatureSet,
    sink: &mut dyn ExportSink,
) -> StoreResult<bool> {
    let meta = sqlx::query(
        "SELECT keyframe_id, timestamp, pose, experience_id FROM keyframes \
         WHERE map_id = $1 AND session_id = $2 ORDER BY timestamp, keyframe_id",
    )
    .bind(map.0)
    .bind(frame.session as i64)
    .fetch_all(&mut *conn)
    .await?;
    // Index probes per id (the `store::postgres` module doc says why).
    let sql = match features {
        FeatureSet::None => None,
        FeatureSet::Keypoints => Some(
            "SELECT k.keyframe_id, k.camera, k.keypoints FROM UNNEST($2::bigint[]) AS u(id) \
             CROSS JOIN LATERAL (SELECT keyframe_id, camera, keypoints FROM keyframes \
             WHERE map_id = $1 AND keyframe_id >= u.id AND keyframe_id <= u.id \
             ORDER BY keyframe_id LIMIT 1) AS k",
        ),
        FeatureSet::KeypointsAndDescriptors => Some(
            "SELECT k.keyframe_id, k.camera, k.keypoints, k.descriptors \
             FROM UNNEST($2::bigint[]) AS u(id) CROSS JOIN LATERAL (SELECT keyframe_id, camera, \
             keypoints, descriptors FROM keyframes WHERE map_id = $1 AND keyframe_id >= u.id \
             AND keyframe_id <= u.id ORDER BY keyframe_id LIMIT 1) AS k",
        ),
    };
    for page in meta.chunks(PAGE) {
        let mut loaded: HashMap<i64, Features> = HashMap::new();
        if let Some(sql) = sql {
            let ids: Vec<i64> = page.iter().map(|r| r.get::<i64, _>(0)).collect();
            let rows = sqlx::query(sql).bind(map.0).bind(&ids).fetch_all(&mut *conn).await?;
            for r in rows {
                let descriptors = if features == FeatureSet::KeypointsAndDescriptors {
                    codec::descriptors_from_blob(r.get::<&[u8], _>(3))?
                } else {
                    Vec::new()
                };
                loaded.insert(
                    r.get(0),
                    Features {
                        camera: codec::camera_from_blob(r.get::<&[u8], _>(1))?,
                        keypoints: codec::keypoints_from_blob(r.get::<&[u8], _>(2))?,
                        descriptors,
                    },
                );
            }
        }
        for r in page {
            let id: i64 = r.get(0);
            let pose = codec::pose_from_blob(r.get::<&[u8], _>(2))?;
            let record = KeyframeRecord {
                id: id as u64,
                session: frame.session,
                timestamp: r.get(1),
                pose: frame.map_from_session.map_or(pose, |f| f * pose),
                in_map_frame: frame.map_from_session.is_some(),
                experience: r.get::<Option<i64>, _>(3).map(|e| e as u64),
                features: loaded.remove(&id),
            };
            if !sink.item(Item::Keyframe(record)).await {
                return Ok(false);
            }
        }
    }
    Ok(true)
}

/// A page of keyframes (id order, keyset on the primary key) after `after`, with the columns
/// the point passes need.
async fn point_page(
    conn: &mut PgConnection,
    map: MapId,
    after: i64,
    full: bool,
) -> StoreResult<Vec<PgRow>> {
    let sql = if full {
        "SELECT keyframe_id, session_id, observations, depth, pose, camera, keypoints, \
         experience_id FROM keyframes WHERE map_id = $1 AND keyframe_id > $2 \
         ORDER BY keyframe_id LIMIT $3"
    } else {
        "SELECT keyframe_id, session_id, observations, depth FROM keyframes \
         WHERE map_id = $1 AND keyframe_id > $2 ORDER BY keyframe_id LIMIT $3"
    };
    Ok(sqlx::query(sql).bind(map.0).bind(after).bind(PAGE as i64).fetch_all(&mut *conn).await?)
}

fn depth_of(row: &PgRow, n: usize) -> StoreResult<Vec<Option<f32>>> {
    Ok(match row.get::<Option<&[u8]>, _>(3) {
        Some(b) => codec::depth_from_blob(b)?,
        None => vec![None; n],
    })
}

/// Map points, each once (at the first keyframe in id order that observes it), and depth
/// points, of the keyframes of sessions in the map frame: a counting pass, then the points.
async fn points(
    conn: &mut PgConnection,
    map: MapId,
    sessions: &[SessionFrame],
    sink: &mut dyn ExportSink,
) -> StoreResult<bool> {
    let (mut seen, mut count, mut after) = (Seen::default(), 0u64, 0i64);
    loop {
        let rows = point_page(conn, map, after, false).await?;
        let Some(last) = rows.last() else { break };
        after = last.get(0);
        for r in &rows {
            if frame_of(sessions, r.get(1)).is_none() {
                continue;
            }
            let obs = codec::observations_from_blob(r.get::<&[u8], _>(2))?;
            let depth = depth_of(r, obs.len())?;
            for (o, d) in obs.iter().zip(&depth) {
                match o {
                    Some(p) => count += u64::from(seen.insert(*p)),
                    None => count += u64::from(d.is_some()),
                }
            }
        }
    }
    if !sink.item(Item::PointCount(count)).await {
        return Ok(false);
    }
    let (mut seen, mut after, mut sent) = (Seen::default(), 0i64, 0u64);
    let mut out: Vec<PointRecord> = Vec::new();
    loop {
        let rows = point_page(conn, map, after, true).await?;
        let Some(last) = rows.last() else { break };
        after = last.get(0);
        // New landmark ids of this page with their first observer's frame and experience.
        let mut fresh: Vec<(u32, Pose, Option<u64>)> = Vec::new();
        for r in &rows {
            let Some(frame) = frame_of(sessions, r.get(1)) else { continue };
            let experience = r.get::<Option<i64>, _>(7).map(|e| e as u64);
            let obs = codec::observations_from_blob(r.get::<&[u8], _>(2))?;
            let depth = depth_of(r, obs.len())?;
            let pose = frame * codec::pose_from_blob(r.get::<&[u8], _>(4))?;
            let camera = codec::camera_from_blob(r.get::<&[u8], _>(5))?;
            let keypoints = codec::keypoints_from_blob(r.get::<&[u8], _>(6))?;
            let session = r.get::<i64, _>(1) as u64;
            for (i, (o, d)) in obs.iter().zip(&depth).enumerate() {
                match (o, d, keypoints.get(i)) {
                    (Some(p), _, _) => {
                        if seen.insert(*p) {
                            fresh.push((*p, frame, experience));
                        }
                    }
                    (None, Some(z), Some(k)) => {
                        let p = pose
                            * camera.back_project(f64::from(k.x), f64::from(k.y), f64::from(*z));
                        out.push(PointRecord { position: [p.x, p.y, p.z], session, experience });
                    }
                    (None, Some(_), None) => {
                        return Err(StoreError::Backend(format!(
                            "keyframe {} has depth without a keypoint",
                            r.get::<i64, _>(0)
                        )));
                    }
                    (None, None, _) => {}
                }
            }
        }
        for chunk in fresh.chunks(super::ROWS_PER_STATEMENT) {
            // Sorted: the probes walk the index in order.
            let mut ids: Vec<i64> = chunk.iter().map(|(p, _, _)| i64::from(*p)).collect();
            ids.sort_unstable();
            let rows = sqlx::query(
                "SELECT p.point_id, p.session_id, p.position FROM UNNEST($2::bigint[]) AS u(id) \
                 CROSS JOIN LATERAL (SELECT point_id, session_id, position FROM map_points \
                 WHERE map_id = $1 AND point_id = u.id LIMIT 1) AS p",
            )
            .bind(map.0)
            .bind(&ids)
            .fetch_all(&mut *conn)
            .await?;
            let mut found: HashMap<u32, (i64, [f64; 3])> = HashMap::with_capacity(rows.len());
            for r in rows {
                let position = codec::position_from_blob(r.get::<&[u8], _>(2))?;
                found.insert(r.get::<i64, _>(0) as u32, (r.get(1), position));
            }
            for (id, observer_frame, experience) in chunk {
                let Some((session, position)) = found.get(id) else {
                    return Err(StoreError::Backend(format!(
                        "map point {id} is observed but missing"
                    )));
                };
                let frame = frame_of(sessions, *session).unwrap_or(*observer_frame);
                let p = frame * nalgebra::Point3::from(*position);
                out.push(PointRecord {
                    position: [p.x, p.y, p.z],
                    session: *session as u64,
                    experience: *experience,
                });
            }
        }
        if out.len() >= POINTS_PER_ITEM {
            sent += out.len() as u64;
            if !sink.item(Item::Points(std::mem::take(&mut out))).await {
                return Ok(false);
            }
        }
    }
    sent += out.len() as u64;
    if sent != count {
        return Err(StoreError::Backend(format!("counted {count} points but read {sent}")));
    }
    Ok(out.is_empty() || sink.item(Item::Points(out)).await)
}

async fn places(
    conn: &mut PgConnection,
    map: MapId,
    cell_size: f64,
    sink: &mut dyn ExportSink,
) -> StoreResult<bool> {
    let rows = sqlx::query(
        "SELECT p.place_id, p.cell_x, p.cell_y, p.heading_bin, p.visits, \
         (SELECT COUNT(*) FROM experiences e WHERE e.map_id = p.map_id \
          AND e.place_id = p.place_id) FROM places p WHERE p.map_id = $1 ORDER BY p.place_id",
    )
    .bind(map.0)
    .fetch_all(&mut *conn)
    .await?;
    for r in rows {
        let (cell_x, cell_y): (i64, i64) = (r.get(1), r.get(2));
        let place = PlaceRecord {
            id: r.get::<i64, _>(0) as u64,
            cell_x,
            cell_y,
            heading_bin: r.get(3),
            centre: [(cell_x as f64 + 0.5) * cell_size, (cell_y as f64 + 0.5) * cell_size],
            visits: r.get::<i64, _>(4).max(0) as u64,
            experiences: r.get::<i64, _>(5).max(0) as u64,
        };
        if !sink.item(Item::Place(place)).await {
            return Ok(false);
        }
    }
    Ok(true)
}

#[async_trait]
impl ExportStore for PostgresStore {
    async fn export_scan(
        &self,
        map: MapId,
        scan: Scan,
        cell_size: f64,
        sink: &mut dyn ExportSink,
    ) -> StoreResult<()> {
        // One snapshot (taken at the first statement) for every read below; never writes.
        let mut tx =
            self.pool.begin_with("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY").await?;
        let found: Option<i64> = sqlx::query_scalar("SELECT map_id FROM maps WHERE map_id = $1")
            .bind(map.0)
            .fetch_optional(&mut *tx)
            .await?;
        if found.is_none() {
            return Err(StoreError::NotFound { what: "map" });
        }
        let rows = sqlx::query(
            "SELECT session_id, map_from_session FROM sessions WHERE map_id = $1 \
             ORDER BY session_id",
        )
        .bind(map.0)
        .fetch_all(&mut *tx)
        .await?;
        let mut sessions = Vec::with_capacity(rows.len());
        for r in rows {
            let frame: Option<Vec<u8>> = r.get(1);
            sessions.push(SessionFrame {
                session: r.get::<i64, _>(0) as u64,
                map_from_session: frame.as_deref().map(codec::pose_from_blob).transpose()?,
            });
        }
        let exported: Vec<SessionFrame> = match scan.session {
            Some(s) => {
                let one: Vec<SessionFrame> =
                    sessions.iter().filter(|f| f.session == s).cloned().collect();
                if one.is_empty() {
                    return Err(StoreError::NotFound { what: "session" });
                }
                one
            }
            None => sessions.iter().filter(|f| f.map_from_session.is_some()).cloned().collect(),
        };
        if !sink.item(Item::Sessions(exported.clone())).await {
            return Ok(());
        }
        if scan.keyframes {
            for frame in &exported {
                if !keyframes_of_session(&mut tx, map, frame, scan.features, sink).await? {
                    return Ok(());
                }
            }
        }
        if scan.points && !points(&mut tx, map, &sessions, sink).await? {
            return Ok(());
        }
        if scan.places && !places(&mut tx, map, cell_size, sink).await? {
            return Ok(());
        }
        tx.rollback().await?;
        Ok(())
    }

    fn snapshot_supported(&self) -> bool {
        false
    }

    async fn snapshot(&self) -> StoreResult<tempfile::NamedTempFile> {
        // The backup route checks `snapshot_supported` first; a direct caller gets its refusal.
        Err(StoreError::Conflict {
            code: "backup_unsupported",
            message: "a PostgreSQL store is backed up with pg_dump or the cluster's continuous \
                      backups, not through lifemap"
                .to_owned(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::{Descriptor, Keypoint};
    use crate::geometry::Camera;
    use crate::model::{NewBatch, NewKeyframe, PointSource};
    use crate::store::prelude::*;

    fn camera() -> Camera {
        Camera::pinhole(500.0, 500.0, 320.0, 240.0, 640, 480)
    }

    /// Keyframes `first..first + n` a metre apart along x, their timestamps falling as ids rise.
    /// Keypoint 0 observes landmark `i % 200` (shared across pages), keypoint 1 has depth 2 m
    /// and keypoint 2 observes nothing.
    fn batch(prefix: &str, first: usize, n: usize) -> NewBatch {
        let mut b = NewBatch::default();
        for i in first..first + n {
            let x = i as f64;
            let landmark = (i % 200) as u64;
            b.keyframes.push(NewKeyframe {
                client_id: format!("{prefix}-{i}"),
                timestamp: 1_000.0 - x,
                pose: Pose::translation(x, 0.0, 0.0),
                camera: camera(),
                keypoints: vec![Keypoint { x: 320.0, y: 240.0, octave: 0, angle: 0.0 }; 3],
                descriptors: vec![Descriptor([i as u8; 32]); 3],
                points: vec![
                    PointSource::Landmark(landmark),
                    PointSource::Depth(2.0),
                    PointSource::None,
                ],
                bow: None,
                place: None,
            });
            if !b.points.iter().any(|(l, _)| *l == landmark) {
                b.points.push((landmark, [landmark as f64, 1.0, 5.0]));
            }
        }
        b
    }

    /// Collects items; says stop after `limit` of them.
    struct Collect {
        items: Vec<Item>,
        limit: usize,
    }

    #[async_trait]
    impl ExportSink for Collect {
        async fn item(&mut self, item: Item) -> bool {
            self.items.push(item);
            self.items.len() < self.limit
        }
    }

    async fn scan(store: &PostgresStore, map: MapId, scan: Scan, limit: usize) -> Vec<Item> {
        let mut sink = Collect { items: Vec::new(), limit };
        store.export_scan(map, scan, 2.0, &mut sink).await.expect("scan");
        sink.items
    }

    #[tokio::test]
    async fn a_scan_pages_through_keyframes_points_and_places() {
        let Some(store) = crate::store::postgres::testing::fresh_store("export").await else {
            return;
        };
        let map = store.create_map("m").await.expect("map").id;
        let s1 = store.create_session(map, "r", None, false).await.expect("s1").id;
        let s2 = store.create_session(map, "r", None, false).await.expect("s2").id;
        // 300 keyframes (more than two pages), then a session outside the map frame.
        store.insert_keyframes(map, s1, batch("a", 0, 150)).await.expect("batch 1");
        store.insert_keyframes(map, s1, batch("a", 150, 150)).await.expect("batch 2");
        store.insert_keyframes(map, s2, batch("b", 0, 5)).await.expect("batch 3");
        sqlx::query(
            "INSERT INTO places (map_id, place_id, cell_x, cell_y, heading_bin, visits) \
             VALUES ($1, 1, 3, -2, 5, 7)",
        )
        .bind(map.0)
        .execute(store.pool())
        .await
        .expect("place");
        sqlx::query(
            "INSERT INTO experiences (map_id, experience_id, place_id, keyframe_id, session_id, \
             created_at) VALUES ($1, 1, 1, 1, $2, 0), ($1, 2, 1, 2, $2, 0)",
        )
        .bind(map.0)
        .bind(s1.0)
        .execute(store.pool())
        .await
        .expect("experiences");

        let all = Scan {
            session: None,
            keyframes: true,
            features: FeatureSet::KeypointsAndDescriptors,
            points: true,
            places: true,
        };
        let items = scan(&store, map, all, usize::MAX).await;
        let Some(Item::Sessions(sessions)) = items.first() else { panic!("sessions first") };
        assert_eq!(sessions.iter().map(|s| s.session).collect::<Vec<_>>(), [s1.0 as u64]);
        let keyframes: Vec<&KeyframeRecord> = items
            .iter()
            .filter_map(|i| if let Item::Keyframe(k) = i { Some(k) } else { None })
            .collect();
        assert_eq!(keyframes.len(), 300);
        // Timestamp order: the ids fall.
        assert!(keyframes.windows(2).all(|w| w[0].timestamp < w[1].timestamp));
        assert!(keyframes.iter().all(|k| k.in_map_frame && k.session == s1.0 as u64));
        let last = keyframes[299];
        assert_eq!(last.pose.translation.vector.x, 0.0);
        let features = last.features.as_ref().expect("features");
        assert_eq!((features.keypoints.len(), features.descriptors.len()), (3, 3));
        assert_eq!(features.camera, camera());

        let count = items.iter().find_map(|i| match i {
            Item::PointCount(n) => Some(*n),
            _ => None,
        });
        let points: Vec<PointRecord> = items
            .iter()
            .filter_map(|i| if let Item::Points(p) = i { Some(p.clone()) } else { None })
            .flatten()
            .collect();
        // 200 landmarks once each and one depth point per keyframe of the map-frame session.
        assert_eq!(count, Some(500));
        assert_eq!(points.len(), 500);
        let depth = points.iter().filter(|p| p.position[2] == 2.0).count();
        assert_eq!(depth, 300);
        let mut landmarks: Vec<i64> =
            points.iter().filter(|p| p.position[2] == 5.0).map(|p| p.position[0] as i64).collect();
        landmarks.sort_unstable();
        assert_eq!(landmarks, (0..200).collect::<Vec<i64>>());
        // The depth point of keyframe x lies 2 m ahead of its camera at (x, 0, 0).
        assert!(points.iter().any(|p| p.position == [7.0, 0.0, 2.0]));

        let places: Vec<&PlaceRecord> = items
            .iter()
            .filter_map(|i| if let Item::Place(p) = i { Some(p) } else { None })
            .collect();
        assert_eq!(places.len(), 1);
        let p = places[0];
        assert_eq!((p.id, p.cell_x, p.cell_y, p.heading_bin), (1, 3, -2, 5));
        assert_eq!((p.visits, p.experiences, p.centre), (7, 2, [7.0, -3.0]));
        assert!(matches!(items.last(), Some(Item::Place(_))));

        // One session, outside the map frame: its own poses, no features.
        let one = Scan { session: Some(s2.0 as u64), keyframes: true, ..Scan::default() };
        let items = scan(&store, map, one, usize::MAX).await;
        assert_eq!(items.len(), 6);
        assert!(items[1..].iter().all(|i| matches!(i,
            Item::Keyframe(k) if !k.in_map_frame && k.features.is_none()
                && k.session == s2.0 as u64)));

        // A sink that stops ends the scan without an error.
        assert_eq!(scan(&store, map, all, 3).await.len(), 3);
    }

    /// Uploads a batch through `store` on the first item, then collects.
    struct UploadMidway<'a> {
        store: &'a PostgresStore,
        map: MapId,
        session: crate::model::SessionId,
        items: Vec<Item>,
    }

    #[async_trait]
    impl ExportSink for UploadMidway<'_> {
        async fn item(&mut self, item: Item) -> bool {
            if self.items.is_empty() {
                let upload =
                    self.store.insert_keyframes(self.map, self.session, batch("late", 500, 4));
                upload.await.expect("upload during the scan");
            }
            self.items.push(item);
            true
        }
    }

    #[tokio::test]
    async fn a_scan_reads_one_snapshot_while_uploads_commit() {
        let Some(store) = crate::store::postgres::testing::fresh_store("export").await else {
            return;
        };
        let map = store.create_map("m").await.expect("map").id;
        let session = store.create_session(map, "r", None, false).await.expect("s").id;
        store.insert_keyframes(map, session, batch("a", 0, 3)).await.expect("batch");
        let all = Scan { keyframes: true, points: true, ..Scan::default() };
        let mut sink = UploadMidway { store: &store, map, session, items: Vec::new() };
        store.export_scan(map, all, 1.0, &mut sink).await.expect("scan");
        let keyframes = sink.items.iter().filter(|i| matches!(i, Item::Keyframe(_))).count();
        assert_eq!(keyframes, 3, "the upload committed after the snapshot is not seen");
        assert!(sink.items.contains(&Item::PointCount(6)));
        let after = scan(&store, map, all, usize::MAX).await;
        assert_eq!(after.iter().filter(|i| matches!(i, Item::Keyframe(_))).count(), 7);
    }

    #[tokio::test]
    async fn unknown_maps_and_sessions_fail_before_any_item_and_backups_are_refused() {
        let Some(store) = crate::store::postgres::testing::fresh_store("export").await else {
            return;
        };
        let map = store.create_map("m").await.expect("map").id;
        let mut sink = Collect { items: Vec::new(), limit: usize::MAX };
        let unknown_map = store.export_scan(MapId(999), Scan::default(), 1.0, &mut sink).await;
        assert!(matches!(unknown_map, Err(StoreError::NotFound { what: "map" })));
        let one = Scan { session: Some(9), ..Scan::default() };
        let unknown_session = store.export_scan(map, one, 1.0, &mut sink).await;
        assert!(matches!(unknown_session, Err(StoreError::NotFound { what: "session" })));
        assert!(sink.items.is_empty());
        // An empty map: no sessions, no points.
        let all = Scan { points: true, places: true, keyframes: true, ..Scan::default() };
        let items = scan(&store, map, all, usize::MAX).await;
        assert_eq!(items, [Item::Sessions(Vec::new()), Item::PointCount(0)]);

        assert!(!store.exports().snapshot_supported());
        assert!(matches!(
            store.exports().snapshot().await,
            Err(StoreError::Conflict { code: "backup_unsupported", .. })
        ));
    }
}
