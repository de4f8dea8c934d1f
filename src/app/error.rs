//! Application errors with a stable machine-readable code; the HTTP layer maps each kind to a
//! status code and the one JSON error shape.

use crate::encoder::EncoderError;
use crate::storage::StorageError;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    BadRequest,
    Unauthorized,
    Forbidden,
    NotFound,
    Conflict,
    PayloadTooLarge,
    UnsupportedMediaType,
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
}

impl From<StorageError> for AppError {
    fn from(e: StorageError) -> Self {
        match e {
            StorageError::NotFound(m) => Self::not_found("not_found", m),
            StorageError::Conflict(m) => Self::conflict("conflict", m),
            other => {
                tracing::error!(error = %other, "storage failure");
                Self::new(ErrorKind::Unavailable, "storage_unavailable", "the database is unavailable")
            }
        }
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
