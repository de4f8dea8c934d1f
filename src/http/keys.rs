//! Admin routes for API keys (the CLI's `l2rsi key …` does the same against the database).

use super::error::{ApiError, ErrorBody};
use super::maps::{body_bytes, parse_json};
use super::AppState;
use crate::app::keys::{CreateKey, CreatedKey, KeyInfo};
use axum::extract::{Path, Request, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

#[derive(Debug, Serialize, ToSchema)]
pub struct KeyList {
    pub keys: Vec<KeyInfo>,
}

/// Every key, revoked ones included (never a secret).
#[utoipa::path(get, path = "/v1/keys", tag = "keys", security(("bearer" = [])),
    responses((status = 200, body = KeyList), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody)))]
pub async fn list(State(s): State<AppState>) -> Result<Json<KeyList>, ApiError> {
    Ok(Json(KeyList { keys: s.list_keys().await? }))
}

/// A new key; its secret is in this answer only.
#[utoipa::path(post, path = "/v1/keys", tag = "keys", request_body = CreateKey, security(("bearer" = [])),
    responses((status = 201, body = CreatedKey), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
              (status = 422, body = ErrorBody)))]
pub async fn create(State(s): State<AppState>, req: Request) -> Result<Response, ApiError> {
    let body = body_bytes(req, s.config.server.max_body_bytes).await?;
    let create: CreateKey = parse_json(&body)?;
    Ok((StatusCode::CREATED, Json(s.create_key(create).await?)).into_response())
}

/// Revokes a key at once on every replica (each request reads the key's row).
#[utoipa::path(delete, path = "/v1/keys/{id}", tag = "keys", params(("id" = String, Path)), security(("bearer" = [])),
    responses((status = 204), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn revoke(State(s): State<AppState>, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    s.revoke_key(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}
