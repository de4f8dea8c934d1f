//! The one JSON error shape and the status code of every error kind.

use crate::app::error::ErrorKind;
use crate::app::AppError;
use axum::http::StatusCode;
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
        ErrorKind::Unprocessable => StatusCode::UNPROCESSABLE_ENTITY,
        ErrorKind::TooManyRequests => StatusCode::TOO_MANY_REQUESTS,
        ErrorKind::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        ErrorKind::Internal => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = status_of(self.0.kind);
        let body =
            ErrorBody { error: ErrorDetail { code: self.0.code.to_string(), message: self.0.message } };
        (status, Json(body)).into_response()
    }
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
