//! The dashboard: its static files (`web/`, built into the binary, so it works on a closed
//! network) and the read routes of its map page (tiles, submap centres).

use super::conventions::{etag, not_modified};
use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery};
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::tiles::{SubmapList, TileMeta};
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use include_dir::{include_dir, Dir};
use l2rsi_core::raster::Bounds;
use serde::Deserialize;

static WEB: Dir<'static> = include_dir!("$CARGO_MANIFEST_DIR/../../web");

fn content_type(path: &str) -> &'static str {
    match path.rsplit_once('.').map(|(_, ext)| ext) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("png") => "image/png",
        Some("svg") => "image/svg+xml",
        Some("json") => "application/json",
        _ => "text/plain; charset=utf-8",
    }
}

fn asset(path: &str) -> Response {
    match WEB.get_file(path) {
        Some(f) => (
            // Revalidate every time: the files change with the binary and are small.
            [(header::CONTENT_TYPE, content_type(path)), (header::CACHE_CONTROL, "no-cache")],
            f.contents(),
        )
            .into_response(),
        None => ApiError::new(ErrorKind::NotFound, "asset_not_found", format!("no dashboard file {path:?}"))
            .into_response(),
    }
}

/// The dashboard's page.
pub async fn index() -> Response {
    asset("index.html")
}

/// The interactive API documentation (Swagger UI, vendored) for `/openapi.json`.
pub async fn docs() -> Response {
    asset("docs.html")
}

/// Its scripts, styles and images.
pub async fn assets(ApiPath(path): ApiPath<String>) -> Response {
    if path.split('/').any(|p| p == ".." || p.is_empty()) {
        return ApiError::new(ErrorKind::NotFound, "asset_not_found", "no such dashboard file")
            .into_response();
    }
    asset(&path)
}

/// How the map's semantic raster is tiled, and the class colours.
#[utoipa::path(get, operation_id = "getTileMeta", path = "/v1/maps/{map}/tiles", tag = "maps", params(("map" = String, Path)),
    responses((status = 200, body = TileMeta, headers(("ETag" = String, description = "changes when the map is imported again"))),
              (status = 304, description = "not modified since the ETag in If-None-Match"),
              (status = 404, body = ErrorBody)))]
pub async fn tile_meta(
    State(s): State<AppState>,
    ApiPath(map): ApiPath<String>,
    headers: axum::http::HeaderMap,
) -> Result<Response, ApiError> {
    let (meta, import_id) = s.tile_meta(&map).await?;
    let tag = etag(&["tiles", &map, &import_id]);
    if let Some(r) = not_modified(&headers, &tag) {
        return Ok(r);
    }
    Ok(([(header::ETAG, tag)], Json(meta)).into_response())
}

/// One 256 px palette PNG tile of the map's semantic raster (unknown is transparent); `y` may
/// carry a `.png` suffix.
#[utoipa::path(get, operation_id = "getTile", path = "/v1/maps/{map}/tiles/{z}/{x}/{y}", tag = "maps",
    params(("map" = String, Path), ("z" = u8, Path), ("x" = u32, Path), ("y" = String, Path)),
    responses((status = 200, content_type = "image/png", body = String, headers(("ETag" = String, description = "changes when the map is imported again"))),
              (status = 304, description = "not modified since the ETag in If-None-Match"),
              (status = 404, body = ErrorBody)))]
pub async fn tile(
    State(s): State<AppState>,
    ApiPath((map, z, x, y)): ApiPath<(String, String, String, String)>,
    headers: axum::http::HeaderMap,
) -> Result<Response, ApiError> {
    let bad = || ApiError::new(ErrorKind::NotFound, "tile_not_found", format!("no tile {z}/{x}/{y}"));
    let z: u8 = z.parse().map_err(|_| bad())?;
    let x: u32 = x.parse().map_err(|_| bad())?;
    let y: u32 = y.strip_suffix(".png").unwrap_or(&y).parse().map_err(|_| bad())?;
    let (png, import_id) = s.tile(&map, z, x, y).await?;
    // A tile changes only when its map is imported again.
    let tag = etag(&["tile", &map, &import_id, &z.to_string(), &x.to_string(), &y.to_string()]);
    if let Some(r) = not_modified(&headers, &tag) {
        return Ok(r);
    }
    let headers = [
        (header::CONTENT_TYPE, axum::http::HeaderValue::from_static("image/png")),
        (header::CACHE_CONTROL, axum::http::HeaderValue::from_static("private, max-age=300")),
        (header::ETAG, tag),
    ];
    Ok((headers, png).into_response())
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SubmapsQuery {
    /// `min_e,min_n,max_e,max_n` in the map CRS (required).
    pub bbox: String,
    /// Most centres to return (default 5000, at most 50000).
    pub limit: Option<usize>,
}

/// Submap centres within a box, for the map page's overlay.
#[utoipa::path(get, operation_id = "listSubmaps", path = "/v1/maps/{map}/submaps", tag = "maps", params(("map" = String, Path), SubmapsQuery),
    responses((status = 200, body = SubmapList), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn submaps(
    State(s): State<AppState>,
    ApiPath(map): ApiPath<String>,
    ApiQuery(q): ApiQuery<SubmapsQuery>,
) -> Result<Json<SubmapList>, ApiError> {
    let b = Bounds::parse_csv(&q.bbox).map_err(|e| ApiError::new(ErrorKind::Unprocessable, "bad_bbox", e))?;
    let limit = q.limit.unwrap_or(5000).clamp(1, 50_000);
    Ok(Json(s.submaps_in(&map, [b.min_e, b.min_n, b.max_e, b.max_n], limit).await?))
}
