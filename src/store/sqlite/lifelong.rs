//! SQLite side of the lifelong bounds: places and experiences written with a keyframe batch, and
//! the cull pass (`crate::lifelong::plan_cull`) planned and applied inside one write transaction,
//! so the observer counts it reads are the ones it changes.

use std::borrow::Cow;
use std::collections::HashMap;

use sqlx::Row;

use super::{JsonRows, json_ids};
use crate::codec;
use crate::lifelong::{
    CullPlan, CullPolicy, ExperienceId, KeyframePoints, ObserverCounts, PlaceKey, PointSet,
    WitnessKey, Witnesses, plan_cull,
};
use crate::model::{GateLineage, KeyframeId, MapId, PointId, SessionId};
use crate::store::{LifelongCounts, RegionAttempts, StoreError, StoreResult, StoredExperience};

/// A connection inside a write transaction (a `Transaction` derefs to it).
type Tx = sqlx::SqliteConnection;

/// The place id of `key`, creating the place row if the map has none yet.
pub(super) async fn resolve_place(tx: &mut Tx, map: MapId, key: &PlaceKey) -> StoreResult<i64> {
    let existing: Option<i64> = sqlx::query_scalar(
        "SELECT place_id FROM places WHERE map_id = ? AND cell_x = ? AND cell_y = ? \
         AND heading_bin = ?",
    )
    .bind(map.0)
    .bind(key.cell_x)
    .bind(key.cell_y)
    .bind(key.heading_bin as i64)
    .fetch_optional(&mut *tx)
    .await?;
    if let Some(id) = existing {
        return Ok(id);
    }
    let id: i64 =
        sqlx::query_scalar("SELECT COALESCE(MAX(place_id), 0) + 1 FROM places WHERE map_id = ?")
            .bind(map.0)
            .fetch_one(&mut *tx)
            .await?;
    sqlx::query(
        "INSERT INTO places (map_id, place_id, cell_x, cell_y, heading_bin) VALUES (?, ?, ?, ?, ?)",
    )
    .bind(map.0)
    .bind(id)
    .bind(key.cell_x)
    .bind(key.cell_y)
    .bind(key.heading_bin as i64)
    .execute(&mut *tx)
    .await?;
    Ok(id)
}

/// Place ids resolved within one write transaction (each key is looked up or created once).
#[derive(Default)]
pub(super) struct PlaceIds(HashMap<PlaceKey, i64>);

impl PlaceIds {
    pub(super) async fn get(
        &mut self,
        tx: &mut Tx,
        map: MapId,
        key: &PlaceKey,
    ) -> StoreResult<i64> {
        if let Some(id) = self.0.get(key) {
            return Ok(*id);
        }
        let id = resolve_place(tx, map, key).await?;
        self.0.insert(*key, id);
        Ok(id)
    }
}

/// Create one experience of `place_id`, first witnessed by `keyframe`.
pub(super) async fn create_experience(
    tx: &mut Tx,
    map: MapId,
    place_id: i64,
    keyframe: i64,
    session: SessionId,
    at: f64,
) -> StoreResult<ExperienceId> {
    let id: i64 = sqlx::query_scalar(
        "SELECT COALESCE(MAX(experience_id), 0) + 1 FROM experiences WHERE map_id = ?",
    )
    .bind(map.0)
    .fetch_one(&mut *tx)
    .await?;
    sqlx::query(
        "INSERT INTO experiences (map_id, experience_id, place_id, keyframe_id, session_id, \
         created_at) VALUES (?, ?, ?, ?, ?, ?)",
    )
    .bind(map.0)
    .bind(id)
    .bind(place_id)
    .bind(keyframe)
    .bind(session.0)
    .bind(at)
    .execute(&mut *tx)
    .await?;
    Ok(ExperienceId(id as u64))
}

/// One visit per verified revisit, on the experience and on its place.
pub(super) async fn record_visits(
    tx: &mut Tx,
    map: MapId,
    visits: &[ExperienceId],
) -> StoreResult<()> {
    for e in visits {
        sqlx::query(
            "UPDATE experiences SET visits = visits + 1 WHERE map_id = ? AND experience_id = ?",
        )
        .bind(map.0)
        .bind(e.0 as i64)
        .execute(&mut *tx)
        .await?;
        sqlx::query(
            "UPDATE places SET visits = visits + 1 WHERE map_id = ? AND place_id = \
             (SELECT place_id FROM experiences WHERE map_id = ? AND experience_id = ?)",
        )
        .bind(map.0)
        .bind(map.0)
        .bind(e.0 as i64)
        .execute(&mut *tx)
        .await?;
    }
    Ok(())
}

/// The stored experiences of one place with the keyframes that witness each.
pub(super) async fn place_experiences(
    pool: &sqlx::SqlitePool,
    map: MapId,
    key: &PlaceKey,
) -> StoreResult<Vec<StoredExperience>> {
    let rows = sqlx::query(
        "SELECT e.experience_id, e.session_id, e.visits, k.keyframe_id FROM places p \
         JOIN experiences e ON e.map_id = p.map_id AND e.place_id = p.place_id \
         LEFT JOIN keyframes k ON k.map_id = e.map_id AND k.experience_id = e.experience_id \
         WHERE p.map_id = ? AND p.cell_x = ? AND p.cell_y = ? AND p.heading_bin = ? \
         ORDER BY e.experience_id, k.keyframe_id",
    )
    .bind(map.0)
    .bind(key.cell_x)
    .bind(key.cell_y)
    .bind(key.heading_bin as i64)
    .fetch_all(pool)
    .await?;
    let mut out: Vec<StoredExperience> = Vec::new();
    for r in rows {
        let id = ExperienceId(r.get::<i64, _>(0) as u64);
        if out.last().map(|e| e.id) != Some(id) {
            out.push(StoredExperience {
                id,
                session: SessionId(r.get(1)),
                visits: r.get::<i64, _>(2).max(0) as u64,
                keyframes: Vec::new(),
            });
        }
        if let (Some(last), Some(kf)) = (out.last_mut(), r.get::<Option<i64>, _>(3)) {
            last.keyframes.push(KeyframeId(kf));
        }
    }
    Ok(out)
}

/// What culling reads, prefetched inside the transaction for the candidates.
struct TxCullView {
    points: HashMap<KeyframeId, PointSet>,
    observers: HashMap<PointId, u32>,
    witness: HashMap<KeyframeId, WitnessKey>,
    witnesses: HashMap<WitnessKey, u32>,
}

impl ObserverCounts for TxCullView {
    fn observers(&self, point: PointId) -> u32 {
        self.observers.observers(point)
    }
}

impl KeyframePoints for TxCullView {
    fn points_of(&self, kf: KeyframeId) -> Option<Cow<'_, PointSet>> {
        self.points.get(&kf).map(Cow::Borrowed)
    }
}

impl Witnesses for TxCullView {
    fn witness_of(&self, kf: KeyframeId) -> Option<WitnessKey> {
        self.witness.get(&kf).copied()
    }
    fn witnesses(&self, key: &WitnessKey) -> u32 {
        self.witnesses.get(key).copied().unwrap_or(0)
    }
}

/// Plan a cull pass over `candidates` (every keyframe of the map when `None`) and, unless
/// `dry_run`, apply it in `tx`: delete the keyframes with their BoW rows and postings, lower the
/// observer counts, delete points left without observers and move each affected experience's
/// representative keyframe to one that remains. Returns the plan (identical for a dry run).
pub(super) async fn cull(
    tx: &mut Tx,
    map: MapId,
    candidates: Option<&[KeyframeId]>,
    policy: &CullPolicy,
    dry_run: bool,
) -> StoreResult<CullPlan> {
    policy
        .validate()
        .map_err(|e| StoreError::Invalid { code: "invalid_settings", message: e.to_string() })?;
    if policy.min_point_observers > 1 {
        return Err(StoreError::Invalid {
            code: "invalid_settings",
            message: "min_point_observers > 1 is not supported: the SQLite store keeps every \
                      point that still has an observer"
                .into(),
        });
    }
    let ids: Vec<KeyframeId> = match candidates {
        Some(c) => c.to_vec(),
        None => sqlx::query_scalar::<_, i64>(
            "SELECT keyframe_id FROM keyframes WHERE map_id = ? ORDER BY keyframe_id",
        )
        .bind(map.0)
        .fetch_all(&mut *tx)
        .await?
        .into_iter()
        .map(KeyframeId)
        .collect(),
    };
    let mut view = TxCullView {
        points: HashMap::new(),
        observers: HashMap::new(),
        witness: HashMap::new(),
        witnesses: HashMap::new(),
    };
    let mut present = Vec::with_capacity(ids.len());
    for chunk in ids.chunks(2000) {
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.observations, k.experience_id, p.cell_x, p.cell_y, \
             p.heading_bin FROM keyframes k LEFT JOIN places p ON p.map_id = k.map_id \
             AND p.place_id = k.place_id WHERE k.map_id = ? \
             AND k.keyframe_id IN (SELECT value FROM json_each(?))",
        )
        .bind(map.0)
        .bind(json_ids(chunk.iter().map(|k| k.0)))
        .fetch_all(&mut *tx)
        .await?;
        for r in rows {
            let kf = KeyframeId(r.get(0));
            let obs = codec::observations_from_blob(r.get::<&[u8], _>(1))?;
            view.points.insert(kf, PointSet::from_observations(&obs));
            let cell: Option<i64> = r.get(3);
            if let Some(cell_x) = cell {
                let place = PlaceKey {
                    cell_x: cell_x as i32,
                    cell_y: r.get::<i64, _>(4) as i32,
                    heading_bin: r.get::<i64, _>(5) as u16,
                };
                let experience = r.get::<Option<i64>, _>(2).map(|e| ExperienceId(e as u64));
                view.witness.insert(kf, WitnessKey { place, experience });
            }
            present.push(kf);
        }
    }
    // Unknown candidates (already culled or deleted) are skipped, not an error: uploads race
    // with on-demand passes.
    let order: HashMap<KeyframeId, usize> = ids.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    present.sort_unstable_by_key(|k| order.get(k).copied().unwrap_or(usize::MAX));

    let mut all_points: Vec<PointId> = view.points.values().flat_map(|s| s.iter()).collect();
    all_points.sort_unstable();
    all_points.dedup();
    for chunk in all_points.chunks(20_000) {
        let rows = sqlx::query(
            "SELECT point_id, observers FROM map_points WHERE map_id = ? \
             AND point_id IN (SELECT value FROM json_each(?))",
        )
        .bind(map.0)
        .bind(json_ids(chunk.iter().map(|&p| p as i64)))
        .fetch_all(&mut *tx)
        .await?;
        for r in rows {
            view.observers.insert(r.get::<i64, _>(0) as PointId, r.get::<i64, _>(1).max(0) as u32);
        }
    }
    // Witness counts: per experience when the keyframe has one, else per place.
    let mut experiences: Vec<i64> =
        view.witness.values().filter_map(|w| w.experience.map(|e| e.0 as i64)).collect();
    experiences.sort_unstable();
    experiences.dedup();
    let mut per_experience: HashMap<u64, u32> = HashMap::new();
    for chunk in experiences.chunks(20_000) {
        let rows = sqlx::query(
            "SELECT experience_id, COUNT(*) FROM keyframes WHERE map_id = ? \
             AND experience_id IN (SELECT value FROM json_each(?)) GROUP BY experience_id",
        )
        .bind(map.0)
        .bind(json_ids(chunk.iter().copied()))
        .fetch_all(&mut *tx)
        .await?;
        for r in rows {
            per_experience.insert(r.get::<i64, _>(0) as u64, r.get::<i64, _>(1) as u32);
        }
    }
    for key in view.witness.values() {
        let n = match key.experience {
            Some(e) => per_experience.get(&e.0).copied().unwrap_or(0),
            // A place without experience rows: the keyframes the pass read are its witnesses.
            None => 0,
        };
        view.witnesses.insert(*key, n);
    }
    for key in view.witness.values().filter(|k| k.experience.is_none()).copied().collect::<Vec<_>>()
    {
        *view.witnesses.entry(key).or_insert(0) += 1;
    }

    let plan = plan_cull(&view, &present, policy).map_err(|e| {
        StoreError::Backend(format!(
            "cull plan: {e} (the stored observer counts disagree with the observations)"
        ))
    })?;
    if !dry_run && !plan.remove.is_empty() {
        apply(tx, map, &plan).await?;
    }
    Ok(plan)
}

async fn apply(tx: &mut Tx, map: MapId, plan: &CullPlan) -> StoreResult<()> {
    let removed = json_ids(plan.remove.iter().map(|k| k.0));
    // Postings of the removed keyframes, from their BoW rows (one row per keyframe and vocabulary).
    let bows = sqlx::query(
        "SELECT keyframe_id, vocabulary_id, words FROM bow_vectors WHERE map_id = ? \
         AND keyframe_id IN (SELECT value FROM json_each(?))",
    )
    .bind(map.0)
    .bind(&removed)
    .fetch_all(&mut *tx)
    .await?;
    for r in bows {
        let (kf, vocabulary): (i64, i64) = (r.get(0), r.get(1));
        let words = codec::bow_from_blob(r.get::<&[u8], _>(2))?;
        let mut json = JsonRows::new();
        for (w, _) in &words {
            json.row(format_args!("{w}"));
        }
        sqlx::query(
            "DELETE FROM postings WHERE map_id = ? AND vocabulary_id = ? AND keyframe_id = ? \
             AND word IN (SELECT j.value ->> 0 FROM json_each(?) AS j)",
        )
        .bind(map.0)
        .bind(vocabulary)
        .bind(kf)
        .bind(json.finish())
        .execute(&mut *tx)
        .await?;
    }
    for sql in [
        // Remembered first, so a retry of the batch that brought them is a duplicate.
        "INSERT OR IGNORE INTO retired_client_ids (map_id, session_id, client_id, reason) \
         SELECT map_id, session_id, client_id, 'culled' FROM keyframes WHERE map_id = ? \
         AND keyframe_id IN (SELECT value FROM json_each(?))",
        "DELETE FROM bow_vectors WHERE map_id = ? AND keyframe_id IN (SELECT value FROM json_each(?))",
        "DELETE FROM keyframes WHERE map_id = ? AND keyframe_id IN (SELECT value FROM json_each(?))",
    ] {
        sqlx::query(sql).bind(map.0).bind(&removed).execute(&mut *tx).await?;
    }
    let mut by_amount: HashMap<u32, Vec<i64>> = HashMap::new();
    for (p, n) in &plan.decrements {
        by_amount.entry(*n).or_default().push(*p as i64);
    }
    for (n, ids) in by_amount {
        sqlx::query(
            "UPDATE map_points SET observers = observers - ? WHERE map_id = ? \
             AND point_id IN (SELECT value FROM json_each(?))",
        )
        .bind(n as i64)
        .bind(map.0)
        .bind(json_ids(ids.into_iter()))
        .execute(&mut *tx)
        .await?;
    }
    if !plan.delete_points.is_empty() {
        sqlx::query(
            "DELETE FROM map_points WHERE map_id = ? AND point_id IN (SELECT value FROM json_each(?))",
        )
        .bind(map.0)
        .bind(json_ids(plan.delete_points.iter().map(|&p| p as i64)))
        .execute(&mut *tx)
        .await?;
    }
    // The latest growth sample counts what the map holds after this pass.
    sqlx::query(
        "UPDATE map_growth SET keyframes = MAX(keyframes - ?, 0) WHERE map_id = ? AND sample_id = \
         (SELECT MAX(sample_id) FROM map_growth WHERE map_id = ?)",
    )
    .bind(plan.remove.len() as i64)
    .bind(map.0)
    .bind(map.0)
    .execute(&mut *tx)
    .await?;
    // An experience keeps a representative that still exists (the guard left it one witness).
    sqlx::query(
        "UPDATE experiences SET keyframe_id = (SELECT MIN(k.keyframe_id) FROM keyframes k \
         WHERE k.map_id = experiences.map_id AND k.experience_id = experiences.experience_id) \
         WHERE map_id = ? AND keyframe_id IN (SELECT value FROM json_each(?))",
    )
    .bind(map.0)
    .bind(&removed)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// Add the distance a batch drove to its session (from the session's last position through
/// every keyframe the client sent, stored or not) and append a growth sample for the map.
pub(super) async fn record_travel(
    tx: &mut Tx,
    map: MapId,
    session: SessionId,
    travelled: &[[f64; 3]],
    at: f64,
) -> StoreResult<()> {
    let last: Option<Vec<u8>> = sqlx::query_scalar(
        "SELECT last_position FROM sessions WHERE map_id = ? AND session_id = ?",
    )
    .bind(map.0)
    .bind(session.0)
    .fetch_optional(&mut *tx)
    .await?
    .flatten();
    let mut previous = last.as_deref().map(codec::position_from_blob).transpose()?;
    let mut distance = 0.0;
    for p in travelled {
        if let Some(q) = previous {
            distance +=
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        }
        previous = Some(*p);
    }
    sqlx::query(
        "UPDATE sessions SET distance_m = distance_m + ?, last_position = ? \
         WHERE map_id = ? AND session_id = ?",
    )
    .bind(distance)
    .bind(previous.map(|p| codec::position_to_blob(&p).to_vec()))
    .bind(map.0)
    .bind(session.0)
    .execute(&mut *tx)
    .await?;
    sqlx::query(
        "INSERT INTO map_growth (map_id, sample_id, at, distance_m, keyframes, session_id, \
         session_distance_m, session_keyframes) \
         SELECT ?1, COALESCE((SELECT MAX(sample_id) FROM map_growth WHERE map_id = ?1), 0) + 1, ?2, \
         (SELECT COALESCE(SUM(distance_m), 0) FROM sessions WHERE map_id = ?1), \
         (SELECT COUNT(*) FROM keyframes WHERE map_id = ?1), ?3, \
         (SELECT distance_m FROM sessions WHERE map_id = ?1 AND session_id = ?3), \
         (SELECT COUNT(*) FROM keyframes WHERE map_id = ?1 AND session_id = ?3)",
    )
    .bind(map.0)
    .bind(at)
    .bind(session.0)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// Stores the novelty gate's hysteresis state of `session` after a batch.
pub(super) async fn record_lineage(
    tx: &mut Tx,
    map: MapId,
    session: SessionId,
    lineage: Option<GateLineage>,
) -> StoreResult<()> {
    sqlx::query(
        "UPDATE sessions SET gate_owner = ?, gate_misses = ? WHERE map_id = ? AND session_id = ?",
    )
    .bind(lineage.map(|l| l.owner.0))
    .bind(lineage.map_or(0, |l| l.misses as i64))
    .bind(map.0)
    .bind(session.0)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// Samples the dashboard fits c_q over: the most recent attempts.
const COST_SAMPLES: i64 = 2000;

pub(super) async fn stats(pool: &sqlx::SqlitePool, map: MapId) -> StoreResult<LifelongCounts> {
    let mut out = LifelongCounts::default();
    let per_place: Vec<i64> = sqlx::query_scalar(
        "SELECT (SELECT COUNT(*) FROM experiences e WHERE e.map_id = p.map_id \
         AND e.place_id = p.place_id) FROM places p WHERE p.map_id = ?",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?;
    out.places = per_place.len() as u64;
    out.experiences_per_place = per_place.iter().map(|&n| n.max(0) as u32).collect();
    out.experiences = per_place.iter().map(|&n| n.max(0) as u64).sum();
    out.place_visits = sqlx::query_scalar::<_, i64>(
        "SELECT COALESCE(SUM(visits), 0) FROM places WHERE map_id = ?",
    )
    .bind(map.0)
    .fetch_one(pool)
    .await?
    .max(0) as u64;
    for r in sqlx::query(
        "SELECT status, COUNT(*) FROM reloc_attempts WHERE map_id = ? GROUP BY status \
         ORDER BY status",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?
    {
        out.attempts_by_status.push((r.get(0), r.get::<i64, _>(1).max(0) as u64));
    }
    for r in sqlx::query(
        "SELECT region_x, region_y, COUNT(*), SUM(status = 'localized') FROM reloc_attempts \
         WHERE map_id = ? AND region_x IS NOT NULL GROUP BY region_x, region_y \
         ORDER BY region_x, region_y",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?
    {
        out.regions.push(RegionAttempts {
            cell_x: r.get(0),
            cell_y: r.get(1),
            attempts: r.get::<i64, _>(2).max(0) as u64,
            localized: r.get::<i64, _>(3).max(0) as u64,
        });
    }
    for r in sqlx::query(
        "SELECT map_keyframes, latency_us FROM reloc_attempts WHERE map_id = ? \
         AND map_keyframes > 0 ORDER BY attempt_id DESC LIMIT ?",
    )
    .bind(map.0)
    .bind(COST_SAMPLES)
    .fetch_all(pool)
    .await?
    {
        out.cost_samples.push((r.get::<i64, _>(0) as u64, r.get::<i64, _>(1) as f64 * 1e-6));
    }
    for r in sqlx::query(
        "SELECT distance_m, keyframes FROM map_growth WHERE map_id = ? ORDER BY sample_id",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?
    {
        out.growth.push((r.get(0), r.get::<i64, _>(1).max(0) as u64));
    }
    out.distance_m =
        sqlx::query_scalar("SELECT COALESCE(SUM(distance_m), 0.0) FROM sessions WHERE map_id = ?")
            .bind(map.0)
            .fetch_one(pool)
            .await?;
    let pages: i64 = sqlx::query_scalar("PRAGMA page_count").fetch_one(pool).await?;
    let page_size: i64 = sqlx::query_scalar("PRAGMA page_size").fetch_one(pool).await?;
    out.database_bytes = (pages.max(0) * page_size.max(0)) as u64;
    Ok(out)
}

pub(super) async fn observer_audit(
    pool: &sqlx::SqlitePool,
    map: MapId,
) -> StoreResult<Vec<(PointId, u32, u32)>> {
    let mut recount: HashMap<PointId, u32> = HashMap::new();
    let rows = sqlx::query("SELECT observations FROM keyframes WHERE map_id = ?")
        .bind(map.0)
        .fetch_all(pool)
        .await?;
    for r in rows {
        let obs = codec::observations_from_blob(r.get::<&[u8], _>(0))?;
        for p in PointSet::from_observations(&obs).iter() {
            *recount.entry(p).or_insert(0) += 1;
        }
    }
    let mut out = Vec::new();
    let stored = sqlx::query("SELECT point_id, observers FROM map_points WHERE map_id = ?")
        .bind(map.0)
        .fetch_all(pool)
        .await?;
    for r in stored {
        let id = r.get::<i64, _>(0) as PointId;
        let n = r.get::<i64, _>(1).max(0) as u32;
        let c = recount.remove(&id).unwrap_or(0);
        if n != c {
            out.push((id, n, c));
        }
    }
    // Observations of points that have no row at all.
    out.extend(recount.into_iter().map(|(id, c)| (id, 0, c)));
    out.sort_unstable();
    Ok(out)
}
