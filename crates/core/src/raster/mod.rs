//! Georeferenced semantic rasters (the satellite-derived map) and their file formats.

use crate::geo::UtmCrs;
use serde::{Deserialize, Serialize};

pub mod geotiff;
pub mod png;
pub mod synthetic;
pub mod tiles;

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
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
    /// Class indices (contracts §1), `width × height` bytes, row-major, row 0 = north edge.
    pub data: Vec<u8>,
    /// Where the pixels lie in `crs`.
    pub transform: GeoTransform,
    /// The map's UTM CRS.
    pub crs: UtmCrs,
}

/// Bounds in the map CRS.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    /// West edge, easting in metres.
    pub min_e: f64,
    /// South edge, northing in metres.
    pub min_n: f64,
    /// East edge, easting in metres.
    pub max_e: f64,
    /// North edge, northing in metres.
    pub max_n: f64,
}

impl Bounds {
    /// Parses `min_e,min_n,max_e,max_n` (metres in the map CRS).
    pub fn parse_csv(s: &str) -> Result<Self, String> {
        let v: Vec<f64> =
            s.split(',').map(|t| t.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|_| {
                format!("{s:?}: expected four comma-separated numbers min_e,min_n,max_e,max_n")
            })?;
        let [min_e, min_n, max_e, max_n] = v[..] else {
            return Err(format!("{s:?}: expected four numbers, got {}", v.len()));
        };
        if ![min_e, min_n, max_e, max_n].iter().all(|v| v.is_finite()) {
            return Err(format!("{s:?}: every number must be finite"));
        }
        if !(min_e < max_e && min_n < max_n) {
            return Err(format!("{s:?}: each minimum must be below its maximum"));
        }
        Ok(Self { min_e, min_n, max_e, max_n })
    }
}

impl SemanticRaster {
    /// The raster's outer extent in its CRS, metres.
    pub fn bounds(&self) -> Bounds {
        let t = &self.transform;
        Bounds {
            min_e: t.origin_e,
            max_e: t.origin_e + self.width as f64 * t.pixel_w,
            max_n: t.origin_n,
            min_n: t.origin_n - self.height as f64 * t.pixel_h,
        }
    }

    /// The part of the raster inside `b`, cut on whole pixels (the pixels whose centre lies in
    /// `b`), so the crop's georeference stays exact and grid-aligned submaps cut from it equal
    /// those cut from the original. `None` if the box holds no pixel centre or is not finite.
    pub fn crop(&self, b: &Bounds) -> Option<SemanticRaster> {
        let t = &self.transform;
        if ![b.min_e, b.min_n, b.max_e, b.max_n].iter().all(|v| v.is_finite()) {
            return None;
        }
        let col = |e: f64| ((e - t.origin_e) / t.pixel_w - 0.5).ceil().clamp(0.0, self.width as f64) as usize;
        let row =
            |n: f64| ((t.origin_n - n) / t.pixel_h - 0.5).ceil().clamp(0.0, self.height as f64) as usize;
        let (c0, c1) = (col(b.min_e), col(b.max_e));
        let (r0, r1) = (row(b.max_n), row(b.min_n));
        if c0 >= c1 || r0 >= r1 {
            return None;
        }
        let (w, h) = (c1 - c0, r1 - r0);
        let mut data = Vec::with_capacity(w * h);
        for r in r0..r1 {
            data.extend_from_slice(&self.data[r * self.width + c0..r * self.width + c1]);
        }
        Some(SemanticRaster {
            width: w,
            height: h,
            data,
            transform: GeoTransform {
                origin_e: t.origin_e + c0 as f64 * t.pixel_w,
                origin_n: t.origin_n - r0 as f64 * t.pixel_h,
                ..*t
            },
            crs: self.crs,
        })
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

/// Why a raster could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    /// A file could not be opened, read or written.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not a readable raster of the supported kind (single-band 8-bit), or too large.
    #[error("{0}")]
    Format(String),
    /// Missing, rotated or unusable georeference (tags, world file, GeoKeys, units).
    #[error("{0}")]
    Georef(String),
    /// The declared EPSG code is not a UTM zone.
    #[error(transparent)]
    Crs(#[from] crate::geo::CrsError),
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raster() -> SemanticRaster {
        SemanticRaster {
            width: 10,
            height: 8,
            data: (0..80).map(|i| (i % 5) as u8).collect(),
            transform: GeoTransform { origin_e: 1000.0, origin_n: 2000.0, pixel_w: 0.5, pixel_h: 0.5 },
            crs: UtmCrs::from_epsg(32632).expect("valid EPSG"),
        }
    }

    #[test]
    fn crop_keeps_every_pixel_at_its_place() {
        let r = raster();
        // Pixel centres are at 1000.25, 1000.75, …: the box [1001, 1003] holds columns 2..6.
        let c = r.crop(&Bounds { min_e: 1001.0, max_e: 1003.0, min_n: 1997.0, max_n: 1999.0 }).expect("crop");
        assert_eq!((c.width, c.height), (4, 4));
        assert_eq!((c.transform.origin_e, c.transform.origin_n), (1001.0, 1999.0));
        for row in 0..c.height {
            for col in 0..c.width {
                let (e, n) = c.transform.pixel_centre(col as f64, row as f64);
                assert_eq!(c.class_at(e, n), r.class_at(e, n), "pixel {col},{row}");
            }
        }
    }

    #[test]
    fn crop_clamps_to_the_raster_and_refuses_empty_boxes() {
        let r = raster();
        let all = r.crop(&Bounds { min_e: 0.0, max_e: 1e7, min_n: 0.0, max_n: 1e7 }).expect("whole");
        assert_eq!((all.width, all.height, &all.data), (10, 8, &r.data));
        assert!(r.crop(&Bounds { min_e: 5000.0, max_e: 6000.0, min_n: 0.0, max_n: 1e7 }).is_none());
        assert!(r.crop(&Bounds { min_e: f64::NAN, max_e: 1003.0, min_n: 1997.0, max_n: 1999.0 }).is_none());
    }

    #[test]
    fn bounds_parse() {
        let b = Bounds::parse_csv("1,-2, 3,4").expect("parse");
        assert_eq!(b, Bounds { min_e: 1.0, min_n: -2.0, max_e: 3.0, max_n: 4.0 });
        assert!(Bounds::parse_csv("1,2,3").is_err());
        assert!(Bounds::parse_csv("3,2,1,4").is_err());
        assert!(Bounds::parse_csv("a,b,c,d").is_err());
    }
}
