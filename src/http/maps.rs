//! Map routes, single-query localisation and health checks.

use super::error::{body_error, body_error_too_large, ApiError, ErrorBody};
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::localize::{Heading, LocalizeResult, RankedSubmap};
use crate::bev::png::decode_class_png;
use crate::bev::SemanticImage;
use crate::config::SearchKind;
use crate::storage::{MapRecord, RasterMeta};
use axum::extract::{FromRequest, Path, Request, State};
use axum::http::{header, HeaderMap};
use axum::response::{IntoResponse, Response};
use axum::Json;
use base64::Engine;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    pub status: &'static str,
}

#[utoipa::path(get, path = "/livez", tag = "health", responses((status = 200, body = Health)))]
pub async fn livez() -> Json<Health> {
    Json(Health { status: "alive" })
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Readiness {
    pub status: &'static str,
    pub database: String,
    pub model: ModelSummary,
    pub maps_loaded: usize,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ModelSummary {
    pub name: String,
    pub sha256: String,
    pub input_px: usize,
    pub submap_m: f64,
    pub descriptor_dim: usize,
}

/// Ready when the database answers; the model and maps were loaded at start-up.
#[utoipa::path(get, path = "/readyz", tag = "health",
    responses((status = 200, body = Readiness), (status = 503, body = ErrorBody)))]
pub async fn readyz(State(s): State<AppState>) -> Result<Json<Readiness>, ApiError> {
    s.store.ping().await.map_err(crate::app::AppError::from)?;
    let info = s.encoder.info();
    Ok(Json(Readiness {
        status: "ready",
        database: s.store.backend().to_string(),
        model: ModelSummary {
            name: info.name.clone(),
            sha256: info.sha256.clone(),
            input_px: info.input_px,
            submap_m: info.submap_m,
            descriptor_dim: info.descriptor_dim,
        },
        maps_loaded: s.maps.loaded_count(),
    }))
}

#[derive(Debug, Serialize, ToSchema)]
pub struct BoundsProjected {
    pub min_e: f64,
    pub min_n: f64,
    pub max_e: f64,
    pub max_n: f64,
    pub epsg: u32,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct BoundsWgs84 {
    pub west: f64,
    pub south: f64,
    pub east: f64,
    pub north: f64,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct MapInfo {
    pub name: String,
    pub epsg: u32,
    pub submap_count: usize,
    pub bounds: BoundsProjected,
    pub bounds_wgs84: Option<BoundsWgs84>,
    pub model_name: String,
    pub model_sha256: String,
    pub descriptor_dim: usize,
    pub input_px: usize,
    pub submap_m: f64,
    pub stride_m: f64,
    pub road_core_m: f64,
    pub raster: RasterMeta,
    pub created_at_ms: i64,
}

impl From<&MapRecord> for MapInfo {
    fn from(r: &MapRecord) -> Self {
        let b = r.bounds;
        let wgs = crate::geo::UtmCrs::from_epsg(r.epsg).ok().and_then(|crs| {
            let corners = [(b.min_e, b.min_n), (b.min_e, b.max_n), (b.max_e, b.min_n), (b.max_e, b.max_n)];
            let pts: Option<Vec<(f64, f64)>> =
                corners.iter().map(|&(e, n)| crs.to_lon_lat(e, n).ok()).collect();
            let pts = pts?;
            Some(BoundsWgs84 {
                west: pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min),
                east: pts.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max),
                south: pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min),
                north: pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max),
            })
        });
        MapInfo {
            name: r.name.clone(),
            epsg: r.epsg,
            submap_count: r.submap_count,
            bounds: BoundsProjected {
                min_e: b.min_e,
                min_n: b.min_n,
                max_e: b.max_e,
                max_n: b.max_n,
                epsg: r.epsg,
            },
            bounds_wgs84: wgs,
            model_name: r.model_name.clone(),
            model_sha256: r.model_sha256.clone(),
            descriptor_dim: r.descriptor_dim,
            input_px: r.input_px,
            submap_m: r.params.submap_m,
            stride_m: r.params.stride_m,
            road_core_m: r.params.road_core_m,
            raster: r.raster.clone(),
            created_at_ms: r.created_at_ms,
        }
    }
}

#[derive(Debug, Serialize, ToSchema)]
pub struct MapList {
    pub maps: Vec<MapInfo>,
}

#[utoipa::path(get, path = "/v1/maps", tag = "maps", responses((status = 200, body = MapList)))]
pub async fn list_maps(State(s): State<AppState>) -> Result<Json<MapList>, ApiError> {
    let maps = s.store.list_maps().await.map_err(crate::app::AppError::from)?;
    Ok(Json(MapList { maps: maps.iter().map(MapInfo::from).collect() }))
}

#[utoipa::path(get, path = "/v1/maps/{map}", tag = "maps",
    params(("map" = String, Path, description = "map name")),
    responses((status = 200, body = MapInfo), (status = 404, body = ErrorBody)))]
pub async fn get_map(State(s): State<AppState>, Path(map): Path<String>) -> Result<Json<MapInfo>, ApiError> {
    let record = s.store.get_map(&map).await.map_err(crate::app::AppError::from)?.ok_or_else(|| {
        ApiError::new(ErrorKind::NotFound, "map_not_found", format!("no map named {map:?}"))
    })?;
    Ok(Json(MapInfo::from(&record)))
}

/// Query parameters of a localisation, in the JSON body or the multipart `query` part.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LocalizeParams {
    /// ENU yaw of the vehicle in radians (0 = east, counter-clockwise). Exactly one of `yaw`, `compass_deg`.
    pub yaw: Option<f64>,
    /// Compass heading in degrees (0 = north, clockwise). Exactly one of `yaw`, `compass_deg`.
    pub compass_deg: Option<f64>,
    /// Number of results (default from the configuration).
    pub top_n: Option<usize>,
    /// `hnsw` (default) or `exact`.
    #[schema(value_type = Option<String>)]
    pub search: Option<SearchKind>,
}

/// JSON form of a localisation: the BEV as a base64 class-index PNG plus the parameters.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LocalizeJson {
    /// Heading-up BEV (row 0 = ahead, column 0 = the vehicle's left), 8-bit class-index PNG, base64.
    pub image_png_base64: String,
    pub yaw: Option<f64>,
    pub compass_deg: Option<f64>,
    pub top_n: Option<usize>,
    #[schema(value_type = Option<String>)]
    pub search: Option<SearchKind>,
}

/// Reads a request body fully, as bytes, within the configured limit.
pub async fn body_bytes(req: Request, limit: usize) -> Result<bytes::Bytes, ApiError> {
    // Refuse a declared oversize body before reading any of it.
    let declared =
        req.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(body_error_too_large());
    }
    axum::body::to_bytes(req.into_body(), limit).await.map_err(body_error)
}

pub fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    serde_json::from_slice(bytes).map_err(|e| {
        let kind = if e.is_data() { ErrorKind::Unprocessable } else { ErrorKind::BadRequest };
        ApiError::new(kind, "invalid_json", format!("invalid JSON body: {e}"))
    })
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::new(
            ErrorKind::PayloadTooLarge,
            "payload_too_large",
            "the request body exceeds the size limit",
        )
    } else {
        ApiError::new(
            ErrorKind::BadRequest,
            "bad_multipart",
            format!("malformed multipart body: {}", e.body_text()),
        )
    }
}

/// The parts of a multipart upload, by name (files keep their file name).
pub struct Parts {
    pub parts: Vec<(String, Option<String>, bytes::Bytes)>,
}

impl Parts {
    pub async fn read(req: Request, state: &AppState) -> Result<Self, ApiError> {
        let mut mp = axum::extract::Multipart::from_request(req, state).await.map_err(|e| {
            ApiError::new(
                ErrorKind::BadRequest,
                "bad_multipart",
                format!("malformed multipart body: {}", e.body_text()),
            )
        })?;
        let mut parts = Vec::new();
        while let Some(field) = mp.next_field().await.map_err(multipart_error)? {
            let name = field.name().unwrap_or("").to_string();
            let file = field.file_name().map(str::to_string);
            let data = field.bytes().await.map_err(multipart_error)?;
            parts.push((name, file, data));
        }
        Ok(Self { parts })
    }

    pub fn take(&mut self, name: &str) -> Option<bytes::Bytes> {
        let i = self.parts.iter().position(|p| p.0 == name)?;
        Some(self.parts.remove(i).2)
    }
}

pub fn content_type(headers: &HeaderMap) -> String {
    headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("").to_ascii_lowercase()
}

fn decode_image(png: &[u8], max_px: usize) -> Result<SemanticImage, ApiError> {
    decode_class_png(png, max_px as u32).map_err(|e| {
        let kind = match e {
            crate::bev::png::PngError::TooLarge { .. } => ErrorKind::PayloadTooLarge,
            _ => ErrorKind::Unprocessable,
        };
        ApiError::new(kind, "bad_image", e.to_string())
    })
}

fn wants_geojson(headers: &HeaderMap) -> bool {
    headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .map(|a| a.contains("application/geo+json"))
        .unwrap_or(false)
}

/// RFC 7946 FeatureCollection of the ranked submap centres (`[lon, lat]`).
pub fn geojson(candidates: &[RankedSubmap], extra: serde_json::Value) -> serde_json::Value {
    let features: Vec<_> = candidates
        .iter()
        .map(|c| {
            serde_json::json!({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [c.lon, c.lat]},
                "properties": {"rank": c.rank, "submap": c.submap, "similarity": c.similarity,
                               "easting": c.easting, "northing": c.northing, "epsg": c.epsg},
            })
        })
        .collect();
    serde_json::json!({"type": "FeatureCollection", "features": features, "properties": extra})
}

/// Localise one BEV: JSON (`image_png_base64` + heading) or multipart (`image` PNG part + `query` JSON part).
#[utoipa::path(post, path = "/v1/maps/{map}/localize", tag = "localize",
    params(("map" = String, Path, description = "map name")),
    request_body(content(
        (LocalizeJson = "application/json"),
        (LocalizeParams = "multipart/form-data", example = json!({"query": "{\"compass_deg\": 90}", "image": "(PNG file)"}))
    )),
    responses(
        (status = 200, description = "top-N submaps; GeoJSON FeatureCollection with `Accept: application/geo+json`", body = LocalizeResult),
        (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn localize(
    State(s): State<AppState>,
    Path(map): Path<String>,
    headers: HeaderMap,
    req: Request,
) -> Result<Response, ApiError> {
    let ct = content_type(&headers);
    let max_px = s.config.server.max_image_px;
    let (image, params) = if ct.starts_with("application/json") {
        let body = body_bytes(req, s.config.server.max_body_bytes).await?;
        let j: LocalizeJson = parse_json(&body)?;
        let png =
            base64::engine::general_purpose::STANDARD.decode(j.image_png_base64.trim()).map_err(|e| {
                ApiError::new(ErrorKind::Unprocessable, "bad_image", format!("image_png_base64: {e}"))
            })?;
        let p = LocalizeParams { yaw: j.yaw, compass_deg: j.compass_deg, top_n: j.top_n, search: j.search };
        (decode_image(&png, max_px)?, p)
    } else if ct.starts_with("multipart/form-data") {
        let mut parts = Parts::read(req, &s).await?;
        let query = parts.take("query").ok_or_else(|| {
            ApiError::new(
                ErrorKind::Unprocessable,
                "missing_part",
                "multipart needs a `query` part (JSON with the heading)",
            )
        })?;
        let p: LocalizeParams = parse_json(&query)?;
        let png = parts.take("image").ok_or_else(|| {
            ApiError::new(
                ErrorKind::Unprocessable,
                "missing_part",
                "multipart needs an `image` part (class-index PNG)",
            )
        })?;
        (decode_image(&png, max_px)?, p)
    } else {
        return Err(ApiError::new(
            ErrorKind::UnsupportedMediaType,
            "unsupported_media_type",
            format!("send application/json or multipart/form-data, not {ct:?}"),
        ));
    };
    let heading = Heading::from_fields(params.yaw, params.compass_deg)?;
    let result = s.localize_image(&map, image, heading, params.top_n, params.search).await?;
    if wants_geojson(&headers) {
        let extra = serde_json::json!({"map": result.map, "model": result.model, "timings": result.timings});
        let body = geojson(&result.candidates, extra);
        return Ok(([(header::CONTENT_TYPE, "application/geo+json")], Json(body)).into_response());
    }
    Ok(Json(result).into_response())
}
