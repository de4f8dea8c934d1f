//! The SQLite and PostgreSQL stores. One macro writes both from the same SQL text, so the two
//! cannot drift apart; what differs (pool options, migrations folder) stays outside it.

use super::*;
use sqlx::postgres::{PgPool, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::Row;
use std::str::FromStr;

/// Rows per multi-row INSERT: 5 bound values each, well under both backends' parameter limits.
const INSERT_BATCH: usize = 1000;

pub struct SqliteStore {
    pool: SqlitePool,
}

pub struct PgStore {
    pool: PgPool,
}

impl SqliteStore {
    pub async fn connect(url: &str, max_connections: u32) -> StorageResult<Self> {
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
        let pool =
            SqlitePoolOptions::new().max_connections(max_connections.max(1)).connect_with(opts).await?;
        Ok(Self { pool })
    }

    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }
}

impl PgStore {
    pub async fn connect(url: &str, max_connections: u32) -> StorageResult<Self> {
        let pool = PgPoolOptions::new()
            .max_connections(max_connections.max(1))
            .acquire_timeout(std::time::Duration::from_secs(10))
            .connect(url)
            .await?;
        Ok(Self { pool })
    }

    pub fn pool(&self) -> &PgPool {
        &self.pool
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

macro_rules! impl_store {
    ($store:ty, $db:ty, $backend:literal, $migrations:literal) => {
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

            async fn insert_map(&self, map: &NewMap, submaps: &MapSubmaps, replace: bool) -> StorageResult<MapRecord> {
                let dim = submaps.descriptors.dim;
                if submaps.centres.len() != submaps.descriptors.len() || dim != map.descriptor_dim {
                    return Err(StorageError::Corrupt(format!(
                        "{} centres, {} descriptors of dim {dim} (map says {})",
                        submaps.centres.len(),
                        submaps.descriptors.len(),
                        map.descriptor_dim
                    )));
                }
                let mut tx = self.pool.begin().await?;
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
                let mut tx = self.pool.begin().await?;
                let id: Option<i64> = sqlx::query_scalar("SELECT id FROM maps WHERE name = $1")
                    .bind(name)
                    .fetch_optional(&mut *tx)
                    .await?;
                let Some(id) = id else { return Ok(false) };
                sqlx::query("DELETE FROM submaps WHERE map_id = $1").bind(id).execute(&mut *tx).await?;
                sqlx::query("DELETE FROM maps WHERE id = $1").bind(id).execute(&mut *tx).await?;
                tx.commit().await?;
                Ok(true)
            }
        }
    };
}

impl_store!(SqliteStore, sqlx::Sqlite, "sqlite", "migrations/sqlite");
impl_store!(PgStore, sqlx::Postgres, "postgres", "migrations/postgres");
