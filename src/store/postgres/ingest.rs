//! `IngestStore` for PostgreSQL: upload batches: one transaction per batch (`store::plan` says
//! what it writes), its rows as one array per column.

use super::*;
use crate::model::{ExperienceSlot, NewKeyframe};
use crate::store::IngestStore;

/// Keyframes per `INSERT` (each row carries ~40 KB of BLOBs: bounds one statement's size).
const KEYFRAMES_PER_STATEMENT: usize = 256;

#[async_trait]
impl IngestStore for PostgresStore {
    async fn insert_keyframes(
        &self,
        map: MapId,
        session: SessionId,
        batch: NewBatch,
    ) -> StoreResult<BatchOutcome> {
        let mut tx = self.begin_write(map).await?;
        let (_, next_keyframe, next_point) = Self::require_map(&mut tx, map).await?;
        let state: Option<String> =
            sqlx::query_scalar("SELECT state FROM sessions WHERE map_id = $1 AND session_id = $2")
                .bind(map.0)
                .bind(session.0)
                .fetch_optional(&mut *tx)
                .await?;
        match state.as_deref() {
            None => return Err(StoreError::NotFound { what: "session" }),
            Some("open") => {}
            Some(other) => {
                return Err(StoreError::Conflict {
                    code: "session_not_open",
                    message: format!("session {session} is {other}: it accepts no keyframes"),
                });
            }
        }

        // Idempotency: client ids this session already stored, or had dropped or culled since,
        // are duplicates, not errors.
        let client_ids: Vec<&str> = (batch.keyframes.iter().map(|k| k.client_id.as_str()))
            .chain(batch.dropped.iter().map(|(c, _)| c.as_str()))
            .collect();
        let stored_ids = select_known_client_ids(&mut tx, map, session, &client_ids).await?;
        let (fresh, duplicates) = plan::split_duplicates(batch.keyframes, &stored_ids);
        // Landmarks resolve to the session's stored points or to points this batch positions.
        let wanted = plan::wanted_landmarks(&batch.points, &fresh);
        let existing = existing_local_points(&mut tx, map, session, &wanted).await?;
        let plan = BatchPlan::new(&fresh, &batch.points, existing, next_keyframe, next_point)?;
        let mut outcome = BatchOutcome {
            accepted: plan.keyframes.iter().map(|k| k.id).collect(),
            duplicates,
            moved_points: plan.moved_points.len(),
            ..BatchOutcome::default()
        };
        apply_points(&mut tx, map, session, &plan).await?;

        // Places and experiences the novelty gate assigned: a batch's new experiences are
        // created by their first stored keyframe (a duplicate retry creates none), with ids in
        // upload order.
        let at = now();
        let mut place_ids = lifelong::PlaceIds::default();
        place_ids
            .resolve(&mut tx, map, fresh.iter().filter_map(|k| k.place.map(|a| a.place)))
            .await?;
        let mut slot_of: HashMap<usize, usize> = HashMap::new();
        let mut to_create: Vec<(i64, KeyframeId, SessionId)> = Vec::new();
        for (kf, row) in fresh.iter().zip(&plan.keyframes) {
            if let Some(a) = kf.place
                && let ExperienceSlot::New(n) = a.experience
                && !slot_of.contains_key(&n)
            {
                slot_of.insert(n, to_create.len());
                to_create.push((place_ids.get(&a.place)?, row.id, session));
            }
        }
        let created = lifelong::create_experiences(&mut tx, map, &to_create, at).await?;
        let mut assigned: Vec<(Option<i64>, Option<i64>)> = Vec::with_capacity(fresh.len());
        for kf in &fresh {
            let Some(a) = kf.place else {
                assigned.push((None, None));
                continue;
            };
            let experience = match a.experience {
                ExperienceSlot::Existing(e) => e,
                ExperienceSlot::New(n) => {
                    slot_of.get(&n).and_then(|&i| created.get(i)).copied().ok_or_else(|| {
                        StoreError::Backend(format!("experience slot {n} not created"))
                    })?
                }
            };
            assigned.push((Some(place_ids.get(&a.place)?), Some(experience.0 as i64)));
        }
        outcome.novel_experiences = created.len() as u64;
        lifelong::record_visits(&mut tx, map, &batch.visits).await?;
        insert_keyframe_rows(&mut tx, map, session, &fresh, &plan, &assigned).await?;
        if let Some(vocabulary) = batch.vocabulary
            && vocabulary_is_active(&mut tx, map, vocabulary).await?
        {
            let rows: Vec<(KeyframeId, &[(u32, f32)])> = fresh
                .iter()
                .zip(&plan.keyframes)
                .filter_map(|(kf, row)| kf.bow.as_deref().map(|b| (row.id, b)))
                .collect();
            insert_bows(&mut tx, map, vocabulary, &rows).await?;
            outcome.indexed = rows.len() == fresh.len();
        }
        retire_client_ids(
            &mut tx,
            map,
            session,
            batch.dropped.iter().filter(|(c, _)| !stored_ids.contains(c)),
        )
        .await?;
        let travelled: Vec<[f64; 3]> = batch
            .travelled
            .iter()
            .filter(|(c, _)| !stored_ids.contains(c))
            .map(|(_, p)| *p)
            .collect();
        // A pure retry (nothing new stored, nothing driven) changes no session state.
        if !(travelled.is_empty() && fresh.is_empty()) {
            lifelong::record_travel(&mut tx, map, session, &travelled, at).await?;
            if let LineageUpdate::Set(lineage) = batch.gate_lineage {
                lifelong::record_lineage(&mut tx, map, session, lineage).await?;
            }
        }
        sqlx::query("UPDATE maps SET next_keyframe = $1, next_point = $2 WHERE map_id = $3")
            .bind(plan.next_keyframe)
            .bind(plan.next_point)
            .bind(map.0)
            .execute(&mut *tx)
            .await?;
        if !plan.keyframes.is_empty() {
            let added: Vec<KeyframeId> = plan.keyframes.iter().map(|k| k.id).collect();
            record_change(&mut tx, &self.node, map, Change::Keyframes(&added)).await?;
        }
        tx.commit().await?;
        outcome.observed = plan.keyframes.into_iter().map(|k| k.observed).collect();
        Ok(outcome)
    }

    async fn known_client_ids(
        &self,
        map: MapId,
        session: SessionId,
        client_ids: &[&str],
    ) -> StoreResult<HashSet<String>> {
        let mut conn = self.pool.acquire().await?;
        select_known_client_ids(&mut conn, map, session, client_ids).await
    }
}

/// The map points of the session's landmarks among `local_ids` that already exist.
///
/// One `map_points_local` probe per id: a lateral join (`LIMIT 1` keeps the planner from
/// flattening it into a hash join over the session). `local_id = ANY($3)` could get a generic
/// plan that read the session's whole index range and searched the array for every row.
async fn existing_local_points(
    conn: &mut PgConnection,
    map: MapId,
    session: SessionId,
    local_ids: &[u64],
) -> StoreResult<HashMap<u64, PointId>> {
    let mut found = HashMap::with_capacity(local_ids.len());
    for chunk in local_ids.chunks(ROWS_PER_STATEMENT) {
        let ids: Vec<i64> = chunk.iter().map(|&id| id as i64).collect();
        let rows = sqlx::query(
            "SELECT u.local_id, p.point_id FROM UNNEST($3::bigint[]) AS u(local_id) \
             CROSS JOIN LATERAL (SELECT point_id FROM map_points WHERE map_id = $1 \
             AND session_id = $2 AND local_id = u.local_id LIMIT 1) AS p",
        )
        .bind(map.0)
        .bind(session.0)
        .bind(&ids)
        .fetch_all(&mut *conn)
        .await?;
        for row in rows {
            let local: i64 = row.try_get(0)?;
            let point: i64 = row.try_get(1)?;
            let point = PointId::try_from(point)
                .map_err(|_| StoreError::Backend(format!("bad point id {point}")))?;
            found.insert(local as u64, point);
        }
    }
    Ok(found)
}

/// The plan's map points: new rows, moved positions, observer increments (in the batch's
/// transaction).
async fn apply_points(
    conn: &mut PgConnection,
    map: MapId,
    session: SessionId,
    plan: &BatchPlan,
) -> StoreResult<()> {
    for chunk in plan.new_points.chunks(ROWS_PER_STATEMENT) {
        let ids: Vec<i64> = chunk.iter().map(|p| i64::from(p.id)).collect();
        let locals: Vec<i64> = chunk.iter().map(|p| p.local_id as i64).collect();
        let positions: Vec<Vec<u8>> =
            chunk.iter().map(|p| codec::position_to_blob(&p.position)).collect();
        let observers: Vec<i64> = chunk.iter().map(|p| p.observers).collect();
        sqlx::query(
            "INSERT INTO map_points (map_id, point_id, session_id, local_id, position, observers) \
             SELECT $1, id, $2, l, p, o FROM UNNEST($3::bigint[], $4::bigint[], $5::bytea[], \
             $6::bigint[]) AS u(id, l, p, o)",
        )
        .bind(map.0)
        .bind(session.0)
        .bind(&ids)
        .bind(&locals)
        .bind(&positions)
        .bind(&observers)
        .execute(&mut *conn)
        .await?;
    }
    for chunk in plan.moved_points.chunks(ROWS_PER_STATEMENT) {
        let ids: Vec<i64> = chunk.iter().map(|(id, _)| i64::from(*id)).collect();
        let positions: Vec<Vec<u8>> =
            chunk.iter().map(|(_, p)| codec::position_to_blob(p)).collect();
        sqlx::query(
            "UPDATE map_points SET position = u.p FROM UNNEST($2::bigint[], $3::bytea[]) \
             AS u(id, p) WHERE map_points.map_id = $1 AND map_points.point_id = u.id",
        )
        .bind(map.0)
        .bind(&ids)
        .bind(&positions)
        .execute(&mut *conn)
        .await?;
    }
    let increments: Vec<(i64, i64)> = plan
        .observer_increments
        .iter()
        .flat_map(|(n, ids)| ids.iter().map(move |id| (i64::from(*id), *n)))
        .collect();
    for chunk in increments.chunks(ROWS_PER_STATEMENT) {
        let ids: Vec<i64> = chunk.iter().map(|(id, _)| *id).collect();
        let deltas: Vec<i64> = chunk.iter().map(|(_, n)| *n).collect();
        sqlx::query(
            "UPDATE map_points SET observers = map_points.observers + u.d \
             FROM UNNEST($2::bigint[], $3::bigint[]) AS u(id, d) \
             WHERE map_points.map_id = $1 AND map_points.point_id = u.id",
        )
        .bind(map.0)
        .bind(&ids)
        .bind(&deltas)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

/// The fresh keyframes' rows, index-aligned with `plan.keyframes` and `assigned` (their
/// `(place_id, experience_id)`).
async fn insert_keyframe_rows(
    conn: &mut PgConnection,
    map: MapId,
    session: SessionId,
    fresh: &[NewKeyframe],
    plan: &BatchPlan,
    assigned: &[(Option<i64>, Option<i64>)],
) -> StoreResult<()> {
    let rows: Vec<_> = fresh.iter().zip(&plan.keyframes).zip(assigned).collect();
    for chunk in rows.chunks(KEYFRAMES_PER_STATEMENT) {
        let ids: Vec<i64> = chunk.iter().map(|((_, row), _)| row.id.0).collect();
        let clients: Vec<&str> = chunk.iter().map(|((kf, _), _)| kf.client_id.as_str()).collect();
        let timestamps: Vec<f64> = chunk.iter().map(|((kf, _), _)| kf.timestamp).collect();
        let poses: Vec<Vec<u8>> =
            chunk.iter().map(|((kf, _), _)| codec::pose_to_blob(&kf.pose)).collect();
        let cameras: Vec<Vec<u8>> =
            chunk.iter().map(|((kf, _), _)| codec::camera_to_blob(&kf.camera)).collect();
        let features: Vec<i64> =
            chunk.iter().map(|((kf, _), _)| kf.keypoints.len() as i64).collect();
        let keypoints: Vec<Vec<u8>> =
            chunk.iter().map(|((kf, _), _)| codec::keypoints_to_blob(&kf.keypoints)).collect();
        let descriptors: Vec<Vec<u8>> =
            chunk.iter().map(|((kf, _), _)| Descriptor::slice_to_bytes(&kf.descriptors)).collect();
        let observations: Vec<Vec<u8>> = chunk
            .iter()
            .map(|((_, row), _)| codec::observations_to_blob(&row.observations))
            .collect();
        let depths: Vec<Option<Vec<u8>>> =
            chunk.iter().map(|((kf, _), _)| depth_blob(&kf.points)).collect();
        let places: Vec<Option<i64>> = chunk.iter().map(|(_, a)| a.0).collect();
        let experiences: Vec<Option<i64>> = chunk.iter().map(|(_, a)| a.1).collect();
        sqlx::query(
            "INSERT INTO keyframes (map_id, keyframe_id, session_id, client_id, timestamp, pose, \
             camera, n_features, keypoints, descriptors, observations, depth, place_id, \
             experience_id) \
             SELECT $1, id, $2, client, ts, pose, cam, nf, kp, descr, obs, depth, place, exp \
             FROM UNNEST($3::bigint[], $4::text[], $5::float8[], $6::bytea[], $7::bytea[], \
             $8::bigint[], $9::bytea[], $10::bytea[], $11::bytea[], $12::bytea[], $13::bigint[], \
             $14::bigint[]) AS u(id, client, ts, pose, cam, nf, kp, descr, obs, depth, place, exp)",
        )
        .bind(map.0)
        .bind(session.0)
        .bind(&ids)
        .bind(&clients)
        .bind(&timestamps)
        .bind(&poses)
        .bind(&cameras)
        .bind(&features)
        .bind(&keypoints)
        .bind(&descriptors)
        .bind(&observations)
        .bind(&depths)
        .bind(&places)
        .bind(&experiences)
        .execute(&mut *conn)
        .await?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::lifelong::test_support::{batch, changes, keyframe, rows, snapshot};
    use crate::lifelong::{ExperienceId, PlaceKey};
    use crate::model::{ExperienceSlot, MapId, PlaceAssignment, Retirement, SessionId};
    use crate::store::prelude::*;
    use crate::store::{PostgresStore, StoreError};

    async fn map_and_session(store: &PostgresStore, name: &str) -> (MapId, SessionId) {
        let map = store.create_map(name).await.expect("map").id;
        let session = store.create_session(map, "robot", None, false).await.expect("session").id;
        (map, session)
    }

    #[tokio::test]
    async fn a_batch_round_trips_and_a_retry_stores_nothing_more() {
        let Some(store) = crate::store::postgres::testing::fresh_store("ingest").await else {
            return;
        };
        let (map, session) = map_and_session(&store, "round-trip").await;
        let mut b = batch(vec![
            keyframe("a", &[1, 2, 3]),
            keyframe("b", &[2, 3, 3, 4]),
            keyframe("c", &[3, 4, 5]),
        ]);
        b.dropped = vec![("gated".into(), Retirement::Revisit)];
        let first = store.insert_keyframes(map, session, b.clone()).await.expect("insert");
        assert_eq!(first.accepted.len(), 3);
        assert!(first.duplicates.is_empty());
        // Keyframe and point ids count from the map's counters (1), points in landmark order.
        let ids: Vec<i64> = first.accepted.iter().map(|k| k.0).collect();
        assert_eq!(ids, vec![1, 2, 3]);
        assert_eq!(first.observed, vec![vec![1, 2, 3], vec![2, 3, 4], vec![3, 4, 5]]);

        // The columns as written.
        type Columns = (String, f64, Vec<u8>, Vec<u8>, Option<Vec<u8>>, i64);
        let (client, ts, pose, obs, depth, n): Columns = sqlx::query_as(
            "SELECT client_id, timestamp, pose, observations, depth, n_features \
                 FROM keyframes WHERE map_id = $1 AND keyframe_id = 2",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("row");
        assert_eq!((client.as_str(), ts, n), ("b", 1.5, 5));
        assert_eq!(pose, crate::codec::pose_to_blob(&b.keyframes[1].pose));
        assert_eq!(
            crate::codec::observations_from_blob(&obs).expect("obs"),
            vec![Some(2), Some(3), Some(3), Some(4), None]
        );
        assert_eq!(depth, super::depth_blob(&b.keyframes[1].points));
        let observers: Vec<(i64, i64, i64)> = sqlx::query_as(
            "SELECT point_id, local_id, observers FROM map_points WHERE map_id = $1 ORDER BY point_id",
        )
        .bind(map.0)
        .fetch_all(store.pool())
        .await
        .expect("points");
        assert_eq!(observers, vec![(1, 1, 1), (2, 2, 2), (3, 3, 3), (4, 4, 2), (5, 5, 1)]);
        assert!(store.observer_audit(map).await.expect("audit").is_empty());
        assert_eq!(changes(&store, map).await, vec!["keyframes"]);

        // The same batch again: every keyframe a duplicate, no row doubled, nothing logged.
        let before = snapshot(&store, map).await;
        let retry = store.insert_keyframes(map, session, b.clone()).await.expect("retry");
        assert!(retry.accepted.is_empty());
        assert_eq!(retry.duplicates, vec!["a", "b", "c"]);
        assert_eq!(snapshot(&store, map).await, before);
        let known =
            store.known_client_ids(map, session, &["a", "gated", "z"]).await.expect("known");
        assert_eq!(known, ["a".to_string(), "gated".to_string()].into());

        // A later batch reuses stored landmarks: it increments their counts and moves one.
        let mut later = batch(vec![keyframe("d", &[1, 5, 6])]);
        later.points.retain(|(l, _)| *l != 5);
        let third = store.insert_keyframes(map, session, later).await.expect("later");
        assert_eq!((third.accepted[0].0, third.moved_points), (4, 1));
        let counts: Vec<i64> = sqlx::query_scalar(
            "SELECT observers FROM map_points WHERE map_id = $1 ORDER BY point_id",
        )
        .bind(map.0)
        .fetch_all(store.pool())
        .await
        .expect("points");
        assert_eq!(counts, vec![2, 2, 3, 2, 2, 1]);
        assert!(store.observer_audit(map).await.expect("audit").is_empty());
        assert_eq!(rows(&store, "map_growth", map).await, 2, "one growth sample per new batch");
    }

    #[tokio::test]
    async fn a_refused_batch_stores_nothing() {
        let Some(store) = crate::store::postgres::testing::fresh_store("ingest").await else {
            return;
        };
        let (map, session) = map_and_session(&store, "refused").await;
        store.insert_keyframes(map, session, batch(vec![keyframe("a", &[1])])).await.expect("ok");
        let before = snapshot(&store, map).await;

        // A landmark with no position, after a keyframe that would have been fine.
        let mut unknown = batch(vec![keyframe("b", &[1, 2]), keyframe("c", &[7])]);
        unknown.points.retain(|(l, _)| *l != 7);
        unknown.dropped = vec![("d".into(), Retirement::Saturated)];
        let err = store.insert_keyframes(map, session, unknown).await.expect_err("refused");
        assert!(matches!(err, StoreError::Invalid { code: "unknown_landmark", .. }), "{err}");
        assert_eq!(snapshot(&store, map).await, before);

        // A client id twice in one batch fails at the keyframe insert, after the points, places
        // and experiences were written: the whole transaction rolls back.
        let mut twice = batch(vec![keyframe("x", &[1, 8]), keyframe("x", &[8])]);
        twice.keyframes[0].place = Some(PlaceAssignment {
            place: PlaceKey { cell_x: 1, cell_y: 1, heading_bin: 0 },
            experience: ExperienceSlot::New(0),
        });
        let err = store.insert_keyframes(map, session, twice).await.expect_err("refused");
        assert!(matches!(err, StoreError::Backend(_)), "{err}");
        assert_eq!(snapshot(&store, map).await, before);

        // A closed session takes nothing; an unknown one is not found.
        store.close_session(map, session).await.expect("close");
        let before = snapshot(&store, map).await;
        let err = store
            .insert_keyframes(map, session, batch(vec![keyframe("e", &[1])]))
            .await
            .expect_err("closed");
        assert!(matches!(err, StoreError::Conflict { code: "session_not_open", .. }), "{err}");
        let err = store
            .insert_keyframes(map, SessionId(99), batch(vec![keyframe("e", &[1])]))
            .await
            .expect_err("unknown session");
        assert!(matches!(err, StoreError::NotFound { what: "session" }), "{err}");
        assert_eq!(snapshot(&store, map).await, before);
        let err = store
            .insert_keyframes(MapId(999), session, batch(vec![]))
            .await
            .expect_err("unknown map");
        assert!(matches!(err, StoreError::NotFound { what: "map" }), "{err}");
    }

    #[tokio::test]
    async fn places_experiences_visits_and_bows_are_written_with_the_batch() {
        let Some(store) = crate::store::postgres::testing::fresh_store("ingest").await else {
            return;
        };
        let (map, session) = map_and_session(&store, "places").await;
        sqlx::query(
            "INSERT INTO vocabularies (map_id, vocabulary_id, k, levels, words, source, active, \
             created_at, tree) VALUES ($1, 1, 10, 2, 100, 'imported', 1, 0, '\\x00')",
        )
        .bind(map.0)
        .execute(store.pool())
        .await
        .expect("vocabulary");
        let here = PlaceKey { cell_x: -3, cell_y: 4, heading_bin: 2 };
        let there = PlaceKey { cell_x: 5, cell_y: 0, heading_bin: 7 };
        let at = |place, experience| Some(PlaceAssignment { place, experience });
        let mut kfs = vec![keyframe("a", &[1]), keyframe("b", &[1]), keyframe("c", &[2])];
        kfs[0].place = at(here, ExperienceSlot::New(0));
        kfs[1].place = at(here, ExperienceSlot::New(0));
        kfs[2].place = at(there, ExperienceSlot::New(1));
        for (i, k) in kfs.iter_mut().enumerate() {
            k.bow = Some(vec![(i as u32, 0.5), (50, 0.25)]);
        }
        let mut b = batch(kfs);
        b.vocabulary = Some(crate::model::VocabularyId(1));
        b.new_experiences = vec![here, there];
        let out = store.insert_keyframes(map, session, b).await.expect("insert");
        assert_eq!(out.novel_experiences, 2);
        assert!(out.indexed);
        assert_eq!(rows(&store, "bow_vectors", map).await, 3);
        assert_eq!(rows(&store, "postings", map).await, 6);
        let exp = store.place_experiences(map, &here).await.expect("experiences");
        assert_eq!(exp.len(), 1);
        assert_eq!((exp[0].id, exp[0].session, exp[0].visits), (ExperienceId(1), session, 0));
        assert_eq!(exp[0].keyframes, out.accepted[..2].to_vec());

        // A revisit of the first experience (twice) and a keyframe joining it.
        let mut kf = keyframe("d", &[1]);
        kf.place = at(here, ExperienceSlot::Existing(ExperienceId(1)));
        let mut b = batch(vec![kf]);
        b.visits = vec![ExperienceId(1), ExperienceId(1), ExperienceId(2)];
        let out2 = store.insert_keyframes(map, session, b).await.expect("revisit");
        assert_eq!(out2.novel_experiences, 0);
        assert!(!out2.indexed, "no vocabulary given");
        let exp = store.place_experiences(map, &here).await.expect("experiences");
        assert_eq!(exp[0].visits, 2);
        assert_eq!(exp[0].keyframes.len(), 3);
        let stats = store.lifelong_stats(map).await.expect("stats");
        assert_eq!((stats.places, stats.experiences, stats.place_visits), (2, 2, 3));
        assert_eq!(stats.experiences_per_place, vec![1, 1]);
        assert!(
            store
                .place_experiences(map, &PlaceKey { cell_x: 0, cell_y: 0, heading_bin: 0 })
                .await
                .expect("none")
                .is_empty()
        );
    }
}
