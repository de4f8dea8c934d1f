//! Request extraction that answers every refusal in the one JSON error shape: query strings and
//! path segments (axum's own rejections are plain text), bodies by content type (415 for any
//! other), the body limit checked while reading (413) and the part count as the parts are read
//! (413), before any handler sees them.

use super::error::{body_error, body_error_too_large, ApiError};
use super::multipart;
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::query::{Part, Parts};
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts as RequestParts;
use axum::http::{header, HeaderMap};
use serde::de::DeserializeOwned;

/// Bodies of routes that take small JSON documents (sessions, keys): far below the upload limit,
/// so parsing one never costs noticeable CPU on the async runtime.
pub const SMALL_JSON_LIMIT: usize = 1 << 20;

/// `axum::extract::Query` with its rejection as 422 `bad_query_string` in the error shape.
pub struct ApiQuery<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut RequestParts, state: &S) -> Result<Self, Self::Rejection> {
        axum::extract::Query::<T>::from_request_parts(parts, state).await.map(|q| Self(q.0)).map_err(
            |e: QueryRejection| ApiError::new(ErrorKind::Unprocessable, "bad_query_string", e.body_text()),
        )
    }
}

/// `axum::extract::Path` with its rejection in the error shape (400 `bad_path`).
pub struct ApiPath<T>(pub T);

impl<T: DeserializeOwned + Send, S: Send + Sync> FromRequestParts<S> for ApiPath<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut RequestParts, state: &S) -> Result<Self, Self::Rejection> {
        axum::extract::Path::<T>::from_request_parts(parts, state).await.map(|p| Self(p.0)).map_err(
            |e: PathRejection| {
                let kind =
                    if e.status().is_server_error() { ErrorKind::Internal } else { ErrorKind::BadRequest };
                ApiError::new(kind, "bad_path", e.body_text())
            },
        )
    }
}

/// The request's media type, lower-case, without parameters.
pub fn media_type(headers: &HeaderMap) -> String {
    let ct = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    ct.split(';').next().unwrap_or("").trim().to_ascii_lowercase()
}

pub fn unsupported(accepted: &str, got: &str) -> ApiError {
    let got = if got.is_empty() { "no content type".to_string() } else { format!("{got:?}") };
    ApiError::new(
        ErrorKind::UnsupportedMediaType,
        "unsupported_media_type",
        format!("send {accepted}, not {got}"),
    )
}

/// 413 before reading a body whose declared length already exceeds `limit`.
fn refuse_declared_over(headers: &HeaderMap, limit: usize) -> Result<(), ApiError> {
    let declared = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(body_error_too_large());
    }
    Ok(())
}

/// Reads a request body fully, within `limit` bytes (413 as soon as it is exceeded, before
/// reading on when the declared length already exceeds it).
pub async fn body_bytes(req: Request, limit: usize) -> Result<bytes::Bytes, ApiError> {
    refuse_declared_over(req.headers(), limit)?;
    axum::body::to_bytes(req.into_body(), limit).await.map_err(body_error)
}

/// A small JSON body (`application/json` only), parsed.
pub struct JsonBody<T>(pub T);

impl<T: DeserializeOwned> FromRequest<AppState> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, _state: &AppState) -> Result<Self, Self::Rejection> {
        let mt = media_type(req.headers());
        if mt != "application/json" {
            return Err(unsupported("application/json", &mt));
        }
        let body = body_bytes(req, SMALL_JSON_LIMIT).await?;
        Ok(Self(crate::app::query::parse_json(&body)?))
    }
}

/// A body that may be JSON or multipart: the JSON stays bytes (parsed later, off the runtime),
/// the multipart parts are read within the part-count and body limits.
pub enum JsonOrMultipart {
    Json(bytes::Bytes),
    Multipart(Parts),
}

impl FromRequest<AppState> for JsonOrMultipart {
    type Rejection = ApiError;

    async fn from_request(req: Request, s: &AppState) -> Result<Self, Self::Rejection> {
        match media_type(req.headers()).as_str() {
            "application/json" => Ok(Self::Json(body_bytes(req, s.config.server.max_body_bytes).await?)),
            "multipart/form-data" => Ok(Self::Multipart(read_parts(req, s).await?)),
            other => Err(unsupported("application/json or multipart/form-data", other)),
        }
    }
}

/// A multipart body only.
pub struct MultipartBody(pub Parts);

impl FromRequest<AppState> for MultipartBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, s: &AppState) -> Result<Self, Self::Rejection> {
        match media_type(req.headers()).as_str() {
            "multipart/form-data" => Ok(Self(read_parts(req, s).await?)),
            other => Err(unsupported("multipart/form-data", other)),
        }
    }
}

/// A `multer` error of a map import (which streams its raster through `multer`) in the error shape.
pub fn multer_error(e: axum::extract::multipart::MultipartError) -> ApiError {
    if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
        body_error_too_large()
    } else {
        ApiError::new(
            ErrorKind::BadRequest,
            "bad_multipart",
            format!("malformed multipart body: {}", e.body_text()),
        )
    }
}

/// Reads every part of a multipart body, refusing more than `server.max_parts` parts (413)
/// and more than `server.max_body_bytes` in all (413 as soon as the body exceeds it). The parts
/// are slices of the frames the body arrived in (`http/multipart.rs`: no copy of a cloud).
pub async fn read_parts(req: Request, s: &AppState) -> Result<Parts, ApiError> {
    use http_body_util::BodyExt;
    let limit = s.config.server.max_body_bytes;
    refuse_declared_over(req.headers(), limit)?;
    let content_type = req.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    let boundary = multipart::boundary(content_type).map_err(multipart_error)?;
    let mut body = req.into_body();
    let mut frames = multipart::Frames::default();
    while let Some(frame) = body.frame().await {
        let Ok(data) = frame.map_err(body_error)?.into_data() else { continue }; // trailers
        if frames.bytes_pushed() + data.len() > limit {
            return Err(body_error_too_large());
        }
        frames.push(data);
    }
    let parts = frames.parts(&boundary, s.config.server.max_parts).map_err(multipart_error)?;
    Ok(Parts {
        parts: parts
            .into_iter()
            .map(|p| Part { name: p.name, file_name: p.file_name, chunks: p.chunks })
            .collect(),
    })
}

/// A refused multipart body in the error shape: 400 `bad_multipart`, 413 `too_many_parts`.
fn multipart_error(e: multipart::MultipartError) -> ApiError {
    match e {
        multipart::MultipartError::Malformed(what) => {
            ApiError::new(ErrorKind::BadRequest, "bad_multipart", format!("malformed multipart body: {what}"))
        }
        multipart::MultipartError::TooManyParts(max) => ApiError::new(
            ErrorKind::PayloadTooLarge,
            "too_many_parts",
            format!("at most {max} multipart parts per request (server.max_parts)"),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn media_types_ignore_parameters_and_case() {
        let mut h = HeaderMap::new();
        assert_eq!(media_type(&h), "");
        h.insert(header::CONTENT_TYPE, "Multipart/Form-Data; boundary=x".parse().unwrap());
        assert_eq!(media_type(&h), "multipart/form-data");
        h.insert(header::CONTENT_TYPE, "application/json;charset=utf-8".parse().unwrap());
        assert_eq!(media_type(&h), "application/json");
    }
}
