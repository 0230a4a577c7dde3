//! `LifelongStore` for PostgreSQL: places, experiences, the cull, relocalization attempts and
//! the lifelong statistics.

use super::*;
use crate::store::LifelongStore;

#[async_trait]
impl LifelongStore for PostgresStore {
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
        let mut tx = self.begin_write(map).await?;
        Self::require_map(&mut tx, map).await?;
        let plan = lifelong::cull(&mut tx, map, candidates.as_deref(), policy, dry_run).await?;
        if dry_run {
            tx.rollback().await?;
        } else {
            if !plan.remove.is_empty() {
                record_change(&mut tx, &self.node, map, Change::Culled(&plan.remove)).await?;
            }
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
        let mut tx = self.begin_write(map).await?;
        Self::require_map(&mut tx, map).await?;
        // The attempt id is the map's next one, allocated under the map's write lock.
        sqlx::query(
            "INSERT INTO reloc_attempts (map_id, attempt_id, at, session_id, status, keyframe_id, \
             region_x, region_y, inliers, correspondences, latency_us, map_keyframes) \
             SELECT $1, COALESCE(MAX(attempt_id), 0) + 1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11 \
             FROM reloc_attempts WHERE map_id = $1",
        )
        .bind(map.0)
        .bind(now())
        .bind(a.session.map(|s| s.0))
        .bind(&a.status)
        .bind(a.keyframe.map(|k| k.0))
        .bind(a.region.map(|r| r.0))
        .bind(a.region.map(|r| r.1))
        .bind(saturating_i64(a.inliers))
        .bind(saturating_i64(a.correspondences))
        .bind(saturating_i64(a.latency_us))
        .bind(saturating_i64(a.map_keyframes))
        .execute(&mut *tx)
        .await?;
        let mut anchored = false;
        if let (Some(session), Some(fix)) = (a.session, a.fix.as_ref()) {
            // Only a session with no frame and no keyframes yet: its keyframes' poses would
            // otherwise be in a frame this fix says nothing about.
            anchored = sqlx::query(
                "UPDATE sessions SET map_from_session = $1 WHERE map_id = $2 AND session_id = $3 \
                 AND map_from_session IS NULL AND state = 'open' AND NOT EXISTS \
                 (SELECT 1 FROM keyframes k WHERE k.map_id = $2 AND k.session_id = $3)",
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

fn saturating_i64(n: u64) -> i64 {
    i64::try_from(n).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    use super::lifelong::test_support::{batch, changes, keyframe, rows, snapshot, textbook};
    use crate::geometry::Pose;
    use crate::lifelong::{CullDecision, CullPolicy, ExperienceId, KeepReason, PlaceKey};
    use crate::model::{
        ExperienceSlot, KeyframeId, MapId, PlaceAssignment, RelocAttempt, SessionId,
    };
    use crate::store::prelude::*;
    use crate::store::{MergeWrite, PostgresStore, StoreError};

    const PLACE: PlaceKey = PlaceKey { cell_x: 2, cell_y: -1, heading_bin: 3 };

    async fn textbook_map(store: &PostgresStore, name: &str) -> (MapId, SessionId) {
        let map = store.create_map(name).await.expect("map").id;
        let session = store.create_session(map, "robot", None, false).await.expect("session").id;
        sqlx::query(
            "INSERT INTO vocabularies (map_id, vocabulary_id, k, levels, words, source, active, \
             created_at, tree) VALUES ($1, 1, 10, 2, 100, 'imported', 1, 0, '\\x00')",
        )
        .bind(map.0)
        .execute(store.pool())
        .await
        .expect("vocabulary");
        (map, session)
    }

    fn unplaced() -> CullPolicy {
        CullPolicy { cull_unplaced: true, ..CullPolicy::default() }
    }

    #[tokio::test]
    async fn a_cull_plans_alike_dry_or_applied_and_keeps_the_counts_exact() {
        let Some(store) = crate::store::postgres::testing::fresh_store("places").await else {
            return;
        };
        let (map, session) = textbook_map(&store, "textbook").await;
        let mut b = textbook();
        // KF2 and KF3 witness one experience, which KF2 (the first) represents.
        for i in [2, 3] {
            b.keyframes[i].place =
                Some(PlaceAssignment { place: PLACE, experience: ExperienceSlot::New(0) });
        }
        let ids = store.insert_keyframes(map, session, b.clone()).await.expect("insert").accepted;
        assert_eq!(ids.len(), 6);
        assert!(store.observer_audit(map).await.expect("audit").is_empty());

        let before = snapshot(&store, map).await;
        let dry = store.cull(map, Some(ids.clone()), &unplaced(), true).await.expect("dry run");
        assert_eq!(dry.remove, vec![ids[2]]);
        assert_eq!(snapshot(&store, map).await, before, "a dry run stores nothing");

        let done = store.cull(map, Some(ids.clone()), &unplaced(), false).await.expect("cull");
        assert_eq!(done, dry, "the plan is the same applied or not");
        assert!(store.observer_audit(map).await.expect("audit").is_empty());
        assert_eq!(rows(&store, "keyframes", map).await, 5);
        assert_eq!(rows(&store, "map_points", map).await, 13, "every point keeps an observer");
        assert_eq!(rows(&store, "bow_vectors", map).await, 5);
        assert_eq!(rows(&store, "postings", map).await, 10);
        let gone: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM postings WHERE map_id = $1 AND keyframe_id = $2",
        )
        .bind(map.0)
        .bind(ids[2].0)
        .fetch_one(store.pool())
        .await
        .expect("postings");
        assert_eq!(gone, 0);
        let observers: i64 = sqlx::query_scalar(
            "SELECT observers FROM map_points WHERE map_id = $1 AND local_id = 3",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("point 3");
        assert_eq!(observers, 3);
        // The experience's representative moved to its remaining witness.
        let representative: i64 = sqlx::query_scalar(
            "SELECT keyframe_id FROM experiences WHERE map_id = $1 AND experience_id = 1",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("experience");
        assert_eq!(representative, ids[3].0);
        let growth: i64 = sqlx::query_scalar(
            "SELECT keyframes FROM map_growth WHERE map_id = $1 ORDER BY sample_id DESC LIMIT 1",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("growth");
        assert_eq!(growth, 5);
        assert_eq!(changes(&store, map).await, vec!["keyframes", "culled"]);

        // A retry of the batch stores nothing: the culled keyframe is remembered.
        let retry = store.insert_keyframes(map, session, b).await.expect("retry");
        assert!(retry.accepted.is_empty());
        assert_eq!(retry.duplicates.len(), 6);
        // KF3 is now the experience's last witness; a second pass removes nothing, logs nothing.
        let again = store.cull(map, None, &unplaced(), false).await.expect("again");
        assert!(again.remove.is_empty());
        assert_eq!(changes(&store, map).await, vec!["keyframes", "culled"]);
        assert!(store.observer_audit(map).await.expect("audit").is_empty());
        super::lifelong::test_support::assert_sizes_match_rows(&store, map).await;
        // Unknown candidates are skipped.
        let none = store.cull(map, Some(vec![KeyframeId(999)]), &unplaced(), false).await;
        assert!(none.expect("unknown candidate").report.is_empty());
    }

    #[tokio::test]
    async fn the_last_witness_stays_and_bad_policies_are_refused() {
        let Some(store) = crate::store::postgres::testing::fresh_store("places").await else {
            return;
        };
        let (map, session) = textbook_map(&store, "witness").await;
        let mut b = textbook();
        b.keyframes[2].place =
            Some(PlaceAssignment { place: PLACE, experience: ExperienceSlot::New(0) });
        let ids = store.insert_keyframes(map, session, b).await.expect("insert").accepted;
        let before = snapshot(&store, map).await;
        let plan = store.cull(map, None, &unplaced(), false).await.expect("cull");
        assert!(plan.remove.is_empty());
        let kf2 = plan.report.iter().find(|v| v.keyframe == ids[2]).expect("verdict");
        assert_eq!(kf2.decision, CullDecision::Keep(KeepReason::LastWitness));
        assert_eq!(snapshot(&store, map).await, before);

        for policy in [
            CullPolicy { min_point_observers: 2, ..unplaced() },
            CullPolicy { redundancy_threshold: 0.0, ..unplaced() },
        ] {
            let err = store.cull(map, None, &policy, false).await.expect_err("refused");
            assert!(matches!(err, StoreError::Invalid { code: "invalid_settings", .. }), "{err}");
        }
        assert_eq!(snapshot(&store, map).await, before);
        let err = store.cull(MapId(999), None, &unplaced(), false).await.expect_err("no map");
        assert!(matches!(err, StoreError::NotFound { what: "map" }), "{err}");
    }

    fn attempt(session: Option<SessionId>, status: &str, fix: Option<Pose>) -> RelocAttempt {
        RelocAttempt {
            session,
            status: status.into(),
            keyframe: Some(KeyframeId(1)),
            region: Some((1, -2)),
            inliers: 40,
            correspondences: 90,
            latency_us: 2500,
            map_keyframes: 10,
            fix,
        }
    }

    #[tokio::test]
    async fn attempts_get_per_map_ids_and_anchor_a_fresh_session_once() {
        let Some(store) = crate::store::postgres::testing::fresh_store("places").await else {
            return;
        };
        let map = store.create_map("reloc").await.expect("map").id;
        let other = store.create_map("other").await.expect("map").id;
        store.create_session(map, "first", None, false).await.expect("first session");
        let booted = store.create_session(map, "booted", None, false).await.expect("session").id;
        let fix = Pose::translation(4.0, 5.0, 6.0);
        assert!(
            store
                .log_reloc_attempt(map, &attempt(Some(booted), "localized", Some(fix)))
                .await
                .expect("log")
        );
        assert!(
            !store
                .log_reloc_attempt(map, &attempt(Some(booted), "localized", Some(fix)))
                .await
                .expect("log"),
            "a session is anchored once"
        );
        assert!(
            !store
                .log_reloc_attempt(map, &attempt(None, "not_localized", None))
                .await
                .expect("log")
        );
        assert!(
            !store.log_reloc_attempt(other, &attempt(None, "localized", None)).await.expect("log")
        );
        let frame = store.get_session(map, booted).await.expect("session").map_from_session;
        assert_eq!(frame.map(|p| p.translation.vector), Some(fix.translation.vector));
        let ids = |m: MapId| {
            sqlx::query_scalar::<_, i64>(
                "SELECT attempt_id FROM reloc_attempts WHERE map_id = $1 ORDER BY attempt_id",
            )
            .bind(m.0)
            .fetch_all(store.pool())
        };
        assert_eq!(ids(map).await.expect("ids"), vec![1, 2, 3]);
        assert_eq!(ids(other).await.expect("ids"), vec![1]);

        let stats = store.lifelong_stats(map).await.expect("stats");
        assert_eq!(
            stats.attempts_by_status,
            vec![("localized".to_string(), 2), ("not_localized".to_string(), 1)]
        );
        assert_eq!(stats.regions.len(), 1);
        assert_eq!((stats.regions[0].cell_x, stats.regions[0].cell_y), (1, -2));
        assert_eq!((stats.regions[0].attempts, stats.regions[0].localized), (3, 2));
        assert_eq!(stats.cost_samples, vec![(10, 2500.0 * 1e-6); 3]);
        assert!(stats.database_bytes > 0);
        let err = store.log_reloc_attempt(MapId(999), &attempt(None, "localized", None)).await;
        assert!(matches!(err, Err(StoreError::NotFound { what: "map" })), "{err:?}");
    }

    #[tokio::test]
    async fn a_merge_writes_back_poses_positions_frames_and_places() {
        let Some(store) = crate::store::postgres::testing::fresh_store("places").await else {
            return;
        };
        let map = store.create_map("merge").await.expect("map").id;
        store.create_session(map, "first", None, false).await.expect("first session");
        let second = store.create_session(map, "second", None, false).await.expect("session").id;
        let out = store
            .insert_keyframes(map, second, batch(vec![keyframe("a", &[1, 2]), keyframe("b", &[2])]))
            .await
            .expect("insert");
        let (a, b) = (out.accepted[0], out.accepted[1]);
        let pose_of = |k: KeyframeId| {
            sqlx::query_scalar::<_, Vec<u8>>(
                "SELECT pose FROM keyframes WHERE map_id = $1 AND keyframe_id = $2",
            )
            .bind(map.0)
            .bind(k.0)
            .fetch_one(store.pool())
        };
        let original = pose_of(a).await.expect("pose");

        // An unknown session refuses the whole write-back.
        let moved = Pose::translation(7.0, 7.0, 7.0);
        let bad = MergeWrite {
            frames: vec![(SessionId(77), Pose::identity())],
            keyframes: vec![(a, moved)],
            ..MergeWrite::default()
        };
        let err = store.apply_merge(map, &bad).await.expect_err("unknown session");
        assert!(matches!(err, StoreError::NotFound { what: "session" }), "{err}");
        assert_eq!(pose_of(a).await.expect("pose"), original);

        let frame = Pose::translation(10.0, 0.0, 0.0);
        let point: u32 = out.observed[0][0];
        let write = MergeWrite {
            frames: vec![(second, Pose::identity()), (second, frame)],
            merged: vec![second],
            keyframes: vec![(a, moved), (b, moved), (KeyframeId(999), moved)],
            points: vec![(point, [9.0, 8.0, 7.0])],
            places: vec![(a, second, PLACE), (b, second, PLACE)],
            job: None,
        };
        store.apply_merge(map, &write).await.expect("merge");
        assert_eq!(pose_of(a).await.expect("pose"), crate::codec::pose_to_blob(&moved));
        assert_eq!(pose_of(b).await.expect("pose"), crate::codec::pose_to_blob(&moved));
        let position: Vec<u8> = sqlx::query_scalar(
            "SELECT position FROM map_points WHERE map_id = $1 AND point_id = $2",
        )
        .bind(map.0)
        .bind(i64::from(point))
        .fetch_one(store.pool())
        .await
        .expect("point");
        assert_eq!(position, crate::codec::position_to_blob(&[9.0, 8.0, 7.0]));
        let s = store.get_session(map, second).await.expect("session");
        assert_eq!(s.state, crate::model::SessionState::Merged);
        assert_eq!(
            s.map_from_session.map(|p| p.translation.vector),
            Some(frame.translation.vector),
            "the last frame given wins"
        );
        let exp = store.place_experiences(map, &PLACE).await.expect("experiences");
        assert_eq!(exp.len(), 1);
        assert_eq!((exp[0].id, exp[0].session), (ExperienceId(1), second));
        assert_eq!(exp[0].keyframes, vec![a, b]);
        assert_eq!(changes(&store, map).await, vec!["keyframes", "merged"]);
        assert!(store.observer_audit(map).await.expect("audit").is_empty());
        super::lifelong::test_support::assert_sizes_match_rows(&store, map).await;
        store.delete_map(map).await.expect("delete");
    }
}
