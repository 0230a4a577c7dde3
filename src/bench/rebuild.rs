//! `lifemap bench rebuild`: the start-up cost of rebuilding the in-memory inverted index and
//! covisibility graph from SQLite, per keyframe.
//!
//! The store is filled directly (no HTTP) with keyframes that carry 1000-word BoW vectors and
//! 1000 observations each (every point seen by 5 consecutive keyframes), as a lifelong map's
//! keyframes do; descriptors and keypoints are constant (the rebuild never reads them), so a
//! 100 k-keyframe file is ≈ 10 GB. `--per-transaction` keyframes go in each write transaction:
//! the fill is not what is measured, and large transactions rewrite the postings B-tree (random
//! words) fewer times. The rebuild reads the same rows whatever the transaction size.
//!
//! On PostgreSQL it also times how a second node catches up with one more batch written
//! through the first: by the change log's entry, and by reloading the map.

use std::sync::Arc;
use std::time::Instant;

use crate::geometry::{Camera, Pose};
use crate::indexes::Indexes;
use crate::model::{NewBatch, NewKeyframe, PointSource, VocabularyId, VocabularySource};
use crate::sim::rng::SimRng;
use crate::store::{Backend, Database, MapStore};
use crate::tasks::follow::Follower;

#[derive(Debug, Clone, serde::Serialize)]
pub struct RebuildReport {
    pub keyframes: usize,
    pub words_per_keyframe: usize,
    pub keyframes_per_transaction: usize,
    pub fill_seconds: f64,
    pub rebuild_seconds: f64,
    pub rebuild_seconds_per_100k: f64,
    pub database_bytes: u64,
    /// Where the rebuild's time went.
    pub phases: crate::indexes::LoadPhases,
    /// PostgreSQL only: another node catching up with one more batch.
    pub catch_up: Option<CatchUpReport>,
}

/// A follower catching up with one batch another node wrote, both ways.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CatchUpReport {
    pub batch_keyframes: usize,
    /// Applying the change-log entry (`tasks::follow`): reading and indexing the batch.
    pub applied_seconds: f64,
    /// Reloading the whole map instead.
    pub reload_seconds: f64,
}

/// Bench keyframes: 1000-word random BoW vectors, 1000 landmarks each, every landmark seen by
/// 5 consecutive keyframes.
struct Fill {
    rng: SimRng,
    words: usize,
    next_landmark: u64,
    vocabulary: VocabularyId,
    camera: Camera,
}

impl Fill {
    fn batch(&mut self, label: &str, keyframes: usize) -> NewBatch {
        let mut batch = NewBatch { vocabulary: Some(self.vocabulary), ..NewBatch::default() };
        for i in 0..keyframes {
            let mut bow: Vec<(u32, f32)> = (0..self.words)
                .map(|_| ((self.rng.next_u64() % 1_000_000) as u32, 1.0 / self.words as f32))
                .collect();
            bow.sort_unstable_by_key(|p| p.0);
            bow.dedup_by_key(|p| p.0);
            let first = self.next_landmark.saturating_sub(800);
            let points: Vec<PointSource> =
                (0..1000).map(|k| PointSource::Landmark(first + k)).collect();
            for id in self.next_landmark.max(first)..first + 1000 {
                batch.points.push((id, [0.0, 0.0, 1.0]));
            }
            self.next_landmark = first + 1000;
            batch.keyframes.push(NewKeyframe {
                client_id: format!("kf-{label}-{i}"),
                timestamp: 0.0,
                pose: Pose::identity(),
                camera: self.camera,
                keypoints: vec![
                    crate::features::Keypoint { x: 1.0, y: 1.0, octave: 0, angle: 0.0 };
                    1000
                ],
                descriptors: vec![crate::features::Descriptor::default(); 1000],
                points,
                bow: Some(bow),
                place: None,
            });
        }
        batch
    }
}

/// Fill a store (a SQLite file, or a fresh database of the PostgreSQL server `postgres` names)
/// and time loading it into the in-memory indexes.
pub async fn run(
    keyframes: usize,
    words: usize,
    per_transaction: usize,
    postgres: Option<&str>,
) -> anyhow::Result<RebuildReport> {
    let per_transaction = per_transaction.max(1);
    let dir = tempfile::tempdir()?;
    let db = match postgres {
        Some(server) => Database::Postgres(
            crate::store::postgres::testing::fresh_database(server, "lifemap_rebuild").await?,
        ),
        None => dir.path().join("rebuild.db").into(),
    };
    let backend = Backend::open(&db, None).await?;
    let store: Arc<dyn MapStore> = backend.map_store();
    let map = store.create_map("rebuild").await?.id;
    let session = store.create_session(map, "bench", None, false).await?.id;
    // A tiny stand-in vocabulary: the rebuild only needs *an* active vocabulary to load.
    let docs: Vec<Vec<crate::features::Descriptor>> = (0..4)
        .map(|i| (0..64).map(|j| crate::features::Descriptor([(i * 64 + j) as u8; 32])).collect())
        .collect();
    let vocab =
        crate::vocab::train(&docs, &crate::vocab::TrainParams { depth: 2, ..Default::default() })?;
    let v = store
        .save_vocabulary(
            map,
            VocabularySource::Trained,
            10,
            2,
            vocab.num_words() as u64,
            &vocab.to_dbow2_text(),
        )
        .await?;
    store.activate_vocabulary(map, v.id).await?;
    let mut fill = Fill {
        rng: SimRng::new(3),
        words,
        next_landmark: 0,
        vocabulary: v.id,
        camera: Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480),
    };
    let started = Instant::now();
    for b in 0..keyframes.div_ceil(per_transaction) {
        let n = per_transaction.min(keyframes - b * per_transaction);
        store.insert_keyframes(map, session, fill.batch(&b.to_string(), n)).await?;
    }
    let fill_seconds = started.elapsed().as_secs_f64();
    let database_bytes = match &backend {
        Backend::Sqlite(sqlite) => {
            sqlite.checkpoint().await?;
            sqlite.database_bytes().await?
        }
        Backend::Postgres(_) => store.lifelong_stats(map).await?.database_bytes,
    };
    let t = Instant::now();
    let (indexes, report) = Indexes::load(store.as_ref()).await?;
    let rebuild_seconds = t.elapsed().as_secs_f64();
    anyhow::ensure!(report.indexed_keyframes == keyframes, "rebuilt {report:?}");
    let catch_up = match &db {
        Database::Postgres(url) => {
            Some(catch_up(url, store.clone(), indexes, map, session, &mut fill).await?)
        }
        Database::Sqlite(_) => None,
    };
    Ok(RebuildReport {
        keyframes,
        words_per_keyframe: words,
        keyframes_per_transaction: per_transaction,
        fill_seconds,
        rebuild_seconds,
        rebuild_seconds_per_100k: rebuild_seconds * 100_000.0 / keyframes as f64,
        database_bytes,
        phases: report.phases,
        catch_up,
    })
}

/// Time a follower on `store`'s node catching up with one batch written through a second node.
async fn catch_up(
    url: &str,
    store: Arc<dyn MapStore>,
    indexes: Indexes,
    map: crate::model::MapId,
    session: crate::model::SessionId,
    fill: &mut Fill,
) -> anyhow::Result<CatchUpReport> {
    let Backend::Postgres(follower_store) =
        Backend::open(&Database::Postgres(url.into()), None).await?
    else {
        anyhow::bail!("not a PostgreSQL store");
    };
    let indexes = Arc::new(indexes);
    let versions = crate::store::ChangeFeed::map_versions(follower_store.as_ref()).await?;
    let mut follower =
        Follower::new(follower_store.clone(), follower_store.clone(), indexes.clone(), versions);
    const BATCH: usize = 50;
    let before = indexes.map(map).keyframe_count()?;
    store.insert_keyframes(map, session, fill.batch("catch-up", BATCH)).await?;
    let t = Instant::now();
    let done = follower.catch_up().await?;
    let applied_seconds = t.elapsed().as_secs_f64();
    anyhow::ensure!(done.applied == vec![map], "caught up by {done:?}");
    anyhow::ensure!(indexes.map(map).indexed_keyframes() == before + BATCH, "batch not indexed");
    let t = Instant::now();
    indexes.load_map(store.as_ref(), map).await?;
    let reload_seconds = t.elapsed().as_secs_f64();
    follower_store.close().await;
    Ok(CatchUpReport { batch_keyframes: BATCH, applied_seconds, reload_seconds })
}

impl std::fmt::Display for RebuildReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self;
        writeln!(
            f,
            "rebuild: {} keyframes × {} words: filled in {:.1} s, rebuilt in {:.2} s \
             ({:.1} s per 100 k keyframes), database {} MB",
            r.keyframes,
            r.words_per_keyframe,
            r.fill_seconds,
            r.rebuild_seconds,
            r.rebuild_seconds_per_100k,
            r.database_bytes / 1_000_000
        )?;
        let p = &r.phases;
        write!(
            f,
            "rebuild phases: observations {:.2} s, BoW vectors {:.2} s, covisibility {:.2} s, \
             vocabulary {:.2} s, inverted index {:.2} s",
            p.read_observations, p.read_bows, p.covisibility, p.vocabulary, p.index
        )?;
        if let Some(c) = &r.catch_up {
            write!(
                f,
                "\ncatch-up of another node's {}-keyframe batch: {:.3} s by its change-log entry, \
                 {:.2} s by reloading the map",
                c.batch_keyframes, c.applied_seconds, c.reload_seconds
            )?;
        }
        Ok(())
    }
}
