//! The HTTP API (axum). Handlers are thin: they parse and validate the request, call the
//! application layer, and shape the answer. Every error leaves as
//! `{"error": {"code": "...", "message": "..."}}` with the matching status.

pub mod auth;
pub mod conventions;
pub mod dashboard;
pub mod error;
pub mod extract;
pub mod geojson;
pub mod jobs;
pub mod keys;
pub mod maps;
pub mod metrics;
pub mod multipart;
pub mod openapi;
pub mod server;
pub mod sessions;

use crate::app::Service;
use axum::extract::DefaultBodyLimit;
use axum::handler::Handler;
use axum::middleware::from_fn_with_state;
use axum::routing::{delete, get, post};
use axum::Router;
use std::sync::Arc;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};

pub use error::ApiError;

pub type AppState = Arc<Service>;

/// The whole router, with body limits, request ids and tracing.
pub fn router(service: Arc<Service>) -> Router {
    let max_body = service.config.server.max_body_bytes;
    // The raster plus its small parts and the multipart framing.
    let import_body_limit =
        usize::try_from(service.config.import.max_upload_bytes).unwrap_or(usize::MAX).saturating_add(1 << 20);
    let header = axum::http::HeaderName::from_static("x-request-id");
    let cors = conventions::cors(&service.config.server.cors_allowed_origins);
    let router = Router::new()
        .route("/", get(dashboard::index))
        .route("/index.html", get(dashboard::index))
        .route("/assets/{*path}", get(dashboard::assets))
        .route("/livez", get(maps::livez))
        .route("/readyz", get(maps::readyz))
        .route("/metrics", get(metrics::metrics))
        .route("/openapi.json", get(openapi::serve_json))
        .route("/docs", get(dashboard::docs))
        .route("/v1/version", get(maps::version))
        .route("/v1/keys", get(keys::list).post(keys::create))
        .route("/v1/keys/{id}", delete(keys::revoke))
        .route(
            "/v1/maps",
            // An import streams to disk: its own body limit, none of the in-memory ones.
            get(maps::list_maps).post(jobs::import_map.layer(DefaultBodyLimit::max(import_body_limit))),
        )
        .route("/v1/jobs", get(jobs::list_jobs))
        .route("/v1/jobs/{id}", get(jobs::get_job))
        .route("/v1/maps/{map}", get(maps::get_map).delete(maps::delete_map))
        .route("/v1/maps/{map}/localize", post(maps::localize))
        .route("/v1/maps/{map}/tiles", get(dashboard::tile_meta))
        .route("/v1/maps/{map}/tiles/{z}/{x}/{y}", get(dashboard::tile))
        .route("/v1/maps/{map}/submaps", get(dashboard::submaps))
        .route("/v1/maps/{map}/sessions", get(sessions::list_for_map))
        .route("/v1/bev", post(maps::render_bev))
        .route("/v1/sessions", post(sessions::create))
        .route("/v1/sessions/{id}", get(sessions::info).delete(sessions::delete))
        .route("/v1/sessions/{id}/queries", post(sessions::post_queries))
        .route("/v1/sessions/{id}/density", get(sessions::density))
        // Route layers see the matched template; the first added runs last.
        .route_layer(axum::middleware::from_fn(conventions::negotiate))
        .route_layer(from_fn_with_state(service.clone(), request_timeout))
        .route_layer(from_fn_with_state(service.clone(), body_budget))
        .route_layer(from_fn_with_state(service.clone(), auth::authorize))
        .route_layer(from_fn_with_state(service.clone(), metrics::record))
        .fallback(error::not_found_fallback)
        .method_not_allowed_fallback(error::method_not_allowed)
        .layer(DefaultBodyLimit::max(max_body))
        // gzip or brotli by Accept-Encoding (PNGs and tiny bodies stay as they are).
        .layer(CompressionLayer::new())
        // A panicking handler answers a JSON 500 (logged in the request's span) instead of an
        // empty reply.
        .layer(CatchPanicLayer::custom({
            let s = service.clone();
            move |panic| error::panic_response(&s, panic)
        }))
        // One info line per request (status, latency) inside a span with its request id and key id.
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &axum::http::Request<_>| {
                    let id = req.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("-");
                    let trace = conventions::trace_id(req.headers()).unwrap_or_default();
                    tracing::info_span!("request", method = %req.method(), uri = %req.uri().path(),
                        request_id = %id, trace_id = %trace, key = tracing::field::Empty)
                })
                .on_response(DefaultOnResponse::new().level(tracing::Level::INFO)),
        )
        .layer(PropagateRequestIdLayer::new(header.clone()))
        .layer(SetRequestIdLayer::new(header, MakeRequestUuid))
        .with_state(service);
    // CORS outermost, so that preflights are answered before authentication.
    match cors {
        Some(cors) => router.layer(cors),
        None => router,
    }
}

/// Serves until ctrl-c / SIGTERM, then drains for the configured grace period.
pub async fn serve(listener: tokio::net::TcpListener, service: Arc<Service>) -> std::io::Result<()> {
    crate::app::background::start(service.clone()).await;
    let limits = server::ConnectionLimits::from_config(&service.config.server);
    let app = router(service);
    server::serve(listener, app, limits, shutdown_signal()).await
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
    tracing::info!("shutting down");
}

/// Answers 503 `request_timeout` when the route has not answered within
/// `server.request_timeout_s` (its work on the compute pool still finishes, holding its place
/// there, so the pool's bound stays true).
async fn request_timeout(
    axum::extract::State(s): axum::extract::State<AppState>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    let limit_s =
        if is_import(&req) { s.config.import.upload_timeout_s } else { s.config.server.request_timeout_s };
    let limit_s = limit_s.max(1);
    match tokio::time::timeout(std::time::Duration::from_secs(limit_s), next.run(req)).await {
        Ok(response) => response,
        Err(_) => error::timeout_error(limit_s).into_response(),
    }
}

/// Holds a request's share of `server.max_inflight_body_bytes` while it runs (by its declared
/// length, or the whole body limit when chunked); 503 `overloaded` when the budget is spent, so
/// concurrent uploads cannot exhaust memory.
async fn body_budget(
    axum::extract::State(s): axum::extract::State<AppState>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    use axum::http::header;
    use axum::response::IntoResponse;
    if is_import(&req) {
        // Streamed to disk within import.max_upload_bytes; it holds no body in memory.
        return next.run(req).await;
    }
    let headers = req.headers();
    let declared = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    let chunked = headers.contains_key(header::TRANSFER_ENCODING);
    let bytes = match (declared, chunked) {
        (_, true) => s.config.server.max_body_bytes as u64,
        (Some(n), false) => n.min(s.config.server.max_body_bytes as u64 + 1),
        (None, false) => 0,
    };
    if bytes == 0 {
        return next.run(req).await;
    }
    let total = s.config.server.max_inflight_body_bytes / crate::app::BODY_UNIT;
    let units = bytes.div_ceil(crate::app::BODY_UNIT).clamp(1, total.max(1)) as u32;
    match s.body_budget.clone().try_acquire_many_owned(units) {
        Ok(_held) => next.run(req).await,
        Err(_) => {
            s.metrics.body_budget_shed.inc();
            // Refused before its body is read: the connection cannot carry another request.
            let mut response = ApiError(crate::app::AppError::overloaded()).into_response();
            error::close_connection(&mut response);
            response
        }
    }
}

/// `POST /v1/maps`: a map import, whose upload streams to disk.
fn is_import(req: &axum::extract::Request) -> bool {
    req.method() == axum::http::Method::POST
        && req.extensions().get::<axum::extract::MatchedPath>().is_some_and(|p| p.as_str() == "/v1/maps")
}
