//! `VocabularyStore` for PostgreSQL: vocabularies, BoW vectors and posting lists.

use super::*;
use crate::store::VocabularyStore;

/// Keyframes of `map` (to size the start-up loads).
async fn count_keyframes(pool: &PgPool, map: MapId) -> StoreResult<usize> {
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM keyframes WHERE map_id = $1")
        .bind(map.0)
        .fetch_one(pool)
        .await?;
    Ok(usize::try_from(n).unwrap_or(0))
}

/// The next row of a streamed query (`None` at the end).
async fn next_row(
    rows: &mut futures_core::stream::BoxStream<'_, Result<PgRow, sqlx::Error>>,
) -> StoreResult<Option<PgRow>> {
    Ok(std::future::poll_fn(|cx| rows.as_mut().poll_next(cx)).await.transpose()?)
}

#[async_trait]
impl VocabularyStore for PostgresStore {
    async fn save_vocabulary(
        &self,
        map: MapId,
        source: VocabularySource,
        k: u32,
        levels: u32,
        words: u64,
        text: &str,
    ) -> StoreResult<VocabularyInfo> {
        let words_i64 = i64::try_from(words).map_err(|_| StoreError::Invalid {
            code: "invalid_vocabulary",
            message: format!("{words} words do not fit the store"),
        })?;
        let mut tx = self.begin_write(map).await?;
        Self::require_map(&mut tx, map).await?;
        let next: i64 = sqlx::query_scalar(
            "SELECT COALESCE(MAX(vocabulary_id), 0) + 1 FROM vocabularies WHERE map_id = $1",
        )
        .bind(map.0)
        .fetch_one(&mut *tx)
        .await?;
        let created_at = now();
        sqlx::query(
            "INSERT INTO vocabularies (map_id, vocabulary_id, k, levels, words, source, active, \
             created_at, tree) VALUES ($1, $2, $3, $4, $5, $6, 0, $7, $8)",
        )
        .bind(map.0)
        .bind(next)
        .bind(i64::from(k))
        .bind(i64::from(levels))
        .bind(words_i64)
        .bind(source.as_str())
        .bind(created_at)
        .bind(text.as_bytes())
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(VocabularyInfo {
            id: VocabularyId(next),
            k,
            levels,
            words,
            source,
            active: false,
            created_at,
        })
    }

    async fn active_vocabulary(&self, map: MapId) -> StoreResult<Option<(VocabularyInfo, String)>> {
        let row = sqlx::query(
            "SELECT vocabulary_id, k, levels, words, source, active, created_at, tree \
             FROM vocabularies WHERE map_id = $1 AND active = 1",
        )
        .bind(map.0)
        .fetch_optional(&self.pool)
        .await?;
        match row {
            None if !self.map_exists(map).await? => Err(StoreError::NotFound { what: "map" }),
            None => Ok(None),
            Some(r) => {
                let text = String::from_utf8(r.get::<Vec<u8>, _>("tree"))
                    .map_err(|_| StoreError::Backend("vocabulary text is not UTF-8".into()))?;
                Ok(Some((vocabulary_from_row(&r)?, text)))
            }
        }
    }

    async fn active_vocabulary_id(&self, map: MapId) -> StoreResult<Option<VocabularyId>> {
        let id: Option<i64> = sqlx::query_scalar(
            "SELECT vocabulary_id FROM vocabularies WHERE map_id = $1 AND active = 1",
        )
        .bind(map.0)
        .fetch_optional(&self.pool)
        .await?;
        Ok(id.map(VocabularyId))
    }

    async fn activate_vocabulary(&self, map: MapId, vocabulary: VocabularyId) -> StoreResult<()> {
        let mut tx = self.begin_write(map).await?;
        // An unknown vocabulary (or map) changes nothing: the others stay as they are.
        let exists: Option<i64> = sqlx::query_scalar(
            "SELECT vocabulary_id FROM vocabularies WHERE map_id = $1 AND vocabulary_id = $2",
        )
        .bind(map.0)
        .bind(vocabulary.0)
        .fetch_optional(&mut *tx)
        .await?;
        if exists.is_none() {
            return Err(StoreError::NotFound { what: "vocabulary" });
        }
        sqlx::query(
            "UPDATE vocabularies SET active = CASE WHEN vocabulary_id = $1 THEN 1 ELSE 0 END \
             WHERE map_id = $2",
        )
        .bind(vocabulary.0)
        .bind(map.0)
        .execute(&mut *tx)
        .await?;
        for sql in [
            "DELETE FROM postings WHERE map_id = $1 AND vocabulary_id <> $2",
            "DELETE FROM bow_vectors WHERE map_id = $1 AND vocabulary_id <> $2",
            "DELETE FROM vocabularies WHERE map_id = $1 AND vocabulary_id <> $2",
        ] {
            sqlx::query(sql).bind(map.0).bind(vocabulary.0).execute(&mut *tx).await?;
        }
        record_change(&mut tx, &self.node, map, Change::Vocabulary).await?;
        tx.commit().await?;
        Ok(())
    }

    async fn keyframes_to_index(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
        after: KeyframeId,
        limit: usize,
    ) -> StoreResult<Vec<(KeyframeId, Vec<Descriptor>)>> {
        let rows = sqlx::query(
            "SELECT k.keyframe_id, k.descriptors FROM keyframes k WHERE k.map_id = $1 \
             AND k.keyframe_id > $2 AND NOT EXISTS (SELECT 1 FROM bow_vectors b \
             WHERE b.map_id = k.map_id AND b.keyframe_id = k.keyframe_id \
             AND b.vocabulary_id = $3) ORDER BY k.keyframe_id LIMIT $4",
        )
        .bind(map.0)
        .bind(after.0)
        .bind(vocabulary.0)
        .bind(i64::try_from(limit).unwrap_or(i64::MAX))
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok((KeyframeId(r.get(0)), codec::descriptors_from_blob(r.get::<&[u8], _>(1))?))
            })
            .collect()
    }

    async fn write_bows(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
        rows: &[(KeyframeId, Vec<(u32, f32)>)],
    ) -> StoreResult<usize> {
        if rows.is_empty() {
            return Ok(0);
        }
        let mut tx = self.begin_write(map).await?;
        // Only keyframes that still exist and are not indexed yet (idempotent re-runs): one
        // statement for the whole set, two index probes per id (the `store::postgres` module
        // doc says why).
        let ids: Vec<i64> = rows.iter().map(|(kf, _)| kf.0).collect();
        let writable: HashSet<i64> = sqlx::query_scalar::<_, i64>(
            "SELECT k.keyframe_id FROM UNNEST($2::bigint[]) AS u(id) CROSS JOIN LATERAL \
             (SELECT keyframe_id FROM keyframes WHERE map_id = $1 AND keyframe_id >= u.id \
             AND keyframe_id <= u.id ORDER BY keyframe_id LIMIT 1) AS k \
             LEFT JOIN LATERAL (SELECT 1 AS indexed FROM bow_vectors WHERE map_id = $1 \
             AND keyframe_id = u.id AND vocabulary_id = $3 LIMIT 1) AS b ON true \
             WHERE b.indexed IS NULL",
        )
        .bind(map.0)
        .bind(&ids)
        .bind(vocabulary.0)
        .fetch_all(&mut *tx)
        .await?
        .into_iter()
        .collect();
        let live: Vec<(KeyframeId, &[(u32, f32)])> = rows
            .iter()
            .filter(|(kf, _)| writable.contains(&kf.0))
            .map(|(kf, words)| (*kf, words.as_slice()))
            .collect();
        if live.is_empty() {
            return Ok(0);
        }
        insert_bows(&mut tx, map, vocabulary, &live).await?;
        // Nodes hold only the active vocabulary's postings: rows under another one (a re-index
        // before its activation) change no index, and the activation is logged itself.
        if vocabulary_is_active(&mut tx, map, vocabulary).await? {
            let indexed: Vec<KeyframeId> = live.iter().map(|(kf, _)| *kf).collect();
            record_change(&mut tx, &self.node, map, Change::Indexed(&indexed)).await?;
        }
        tx.commit().await?;
        Ok(live.len())
    }

    async fn load_bows(
        &self,
        map: MapId,
        vocabulary: VocabularyId,
    ) -> StoreResult<Vec<(KeyframeId, Vec<(u32, f32)>)>> {
        let n = count_keyframes(&self.pool, map).await?;
        let mut out = Vec::with_capacity(n);
        let mut rows = sqlx::query(
            "SELECT keyframe_id, words FROM bow_vectors WHERE map_id = $1 \
             AND vocabulary_id = $2 ORDER BY keyframe_id",
        )
        .bind(map.0)
        .bind(vocabulary.0)
        .fetch(&self.pool);
        // Streamed: each row is decoded as it arrives and never held twice.
        while let Some(r) = next_row(&mut rows).await? {
            out.push((KeyframeId(r.get(0)), codec::bow_from_blob(r.get::<&[u8], _>(1))?));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::super::keyframes::tests::insert_keyframe;
    use super::*;
    use crate::store::prelude::*;

    async fn rows(store: &PostgresStore, table: &str, map: MapId, vocabulary: i64) -> i64 {
        let sql = format!("SELECT COUNT(*) FROM {table} WHERE map_id = $1 AND vocabulary_id = $2");
        sqlx::query_scalar(sqlx::AssertSqlSafe(sql))
            .bind(map.0)
            .bind(vocabulary)
            .fetch_one(store.pool())
            .await
            .expect("count")
    }

    async fn changes(store: &PostgresStore, map: MapId) -> Vec<String> {
        sqlx::query_scalar("SELECT kind FROM map_changes WHERE map_id = $1 ORDER BY seq")
            .bind(map.0)
            .fetch_all(store.pool())
            .await
            .expect("changes")
    }

    #[tokio::test]
    async fn vocabularies_are_saved_inactive_and_activation_drops_the_others() {
        let Some(store) = super::super::testing::fresh_store("vocabulary").await else { return };
        let map = store.create_map("m").await.expect("map").id;
        let other = store.create_map("other").await.expect("map").id;
        assert_eq!(store.active_vocabulary(map).await.expect("none"), None);
        assert_eq!(store.active_vocabulary_id(map).await.expect("none"), None);
        let gone = MapId(other.0 + 1);
        assert!(matches!(
            store.active_vocabulary(gone).await,
            Err(StoreError::NotFound { what: "map" })
        ));
        assert!(matches!(
            store.save_vocabulary(gone, VocabularySource::Trained, 10, 6, 1, "t").await,
            Err(StoreError::NotFound { what: "map" })
        ));

        let v1 = store
            .save_vocabulary(map, VocabularySource::Trained, 10, 6, 1_000_000, "tree one")
            .await
            .expect("v1");
        let v2 = store
            .save_vocabulary(map, VocabularySource::Imported, 8, 3, 512, "tree two")
            .await
            .expect("v2");
        let w1 = store
            .save_vocabulary(other, VocabularySource::Trained, 10, 2, 100, "other tree")
            .await
            .expect("w1");
        // Vocabulary ids are per map.
        assert_eq!((v1.id, v2.id, w1.id), (VocabularyId(1), VocabularyId(2), VocabularyId(1)));
        assert!(!v1.active && !v2.active);
        assert_eq!(store.active_vocabulary_id(map).await.expect("none"), None);

        let s = store.create_session(map, "r", None, false).await.expect("session").id;
        for id in 1..=3 {
            insert_keyframe(&store, map, s, id, id as f64, Pose::identity(), &[None, None], None)
                .await;
        }
        store.activate_vocabulary(map, v1.id).await.expect("activate v1");
        // Activation drops the map's other vocabularies, v2 included.
        assert_eq!(rows(&store, "vocabularies", map, v2.id.0).await, 0);
        assert!(matches!(
            store.activate_vocabulary(map, v2.id).await,
            Err(StoreError::NotFound { what: "vocabulary" })
        ));
        let rows1 =
            vec![(KeyframeId(1), vec![(1, 0.25), (4, 0.75)]), (KeyframeId(2), vec![(4, 1.0)])];
        assert_eq!(store.write_bows(map, v1.id, &rows1).await.expect("bows"), 2);
        let (info, text) = store.active_vocabulary(map).await.expect("active").expect("some");
        assert_eq!(info, VocabularyInfo { active: true, ..v1.clone() });
        assert_eq!(text, "tree one");
        store.activate_vocabulary(other, w1.id).await.expect("activate w1");

        // An unknown vocabulary is refused and changes nothing.
        assert!(matches!(
            store.activate_vocabulary(map, VocabularyId(9)).await,
            Err(StoreError::NotFound { what: "vocabulary" })
        ));
        assert_eq!(store.active_vocabulary_id(map).await.expect("still v1"), Some(v1.id));
        assert_eq!(rows(&store, "postings", map, v1.id.0).await, 3);

        // A re-index: v3 is saved and indexed while v1 serves, then activated. v1's vocabulary
        // row, BoW vectors and postings go; v3's stay; the other map keeps its own.
        let v3 = store
            .save_vocabulary(map, VocabularySource::Imported, 8, 3, 512, "tree three")
            .await
            .expect("v3");
        assert_ne!(v3.id, v1.id);
        let rows3 = vec![(KeyframeId(3), vec![(2, 1.0)])];
        assert_eq!(store.write_bows(map, v3.id, &rows3).await.expect("bows"), 1);
        assert_eq!(store.active_vocabulary_id(map).await.expect("still v1"), Some(v1.id));
        store.activate_vocabulary(map, v3.id).await.expect("activate v3");
        let (info, text) = store.active_vocabulary(map).await.expect("active").expect("some");
        assert_eq!(info, VocabularyInfo { active: true, ..v3.clone() });
        assert_eq!(text, "tree three");
        for table in ["vocabularies", "bow_vectors", "postings"] {
            assert_eq!(rows(&store, table, map, v1.id.0).await, 0, "{table}");
        }
        assert_eq!(rows(&store, "postings", map, v3.id.0).await, 1);
        assert_eq!(store.load_bows(map, v3.id).await.expect("v3"), rows3);
        assert!(store.load_bows(map, v1.id).await.expect("none").is_empty());
        assert_eq!(rows(&store, "vocabularies", other, w1.id.0).await, 1);
        assert_eq!(store.active_vocabulary_id(other).await.expect("w1"), Some(w1.id));
        assert_eq!(
            changes(&store, map).await,
            ["vocabulary", "indexed", "vocabulary"],
            "activate v1, write v1's bows, activate v3 (v3's bows before it changed no index)"
        );
    }

    #[tokio::test]
    async fn bows_are_written_once_for_live_keyframes() {
        let Some(store) = super::super::testing::fresh_store("vocabulary").await else { return };
        let map = store.create_map("m").await.expect("map").id;
        let v = store
            .save_vocabulary(map, VocabularySource::Trained, 10, 2, 100, "tree")
            .await
            .expect("vocabulary");
        store.activate_vocabulary(map, v.id).await.expect("activate");
        let s = store.create_session(map, "r", None, false).await.expect("session").id;
        for id in 1..=4 {
            insert_keyframe(&store, map, s, id, id as f64, Pose::identity(), &[None], None).await;
        }
        let todo = store.keyframes_to_index(map, v.id, KeyframeId(0), 10).await.expect("todo");
        assert_eq!(todo.iter().map(|(k, _)| k.0).collect::<Vec<_>>(), [1, 2, 3, 4]);
        assert_eq!(todo[2].1, vec![Descriptor([3; 32])]);
        let page = store.keyframes_to_index(map, v.id, KeyframeId(1), 2).await.expect("page");
        assert_eq!(page.iter().map(|(k, _)| k.0).collect::<Vec<_>>(), [2, 3]);

        // Keyframe 9 does not exist: skipped.
        let bows = vec![
            (KeyframeId(3), vec![(2, 0.5), (5, 0.5)]),
            (KeyframeId(9), vec![(2, 1.0)]),
            (KeyframeId(1), vec![(5, 1.0)]),
        ];
        assert_eq!(store.write_bows(map, v.id, &bows).await.expect("write"), 2);
        let before = changes(&store, map).await.len();
        // A re-run writes nothing (and logs no change).
        assert_eq!(store.write_bows(map, v.id, &bows).await.expect("again"), 0);
        assert_eq!(store.write_bows(map, v.id, &[]).await.expect("empty"), 0);
        assert_eq!(changes(&store, map).await.len(), before);
        assert_eq!(
            store.load_bows(map, v.id).await.expect("load"),
            [(KeyframeId(1), vec![(5, 1.0)]), (KeyframeId(3), vec![(2, 0.5), (5, 0.5)])]
        );
        let postings: Vec<(i64, i64, f32)> = sqlx::query_as(
            "SELECT word, keyframe_id, weight FROM postings WHERE map_id = $1 \
             AND vocabulary_id = $2 ORDER BY word, keyframe_id",
        )
        .bind(map.0)
        .bind(v.id.0)
        .fetch_all(store.pool())
        .await
        .expect("postings");
        assert_eq!(postings, [(2, 3, 0.5), (5, 1, 1.0), (5, 3, 0.5)]);
        let todo = store.keyframes_to_index(map, v.id, KeyframeId(0), 10).await.expect("todo");
        assert_eq!(todo.iter().map(|(k, _)| k.0).collect::<Vec<_>>(), [2, 4]);
        // Under another vocabulary every keyframe is still to index.
        let todo =
            store.keyframes_to_index(map, VocabularyId(7), KeyframeId(0), 10).await.expect("todo");
        assert_eq!(todo.len(), 4);
    }
}
