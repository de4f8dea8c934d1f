//! The SQLite and PostgreSQL stores. One macro writes both from the same SQL text, so the two
//! cannot drift apart; what differs (pool options, migrations folder) stays outside it.

use super::*;
use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::Row;
use std::str::FromStr;

use super::PoolSettings;

mod session_update;

/// Rows per multi-row INSERT: 5 bound values each, well under both backends' parameter limits.
const INSERT_BATCH: usize = 1000;

pub struct SqliteStore {
    pool: SqlitePool,
    windows: session_update::WindowCache,
    /// Session updates of this process take turns here, in arrival order, before they take
    /// SQLite's write lock (see `session_update`).
    update_turns: tokio::sync::Mutex<()>,
}

pub struct PgStore {
    pool: PgPool,
    /// How the pool connects, for the key-change listener's own connection.
    options: PgConnectOptions,
    windows: session_update::WindowCache,
}

/// Pool options with no idle timeout and no maximum lifetime; every pool here is built by it.
/// sqlx 0.8.6 runs a sweep over the idle connections when either is set, and a race between a
/// connection's return and another's acquisition can wrap its idle count to `usize::MAX`, after
/// which the sweep spins at 100 % CPU without ever awaiting, so its runtime never shuts down
/// (launchbadge/sqlx#3645; fixed upstream by #4289, after 0.8.6, the newest 0.8). Seen here as
/// `l2rsi key revoke` spinning after its work was done, in a CI run of `auth_api::keys::sqlite`,
/// where SQLite's key-change poll shares the pool. A local SQLite file needs no reaping; a
/// PostgreSQL connection idle for a while is pinged before use (`PG_PING_IDLE`), and one that a
/// restarted database closed is replaced then.
fn without_reaping<DB: sqlx::Database>(options: sqlx::pool::PoolOptions<DB>) -> sqlx::pool::PoolOptions<DB> {
    options.idle_timeout(None).max_lifetime(None)
}

impl SqliteStore {
    pub async fn connect(url: &str, pool: &PoolSettings) -> StorageResult<Self> {
        let opts = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(std::time::Duration::from_secs(30));
        if let Some(dir) = opts.get_filename().parent() {
            if !dir.as_os_str().is_empty() {
                std::fs::create_dir_all(dir).map_err(|e| StorageError::Backend(sqlx::Error::Io(e)))?;
            }
        }
        let pool = without_reaping(SqlitePoolOptions::new())
            .max_connections(pool.max_connections.max(1))
            .acquire_timeout(pool.acquire_timeout)
            // A file in this process cannot drop the connection: no ping (a worker-thread hop)
            // before each statement.
            .test_before_acquire(false)
            .connect_with(opts)
            .await?;
        Ok(Self { pool, windows: Default::default(), update_turns: tokio::sync::Mutex::new(()) })
    }

    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }
}

/// A PostgreSQL connection idle for longer is pinged before it is used.
const PG_PING_IDLE: std::time::Duration = std::time::Duration::from_secs(1);

impl PgStore {
    pub async fn connect(url: &str, pool: &PoolSettings) -> StorageResult<Self> {
        // Every statement here is a lookup by key that sqlx prepares once per connection. With
        // the default plan cache PostgreSQL re-planned the session read on every execution
        // (0.2–0.3 ms, as long as running it); a generic plan is made once per connection.
        let options = PgConnectOptions::from_str(url)?.options([("plan_cache_mode", "force_generic_plan")]);
        let listener_options = options.clone();
        let pool = without_reaping(PgPoolOptions::new())
            .max_connections(pool.max_connections.max(1))
            // Short, so that an outage answers 503 quickly instead of piling requests up.
            .acquire_timeout(pool.acquire_timeout)
            // sqlx pings every connection it hands out by default: a round trip before each
            // statement. Only one idle for a while is pinged here (a restarted database has
            // closed it); one in use that breaks fails its request with a 503, as any
            // statement that meets an outage does.
            .test_before_acquire(false)
            .before_acquire(|conn, meta| {
                Box::pin(async move {
                    if meta.idle_for > PG_PING_IDLE {
                        sqlx::Connection::ping(conn).await?;
                    }
                    Ok(true)
                })
            })
            .connect_with(options)
            .await?;
        Ok(Self { pool, options: listener_options, windows: Default::default() })
    }

    pub fn pool(&self) -> &PgPool {
        &self.pool
    }

    async fn open_key_changes(&self) -> StorageResult<Option<Box<dyn KeyChanges>>> {
        // A pool of one connection of its own: the listener holds it for as long as it listens,
        // and the statements' pool keeps all of its connections.
        let pool =
            without_reaping(PgPoolOptions::new()).max_connections(1).connect_lazy_with(self.options.clone());
        Ok(Some(Box::new(PgKeyChanges { pool, listener: None })))
    }
}

impl SqliteStore {
    async fn open_key_changes(&self) -> StorageResult<Option<Box<dyn KeyChanges>>> {
        Ok(Some(Box::new(SqliteKeyChanges { pool: self.pool.clone(), seen: None })))
    }
}

/// How often a SQLite server reads migration 7's key-change counter: a key revoked by another
/// process (the CLI, `sqlite3`) is refused by this one at most this long after the commit.
/// Four reads a second cost nothing beside a fleet's queries, each of which no longer reads
/// its key.
const SQLITE_KEY_POLL: std::time::Duration = std::time::Duration::from_millis(250);

/// SQLite cannot notify another process: polls the counter that migration 7's triggers raise
/// on every change to `api_keys`. The counter is in the file, so no change is missed between
/// two reads, nor while reads fail (after a failed read the feed reports `Listening` anew and
/// the cache starts empty anyway).
struct SqliteKeyChanges {
    pool: SqlitePool,
    /// The counter at the last read; `None` before the first and after a failed read.
    seen: Option<i64>,
}

impl SqliteKeyChanges {
    async fn read(&self) -> StorageResult<i64> {
        Ok(sqlx::query_scalar("SELECT generation FROM api_key_generation WHERE id = 1")
            .fetch_one(&self.pool)
            .await?)
    }
}

#[async_trait]
impl KeyChanges for SqliteKeyChanges {
    async fn next(&mut self) -> StorageResult<KeyChange> {
        let Some(seen) = self.seen else {
            self.seen = Some(self.read().await?);
            return Ok(KeyChange::Listening);
        };
        loop {
            tokio::time::sleep(SQLITE_KEY_POLL).await;
            match self.read().await {
                Ok(now) if now == seen => {}
                Ok(now) => {
                    self.seen = Some(now);
                    return Ok(KeyChange::Changed);
                }
                Err(e) => {
                    self.seen = None;
                    return Err(e);
                }
            }
        }
    }
}

/// The channel migration 6's trigger on `api_keys` notifies.
const KEY_CHANGES_CHANNEL: &str = "l2rsi_api_keys";

/// LISTEN on [`KEY_CHANGES_CHANNEL`] over a connection of its own.
struct PgKeyChanges {
    pool: PgPool,
    listener: Option<sqlx::postgres::PgListener>,
}

#[async_trait]
impl KeyChanges for PgKeyChanges {
    async fn next(&mut self) -> StorageResult<KeyChange> {
        let Some(listener) = self.listener.as_mut() else {
            let mut listener = sqlx::postgres::PgListener::connect_with(&self.pool).await?;
            // A lost connection is reported at once (`Interrupted`), not after sqlx has
            // reconnected on its own, so that no change can pass while the loss is unknown.
            listener.eager_reconnect(false);
            listener.listen(KEY_CHANGES_CHANNEL).await?;
            self.listener = Some(listener);
            return Ok(KeyChange::Listening);
        };
        match listener.try_recv().await {
            Ok(Some(_)) => Ok(KeyChange::Changed),
            Ok(None) => {
                self.listener = None;
                Ok(KeyChange::Interrupted)
            }
            Err(e) => {
                self.listener = None;
                Err(e.into())
            }
        }
    }
}

fn map_from_row<R: Row>(row: &R) -> StorageResult<MapRecord>
where
    for<'a> &'a str: sqlx::ColumnIndex<R>,
    for<'a> i64: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> i32: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> f64: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> String: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
{
    let raster: String = row.try_get("raster")?;
    let params: String = row.try_get("params")?;
    Ok(MapRecord {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        epsg: row.try_get::<i32, _>("epsg")? as u32,
        bounds: Bounds {
            min_e: row.try_get("min_e")?,
            min_n: row.try_get("min_n")?,
            max_e: row.try_get("max_e")?,
            max_n: row.try_get("max_n")?,
        },
        raster: serde_json::from_str(&raster)
            .map_err(|e| StorageError::Corrupt(format!("raster metadata: {e}")))?,
        model_sha256: row.try_get("model_sha256")?,
        model_name: row.try_get("model_name")?,
        descriptor_dim: row.try_get::<i32, _>("descriptor_dim")? as usize,
        input_px: row.try_get::<i32, _>("input_px")? as usize,
        params: serde_json::from_str(&params)
            .map_err(|e| StorageError::Corrupt(format!("map params: {e}")))?,
        submap_count: row.try_get::<i64, _>("submap_count")? as usize,
        import_id: row.try_get("import_id")?,
        created_at_ms: row.try_get("created_at_ms")?,
    })
}

const MAP_COLUMNS: &str = "id, name, epsg, min_e, min_n, max_e, max_n, raster, model_sha256, model_name, \
     descriptor_dim, input_px, params, submap_count, import_id, created_at_ms";

// The last answer is read from its query row, not written a second time with every query
// (sessions written before that kept it in their own column, which still wins).
const SESSION_COLUMNS: &str =
    "id, map_name, map_import_id, refiner, params, state, window_from_seq, last_seq, query_count, \
     COALESCE(last_result, (SELECT q.result FROM session_queries q \
     WHERE q.session_id = sessions.id AND q.seq = sessions.last_seq)) AS last_result, \
     created_at_ms, updated_at_ms, \
     (SELECT m.import_id FROM maps m WHERE m.name = sessions.map_name) AS map_import_now";

fn session_from_row<R: Row>(row: &R) -> StorageResult<SessionRecord>
where
    for<'a> &'a str: sqlx::ColumnIndex<R>,
    for<'a> i64: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> String: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> Vec<u8>: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> Option<i64>: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> Option<String>: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
{
    Ok(SessionRecord {
        id: row.try_get("id")?,
        map_name: row.try_get("map_name")?,
        map_import_id: row.try_get("map_import_id")?,
        refiner: row.try_get("refiner")?,
        params: row.try_get("params")?,
        state: row.try_get("state")?,
        window_from_seq: row.try_get::<Option<i64>, _>("window_from_seq")?.map(|v| v as u64),
        window_rows: Vec::new(),
        last_seq: row.try_get::<Option<i64>, _>("last_seq")?.map(|v| v as u64),
        query_count: row.try_get::<i64, _>("query_count")? as u64,
        last_result: row.try_get("last_result")?,
        created_at_ms: row.try_get("created_at_ms")?,
        updated_at_ms: row.try_get("updated_at_ms")?,
        map_import_now: match row.try_get::<Option<String>, _>("map_import_now")? {
            Some(import_id) => MapImportNow::Is(import_id),
            None => MapImportNow::Gone,
        },
    })
}

macro_rules! impl_store {
    ($store:ty, $db:ty, $backend:literal, $migrations:literal, $begin_locked:literal, $lock_clause:literal) => {
        #[async_trait]
        impl Store for $store {
            fn backend(&self) -> &'static str {
                $backend
            }

            async fn migrate(&self) -> StorageResult<()> {
                sqlx::migrate!($migrations).run(&self.pool).await?;
                Ok(())
            }

            async fn ping(&self) -> StorageResult<()> {
                sqlx::query("SELECT 1").execute(&self.pool).await?;
                Ok(())
            }

            async fn insert_map(
                &self,
                map: &NewMap,
                submaps: &MapSubmaps,
                tiles: &[MapTile],
                replace: bool,
            ) -> StorageResult<MapRecord> {
                let dim = submaps.descriptors.dim;
                if submaps.centres.len() != submaps.descriptors.len() || dim != map.descriptor_dim {
                    return Err(StorageError::Corrupt(format!(
                        "{} centres, {} descriptors of dim {dim} (map says {})",
                        submaps.centres.len(),
                        submaps.descriptors.len(),
                        map.descriptor_dim
                    )));
                }
                // Locked from the start: on SQLite a deferred transaction that reads and then
                // writes fails at once ("database is locked", no busy wait) when another
                // connection wrote in between, e.g. a session post or the import's own progress
                // during an import over HTTP.
                let mut tx = self.pool.begin_with($begin_locked).await?;
                let existing: Option<i64> = sqlx::query_scalar("SELECT id FROM maps WHERE name = $1")
                    .bind(&map.name)
                    .fetch_optional(&mut *tx)
                    .await?;
                if let Some(id) = existing {
                    if !replace {
                        return Err(StorageError::Conflict(format!(
                            "map {:?} exists; import with --replace to overwrite it",
                            map.name
                        )));
                    }
                    sqlx::query("DELETE FROM submaps WHERE map_id = $1").bind(id).execute(&mut *tx).await?;
                    sqlx::query("DELETE FROM map_tiles WHERE map_id = $1").bind(id).execute(&mut *tx).await?;
                    sqlx::query("DELETE FROM maps WHERE id = $1").bind(id).execute(&mut *tx).await?;
                }
                let created = now_ms();
                let raster = serde_json::to_string(&map.raster).map_err(|e| StorageError::Corrupt(e.to_string()))?;
                let params = serde_json::to_string(&map.params).map_err(|e| StorageError::Corrupt(e.to_string()))?;
                let id: i64 = sqlx::query_scalar(
                    "INSERT INTO maps (name, epsg, min_e, min_n, max_e, max_n, raster, model_sha256, model_name, \
                     descriptor_dim, input_px, params, submap_count, import_id, created_at_ms) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15) RETURNING id",
                )
                .bind(&map.name)
                .bind(map.epsg as i32)
                .bind(map.bounds.min_e)
                .bind(map.bounds.min_n)
                .bind(map.bounds.max_e)
                .bind(map.bounds.max_n)
                .bind(&raster)
                .bind(&map.model_sha256)
                .bind(&map.model_name)
                .bind(map.descriptor_dim as i32)
                .bind(map.input_px as i32)
                .bind(&params)
                .bind(submaps.centres.len() as i64)
                .bind(&map.import_id)
                .bind(created)
                .fetch_one(&mut *tx)
                .await?;
                let rows: Vec<usize> = (0..submaps.centres.len()).collect();
                for chunk in rows.chunks(INSERT_BATCH) {
                    let mut qb = sqlx::QueryBuilder::<$db>::new("INSERT INTO submaps (map_id, idx, e, n, descriptor) ");
                    qb.push_values(chunk, |mut b, &i| {
                        let c = submaps.centres[i];
                        b.push_bind(id)
                            .push_bind(i as i32)
                            .push_bind(c.e)
                            .push_bind(c.n)
                            .push_bind(encode_descriptor(submaps.descriptors.row(i)));
                    });
                    qb.build().execute(&mut *tx).await?;
                }
                // Tiles are up to ~50 KB each: small batches keep statements modest.
                for chunk in tiles.chunks(64) {
                    let mut qb = sqlx::QueryBuilder::<$db>::new("INSERT INTO map_tiles (map_id, z, x, y, png) ");
                    qb.push_values(chunk, |mut b, t| {
                        b.push_bind(id)
                            .push_bind(t.z as i32)
                            .push_bind(t.x as i32)
                            .push_bind(t.y as i32)
                            .push_bind(&t.png);
                    });
                    qb.build().execute(&mut *tx).await?;
                }
                tx.commit().await?;
                Ok(MapRecord {
                    id,
                    name: map.name.clone(),
                    epsg: map.epsg,
                    bounds: map.bounds,
                    raster: map.raster.clone(),
                    model_sha256: map.model_sha256.clone(),
                    model_name: map.model_name.clone(),
                    descriptor_dim: map.descriptor_dim,
                    input_px: map.input_px,
                    params: map.params,
                    submap_count: submaps.centres.len(),
                    import_id: map.import_id.clone(),
                    created_at_ms: created,
                })
            }

            async fn list_maps(&self) -> StorageResult<Vec<MapRecord>> {
                let rows = sqlx::query(&format!("SELECT {MAP_COLUMNS} FROM maps ORDER BY name"))
                    .fetch_all(&self.pool)
                    .await?;
                rows.iter().map(map_from_row).collect()
            }

            async fn get_map(&self, name: &str) -> StorageResult<Option<MapRecord>> {
                let row = sqlx::query(&format!("SELECT {MAP_COLUMNS} FROM maps WHERE name = $1"))
                    .bind(name)
                    .fetch_optional(&self.pool)
                    .await?;
                row.as_ref().map(map_from_row).transpose()
            }

            async fn load_submaps(&self, map: &MapRecord) -> StorageResult<MapSubmaps> {
                let rows = sqlx::query("SELECT idx, e, n, descriptor FROM submaps WHERE map_id = $1 ORDER BY idx")
                    .bind(map.id)
                    .fetch_all(&self.pool)
                    .await?;
                let dim = map.descriptor_dim;
                let mut centres = Vec::with_capacity(rows.len());
                let mut data = Vec::with_capacity(rows.len() * dim);
                for (expected, row) in rows.iter().enumerate() {
                    let idx: i32 = row.try_get("idx")?;
                    if idx as usize != expected {
                        return Err(StorageError::Corrupt(format!("map {} lacks submap {expected}", map.name)));
                    }
                    centres.push(SubmapCentre { e: row.try_get("e")?, n: row.try_get("n")? });
                    let blob: Vec<u8> = row.try_get("descriptor")?;
                    decode_descriptor_into(&blob, dim, &mut data)?;
                }
                if centres.len() != map.submap_count {
                    return Err(StorageError::Corrupt(format!(
                        "map {} has {} submaps, expected {}",
                        map.name,
                        centres.len(),
                        map.submap_count
                    )));
                }
                Ok(MapSubmaps { centres, descriptors: DescriptorMatrix::new(dim, data) })
            }

            async fn delete_map(&self, name: &str) -> StorageResult<bool> {
                // Locked from the start, as `insert_map`: it reads before it writes.
                let mut tx = self.pool.begin_with($begin_locked).await?;
                let id: Option<i64> = sqlx::query_scalar("SELECT id FROM maps WHERE name = $1")
                    .bind(name)
                    .fetch_optional(&mut *tx)
                    .await?;
                let Some(id) = id else { return Ok(false) };
                sqlx::query("DELETE FROM submaps WHERE map_id = $1").bind(id).execute(&mut *tx).await?;
                sqlx::query("DELETE FROM map_tiles WHERE map_id = $1").bind(id).execute(&mut *tx).await?;
                sqlx::query("DELETE FROM maps WHERE id = $1").bind(id).execute(&mut *tx).await?;
                tx.commit().await?;
                Ok(true)
            }

            async fn get_tile(&self, map_id: i64, z: u8, x: u32, y: u32) -> StorageResult<Option<Vec<u8>>> {
                Ok(sqlx::query_scalar(
                    "SELECT png FROM map_tiles WHERE map_id = $1 AND z = $2 AND x = $3 AND y = $4",
                )
                .bind(map_id)
                .bind(z as i32)
                .bind(x as i32)
                .bind(y as i32)
                .fetch_optional(&self.pool)
                .await?)
            }

            async fn tile_count(&self, map_id: i64) -> StorageResult<u64> {
                let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM map_tiles WHERE map_id = $1")
                    .bind(map_id)
                    .fetch_one(&self.pool)
                    .await?;
                Ok(n as u64)
            }

            async fn create_key(&self, k: &ApiKeyRecord) -> StorageResult<()> {
                let r = sqlx::query(
                    "INSERT INTO api_keys (id, name, scopes, secret_sha256, created_at_ms, revoked_at_ms) \
                     VALUES ($1, $2, $3, $4, $5, $6)",
                )
                .bind(&k.id)
                .bind(&k.name)
                .bind(&k.scopes)
                .bind(&k.secret_sha256)
                .bind(k.created_at_ms)
                .bind(k.revoked_at_ms)
                .execute(&self.pool)
                .await;
                match r {
                    Ok(_) => Ok(()),
                    Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                        Err(StorageError::Conflict(format!("key {:?} exists", k.id)))
                    }
                    Err(e) => Err(e.into()),
                }
            }

            async fn list_keys(&self) -> StorageResult<Vec<ApiKeyRecord>> {
                let rows = sqlx::query(&format!("SELECT {KEY_COLUMNS} FROM api_keys ORDER BY created_at_ms, id"))
                    .fetch_all(&self.pool)
                    .await?;
                rows.iter().map(key_from_row).collect()
            }

            async fn key_by_hash(&self, secret_sha256: &str) -> StorageResult<Option<ApiKeyRecord>> {
                let row = sqlx::query(&format!("SELECT {KEY_COLUMNS} FROM api_keys WHERE secret_sha256 = $1"))
                    .bind(secret_sha256)
                    .fetch_optional(&self.pool)
                    .await?;
                row.as_ref().map(key_from_row).transpose()
            }

            async fn revoke_key(&self, id: &str, at_ms: i64, keep_an_admin: bool) -> StorageResult<RevokeOutcome> {
                // Locks the active admin keys (PostgreSQL) or the database (SQLite) so that two
                // concurrent revocations cannot both take the last two admin keys.
                let mut tx = self.pool.begin_with($begin_locked).await?;
                let admins: Vec<String> = sqlx::query_scalar(&format!(
                    "SELECT id FROM api_keys WHERE revoked_at_ms IS NULL AND ',' || scopes || ',' LIKE '%,admin,%'{}",
                    $lock_clause
                ))
                .fetch_all(&mut *tx)
                .await?;
                if keep_an_admin && admins.len() == 1 && admins[0] == id {
                    return Ok(RevokeOutcome::LastAdmin);
                }
                let n = sqlx::query(
                    "UPDATE api_keys SET revoked_at_ms = COALESCE(revoked_at_ms, $1) WHERE id = $2",
                )
                .bind(at_ms)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                tx.commit().await?;
                Ok(if n.rows_affected() > 0 { RevokeOutcome::Revoked } else { RevokeOutcome::NotFound })
            }

            async fn key_changes(&self) -> StorageResult<Option<Box<dyn KeyChanges>>> {
                self.open_key_changes().await
            }

            async fn create_import_job(&self, j: &ImportJobRecord) -> StorageResult<()> {
                let (code, message) = j.error.clone().unzip();
                let r = sqlx::query(&format!(
                    "INSERT INTO import_jobs ({JOB_COLUMNS}) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)"
                ))
                .bind(&j.id)
                .bind(&j.map_name)
                .bind(j.state.as_str())
                .bind(&j.phase)
                .bind(j.done as i64)
                .bind(j.total.map(|t| t as i64))
                .bind(&j.source)
                .bind(code)
                .bind(message)
                .bind(j.created_at_ms)
                .bind(j.heartbeat_at_ms)
                .bind(j.finished_at_ms)
                .execute(&self.pool)
                .await;
                match r {
                    Ok(_) => Ok(()),
                    Err(sqlx::Error::Database(e)) if e.is_unique_violation() => Err(StorageError::Conflict(
                        format!("an import of map {:?} is already queued or running", j.map_name),
                    )),
                    Err(e) => Err(e.into()),
                }
            }

            async fn get_import_job(&self, id: &str) -> StorageResult<Option<ImportJobRecord>> {
                let row = sqlx::query(&format!("SELECT {JOB_COLUMNS} FROM import_jobs WHERE id = $1"))
                    .bind(id)
                    .fetch_optional(&self.pool)
                    .await?;
                row.as_ref().map(job_from_row).transpose()
            }

            async fn list_import_jobs(&self, limit: u32) -> StorageResult<Vec<ImportJobRecord>> {
                let rows = sqlx::query(&format!(
                    "SELECT {JOB_COLUMNS} FROM import_jobs ORDER BY created_at_ms DESC, id DESC LIMIT $1"
                ))
                .bind(limit as i64)
                .fetch_all(&self.pool)
                .await?;
                rows.iter().map(job_from_row).collect()
            }

            async fn update_import_job(&self, id: &str, p: &JobProgress, at_ms: i64) -> StorageResult<bool> {
                let n = sqlx::query(
                    "UPDATE import_jobs SET state = $1, phase = $2, done = $3, total = $4, heartbeat_at_ms = $5 \
                     WHERE id = $6 AND state IN ('queued', 'running')",
                )
                .bind(p.state.as_str())
                .bind(&p.phase)
                .bind(p.done as i64)
                .bind(p.total.map(|t| t as i64))
                .bind(at_ms)
                .bind(id)
                .execute(&self.pool)
                .await?;
                Ok(n.rows_affected() > 0)
            }

            async fn finish_import_job(
                &self,
                id: &str,
                p: &JobProgress,
                error: Option<(&str, &str)>,
                at_ms: i64,
            ) -> StorageResult<bool> {
                let (code, message) = error.unzip();
                let n = sqlx::query(
                    "UPDATE import_jobs SET state = $1, phase = $2, done = $3, total = $4, error_code = $5, \
                     error_message = $6, heartbeat_at_ms = $7, finished_at_ms = $7 WHERE id = $8",
                )
                .bind(p.state.as_str())
                .bind(&p.phase)
                .bind(p.done as i64)
                .bind(p.total.map(|t| t as i64))
                .bind(code)
                .bind(message)
                .bind(at_ms)
                .bind(id)
                .execute(&self.pool)
                .await?;
                Ok(n.rows_affected() > 0)
            }

            async fn end_stale_import_jobs(&self, before_ms: i64, at_ms: i64) -> StorageResult<u64> {
                // A map whose import_id is the job's id was written by it: the job got that far.
                let written = "EXISTS (SELECT 1 FROM maps WHERE maps.import_id = import_jobs.id)";
                let n = sqlx::query(&format!(
                    "UPDATE import_jobs SET \
                       state = CASE WHEN {written} THEN 'succeeded' ELSE 'failed' END, \
                       phase = CASE WHEN {written} THEN 'done' ELSE 'failed' END, \
                       error_code = CASE WHEN {written} THEN NULL ELSE 'import_interrupted' END, \
                       error_message = CASE WHEN {written} THEN NULL ELSE $1 END, \
                       finished_at_ms = $2 \
                     WHERE state IN ('queued', 'running') AND heartbeat_at_ms < $3"
                ))
                .bind(INTERRUPTED_MESSAGE)
                .bind(at_ms)
                .bind(before_ms)
                .execute(&self.pool)
                .await?;
                Ok(n.rows_affected())
            }
        }

        #[async_trait]
        impl SessionStore for $store {
            fn session_backend(&self) -> &'static str {
                $backend
            }

            async fn session_ping(&self) -> StorageResult<()> {
                self.ping().await
            }

            async fn create_session(&self, s: &SessionRecord) -> StorageResult<()> {
                sqlx::query(
                    "INSERT INTO sessions (id, map_name, map_import_id, refiner, params, state, window_from_seq, \
                     last_seq, query_count, last_result, created_at_ms, updated_at_ms) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)",
                )
                .bind(&s.id)
                .bind(&s.map_name)
                .bind(&s.map_import_id)
                .bind(&s.refiner)
                .bind(&s.params)
                .bind(&s.state)
                .bind(s.window_from_seq.map(|v| v as i64))
                .bind(s.last_seq.map(|v| v as i64))
                .bind(s.query_count as i64)
                .bind(&s.last_result)
                .bind(s.created_at_ms)
                .bind(s.updated_at_ms)
                .execute(&self.pool)
                .await?;
                Ok(())
            }

            async fn get_session(&self, id: &str) -> StorageResult<Option<SessionRecord>> {
                let row = sqlx::query(&format!("SELECT {SESSION_COLUMNS} FROM sessions WHERE id = $1"))
                    .bind(id)
                    .fetch_optional(&self.pool)
                    .await?;
                row.as_ref().map(session_from_row).transpose()
            }

            fn keeps_window_rows(&self) -> bool {
                true
            }

            fn reads_map_imports(&self) -> bool {
                true
            }

            async fn get_session_with_window(&self, id: &str) -> StorageResult<Option<SessionRecord>> {
                self.read_session_with_window(id).await
            }

            async fn list_sessions(&self, map_name: &str, limit: u32) -> StorageResult<Vec<SessionRecord>> {
                let rows = sqlx::query(&format!(
                    "SELECT {SESSION_COLUMNS} FROM sessions WHERE map_name = $1 ORDER BY updated_at_ms DESC LIMIT $2"
                ))
                .bind(map_name)
                .bind(limit as i64)
                .fetch_all(&self.pool)
                .await?;
                rows.iter().map(session_from_row).collect()
            }

            async fn delete_session(&self, id: &str) -> StorageResult<bool> {
                let mut tx = self.pool.begin().await?;
                sqlx::query("DELETE FROM session_queries WHERE session_id = $1").bind(id).execute(&mut *tx).await?;
                let n = sqlx::query("DELETE FROM sessions WHERE id = $1").bind(id).execute(&mut *tx).await?;
                tx.commit().await?;
                Ok(n.rows_affected() > 0)
            }

            async fn session_track(&self, id: &str) -> StorageResult<Vec<(u64, [f64; 2])>> {
                let rows = sqlx::query(
                    "SELECT seq, track_x, track_y FROM session_queries WHERE session_id = $1 ORDER BY seq",
                )
                .bind(id)
                .fetch_all(&self.pool)
                .await?;
                rows.iter()
                    .map(|r| Ok((r.try_get::<i64, _>("seq")? as u64, [r.try_get("track_x")?, r.try_get("track_y")?])))
                    .collect()
            }

            async fn update_session(
                &self,
                id: &str,
                seqs: &[u64],
                update: SessionUpdate,
            ) -> StorageResult<SessionRecord> {
                self.apply_session_update(id, seqs, update).await
            }

            async fn expire_sessions(&self, before_ms: i64) -> StorageResult<u64> {
                let mut tx = self.pool.begin().await?;
                sqlx::query(
                    "DELETE FROM session_queries WHERE session_id IN (SELECT id FROM sessions WHERE updated_at_ms < $1)",
                )
                .bind(before_ms)
                .execute(&mut *tx)
                .await?;
                let n = sqlx::query("DELETE FROM sessions WHERE updated_at_ms < $1").bind(before_ms).execute(&mut *tx).await?;
                tx.commit().await?;
                Ok(n.rows_affected())
            }

            async fn count_sessions_since(&self, since_ms: i64) -> StorageResult<Vec<(String, u64)>> {
                let rows = sqlx::query(
                    "SELECT map_name, COUNT(*) AS n FROM sessions WHERE updated_at_ms >= $1 \
                     GROUP BY map_name ORDER BY map_name",
                )
                .bind(since_ms)
                .fetch_all(&self.pool)
                .await?;
                rows.iter()
                    .map(|r| Ok((r.try_get("map_name")?, r.try_get::<i64, _>("n")? as u64)))
                    .collect()
            }
        }
    };
}

const INTERRUPTED_MESSAGE: &str =
    "the server running this import stopped before it finished; the map is as it was — start the import again";

const JOB_COLUMNS: &str = "id, map_name, state, phase, done, total, source, error_code, error_message, \
     created_at_ms, heartbeat_at_ms, finished_at_ms";

fn job_from_row<R: Row>(row: &R) -> StorageResult<ImportJobRecord>
where
    for<'a> &'a str: sqlx::ColumnIndex<R>,
    for<'a> i64: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> String: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> Option<i64>: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> Option<String>: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
{
    let state: String = row.try_get("state")?;
    let code: Option<String> = row.try_get("error_code")?;
    let message: Option<String> = row.try_get("error_message")?;
    Ok(ImportJobRecord {
        id: row.try_get("id")?,
        map_name: row.try_get("map_name")?,
        state: JobState::parse(&state)
            .ok_or_else(|| StorageError::Corrupt(format!("import job state {state:?}")))?,
        phase: row.try_get("phase")?,
        done: row.try_get::<i64, _>("done")?.max(0) as u64,
        total: row.try_get::<Option<i64>, _>("total")?.map(|t| t.max(0) as u64),
        source: row.try_get("source")?,
        error: code.map(|c| (c, message.unwrap_or_default())),
        created_at_ms: row.try_get("created_at_ms")?,
        heartbeat_at_ms: row.try_get("heartbeat_at_ms")?,
        finished_at_ms: row.try_get("finished_at_ms")?,
    })
}

const KEY_COLUMNS: &str = "id, name, scopes, secret_sha256, created_at_ms, revoked_at_ms";

fn key_from_row<R: Row>(row: &R) -> StorageResult<ApiKeyRecord>
where
    for<'a> &'a str: sqlx::ColumnIndex<R>,
    for<'a> i64: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> String: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
    for<'a> Option<i64>: sqlx::Decode<'a, R::Database> + sqlx::Type<R::Database>,
{
    Ok(ApiKeyRecord {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        scopes: row.try_get("scopes")?,
        secret_sha256: row.try_get("secret_sha256")?,
        created_at_ms: row.try_get("created_at_ms")?,
        revoked_at_ms: row.try_get("revoked_at_ms")?,
    })
}

// How a transaction that reads before it writes (`revoke_key`) locks. SQLite: BEGIN IMMEDIATE
// takes the database write lock up front (a deferred transaction that reads first would fail to
// upgrade under contention). PostgreSQL: row locks on what it read.
impl_store!(SqliteStore, sqlx::Sqlite, "sqlite", "../../migrations/sqlite", "BEGIN IMMEDIATE", "");
impl_store!(PgStore, sqlx::Postgres, "postgres", "../../migrations/postgres", "BEGIN", " FOR UPDATE");
