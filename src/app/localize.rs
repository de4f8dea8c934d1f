//! Single-query localisation: north-up BEV → descriptor → top-N submaps with coordinates.

use super::{AppError, LoadedMap, Service};
use crate::bev::SemanticImage;
use crate::config::SearchKind;
use crate::index::Hit;
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;

/// The vehicle heading of a query: exactly one of the two conventions (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Heading {
    /// ENU yaw in radians, 0 = east, counter-clockwise positive (REP-103).
    Yaw(f64),
    /// Compass heading in degrees, 0 = north, clockwise.
    CompassDeg(f64),
}

impl Heading {
    /// Builds a heading from optional request fields, refusing none, both, or non-finite values.
    pub fn from_fields(yaw: Option<f64>, compass_deg: Option<f64>) -> Result<Self, AppError> {
        let h = match (yaw, compass_deg) {
            (Some(y), None) => Heading::Yaw(y),
            (None, Some(c)) => Heading::CompassDeg(c),
            (None, None) => {
                return Err(AppError::unprocessable(
                    "missing_heading",
                    "a query needs its heading: `yaw` (radians, ENU) or `compass_deg` (degrees from north, clockwise)",
                ))
            }
            (Some(_), Some(_)) => {
                return Err(AppError::unprocessable(
                    "ambiguous_heading",
                    "give exactly one of `yaw` and `compass_deg`, not both",
                ))
            }
        };
        let v = match h {
            Heading::Yaw(v) | Heading::CompassDeg(v) => v,
        };
        if !v.is_finite() {
            return Err(AppError::unprocessable("bad_heading", "the heading must be a finite number"));
        }
        Ok(h)
    }

    pub fn yaw(&self) -> f64 {
        match *self {
            Heading::Yaw(y) => y,
            Heading::CompassDeg(c) => std::f64::consts::FRAC_PI_2 - c.to_radians(),
        }
    }
}

/// Per-stage wall time of one query in milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct StageTimings {
    pub bev_ms: f64,
    pub embed_ms: f64,
    pub search_ms: f64,
    pub refine_ms: f64,
}

/// One ranked submap with its centre in the map CRS and in WGS84.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RankedSubmap {
    pub rank: usize,
    pub submap: u32,
    pub similarity: f32,
    pub easting: f64,
    pub northing: f64,
    pub epsg: u32,
    pub lon: f64,
    pub lat: f64,
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct LocalizeResult {
    pub map: String,
    pub model: String,
    pub candidates: Vec<RankedSubmap>,
    pub timings: StageTimings,
}

/// Rotates a heading-up BEV north-up and resamples it to the encoder's input size.
pub fn north_up_bev(image: &SemanticImage, heading: Heading, input_px: usize) -> SemanticImage {
    image.heading_up_to_north_up(heading.yaw()).resample(input_px)
}

pub fn rank_hits(map: &LoadedMap, hits: &[Hit]) -> Vec<RankedSubmap> {
    hits.iter()
        .enumerate()
        .filter_map(|(i, h)| {
            let c = map.centres.get(h.submap as usize)?;
            let (lon, lat) = map.crs.to_lon_lat(c.e, c.n).unwrap_or((f64::NAN, f64::NAN));
            Some(RankedSubmap {
                rank: i + 1,
                submap: h.submap,
                similarity: h.similarity,
                easting: c.e,
                northing: c.n,
                epsg: map.record.epsg,
                lon,
                lat,
            })
        })
        .collect()
}

impl Service {
    /// Validates `top_n` against the configured bounds (default when `None`).
    pub fn top_n(&self, requested: Option<usize>) -> Result<usize, AppError> {
        let n = requested.unwrap_or(self.config.localize.default_top_n);
        if n == 0 || n > self.config.localize.max_top_n {
            return Err(AppError::unprocessable(
                "bad_top_n",
                format!("top_n must be 1..={}", self.config.localize.max_top_n),
            ));
        }
        Ok(n)
    }

    /// Embeds north-up BEVs (already `input_px` square) in one encoder call.
    pub async fn embed(&self, images: Vec<SemanticImage>) -> Result<Vec<f32>, AppError> {
        let encoder = self.encoder.clone();
        tokio::task::spawn_blocking(move || encoder.embed(&images))
            .await
            .map_err(|e| AppError::internal(format!("encoder task failed: {e}")))?
            .map_err(AppError::from)
    }

    /// Localises one heading-up BEV image on `map_name`.
    pub async fn localize_image(
        &self,
        map_name: &str,
        image: SemanticImage,
        heading: Heading,
        top_n: Option<usize>,
        search: Option<SearchKind>,
    ) -> Result<LocalizeResult, AppError> {
        let top_n = self.top_n(top_n)?;
        if image.width != image.height {
            return Err(AppError::unprocessable(
                "image_size",
                format!(
                    "a BEV covers d × d metres and must be square; got {}×{} px",
                    image.width, image.height
                ),
            ));
        }
        let max = self.config.server.max_image_px;
        if image.width < 8 || image.width > max {
            return Err(AppError::unprocessable("image_size", format!("a BEV must be 8..={max} px square")));
        }
        image.validate_classes().map_err(|e| AppError::unprocessable("class_out_of_range", e.to_string()))?;
        let map = self.maps.get(&self.store, &self.encoder, map_name).await?;
        let t0 = Instant::now();
        let bev = north_up_bev(&image, heading, self.encoder.input_px());
        let bev_ms = t0.elapsed().as_secs_f64() * 1e3;
        self.localize_north_up(&map, bev, top_n, search, bev_ms).await
    }

    /// Embeds and searches a north-up BEV already at the encoder's input size.
    pub async fn localize_north_up(
        &self,
        map: &Arc<LoadedMap>,
        bev: SemanticImage,
        top_n: usize,
        search: Option<SearchKind>,
        bev_ms: f64,
    ) -> Result<LocalizeResult, AppError> {
        let t1 = Instant::now();
        let descriptor = self.embed(vec![bev]).await?;
        let embed_ms = t1.elapsed().as_secs_f64() * 1e3;
        let t2 = Instant::now();
        let hits = map.search(
            &descriptor,
            top_n,
            search.unwrap_or(self.config.index.search),
            self.config.index.ef_search,
        );
        let search_ms = t2.elapsed().as_secs_f64() * 1e3;
        let timings = StageTimings { bev_ms, embed_ms, search_ms, refine_ms: 0.0 };
        self.metrics.observe_stages(&timings, false);
        Ok(LocalizeResult {
            map: map.record.name.clone(),
            model: map.record.model_name.clone(),
            candidates: rank_hits(map, &hits),
            timings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heading_conventions_agree() {
        let north = Heading::CompassDeg(0.0).yaw();
        assert!((north - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let east = Heading::CompassDeg(90.0).yaw();
        assert!(east.abs() < 1e-12);
        assert!(Heading::from_fields(None, None).is_err());
        assert!(Heading::from_fields(Some(1.0), Some(2.0)).is_err());
        assert!(Heading::from_fields(Some(f64::NAN), None).is_err());
        assert_eq!(Heading::from_fields(Some(0.5), None).unwrap(), Heading::Yaw(0.5));
    }
}
