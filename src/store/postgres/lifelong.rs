//! PostgreSQL side of the lifelong bounds: places and experiences written with a keyframe batch
//! or a merge, and the cull pass (`crate::lifelong::plan_cull`) planned and applied inside one
//! write transaction, so the observer counts it reads are the ones it changes. Rows go in bulk as
//! one array per column.

use std::borrow::Cow;
use std::collections::HashMap;

use sqlx::postgres::PgPool;
use sqlx::{PgConnection, Row};

use super::ROWS_PER_STATEMENT;
use crate::codec;
use crate::lifelong::{
    CullPlan, CullPolicy, ExperienceId, KeyframePoints, ObserverCounts, PlaceKey, PointSet,
    WitnessKey, Witnesses, plan_cull,
};
use crate::model::{GateLineage, KeyframeId, MapId, PointId, SessionId};
use crate::store::{LifelongCounts, RegionAttempts, StoreError, StoreResult, StoredExperience};

/// Keyframe rows per cull read (each carries its observations BLOB).
const KEYFRAMES_PER_READ: usize = 5_000;

/// Place ids resolved within one write transaction (each key is looked up or created once).
#[derive(Default)]
pub(super) struct PlaceIds(HashMap<PlaceKey, i64>);

impl PlaceIds {
    /// Resolve every key of `keys`: the stored places in one read, the missing ones created in
    /// one insert with ids allocated in order of first appearance.
    pub(super) async fn resolve(
        &mut self,
        tx: &mut PgConnection,
        map: MapId,
        keys: impl IntoIterator<Item = PlaceKey>,
    ) -> StoreResult<()> {
        let mut wanted: Vec<PlaceKey> = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for key in keys {
            if !self.0.contains_key(&key) && seen.insert(key) {
                wanted.push(key);
            }
        }
        if wanted.is_empty() {
            return Ok(());
        }
        let (xs, ys, hs) = key_columns(&wanted);
        let rows = sqlx::query(
            "SELECT p.cell_x, p.cell_y, p.heading_bin, p.place_id FROM places p \
             JOIN UNNEST($2::bigint[], $3::bigint[], $4::bigint[]) AS u(x, y, h) \
             ON p.cell_x = u.x AND p.cell_y = u.y AND p.heading_bin = u.h WHERE p.map_id = $1",
        )
        .bind(map.0)
        .bind(&xs)
        .bind(&ys)
        .bind(&hs)
        .fetch_all(&mut *tx)
        .await?;
        for r in rows {
            let key = place_key(r.try_get(0)?, r.try_get(1)?, r.try_get(2)?)?;
            self.0.insert(key, r.try_get(3)?);
        }
        let missing: Vec<PlaceKey> =
            wanted.into_iter().filter(|k| !self.0.contains_key(k)).collect();
        if missing.is_empty() {
            return Ok(());
        }
        let first: i64 = sqlx::query_scalar(
            "SELECT COALESCE(MAX(place_id), 0) + 1 FROM places WHERE map_id = $1",
        )
        .bind(map.0)
        .fetch_one(&mut *tx)
        .await?;
        let ids: Vec<i64> = (first..).take(missing.len()).collect();
        let (xs, ys, hs) = key_columns(&missing);
        sqlx::query(
            "INSERT INTO places (map_id, place_id, cell_x, cell_y, heading_bin) \
             SELECT $1, id, x, y, h FROM UNNEST($2::bigint[], $3::bigint[], $4::bigint[], \
             $5::bigint[]) AS u(id, x, y, h)",
        )
        .bind(map.0)
        .bind(&ids)
        .bind(&xs)
        .bind(&ys)
        .bind(&hs)
        .execute(&mut *tx)
        .await?;
        self.0.extend(missing.into_iter().zip(ids));
        Ok(())
    }

    /// The id of a key [`PlaceIds::resolve`] resolved.
    pub(super) fn get(&self, key: &PlaceKey) -> StoreResult<i64> {
        self.0
            .get(key)
            .copied()
            .ok_or_else(|| StoreError::Backend(format!("place {key:?} was not resolved")))
    }
}

/// `(cell_x, cell_y, heading_bin)` columns of `keys`.
fn key_columns(keys: &[PlaceKey]) -> (Vec<i64>, Vec<i64>, Vec<i64>) {
    let xs = keys.iter().map(|k| i64::from(k.cell_x)).collect();
    let ys = keys.iter().map(|k| i64::from(k.cell_y)).collect();
    let hs = keys.iter().map(|k| i64::from(k.heading_bin)).collect();
    (xs, ys, hs)
}

fn place_key(cell_x: i64, cell_y: i64, heading_bin: i64) -> StoreResult<PlaceKey> {
    let bad = || StoreError::Backend(format!("bad place ({cell_x}, {cell_y}, {heading_bin})"));
    Ok(PlaceKey {
        cell_x: i32::try_from(cell_x).map_err(|_| bad())?,
        cell_y: i32::try_from(cell_y).map_err(|_| bad())?,
        heading_bin: u16::try_from(heading_bin).map_err(|_| bad())?,
    })
}

/// Create one experience per `(place_id, first keyframe, session)` row, with ids allocated in
/// row order; their ids, index-aligned with `rows`.
pub(super) async fn create_experiences(
    tx: &mut PgConnection,
    map: MapId,
    rows: &[(i64, KeyframeId, SessionId)],
    at: f64,
) -> StoreResult<Vec<ExperienceId>> {
    if rows.is_empty() {
        return Ok(Vec::new());
    }
    let first: i64 = sqlx::query_scalar(
        "SELECT COALESCE(MAX(experience_id), 0) + 1 FROM experiences WHERE map_id = $1",
    )
    .bind(map.0)
    .fetch_one(&mut *tx)
    .await?;
    let ids: Vec<i64> = (first..).take(rows.len()).collect();
    let places: Vec<i64> = rows.iter().map(|r| r.0).collect();
    let keyframes: Vec<i64> = rows.iter().map(|r| r.1.0).collect();
    let sessions: Vec<i64> = rows.iter().map(|r| r.2.0).collect();
    sqlx::query(
        "INSERT INTO experiences (map_id, experience_id, place_id, keyframe_id, session_id, \
         created_at) SELECT $1, e, p, k, s, $2 FROM UNNEST($3::bigint[], $4::bigint[], \
         $5::bigint[], $6::bigint[]) AS u(e, p, k, s)",
    )
    .bind(map.0)
    .bind(at)
    .bind(&ids)
    .bind(&places)
    .bind(&keyframes)
    .bind(&sessions)
    .execute(&mut *tx)
    .await?;
    Ok(ids.into_iter().map(|e| ExperienceId(e.max(0) as u64)).collect())
}

/// One visit per verified revisit, on the experience and on its place (an experience listed
/// twice gets two).
pub(super) async fn record_visits(
    tx: &mut PgConnection,
    map: MapId,
    visits: &[ExperienceId],
) -> StoreResult<()> {
    if visits.is_empty() {
        return Ok(());
    }
    let ids: Vec<i64> = visits.iter().map(|e| e.0 as i64).collect();
    sqlx::query(
        "UPDATE experiences SET visits = experiences.visits + u.n \
         FROM (SELECT id, COUNT(*) AS n FROM UNNEST($2::bigint[]) AS v(id) GROUP BY id) AS u \
         WHERE experiences.map_id = $1 AND experiences.experience_id = u.id",
    )
    .bind(map.0)
    .bind(&ids)
    .execute(&mut *tx)
    .await?;
    sqlx::query(
        "UPDATE places SET visits = places.visits + u.n \
         FROM (SELECT e.place_id, COUNT(*) AS n FROM UNNEST($2::bigint[]) AS v(id) \
         JOIN experiences e ON e.map_id = $1 AND e.experience_id = v.id GROUP BY e.place_id) AS u \
         WHERE places.map_id = $1 AND places.place_id = u.place_id",
    )
    .bind(map.0)
    .bind(&ids)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// The stored experiences of one place with the keyframes that witness each.
pub(super) async fn place_experiences(
    pool: &PgPool,
    map: MapId,
    key: &PlaceKey,
) -> StoreResult<Vec<StoredExperience>> {
    let rows = sqlx::query(
        "SELECT e.experience_id, e.session_id, e.visits, k.keyframe_id FROM places p \
         JOIN experiences e ON e.map_id = p.map_id AND e.place_id = p.place_id \
         LEFT JOIN keyframes k ON k.map_id = e.map_id AND k.experience_id = e.experience_id \
         WHERE p.map_id = $1 AND p.cell_x = $2 AND p.cell_y = $3 AND p.heading_bin = $4 \
         ORDER BY e.experience_id, k.keyframe_id",
    )
    .bind(map.0)
    .bind(i64::from(key.cell_x))
    .bind(i64::from(key.cell_y))
    .bind(i64::from(key.heading_bin))
    .fetch_all(pool)
    .await?;
    let mut out: Vec<StoredExperience> = Vec::new();
    for r in rows {
        let id = ExperienceId(r.try_get::<i64, _>(0)?.max(0) as u64);
        if out.last().map(|e| e.id) != Some(id) {
            out.push(StoredExperience {
                id,
                session: SessionId(r.try_get(1)?),
                visits: r.try_get::<i64, _>(2)?.max(0) as u64,
                keyframes: Vec::new(),
            });
        }
        if let (Some(last), Some(kf)) = (out.last_mut(), r.try_get::<Option<i64>, _>(3)?) {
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
    tx: &mut PgConnection,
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
            message: "min_point_observers > 1 is not supported: the store keeps every point \
                      that still has an observer"
                .into(),
        });
    }
    let ids: Vec<KeyframeId> = match candidates {
        Some(c) => c.to_vec(),
        None => sqlx::query_scalar::<_, i64>(
            "SELECT keyframe_id FROM keyframes WHERE map_id = $1 ORDER BY keyframe_id",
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
    for chunk in ids.chunks(KEYFRAMES_PER_READ) {
        let mut chunk: Vec<i64> = chunk.iter().map(|k| k.0).collect();
        chunk.sort_unstable();
        chunk.dedup();
        // Index probes per id (the `store::postgres` module doc says why).
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.observations, k.experience_id, p.cell_x, p.cell_y, \
             p.heading_bin FROM UNNEST($2::bigint[]) AS u(id) CROSS JOIN LATERAL (SELECT \
             keyframe_id, observations, experience_id, place_id FROM keyframes WHERE map_id = $1 \
             AND keyframe_id >= u.id AND keyframe_id <= u.id ORDER BY keyframe_id LIMIT 1) AS k \
             LEFT JOIN LATERAL (SELECT cell_x, cell_y, heading_bin FROM places WHERE map_id = $1 \
             AND place_id >= k.place_id AND place_id <= k.place_id ORDER BY place_id LIMIT 1) AS p \
             ON true",
        )
        .bind(map.0)
        .bind(&chunk)
        .fetch_all(&mut *tx)
        .await?;
        for r in rows {
            let kf = KeyframeId(r.try_get(0)?);
            let obs = codec::observations_from_blob(r.try_get::<&[u8], _>(1)?)?;
            view.points.insert(kf, PointSet::from_observations(&obs));
            let cell: Option<i64> = r.try_get(3)?;
            if let Some(cell_x) = cell {
                let place = place_key(cell_x, r.try_get(4)?, r.try_get(5)?)?;
                let experience =
                    r.try_get::<Option<i64>, _>(2)?.map(|e| ExperienceId(e.max(0) as u64));
                view.witness.insert(kf, WitnessKey { place, experience });
            }
            present.push(kf);
        }
    }
    // Unknown candidates (already culled or deleted) are skipped, not an error: uploads race
    // with on-demand passes.
    let order: HashMap<KeyframeId, usize> = ids.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    present.sort_unstable_by_key(|k| order.get(k).copied().unwrap_or(usize::MAX));

    let mut all_points: Vec<i64> =
        view.points.values().flat_map(|s| s.iter()).map(i64::from).collect();
    all_points.sort_unstable();
    all_points.dedup();
    for chunk in all_points.chunks(ROWS_PER_STATEMENT) {
        let rows = sqlx::query(
            "SELECT p.point_id, p.observers FROM UNNEST($2::bigint[]) AS u(id) CROSS JOIN LATERAL \
             (SELECT point_id, observers FROM map_points WHERE map_id = $1 AND point_id = u.id \
             LIMIT 1) AS p",
        )
        .bind(map.0)
        .bind(chunk)
        .fetch_all(&mut *tx)
        .await?;
        for r in rows {
            let id = point_id(r.try_get(0)?)?;
            view.observers.insert(id, r.try_get::<i64, _>(1)?.clamp(0, i64::from(u32::MAX)) as u32);
        }
    }
    // Witness counts: per experience when the keyframe has one, else the keyframes the pass
    // read of the place (a place without experience rows).
    let mut experiences: Vec<i64> =
        view.witness.values().filter_map(|w| w.experience.map(|e| e.0 as i64)).collect();
    experiences.sort_unstable();
    experiences.dedup();
    let mut per_experience: HashMap<u64, u32> = HashMap::new();
    for chunk in experiences.chunks(ROWS_PER_STATEMENT) {
        // A count per experience, each from its range of `keyframes_experience`.
        let rows = sqlx::query(
            "SELECT u.e, c.n FROM UNNEST($2::bigint[]) AS u(e) CROSS JOIN LATERAL \
             (SELECT COUNT(*) AS n FROM keyframes WHERE map_id = $1 AND experience_id = u.e) AS c",
        )
        .bind(map.0)
        .bind(chunk)
        .fetch_all(&mut *tx)
        .await?;
        for r in rows {
            per_experience.insert(
                r.try_get::<i64, _>(0)?.max(0) as u64,
                r.try_get::<i64, _>(1)?.clamp(0, i64::from(u32::MAX)) as u32,
            );
        }
    }
    for key in view.witness.values() {
        let n = match key.experience {
            Some(e) => per_experience.get(&e.0).copied().unwrap_or(0),
            None => 0,
        };
        view.witnesses.insert(*key, n);
    }
    for key in view.witness.values().filter(|k| k.experience.is_none()) {
        *view.witnesses.entry(*key).or_insert(0) += 1;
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

fn point_id(id: i64) -> StoreResult<PointId> {
    PointId::try_from(id).map_err(|_| StoreError::Backend(format!("bad point id {id}")))
}

/// Apply a cull plan inside the caller's transaction.
async fn apply(tx: &mut PgConnection, map: MapId, plan: &CullPlan) -> StoreResult<()> {
    let removed: Vec<i64> = plan.remove.iter().map(|k| k.0).collect();
    // Postings of the removed keyframes, by their full key (from their BoW rows, one per
    // keyframe and vocabulary), so the delete walks the postings' primary key.
    let bows = sqlx::query(
        "SELECT b.keyframe_id, b.vocabulary_id, b.words FROM UNNEST($2::bigint[]) AS u(id) \
         JOIN bow_vectors b ON b.map_id = $1 AND b.keyframe_id = u.id",
    )
    .bind(map.0)
    .bind(&removed)
    .fetch_all(&mut *tx)
    .await?;
    let mut postings: Vec<(i64, i64, i64)> = Vec::new();
    for r in bows {
        let (kf, vocabulary): (i64, i64) = (r.try_get(0)?, r.try_get(1)?);
        let words = codec::bow_from_blob(r.try_get::<&[u8], _>(2)?)?;
        postings.extend(words.iter().map(|(w, _)| (vocabulary, i64::from(*w), kf)));
    }
    postings.sort_unstable_by_key(|&(v, w, k)| (v, k, w));
    for chunk in postings.chunks(ROWS_PER_STATEMENT) {
        let vocabularies: Vec<i64> = chunk.iter().map(|p| p.0).collect();
        let words: Vec<i64> = chunk.iter().map(|p| p.1).collect();
        let keyframes: Vec<i64> = chunk.iter().map(|p| p.2).collect();
        sqlx::query(
            "DELETE FROM postings USING UNNEST($2::bigint[], $3::bigint[], $4::bigint[]) \
             AS u(v, w, k) WHERE postings.map_id = $1 AND postings.vocabulary_id = u.v \
             AND postings.word = u.w AND postings.keyframe_id = u.k",
        )
        .bind(map.0)
        .bind(&vocabularies)
        .bind(&words)
        .bind(&keyframes)
        .execute(&mut *tx)
        .await?;
    }
    for sql in [
        // Remembered first, so a retry of the batch that brought them is a duplicate.
        "INSERT INTO retired_client_ids (map_id, session_id, client_id, reason) \
         SELECT $1, k.session_id, k.client_id, 'culled' FROM UNNEST($2::bigint[]) AS u(id) \
         CROSS JOIN LATERAL (SELECT session_id, client_id FROM keyframes WHERE map_id = $1 \
         AND keyframe_id >= u.id AND keyframe_id <= u.id ORDER BY keyframe_id LIMIT 1) AS k \
         ON CONFLICT DO NOTHING",
        "DELETE FROM bow_vectors USING UNNEST($2::bigint[]) AS u(id) \
         WHERE bow_vectors.map_id = $1 AND bow_vectors.keyframe_id = u.id",
        "DELETE FROM keyframes USING UNNEST($2::bigint[]) AS u(id) \
         WHERE keyframes.map_id = $1 AND keyframes.keyframe_id = u.id",
    ] {
        sqlx::query(sql).bind(map.0).bind(&removed).execute(&mut *tx).await?;
    }
    if !plan.decrements.is_empty() {
        let points: Vec<i64> = plan.decrements.iter().map(|(p, _)| i64::from(*p)).collect();
        let amounts: Vec<i64> = plan.decrements.iter().map(|(_, n)| i64::from(*n)).collect();
        sqlx::query(
            "UPDATE map_points SET observers = map_points.observers - u.d \
             FROM UNNEST($2::bigint[], $3::bigint[]) AS u(id, d) \
             WHERE map_points.map_id = $1 AND map_points.point_id = u.id",
        )
        .bind(map.0)
        .bind(&points)
        .bind(&amounts)
        .execute(&mut *tx)
        .await?;
    }
    if !plan.delete_points.is_empty() {
        let points: Vec<i64> = plan.delete_points.iter().map(|p| i64::from(*p)).collect();
        sqlx::query(
            "DELETE FROM map_points USING UNNEST($2::bigint[]) AS u(id) \
             WHERE map_points.map_id = $1 AND map_points.point_id = u.id",
        )
        .bind(map.0)
        .bind(&points)
        .execute(&mut *tx)
        .await?;
    }
    // The latest growth sample counts what the map holds after this pass.
    sqlx::query(
        "UPDATE map_growth SET keyframes = GREATEST(keyframes - $1, 0) WHERE map_id = $2 \
         AND sample_id = (SELECT MAX(sample_id) FROM map_growth WHERE map_id = $2)",
    )
    .bind(plan.remove.len() as i64)
    .bind(map.0)
    .execute(&mut *tx)
    .await?;
    // An experience keeps a representative that still exists (the guard left it one witness).
    // No index has experiences.keyframe_id: a hash join, not `= ANY($2)`'s search per row.
    sqlx::query(
        "UPDATE experiences SET keyframe_id = (SELECT MIN(k.keyframe_id) FROM keyframes k \
         WHERE k.map_id = experiences.map_id AND k.experience_id = experiences.experience_id) \
         FROM (SELECT DISTINCT id FROM UNNEST($2::bigint[]) AS u(id)) AS u \
         WHERE experiences.map_id = $1 AND experiences.keyframe_id = u.id",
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
    tx: &mut PgConnection,
    map: MapId,
    session: SessionId,
    travelled: &[[f64; 3]],
    at: f64,
) -> StoreResult<()> {
    let last: Option<Vec<u8>> = sqlx::query_scalar(
        "SELECT last_position FROM sessions WHERE map_id = $1 AND session_id = $2",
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
        "UPDATE sessions SET distance_m = distance_m + $1, last_position = $2 \
         WHERE map_id = $3 AND session_id = $4",
    )
    .bind(distance)
    .bind(previous.map(|p| codec::position_to_blob(&p)))
    .bind(map.0)
    .bind(session.0)
    .execute(&mut *tx)
    .await?;
    sqlx::query(
        "INSERT INTO map_growth (map_id, sample_id, at, distance_m, keyframes, session_id, \
         session_distance_m, session_keyframes) \
         SELECT $1, COALESCE((SELECT MAX(sample_id) FROM map_growth WHERE map_id = $1), 0) + 1, \
         $2, (SELECT COALESCE(SUM(distance_m), 0) FROM sessions WHERE map_id = $1), \
         (SELECT COUNT(*) FROM keyframes WHERE map_id = $1), $3, \
         (SELECT distance_m FROM sessions WHERE map_id = $1 AND session_id = $3), \
         (SELECT COUNT(*) FROM keyframes WHERE map_id = $1 AND session_id = $3)",
    )
    .bind(map.0)
    .bind(at)
    .bind(session.0)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// Store the novelty gate's hysteresis state of `session` after a batch.
pub(super) async fn record_lineage(
    tx: &mut PgConnection,
    map: MapId,
    session: SessionId,
    lineage: Option<GateLineage>,
) -> StoreResult<()> {
    sqlx::query(
        "UPDATE sessions SET gate_owner = $1, gate_misses = $2 WHERE map_id = $3 \
         AND session_id = $4",
    )
    .bind(lineage.map(|l| l.owner.0))
    .bind(lineage.map_or(0, |l| i64::try_from(l.misses).unwrap_or(i64::MAX)))
    .bind(map.0)
    .bind(session.0)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// Samples the dashboard fits c_q over: the most recent attempts.
const COST_SAMPLES: i64 = 2000;

pub(super) async fn stats(pool: &PgPool, map: MapId) -> StoreResult<LifelongCounts> {
    let mut out = LifelongCounts::default();
    let per_place: Vec<i64> = sqlx::query_scalar(
        "SELECT (SELECT COUNT(*) FROM experiences e WHERE e.map_id = p.map_id \
         AND e.place_id = p.place_id) FROM places p WHERE p.map_id = $1 ORDER BY p.place_id",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?;
    out.places = per_place.len() as u64;
    out.experiences_per_place =
        per_place.iter().map(|&n| n.clamp(0, i64::from(u32::MAX)) as u32).collect();
    out.experiences = per_place.iter().map(|&n| n.max(0) as u64).sum();
    out.place_visits = sqlx::query_scalar::<_, i64>(
        "SELECT COALESCE(SUM(visits), 0)::bigint FROM places WHERE map_id = $1",
    )
    .bind(map.0)
    .fetch_one(pool)
    .await?
    .max(0) as u64;
    // Statuses in byte order, as SQLite sorts them.
    for r in sqlx::query(
        "SELECT status, COUNT(*) FROM reloc_attempts WHERE map_id = $1 GROUP BY status \
         ORDER BY status COLLATE \"C\"",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?
    {
        out.attempts_by_status.push((r.try_get(0)?, r.try_get::<i64, _>(1)?.max(0) as u64));
    }
    for r in sqlx::query(
        "SELECT region_x, region_y, COUNT(*), COUNT(*) FILTER (WHERE status = 'localized') \
         FROM reloc_attempts WHERE map_id = $1 AND region_x IS NOT NULL \
         AND region_y IS NOT NULL GROUP BY region_x, region_y ORDER BY region_x, region_y",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?
    {
        out.regions.push(RegionAttempts {
            cell_x: r.try_get(0)?,
            cell_y: r.try_get(1)?,
            attempts: r.try_get::<i64, _>(2)?.max(0) as u64,
            localized: r.try_get::<i64, _>(3)?.max(0) as u64,
        });
    }
    for r in sqlx::query(
        "SELECT map_keyframes, latency_us FROM reloc_attempts WHERE map_id = $1 \
         AND map_keyframes > 0 ORDER BY attempt_id DESC LIMIT $2",
    )
    .bind(map.0)
    .bind(COST_SAMPLES)
    .fetch_all(pool)
    .await?
    {
        out.cost_samples
            .push((r.try_get::<i64, _>(0)?.max(0) as u64, r.try_get::<i64, _>(1)? as f64 * 1e-6));
    }
    for r in sqlx::query(
        "SELECT distance_m, keyframes FROM map_growth WHERE map_id = $1 ORDER BY sample_id",
    )
    .bind(map.0)
    .fetch_all(pool)
    .await?
    {
        out.growth.push((r.try_get(0)?, r.try_get::<i64, _>(1)?.max(0) as u64));
    }
    out.distance_m = sqlx::query_scalar(
        "SELECT COALESCE(SUM(distance_m), 0)::double precision FROM sessions WHERE map_id = $1",
    )
    .bind(map.0)
    .fetch_one(pool)
    .await?;
    let bytes: i64 =
        sqlx::query_scalar("SELECT pg_database_size(current_database())").fetch_one(pool).await?;
    out.database_bytes = bytes.max(0) as u64;
    Ok(out)
}

pub(super) async fn observer_audit(
    pool: &PgPool,
    map: MapId,
) -> StoreResult<Vec<(PointId, u32, u32)>> {
    let mut recount: HashMap<PointId, u32> = HashMap::new();
    let rows = sqlx::query("SELECT observations FROM keyframes WHERE map_id = $1")
        .bind(map.0)
        .fetch_all(pool)
        .await?;
    for r in rows {
        let obs = codec::observations_from_blob(r.try_get::<&[u8], _>(0)?)?;
        for p in PointSet::from_observations(&obs).iter() {
            *recount.entry(p).or_insert(0) += 1;
        }
    }
    let mut out = Vec::new();
    let stored = sqlx::query("SELECT point_id, observers FROM map_points WHERE map_id = $1")
        .bind(map.0)
        .fetch_all(pool)
        .await?;
    for r in stored {
        let id = point_id(r.try_get(0)?)?;
        let n = r.try_get::<i64, _>(1)?.clamp(0, i64::from(u32::MAX)) as u32;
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

/// Builders and row counts shared by the PostgreSQL store tests of this directory.
#[cfg(test)]
pub(in crate::store::postgres) mod test_support {
    use crate::features::{Descriptor, Keypoint};
    use crate::geometry::{Camera, Pose};
    use crate::model::{MapId, NewBatch, NewKeyframe, PointSource};
    use crate::store::PostgresStore;

    /// A keyframe observing `landmarks` (one keypoint each) plus one depth keypoint.
    pub fn keyframe(client_id: &str, landmarks: &[u64]) -> NewKeyframe {
        let mut points: Vec<PointSource> =
            landmarks.iter().map(|&l| PointSource::Landmark(l)).collect();
        points.push(PointSource::Depth(2.5));
        let n = points.len();
        NewKeyframe {
            client_id: client_id.into(),
            timestamp: 1.5,
            pose: Pose::translation(1.0, 2.0, 3.0),
            camera: Camera::pinhole(500.0, 500.0, 320.0, 240.0, 640, 480),
            keypoints: (0..n)
                .map(|i| Keypoint { x: i as f32, y: 2.0, octave: 1, angle: 0.5 })
                .collect(),
            descriptors: (0..n).map(|i| Descriptor([i as u8; 32])).collect(),
            points,
            bow: None,
            place: None,
        }
    }

    /// The textbook's six keyframes (KF2 is redundant: each of its points is seen by three
    /// others), each with a BoW vector under an active vocabulary.
    pub fn textbook() -> NewBatch {
        let sets: [&[u64]; 6] = [
            &[1, 2, 3, 4, 5],
            &[2, 3, 4, 5, 6],
            &[3, 4, 5, 6],
            &[3, 4, 5, 6, 7],
            &[4, 5, 6, 7, 8],
            &[20, 21, 22, 23, 24],
        ];
        let mut b = batch(
            sets.iter()
                .enumerate()
                .map(|(i, s)| {
                    let mut k = keyframe(&format!("KF{i}"), s);
                    k.bow = Some(vec![(i as u32, 0.5), (50, 0.25)]);
                    k
                })
                .collect(),
        );
        b.vocabulary = Some(crate::model::VocabularyId(1));
        b
    }

    /// A batch of `keyframes` with a position for every landmark they observe.
    pub fn batch(keyframes: Vec<NewKeyframe>) -> NewBatch {
        let mut landmarks: Vec<u64> = keyframes
            .iter()
            .flat_map(|k| &k.points)
            .filter_map(|p| match p {
                PointSource::Landmark(l) => Some(*l),
                _ => None,
            })
            .collect();
        landmarks.sort_unstable();
        landmarks.dedup();
        let travelled = keyframes
            .iter()
            .enumerate()
            .map(|(i, k)| (k.client_id.clone(), [i as f64, 0.0, 0.0]))
            .collect();
        NewBatch {
            points: landmarks.iter().map(|&l| (l, [l as f64, 1.0, 2.0])).collect(),
            keyframes,
            travelled,
            ..NewBatch::default()
        }
    }

    /// The trigger-kept `map_sizes` row of `map` equals a count of the map's rows.
    pub async fn assert_sizes_match_rows(store: &PostgresStore, map: MapId) {
        type Sizes = (i64, i64, i64, i64, i64, i64);
        let kept: Sizes = sqlx::query_as(
            "SELECT sessions, keyframes, keyframe_bytes, map_points, places, experiences \
             FROM map_sizes WHERE map_id = $1",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("sizes");
        let counted: Sizes = sqlx::query_as(
            "SELECT (SELECT count(*) FROM sessions WHERE map_id = $1), \
             (SELECT count(*) FROM keyframes WHERE map_id = $1), \
             (SELECT COALESCE(sum(keyframe_bytes(k)), 0)::bigint FROM keyframes k \
              WHERE map_id = $1), \
             (SELECT count(*) FROM map_points WHERE map_id = $1), \
             (SELECT count(*) FROM places WHERE map_id = $1), \
             (SELECT count(*) FROM experiences WHERE map_id = $1)",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("counts");
        assert_eq!(kept, counted, "(sessions, keyframes, bytes, points, places, experiences)");
    }

    /// Rows of `table` in `map`.
    pub async fn rows(store: &PostgresStore, table: &str, map: MapId) -> i64 {
        let sql = format!("SELECT COUNT(*) FROM {table} WHERE map_id = $1");
        sqlx::query_scalar(sqlx::AssertSqlSafe(sql))
            .bind(map.0)
            .fetch_one(store.pool())
            .await
            .expect("count rows")
    }

    /// Row counts of every table a write touches, to show that a refused write stored nothing.
    pub async fn snapshot(store: &PostgresStore, map: MapId) -> Vec<(&'static str, i64)> {
        let mut out = Vec::new();
        for table in [
            "sessions",
            "keyframes",
            "map_points",
            "places",
            "experiences",
            "bow_vectors",
            "postings",
            "retired_client_ids",
            "map_growth",
            "map_changes",
            "reloc_attempts",
        ] {
            out.push((table, rows(store, table, map).await));
        }
        let counters: (i64, i64, i64) = sqlx::query_as(
            "SELECT next_session, next_keyframe, next_point FROM maps WHERE map_id = $1",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("map counters");
        out.push(("next_keyframe", counters.1));
        out.push(("next_point", counters.2));
        let observers: i64 = sqlx::query_scalar(
            "SELECT COALESCE(SUM(observers), 0)::bigint FROM map_points WHERE map_id = $1",
        )
        .bind(map.0)
        .fetch_one(store.pool())
        .await
        .expect("observers");
        out.push(("observers", observers));
        out
    }

    /// The kinds in `map`'s change log, oldest first.
    pub async fn changes(store: &PostgresStore, map: MapId) -> Vec<String> {
        sqlx::query_scalar("SELECT kind FROM map_changes WHERE map_id = $1 ORDER BY seq")
            .bind(map.0)
            .fetch_all(store.pool())
            .await
            .expect("change log")
    }
}
