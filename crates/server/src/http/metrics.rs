//! `/metrics` (Prometheus text format) and the layer that counts and times every request by
//! its route template.

use super::AppState;
use axum::extract::{MatchedPath, Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::time::Instant;

/// Records method, route template and status of each routed request (404s of unknown paths
/// are counted by the fallback under the route `unmatched`, so raw paths never become labels).
pub async fn record(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_owned())
        .unwrap_or_else(|| "unmatched".to_owned());
    let method = req.method().as_str().to_owned();
    let t = Instant::now();
    let response = next.run(req).await;
    let m = &s.metrics;
    m.http_duration.with_label_values(&[&method, &route]).observe(t.elapsed().as_secs_f64());
    m.http_requests.with_label_values(&[&method, &route, response.status().as_str()]).inc();
    response
}

/// Prometheus metrics: request counts and latencies, stage latencies, active sessions and
/// submaps per map (read from the database at scrape time, so every replica reports the same),
/// build info.
#[utoipa::path(get, operation_id = "getMetrics", path = "/metrics", tag = "metrics",
    responses((status = 200, content_type = "text/plain", body = String)))]
pub async fn metrics(State(s): State<AppState>) -> Response {
    s.refresh_gauges().await;
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], s.metrics.render()).into_response()
}
