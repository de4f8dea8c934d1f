//! API keys: created, listed and revoked here (by the CLI and the admin routes), checked on
//! every request by [`Service::authenticate`]. A check reads the database, or the replica's
//! [`super::key_cache::KeyCache`], which every committed change to a key empties: as PostgreSQL
//! notifies it, so a key revoked anywhere is refused by every replica at once; on SQLite when the
//! server next polls the change counter (250 ms; its own revocations at once).

use super::{AppError, Service};
use crate::auth::{self, Scope};
use crate::storage::{now_ms, ApiKeyRecord, RevokeOutcome, Store};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A key as listed: never its secret.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct KeyInfo {
    pub id: String,
    pub name: String,
    pub scopes: Vec<Scope>,
    pub created_at_ms: i64,
    pub revoked_at_ms: Option<i64>,
}

/// Body of `POST /v1/keys`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateKey {
    /// Who or what uses the key, e.g. `fleet-backend-eu`.
    pub name: String,
    pub scopes: Vec<Scope>,
}

/// A new key: the secret appears here once and is stored only as its SHA-256.
#[derive(Debug, Serialize, ToSchema)]
pub struct CreatedKey {
    pub key: KeyInfo,
    /// Send as `Authorization: Bearer <secret>`.
    pub secret: String,
}

/// The caller of an authenticated request.
#[derive(Debug, Clone)]
pub struct Principal {
    pub key_id: String,
    pub scopes: Vec<Scope>,
}

/// Why a request is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthFailure {
    Missing,
    Unknown,
    Revoked,
}

impl AuthFailure {
    pub fn as_str(self) -> &'static str {
        match self {
            AuthFailure::Missing => "missing",
            AuthFailure::Unknown => "unknown",
            AuthFailure::Revoked => "revoked",
        }
    }
}

fn key_info(r: &ApiKeyRecord) -> Result<KeyInfo, AppError> {
    Ok(KeyInfo {
        id: r.id.clone(),
        name: r.name.clone(),
        scopes: auth::parse_scopes(&r.scopes)
            .map_err(|e| AppError::internal(format!("stored scopes of key {}: {e}", r.id)))?,
        created_at_ms: r.created_at_ms,
        revoked_at_ms: r.revoked_at_ms,
    })
}

/// Token buckets per key id in this process. With sessions on Redis the buckets live there
/// instead (shared by every replica) and this one serves only while Redis does not answer.
pub type KeyRateLimiter = governor::DefaultKeyedRateLimiter<String>;

pub fn rate_limiter(config: &crate::config::AuthConfig) -> Option<KeyRateLimiter> {
    let rate = std::num::NonZeroU32::new(config.requests_per_s)?;
    let burst = std::num::NonZeroU32::new(config.burst).unwrap_or(rate);
    Some(governor::RateLimiter::keyed(governor::Quota::per_second(rate).allow_burst(burst)))
}

impl Service {
    /// `Err(wait)` when the key has used its requests; `wait` is until the next one is allowed.
    /// One bucket per key for all replicas when Redis is configured (one GCRA script per
    /// request); per process otherwise.
    pub async fn check_rate(&self, key_id: &str) -> Result<(), std::time::Duration> {
        use governor::clock::Clock;
        let Some(limiter) = &self.rate_limiter else { return Ok(()) };
        if let Some(redis) = &self.shared_rate {
            let auth = &self.config.auth;
            let interval = std::time::Duration::from_secs(1) / auth.requests_per_s.max(1);
            let burst = if auth.burst == 0 { auth.requests_per_s } else { auth.burst };
            match redis.rate_check(key_id, interval, burst).await {
                Ok(None) => return Ok(()),
                Ok(Some(wait)) => return Err(wait),
                Err(e) => {
                    tracing::warn!(error = %e, "shared rate limit unavailable; limiting in this process")
                }
            }
        }
        limiter
            .check_key(&key_id.to_string())
            .map_err(|not_until| not_until.wait_time_from(governor::clock::DefaultClock::default().now()))
    }

    pub async fn create_key(&self, req: CreateKey) -> Result<CreatedKey, AppError> {
        create_key(self.store.as_ref(), req).await
    }

    pub async fn list_keys(&self) -> Result<Vec<KeyInfo>, AppError> {
        list_keys(self.store.as_ref()).await
    }

    pub async fn revoke_key(&self, id: &str) -> Result<(), AppError> {
        let revoked = revoke_key(self.store.as_ref(), id).await;
        // This replica need not wait for the notification of its own change.
        self.key_cache.invalidate();
        revoked
    }

    /// The key behind a bearer secret, if it exists and is not revoked.
    pub async fn authenticate(&self, secret: &str) -> Result<Result<Principal, AuthFailure>, AppError> {
        if !secret.starts_with(auth::SECRET_PREFIX) {
            return Ok(Err(AuthFailure::Unknown));
        }
        let hash = auth::hash_secret(secret);
        let record = match self.key_cache.get(&hash) {
            Some(record) => {
                self.metrics.key_checks_cached.inc();
                record
            }
            None => {
                let read_at = self.key_cache.generation();
                let found = self.store.key_by_hash(&hash).await?;
                self.metrics.key_checks_read.inc();
                let Some(record) = found else { return Ok(Err(AuthFailure::Unknown)) };
                self.key_cache.put(&hash, record.clone(), read_at);
                record
            }
        };
        if record.revoked_at_ms.is_some() {
            return Ok(Err(AuthFailure::Revoked));
        }
        let scopes = auth::parse_scopes(&record.scopes)
            .map_err(|e| AppError::internal(format!("stored scopes of key {}: {e}", record.id)))?;
        Ok(Ok(Principal { key_id: record.id, scopes }))
    }
}

pub async fn create_key(store: &dyn Store, req: CreateKey) -> Result<CreatedKey, AppError> {
    let name = req.name.trim();
    if name.is_empty() || name.len() > 128 {
        return Err(AppError::unprocessable("bad_key_name", "a key name must be 1–128 characters"));
    }
    let scopes = auth::normalize_scopes(req.scopes).map_err(|e| AppError::unprocessable("bad_scopes", e))?;
    let (id, secret) = auth::generate_key();
    let record = ApiKeyRecord {
        id,
        name: name.to_string(),
        scopes: auth::format_scopes(&scopes),
        secret_sha256: auth::hash_secret(&secret),
        created_at_ms: now_ms(),
        revoked_at_ms: None,
    };
    store.create_key(&record).await?;
    tracing::info!(key = %record.id, scopes = %record.scopes, "API key created");
    Ok(CreatedKey { key: key_info(&record)?, secret })
}

pub async fn list_keys(store: &dyn Store) -> Result<Vec<KeyInfo>, AppError> {
    store.list_keys().await?.iter().map(key_info).collect()
}

/// Revokes a key; revoking a revoked key again is not an error. The last active admin key is
/// kept (409 `last_admin_key`), so the service can always be administered over HTTP; a key may
/// revoke itself only while another admin key remains.
pub async fn revoke_key(store: &dyn Store, id: &str) -> Result<(), AppError> {
    match store.revoke_key(id, now_ms(), true).await? {
        RevokeOutcome::Revoked => {}
        RevokeOutcome::NotFound => {
            return Err(AppError::not_found("key_not_found", format!("no key {id:?}")))
        }
        RevokeOutcome::LastAdmin => {
            return Err(AppError::conflict(
                "last_admin_key",
                format!("{id} is the last active admin key; create another admin key before revoking it"),
            ))
        }
    }
    tracing::info!(key = %id, "API key revoked");
    Ok(())
}
