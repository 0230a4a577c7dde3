//! `IngestStore` for SQLite: upload batches: one transaction per batch (`store::plan` says what it writes).

use super::*;
use crate::store::IngestStore;

#[async_trait]
impl IngestStore for SqliteStore {
    async fn insert_keyframes(
        &self,
        map: MapId,
        session: SessionId,
        batch: NewBatch,
    ) -> StoreResult<BatchOutcome> {
        let _w = self.writer.lock().await;
        let mut tx = self.begin_write().await?;
        let (_, next_keyframe, next_point) = Self::require_map(&mut tx, map).await?;
        let state: Option<String> =
            sqlx::query_scalar("SELECT state FROM sessions WHERE map_id = ? AND session_id = ?")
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
        let existing = Self::existing_local_points(&mut tx, map, session, &wanted).await?;
        let plan = BatchPlan::new(&fresh, &batch.points, existing, next_keyframe, next_point)?;
        let mut outcome = BatchOutcome {
            accepted: plan.keyframes.iter().map(|k| k.id).collect(),
            duplicates,
            moved_points: plan.moved_points.len(),
            ..BatchOutcome::default()
        };
        apply_points(&mut tx, map, session, &plan).await?;
        // Places and experiences the novelty gate assigned: a batch's new experiences are
        // created by their first stored keyframe (a duplicate retry creates none).
        let at = now();
        let mut place_ids = lifelong::PlaceIds::default();
        let mut created: HashMap<usize, crate::lifelong::ExperienceId> = HashMap::new();
        let mut assigned: Vec<(Option<i64>, Option<i64>)> = Vec::with_capacity(fresh.len());
        for (kf, row) in fresh.iter().zip(&plan.keyframes) {
            let Some(a) = kf.place else {
                assigned.push((None, None));
                continue;
            };
            let place_id = place_ids.get(&mut tx, map, &a.place).await?;
            let experience = match a.experience {
                crate::model::ExperienceSlot::Existing(e) => e,
                crate::model::ExperienceSlot::New(n) => match created.get(&n) {
                    Some(e) => *e,
                    None => {
                        let e = lifelong::create_experience(
                            &mut tx, map, place_id, row.id.0, session, at,
                        )
                        .await?;
                        created.insert(n, e);
                        e
                    }
                },
            };
            assigned.push((Some(place_id), Some(experience.0 as i64)));
        }
        outcome.novel_experiences = created.len() as u64;
        lifelong::record_visits(&mut tx, map, &batch.visits).await?;
        for ((kf, row), (place_id, experience_id)) in
            fresh.iter().zip(&plan.keyframes).zip(&assigned)
        {
            sqlx::query(
                "INSERT INTO keyframes (map_id, keyframe_id, session_id, client_id, timestamp, \
                 pose, camera, n_features, keypoints, descriptors, observations, depth, \
                 place_id, experience_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(map.0)
            .bind(row.id.0)
            .bind(session.0)
            .bind(&kf.client_id)
            .bind(kf.timestamp)
            .bind(codec::pose_to_blob(&kf.pose))
            .bind(codec::camera_to_blob(&kf.camera))
            .bind(kf.keypoints.len() as i64)
            .bind(codec::keypoints_to_blob(&kf.keypoints))
            .bind(crate::features::Descriptor::slice_to_bytes(&kf.descriptors))
            .bind(codec::observations_to_blob(&row.observations))
            .bind(depth_blob(&kf.points))
            .bind(place_id)
            .bind(experience_id)
            .execute(&mut *tx)
            .await?;
        }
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
        sqlx::query("UPDATE maps SET next_keyframe = ?, next_point = ? WHERE map_id = ?")
            .bind(plan.next_keyframe)
            .bind(plan.next_point)
            .bind(map.0)
            .execute(&mut *tx)
            .await?;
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

/// The plan's map points: new rows, moved positions, observer increments (in the batch's
/// transaction).
async fn apply_points(
    tx: &mut Transaction<'_, Sqlite>,
    map: MapId,
    session: SessionId,
    plan: &BatchPlan,
) -> StoreResult<()> {
    for chunk in plan.new_points.chunks(JSON_ROWS_PER_STATEMENT) {
        let mut json = JsonRows::new();
        for p in chunk {
            let pos = hex(&codec::position_to_blob(&p.position));
            json.row(format_args!("{},{},\"{}\",{}", p.id, p.local_id, pos, p.observers));
        }
        sqlx::query(
            "INSERT INTO map_points (map_id, point_id, session_id, local_id, position, \
             observers) SELECT ?, j.value ->> 0, ?, j.value ->> 1, unhex(j.value ->> 2), \
             j.value ->> 3 FROM json_each(?) AS j",
        )
        .bind(map.0)
        .bind(session.0)
        .bind(json.finish())
        .execute(&mut **tx)
        .await?;
    }
    let positions: Vec<_> = plan
        .moved_points
        .iter()
        .map(|(id, p)| (i64::from(*id), codec::position_to_blob(p)))
        .collect();
    if !positions.is_empty() {
        stage_by_key(tx, KeyedColumn::PointPosition, &positions).await?;
        apply_staged(tx, map, KeyedColumn::PointPosition).await?;
    }
    // One statement per distinct increment (at most the batch size).
    for (n, ids) in &plan.observer_increments {
        for chunk in ids.chunks(JSON_ROWS_PER_STATEMENT) {
            let list =
                format!("[{}]", chunk.iter().map(u32::to_string).collect::<Vec<_>>().join(","));
            sqlx::query(
                "UPDATE map_points SET observers = observers + ? WHERE map_id = ? \
                 AND point_id IN (SELECT value FROM json_each(?))",
            )
            .bind(n)
            .bind(map.0)
            .bind(list)
            .execute(&mut **tx)
            .await?;
        }
    }
    Ok(())
}
