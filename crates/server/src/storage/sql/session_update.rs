//! How the SQL stores read a session with its window rows and apply an update to it.
//!
//! - **SQLite** runs in the process: a statement costs a hop to the connection's worker thread,
//!   not a network round trip. An update takes the database write lock (`BEGIN IMMEDIATE`),
//!   reads, runs the update once and writes, so concurrent posts queue on the lock — first on
//!   the store's fair async lock, so that within a process none waits in SQLite's busy handler.
//! - **PostgreSQL** is shared by replicas over the network, where each statement is a round
//!   trip and costs the database a backend wake-up. An update is optimistic and takes two:
//!   one statement reads the session, its window rows and the batch's stored answers from one
//!   snapshot; after the update has run, one statement writes the session row, conditional on
//!   it being unchanged (same `query_count` and `last_seq`: every applied query raises the one
//!   and moves the other), together with the new query rows. When another post got in first
//!   the write changes nothing and the update runs again on what that post left, where its
//!   sequence numbers are now replays. Before this (issue 15) a post took six round trips:
//!   BEGIN, SELECT … FOR UPDATE, the window rows, INSERT, UPDATE, COMMIT.
//! - Both keep the STPE window each session had when this process last wrote it
//!   ([`WindowCache`]): a read whose session row shows that nobody wrote the session since
//!   (the same `query_count`, `last_seq` and `window_from_seq`) takes the window from there and
//!   does not read the ≈ 50 window rows (≈ 30 KiB) again. Query rows are written once and never
//!   change, and every applied query raises `query_count`, so that check is exact across
//!   replicas.

use super::*;
use crate::lru::SharedLru;
use std::sync::Arc;

/// Sessions whose window a store keeps (≈ 30 KiB each at L = 50): a replica's share of a fleet;
/// a session beyond it reads its window rows, nothing else changes.
const WINDOWS_KEPT: usize = 1024;

/// `(seq, window entry)` of a session's window rows, shared between the cache and a read.
type WindowRows = Arc<Vec<(u64, Vec<u8>)>>;

/// A session's window rows as this process wrote them, with the session row's version.
#[derive(Clone)]
struct CachedWindow {
    version: WindowVersion,
    rows: WindowRows,
}

/// What identifies a session's window: any write to the session changes `query_count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct WindowVersion {
    query_count: u64,
    last_seq: Option<u64>,
    window_from_seq: Option<u64>,
}

impl WindowVersion {
    fn of(s: &SessionRecord) -> Self {
        Self { query_count: s.query_count, last_seq: s.last_seq, window_from_seq: s.window_from_seq }
    }
}

/// The windows of recently written sessions (least recently used out first).
pub(in crate::storage) struct WindowCache {
    entries: SharedLru<CachedWindow>,
}

impl Default for WindowCache {
    fn default() -> Self {
        Self { entries: SharedLru::new(WINDOWS_KEPT) }
    }
}

impl WindowCache {
    fn get(&self, id: &str) -> Option<(WindowVersion, WindowRows)> {
        self.entries.get(id).map(|c| (c.version, c.rows))
    }

    /// Keeps the window `session` has after an update that read it at version `read` with the
    /// window rows `before` and wrote `rows`. The rows from the new `window_from_seq` on are
    /// known only when it did not move back past what was read: otherwise (a start before the
    /// old one, or after a state that held its whole window) query rows written earlier may
    /// hold entries that were not read, and the session is forgotten instead.
    fn put_written(
        &self,
        session: &SessionRecord,
        read: WindowVersion,
        before: &[(u64, Vec<u8>)],
        rows: &[QueryRow],
    ) {
        let window = match session.window_from_seq {
            None => Some(Vec::new()),
            Some(from) => {
                let known = match (read.window_from_seq, read.last_seq) {
                    (Some(old), _) if old <= from => true,
                    // Every row from `from` on is one this update wrote.
                    (_, Some(last)) => from > last,
                    (_, None) => true,
                };
                known.then(|| {
                    before
                        .iter()
                        .filter(|(seq, _)| *seq >= from)
                        .cloned()
                        .chain(
                            rows.iter()
                                .filter(|q| q.seq >= from)
                                .filter_map(|q| Some((q.seq, q.window_entry.clone()?))),
                        )
                        .collect()
                })
            }
        };
        match window {
            Some(window) => self.entries.insert(
                &session.id,
                CachedWindow { version: WindowVersion::of(session), rows: Arc::new(window) },
            ),
            None => self.entries.forget(&session.id),
        }
    }

    fn forget(&self, id: &str) {
        self.entries.forget(id);
    }
}

/// How often a PostgreSQL update runs again after losing a race before it answers 503
/// `session_busy` (the client retries with the same seq). Losing needs another post to the
/// same session to be written between this one's read and write; eight in a row means the
/// session is being hammered.
const PG_UPDATE_ATTEMPTS: usize = 8;

/// Query rows written by one SQLite statement at most (5 parameters each, far below SQLite's
/// 32,766): a batch of up to this many queries is written in one statement.
const SQLITE_ROWS_AT_ONCE: usize = 256;

/// The SQL that writes `rows` new query rows and, when `with_session`, the session row. Its
/// parameters: `$1`–`$6` the session's state, `window_from_seq`, `last_seq`, `query_count`,
/// the time (ms) and id (bound even where unused), then per row its seq, track x and y,
/// result and window entry.
fn sqlite_write_sql(rows: usize, with_session: bool) -> String {
    let mut sql = String::new();
    if rows > 0 {
        sql.push_str(
            "INSERT INTO session_queries (session_id, seq, track_x, track_y, result, window_entry, \
             created_at_ms) VALUES ",
        );
        for r in 0..rows {
            let p = 7 + 5 * r;
            if r > 0 {
                sql.push_str(", ");
            }
            sql.push_str(&format!("($6, ${p}, ${}, ${}, ${}, ${}, $5)", p + 1, p + 2, p + 3, p + 4));
        }
        sql.push(';');
    }
    if with_session {
        sql.push_str(
            "UPDATE sessions SET state = $1, window_from_seq = $2, last_seq = $3, query_count = $4, \
             last_result = NULL, updated_at_ms = $5 WHERE id = $6;",
        );
    }
    sql
}

impl SqliteStore {
    /// `(seq, window entry)` of session `id`'s query rows from `from` on that hold one.
    async fn window_rows(
        conn: &mut sqlx::SqliteConnection,
        id: &str,
        from: Option<u64>,
    ) -> StorageResult<Vec<(u64, Vec<u8>)>> {
        let Some(from) = from else { return Ok(Vec::new()) };
        let rows = sqlx::query(
            "SELECT seq, window_entry FROM session_queries \
             WHERE session_id = $1 AND seq >= $2 AND window_entry IS NOT NULL ORDER BY seq",
        )
        .bind(id)
        .bind(from as i64)
        .fetch_all(&mut *conn)
        .await?;
        rows.iter().map(|r| Ok((r.try_get::<i64, _>("seq")? as u64, r.try_get("window_entry")?))).collect()
    }

    /// Session `id` without its window rows, read on `conn`.
    async fn session_row_in(
        conn: &mut sqlx::SqliteConnection,
        id: &str,
    ) -> StorageResult<Option<SessionRecord>> {
        let row = sqlx::query(&format!("SELECT {SESSION_COLUMNS} FROM sessions WHERE id = $1"))
            .bind(id)
            .fetch_optional(&mut *conn)
            .await?;
        row.as_ref().map(session_from_row).transpose()
    }

    /// Session `id` with its window rows, read on `conn` (inside the caller's transaction).
    async fn session_in(conn: &mut sqlx::SqliteConnection, id: &str) -> StorageResult<Option<SessionRecord>> {
        let Some(mut session) = Self::session_row_in(conn, id).await? else { return Ok(None) };
        session.window_rows = Self::window_rows(conn, id, session.window_from_seq).await?;
        Ok(Some(session))
    }

    pub(super) async fn read_session_with_window(&self, id: &str) -> StorageResult<Option<SessionRecord>> {
        // A deferred transaction reads one snapshot (WAL mode), so a concurrent update cannot
        // slip between the session row and its window rows.
        let mut tx = self.pool().begin().await?;
        let session = Self::session_in(&mut tx, id).await?;
        tx.commit().await?;
        Ok(session)
    }

    pub(super) async fn apply_session_update(
        &self,
        id: &str,
        seqs: &[u64],
        update: SessionUpdate,
    ) -> StorageResult<SessionRecord> {
        // Posts of this process queue on a fair async lock first: waiting for SQLite's own lock
        // means its busy handler's sleeps (growing to 100 ms), which served some posts seconds
        // late under load while others went first.
        let _turn = self.update_turns.lock().await;
        // The write lock is taken before the session is read, so two posts (in any process)
        // cannot both start from the same state.
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let Some(mut session) = Self::session_row_in(&mut tx, id).await? else {
            self.windows.forget(id);
            return Err(StorageError::NotFound(format!("no session {id:?}")));
        };
        let read = WindowVersion::of(&session);
        let before = match self.windows.get(id) {
            Some((version, rows)) if version == read => rows,
            _ => Arc::new(Self::window_rows(&mut tx, id, session.window_from_seq).await?),
        };
        session.window_rows = (*before).clone();
        let mut stored = Vec::with_capacity(seqs.len());
        for &seq in seqs {
            // Only applied numbers have rows, and none is past `last_seq`.
            if session.last_seq.is_none_or(|last| seq > last) {
                stored.push(None);
                continue;
            }
            let r: Option<String> =
                sqlx::query_scalar("SELECT result FROM session_queries WHERE session_id = $1 AND seq = $2")
                    .bind(id)
                    .bind(seq as i64)
                    .fetch_optional(&mut *tx)
                    .await?;
            stored.push(r);
        }
        let (mut session, rows) = update(session, stored).await.map_err(StorageError::Rejected)?;
        let now = now_ms();
        session.updated_at_ms = now;
        // The session row and the new query rows in one statement (one hop to the connection's
        // worker, not one per row and one more for the session); at most `SQLITE_ROWS_AT_ONCE`
        // rows to a statement, the last of them with the session row's update.
        let mut chunks = rows.chunks(SQLITE_ROWS_AT_ONCE).peekable();
        loop {
            let chunk = chunks.next().unwrap_or_default();
            let last = chunks.peek().is_none();
            let sql = sqlite_write_sql(chunk.len(), last);
            let mut statement = sqlx::query(&sql)
                .bind(&session.state)
                .bind(session.window_from_seq.map(|v| v as i64))
                .bind(session.last_seq.map(|v| v as i64))
                .bind(session.query_count as i64)
                .bind(now)
                .bind(id);
            for q in chunk {
                statement = statement
                    .bind(q.seq as i64)
                    .bind(q.track[0])
                    .bind(q.track[1])
                    .bind(&q.result)
                    .bind(&q.window_entry);
            }
            statement.execute(&mut *tx).await?;
            if last {
                break;
            }
        }
        tx.commit().await?;
        self.windows.put_written(&session, read, &before, &rows);
        Ok(written(session, &rows))
    }
}

/// The session, its window rows and the stored answers of `seqs` (`None` where not applied),
/// in one statement and so from one snapshot. The query rows are aggregated into arrays so that
/// the session row, state included, comes back once and not once per window row. When the
/// session row is still at the version `$3`–`$5` of the window this process holds
/// (`window_cached`), the window rows are not read: the condition depends on the session row
/// only, so PostgreSQL tests it once before it would scan them.
static PG_READ_SESSION: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    let cached = "(sessions.query_count = $3 AND sessions.last_seq IS NOT DISTINCT FROM $4 \
                  AND sessions.window_from_seq IS NOT DISTINCT FROM $5)";
    format!(
        "SELECT {SESSION_COLUMNS}, {cached} AS window_cached, w.window_seqs, w.window_entries, \
         a.answer_seqs, a.answers \
         FROM sessions LEFT JOIN LATERAL (SELECT \
         array_agg(q.seq ORDER BY q.seq) AS window_seqs, array_agg(q.window_entry ORDER BY q.seq) AS window_entries \
         FROM session_queries q WHERE NOT {cached} AND q.session_id = sessions.id \
         AND q.seq >= sessions.window_from_seq AND q.window_entry IS NOT NULL) w ON TRUE \
         LEFT JOIN LATERAL (SELECT array_agg(q.seq) AS answer_seqs, array_agg(q.result) AS answers \
         FROM session_queries q WHERE q.session_id = sessions.id AND q.seq = ANY($2)) a ON TRUE \
         WHERE sessions.id = $1"
    )
});

/// Writes the session row if it is as the update read it, and the new query rows with it (they
/// are inserted from the updated row, so not at all when it was not). Gives how many session
/// rows it updated: 1, or 0 when another post got in first or the session is gone.
const PG_WRITE_SESSION: &str = "WITH up AS (\
     UPDATE sessions SET state = $1, window_from_seq = $2, last_seq = $3, query_count = $4, \
     last_result = NULL, updated_at_ms = $5 \
     WHERE id = $6 AND query_count = $7 AND last_seq IS NOT DISTINCT FROM $8 RETURNING id), \
     ins AS (INSERT INTO session_queries (session_id, seq, track_x, track_y, result, window_entry, created_at_ms) \
     SELECT up.id, r.seq, r.x, r.y, r.result, r.entry, $5 FROM up, \
     UNNEST($9::BIGINT[], $10::DOUBLE PRECISION[], $11::DOUBLE PRECISION[], $12::TEXT[], $13::BYTEA[]) \
     AS r(seq, x, y, result, entry)) \
     SELECT COUNT(*) FROM up";

impl PgStore {
    /// The session with its window rows (shared with the window cache: `Arc`), and the stored
    /// answers of `seqs`.
    async fn read_session(
        &self,
        id: &str,
        seqs: &[u64],
    ) -> StorageResult<Option<(SessionRecord, WindowRows, Vec<Option<String>>)>> {
        let wanted: Vec<i64> = seqs.iter().map(|&s| s as i64).collect();
        let cached = self.windows.get(id);
        let version = cached.as_ref().map(|(v, _)| *v);
        let row = sqlx::query(&PG_READ_SESSION)
            .bind(id)
            .bind(&wanted)
            // -1: no window held, which no session's count equals.
            .bind(version.map_or(-1, |v| v.query_count as i64))
            .bind(version.and_then(|v| v.last_seq).map(|v| v as i64))
            .bind(version.and_then(|v| v.window_from_seq).map(|v| v as i64))
            .fetch_optional(self.pool())
            .await?;
        let Some(row) = row else {
            self.windows.forget(id);
            return Ok(None);
        };
        let session = session_from_row(&row)?;
        let window = match cached {
            Some((_, rows)) if row.try_get::<bool, _>("window_cached")? => rows,
            _ => {
                let window_seqs: Vec<i64> =
                    row.try_get::<Option<Vec<i64>>, _>("window_seqs")?.unwrap_or_default();
                let window_entries: Vec<Vec<u8>> =
                    row.try_get::<Option<Vec<Vec<u8>>>, _>("window_entries")?.unwrap_or_default();
                if window_seqs.len() != window_entries.len() {
                    return Err(StorageError::Corrupt(format!("session {id:?}: window rows do not pair up")));
                }
                Arc::new(window_seqs.into_iter().map(|s| s as u64).zip(window_entries).collect())
            }
        };
        let answer_seqs: Vec<i64> = row.try_get::<Option<Vec<i64>>, _>("answer_seqs")?.unwrap_or_default();
        let answers: Vec<String> = row.try_get::<Option<Vec<String>>, _>("answers")?.unwrap_or_default();
        let stored = wanted
            .iter()
            .map(|seq| answer_seqs.iter().position(|s| s == seq).and_then(|i| answers.get(i).cloned()))
            .collect();
        Ok(Some((session, window, stored)))
    }

    pub(super) async fn read_session_with_window(&self, id: &str) -> StorageResult<Option<SessionRecord>> {
        Ok(self.read_session(id, &[]).await?.map(|(mut session, window, _)| {
            session.window_rows = (*window).clone();
            session
        }))
    }

    pub(super) async fn apply_session_update(
        &self,
        id: &str,
        seqs: &[u64],
        update: SessionUpdate,
    ) -> StorageResult<SessionRecord> {
        for _ in 0..PG_UPDATE_ATTEMPTS {
            let Some((mut session, before, stored)) = self.read_session(id, seqs).await? else {
                return Err(StorageError::NotFound(format!("no session {id:?}")));
            };
            session.window_rows = (*before).clone();
            let read = WindowVersion::of(&session);
            let read_as = (session.query_count as i64, session.last_seq.map(|v| v as i64));
            let (mut session, rows) = update(session, stored).await.map_err(StorageError::Rejected)?;
            let now = now_ms();
            let updated: i64 = sqlx::query_scalar(PG_WRITE_SESSION)
                .bind(&session.state)
                .bind(session.window_from_seq.map(|v| v as i64))
                .bind(session.last_seq.map(|v| v as i64))
                .bind(session.query_count as i64)
                .bind(now)
                .bind(id)
                .bind(read_as.0)
                .bind(read_as.1)
                .bind(rows.iter().map(|q| q.seq as i64).collect::<Vec<_>>())
                .bind(rows.iter().map(|q| q.track[0]).collect::<Vec<_>>())
                .bind(rows.iter().map(|q| q.track[1]).collect::<Vec<_>>())
                .bind(rows.iter().map(|q| q.result.as_str()).collect::<Vec<_>>())
                .bind(rows.iter().map(|q| q.window_entry.as_deref()).collect::<Vec<_>>())
                .fetch_one(self.pool())
                .await?;
            if updated == 1 {
                session.updated_at_ms = now;
                self.windows.put_written(&session, read, &before, &rows);
                return Ok(written(session, &rows));
            }
            // Another post was written meanwhile, or the session is gone: read again.
        }
        Err(StorageError::Busy(format!(
            "session {id:?} is being updated by other requests; retry with the same seq"
        )))
    }
}

/// The session as an update left it, as a later read gives it: without window rows, with the
/// answer of the query row at `last_seq`.
fn written(mut session: SessionRecord, rows: &[QueryRow]) -> SessionRecord {
    session.window_rows = Vec::new();
    session.last_result = match session.last_seq {
        Some(last) => {
            rows.iter().rev().find(|r| r.seq == last).map(|r| r.result.clone()).or(session.last_result)
        }
        None => session.last_result,
    };
    session
}
