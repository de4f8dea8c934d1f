//! Georeferenced semantic rasters (the satellite-derived map) and their file formats.

use crate::geo::UtmCrs;
use serde::{Deserialize, Serialize};

pub mod geotiff;
pub mod png;
pub mod synthetic;

/// North-up affine georeference: the outer corner of the top-left pixel and the pixel size.
/// Rotated or sheared rasters are refused at read time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoTransform {
    /// Easting of the west edge of column 0.
    pub origin_e: f64,
    /// Northing of the north edge of row 0.
    pub origin_n: f64,
    /// Metres per pixel along columns (eastwards), > 0.
    pub pixel_w: f64,
    /// Metres per pixel along rows (southwards), > 0.
    pub pixel_h: f64,
}

impl GeoTransform {
    /// Easting/northing of the centre of pixel `(col, row)`.
    pub fn pixel_centre(&self, col: f64, row: f64) -> (f64, f64) {
        (self.origin_e + (col + 0.5) * self.pixel_w, self.origin_n - (row + 0.5) * self.pixel_h)
    }

    /// Continuous pixel coordinates (col, row) of a world point; floor gives the pixel.
    pub fn to_pixel(&self, e: f64, n: f64) -> (f64, f64) {
        ((e - self.origin_e) / self.pixel_w, (self.origin_n - n) / self.pixel_h)
    }
}

/// A semantic raster of class indices in a UTM CRS.
#[derive(Debug, Clone)]
pub struct SemanticRaster {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
    pub transform: GeoTransform,
    pub crs: UtmCrs,
}

/// Bounds in the map CRS.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub min_e: f64,
    pub min_n: f64,
    pub max_e: f64,
    pub max_n: f64,
}

impl SemanticRaster {
    pub fn bounds(&self) -> Bounds {
        let t = &self.transform;
        Bounds {
            min_e: t.origin_e,
            max_e: t.origin_e + self.width as f64 * t.pixel_w,
            max_n: t.origin_n,
            min_n: t.origin_n - self.height as f64 * t.pixel_h,
        }
    }

    /// Class at a world point, or 0 outside the raster.
    #[inline]
    pub fn class_at(&self, e: f64, n: f64) -> u8 {
        let (c, r) = self.transform.to_pixel(e, n);
        if c < 0.0 || r < 0.0 {
            return 0;
        }
        let (c, r) = (c as usize, r as usize);
        if c >= self.width || r >= self.height {
            return 0;
        }
        self.data[r * self.width + c]
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{0}")]
    Format(String),
    #[error("{0}")]
    Georef(String),
    #[error(transparent)]
    Crs(#[from] crate::geo::CrsError),
}
