//! The application layer: what the CLI and the HTTP handlers call. It joins the pure core
//! (encoder, index, BEV, refinement) with storage, and owns the in-memory cache of loaded maps.
//! No HTTP types here.

pub mod background;
pub mod compute;
pub mod density;
pub mod embedder;
pub mod error;
pub mod import;
pub mod import_jobs;
pub mod key_cache;
pub mod keys;
pub mod localize;
pub mod maps;
pub mod query;
pub mod session_headers;
pub mod session_state;
pub mod sessions;
pub mod tiles;

pub use error::AppError;
pub use maps::{LoadedMap, MapRegistry};

use crate::config::Config;
use crate::storage::{DynSessionStore, DynStore};
use l2rsi_core::encoder::{Encoder, EncoderOptions};
use std::sync::Arc;

/// Everything a request needs, shared by all handlers.
pub struct Service {
    pub config: Config,
    pub store: DynStore,
    /// Where sessions live: `store` itself, or Redis (`sessions.store`).
    pub sessions: DynSessionStore,
    /// The Redis connection of a shared rate limit (when sessions are on Redis).
    pub shared_rate: Option<crate::storage::RedisConn>,
    pub encoder: Arc<Encoder>,
    /// The encoder worker that batches the BEVs of concurrent queries.
    pub embedder: embedder::Embedder,
    pub maps: MapRegistry,
    /// The immutable part of recently posted-to sessions (one session read per post, not two).
    pub session_headers: session_headers::SessionHeaders,
    pub metrics: crate::metrics::Metrics,
    pub rate_limiter: Option<keys::KeyRateLimiter>,
    /// Checked API keys (used only while the store's change feed listens: PostgreSQL).
    pub key_cache: Arc<key_cache::KeyCache>,
    /// Where every CPU-bound step of a request runs (bounded; sheds load when full).
    pub compute: compute::ComputePool,
    /// Request-body bytes that may be held at once, in units of [`BODY_UNIT`] bytes.
    pub body_budget: Arc<tokio::sync::Semaphore>,
    /// Import jobs that may run at once (`import.max_running`); the rest wait, queued.
    pub import_slots: Arc<tokio::sync::Semaphore>,
}

/// Session headers a replica keeps (about 300 bytes each); a session past it costs one more
/// read per post, nothing else.
const SESSION_HEADERS_KEPT: usize = 16_384;

/// The unit of [`Service::body_budget`].
pub const BODY_UNIT: u64 = 64 << 10;

impl Service {
    /// Connects to the database, applies migrations and loads the encoder.
    pub async fn open(config: Config) -> anyhow::Result<Arc<Self>> {
        let store =
            crate::storage::open_configured(&config.database, config.database.max_connections).await?;
        let idle_ms = config.sessions.idle_timeout_s.saturating_mul(1000);
        let (sessions, shared_rate): (DynSessionStore, _) = if config.sessions.store.is_empty() {
            (store.clone(), None)
        } else {
            let redis = crate::storage::RedisSessionStore::connect(
                &config.sessions.store,
                idle_ms,
                config.sessions.answers_kept(),
            )
            .await?;
            let conn = redis.connection();
            (Arc::new(redis), Some(conn))
        };
        let encoder = Arc::new(load_encoder(&config)?);
        let embedder = embedder::Embedder::start(
            encoder.clone(),
            config.encoder.batch_size,
            std::time::Duration::from_micros(config.encoder.max_wait_us),
            config.encoder.queue,
        )?;
        let maps = MapRegistry::new(config.index.clone());
        let metrics = crate::metrics::Metrics::new(&encoder.info().name)?;
        let rate_limiter = keys::rate_limiter(&config.auth);
        let key_cache =
            Arc::new(key_cache::KeyCache::new(std::time::Duration::from_secs(config.auth.key_cache_s)));
        let compute = compute::ComputePool::new(
            config.server.compute_workers,
            config.server.compute_queue,
            metrics.compute_queue_depth.clone(),
            metrics.compute_shed.clone(),
        );
        let units =
            (config.server.max_inflight_body_bytes / BODY_UNIT).clamp(1, u32::MAX as u64 >> 4) as usize;
        let body_budget = Arc::new(tokio::sync::Semaphore::new(units));
        let import_slots = Arc::new(tokio::sync::Semaphore::new(config.import.max_running.max(1)));
        Ok(Arc::new(Self {
            config,
            store,
            sessions,
            shared_rate,
            encoder,
            embedder,
            maps,
            session_headers: session_headers::SessionHeaders::new(SESSION_HEADERS_KEPT),
            metrics,
            rate_limiter,
            key_cache,
            compute,
            body_budget,
            import_slots,
        }))
    }

    /// Whether the session store is the SQL store itself (`sessions.store` empty).
    pub fn sessions_in_database(&self) -> bool {
        std::ptr::addr_eq(Arc::as_ptr(&self.store), Arc::as_ptr(&self.sessions))
    }

    /// How point clouds become BEVs for this service's encoder (SPEC §3).
    pub fn bev_params(&self) -> l2rsi_core::lidar::BevParams {
        let lidar = &self.config.lidar;
        l2rsi_core::lidar::BevParams {
            submap_m: self.encoder.info().submap_m,
            input_px: self.encoder.input_px(),
            min_z: lidar.min_z,
            max_z: lidar.max_z,
        }
    }

    /// Loads every stored map (and its index) now rather than on the first request.
    pub async fn warm_up(&self) -> Result<usize, AppError> {
        let records = self.store.list_maps().await?;
        let mut loaded = 0;
        for record in records {
            match self.maps.get(&self.store, &self.encoder, &record.name).await {
                Ok(_) => loaded += 1,
                Err(e) => tracing::warn!(map = %record.name, error = %e, "map not served"),
            }
        }
        Ok(loaded)
    }
}

pub fn load_encoder(config: &Config) -> Result<Encoder, l2rsi_core::encoder::EncoderError> {
    Encoder::load(&EncoderOptions {
        model: config.encoder.model.clone(),
        dylib: config.onnxruntime.dylib_path.clone(),
        threads: config.encoder.threads,
        batch_size: config.encoder.batch_size,
        spin_wait: config.encoder.spin_wait,
    })
}
