//! HTTP conventions shared by every route: content negotiation (406 when the `Accept` header
//! allows nothing a route produces), entity tags (`ETag` / `If-None-Match` → 304), W3C
//! `traceparent` for the request span, CORS from the configuration.

use super::error::ApiError;
use crate::app::error::ErrorKind;
use axum::extract::{MatchedPath, Request};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// The media types a route answers with (its errors are always JSON).
pub fn produces(method: &Method, route: &str) -> &'static [&'static str] {
    match (method.as_str(), route) {
        (_, "/metrics") => &["text/plain"],
        (_, "/" | "/index.html" | "/docs" | "/assets/{*path}") => &["*/*"],
        (_, "/v1/maps/{map}/tiles/{z}/{x}/{y}") => &["image/png"],
        ("POST", "/v1/bev") => &["image/png"],
        (_, "/v1/sessions/{id}/density") => &["application/json", "image/png"],
        ("POST", "/v1/maps/{map}/localize" | "/v1/sessions/{id}/queries") => {
            &["application/json", "application/geo+json"]
        }
        ("GET", "/v1/sessions/{id}") => &["application/json", "application/geo+json"],
        _ => &["application/json"],
    }
}

/// Whether an `Accept` header value allows `media` (`type/subtype`), honouring `*/*`, `type/*`
/// and `q=0` (refused).
pub fn accepts(accept: &str, media: &str) -> bool {
    let (ty, _) = media.split_once('/').unwrap_or((media, ""));
    accept.split(',').any(|range| {
        let mut parts = range.split(';');
        let r = parts.next().unwrap_or("").trim().to_ascii_lowercase();
        let refused = parts.any(|p| {
            let p = p.trim();
            p.strip_prefix("q=").and_then(|q| q.trim().parse::<f32>().ok()).is_some_and(|q| q <= 0.0)
        });
        !refused && (r == "*/*" || r == media || r.strip_suffix("/*").is_some_and(|t| t == ty))
    })
}

/// 406 when the client's `Accept` allows none of the route's media types.
pub async fn negotiate(req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().map(|m| m.as_str().to_owned()).unwrap_or_default();
    let offered = produces(req.method(), &route);
    let accept = req.headers().get(header::ACCEPT).and_then(|v| v.to_str().ok()).map(str::to_owned);
    if let Some(accept) = accept.filter(|a| !a.trim().is_empty()) {
        if !offered.contains(&"*/*") && !offered.iter().any(|m| accepts(&accept, m)) {
            return ApiError::new(
                ErrorKind::NotAcceptable,
                "not_acceptable",
                format!("this route answers {}; the Accept header allows none of them", offered.join(" or ")),
            )
            .into_response();
        }
    }
    next.run(req).await
}

/// A strong entity tag from parts that change whenever the resource does.
pub fn etag(parts: &[&str]) -> HeaderValue {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for p in parts {
        h.update(p.as_bytes());
        h.update([0]);
    }
    let digest = hex::encode(&h.finalize()[..12]);
    HeaderValue::from_str(&format!("\"{digest}\"")).unwrap_or_else(|_| HeaderValue::from_static("\"0\""))
}

/// `304 Not Modified` when `If-None-Match` names `tag` (or `*`).
pub fn not_modified(headers: &HeaderMap, tag: &HeaderValue) -> Option<Response> {
    let inm = headers.get(header::IF_NONE_MATCH)?.to_str().ok()?;
    let tag = tag.to_str().ok()?;
    let hit =
        inm.split(',').map(str::trim).any(|t| t == "*" || t == tag || t.strip_prefix("W/") == Some(tag));
    hit.then(|| (StatusCode::NOT_MODIFIED, [(header::ETAG, tag.to_string())]).into_response())
}

/// The trace id of a W3C `traceparent` header (`00-<32 hex>-<16 hex>-<2 hex>`), if well-formed.
pub fn trace_id(headers: &HeaderMap) -> Option<String> {
    let v = headers.get("traceparent")?.to_str().ok()?;
    let parts: Vec<&str> = v.trim().split('-').collect();
    let hex = |s: &str, n: usize| s.len() == n && s.bytes().all(|b| b.is_ascii_hexdigit());
    let ok = parts.len() >= 4
        && hex(parts[0], 2)
        && parts[0] != "ff"
        && hex(parts[1], 32)
        && parts[1].bytes().any(|b| b != b'0')
        && hex(parts[2], 16)
        && hex(parts[3], 2);
    ok.then(|| parts[1].to_ascii_lowercase())
}

/// CORS for the configured origins (none: no CORS headers, browsers on other origins are refused).
pub fn cors(origins: &[String]) -> Option<tower_http::cors::CorsLayer> {
    use tower_http::cors::{AllowOrigin, CorsLayer};
    if origins.is_empty() {
        return None;
    }
    let any = origins.iter().any(|o| o == "*");
    let allow = if any {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::HEAD, Method::POST, Method::DELETE])
            .allow_headers([
                header::AUTHORIZATION,
                header::CONTENT_TYPE,
                header::ACCEPT,
                header::IF_NONE_MATCH,
            ])
            .expose_headers([
                header::LOCATION,
                header::ETAG,
                header::RETRY_AFTER,
                header::HeaderName::from_static("x-request-id"),
            ])
            .max_age(std::time::Duration::from_secs(600)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accept_ranges() {
        assert!(accepts("application/json", "application/json"));
        assert!(accepts("text/html, */*;q=0.8", "application/json"));
        assert!(accepts("application/*", "application/geo+json"));
        assert!(!accepts("text/html", "application/json"));
        assert!(!accepts("application/json;q=0", "application/json"));
        assert!(accepts("image/png, application/json; q=0.5", "application/json"));
    }

    #[test]
    fn traceparent_is_parsed_strictly() {
        let mut h = HeaderMap::new();
        h.insert("traceparent", "00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01".parse().unwrap());
        assert_eq!(trace_id(&h).as_deref(), Some("4bf92f3577b34da6a3ce929d0e0e4736"));
        h.insert("traceparent", "00-00000000000000000000000000000000-00f067aa0ba902b7-01".parse().unwrap());
        assert_eq!(trace_id(&h), None);
        h.insert("traceparent", "garbage".parse().unwrap());
        assert_eq!(trace_id(&h), None);
    }

    #[test]
    fn etags_match_if_none_match() {
        let tag = etag(&["map", "import-1"]);
        assert_ne!(tag, etag(&["map", "import-2"]));
        let mut h = HeaderMap::new();
        h.insert(header::IF_NONE_MATCH, tag.clone());
        assert_eq!(not_modified(&h, &tag).unwrap().status(), StatusCode::NOT_MODIFIED);
        h.insert(header::IF_NONE_MATCH, "\"other\"".parse().unwrap());
        assert!(not_modified(&h, &tag).is_none());
    }
}
