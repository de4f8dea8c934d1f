//! Vehicle-session routes.

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery, JsonBody, JsonOrMultipart};
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::sessions::{BatchBody, CreateSession, QueryResult, SessionInfo, SessionSummary};
pub use crate::app::sessions::{QueryBatch, QueryItem};
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

fn bad(code: &'static str, m: impl Into<String>) -> ApiError {
    ApiError::new(ErrorKind::Unprocessable, code, m)
}

#[utoipa::path(post, operation_id = "createSession", path = "/v1/sessions", tag = "sessions",
    request_body(content((CreateSession = "application/json",
        example = json!({"map": "munich", "refiner": "stpe", "params": {"k": 30}})))),
    responses((status = 201, body = SessionInfo, headers(("Location" = String, description = "/v1/sessions/{id}"))),
              (status = 404, body = ErrorBody), (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn create(
    State(s): State<AppState>,
    JsonBody(create): JsonBody<CreateSession>,
) -> Result<Response, ApiError> {
    let info = s.create_session(create).await?;
    let location = format!("/v1/sessions/{}", info.id);
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(info)).into_response())
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct InfoQuery {
    /// Include the dead-reckoned track.
    pub track: Option<bool>,
}

#[utoipa::path(get, operation_id = "getSession", path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path), InfoQuery),
    responses((status = 200, description = "the session; as GeoJSON (`Accept: application/geo+json`) its last estimate and, with `track=true`, its track placed at that estimate",
               content((SessionInfo = "application/json"),
                       (crate::http::geojson::SessionFeatureCollection = "application/geo+json"))),
              (status = 404, body = ErrorBody)))]
pub async fn info(
    State(s): State<AppState>,
    headers: HeaderMap,
    ApiPath(id): ApiPath<String>,
    ApiQuery(q): ApiQuery<InfoQuery>,
) -> Result<Response, ApiError> {
    let info = s.session_info(&id, q.track.unwrap_or(false)).await?;
    if super::maps::wants_geojson(&headers) {
        let track = s.track_on_map(&info).await?;
        let body = crate::http::geojson::SessionFeatureCollection::new(&info, track);
        return Ok(([(header::CONTENT_TYPE, "application/geo+json")], Json(body)).into_response());
    }
    Ok(Json(info).into_response())
}

#[utoipa::path(delete, operation_id = "deleteSession", path = "/v1/sessions/{id}", tag = "sessions", params(("id" = String, Path)),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete(State(s): State<AppState>, ApiPath(id): ApiPath<String>) -> Result<StatusCode, ApiError> {
    s.delete_session(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}

#[derive(Debug, Serialize, ToSchema)]
pub struct QueryBatchResult {
    pub session: String,
    pub results: Vec<QueryResult>,
}

/// Post queries: JSON `{"queries": [...]}` with base64 BEVs, or multipart with a `queries` JSON
/// part whose items name their BEV part in `bev_part`, or their point cloud in `cloud_part`
/// (+ `labels_part` for KITTI). A re-sent sequence number returns its
/// stored answer; a gap or a number never applied → 409 naming the expected number.
#[utoipa::path(post, operation_id = "postQueries", path = "/v1/sessions/{id}/queries", tag = "sessions", params(("id" = String, Path)),
    request_body(content(
        (QueryBatch = "application/json", example = json!({"queries": [{"seq": 0, "yaw": 0.7,
            "odom": {"x": 0.0, "y": 0.0, "yaw": 0.1}, "bev_png_base64": "iVBORw0KGgo…"}]})),
        (crate::http::openapi::QueryBatchForm = "multipart/form-data"))),
    responses((status = 200, description = "one answer per query, in order",
               content((QueryBatchResult = "application/json"),
                       (crate::http::geojson::EstimateFeatureCollection = "application/geo+json"))),
              (status = 404, body = ErrorBody),
              (status = 409, body = ErrorBody), (status = 413, body = ErrorBody), (status = 415, body = ErrorBody),
              (status = 422, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub async fn post_queries(
    State(s): State<AppState>,
    ApiPath(id): ApiPath<String>,
    headers: HeaderMap,
    body: JsonOrMultipart,
) -> Result<Response, ApiError> {
    let body = match body {
        JsonOrMultipart::Json(bytes) => BatchBody::Json(bytes),
        JsonOrMultipart::Multipart(parts) => BatchBody::Multipart(parts),
    };
    let results = s.post_query_batch(&id, body).await?;
    if super::maps::wants_geojson(&headers) {
        let body = crate::http::geojson::EstimateFeatureCollection::from_results(&results);
        return Ok(([(header::CONTENT_TYPE, "application/geo+json")], Json(body)).into_response());
    }
    Ok(Json(QueryBatchResult { session: id, results }).into_response())
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct MapSessionsQuery {
    /// Most sessions to list (default 50, at most 1000).
    pub limit: Option<u32>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SessionList {
    pub sessions: Vec<SessionSummary>,
}

/// Live sessions of a map, most recently updated first (for dashboards).
#[utoipa::path(get, operation_id = "listMapSessions", path = "/v1/maps/{map}/sessions", tag = "sessions", params(("map" = String, Path), MapSessionsQuery),
    responses((status = 200, body = SessionList), (status = 404, body = ErrorBody)))]
pub async fn list_for_map(
    State(s): State<AppState>,
    ApiPath(map): ApiPath<String>,
    ApiQuery(q): ApiQuery<MapSessionsQuery>,
) -> Result<Json<SessionList>, ApiError> {
    Ok(Json(SessionList { sessions: s.map_sessions(&map, q.limit.unwrap_or(50)).await? }))
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct DensityQuery {
    /// `min_e,min_n,max_e,max_n` in the map CRS; default: 600 m around the estimate.
    pub bbox: Option<String>,
    /// Grid cell in metres (default 10).
    pub cell_m: Option<f64>,
    /// `json` (default) or `png` (grayscale, brightest = densest).
    pub format: Option<String>,
}

/// The current STPE density on a grid, for dashboards.
#[utoipa::path(get, operation_id = "getSessionDensity", path = "/v1/sessions/{id}/density", tag = "sessions", params(("id" = String, Path), DensityQuery),
    responses((status = 200, description = "the density grid (JSON), or a grayscale PNG (`format=png` or `Accept: image/png`)",
               content((crate::app::density::DensityGrid = "application/json"), (String = "image/png"))),
              (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn density(
    State(s): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(q): ApiQuery<DensityQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let bbox = match &q.bbox {
        Some(b) => {
            let b = l2rsi_core::raster::Bounds::parse_csv(b).map_err(|e| bad("bad_bbox", e))?;
            Some([b.min_e, b.min_n, b.max_e, b.max_n])
        }
        None => None,
    };
    let grid = s.session_density(&id, bbox, q.cell_m.unwrap_or(10.0)).await?;
    let png = q.format.as_deref() == Some("png")
        || headers
            .get(header::ACCEPT)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|a| a.starts_with("image/png"));
    if png {
        return Ok(([(header::CONTENT_TYPE, "image/png")], grid.to_png()).into_response());
    }
    Ok(Json(grid).into_response())
}
