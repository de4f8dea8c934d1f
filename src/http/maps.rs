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
use axum::http::{header, HeaderMap, StatusCode};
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

/// Deletes a map with its submaps and tiles (admin). Its sessions end: their next query is a 404.
#[utoipa::path(delete, path = "/v1/maps/{map}", tag = "maps",
    params(("map" = String, Path, description = "map name")),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete_map(State(s): State<AppState>, Path(map): Path<String>) -> Result<StatusCode, ApiError> {
    if !s.store.delete_map(&map).await.map_err(crate::app::AppError::from)? {
        return Err(ApiError::new(ErrorKind::NotFound, "map_not_found", format!("no map named {map:?}")));
    }
    s.maps.forget(&map);
    Ok(StatusCode::NO_CONTENT)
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

/// Point-cloud options of a multipart localisation or BEV request (`query` part).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CloudParams {
    pub yaw: Option<f64>,
    pub compass_deg: Option<f64>,
    pub top_n: Option<usize>,
    #[schema(value_type = Option<String>)]
    pub search: Option<SearchKind>,
    /// `pcd`, `kitti` or `ply` (default: from the `cloud` part's file name).
    pub format: Option<String>,
    /// Per-point label field of PCD/PLY (default from the configuration).
    pub label_field: Option<String>,
    /// Raw label id → class (1 road, 2 sidewalk, 3 vegetation, 4 building); default SemanticKITTI.
    #[schema(value_type = Option<Object>)]
    pub label_map: Option<std::collections::BTreeMap<String, u8>>,
}

/// Parses an uploaded point-cloud submap (`cloud` part, plus `labels` for KITTI) into a north-up
/// BEV at the encoder's input size.
pub fn cloud_bev(
    s: &AppState,
    parts: &mut Parts,
    p: &CloudParams,
    yaw: f64,
) -> Result<(SemanticImage, crate::lidar::BevStats), ApiError> {
    cloud_bev_from_parts(s, parts, "cloud", Some("labels"), p, yaw)
}

/// [`cloud_bev`] with the cloud and label parts named by the caller (session batches name one
/// pair of parts per query).
pub fn cloud_bev_from_parts(
    s: &AppState,
    parts: &mut Parts,
    cloud_part: &str,
    labels_part: Option<&str>,
    p: &CloudParams,
    yaw: f64,
) -> Result<(SemanticImage, crate::lidar::BevStats), ApiError> {
    use crate::lidar::{bev_from_upload, BevParams, CloudFormat, LabelLut, ParseOptions};
    let file_name = parts.parts.iter().find(|x| x.0 == cloud_part).and_then(|x| x.1.clone());
    let cloud = parts.take(cloud_part).ok_or_else(|| {
        ApiError::new(
            ErrorKind::Unprocessable,
            "missing_part",
            format!("multipart needs a `{cloud_part}` part (PCD, PLY or KITTI .bin)"),
        )
    })?;
    let labels = labels_part.and_then(|l| parts.take(l));
    let format = match (&p.format, file_name.as_deref().and_then(CloudFormat::from_file_name)) {
        (Some(f), _) => f.parse::<CloudFormat>().map_err(|_| {
            ApiError::new(
                ErrorKind::Unprocessable,
                "unknown_format",
                format!("unknown point-cloud format {f:?}; use pcd, kitti or ply"),
            )
        })?,
        (None, Some(f)) => f,
        (None, None) => {
            return Err(ApiError::new(
                ErrorKind::Unprocessable,
                "unknown_format",
                "name the point-cloud `format` (pcd, kitti, ply)",
            ))
        }
    };
    let label_map = match &p.label_map {
        Some(m) => {
            let pairs: Result<Vec<(u16, u8)>, _> =
                m.iter().map(|(k, v)| k.trim().parse::<u16>().map(|k| (k, *v))).collect();
            let pairs = pairs.map_err(|_| {
                ApiError::new(
                    ErrorKind::Unprocessable,
                    "bad_label_map",
                    "label_map keys are label ids 0..=65535",
                )
            })?;
            crate::semantics::LabelMap::from_pairs(pairs)
                .map_err(|e| ApiError::new(ErrorKind::Unprocessable, "bad_label_map", e))?
        }
        None => crate::semantics::LabelMap::default(),
    };
    let cfg = &s.config.lidar;
    let opts = ParseOptions {
        label_field: p.label_field.clone().unwrap_or_else(|| cfg.label_field.clone()),
        max_points: cfg.max_points,
        ..Default::default()
    };
    let params = BevParams {
        submap_m: s.encoder.info().submap_m,
        input_px: s.encoder.input_px(),
        min_z: cfg.min_z,
        max_z: cfg.max_z,
    };
    let upload =
        bev_from_upload(format, &cloud, labels.as_deref(), &opts, yaw, &LabelLut::new(&label_map), &params)
            .map_err(|e| {
            let kind = if matches!(
                e,
                crate::lidar::LidarError::TooManyPoints { .. } | crate::lidar::LidarError::TooLarge { .. }
            ) {
                ErrorKind::PayloadTooLarge
            } else if e.is_client_error() {
                ErrorKind::Unprocessable
            } else {
                ErrorKind::Internal
            };
            ApiError::new(kind, e.code(), e.to_string())
        })?;
    Ok((upload.image, upload.stats))
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct RenderQuery {
    /// `index` (default: 8-bit class indices) or `color` (palette in the README).
    pub render: Option<String>,
}

/// The north-up BEV of an uploaded point-cloud submap, as a PNG (multipart: `cloud`, optional
/// `labels`, and a `query` JSON part with the heading and format).
#[utoipa::path(post, path = "/v1/bev", tag = "localize", params(RenderQuery),
    request_body(content((CloudParams = "multipart/form-data"))),
    responses((status = 200, content_type = "image/png", description = "class-index or coloured PNG"),
              (status = 413, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn render_bev(
    State(s): State<AppState>,
    axum::extract::Query(q): axum::extract::Query<RenderQuery>,
    headers: HeaderMap,
    req: Request,
) -> Result<Response, ApiError> {
    if !content_type(&headers).starts_with("multipart/form-data") {
        return Err(ApiError::new(
            ErrorKind::UnsupportedMediaType,
            "unsupported_media_type",
            "send multipart/form-data",
        ));
    }
    let mut parts = Parts::read(req, &s).await?;
    let query = parts.take("query").unwrap_or_else(|| bytes::Bytes::from_static(b"{}"));
    let p: CloudParams = parse_json(&query)?;
    let heading = Heading::from_fields(p.yaw, p.compass_deg)?;
    let (image, stats) = cloud_bev(&s, &mut parts, &p, heading.yaw())?;
    let png = match q.render.as_deref() {
        None | Some("index") => crate::lidar::encode_index_png(&image),
        Some("color") => crate::lidar::render_color_png(&image),
        Some(other) => {
            return Err(ApiError::new(
                ErrorKind::Unprocessable,
                "bad_render",
                format!("render is index or color, not {other:?}"),
            ))
        }
    }
    .map_err(|e| ApiError::new(ErrorKind::Internal, "render", e.to_string()))?;
    let stats = format!(
        "points_in={} kept={} ignored_class={} out_of_square={} z_filtered={} non_finite={}",
        stats.points_in,
        stats.kept,
        stats.ignored_class,
        stats.out_of_square,
        stats.z_filtered,
        stats.non_finite
    );
    Ok((
        [
            (header::CONTENT_TYPE, "image/png".to_string()),
            (header::HeaderName::from_static("x-l2rsi-bev-stats"), stats),
        ],
        png,
    )
        .into_response())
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
        if parts.parts.iter().any(|p| p.0 == "cloud") {
            // A point-cloud submap: the BEV is made north-up from the points directly.
            let p: CloudParams = parse_json(&query)?;
            let heading = Heading::from_fields(p.yaw, p.compass_deg)?;
            let top_n = s.top_n(p.top_n)?;
            let t = std::time::Instant::now();
            let (bev, _) = cloud_bev(&s, &mut parts, &p, heading.yaw())?;
            let bev_ms = t.elapsed().as_secs_f64() * 1e3;
            let loaded = s.maps.get(&s.store, &s.encoder, &map).await?;
            let result = s.localize_north_up(&loaded, bev, top_n, p.search, bev_ms).await?;
            return Ok(respond(&headers, result));
        }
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
    Ok(respond(&headers, result))
}

fn respond(headers: &HeaderMap, result: LocalizeResult) -> Response {
    if wants_geojson(headers) {
        let extra = serde_json::json!({"map": result.map, "model": result.model, "timings": result.timings});
        let body = geojson(&result.candidates, extra);
        return ([(header::CONTENT_TYPE, "application/geo+json")], Json(body)).into_response();
    }
    Json(result).into_response()
}
