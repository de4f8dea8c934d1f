//! What the dashboard's map page reads: the tile pyramid of a map's semantic raster (written at
//! import, `l2rsi_core::raster::tiles`) and submap centres within a box.

use super::{AppError, Service};
use crate::storage::MapRecord;
use l2rsi_core::lidar::PALETTE;
use l2rsi_core::raster::tiles::{TilePyramid, TILE_PX};
use l2rsi_core::semantics::CLASS_NAMES;
use serde::Serialize;
use utoipa::ToSchema;

#[derive(Debug, Serialize, ToSchema)]
pub struct ClassColour {
    pub index: u8,
    pub name: String,
    /// `#rrggbb`.
    pub color: String,
}

/// Geometry of a map's tiles: zoom `max_zoom` is native (`pixel_m` m/px), each zoom below halves it;
/// tile `(z, x, y)` covers 256 px of zoom `z` from the raster's north-west corner `(min_e, max_n)`.
#[derive(Debug, Serialize, ToSchema)]
pub struct TileMeta {
    pub epsg: u32,
    pub min_e: f64,
    pub max_n: f64,
    pub pixel_m: f64,
    pub width: u64,
    pub height: u64,
    pub tile_px: usize,
    pub max_zoom: u8,
    pub tile_count: u64,
    /// Colours of the classes in the tiles (class 0 is transparent).
    pub classes: Vec<ClassColour>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SubmapPoint {
    pub submap: u32,
    pub easting: f64,
    pub northing: f64,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SubmapList {
    pub submaps: Vec<SubmapPoint>,
    /// More submaps lie in the box than `limit`.
    pub truncated: bool,
}

fn pyramid(record: &MapRecord) -> TilePyramid {
    TilePyramid::new(record.raster.width as usize, record.raster.height as usize)
}

impl Service {
    /// The stored map `name`, or 404 `map_not_found`.
    pub async fn map_record(&self, name: &str) -> Result<MapRecord, AppError> {
        self.store
            .get_map(name)
            .await?
            .ok_or_else(|| AppError::not_found("map_not_found", format!("no map {name:?}")))
    }

    /// The tile geometry of `map`, with the import id it belongs to.
    pub async fn tile_meta(&self, map: &str) -> Result<(TileMeta, String), AppError> {
        let record = self.map_record(map).await?;
        let p = pyramid(&record);
        let meta = TileMeta {
            epsg: record.epsg,
            min_e: record.bounds.min_e,
            max_n: record.bounds.max_n,
            pixel_m: record.raster.pixel_m,
            width: record.raster.width,
            height: record.raster.height,
            tile_px: TILE_PX,
            max_zoom: p.max_zoom,
            tile_count: self.store.tile_count(record.id).await?,
            classes: CLASS_NAMES
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, name)| {
                    let [r, g, b] = PALETTE[i];
                    ClassColour {
                        index: i as u8,
                        name: name.to_string(),
                        color: format!("#{r:02x}{g:02x}{b:02x}"),
                    }
                })
                .collect(),
        };
        Ok((meta, record.import_id))
    }

    /// The PNG of one tile, with the import id it belongs to.
    pub async fn tile(&self, map: &str, z: u8, x: u32, y: u32) -> Result<(Vec<u8>, String), AppError> {
        let record = self.map_record(map).await?;
        if !pyramid(&record).contains(z, x, y) {
            return Err(AppError::not_found(
                "tile_not_found",
                format!("map {map:?} has no tile {z}/{x}/{y}"),
            ));
        }
        // Every tile in range is stored at import, so a missing one means the map predates tiles.
        let png = self.store.get_tile(record.id, z, x, y).await?.ok_or_else(|| {
            AppError::not_found(
                "tiles_missing",
                format!("map {map:?} was imported without tiles; import it again"),
            )
        })?;
        Ok((png, record.import_id))
    }

    /// Submap centres inside `[min_e, min_n, max_e, max_n]`, at most `limit`, in index order.
    pub async fn submaps_in(&self, map: &str, bbox: [f64; 4], limit: usize) -> Result<SubmapList, AppError> {
        let loaded = self.maps.get(&self.store, &self.encoder, map).await?;
        let [e0, n0, e1, n1] = bbox;
        let mut inside = loaded
            .centres
            .iter()
            .enumerate()
            .filter(|(_, c)| c.e >= e0 && c.e <= e1 && c.n >= n0 && c.n <= n1)
            .map(|(i, c)| SubmapPoint { submap: i as u32, easting: c.e, northing: c.n });
        let submaps: Vec<SubmapPoint> = inside.by_ref().take(limit).collect();
        let truncated = inside.next().is_some();
        Ok(SubmapList { submaps, truncated })
    }
}
