//! Map routes, single-query localisation and health checks.

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery, JsonOrMultipart, MultipartBody};
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::localize::{LocalizeResult, LocalizeUpload};
use crate::app::query::{checked_heading, decode_base64, Part, Parts, PixelBudget};
use crate::config::SearchKind;
use crate::storage::{MapRecord, RasterMeta};
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    pub status: &'static str,
}

#[utoipa::path(get, operation_id = "getLiveness", path = "/livez", tag = "health", responses((status = 200, body = Health)))]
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

impl From<&l2rsi_core::encoder::ModelInfo> for ModelSummary {
    fn from(info: &l2rsi_core::encoder::ModelInfo) -> Self {
        Self {
            name: info.name.clone(),
            sha256: info.sha256.clone(),
            input_px: info.input_px,
            submap_m: info.submap_m,
            descriptor_dim: info.descriptor_dim,
        }
    }
}

/// Ready when the database answers; the model and maps were loaded at start-up.
#[utoipa::path(get, operation_id = "getReadiness", path = "/readyz", tag = "health",
    responses((status = 200, body = Readiness), (status = 503, body = ErrorBody)))]
pub async fn readyz(State(s): State<AppState>) -> Result<Json<Readiness>, ApiError> {
    s.check_ready().await?;
    Ok(Json(Readiness {
        status: "ready",
        database: s.store.backend().to_string(),
        model: ModelSummary::from(s.encoder.info()),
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
        let wgs = l2rsi_core::geo::UtmCrs::from_epsg(r.epsg).ok().and_then(|crs| {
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
            // The file name only: a server's paths are not the client's business.
            raster: RasterMeta {
                source: std::path::Path::new(&r.raster.source)
                    .file_name()
                    .map(|f| f.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                ..r.raster.clone()
            },
            created_at_ms: r.created_at_ms,
        }
    }
}

#[derive(Debug, Serialize, ToSchema)]
pub struct MapList {
    pub maps: Vec<MapInfo>,
}

#[utoipa::path(get, operation_id = "listMaps", path = "/v1/maps", tag = "maps", responses((status = 200, body = MapList)))]
pub async fn list_maps(State(s): State<AppState>) -> Result<Json<MapList>, ApiError> {
    let maps = s.list_maps().await?;
    Ok(Json(MapList { maps: maps.iter().map(MapInfo::from).collect() }))
}

#[utoipa::path(get, operation_id = "getMap", path = "/v1/maps/{map}", tag = "maps",
    params(("map" = String, Path, description = "map name"),
           ("If-None-Match" = Option<String>, Header, description = "an ETag of an earlier answer")),
    responses((status = 200, body = MapInfo, headers(("ETag" = String, description = "changes when the map is imported again"))),
              (status = 304, description = "not modified since the ETag in If-None-Match"),
              (status = 404, body = ErrorBody)))]
pub async fn get_map(
    State(s): State<AppState>,
    ApiPath(map): ApiPath<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let record = s.map_record(&map).await?;
    // The metadata changes only when the map is imported again.
    let tag = super::conventions::etag(&["map", &record.name, &record.import_id]);
    if let Some(r) = super::conventions::not_modified(&headers, &tag) {
        return Ok(r);
    }
    Ok(([(header::ETAG, tag)], Json(MapInfo::from(&record))).into_response())
}

/// What runs: the service version, the encoder (name and SHA-256 of its file) and the database
/// schema version.
#[derive(Debug, Serialize, ToSchema)]
pub struct VersionInfo {
    pub service: String,
    pub model: ModelSummary,
    /// The newest database migration applied by this build.
    pub schema_version: i64,
}

#[utoipa::path(get, operation_id = "getVersion", path = "/v1/version", tag = "service",
    responses((status = 200, body = VersionInfo)))]
pub async fn version(State(s): State<AppState>) -> Json<VersionInfo> {
    Json(VersionInfo {
        service: env!("CARGO_PKG_VERSION").to_string(),
        model: ModelSummary::from(s.encoder.info()),
        schema_version: crate::storage::SCHEMA_VERSION,
    })
}

/// Deletes a map with its submaps and tiles (admin). Its sessions end: their next query is a 404.
#[utoipa::path(delete, operation_id = "deleteMap", path = "/v1/maps/{map}", tag = "maps",
    params(("map" = String, Path, description = "map name")),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete_map(
    State(s): State<AppState>,
    ApiPath(map): ApiPath<String>,
) -> Result<StatusCode, ApiError> {
    s.delete_map(&map).await?;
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
    pub search: Option<SearchKind>,
}

pub use crate::app::query::CloudParams;

#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct RenderQuery {
    /// `index` (default: 8-bit class indices) or `color` (palette in the README).
    pub render: Option<String>,
}

/// The north-up BEV of an uploaded point-cloud submap, as a PNG (multipart: `cloud`, optional
/// `labels`, and a `query` JSON part with the heading and format).
#[utoipa::path(post, operation_id = "renderBev", path = "/v1/bev", tag = "localize", params(RenderQuery),
    request_body(content((crate::http::openapi::BevForm = "multipart/form-data"))),
    responses((status = 200, content_type = "image/png", description = "class-index or coloured PNG",
               headers(("x-l2rsi-bev-stats" = String, description = "what became of the points")))))]
pub async fn render_bev(
    State(s): State<AppState>,
    ApiQuery(q): ApiQuery<RenderQuery>,
    MultipartBody(mut parts): MultipartBody,
) -> Result<Response, ApiError> {
    let p: CloudParams = match parts.take("query") {
        Some(part) => parse_json(&part.bytes())?,
        None => CloudParams::default(),
    };
    let heading = checked_heading(p.yaw, p.compass_deg)?;
    let cloud = take_cloud(&mut parts)?;
    let labels = parts.take("labels");
    let (image, stats) = s.cloud_bev(cloud, labels, p, heading).await?;
    let png = match q.render.as_deref() {
        None | Some("index") => l2rsi_core::lidar::encode_index_png(&image),
        Some("color") => l2rsi_core::lidar::render_color_png(&image),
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
    pub search: Option<SearchKind>,
}

pub fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    Ok(crate::app::query::parse_json(bytes)?)
}

fn take_cloud(parts: &mut Parts) -> Result<Part, ApiError> {
    parts.take("cloud").ok_or_else(|| {
        ApiError::new(
            ErrorKind::Unprocessable,
            "missing_part",
            "multipart needs a `cloud` part (PCD, PLY or KITTI .bin)",
        )
    })
}

pub fn wants_geojson(headers: &HeaderMap) -> bool {
    headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .map(|a| a.contains("application/geo+json"))
        .unwrap_or(false)
}

/// Localise one BEV: JSON (`image_png_base64` + heading) or multipart (`image` PNG part + `query` JSON part).
#[utoipa::path(post, operation_id = "localize", path = "/v1/maps/{map}/localize", tag = "localize",
    params(("map" = String, Path, description = "map name")),
    request_body(content(
        (LocalizeJson = "application/json", example = json!({"image_png_base64": "iVBORw0KGgo…", "compass_deg": 90.0, "top_n": 5})),
        (crate::http::openapi::LocalizeForm = "multipart/form-data")
    )),
    responses(
        (status = 200, description = "the top-N submaps, best first",
         content((LocalizeResult = "application/json"),
                 (crate::http::geojson::LocalizeFeatureCollection = "application/geo+json"))),
        (status = 409, body = ErrorBody, description = "the map was embedded with another model")))]
pub async fn localize(
    State(s): State<AppState>,
    ApiPath(map): ApiPath<String>,
    headers: HeaderMap,
    body: JsonOrMultipart,
) -> Result<Response, ApiError> {
    let (upload, top_n, search) = match body {
        JsonOrMultipart::Json(bytes) => {
            // A JSON body may be as large as an upload: parse and decode it off the runtime,
            // charging the PNG's declared size before decoding it.
            let config = s.config.clone();
            let (j, png) = s
                .compute
                .run(move || -> Result<_, ApiError> {
                    let j: LocalizeJson = parse_json(&bytes)?;
                    PixelBudget::new(&config).charge_base64_png(&j.image_png_base64)?;
                    let png = decode_base64(&j.image_png_base64)?;
                    Ok((j, png))
                })
                .await??;
            let heading = checked_heading(j.yaw, j.compass_deg)?;
            (LocalizeUpload::Png { png: png.into(), heading }, j.top_n, j.search)
        }
        JsonOrMultipart::Multipart(mut parts) => {
            let query = parts.take("query").ok_or_else(|| {
                ApiError::new(
                    ErrorKind::Unprocessable,
                    "missing_part",
                    "multipart needs a `query` part (JSON with the heading)",
                )
            })?;
            if parts.has("cloud") {
                // A point-cloud submap: the BEV is made north-up from the points directly.
                let p: CloudParams = parse_json(&query.bytes())?;
                let heading = checked_heading(p.yaw, p.compass_deg)?;
                let (top_n, search) = (p.top_n, p.search);
                let cloud = take_cloud(&mut parts)?;
                let labels = parts.take("labels");
                (LocalizeUpload::Cloud { cloud, labels, params: Box::new(p), heading }, top_n, search)
            } else {
                let p: LocalizeParams = parse_json(&query.bytes())?;
                let heading = checked_heading(p.yaw, p.compass_deg)?;
                let png = parts.take("image").ok_or_else(|| {
                    ApiError::new(
                        ErrorKind::Unprocessable,
                        "missing_part",
                        "multipart needs an `image` part (class-index PNG)",
                    )
                })?;
                (LocalizeUpload::Png { png: png.bytes(), heading }, p.top_n, p.search)
            }
        }
    };
    let result = s.localize(&map, upload, top_n, search).await?;
    Ok(respond(&headers, result))
}

fn respond(headers: &HeaderMap, result: LocalizeResult) -> Response {
    if wants_geojson(headers) {
        let body = crate::http::geojson::LocalizeFeatureCollection::from(result);
        return ([(header::CONTENT_TYPE, "application/geo+json")], Json(body)).into_response();
    }
    Json(result).into_response()
}
