//! The OpenAPI 3.1 document, generated from the handlers' annotations. `openapi/openapi.yaml`
//! is this document committed; a test fails when the two differ (`l2rsi openapi > openapi/openapi.yaml`).

use super::error::{ErrorBody, ErrorDetail};
use super::maps::*;
use crate::app::localize::{LocalizeResult, RankedSubmap, StageTimings};
use crate::storage::RasterMeta;
use axum::Json;
use serde_json::{json, Value};
use utoipa::{OpenApi, ToSchema};

#[derive(OpenApi)]
#[openapi(
    info(title = "l2rsi", description = "LiDAR place recognition against remote-sensing semantic maps (L2RSI)."),
    paths(
        livez, readyz, version, super::metrics::metrics, list_maps, get_map, delete_map, localize, render_bev,
        super::dashboard::tile_meta, super::dashboard::tile, super::dashboard::submaps,
        super::sessions::list_for_map,
        super::sessions::create, super::sessions::info, super::sessions::delete,
        super::sessions::post_queries, super::sessions::density,
        super::keys::list, super::keys::create, super::keys::revoke,
        super::jobs::import_map, super::jobs::list_jobs, super::jobs::get_job
    ),
    components(schemas(
        ErrorBody, ErrorDetail, Health, Readiness, ModelSummary, VersionInfo, MapList, MapInfo, BoundsProjected, BoundsWgs84,
        RasterMeta, LocalizeJson, LocalizeParams, CloudParams, LocalizeResult, RankedSubmap, StageTimings,
        crate::app::sessions::CreateSession, crate::app::sessions::SessionInfo, crate::app::sessions::OdomIn,
        crate::app::sessions::QueryResult, crate::app::sessions::RefinedSubmap, crate::app::sessions::EstimateOut,
        crate::app::density::DensityGrid, super::sessions::QueryItem, super::sessions::QueryBatch,
        super::sessions::QueryBatchResult, super::sessions::SessionList, crate::app::sessions::SessionSummary,
        LocalizeForm, BevForm, QueryBatchForm, l2rsi_core::refine::RefineParams, l2rsi_core::refine::Refiner, l2rsi_core::refine::Scope,
        crate::config::SearchKind, super::geojson::LocalizeFeatureCollection, super::geojson::SubmapFeature,
        super::geojson::PointGeometry, super::geojson::LocalizeSummary, super::geojson::EstimateFeatureCollection,
        super::geojson::EstimateFeature, super::geojson::EstimateProperties,
        super::geojson::SessionFeatureCollection, super::geojson::SessionFeature, super::geojson::TrackFeature,
        super::geojson::TrackProperties, super::geojson::LineStringGeometry, super::geojson::SessionSummaryProperties,
        crate::app::sessions::TruthIn, crate::app::tiles::TileMeta, crate::app::tiles::ClassColour,
        crate::app::tiles::SubmapList, crate::app::tiles::SubmapPoint, crate::app::keys::KeyInfo,
        crate::app::keys::CreateKey, crate::app::keys::CreatedKey, super::keys::KeyList, crate::auth::Scope,
        super::jobs::ImportForm, super::jobs::JobList, crate::app::import_jobs::ImportRequest,
        crate::app::import_jobs::ImportJob, crate::app::import_jobs::JobError, crate::storage::JobState
    )),
    modifiers(&BearerAuth),
    security(("bearer" = [])),
    tags((name = "health"), (name = "service", description = "what runs (scope read)"), (name = "metrics"), (name = "maps"), (name = "localize"), (name = "sessions"),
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

/// Routes that need no key.
const OPEN_PATHS: &[&str] = &["/livez", "/readyz", "/metrics"];

/// Multipart bodies whose JSON part is declared `application/json` (generators then send it as
/// one JSON part instead of one form field per property).
const JSON_PARTS: &[(&str, &str)] = &[
    ("LocalizeForm", "query"),
    ("BevForm", "query"),
    ("QueryBatchForm", "queries"),
    ("ImportForm", "import"),
];

/// An example of each multipart body: its JSON part as JSON, its files described.
fn form_example(schema: &str) -> Option<Value> {
    Some(match schema {
        "LocalizeForm" => {
            json!({"query": {"yaw": 0.7, "top_n": 5}, "image": "(a heading-up 8-bit class-index PNG)"})
        }
        "BevForm" => {
            json!({"query": {"yaw": 0.7, "format": "kitti"}, "cloud": "(000001.bin)", "labels": "(000001.label)"})
        }
        "QueryBatchForm" => json!({
            "queries": {"queries": [{"seq": 1, "yaw": 0.72, "odom": {"x": 5.0, "y": 0.1, "yaw": 0.1},
                                     "cloud_part": "c1", "labels_part": "l1", "format": "kitti"}]},
            "c1": "(000001.bin)", "l1": "(000001.label)"}),
        "ImportForm" => {
            json!({"import": {"name": "munich", "replace": false}, "raster": "(a uint8 GeoTIFF in UTM)"})
        }
        _ => return None,
    })
}

fn error_response(description: &str, retry_after: bool) -> Value {
    let mut r = json!({
        "description": description,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}},
    });
    if retry_after {
        r["headers"] = json!({"Retry-After": {
            "description": "Seconds to wait before retrying",
            "schema": {"type": "integer", "minimum": 0},
        }});
    }
    r
}

/// What every operation of the document has in common, applied after generation: the error
/// responses each route can give (with the one error schema), `security: []` on the open routes,
/// binary schemas for PNG answers, the JSON parts of multipart bodies, `servers`.
fn apply_conventions(doc: &mut Value) {
    doc["servers"] = json!([{"url": "/", "description": "this server"}]);
    let Some(paths) = doc.get_mut("paths").and_then(Value::as_object_mut) else { return };
    for (path, item) in paths.iter_mut() {
        let open = OPEN_PATHS.contains(&path.as_str());
        let Some(item) = item.as_object_mut() else { continue };
        for (method, op) in item.iter_mut() {
            let has_path_params = path.contains('{');
            let has_query =
                op["parameters"].as_array().is_some_and(|ps| ps.iter().any(|p| p["in"] == "query"));
            let has_body = op.get("requestBody").is_some();
            if open {
                op["security"] = json!([]);
            }
            let responses = op["responses"].as_object_mut();
            let Some(responses) = responses else { continue };
            let mut add = |status: &str, description: &str, retry: bool| {
                responses.entry(status.to_string()).or_insert_with(|| error_response(description, retry));
            };
            if path != "/livez" {
                add(
                    "503",
                    "The database is unavailable, the service is at capacity, or the request timed out",
                    true,
                );
            }
            add("500", "Internal error (details in the server log under the request's x-request-id)", false);
            if !open {
                add("401", "No API key, or an unknown or revoked one", false);
                add("403", "The key lacks the scope this route needs", false);
                add("429", "The key's request rate is exceeded", true);
            }
            if has_path_params {
                add("404", "No such map, session, key or tile", false);
                add("400", "Malformed path parameter", false);
            }
            if has_query || has_body {
                add("422", "A parameter or the body is well-formed but invalid", false);
            }
            if has_body || method == "post" {
                add("400", "Malformed body (not JSON, not multipart)", false);
                add("413", "The body, an image or a point cloud exceeds its limit", false);
                add("415", "Unsupported content type", false);
            }
            // PNG and text answers are bytes and text, not JSON.
            for (_, response) in responses.iter_mut() {
                if let Some(content) = response.get_mut("content").and_then(Value::as_object_mut) {
                    if let Some(png) = content.get_mut("image/png") {
                        png["schema"] = json!({"type": "string", "format": "binary"});
                    }
                    if let Some(text) = content.get_mut("text/plain") {
                        text["schema"] = json!({"type": "string"});
                    }
                }
            }
            if let Some(form) = op.pointer_mut("/requestBody/content/multipart~1form-data") {
                let reference = form["schema"]["$ref"].as_str().unwrap_or_default();
                let schema = reference.rsplit('/').next().unwrap_or_default().to_string();
                if let Some(example) = form_example(&schema) {
                    form["example"] = example;
                }
                if let Some((_, part)) = JSON_PARTS.iter().find(|(n, _)| *n == schema) {
                    // (`headers` is required by utoipa's model when it reads the document back.)
                    form["encoding"] = json!({ *part: {"contentType": "application/json", "headers": {}} });
                }
            }
        }
    }
    // The named parts of a session batch: any other property is a binary part.
    if let Some(form) = doc.pointer_mut("/components/schemas/QueryBatchForm") {
        form["additionalProperties"] = json!({"type": "string", "format": "binary"});
    }
    // A map import refuses parts it does not know (422 `unknown_part`).
    if let Some(form) = doc.pointer_mut("/components/schemas/ImportForm") {
        form["additionalProperties"] = json!(false);
    }
}

pub fn document() -> utoipa::openapi::OpenApi {
    let mut doc = serde_json::to_value(ApiDoc::openapi()).unwrap_or(Value::Null);
    apply_conventions(&mut doc);
    // The edits above are plain OpenAPI, which utoipa's model reads back (a test checks it).
    let mut doc = serde_json::from_value(doc).unwrap_or_else(|e| {
        tracing::error!(error = %e, "the OpenAPI conventions do not read back; serving the plain document");
        ApiDoc::openapi()
    });
    json_answer_first(&mut doc);
    doc
}

/// An answer in several media types lists `application/json`, the default, first. The round
/// trip through `serde_json::Value` sorts them (`application/geo+json` came first), and
/// generators that read one media type per answer take the first one (openapi-python-client)
/// or the first JSON-like one (@hey-api/openapi-ts): they typed the JSON answers of `localize`
/// and `postQueries` as FeatureCollections.
fn json_answer_first(doc: &mut utoipa::openapi::OpenApi) {
    for item in doc.paths.paths.values_mut() {
        let ops = [&mut item.get, &mut item.put, &mut item.post, &mut item.delete, &mut item.patch];
        for op in ops.into_iter().flatten() {
            for response in op.responses.responses.values_mut() {
                if let utoipa::openapi::RefOr::T(r) = response {
                    if let Some(i) = r.content.get_index_of("application/json") {
                        r.content.move_index(i, 0);
                    }
                }
            }
        }
    }
}

pub fn yaml() -> String {
    document().to_yaml().unwrap_or_else(|e| format!("# cannot render OpenAPI: {e}\n"))
}

pub async fn serve_json() -> Json<utoipa::openapi::OpenApi> {
    Json(document())
}

/// Multipart form of `POST /v1/maps/{map}/localize`: a `query` JSON part and either an `image`
/// (heading-up class-index BEV PNG) or a `cloud` point-cloud submap (+ `labels` for KITTI).
#[derive(ToSchema)]
#[allow(dead_code)]
pub struct LocalizeForm {
    /// The heading and options (JSON). `format`, `label_field`, `label_map` apply to a cloud only.
    query: CloudParams,
    /// Heading-up BEV, 8-bit class-index PNG (row 0 = ahead, column 0 = the vehicle's left).
    #[schema(value_type = Option<String>, format = Binary)]
    image: Option<Vec<u8>>,
    /// Point-cloud submap in base_link: PCD, PLY or KITTI `.bin`.
    #[schema(value_type = Option<String>, format = Binary)]
    cloud: Option<Vec<u8>>,
    /// KITTI `.label` file of `cloud`.
    #[schema(value_type = Option<String>, format = Binary)]
    labels: Option<Vec<u8>>,
}

/// Multipart form of `POST /v1/bev`: a point-cloud submap and its heading.
#[derive(ToSchema)]
#[allow(dead_code)]
pub struct BevForm {
    /// The heading and cloud options (JSON).
    query: Option<CloudParams>,
    /// Point-cloud submap in base_link: PCD, PLY or KITTI `.bin`.
    #[schema(value_type = String, format = Binary)]
    cloud: Vec<u8>,
    /// KITTI `.label` file of `cloud`.
    #[schema(value_type = Option<String>, format = Binary)]
    labels: Option<Vec<u8>>,
}

/// Multipart form of `POST /v1/sessions/{id}/queries`: the `queries` JSON part, whose items name
/// their BEV PNG (`bev_part`) or point cloud (`cloud_part`, `labels_part`); every other part is
/// one of those named files.
#[derive(ToSchema)]
#[allow(dead_code)]
pub struct QueryBatchForm {
    queries: super::sessions::QueryBatch,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_request_body_has_an_example() {
        let doc = serde_json::to_value(document()).unwrap();
        let mut bodies = 0;
        for (path, item) in doc["paths"].as_object().unwrap() {
            for (method, op) in item.as_object().unwrap() {
                let Some(content) = op.pointer("/requestBody/content").and_then(Value::as_object) else {
                    continue;
                };
                for (media, c) in content {
                    bodies += 1;
                    assert!(c.get("example").is_some(), "{method} {path} {media} has no example");
                }
            }
        }
        assert!(bodies >= 8, "{bodies}");
    }

    #[test]
    fn conventions_survive_the_round_trip() {
        let mut doc = serde_json::to_value(ApiDoc::openapi()).unwrap();
        apply_conventions(&mut doc);
        let back: utoipa::openapi::OpenApi = serde_json::from_value(doc).unwrap();
        let back = serde_json::to_value(back).unwrap();
        assert_eq!(back["servers"][0]["url"], "/");
        let form = &back["paths"]["/v1/maps/{map}/localize"]["post"]["requestBody"]["content"]
            ["multipart/form-data"];
        assert_eq!(form["encoding"]["query"]["contentType"], "application/json");
        let png = &back["paths"]["/v1/maps/{map}/tiles/{z}/{x}/{y}"]["get"]["responses"]["200"]["content"]
            ["image/png"];
        assert_eq!(png["schema"]["format"], "binary");
        assert_eq!(back["paths"]["/livez"]["get"]["security"], json!([]));
        assert!(back["paths"]["/v1/sessions"]["post"]["responses"]["401"].is_object());
        assert_eq!(back, serde_json::to_value(document()).unwrap());
    }

    #[test]
    fn json_answers_come_first() {
        let doc = document();
        let mut several = 0;
        for (path, item) in &doc.paths.paths {
            let ops = [&item.get, &item.put, &item.post, &item.delete, &item.patch];
            for op in ops.into_iter().flatten() {
                for (status, response) in &op.responses.responses {
                    let utoipa::openapi::RefOr::T(r) = response else { continue };
                    if r.content.len() > 1 && r.content.contains_key("application/json") {
                        several += 1;
                        let first = r.content.keys().next().unwrap();
                        assert_eq!(first, "application/json", "{path} {status}");
                    }
                }
            }
        }
        assert!(several >= 3, "localize, postQueries and the density answer in two media types");
    }
}
