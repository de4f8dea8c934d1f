//! One storage suite, run against SQLite and PostgreSQL; its session part also against one
//! Redis node and a Redis Cluster.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use l2rsi::index::DescriptorMatrix;
use l2rsi::raster::Bounds;
use l2rsi::storage::{
    self, DynSessionStore, ImportJobRecord, JobProgress, JobState, MapSubmaps, NewMap, QueryRow, RasterMeta,
    SessionRecord, StorageError,
};
use l2rsi::submap::{SubmapCentre, SubmapParams};
use std::path::PathBuf;

fn new_map(name: &str, dim: usize) -> NewMap {
    NewMap {
        name: name.into(),
        epsg: 32632,
        bounds: Bounds { min_e: 500_000.0, min_n: 5_200_000.0, max_e: 501_000.0, max_n: 5_201_000.0 },
        raster: RasterMeta {
            source: "city.tif".into(),
            source_sha256: "ab".repeat(32),
            width: 2000,
            height: 2000,
            pixel_m: 0.5,
        },
        model_sha256: "cd".repeat(32),
        model_name: "baseline".into(),
        descriptor_dim: dim,
        input_px: 128,
        params: SubmapParams::default(),
        import_id: format!("imp-{name}"),
    }
}

fn submaps(n: usize, dim: usize, offset: f32) -> MapSubmaps {
    let centres = (0..n).map(|i| SubmapCentre { e: 500_040.0 + 20.0 * i as f64, n: 5_200_040.0 }).collect();
    let data = (0..n * dim).map(|i| offset + i as f32 * 0.25).collect();
    MapSubmaps { centres, descriptors: DescriptorMatrix::new(dim, data) }
}

async fn maps_round_trip(url: String, _dir: PathBuf) {
    let store = storage::connect(&url, 2).await.unwrap();
    store.migrate().await.unwrap();
    store.migrate().await.unwrap(); // idempotent
    assert!(store.list_maps().await.unwrap().is_empty());

    // 2,345 submaps: more than one INSERT batch.
    let rec = store.insert_map(&new_map("city", 8), &submaps(2345, 8, 0.0), &[], false).await.unwrap();
    assert_eq!(rec.submap_count, 2345);
    let got = store.get_map("city").await.unwrap().unwrap();
    assert_eq!(got, rec);
    let loaded = store.load_submaps(&got).await.unwrap();
    assert_eq!(loaded.centres.len(), 2345);
    assert_eq!(loaded.centres[7], SubmapCentre { e: 500_180.0, n: 5_200_040.0 });
    // Descriptors come back bit-exact from the little-endian blobs.
    assert_eq!(loaded.descriptors.row(2344), submaps(2345, 8, 0.0).descriptors.row(2344));

    // Same name without replace: conflict, and the stored map is untouched.
    let err = store.insert_map(&new_map("city", 8), &submaps(3, 8, 9.0), &[], false).await.unwrap_err();
    assert!(matches!(err, StorageError::Conflict(_)), "{err}");
    assert_eq!(store.get_map("city").await.unwrap().unwrap().submap_count, 2345);

    // Replace swaps the map atomically.
    let mut replacement = new_map("city", 8);
    replacement.import_id = "second".into();
    let rec2 = store.insert_map(&replacement, &submaps(3, 8, 9.0), &[], true).await.unwrap();
    assert_ne!(rec2.id, rec.id);
    let got = store.get_map("city").await.unwrap().unwrap();
    assert_eq!((got.submap_count, got.import_id.as_str()), (3, "second"));
    assert_eq!(store.load_submaps(&got).await.unwrap().descriptors.row(0)[0], 9.0);

    store.insert_map(&new_map("another", 4), &submaps(2, 4, 1.0), &[], false).await.unwrap();
    let names: Vec<String> = store.list_maps().await.unwrap().into_iter().map(|m| m.name).collect();
    assert_eq!(names, vec!["another".to_string(), "city".to_string()]);

    assert!(store.delete_map("city").await.unwrap());
    assert!(!store.delete_map("city").await.unwrap());
    assert!(store.get_map("city").await.unwrap().is_none());
    assert_eq!(store.list_maps().await.unwrap().len(), 1);
}

async fn inconsistent_input_is_refused(url: String, _dir: PathBuf) {
    let store = storage::connect(&url, 2).await.unwrap();
    store.migrate().await.unwrap();
    let mut bad = submaps(5, 8, 0.0);
    bad.centres.pop();
    assert!(matches!(
        store.insert_map(&new_map("bad", 8), &bad, &[], false).await,
        Err(StorageError::Corrupt(_))
    ));
    // Wrong dimension for the map.
    assert!(store.insert_map(&new_map("bad", 4), &submaps(5, 8, 0.0), &[], false).await.is_err());
    assert!(store.get_map("bad").await.unwrap().is_none(), "nothing half-written");
}

/// Key changes: the feed reports every committed change to a key (from any connection: another
/// replica or the CLI) — PostgreSQL's as it commits, SQLite's at its next poll of the counter —
/// and PostgreSQL's the loss of its connection.
async fn key_changes_are_reported(url: String, _dir: PathBuf) {
    use l2rsi::storage::{ApiKeyRecord, KeyChange};
    use std::time::Duration;
    let store = storage::connect(&url, 2).await.unwrap();
    store.migrate().await.unwrap();
    let key = |id: &str| ApiKeyRecord {
        id: id.into(),
        name: "fleet".into(),
        scopes: "query".into(),
        secret_sha256: format!("{id:0>64}"),
        created_at_ms: 1,
        revoked_at_ms: None,
    };
    store.create_key(&key("a")).await.unwrap();
    store.create_key(&key("b")).await.unwrap();
    let mut feed = store.key_changes().await.unwrap().expect("every backend has a key-change feed");
    assert_eq!(feed.next().await.unwrap(), KeyChange::Listening);
    async fn next(feed: &mut Box<dyn storage::KeyChanges>) -> storage::StorageResult<KeyChange> {
        tokio::time::timeout(Duration::from_secs(5), feed.next()).await.expect("no change reported")
    }
    // A revocation by another connection (a second store: another replica or the CLI).
    let other = storage::connect(&url, 1).await.unwrap();
    assert_eq!(other.revoke_key("a", 5, false).await.unwrap(), storage::RevokeOutcome::Revoked);
    assert_eq!(next(&mut feed).await.unwrap(), KeyChange::Changed);
    // Creating a key changes nothing a cache holds (unknown keys are never cached): no event
    // (over two of SQLite's polls).
    store.create_key(&key("c")).await.unwrap();
    assert!(tokio::time::timeout(Duration::from_millis(600), feed.next()).await.is_err());
    // A revocation by the feed's own store notifies it too, as does a deleted key (by hand).
    store.revoke_key("b", 6, false).await.unwrap();
    assert_eq!(next(&mut feed).await.unwrap(), KeyChange::Changed);
    if store.backend() == "sqlite" {
        let sqlite = sqlx::SqlitePool::connect(&url).await.unwrap();
        sqlx::query("DELETE FROM api_keys WHERE id = 'c'").execute(&sqlite).await.unwrap();
        assert_eq!(next(&mut feed).await.unwrap(), KeyChange::Changed);
        // Nothing else changed: no event.
        assert!(tokio::time::timeout(Duration::from_millis(600), feed.next()).await.is_err());
        return;
    }
    // The feed's connection ends (as in a database restart): reported, then it listens again.
    let pg = sqlx::PgPool::connect(&url).await.unwrap();
    sqlx::query(
        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity \
         WHERE datname = current_database() AND query LIKE 'LISTEN%' AND pid <> pg_backend_pid()",
    )
    .execute(&pg)
    .await
    .unwrap();
    assert_eq!(next(&mut feed).await.unwrap(), KeyChange::Interrupted);
    assert_eq!(next(&mut feed).await.unwrap(), KeyChange::Listening);
    other.revoke_key("c", 7, false).await.unwrap();
    assert_eq!(next(&mut feed).await.unwrap(), KeyChange::Changed);
}

/// The stores' pools run no reaping sweep, neither an idle timeout nor a maximum lifetime:
/// sqlx 0.8.6's sweep can wedge in a CPU spin that also blocks the runtime's shutdown (seen as
/// `l2rsi key revoke` never exiting; `storage/sql.rs`).
async fn pools_run_no_reaping_sweep(url: String, _dir: PathBuf) {
    use l2rsi::storage::{PgStore, PoolSettings, SqliteStore};
    let settings = PoolSettings::new(2);
    let (idle, lifetime) = if url.starts_with("sqlite:") {
        let store = SqliteStore::connect(&url, &settings).await.unwrap();
        let o = store.pool().options();
        (o.get_idle_timeout(), o.get_max_lifetime())
    } else {
        let store = PgStore::connect(&url, &settings).await.unwrap();
        let o = store.pool().options();
        (o.get_idle_timeout(), o.get_max_lifetime())
    };
    assert_eq!((idle, lifetime), (None, None));
}

fn job(id: &str, map: &str, at_ms: i64) -> ImportJobRecord {
    ImportJobRecord {
        id: id.into(),
        map_name: map.into(),
        state: JobState::Queued,
        phase: "waiting".into(),
        done: 0,
        total: None,
        source: "city.tif".into(),
        error: None,
        created_at_ms: at_ms,
        heartbeat_at_ms: at_ms,
        finished_at_ms: None,
    }
}

/// Import jobs: one active job per map name, progress only while active, the runner's last
/// word, and stale jobs ended as failed — or as succeeded when their map was written.
async fn import_jobs_lifecycle(url: String, _dir: PathBuf) {
    let store = storage::connect(&url, 2).await.unwrap();
    store.migrate().await.unwrap();
    store.create_import_job(&job("j1", "city", 1_000)).await.unwrap();
    let err = store.create_import_job(&job("j2", "city", 1_001)).await.unwrap_err();
    assert!(matches!(err, StorageError::Conflict(_)), "{err:?}");
    store.create_import_job(&job("j3", "town", 1_002)).await.unwrap();

    let running =
        JobProgress { state: JobState::Running, phase: "embedding".into(), done: 256, total: Some(900) };
    assert!(store.update_import_job("j1", &running, 2_000).await.unwrap());
    assert!(!store.update_import_job("nope", &running, 2_000).await.unwrap());
    let j1 = store.get_import_job("j1").await.unwrap().unwrap();
    assert_eq!(
        (j1.state, j1.phase.as_str(), j1.done, j1.total, j1.heartbeat_at_ms),
        (JobState::Running, "embedding", 256, Some(900), 2_000)
    );

    // A failed job frees the name; its error is kept; progress no longer applies to it.
    let failed = JobProgress { state: JobState::Failed, phase: "failed".into(), ..running.clone() };
    assert!(store
        .finish_import_job("j1", &failed, Some(("class_out_of_range", "pixel (2, 3)")), 3_000)
        .await
        .unwrap());
    assert!(!store.update_import_job("j1", &running, 3_500).await.unwrap());
    let j1 = store.get_import_job("j1").await.unwrap().unwrap();
    assert_eq!(j1.state, JobState::Failed);
    assert_eq!(j1.error, Some(("class_out_of_range".into(), "pixel (2, 3)".into())));
    assert_eq!(j1.finished_at_ms, Some(3_000));
    store.create_import_job(&job("j2", "city", 4_000)).await.unwrap();

    // Stale: j2 wrote its map (import_id = job id) before its server died, j3 did not.
    let mut m = new_map("city", 4);
    m.import_id = "j2".into();
    store.insert_map(&m, &submaps(3, 4, 0.0), &[], false).await.unwrap();
    assert_eq!(store.end_stale_import_jobs(1_500, 5_000).await.unwrap(), 1, "only j3 is older than 1.5 s");
    let j3 = store.get_import_job("j3").await.unwrap().unwrap();
    assert_eq!(j3.state, JobState::Failed);
    assert_eq!(j3.error.as_ref().map(|e| e.0.as_str()), Some("import_interrupted"));
    assert_eq!(store.end_stale_import_jobs(4_500, 5_000).await.unwrap(), 1);
    let j2 = store.get_import_job("j2").await.unwrap().unwrap();
    assert_eq!((j2.state, j2.error.clone(), j2.finished_at_ms), (JobState::Succeeded, None, Some(5_000)));
    assert_eq!(store.end_stale_import_jobs(i64::MAX, 6_000).await.unwrap(), 0, "ended jobs stay ended");
    // The runner has the last word even after a stale verdict.
    let succeeded =
        JobProgress { state: JobState::Succeeded, phase: "done".into(), done: 900, total: Some(900) };
    assert!(store.finish_import_job("j3", &succeeded, None, 7_000).await.unwrap());
    let j3 = store.get_import_job("j3").await.unwrap().unwrap();
    assert_eq!((j3.state, j3.done, j3.total, j3.error), (JobState::Succeeded, 900, Some(900), None));

    let ids: Vec<String> = store.list_import_jobs(10).await.unwrap().into_iter().map(|j| j.id).collect();
    assert_eq!(ids, ["j2", "j3", "j1"], "newest first");
    assert_eq!(store.list_import_jobs(1).await.unwrap().len(), 1);
    assert!(store.get_import_job("nope").await.unwrap().is_none());
}

fn session(id: &str, last_result: Option<&str>) -> SessionRecord {
    SessionRecord {
        id: id.into(),
        map_name: "m".into(),
        map_import_id: "imp-m".into(),
        refiner: "stpe".into(),
        params: "{}".into(),
        state: vec![1, 2, 3],
        window_from_seq: None,
        window_rows: Vec::new(),
        last_seq: last_result.map(|_| 0),
        query_count: 0,
        last_result: last_result.map(String::from),
        created_at_ms: 1,
        updated_at_ms: 1,
        map_import_now: Default::default(),
    }
}

/// The SQL store of `db` (migrated) and the session store `store` names ("" = that SQL store).
async fn session_store(db: &str, store: &str) -> DynSessionStore {
    let sql = storage::connect(db, 4).await.unwrap();
    sql.migrate().await.unwrap();
    storage::connect_sessions(store, &sql, 3_600_000, 256).await.unwrap()
}

fn row(seq: u64) -> QueryRow {
    QueryRow {
        seq,
        track: [seq as f64 + 0.1, -0.5 * seq as f64],
        result: format!("{{\"seq\":{seq}}}"),
        window_entry: None,
    }
}

/// A session's last answer is written once, in its query row, and read back from there; a
/// session stored before (its answer in its own column) still reads its own.
async fn sessions_keep_their_last_answer_once(db: String, store: String, _dir: PathBuf) {
    let store = session_store(&db, &store).await;
    store.create_session(&session("s1", None)).await.unwrap();
    assert_eq!(store.get_session("s1").await.unwrap().unwrap().last_result, None);
    let updated = store
        .update_session(
            "s1",
            &[0, 1],
            Box::new(|mut rec, stored| {
                Box::pin(async move {
                    assert_eq!(stored, vec![None, None]);
                    rec.last_seq = Some(1);
                    rec.query_count = 2;
                    rec.state = vec![9; 70];
                    rec.last_result = Some("not written".into());
                    Ok((rec, vec![row(0), row(1)]))
                })
            }),
        )
        .await
        .unwrap();
    assert_eq!(updated.last_result.as_deref(), Some("{\"seq\":1}"));
    let got = store.get_session("s1").await.unwrap().unwrap();
    assert_eq!((got.last_seq, got.query_count, got.state), (Some(1), 2, vec![9; 70]));
    assert_eq!(got.last_result.as_deref(), Some("{\"seq\":1}"));
    let listed = store.list_sessions("m", 10).await.unwrap();
    assert_eq!(listed[0].last_result.as_deref(), Some("{\"seq\":1}"));
    assert_eq!(store.session_track("s1").await.unwrap(), vec![(0, row(0).track), (1, row(1).track)]);
    // The next update sees the stored answers of re-sent numbers, `None` for new ones.
    store
        .update_session(
            "s1",
            &[1, 2],
            Box::new(|rec, stored| {
                Box::pin(async move {
                    assert_eq!(stored, vec![Some("{\"seq\":1}".to_string()), None]);
                    Ok((rec, vec![]))
                })
            }),
        )
        .await
        .unwrap();

    store.create_session(&session("s0", Some("{\"old\":true}"))).await.unwrap();
    assert_eq!(
        store.get_session("s0").await.unwrap().unwrap().last_result.as_deref(),
        Some("{\"old\":true}")
    );
    assert!(store.create_session(&session("s0", None)).await.is_err(), "an id is created once");
}

/// A batch of more query rows than one SQLite statement writes (256) is written whole, each row
/// with its own values, the session row once, and read back in order.
async fn large_batches_are_written_whole(db: String, store: String, _dir: PathBuf) {
    let store = session_store(&db, &store).await;
    store.create_session(&session("big", None)).await.unwrap();
    let n = 600u64;
    let seqs: Vec<u64> = (0..n).collect();
    let updated = store
        .update_session(
            "big",
            &seqs,
            Box::new(move |mut rec, stored| {
                Box::pin(async move {
                    assert_eq!(stored.len(), n as usize);
                    rec.last_seq = Some(n - 1);
                    rec.query_count = n;
                    rec.state = vec![7; 33];
                    Ok((rec, (0..n).map(row).collect()))
                })
            }),
        )
        .await
        .unwrap();
    assert_eq!(updated.last_result, Some(row(n - 1).result));
    let got = store.get_session("big").await.unwrap().unwrap();
    assert_eq!((got.last_seq, got.query_count, got.state), (Some(n - 1), n, vec![7; 33]));
    let track = store.session_track("big").await.unwrap();
    assert_eq!(track, (0..n).map(|s| (s, row(s).track)).collect::<Vec<_>>());
    // Re-sent numbers find each its own stored answer, across the statements' boundaries (Redis
    // keeps the newest 256 answers only: `session_store`'s bound).
    let resent = vec![0, 255, 256, 511, 512, n - 1];
    let kept_from = if store.keeps_window_rows() { 0 } else { n - 256 };
    store
        .update_session(
            "big",
            &resent.clone(),
            Box::new(move |rec, stored| {
                let want: Vec<Option<String>> =
                    resent.iter().map(|&s| (s >= kept_from).then(|| row(s).result)).collect();
                Box::pin(async move {
                    assert_eq!(stored, want);
                    Ok((rec, vec![]))
                })
            }),
        )
        .await
        .unwrap();
}

/// An update writes `entries` (seq → window entry) into new query rows `seqs` and moves the
/// window start to `from`; it asserts the rows it was handed.
async fn window_update(
    store: &DynSessionStore,
    seqs: Vec<u64>,
    from: Option<u64>,
    expect: Vec<(u64, Vec<u8>)>,
) -> Result<(), StorageError> {
    let ids = seqs.clone();
    store
        .update_session(
            "w",
            &ids,
            Box::new(move |mut rec, _stored| {
                let (seqs, expect) = (seqs.clone(), expect.clone());
                Box::pin(async move {
                    assert_eq!(rec.window_rows, expect, "the update is handed the window rows");
                    rec.window_from_seq = from;
                    rec.last_seq = seqs.last().copied();
                    rec.query_count += seqs.len() as u64;
                    // Every third query is left without an entry (out of the window already).
                    let rows = seqs
                        .iter()
                        .map(|&s| QueryRow {
                            window_entry: (s % 3 != 2).then(|| vec![s as u8; 40]),
                            ..row(s)
                        })
                        .collect();
                    Ok((rec, rows))
                })
            }),
        )
        .await
        .map(|_| ())
}

/// SQL stores keep each query's window entry in its row and hand back those from the session's
/// `window_from_seq` on, with the update (under its lock) and with `get_session_with_window`
/// (one snapshot); a plain read leaves them out. Redis keeps whole states and refuses a split one
/// without changing anything.
async fn session_windows_live_in_their_query_rows(db: String, store: String, _dir: PathBuf) {
    let store = session_store(&db, &store).await;
    store.create_session(&session("w", None)).await.unwrap();
    let entry = |s: u64| (s, vec![s as u8; 40]);
    if !store.keeps_window_rows() {
        let e = window_update(&store, vec![0, 1], Some(0), vec![]).await.unwrap_err();
        assert!(e.to_string().contains("whole states"), "{e}");
        let got = store.get_session_with_window("w").await.unwrap().unwrap();
        assert_eq!((got.last_seq, got.query_count, got.window_from_seq), (None, 0, None));
        assert!(store.session_track("w").await.unwrap().is_empty());
        return;
    }
    window_update(&store, vec![0, 1, 2, 3], Some(1), vec![]).await.unwrap();
    let plain = store.get_session("w").await.unwrap().unwrap();
    assert_eq!((plain.window_from_seq, plain.window_rows.len()), (Some(1), 0));
    let full = store.get_session_with_window("w").await.unwrap().unwrap();
    // Rows before window_from_seq (0) and rows without an entry (2) are not handed back.
    assert_eq!(full.window_rows, vec![entry(1), entry(3)]);
    assert_eq!(full.state, plain.state);
    window_update(&store, vec![4, 5, 6], Some(3), vec![entry(1), entry(3)]).await.unwrap();
    window_update(&store, vec![7], None, vec![entry(3), entry(4), entry(6)]).await.unwrap();
    let full = store.get_session_with_window("w").await.unwrap().unwrap();
    assert_eq!((full.window_from_seq, full.window_rows.len(), full.query_count), (None, 0, 8));
    assert!(store.list_sessions("m", 10).await.unwrap()[0].window_rows.is_empty());
    // Split again with a start before the whole state's queries: the rows written earlier
    // count again (3, 4, 6, 7 hold entries), on the next update of the same store too.
    window_update(&store, vec![8], Some(3), vec![]).await.unwrap();
    let fresh = store.get_session_with_window("w").await.unwrap().unwrap().window_rows;
    assert_eq!(fresh, vec![entry(3), entry(4), entry(6), entry(7)]);
    window_update(&store, vec![9], Some(1), fresh).await.unwrap();
    // The start moved back before the old one: row 1 counts again.
    let moved_back = vec![entry(1), entry(3), entry(4), entry(6), entry(7), entry(9)];
    window_update(&store, vec![10], Some(4), moved_back).await.unwrap();
    window_update(&store, vec![11], Some(10), vec![entry(4), entry(6), entry(7), entry(9), entry(10)])
        .await
        .unwrap();
    assert!(store.delete_session("w").await.unwrap());
    assert!(store.get_session_with_window("w").await.unwrap().is_none());
}

/// Two stores on one backend (two replicas) take turns on one session, its window moving on and
/// once becoming a whole state: each update is handed exactly the window rows a store that has
/// never seen the session reads (what one replica wrote, the other sees). A guard for any store
/// that would keep window entries between posts.
async fn replicas_taking_turns_see_the_same_window(db: String, store_url: String, _dir: PathBuf) {
    let (a, b) = (session_store(&db, &store_url).await, session_store(&db, &store_url).await);
    if !a.keeps_window_rows() {
        return;
    }
    a.create_session(&session("w", None)).await.unwrap();
    for seq in 0..14u64 {
        let store = if seq % 3 == 0 { &b } else { &a };
        let fresh = session_store(&db, &store_url).await;
        let expect = fresh.get_session_with_window("w").await.unwrap().unwrap().window_rows;
        // The window keeps the last 4 queries; at seq 8 the state holds its whole window.
        let from = (seq != 8).then(|| seq.saturating_sub(4));
        window_update(store, vec![seq], from, expect).await.unwrap();
    }
    let fresh = session_store(&db, &store_url).await;
    let last = fresh.get_session_with_window("w").await.unwrap().unwrap();
    assert_eq!((last.query_count, last.window_from_seq), (14, Some(9)));
    // 9 to 13, but for the rows left without an entry (seq % 3 == 2).
    assert_eq!(last.window_rows.iter().map(|r| r.0).collect::<Vec<_>>(), [9, 10, 12, 13]);
}

/// Two stores on one backend (two replicas) post every sequence number at once: each is
/// applied exactly once, the other post sees its stored answer, and the state is the sum of
/// the applied steps in order. The locking stores run each fresh update once; PostgreSQL's
/// optimistic store runs the loser of a race again, which then finds the number applied.
async fn concurrent_posts_apply_each_query_once(db: String, store_url: String, _dir: PathBuf) {
    let a = session_store(&db, &store_url).await;
    let b = session_store(&db, &store_url).await;
    let mut s = session("race", None);
    s.state = Vec::new();
    a.create_session(&s).await.unwrap();
    let fresh_runs = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let post = |store: DynSessionStore, seq: u64| {
        let fresh_runs = fresh_runs.clone();
        tokio::spawn(async move {
            store
                .update_session(
                    "race",
                    &[seq],
                    Box::new(move |mut rec, stored| {
                        let fresh_runs = fresh_runs.clone();
                        Box::pin(async move {
                            if stored[0].is_some() {
                                assert_eq!(rec.last_seq, Some(seq), "a stored answer comes with its state");
                                return Ok((rec, vec![]));
                            }
                            assert_eq!(rec.last_seq, seq.checked_sub(1), "applied in order");
                            // Time for the other post to arrive while this one runs.
                            tokio::time::sleep(std::time::Duration::from_millis(2)).await;
                            fresh_runs.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                            rec.state.push(seq as u8);
                            rec.last_seq = Some(seq);
                            rec.query_count += 1;
                            Ok((rec, vec![row(seq)]))
                        })
                    }),
                )
                .await
        })
    };
    for seq in 0..25u64 {
        let (x, y) = tokio::join!(post(a.clone(), seq), post(b.clone(), seq));
        x.unwrap().unwrap();
        y.unwrap().unwrap();
    }
    let fresh_runs = fresh_runs.load(std::sync::atomic::Ordering::SeqCst);
    if a.session_backend() == "postgres" {
        assert!(fresh_runs > 25, "no race was lost and run again ({fresh_runs} fresh runs)");
    } else {
        assert_eq!(fresh_runs, 25, "a locking store runs each fresh update once");
    }
    let got = b.get_session("race").await.unwrap().unwrap();
    assert_eq!((got.query_count, got.last_seq), (25, Some(24)));
    assert_eq!(got.state, (0..25u8).collect::<Vec<_>>(), "each query applied once, in order");
    assert_eq!(a.session_track("race").await.unwrap().len(), 25);
}

/// An update that refuses the change leaves the session as it was and does not block the next.
async fn refused_updates_change_nothing(db: String, store: String, _dir: PathBuf) {
    let store = session_store(&db, &store).await;
    store.create_session(&session("r", None)).await.unwrap();
    let err = store
        .update_session(
            "r",
            &[0],
            Box::new(|_rec, _| {
                Box::pin(async move { Err::<(SessionRecord, Vec<QueryRow>), _>("refused".into()) })
            }),
        )
        .await
        .unwrap_err();
    assert!(matches!(err, StorageError::Rejected(_)), "{err}");
    let got = store.get_session("r").await.unwrap().unwrap();
    assert_eq!((got.state, got.last_seq, got.query_count), (vec![1, 2, 3], None, 0));
    assert!(store.session_track("r").await.unwrap().is_empty());
    // Answered at once: a lease left behind would make this wait and then fail as busy.
    store
        .update_session(
            "r",
            &[0],
            Box::new(|mut rec, _| {
                Box::pin(async move {
                    rec.last_seq = Some(0);
                    rec.query_count = 1;
                    Ok((rec, vec![row(0)]))
                })
            }),
        )
        .await
        .unwrap();
}

/// Unknown ids (also ones that could not be a key) are absent, never an error of the store.
async fn unknown_sessions_are_absent(db: String, store: String, _dir: PathBuf) {
    let store = session_store(&db, &store).await;
    for id in ["nope", "", "a}b", "{x}", "sp ace", "é"] {
        assert!(store.get_session(id).await.unwrap().is_none(), "{id:?}");
        assert!(!store.delete_session(id).await.unwrap(), "{id:?}");
        assert!(store.session_track(id).await.unwrap().is_empty(), "{id:?}");
        let err = store
            .update_session(id, &[0], Box::new(|rec, _| Box::pin(async move { Ok((rec, vec![])) })))
            .await
            .unwrap_err();
        assert!(matches!(err, StorageError::NotFound(_)), "{id:?}: {err}");
    }
    assert!(store.list_sessions("no-such-map", 10).await.unwrap().is_empty());
}

/// Listing (newest first, per map, limited), counting, deleting and expiring sessions.
async fn sessions_are_listed_counted_and_expired(db: String, store: String, _dir: PathBuf) {
    let store = session_store(&db, &store).await;
    let now = storage::now_ms();
    for (i, map) in ["m", "m", "m", "other"].into_iter().enumerate() {
        let mut s = session(&format!("l{i}"), None);
        s.map_name = map.into();
        s.updated_at_ms = now - 10_000 + i as i64;
        store.create_session(&s).await.unwrap();
    }
    let mut old = session("ancient", None);
    old.updated_at_ms = now - 7_200_000;
    store.create_session(&old).await.unwrap();
    let ids = |v: Vec<SessionRecord>| v.into_iter().map(|s| s.id).collect::<Vec<_>>();
    assert_eq!(ids(store.list_sessions("m", 10).await.unwrap()), ["l2", "l1", "l0", "ancient"]);
    assert_eq!(ids(store.list_sessions("m", 2).await.unwrap()), ["l2", "l1"]);
    assert_eq!(ids(store.list_sessions("other", 10).await.unwrap()), ["l3"]);
    assert_eq!(
        store.count_sessions_since(now - 3_600_000).await.unwrap(),
        vec![("m".to_string(), 3), ("other".to_string(), 1)]
    );
    assert_eq!(store.expire_sessions(now - 3_600_000).await.unwrap(), 1);
    assert!(store.get_session("ancient").await.unwrap().is_none());
    assert!(store.delete_session("l1").await.unwrap());
    assert!(!store.delete_session("l1").await.unwrap());
    assert_eq!(ids(store.list_sessions("m", 10).await.unwrap()), ["l2", "l0"]);
    assert_eq!(store.expire_sessions(now - 3_600_000).await.unwrap(), 0);
}

/// A Redis session keeps its newest answers only (memory bounded by the state, not by the
/// length of the session): an older re-sent number finds no stored answer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn redis_sessions_keep_their_newest_answers() {
    let Some(redis) = common::TestRedis::node("redis_sessions_keep_their_newest_answers") else { return };
    let dir = tempfile::tempdir().unwrap();
    let sql = storage::connect(&common::TestDb::sqlite(dir.path()).url, 1).await.unwrap();
    sql.migrate().await.unwrap();
    let store = storage::connect_sessions(&redis.url, &sql, 3_600_000, 3).await.unwrap();
    store.create_session(&session("k", None)).await.unwrap();
    for seq in 0..6u64 {
        store
            .update_session(
                "k",
                &[seq],
                Box::new(move |mut rec, _| {
                    Box::pin(async move {
                        rec.last_seq = Some(seq);
                        rec.query_count += 1;
                        Ok((rec, vec![row(seq)]))
                    })
                }),
            )
            .await
            .unwrap();
    }
    let seqs: Vec<u64> = (0..6).collect();
    store
        .update_session(
            "k",
            &seqs,
            Box::new(|rec, stored| {
                Box::pin(async move {
                    let kept: Vec<bool> = stored.iter().map(Option::is_some).collect();
                    assert_eq!(kept, [false, false, false, true, true, true]);
                    Ok((rec, vec![]))
                })
            }),
        )
        .await
        .unwrap();
    let got = store.get_session("k").await.unwrap().unwrap();
    assert_eq!(got.last_result.as_deref(), Some("{\"seq\":5}"));
    assert_eq!(store.session_track("k").await.unwrap().len(), 6, "the track is kept whole");
}

session_backends!(sessions, sessions_keep_their_last_answer_once);
session_backends!(session_large_batches, large_batches_are_written_whole);
session_backends!(session_races, concurrent_posts_apply_each_query_once);
session_backends!(session_refusals, refused_updates_change_nothing);
session_backends!(session_unknown, unknown_sessions_are_absent);
session_backends!(session_listing, sessions_are_listed_counted_and_expired);
session_backends!(session_windows, session_windows_live_in_their_query_rows);
session_backends!(session_window_turns, replicas_taking_turns_see_the_same_window);

both_backends!(maps, maps_round_trip);
both_backends!(import_jobs, import_jobs_lifecycle);
both_backends!(refusals, inconsistent_input_is_refused);
both_backends!(key_changes, key_changes_are_reported);
both_backends!(pools, pools_run_no_reaping_sweep);

#[tokio::test]
async fn unknown_url_scheme_is_refused() {
    assert!(matches!(storage::connect("mysql://x", 1).await, Err(StorageError::BadUrl(_))));
    let dir = tempfile::tempdir().unwrap();
    let sql = storage::connect(&common::TestDb::sqlite(dir.path()).url, 1).await.unwrap();
    for bad in ["memcached://x", "redis+cluster://", "localhost:6379"] {
        let r = storage::connect_sessions(bad, &sql, 1000, 256).await;
        assert!(matches!(r, Err(StorageError::BadSessionUrl(_))), "{bad}");
    }
}

/// Start-up waits only for what waiting can fix: a PostgreSQL server that refuses connections
/// is retried until the wait is over; a missing database on a running server, a bad URL and
/// SQLite fail at once.
#[tokio::test]
async fn startup_waits_only_for_what_waiting_can_fix() {
    use std::time::{Duration, Instant};
    let pool = storage::PoolSettings::new(1);
    let closed_port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let t = Instant::now();
    let refused = format!("postgres://postgres@127.0.0.1:{closed_port}/postgres");
    let e = storage::connect_waiting(&refused, &pool, Duration::from_millis(1200)).await.err().unwrap();
    assert!(storage::is_transient_connect_error(&e), "{e}");
    assert!(t.elapsed() >= Duration::from_millis(1200), "gave up after {:?}", t.elapsed());
    assert!(t.elapsed() < Duration::from_secs(10), "waited {:?}", t.elapsed());

    let long = Duration::from_secs(60);
    let fails_at_once = |what: &str, t: Instant| {
        assert!(t.elapsed() < Duration::from_secs(5), "{what} waited {:?}", t.elapsed());
    };
    let t = Instant::now();
    assert!(matches!(storage::connect_waiting("mysql://x", &pool, long).await, Err(StorageError::BadUrl(_))));
    fails_at_once("a bad URL", t);
    // A folder that cannot be made is an I/O error, but no SQLite error is waited for.
    let t = Instant::now();
    assert!(storage::connect_waiting("sqlite:///proc/l2rsi/none.db", &pool, long).await.is_err());
    fails_at_once("SQLite", t);
    if let Ok(url) = std::env::var("L2RSI_TEST_POSTGRES_URL") {
        let (server, _) = url.rsplit_once('/').unwrap();
        let t = Instant::now();
        let missing = format!("{server}/l2rsi_no_such_database");
        let e = storage::connect_waiting(&missing, &pool, long).await.err().unwrap();
        assert!(!storage::is_transient_connect_error(&e), "{e}");
        fails_at_once("a missing database", t);
    }
}
