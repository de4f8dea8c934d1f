//! The application layer: what the CLI and the HTTP handlers call. It joins the pure core
//! (encoder, index, BEV, refinement) with storage, and owns the in-memory cache of loaded maps.
//! No HTTP types here.

pub mod density;
pub mod error;
pub mod import;
pub mod keys;
pub mod localize;
pub mod maps;
pub mod sessions;
pub mod tiles;

pub use error::AppError;
pub use maps::{LoadedMap, MapRegistry};

use crate::config::Config;
use crate::encoder::{Encoder, EncoderOptions};
use crate::storage::DynStore;
use std::sync::Arc;

/// Everything a request needs, shared by all handlers.
pub struct Service {
    pub config: Config,
    pub store: DynStore,
    pub encoder: Arc<Encoder>,
    pub maps: MapRegistry,
    pub metrics: crate::metrics::Metrics,
    pub rate_limiter: Option<keys::KeyRateLimiter>,
}

impl Service {
    /// Connects to the database, applies migrations and loads the encoder.
    pub async fn open(config: Config) -> anyhow::Result<Arc<Self>> {
        let store = crate::storage::connect(&config.database.url, config.database.max_connections).await?;
        store.migrate().await?;
        let encoder = Arc::new(load_encoder(&config)?);
        let maps = MapRegistry::new(config.index.clone());
        let metrics = crate::metrics::Metrics::new(&encoder.info().name);
        let rate_limiter = keys::rate_limiter(&config.auth);
        Ok(Arc::new(Self { config, store, encoder, maps, metrics, rate_limiter }))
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

pub fn load_encoder(config: &Config) -> Result<Encoder, crate::encoder::EncoderError> {
    Encoder::load(&EncoderOptions {
        model: config.encoder.model.clone(),
        dylib: config.onnxruntime.dylib_path.clone(),
        threads: config.encoder.threads,
        batch_size: config.encoder.batch_size,
    })
}
