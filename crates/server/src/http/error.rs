//! The one JSON error shape and the status code of every error kind.

use crate::app::error::ErrorKind;
use crate::app::AppError;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code, e.g. `map_not_found`.
    pub code: String,
    /// What went wrong, for a person.
    pub message: String,
}

#[derive(Debug)]
pub struct ApiError(pub AppError);

impl From<AppError> for ApiError {
    fn from(e: AppError) -> Self {
        Self(e)
    }
}

impl ApiError {
    pub fn new(kind: ErrorKind, code: &'static str, message: impl Into<String>) -> Self {
        Self(AppError::new(kind, code, message))
    }

    /// Prefixes the message (e.g. with which query of a batch failed); kind and code stay.
    pub fn context(mut self, prefix: impl std::fmt::Display) -> Self {
        self.0.message = format!("{prefix}: {}", self.0.message);
        self
    }
}

pub fn status_of(kind: ErrorKind) -> StatusCode {
    match kind {
        ErrorKind::BadRequest => StatusCode::BAD_REQUEST,
        ErrorKind::Unauthorized => StatusCode::UNAUTHORIZED,
        ErrorKind::Forbidden => StatusCode::FORBIDDEN,
        ErrorKind::NotFound => StatusCode::NOT_FOUND,
        ErrorKind::Conflict => StatusCode::CONFLICT,
        ErrorKind::PayloadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
        ErrorKind::UnsupportedMediaType => StatusCode::UNSUPPORTED_MEDIA_TYPE,
        ErrorKind::NotAcceptable => StatusCode::NOT_ACCEPTABLE,
        ErrorKind::Unprocessable => StatusCode::UNPROCESSABLE_ENTITY,
        ErrorKind::TooManyRequests => StatusCode::TOO_MANY_REQUESTS,
        ErrorKind::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        ErrorKind::Internal => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

/// Seconds a client should wait before retrying a 503 (overload, storage outage, timeout).
const RETRY_AFTER_S: &str = "1";

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = status_of(self.0.kind);
        let message = if self.0.kind == ErrorKind::Internal {
            // What failed inside is for the log (which carries the request id), not the client.
            tracing::error!(code = self.0.code, error = %self.0.message, "internal error");
            "internal error; the server log has the details under this request's x-request-id".to_string()
        } else {
            self.0.message
        };
        let body = ErrorBody { error: ErrorDetail { code: self.0.code.to_string(), message } };
        let mut response = (status, Json(body)).into_response();
        if status == StatusCode::SERVICE_UNAVAILABLE {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from_static(RETRY_AFTER_S));
        }
        if status == StatusCode::PAYLOAD_TOO_LARGE {
            close_connection(&mut response);
        }
        response
    }
}

/// Marks an answer given before its request's body was read to the end: the connection is
/// closed after it, so that no client sends its next request on a connection whose unread body
/// the server throws away (a pooled client would otherwise see a reset on its next request).
pub fn close_connection(response: &mut Response) {
    response.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
}

/// A handler that panicked: a JSON 500, logged (inside the request's span, so with its id).
pub fn panic_response(s: &super::AppState, panic: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let what = panic
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| panic.downcast_ref::<&str>().copied())
        .unwrap_or("a panic without a message");
    tracing::error!(panic = what, "request handler panicked");
    s.metrics.panics.inc();
    ApiError::new(ErrorKind::Internal, "internal", what.to_string()).into_response()
}

/// A request that was not answered within `server.request_timeout_s`: 503 `request_timeout`.
pub fn timeout_error(limit_s: u64) -> ApiError {
    ApiError::new(
        ErrorKind::Unavailable,
        "request_timeout",
        format!("the request was not answered within {limit_s} s (server.request_timeout_s); retry it"),
    )
}

/// Unknown paths: 404, counted in the metrics under the route `unmatched` (route layers, which
/// count everything else, do not run for them).
pub async fn not_found_fallback(
    axum::extract::State(s): axum::extract::State<super::AppState>,
    method: axum::http::Method,
) -> ApiError {
    s.metrics.http_requests.with_label_values(&[method.as_str(), "unmatched", "404"]).inc();
    ApiError::new(ErrorKind::NotFound, "route_not_found", "no such route")
}

pub async fn method_not_allowed() -> Response {
    let body = ErrorBody {
        error: ErrorDetail {
            code: "method_not_allowed".into(),
            message: "method not allowed on this route".into(),
        },
    };
    (StatusCode::METHOD_NOT_ALLOWED, Json(body)).into_response()
}

/// Maps a body-read failure (too large, aborted) to the error shape.
pub fn body_error(e: axum::Error) -> ApiError {
    let text = e.to_string();
    let too_large =
        std::error::Error::source(&e).map(|s| s.to_string().contains("length limit")).unwrap_or(false)
            || text.contains("length limit");
    if too_large {
        ApiError::new(
            ErrorKind::PayloadTooLarge,
            "payload_too_large",
            "the request body exceeds the size limit",
        )
    } else {
        ApiError::new(ErrorKind::BadRequest, "bad_body", format!("cannot read the request body: {text}"))
    }
}

pub fn body_error_too_large() -> ApiError {
    ApiError::new(ErrorKind::PayloadTooLarge, "payload_too_large", "the request body exceeds the size limit")
}
