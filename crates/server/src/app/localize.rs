//! Single-query localisation: north-up BEV → descriptor → top-N submaps with coordinates.

use super::query::{CloudParams, Part, PixelBudget};
use super::{AppError, LoadedMap, Service};
use crate::config::SearchKind;
use l2rsi_core::bev::SemanticImage;
use l2rsi_core::index::Hit;
use serde::Serialize;
use std::time::Instant;

pub use l2rsi_core::geo::Heading;
pub use l2rsi_core::timings::StageTimings;

/// One ranked submap with its centre in the map CRS and in WGS84.
#[derive(Debug, Clone, Serialize, serde::Deserialize, utoipa::ToSchema)]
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

    /// Localises one uploaded submap on `map_name`: the upload is checked, made north-up,
    /// embedded and searched on the compute pool.
    pub async fn localize(
        &self,
        map_name: &str,
        upload: LocalizeUpload,
        top_n: Option<usize>,
        search: Option<SearchKind>,
    ) -> Result<LocalizeResult, AppError> {
        let top_n = self.top_n(top_n)?;
        upload.check_limits(&self.config)?;
        let map = self.maps.get(&self.store, &self.encoder, map_name).await?;
        let (config, bev_params, map2) = (self.config.clone(), self.bev_params(), map.clone());
        let search = search.unwrap_or(self.config.index.search);
        let ef = self.config.index.ef_search;
        let (bev, bev_ms) = self
            .compute
            .run(move || -> Result<_, AppError> {
                let t0 = Instant::now();
                let bev = upload.north_up(&config, &bev_params)?;
                Ok((bev, t0.elapsed().as_secs_f64() * 1e3))
            })
            .await??;
        let embedded = self.embedder.embed(vec![bev]).await?;
        let (hits, timings) = self
            .compute
            .run(move || {
                let t2 = Instant::now();
                let hits = map2.search(&embedded.descriptors, top_n, search, ef);
                let search_ms = t2.elapsed().as_secs_f64() * 1e3;
                (hits, StageTimings { bev_ms, embed_ms: embedded.embed_ms, search_ms, refine_ms: 0.0 })
            })
            .await?;
        self.metrics.observe_stages(&timings, false);
        Ok(LocalizeResult {
            map: map.record.name.clone(),
            model: map.record.model_name.clone(),
            candidates: rank_hits(&map, &hits),
            timings,
        })
    }
}

impl Service {
    /// The north-up BEV of an uploaded point-cloud submap with what its points became
    /// (`POST /v1/bev`), on the compute pool.
    pub async fn cloud_bev(
        &self,
        cloud: Part,
        labels: Option<Part>,
        params: CloudParams,
        heading: Heading,
    ) -> Result<(SemanticImage, l2rsi_core::lidar::BevStats), AppError> {
        let (config, bev) = (self.config.clone(), self.bev_params());
        self.compute
            .run(move || {
                super::query::north_up_from_cloud(
                    &config,
                    bev,
                    &cloud,
                    labels.as_ref(),
                    &params,
                    heading.yaw(),
                )
            })
            .await?
    }
}

/// What a localisation uploads: a heading-up BEV PNG (as received: a multipart part's buffer or
/// the decoded base64, not copied), or a point-cloud submap.
pub enum LocalizeUpload {
    Png { png: bytes::Bytes, heading: Heading },
    Cloud { cloud: Part, labels: Option<Part>, params: Box<CloudParams>, heading: Heading },
}

impl LocalizeUpload {
    /// Cheap checks of the upload (the PNG's declared size) before any decoding.
    pub fn check_limits(&self, config: &crate::config::Config) -> Result<(), AppError> {
        match self {
            LocalizeUpload::Png { png, .. } => PixelBudget::new(config).charge_png(png),
            LocalizeUpload::Cloud { .. } => Ok(()),
        }
    }

    /// The north-up BEV at the encoder's size (CPU work).
    pub fn north_up(
        &self,
        config: &crate::config::Config,
        bev: &l2rsi_core::lidar::BevParams,
    ) -> Result<SemanticImage, AppError> {
        self.check_limits(config)?;
        match self {
            LocalizeUpload::Png { png, heading } => {
                super::query::north_up_from_png(png, *heading, config.server.max_image_px, bev.input_px)
            }
            LocalizeUpload::Cloud { cloud, labels, params, heading } => {
                super::query::north_up_from_cloud(config, *bev, cloud, labels.as_ref(), params, heading.yaw())
                    .map(|(image, _)| image)
            }
        }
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
