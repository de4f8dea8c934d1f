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
        livez, readyz, super::metrics::metrics, list_maps, get_map, delete_map, localize, render_bev,
        super::dashboard::tile_meta, super::dashboard::tile, super::dashboard::submaps,
        super::sessions::list_for_map,
        super::sessions::create, super::sessions::info, super::sessions::delete,
        super::sessions::post_queries, super::sessions::density,
        super::keys::list, super::keys::create, super::keys::revoke
    ),
    components(schemas(
        ErrorBody, ErrorDetail, Health, Readiness, ModelSummary, MapList, MapInfo, BoundsProjected, BoundsWgs84,
        RasterMeta, LocalizeJson, LocalizeParams, CloudParams, LocalizeResult, RankedSubmap, StageTimings,
        crate::app::sessions::CreateSession, crate::app::sessions::SessionInfo, crate::app::sessions::OdomIn,
        crate::app::sessions::QueryResult, crate::app::sessions::RefinedSubmap, crate::app::sessions::EstimateOut,
        crate::app::density::DensityGrid, super::sessions::QueryItem, super::sessions::QueryBatch,
        super::sessions::QueryBatchResult, super::sessions::SessionList, crate::app::sessions::SessionSummary,
        crate::app::sessions::TruthIn, crate::app::tiles::TileMeta, crate::app::tiles::ClassColour,
        crate::app::tiles::SubmapList, crate::app::tiles::SubmapPoint, crate::app::keys::KeyInfo,
        crate::app::keys::CreateKey, crate::app::keys::CreatedKey, super::keys::KeyList, crate::auth::Scope
    )),
    modifiers(&BearerAuth),
    security(("bearer" = [])),
    tags((name = "health"), (name = "metrics"), (name = "maps"), (name = "localize"), (name = "sessions"),
         (name = "keys", description = "API keys (scope admin)"))
)]
pub struct ApiDoc;

/// Every route but `/livez`, `/readyz` and `/metrics` needs `Authorization: Bearer <key>`;
/// which scope each needs is in `crate::http::auth::required_access` and the README.
struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("An API key (`l2rsi key create`); scopes admin, query, read"))
                    .build(),
            ),
        );
    }
}

pub fn document() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}

pub fn yaml() -> String {
    document().to_yaml().unwrap_or_else(|e| format!("# cannot render OpenAPI: {e}\n"))
}

pub async fn serve_json() -> Json<utoipa::openapi::OpenApi> {
    Json(document())
}
