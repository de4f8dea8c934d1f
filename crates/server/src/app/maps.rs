//! Maps held in memory for serving: centres, descriptors and the HNSW graph, loaded from the
//! database on first use and revalidated against it on every use (a re-import elsewhere, by the
//! CLI or another replica, changes the map's `import_id` and triggers a reload).

use super::AppError;
use crate::config::IndexConfig;
use crate::storage::{DynStore, MapRecord};
use l2rsi_core::encoder::Encoder;
use l2rsi_core::geo::UtmCrs;
use l2rsi_core::index::{BuiltGraph, DescriptorMatrix, HnswIndex, HnswParams};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, RwLock};

pub use l2rsi_core::map::LoadedMap;

pub struct MapRegistry {
    config: IndexConfig,
    loaded: RwLock<HashMap<String, Arc<LoadedMap>>>,
    // Serialises loads so that two requests for a cold map build its index once.
    load_lock: tokio::sync::Mutex<()>,
}

/// Folder of a map's cached graph: keyed by name and import id, so a re-import is never served
/// a stale graph.
pub fn index_cache_dir(config: &IndexConfig, record: &MapRecord) -> PathBuf {
    let safe: String = record
        .name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
        .collect();
    config.cache_dir.join(format!("{safe}-{}", record.import_id))
}

fn build_index(config: &IndexConfig, record: &MapRecord, descriptors: &DescriptorMatrix) -> BuiltGraph {
    let started = std::time::Instant::now();
    let built =
        HnswIndex::build(descriptors, HnswParams { m: config.m, ef_construction: config.ef_construction });
    tracing::info!(map = %record.name, seconds = started.elapsed().as_secs_f64(), "index built");
    built
}

/// Builds a new import's graph and writes it to the cache, for the replicas that will load it.
pub fn cache_index(config: &IndexConfig, record: &MapRecord, descriptors: &DescriptorMatrix) {
    let dir = index_cache_dir(config, record);
    if let Err(e) = build_index(config, record, descriptors).save(&dir) {
        tracing::warn!(map = %record.name, error = %e, "index not cached");
    }
}

/// Loads the cached graph or, when it is missing or stale, builds and caches it. `None` (the
/// map is then searched exactly) only when the graph can be written neither to the cache nor to
/// a temporary folder.
pub fn load_or_build_index(
    config: &IndexConfig,
    record: &MapRecord,
    descriptors: &DescriptorMatrix,
) -> Option<HnswIndex> {
    let dir = index_cache_dir(config, record);
    match HnswIndex::load(&dir, descriptors) {
        Ok(index) => {
            tracing::info!(map = %record.name, dir = %dir.display(), "index reloaded");
            return Some(index);
        }
        Err(reason) => tracing::info!(map = %record.name, %reason, "building index"),
    }
    let built = build_index(config, record, descriptors);
    let index = match built.save(&dir) {
        Ok(()) => {
            // The reload below holds a second copy of the graph; the built one is not needed.
            drop(built);
            HnswIndex::load(&dir, descriptors)
        }
        Err(e) => {
            tracing::warn!(map = %record.name, error = %e, "index not cached");
            built.into_index(descriptors)
        }
    };
    index
        .inspect_err(
            |e| tracing::error!(map = %record.name, error = %e, "no index: the map is searched exactly"),
        )
        .ok()
}

impl MapRegistry {
    pub fn new(config: IndexConfig) -> Self {
        Self { config, loaded: RwLock::new(HashMap::new()), load_lock: tokio::sync::Mutex::new(()) }
    }

    fn cached(&self, name: &str) -> Option<Arc<LoadedMap>> {
        self.loaded.read().ok().and_then(|m| m.get(name).cloned())
    }

    /// The map named `name` as this replica holds it, if it holds that import of it. Not checked
    /// against the store: the caller checks the import is still current.
    pub fn held(&self, name: &str, import_id: &str) -> Option<Arc<LoadedMap>> {
        self.cached(name).filter(|m| m.record.import_id == import_id)
    }

    /// The map named `name`, ready to search with `encoder`'s descriptors.
    pub async fn get(
        &self,
        store: &DynStore,
        encoder: &Encoder,
        name: &str,
    ) -> Result<Arc<LoadedMap>, AppError> {
        let record = store.get_map(name).await?.ok_or_else(|| map_not_found(name))?;
        check_model(&record, encoder)?;
        if let Some(m) = self.cached(name).filter(|m| m.record.import_id == record.import_id) {
            return Ok(m);
        }
        let _guard = self.load_lock.lock().await;
        if let Some(m) = self.cached(name).filter(|m| m.record.import_id == record.import_id) {
            return Ok(m);
        }
        let submaps = store.load_submaps(&record).await?;
        let crs = UtmCrs::from_epsg(record.epsg)
            .map_err(|e| AppError::internal(format!("map {name:?} has an unusable CRS: {e}")))?;
        let config = self.config.clone();
        let loaded = tokio::task::spawn_blocking(move || {
            let hnsw = (!submaps.descriptors.is_empty())
                .then(|| load_or_build_index(&config, &record, &submaps.descriptors))
                .flatten();
            let points: Vec<[f64; 2]> = submaps.centres.iter().map(|c| [c.e, c.n]).collect();
            let refine_index =
                l2rsi_core::refine::MapIndex::new(&points, record.params.stride_m).map_err(|e| e.to_string());
            LoadedMap {
                record,
                crs,
                centres: submaps.centres,
                descriptors: submaps.descriptors,
                hnsw,
                refine_index,
            }
        })
        .await
        .map_err(|e| AppError::internal(format!("index load failed: {e}")))?;
        let loaded = Arc::new(loaded);
        if let Ok(mut m) = self.loaded.write() {
            m.insert(name.to_string(), loaded.clone());
        }
        Ok(loaded)
    }

    pub fn loaded_count(&self) -> usize {
        self.loaded.read().map(|m| m.len()).unwrap_or(0)
    }

    pub fn forget(&self, name: &str) {
        if let Ok(mut m) = self.loaded.write() {
            m.remove(name);
        }
    }
}

/// A map's descriptors belong to the model that made them (SPEC §4).
pub fn check_model(record: &MapRecord, encoder: &Encoder) -> Result<(), AppError> {
    let info = encoder.info();
    if record.model_sha256 != info.sha256 {
        return Err(AppError::conflict(
            "model_mismatch",
            format!(
                "map {:?} was embedded with model {} (sha256 {}…) but the server runs {} (sha256 {}…); \
                 re-embed it with `l2rsi map import --replace` using this model",
                record.name,
                record.model_name,
                &record.model_sha256[..record.model_sha256.len().min(12)],
                info.name,
                &info.sha256[..12]
            ),
        ));
    }
    Ok(())
}

impl crate::app::Service {
    /// Every stored map.
    pub async fn list_maps(&self) -> Result<Vec<MapRecord>, AppError> {
        Ok(self.store.list_maps().await?)
    }

    /// Deletes a map with its submaps and tiles (404 `map_not_found`) and drops it from the
    /// cache; its sessions end (their next query is a 404).
    pub async fn delete_map(&self, name: &str) -> Result<(), AppError> {
        if !self.store.delete_map(name).await? {
            return Err(map_not_found(name));
        }
        self.maps.forget(name);
        Ok(())
    }

    /// Ready when the database answers within `server.readiness_timeout_ms` (probes have short
    /// timeouts: 503 `storage_unavailable` in time, whatever the database does); the model and
    /// maps were loaded at start-up.
    pub async fn check_ready(&self) -> Result<(), AppError> {
        let limit = std::time::Duration::from_millis(self.config.server.readiness_timeout_ms.max(1));
        let both = async {
            self.store.ping().await?;
            // Sessions kept in the same database were just pinged with it.
            if !self.sessions_in_database() {
                self.sessions.session_ping().await?;
            }
            Ok::<_, crate::storage::StorageError>(())
        };
        match tokio::time::timeout(limit, both).await {
            Ok(r) => Ok(r?),
            Err(_) => Err(AppError::storage_unavailable()),
        }
    }

    /// Sets the gauges that come from the database (submaps per map, active sessions per map) and
    /// the loaded-map count, at scrape time, so that every replica reports the same.
    pub async fn refresh_gauges(&self) {
        let m = &self.metrics;
        match self.store.list_maps().await {
            Ok(maps) => {
                m.map_submaps.reset();
                for map in maps {
                    m.map_submaps.with_label_values(&[&map.name]).set(map.submap_count as i64);
                }
            }
            Err(e) => tracing::warn!(error = %e, "metrics: cannot list maps"),
        }
        let idle_ms = (self.config.sessions.idle_timeout_s as i64).saturating_mul(1000);
        match self.sessions.count_sessions_since(crate::storage::now_ms() - idle_ms).await {
            Ok(counts) => {
                m.sessions_active.reset();
                for (map, n) in counts {
                    m.sessions_active.with_label_values(&[&map]).set(n as i64);
                }
            }
            Err(e) => tracing::warn!(error = %e, "metrics: cannot count sessions"),
        }
        m.maps_loaded.set(self.maps.loaded_count() as i64);
    }
}

/// The 404 of a map name that names no map.
pub(super) fn map_not_found(name: &str) -> AppError {
    AppError::not_found("map_not_found", format!("no map named {name:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::RasterMeta;
    use l2rsi_core::raster::Bounds;
    use rand::{Rng, SeedableRng};

    fn record() -> MapRecord {
        MapRecord {
            id: 1,
            name: "city/one".into(),
            epsg: 32632,
            bounds: Bounds { min_e: 0.0, min_n: 0.0, max_e: 100.0, max_n: 100.0 },
            raster: RasterMeta {
                source: "city.tif".into(),
                source_sha256: "00".into(),
                width: 200,
                height: 200,
                pixel_m: 0.5,
            },
            model_sha256: "11".into(),
            model_name: "test".into(),
            descriptor_dim: 16,
            input_px: 128,
            params: Default::default(),
            submap_count: 600,
            import_id: "import-1".into(),
            created_at_ms: 0,
        }
    }

    fn descriptors() -> DescriptorMatrix {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut data: Vec<f32> = (0..600 * 16).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        data.chunks_exact_mut(16).for_each(l2rsi_core::encoder::normalise);
        DescriptorMatrix::new(16, data)
    }

    fn top(index: &HnswIndex, d: &DescriptorMatrix) -> Vec<Vec<u32>> {
        (0..600)
            .step_by(37)
            .map(|i| index.search(d, d.row(i), 10, 64).iter().map(|h| h.submap).collect())
            .collect()
    }

    /// The replica that builds a graph searches what the replicas that reload it search; a
    /// cache that cannot be written still gives a searchable graph.
    #[test]
    fn a_built_graph_answers_as_its_reload_and_survives_an_unwritable_cache() {
        let d = descriptors();
        let tmp = tempfile::tempdir().unwrap();
        let config = IndexConfig { cache_dir: tmp.path().join("index"), ..Default::default() };
        let built = load_or_build_index(&config, &record(), &d).expect("built");
        assert!(index_cache_dir(&config, &record()).join("index.hnsw.graph").is_file());
        let reloaded = load_or_build_index(&config, &record(), &d).expect("reloaded");
        assert_eq!(top(&built, &d), top(&reloaded, &d));
        assert!(top(&built, &d).iter().enumerate().all(|(i, hits)| hits[0] == (i * 37) as u32));

        // A cache folder under a plain file cannot be made: the graph goes through a temporary folder.
        std::fs::write(tmp.path().join("file"), b"x").unwrap();
        let blocked = IndexConfig { cache_dir: tmp.path().join("file").join("index"), ..Default::default() };
        let uncached = load_or_build_index(&blocked, &record(), &d).expect("uncached graph");
        assert!(top(&uncached, &d).iter().enumerate().all(|(i, hits)| hits[0] == (i * 37) as u32));
    }
}
