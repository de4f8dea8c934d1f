//! Application errors with a stable machine-readable code; the HTTP layer maps each kind to a
//! status code and the one JSON error shape.

use crate::storage::StorageError;
use l2rsi_core::encoder::EncoderError;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    BadRequest,
    Unauthorized,
    Forbidden,
    NotFound,
    Conflict,
    PayloadTooLarge,
    UnsupportedMediaType,
    NotAcceptable,
    Unprocessable,
    TooManyRequests,
    Unavailable,
    Internal,
}

#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct AppError {
    pub kind: ErrorKind,
    /// Stable snake_case code, e.g. `map_not_found`.
    pub code: &'static str,
    pub message: String,
}

impl AppError {
    pub fn new(kind: ErrorKind, code: &'static str, message: impl Into<String>) -> Self {
        Self { kind, code, message: message.into() }
    }
    pub fn bad_request(code: &'static str, m: impl Into<String>) -> Self {
        Self::new(ErrorKind::BadRequest, code, m)
    }
    pub fn unprocessable(code: &'static str, m: impl Into<String>) -> Self {
        Self::new(ErrorKind::Unprocessable, code, m)
    }
    pub fn not_found(code: &'static str, m: impl Into<String>) -> Self {
        Self::new(ErrorKind::NotFound, code, m)
    }
    pub fn conflict(code: &'static str, m: impl Into<String>) -> Self {
        Self::new(ErrorKind::Conflict, code, m)
    }
    pub fn internal(m: impl Into<String>) -> Self {
        Self::new(ErrorKind::Internal, "internal", m)
    }
    /// Prefixes the message (e.g. with which query of a batch failed); kind and code stay.
    pub fn context(mut self, prefix: impl std::fmt::Display) -> Self {
        self.message = format!("{prefix}: {}", self.message);
        self
    }
    /// 413 with code `payload_too_large`.
    pub fn too_large(m: impl Into<String>) -> Self {
        Self::new(ErrorKind::PayloadTooLarge, "payload_too_large", m)
    }
    /// The compute pool's queue is full: 503, to be retried shortly.
    pub fn overloaded() -> Self {
        Self::new(
            ErrorKind::Unavailable,
            "overloaded",
            "the service is at capacity; retry after the number of seconds in Retry-After",
        )
    }
    /// The database did not answer in time.
    pub fn storage_unavailable() -> Self {
        Self::new(ErrorKind::Unavailable, "storage_unavailable", "the database is unavailable")
    }
}

impl From<StorageError> for AppError {
    fn from(e: StorageError) -> Self {
        match e {
            StorageError::NotFound(m) => Self::not_found("not_found", m),
            StorageError::Conflict(m) => Self::conflict("conflict", m),
            StorageError::Busy(m) => Self::new(ErrorKind::Unavailable, "session_busy", m),
            other => {
                tracing::error!(error = %other, "storage failure");
                Self::storage_unavailable()
            }
        }
    }
}

impl From<l2rsi_core::geo::HeadingError> for AppError {
    fn from(e: l2rsi_core::geo::HeadingError) -> Self {
        Self::unprocessable(e.code(), e.to_string())
    }
}

impl From<l2rsi_core::map::NotRefinable> for AppError {
    fn from(e: l2rsi_core::map::NotRefinable) -> Self {
        Self::internal(e.to_string())
    }
}

impl From<EncoderError> for AppError {
    fn from(e: EncoderError) -> Self {
        match e {
            EncoderError::InputSize { .. } => Self::unprocessable("image_size", e.to_string()),
            other => {
                tracing::error!(error = %other, "encoder failure");
                Self::internal("the encoder failed")
            }
        }
    }
}
