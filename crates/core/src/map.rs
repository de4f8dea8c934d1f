//! A map as the search and the refiners use it: what was recorded at import ([`MapRecord`]) and
//! its loaded form ([`LoadedMap`]: submap centres, descriptors, the HNSW graph and the grid the
//! refiners score on). Where maps are stored, cached and revalidated is the server's business.

use crate::geo::UtmCrs;
use crate::index::{exact_search, DescriptorMatrix, Hit, HnswIndex, SearchKind};
use crate::raster::Bounds;
use crate::refine::MapIndex;
use crate::submap::{SubmapCentre, SubmapParams};
use serde::{Deserialize, Serialize};

/// Facts about the raster a map was imported from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RasterMeta {
    /// File name of the raster (no folder).
    pub source: String,
    /// SHA-256 of the raster file, lowercase hex.
    pub source_sha256: String,
    /// Raster width in pixels.
    pub width: u64,
    /// Raster height in pixels.
    pub height: u64,
    /// Ground size of one pixel in metres.
    pub pixel_m: f64,
}

/// A map as recorded at import (without its submaps).
#[derive(Debug, Clone, PartialEq)]
pub struct MapRecord {
    /// Storage id.
    pub id: i64,
    /// Unique name of the map.
    pub name: String,
    /// EPSG code of the map's UTM zone.
    pub epsg: u32,
    /// Extent of the raster in UTM metres.
    pub bounds: Bounds,
    /// The raster it was cut from.
    pub raster: RasterMeta,
    /// SHA-256 of the encoder that embedded its submaps.
    pub model_sha256: String,
    /// Name of that encoder.
    pub model_name: String,
    /// Length of each descriptor.
    pub descriptor_dim: usize,
    /// Side of the encoder's input BEV in pixels.
    pub input_px: usize,
    /// How the raster was cut into submaps.
    pub params: SubmapParams,
    /// Number of submaps.
    pub submap_count: usize,
    /// Id of the import that wrote this version of the map; a re-import changes it.
    pub import_id: String,
    /// When the import committed, milliseconds since the Unix epoch.
    pub created_at_ms: i64,
}

/// A map loaded for search: centres, descriptors, the HNSW graph over them (absent for an
/// empty map) and the refiners' grid.
pub struct LoadedMap {
    /// What the import recorded.
    pub record: MapRecord,
    /// The map's UTM zone.
    pub crs: UtmCrs,
    /// Submap centres, in descriptor order.
    pub centres: Vec<SubmapCentre>,
    /// One L2-normalised descriptor per submap.
    pub descriptors: DescriptorMatrix,
    /// Approximate nearest-neighbour graph over `descriptors`.
    pub hnsw: Option<HnswIndex>,
    /// Submap centres on their grid, for STPE/PF scoring (built once per load), or why the
    /// centres do not form one.
    pub refine_index: Result<MapIndex, String>,
}

/// The map's submap centres do not lie on a grid the refiners can score on.
#[derive(Debug, thiserror::Error)]
#[error("map {map:?} cannot be refined on: {reason}")]
pub struct NotRefinable {
    /// Name of the map.
    pub map: String,
    /// What is wrong with its centres.
    pub reason: String,
}

impl LoadedMap {
    /// The refiners' grid, or why there is none.
    pub fn refine_index(&self) -> Result<&MapIndex, NotRefinable> {
        self.refine_index
            .as_ref()
            .map_err(|e| NotRefinable { map: self.record.name.clone(), reason: e.clone() })
    }

    /// Top-`k` submaps for a normalised query descriptor: HNSW with beam `ef` when asked for and
    /// built, exact search otherwise.
    pub fn search(&self, query: &[f32], k: usize, search: SearchKind, ef: usize) -> Vec<Hit> {
        match (search, &self.hnsw) {
            (SearchKind::Hnsw, Some(h)) => h.search(&self.descriptors, query, k, ef),
            _ => exact_search(&self.descriptors, query, k),
        }
    }
}
