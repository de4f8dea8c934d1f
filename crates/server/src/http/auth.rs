//! Who may call what: the scope each route needs (one table, [`required_access`]), bearer-key
//! authentication and the per-key request rate. Runs as a route layer, so it sees the matched
//! route template.

use super::error::ApiError;
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::keys::AuthFailure;
use crate::auth::{bearer_token, Scope};
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// What a route needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Probes, metrics and the dashboard's static files (which hold no data: a browser cannot
    /// send a bearer header when it navigates, so the page asks for a key and sends it itself).
    Open,
    Scope(Scope),
}

/// The scope of every route. A route missing here needs `admin`, so forgetting one fails
/// closed; a test checks that every route in the OpenAPI document is listed.
pub fn required_access(method: &Method, route: &str) -> Access {
    use Access::Open;
    use Scope::{Admin, Query, Read};
    let scope = Access::Scope;
    // HEAD is answered wherever GET is, with the same scope.
    let method = if method == Method::HEAD { "GET" } else { method.as_str() };
    match (method, route) {
        (_, "/livez" | "/readyz" | "/metrics" | "/" | "/index.html" | "/assets/{*path}") => Open,
        // The document and its viewer hold no data.
        ("GET", "/openapi.json" | "/docs") => Open,
        ("GET", "/v1/version") => scope(Read),
        (
            "GET",
            "/v1/maps" | "/v1/maps/{map}" | "/v1/maps/{map}/tiles" | "/v1/maps/{map}/tiles/{z}/{x}/{y}",
        ) => scope(Read),
        ("GET", "/v1/maps/{map}/submaps" | "/v1/maps/{map}/sessions") => scope(Read),
        ("GET", "/v1/sessions/{id}" | "/v1/sessions/{id}/density") => scope(Read),
        ("GET", "/v1/jobs" | "/v1/jobs/{id}") => scope(Read),
        ("POST", "/v1/maps/{map}/localize" | "/v1/bev" | "/v1/sessions" | "/v1/sessions/{id}/queries") => {
            scope(Query)
        }
        ("DELETE", "/v1/sessions/{id}") => scope(Query),
        ("GET" | "POST", "/v1/keys")
        | ("POST", "/v1/maps")
        | ("DELETE", "/v1/keys/{id}" | "/v1/maps/{map}") => scope(Admin),
        _ => scope(Admin),
    }
}

fn refuse(
    s: &AppState,
    status_kind: ErrorKind,
    code: &'static str,
    reason: &str,
    message: String,
) -> Response {
    s.metrics.auth_failures.with_label_values(&[reason]).inc();
    let mut r = ApiError::new(status_kind, code, message).into_response();
    if status_kind == ErrorKind::Unauthorized {
        r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"l2rsi\""));
    }
    r
}

/// Authenticates the bearer key, checks its scope and its request rate, then runs the route.
pub async fn authorize(State(s): State<AppState>, mut req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().map(|m| m.as_str().to_owned()).unwrap_or_default();
    let Access::Scope(scope) = required_access(req.method(), &route) else {
        return next.run(req).await;
    };
    if !s.config.auth.enabled {
        return next.run(req).await;
    }
    let token = req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(bearer_token);
    let Some(token) = token else {
        return refuse(
            &s,
            ErrorKind::Unauthorized,
            "unauthorized",
            AuthFailure::Missing.as_str(),
            "send an API key as `Authorization: Bearer <key>` (create one with `l2rsi key create`)".into(),
        );
    };
    let principal = match s.authenticate(token).await {
        Err(e) => return ApiError(e).into_response(),
        Ok(Err(failure)) => {
            let message = match failure {
                AuthFailure::Revoked => "this API key was revoked",
                _ => "unknown API key",
            };
            return refuse(&s, ErrorKind::Unauthorized, "unauthorized", failure.as_str(), message.into());
        }
        Ok(Ok(p)) => p,
    };
    if !principal.scopes.contains(&scope) {
        return refuse(
            &s,
            ErrorKind::Forbidden,
            "forbidden",
            "scope",
            format!("{} {route} needs a key with scope `{scope}`", req.method()),
        );
    }
    if let Err(wait) = s.check_rate(&principal.key_id).await {
        s.metrics.rate_limited.inc();
        let secs = wait.as_secs_f64().ceil().max(1.0) as u64;
        let mut r = ApiError::new(
            ErrorKind::TooManyRequests,
            "rate_limited",
            format!("this key exceeds {} requests/s; retry in {secs} s", s.config.auth.requests_per_s),
        )
        .into_response();
        if let Ok(v) = HeaderValue::from_str(&secs.to_string()) {
            r.headers_mut().insert(header::RETRY_AFTER, v);
        }
        return r;
    }
    tracing::Span::current().record("key", principal.key_id.as_str());
    req.extensions_mut().insert(principal);
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_documented_route_has_an_explicit_scope() {
        let doc = super::super::openapi::document();
        let mut seen = 0;
        for (path, item) in &doc.paths.paths {
            for (method, op) in [
                (Method::GET, &item.get),
                (Method::POST, &item.post),
                (Method::DELETE, &item.delete),
                (Method::PUT, &item.put),
                (Method::PATCH, &item.patch),
            ] {
                if op.is_none() {
                    continue;
                }
                seen += 1;
                let access = required_access(&method, path);
                let tag = op.as_ref().and_then(|o| o.tags.as_ref()).and_then(|t| t.first()).cloned();
                match tag.as_deref() {
                    Some("health") | Some("metrics") => assert_eq!(access, Access::Open, "{method} {path}"),
                    Some("keys") => assert_eq!(access, Access::Scope(Scope::Admin), "{method} {path}"),
                    _ if method == Method::GET => {
                        assert_eq!(access, Access::Scope(Scope::Read), "{method} {path}")
                    }
                    // Deleting and importing maps.
                    _ if path == "/v1/maps/{map}" || path == "/v1/maps" => {
                        assert_eq!(access, Access::Scope(Scope::Admin), "{method} {path}")
                    }
                    _ => assert_eq!(access, Access::Scope(Scope::Query), "{method} {path}"),
                }
            }
        }
        assert!(seen >= 18, "only {seen} operations documented");
    }

    #[test]
    fn unknown_routes_need_admin() {
        assert_eq!(required_access(&Method::PUT, "/v1/maps/{map}"), Access::Scope(Scope::Admin));
        assert_eq!(required_access(&Method::GET, "/v1/secret"), Access::Scope(Scope::Admin));
    }
}
