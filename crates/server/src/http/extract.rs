//! Request extraction that answers every refusal in the one JSON error shape: query strings and
//! path segments (axum's own rejections are plain text), bodies by content type (415 for any
//! other), body and multipart limits checked while reading (413), never after.

use super::error::{body_error, body_error_too_large, ApiError};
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

/// Reads a request body fully, within `limit` bytes (413 as soon as it is exceeded, before
/// reading on when the declared length already exceeds it).
pub async fn body_bytes(req: Request, limit: usize) -> Result<bytes::Bytes, ApiError> {
    let declared =
        req.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(body_error_too_large());
    }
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

pub fn multipart_error(e: axum::extract::multipart::MultipartError) -> ApiError {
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
/// as soon as one too many starts, and more than `server.max_body_bytes` in all.
pub async fn read_parts(req: Request, s: &AppState) -> Result<Parts, ApiError> {
    let declared =
        req.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    if declared.is_some_and(|n| n > s.config.server.max_body_bytes as u64) {
        return Err(body_error_too_large());
    }
    let mut mp = axum::extract::Multipart::from_request(req, s).await.map_err(|e| {
        ApiError::new(
            ErrorKind::BadRequest,
            "bad_multipart",
            format!("malformed multipart body: {}", e.body_text()),
        )
    })?;
    let max_parts = s.config.server.max_parts;
    let mut parts = Vec::new();
    while let Some(field) = mp.next_field().await.map_err(multipart_error)? {
        if parts.len() == max_parts {
            return Err(ApiError::new(
                ErrorKind::PayloadTooLarge,
                "too_many_parts",
                format!("at most {max_parts} multipart parts per request (server.max_parts)"),
            ));
        }
        let name = field.name().unwrap_or("").to_string();
        let file_name = field.file_name().map(str::to_string);
        let chunks = field_chunks(field).await?;
        parts.push(Part { name, file_name, chunks });
    }
    Ok(Parts { parts })
}

/// A part's chunks as they arrive, kept as they are: no copy (`Field::bytes` grows one buffer as
/// the chunks come, which copied a multi-megabyte cloud several times over; joining them once
/// still copied it once). Whoever needs one buffer asks [`Part::bytes`].
async fn field_chunks(mut field: axum::extract::multipart::Field<'_>) -> Result<Vec<bytes::Bytes>, ApiError> {
    let mut chunks = ChunkList::default();
    while let Some(chunk) = field.chunk().await.map_err(multipart_error)? {
        chunks.push(chunk);
    }
    Ok(chunks.finish())
}

/// Chunks under this size are gathered into one buffer as they arrive.
const SMALL_CHUNK: usize = 4096;

/// A part's chunks: large ones kept as they came, small ones gathered into buffers of at least
/// [`SMALL_CHUNK`] bytes (each of their bytes copied once), so a body trickled in tiny segments
/// costs a bounded number of `Bytes`, not one per segment.
#[derive(Default)]
struct ChunkList {
    chunks: Vec<bytes::Bytes>,
    small: bytes::BytesMut,
}

impl ChunkList {
    fn push(&mut self, chunk: bytes::Bytes) {
        if chunk.len() >= SMALL_CHUNK {
            self.flush_small();
            self.chunks.push(chunk);
            return;
        }
        self.small.extend_from_slice(&chunk);
        if self.small.len() >= SMALL_CHUNK {
            self.flush_small();
        }
    }

    fn flush_small(&mut self) {
        if !self.small.is_empty() {
            self.chunks.push(self.small.split().freeze());
        }
    }

    fn finish(mut self) -> Vec<bytes::Bytes> {
        self.flush_small();
        self.chunks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_chunks_are_gathered_and_large_ones_kept() {
        let bytes: Vec<u8> = (0..100_000u32).map(|i| (i % 251) as u8).collect();
        // 100,000 one-byte chunks: at most one `Bytes` per 4 KiB, the same bytes in order.
        let mut list = ChunkList::default();
        for b in &bytes {
            list.push(bytes::Bytes::copy_from_slice(std::slice::from_ref(b)));
        }
        let chunks = list.finish();
        assert!(chunks.len() <= bytes.len() / SMALL_CHUNK + 1, "{} chunks", chunks.len());
        assert_eq!(chunks.concat(), bytes);
        // Large chunks are the very buffers that came (no copy); small ones between them keep
        // their place.
        let (big1, big2) =
            (bytes::Bytes::from(bytes[..50_000].to_vec()), bytes::Bytes::from(bytes[50_010..].to_vec()));
        let mut list = ChunkList::default();
        list.push(big1.clone());
        for k in 50_000..50_010 {
            list.push(bytes::Bytes::copy_from_slice(&bytes[k..k + 1]));
        }
        list.push(big2.clone());
        let chunks = list.finish();
        assert_eq!(chunks.len(), 3);
        assert_eq!((chunks[0].as_ptr(), chunks[2].as_ptr()), (big1.as_ptr(), big2.as_ptr()));
        assert_eq!(chunks.concat(), bytes);
        assert!(ChunkList::default().finish().is_empty());
    }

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
