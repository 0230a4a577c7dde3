//! `DashboardStore` for SQLite: grouped reads over all maps, floor-plan rows, growth and attempts.

use std::collections::HashMap;

use async_trait::async_trait;
use sqlx::Row;

use super::{SqliteStore, job_from_row};
use crate::codec;
use crate::model::{JobInfo, MapId, SessionId};
use crate::store::dashboard::{
    AttemptSample, DashboardStore, MapSizes, MapSummary, PlanKeyframe, PlanSession,
    SessionGrowthSample,
};
use crate::store::{StoreError, StoreResult};

fn count(r: &sqlx::sqlite::SqliteRow, i: usize) -> u64 {
    r.get::<i64, _>(i).max(0) as u64
}

#[async_trait]
impl DashboardStore for SqliteStore {
    async fn map_sizes(&self) -> StoreResult<Vec<MapSizes>> {
        let mut sizes: Vec<MapSizes> = sqlx::query(
            "SELECT z.map_id, z.sessions, z.keyframes, z.keyframe_bytes, z.map_points, z.places, \
             z.experiences, (SELECT COALESCE(SUM(distance_m), 0.0) FROM sessions s \
             WHERE s.map_id = z.map_id) FROM map_sizes z ORDER BY z.map_id",
        )
        .fetch_all(&self.pool)
        .await?
        .iter()
        .map(|r| MapSizes {
            map: MapId(r.get(0)),
            sessions: count(r, 1),
            keyframes: count(r, 2),
            keyframe_bytes: count(r, 3),
            map_points: count(r, 4),
            places: count(r, 5),
            experiences: count(r, 6),
            distance_m: r.get(7),
            attempts: Vec::new(),
        })
        .collect();
        let at: HashMap<MapId, usize> = sizes.iter().enumerate().map(|(i, m)| (m.map, i)).collect();
        let rows = sqlx::query(
            "SELECT map_id, status, attempts FROM map_attempts WHERE attempts > 0 \
             ORDER BY map_id, status",
        )
        .fetch_all(&self.pool)
        .await?;
        for r in rows {
            if let Some(&i) = at.get(&MapId(r.get(0))) {
                sizes[i].attempts.push((r.get(1), count(&r, 2)));
            }
        }
        Ok(sizes)
    }

    async fn map_summaries(&self, now: f64) -> StoreResult<Vec<MapSummary>> {
        let names: HashMap<MapId, String> = sqlx::query("SELECT map_id, name FROM maps")
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(|r| (MapId(r.get(0)), r.get(1)))
            .collect();
        let mut maps: Vec<MapSummary> = Vec::new();
        for z in self.map_sizes().await? {
            let Some(name) = names.get(&z.map) else { continue };
            let mut m = MapSummary::new(z.map, name.clone());
            m.sessions = z.sessions;
            m.keyframes = z.keyframes;
            m.keyframe_bytes = z.keyframe_bytes;
            m.places = z.places;
            m.experiences = z.experiences;
            maps.push(m);
        }
        let at: HashMap<MapId, usize> = maps.iter().enumerate().map(|(i, m)| (m.map, i)).collect();
        let grouped = |sql: &'static str| sqlx::query(sql).fetch_all(&self.pool);
        for r in grouped(
            "SELECT m.map_id, (SELECT at FROM map_growth g WHERE g.map_id = m.map_id \
             ORDER BY sample_id DESC LIMIT 1) FROM maps m",
        )
        .await?
        {
            if let Some(&i) = at.get(&MapId(r.get(0))) {
                maps[i].last_upload = r.get(1);
            }
        }
        let rows = sqlx::query(
            "SELECT map_id, COUNT(*), COALESCE(SUM(status = 'localized'), 0), \
             COALESCE(SUM(at >= ?2), 0), COALESCE(SUM(at >= ?2 AND status = 'localized'), 0) \
             FROM reloc_attempts WHERE at >= ?1 GROUP BY map_id",
        )
        .bind(now - 86_400.0)
        .bind(now - 3_600.0)
        .fetch_all(&self.pool)
        .await?;
        for r in rows {
            if let Some(&i) = at.get(&MapId(r.get(0))) {
                maps[i].attempts_day = count(&r, 1);
                maps[i].localized_day = count(&r, 2);
                maps[i].attempts_hour = count(&r, 3);
                maps[i].localized_hour = count(&r, 4);
            }
        }
        Ok(maps)
    }

    async fn floor_plan(&self, map: MapId) -> StoreResult<(Vec<PlanSession>, Vec<PlanKeyframe>)> {
        if !self.map_exists(map).await? {
            return Err(StoreError::NotFound { what: "map" });
        }
        let sessions = sqlx::query(
            "SELECT session_id, robot, label, state, map_from_session, distance_m FROM sessions \
             WHERE map_id = ? ORDER BY session_id",
        )
        .bind(map.0)
        .fetch_all(&self.pool)
        .await?
        .iter()
        .map(|r| {
            Ok(PlanSession {
                session: SessionId(r.get(0)),
                robot: r.get(1),
                label: r.get(2),
                state: r.get(3),
                map_from_session: r
                    .get::<Option<&[u8]>, _>(4)
                    .map(codec::pose_from_blob)
                    .transpose()?,
                distance_m: r.get(5),
            })
        })
        .collect::<StoreResult<Vec<_>>>()?;
        let keyframes = sqlx::query(
            "SELECT session_id, pose, experience_id FROM keyframes WHERE map_id = ? \
             ORDER BY keyframe_id",
        )
        .bind(map.0)
        .fetch_all(&self.pool)
        .await?
        .iter()
        .map(|r| {
            let pose = codec::pose_from_blob(r.get::<&[u8], _>(1))?;
            let t = pose.translation.vector;
            Ok(PlanKeyframe {
                session: SessionId(r.get(0)),
                position: [t.x, t.y, t.z],
                experience: r.get(2),
            })
        })
        .collect::<StoreResult<Vec<_>>>()?;
        Ok((sessions, keyframes))
    }

    async fn session_growth(&self, map: MapId) -> StoreResult<Vec<SessionGrowthSample>> {
        let rows = sqlx::query(
            "SELECT session_id, session_distance_m, session_keyframes FROM map_growth \
             WHERE map_id = ? AND session_id IS NOT NULL ORDER BY sample_id",
        )
        .bind(map.0)
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .iter()
            .map(|r| SessionGrowthSample {
                session: SessionId(r.get(0)),
                distance_m: r.get::<Option<f64>, _>(1).unwrap_or(0.0),
                keyframes: r.get::<Option<i64>, _>(2).unwrap_or(0).max(0) as u64,
            })
            .collect())
    }

    async fn attempts_since(
        &self,
        map: MapId,
        since: f64,
        limit: u32,
    ) -> StoreResult<Vec<AttemptSample>> {
        let mut rows: Vec<AttemptSample> = sqlx::query(
            "SELECT at, status, latency_us FROM reloc_attempts WHERE map_id = ? AND at >= ? \
             ORDER BY at DESC LIMIT ?",
        )
        .bind(map.0)
        .bind(since)
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await?
        .iter()
        .map(|r| AttemptSample { at: r.get(0), status: r.get(1), latency_us: count(r, 2) })
        .collect();
        rows.reverse();
        Ok(rows)
    }

    async fn recent_jobs(&self, map: MapId, limit: u32) -> StoreResult<Vec<JobInfo>> {
        let rows = sqlx::query(
            "SELECT map_id, job_id, kind, state, progress, NULL, created_at, updated_at \
             FROM jobs WHERE map_id = ? ORDER BY job_id DESC LIMIT ?",
        )
        .bind(map.0)
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(job_from_row).collect()
    }
}
