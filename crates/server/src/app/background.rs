//! Work a server does on its own, beside requests: expiring idle sessions, ending import jobs
//! whose server stopped, and following the API-key change feed that lets it cache keys. Every
//! replica may run it: each step is idempotent.

use super::Service;
use std::sync::Arc;
use std::time::Duration;

/// Ends the import jobs a previous server left behind, then spawns the periodic work.
pub async fn start(service: Arc<Service>) {
    if let Err(e) = service.recover_import_jobs().await {
        tracing::warn!(error = %e, "cannot end the import jobs left by a previous server");
    }
    if service.config.auth.enabled && service.config.auth.key_cache_s > 0 {
        match service.store.key_changes().await {
            Ok(Some(feed)) => {
                tokio::spawn(service.key_cache.clone().follow(feed));
            }
            Ok(None) => {}
            Err(e) => tracing::warn!(error = %e, "no API-key change feed; reading keys from the database"),
        }
    }
    tokio::spawn(expire_sessions_forever(service.clone()));
    tokio::spawn(end_stale_imports_forever(service));
}

/// Deletes idle sessions once a minute (deletes are idempotent).
async fn expire_sessions_forever(service: Arc<Service>) {
    let idle_ms = (service.config.sessions.idle_timeout_s as i64).saturating_mul(1000);
    let mut tick = tokio::time::interval(Duration::from_secs(60));
    loop {
        tick.tick().await;
        match service.sessions.expire_sessions(crate::storage::now_ms() - idle_ms).await {
            Ok(0) => {}
            Ok(n) => tracing::info!(sessions = n, "expired idle sessions"),
            Err(e) => tracing::warn!(error = %e, "session expiry failed"),
        }
    }
}

/// Ends import jobs without a heartbeat (their replica stopped) even when nobody asks for them.
async fn end_stale_imports_forever(service: Arc<Service>) {
    let mut tick =
        tokio::time::interval(Duration::from_secs(service.config.import.heartbeat_timeout_s.max(1)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        match service.end_stale_imports().await {
            Ok(0) => {}
            Ok(n) => tracing::warn!(jobs = n, "ended import jobs whose server stopped"),
            Err(e) => tracing::warn!(error = %e, "cannot end stale import jobs"),
        }
    }
}
