//! Admin routes for API keys (the CLI's `l2rsi key …` does the same against the database).

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, JsonBody};
use super::AppState;
use crate::app::keys::{CreateKey, CreatedKey, KeyInfo};
use axum::extract::State;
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
#[utoipa::path(get, operation_id = "listKeys", path = "/v1/keys", tag = "keys", security(("bearer" = [])),
    responses((status = 200, body = KeyList), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody)))]
pub async fn list(State(s): State<AppState>) -> Result<Json<KeyList>, ApiError> {
    Ok(Json(KeyList { keys: s.list_keys().await? }))
}

/// A new key; its secret is in this answer only.
#[utoipa::path(post, operation_id = "createKey", path = "/v1/keys", tag = "keys", security(("bearer" = [])),
    request_body(content((CreateKey = "application/json", example = json!({"name": "fleet-eu", "scopes": ["query", "read"]})))),
    responses((status = 201, body = CreatedKey, headers(("Location" = String, description = "/v1/keys/{id}"))), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
              (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn create(
    State(s): State<AppState>,
    JsonBody(create): JsonBody<CreateKey>,
) -> Result<Response, ApiError> {
    let created = s.create_key(create).await?;
    let location = format!("/v1/keys/{}", created.key.id);
    Ok((StatusCode::CREATED, [(axum::http::header::LOCATION, location)], Json(created)).into_response())
}

/// Revokes a key at once on every replica (each request reads the key's row). The last active
/// admin key cannot be revoked (409 `last_admin_key`): create another one first.
#[utoipa::path(delete, operation_id = "revokeKey", path = "/v1/keys/{id}", tag = "keys", params(("id" = String, Path)), security(("bearer" = [])),
    responses((status = 204), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody), (status = 404, body = ErrorBody),
              (status = 409, body = ErrorBody)))]
pub async fn revoke(State(s): State<AppState>, ApiPath(id): ApiPath<String>) -> Result<StatusCode, ApiError> {
    s.revoke_key(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}
