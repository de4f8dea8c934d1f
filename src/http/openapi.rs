//! The OpenAPI 3.1 document, generated from the handlers' annotations. `openapi/openapi.yaml`
//! is this document committed; a test fails when the two differ (`l2rsi openapi > openapi/openapi.yaml`).

use super::error::{ErrorBody, ErrorDetail};
use super::maps::*;
use crate::app::localize::{LocalizeResult, RankedSubmap, StageTimings};
use crate::storage::RasterMeta;
use axum::Json;
use utoipa::OpenApi;

#[derive(OpenApi)]
#[openapi(
    info(title = "l2rsi", description = "LiDAR place recognition against remote-sensing semantic maps (L2RSI)."),
    paths(
        livez, readyz, list_maps, get_map, localize, render_bev,
        super::sessions::create, super::sessions::info, super::sessions::delete,
        super::sessions::post_queries, super::sessions::density
    ),
    components(schemas(
        ErrorBody, ErrorDetail, Health, Readiness, ModelSummary, MapList, MapInfo, BoundsProjected, BoundsWgs84,
        RasterMeta, LocalizeJson, LocalizeParams, CloudParams, LocalizeResult, RankedSubmap, StageTimings,
        crate::app::sessions::CreateSession, crate::app::sessions::SessionInfo, crate::app::sessions::OdomIn,
        crate::app::sessions::QueryResult, crate::app::sessions::RefinedSubmap, crate::app::sessions::EstimateOut,
        crate::app::density::DensityGrid, super::sessions::QueryItem, super::sessions::QueryBatch,
        super::sessions::QueryBatchResult
    )),
    tags((name = "health"), (name = "maps"), (name = "localize"), (name = "sessions"))
)]
pub struct ApiDoc;

pub fn document() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}

pub fn yaml() -> String {
    document().to_yaml().unwrap_or_else(|e| format!("# cannot render OpenAPI: {e}\n"))
}

pub async fn serve_json() -> Json<utoipa::openapi::OpenApi> {
    Json(document())
}
