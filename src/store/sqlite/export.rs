//! [`ExportStore`] for SQLite: every scan is one deferred read transaction (a WAL snapshot that
//! never blocks the writer). Keyframe poses are read first (≈ 100 B per keyframe) to order them;
//! per-keypoint arrays are then read in pages of [`PAGE`] keyframes, and descriptors only for
//! the formats that write them.

use std::collections::HashMap;

use async_trait::async_trait;
use sqlx::{Row, SqliteConnection};

use super::{SqliteStore, json_ids};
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
    conn: &mut SqliteConnection,
    map: MapId,
    frame: &SessionFrame,
    features: FeatureSet,
    sink: &mut dyn ExportSink,
) -> StoreResult<bool> {
    let meta = sqlx::query(
        "SELECT keyframe_id, timestamp, pose, experience_id FROM keyframes \
         WHERE map_id = ? AND session_id = ? ORDER BY timestamp, keyframe_id",
    )
    .bind(map.0)
    .bind(frame.session as i64)
    .fetch_all(&mut *conn)
    .await?;
    let columns = match features {
        FeatureSet::None => None,
        FeatureSet::Keypoints => Some("keyframe_id, camera, keypoints"),
        FeatureSet::KeypointsAndDescriptors => Some("keyframe_id, camera, keypoints, descriptors"),
    };
    for page in meta.chunks(PAGE) {
        let mut loaded: HashMap<i64, Features> = HashMap::new();
        if let Some(columns) = columns {
            let sql = format!(
                "SELECT {columns} FROM keyframes WHERE map_id = ? \
                 AND keyframe_id IN (SELECT value FROM json_each(?))"
            );
            let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
                .bind(map.0)
                .bind(json_ids(page.iter().map(|r| r.get::<i64, _>(0))))
                .fetch_all(&mut *conn)
                .await?;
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

/// A page of keyframes (id order) after `after`, with the columns the point passes need.
async fn point_page(
    conn: &mut SqliteConnection,
    map: MapId,
    after: i64,
    full: bool,
) -> StoreResult<Vec<sqlx::sqlite::SqliteRow>> {
    let sql = if full {
        "SELECT keyframe_id, session_id, observations, depth, pose, camera, keypoints, \
         experience_id FROM keyframes WHERE map_id = ? AND keyframe_id > ? \
         ORDER BY keyframe_id LIMIT ?"
    } else {
        "SELECT keyframe_id, session_id, observations, depth FROM keyframes \
         WHERE map_id = ? AND keyframe_id > ? ORDER BY keyframe_id LIMIT ?"
    };
    Ok(sqlx::query(sql).bind(map.0).bind(after).bind(PAGE as i64).fetch_all(&mut *conn).await?)
}

fn depth_of(row: &sqlx::sqlite::SqliteRow, n: usize) -> StoreResult<Vec<Option<f32>>> {
    Ok(match row.get::<Option<&[u8]>, _>(3) {
        Some(b) => codec::depth_from_blob(b)?,
        None => vec![None; n],
    })
}

/// Map points, each once (at the first keyframe in id order that observes it), and depth
/// points, of the keyframes of sessions in the map frame: a counting pass, then the points.
async fn points(
    conn: &mut SqliteConnection,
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
        for chunk in fresh.chunks(super::JSON_ROWS_PER_STATEMENT) {
            let rows = sqlx::query(
                "SELECT point_id, session_id, position FROM map_points \
                 WHERE map_id = ? AND point_id IN (SELECT value FROM json_each(?))",
            )
            .bind(map.0)
            .bind(json_ids(chunk.iter().map(|(p, _, _)| i64::from(*p))))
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
    conn: &mut SqliteConnection,
    map: MapId,
    cell_size: f64,
    sink: &mut dyn ExportSink,
) -> StoreResult<bool> {
    let rows = sqlx::query(
        "SELECT p.place_id, p.cell_x, p.cell_y, p.heading_bin, p.visits, \
         (SELECT COUNT(*) FROM experiences e WHERE e.map_id = p.map_id \
          AND e.place_id = p.place_id) FROM places p WHERE p.map_id = ? ORDER BY p.place_id",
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
impl ExportStore for SqliteStore {
    async fn export_scan(
        &self,
        map: MapId,
        scan: Scan,
        cell_size: f64,
        sink: &mut dyn ExportSink,
    ) -> StoreResult<()> {
        // Deferred: the snapshot starts at the first read and holds for every statement below.
        let mut tx = self.pool.begin().await?;
        let found: Option<i64> = sqlx::query_scalar("SELECT map_id FROM maps WHERE map_id = ?")
            .bind(map.0)
            .fetch_optional(&mut *tx)
            .await?;
        if found.is_none() {
            return Err(StoreError::NotFound { what: "map" });
        }
        let rows = sqlx::query(
            "SELECT session_id, map_from_session FROM sessions WHERE map_id = ? \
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

    async fn snapshot(&self) -> StoreResult<tempfile::NamedTempFile> {
        let main: String =
            sqlx::query_scalar("SELECT file FROM pragma_database_list WHERE name = 'main'")
                .fetch_one(&self.pool)
                .await?;
        let dir = std::path::Path::new(&main)
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."));
        let file = tempfile::Builder::new()
            .prefix(".lifemap-backup-")
            .suffix(".db")
            .tempfile_in(dir)
            .map_err(|e| StoreError::Backend(format!("backup file in {}: {e}", dir.display())))?;
        let path = file
            .path()
            .to_str()
            .ok_or_else(|| StoreError::Backend("backup path is not UTF-8".into()))?
            .to_owned();
        // VACUUM INTO accepts an existing empty file; it reads one snapshot of the database.
        sqlx::query("VACUUM INTO ?").bind(path).execute(&self.pool).await?;
        Ok(file)
    }
}
