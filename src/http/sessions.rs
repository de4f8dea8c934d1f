//! Vehicle-session routes.

use super::error::{ApiError, ErrorBody};
use super::maps::{body_bytes, content_type, parse_json, Parts};
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::localize::{north_up_bev, Heading};
use crate::app::sessions::{
    CreateSession, OdomIn, PreparedQuery, QueryResult, SessionInfo, SessionSummary, TruthIn,
};
use crate::bev::png::decode_class_png;
use axum::extract::{Path, Query, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use base64::Engine;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use utoipa::ToSchema;

#[utoipa::path(post, path = "/v1/sessions", tag = "sessions", request_body = CreateSession,
    responses((status = 201, body = SessionInfo), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn create(State(s): State<AppState>, req: Request) -> Result<Response, ApiError> {
    let body = body_bytes(req, s.config.server.max_body_bytes).await?;
    let create: CreateSession = parse_json(&body)?;
    let info = s.create_session(create).await?;
    Ok((StatusCode::CREATED, Json(info)).into_response())
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct InfoQuery {
    /// Include the dead-reckoned track.
    pub track: Option<bool>,
}

#[utoipa::path(get, path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path), InfoQuery),
    responses((status = 200, body = SessionInfo), (status = 404, body = ErrorBody)))]
pub async fn info(
    State(s): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<InfoQuery>,
) -> Result<Json<SessionInfo>, ApiError> {
    Ok(Json(s.session_info(&id, q.track.unwrap_or(false)).await?))
}

#[utoipa::path(delete, path = "/v1/sessions/{id}", tag = "sessions", params(("id" = String, Path)),
    responses((status = 204), (status = 404, body = ErrorBody)))]
pub async fn delete(State(s): State<AppState>, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    s.delete_session(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// One query of a batch.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct QueryItem {
    /// Sequence number: consecutive within the session (the first query's number is free).
    pub seq: u64,
    /// Seconds (any epoch), echoed back.
    pub timestamp: Option<f64>,
    /// Magnetometer heading as ENU yaw (radians). Exactly one of `yaw`, `compass_deg`.
    pub yaw: Option<f64>,
    /// Magnetometer heading in compass degrees (0 = north, clockwise).
    pub compass_deg: Option<f64>,
    /// Odometry pose of the submap's reference scan in the vehicle's odom frame.
    pub odom: OdomIn,
    /// Heading-up BEV as a base64 class-index PNG (JSON body).
    pub bev_png_base64: Option<String>,
    /// Name of the multipart part holding the BEV PNG (multipart body).
    pub bev_part: Option<String>,
    /// Instead of a BEV: the multipart part holding a point-cloud submap in base_link
    /// (PCD, PLY or KITTI `.bin`), made into a north-up BEV with the heading (SPEC §3).
    pub cloud_part: Option<String>,
    /// The part holding the KITTI `.label` file of `cloud_part`.
    pub labels_part: Option<String>,
    /// `pcd`, `kitti` or `ply` (default: from the cloud part's file name).
    pub format: Option<String>,
    /// Per-point label field of PCD/PLY (default from the configuration).
    pub label_field: Option<String>,
    /// Ground truth (map CRS), for field tests and demos: stored and shown, never used to localise.
    pub truth: Option<TruthIn>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct QueryBatch {
    /// Queries in driving order.
    pub queries: Vec<QueryItem>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct QueryBatchResult {
    pub session: String,
    pub results: Vec<QueryResult>,
}

fn bad(code: &'static str, m: impl Into<String>) -> ApiError {
    ApiError::new(ErrorKind::Unprocessable, code, m)
}

/// Post queries: JSON `{"queries": [...]}` with base64 BEVs, or multipart with a `queries` JSON
/// part whose items name their BEV part in `bev_part`, or their point cloud in `cloud_part`
/// (+ `labels_part` for KITTI). A re-sent sequence number returns its
/// stored answer; a gap or a number never applied → 409 naming the expected number.
#[utoipa::path(post, path = "/v1/sessions/{id}/queries", tag = "sessions", params(("id" = String, Path)),
    request_body(content((QueryBatch = "application/json"), (QueryBatch = "multipart/form-data"))),
    responses((status = 200, body = QueryBatchResult), (status = 404, body = ErrorBody),
              (status = 409, body = ErrorBody), (status = 413, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn post_queries(
    State(s): State<AppState>,
    Path(id): Path<String>,
    headers: HeaderMap,
    req: Request,
) -> Result<Json<QueryBatchResult>, ApiError> {
    let ct = content_type(&headers);
    let (batch, mut parts) = if ct.starts_with("application/json") {
        let body = body_bytes(req, s.config.server.max_body_bytes).await?;
        (parse_json::<QueryBatch>(&body)?, None)
    } else if ct.starts_with("multipart/form-data") {
        let mut parts = Parts::read(req, &s).await?;
        let q = parts
            .take("queries")
            .ok_or_else(|| bad("missing_part", "multipart needs a `queries` JSON part"))?;
        (parse_json::<QueryBatch>(&q)?, Some(parts))
    } else {
        return Err(ApiError::new(
            ErrorKind::UnsupportedMediaType,
            "unsupported_media_type",
            format!("send application/json or multipart/form-data, not {ct:?}"),
        ));
    };
    let px = s.encoder.input_px();
    let max_px = s.config.server.max_image_px;
    let mut prepared = Vec::with_capacity(batch.queries.len());
    for (i, q) in batch.queries.into_iter().enumerate() {
        let heading = Heading::from_fields(q.yaw, q.compass_deg)
            .map_err(|e| bad(e.code, format!("query {i} (seq {}): {}", q.seq, e.message)))?;
        for (name, v) in [("odom.x", q.odom.x), ("odom.y", q.odom.y), ("odom.yaw", q.odom.yaw)] {
            if !v.is_finite() {
                return Err(bad("bad_odometry", format!("query {i} (seq {}): {name} must be finite", q.seq)));
            }
        }
        if let Some(t) = q.truth {
            if !t.easting.is_finite() || !t.northing.is_finite() {
                return Err(bad("bad_truth", format!("query {i} (seq {}): truth must be finite", q.seq)));
            }
        }
        let t = Instant::now();
        let bev = if let Some(cloud_part) = &q.cloud_part {
            let Some(parts) = parts.as_mut() else {
                return Err(bad("missing_part", format!("query {i}: cloud_part needs a multipart body")));
            };
            if q.bev_png_base64.is_some() || q.bev_part.is_some() {
                return Err(bad("ambiguous_query", format!("query {i}: give a BEV or a cloud, not both")));
            }
            let p = super::maps::CloudParams {
                format: q.format.clone(),
                label_field: q.label_field.clone(),
                ..Default::default()
            };
            super::maps::cloud_bev_from_parts(
                &s,
                parts,
                cloud_part,
                q.labels_part.as_deref(),
                &p,
                heading.yaw(),
            )
            .map_err(|e| e.context(format!("query {i} (seq {})", q.seq)))?
            .0
        } else {
            prepared_png_bev(&q, i, parts.as_mut(), heading, px, max_px)?
        };
        prepared.push(PreparedQuery {
            seq: q.seq,
            timestamp: q.timestamp,
            mag_yaw: heading.yaw(),
            odom: crate::refine::OdomPose { x: q.odom.x, y: q.odom.y, yaw: q.odom.yaw },
            bev,
            bev_ms: t.elapsed().as_secs_f64() * 1e3,
            truth: q.truth,
        });
    }
    let results = s.post_queries(&id, prepared).await?;
    Ok(Json(QueryBatchResult { session: id, results }))
}

/// The north-up BEV of a query that carries a class PNG (base64 in JSON, or a multipart part).
fn prepared_png_bev(
    q: &QueryItem,
    i: usize,
    parts: Option<&mut Parts>,
    heading: Heading,
    px: usize,
    max_px: usize,
) -> Result<crate::bev::SemanticImage, ApiError> {
    let png = match (&q.bev_png_base64, &q.bev_part, parts) {
        (Some(b64), None, _) => base64::engine::general_purpose::STANDARD
            .decode(b64.trim())
            .map_err(|e| bad("bad_image", format!("query {i}: bev_png_base64: {e}")))?
            .into(),
        (None, Some(name), Some(parts)) => parts
            .take(name)
            .ok_or_else(|| bad("missing_part", format!("query {i}: no multipart part named {name:?}")))?,
        _ => {
            return Err(bad(
                "missing_bev",
                format!("query {i}: give its BEV as bev_png_base64 (JSON) or bev_part (multipart)"),
            ))
        }
    };
    let image =
        decode_class_png(&png, max_px as u32).map_err(|e| bad("bad_image", format!("query {i}: {e}")))?;
    if image.width != image.height || image.width < 8 {
        return Err(bad(
            "image_size",
            format!("query {i}: a BEV must be square, got {}×{}", image.width, image.height),
        ));
    }
    image.validate_classes().map_err(|e| bad("class_out_of_range", format!("query {i}: {e}")))?;
    Ok(north_up_bev(&image, heading, px))
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct MapSessionsQuery {
    /// Most sessions to list (default 50, at most 1000).
    pub limit: Option<u32>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SessionList {
    pub sessions: Vec<SessionSummary>,
}

/// Live sessions of a map, most recently updated first (for dashboards).
#[utoipa::path(get, path = "/v1/maps/{map}/sessions", tag = "sessions", params(("map" = String, Path), MapSessionsQuery),
    responses((status = 200, body = SessionList), (status = 404, body = ErrorBody)))]
pub async fn list_for_map(
    State(s): State<AppState>,
    Path(map): Path<String>,
    Query(q): Query<MapSessionsQuery>,
) -> Result<Json<SessionList>, ApiError> {
    Ok(Json(SessionList { sessions: s.map_sessions(&map, q.limit.unwrap_or(50)).await? }))
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct DensityQuery {
    /// `min_e,min_n,max_e,max_n` in the map CRS; default: 600 m around the estimate.
    pub bbox: Option<String>,
    /// Grid cell in metres (default 10).
    pub cell_m: Option<f64>,
    /// `json` (default) or `png` (grayscale, brightest = densest).
    pub format: Option<String>,
}

/// The current STPE density on a grid, for dashboards.
#[utoipa::path(get, path = "/v1/sessions/{id}/density", tag = "sessions", params(("id" = String, Path), DensityQuery),
    responses((status = 200, body = crate::app::density::DensityGrid), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn density(
    State(s): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<DensityQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let bbox = match &q.bbox {
        Some(b) => {
            let b = crate::raster::Bounds::parse_csv(b).map_err(|e| bad("bad_bbox", e))?;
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
