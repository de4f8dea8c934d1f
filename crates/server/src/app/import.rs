//! Map import: raster → submaps (SPEC §3) → descriptors in batches → one storage transaction →
//! HNSW graph cached on disk. Only the raster, one batch of images and the descriptors are held.

use super::AppError;
use crate::config::IndexConfig;
use crate::storage::{DynStore, MapRecord, MapSubmaps, MapTile, NewMap, RasterMeta};
use l2rsi_core::encoder::Encoder;
use l2rsi_core::index::DescriptorMatrix;
use l2rsi_core::raster::SemanticRaster;
use l2rsi_core::semantics::NUM_CLASSES;
use l2rsi_core::submap::{cut_submap, grid_centres, SubmapParams};
use rand::RngCore;
use std::sync::Arc;

/// Progress callback: (submaps embedded, total).
pub type Progress = Arc<dyn Fn(usize, usize) + Send + Sync>;

pub struct ImportOptions {
    pub name: String,
    pub replace: bool,
    pub params: SubmapParams,
    /// The new map's `import_id` ([`new_import_id`]; an HTTP import uses its job's id).
    pub import_id: String,
}

/// Refuses a map name that is empty, blank or longer than 128 bytes.
pub fn check_map_name(name: &str) -> Result<(), AppError> {
    if name.trim().is_empty() || name.len() > 128 || name.chars().any(char::is_control) {
        return Err(AppError::bad_request(
            "bad_map_name",
            "a map name must be 1–128 bytes, not blank, without control characters",
        ));
    }
    Ok(())
}

/// Refuses a raster holding values that are not classes, naming the first offending pixel.
pub fn validate_raster(raster: &SemanticRaster) -> Result<(), AppError> {
    if let Some(i) = raster.data.iter().position(|&v| v as usize >= NUM_CLASSES) {
        return Err(AppError::unprocessable(
            "class_out_of_range",
            format!(
                "raster pixel (col {}, row {}) holds {}; classes are 0..={}",
                i % raster.width,
                i / raster.width,
                raster.data[i],
                NUM_CLASSES - 1
            ),
        ));
    }
    Ok(())
}

/// Embeds the submaps at `centres`, `batch` at a time; `progress` gets the count done so far.
pub fn embed_submaps(
    raster: &SemanticRaster,
    centres: &[l2rsi_core::submap::SubmapCentre],
    encoder: &Encoder,
    submap_m: f64,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<DescriptorMatrix, AppError> {
    let px = encoder.input_px();
    let batch = 256;
    let mut data = Vec::with_capacity(centres.len() * encoder.dim());
    for (i, chunk) in centres.chunks(batch).enumerate() {
        let images: Vec<_> = chunk.iter().map(|c| cut_submap(raster, c.e, c.n, submap_m, px)).collect();
        data.extend(encoder.embed(&images)?);
        progress((i * batch + chunk.len()).min(centres.len()));
    }
    Ok(DescriptorMatrix::new(encoder.dim(), data))
}

pub fn new_import_id() -> String {
    let mut bytes = [0u8; 8];
    rand::rng().fill_bytes(&mut bytes);
    hex::encode(bytes)
}

/// Imports `raster` as map `opts.name`. Atomic: the map becomes visible with all its submaps in
/// one transaction, or not at all.
pub async fn import_raster(
    store: &DynStore,
    encoder: &Arc<Encoder>,
    index: &IndexConfig,
    raster: Arc<SemanticRaster>,
    meta: RasterMeta,
    opts: &ImportOptions,
    progress: Progress,
) -> Result<MapRecord, AppError> {
    check_map_name(&opts.name)?;
    let info = encoder.info();
    if (info.submap_m - opts.params.submap_m).abs() > 1e-9 {
        return Err(AppError::unprocessable(
            "model_mismatch",
            format!(
                "the model embeds {} m submaps but the import asks for {} m",
                info.submap_m, opts.params.submap_m
            ),
        ));
    }
    if !store.get_map(&opts.name).await?.is_none_or(|_| opts.replace) {
        return Err(AppError::conflict("map_exists", format!("map {:?} exists; use --replace", opts.name)));
    }
    validate_raster(&raster)?;
    let centres = grid_centres(&raster, &opts.params);
    let total = centres.len();
    progress(0, total);
    let (descriptors, centres) = {
        let (encoder, raster, submap_m) = (encoder.clone(), raster.clone(), opts.params.submap_m);
        let progress = progress.clone();
        tokio::task::spawn_blocking(move || {
            embed_submaps(&raster, &centres, &encoder, submap_m, &|d| progress(d, total))
                .map(|d| (d, centres))
        })
        .await
        .map_err(|e| AppError::internal(format!("embedding task failed: {e}")))??
    };
    let new = NewMap {
        name: opts.name.clone(),
        epsg: raster.crs.epsg(),
        bounds: raster.bounds(),
        raster: meta,
        model_sha256: info.sha256.clone(),
        model_name: info.name.clone(),
        descriptor_dim: info.descriptor_dim,
        input_px: info.input_px,
        params: opts.params,
        import_id: opts.import_id.clone(),
    };
    let tiles = {
        let raster = raster.clone();
        tokio::task::spawn_blocking(move || {
            l2rsi_core::raster::tiles::build_tiles(&raster)
                .into_iter()
                .map(|(z, x, y, png)| MapTile { z, x, y, png })
                .collect::<Vec<_>>()
        })
        .await
        .map_err(|e| AppError::internal(format!("tile task failed: {e}")))?
    };
    let submaps = MapSubmaps { centres, descriptors };
    let record = store.insert_map(&new, &submaps, &tiles, opts.replace).await?;
    // The tiles are stored; the HNSW build below need not hold them too.
    drop(tiles);
    if !submaps.descriptors.is_empty() {
        let (index, rec) = (index.clone(), record.clone());
        tokio::task::spawn_blocking(move || super::maps::cache_index(&index, &rec, &submaps.descriptors))
            .await
            .map_err(|e| AppError::internal(format!("index build failed: {e}")))?;
    }
    Ok(record)
}
