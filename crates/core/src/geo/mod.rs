//! Coordinate reference systems: UTM zones (EPSG 326zz north, 327zz south) and WGS84.

mod heading;

pub use heading::{Heading, HeadingError};
use serde::{Deserialize, Serialize};

/// A projected UTM CRS identified by its EPSG code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
pub struct UtmCrs {
    /// UTM zone number, 1–60.
    pub zone: u8,
    /// Northern hemisphere (EPSG 326zz) or southern (327zz).
    pub north: bool,
}

/// Why a CRS or coordinate was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CrsError {
    /// The EPSG code is not a WGS84 UTM zone.
    #[error("EPSG:{0} is not a UTM/WGS84 CRS (expected 32601–32660 or 32701–32760)")]
    UnsupportedEpsg(u32),
    /// An `(easting, northing)` pair, metres, outside its UTM zone.
    #[error("coordinate ({0}, {1}) is outside the valid range of its UTM zone")]
    OutOfRange(f64, f64),
}

impl UtmCrs {
    /// The UTM CRS of an EPSG code: 32601–32660 north, 32701–32760 south.
    pub fn from_epsg(epsg: u32) -> Result<Self, CrsError> {
        match epsg {
            32601..=32660 => Ok(Self { zone: (epsg - 32600) as u8, north: true }),
            32701..=32760 => Ok(Self { zone: (epsg - 32700) as u8, north: false }),
            _ => Err(CrsError::UnsupportedEpsg(epsg)),
        }
    }

    /// The EPSG code: 326zz north, 327zz south.
    pub fn epsg(&self) -> u32 {
        if self.north {
            32600 + self.zone as u32
        } else {
            32700 + self.zone as u32
        }
    }

    /// The standard UTM zone for a WGS84 position (Norway/Svalbard exceptions included).
    pub fn for_lon_lat(lon: f64, lat: f64) -> Self {
        Self { zone: utm::lat_lon_to_zone_number(lat, lon), north: lat >= 0.0 }
    }

    /// WGS84 `(lon, lat)` degrees → `(easting, northing)` metres in this zone.
    pub fn from_lon_lat(&self, lon: f64, lat: f64) -> (f64, f64) {
        let (northing, easting, _) = utm::to_utm_wgs84(lat, lon, self.zone);
        // The crate picks the false northing from the latitude's sign; keep the zone's own.
        let northing = match (self.north, lat >= 0.0) {
            (true, false) => northing - 10_000_000.0,
            (false, true) => northing + 10_000_000.0,
            _ => northing,
        };
        (easting, northing)
    }

    /// `(easting, northing)` metres → WGS84 `(lon, lat)` degrees.
    pub fn to_lon_lat(&self, easting: f64, northing: f64) -> Result<(f64, f64), CrsError> {
        let letter = if self.north { 'N' } else { 'M' };
        utm::wsg84_utm_to_lat_lon(easting, northing, self.zone, letter)
            .map(|(lat, lon)| (lon, lat))
            .map_err(|_| CrsError::OutOfRange(easting, northing))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epsg_round_trip() {
        assert_eq!(UtmCrs::from_epsg(32632).unwrap(), UtmCrs { zone: 32, north: true });
        assert_eq!(UtmCrs::from_epsg(32755).unwrap().epsg(), 32755);
        assert!(UtmCrs::from_epsg(4326).is_err());
        assert!(UtmCrs::from_epsg(32661).is_err());
    }

    #[test]
    fn vaduz_projects_and_back() {
        // Vaduz, Liechtenstein: zone 32N.
        let crs = UtmCrs::for_lon_lat(9.5209, 47.1410);
        assert_eq!(crs.epsg(), 32632);
        let (e, n) = crs.from_lon_lat(9.5209, 47.1410);
        assert!((e - 539_600.0).abs() < 500.0 && (n - 5_221_100.0).abs() < 1_000.0, "{e} {n}");
        let (lon, lat) = crs.to_lon_lat(e, n).unwrap();
        assert!((lon - 9.5209).abs() < 1e-7 && (lat - 47.1410).abs() < 1e-7);
    }

    #[test]
    fn southern_hemisphere() {
        let crs = UtmCrs::from_epsg(32734).unwrap();
        let (e, n) = crs.from_lon_lat(18.42406, -33.92487);
        assert!((e - 261_878.0).abs() < 2.0 && (n - 6_243_186.0).abs() < 2.0, "{e} {n}");
    }
}
