//! The API keys a replica has checked, kept in memory so that a request does not read its key
//! from the database (one round trip of three per session query on PostgreSQL, one statement
//! of five on SQLite; issue 15).
//!
//! A cached key is used only while the store's change feed ([`crate::storage::KeyChanges`]:
//! PostgreSQL's LISTEN/NOTIFY, SQLite's polled change counter) listens: any committed change to
//! any key — a revocation by another replica, by the CLI or by hand — empties the cache when
//! the feed reports it, and a lost feed connection empties it and stops its use until the feed
//! listens again. Every entry is also read again after `max_age`, a bound for a notification
//! lost without its connection failing. Unknown secrets are never cached: they are read every
//! time.

use crate::lru::SharedLru;
use crate::storage::{ApiKeyRecord, KeyChange, KeyChanges};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Keys kept at most (the least recently used goes first); a fleet uses a handful.
const KEYS_KEPT: usize = 4096;

/// After a feed error, how long before it connects again.
const RECONNECT_AFTER: Duration = Duration::from_secs(1);

#[derive(Clone)]
struct Entry {
    record: ApiKeyRecord,
    at: Instant,
    generation: u64,
}

pub struct KeyCache {
    entries: SharedLru<Entry>,
    /// Raised by every change: an entry from an older generation is not used.
    generation: AtomicU64,
    /// Whether the feed listens now.
    live: AtomicBool,
    max_age: Duration,
}

impl KeyCache {
    /// Not live until [`KeyCache::follow`] has heard the feed listen.
    pub fn new(max_age: Duration) -> Self {
        Self {
            entries: SharedLru::new(KEYS_KEPT),
            generation: AtomicU64::new(0),
            live: AtomicBool::new(false),
            max_age,
        }
    }

    /// The generation to pass to [`KeyCache::put`] for a key read from the database now:
    /// taken before the read, so that a change committed during it keeps the read out.
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::SeqCst)
    }

    /// The cached record of `secret_sha256`, if the feed listens and nothing changed since it
    /// was read, less than `max_age` ago.
    pub fn get(&self, secret_sha256: &str) -> Option<ApiKeyRecord> {
        if !self.live.load(Ordering::SeqCst) {
            return None;
        }
        let e = self.entries.get(secret_sha256)?;
        (e.generation == self.generation() && e.at.elapsed() < self.max_age).then_some(e.record)
    }

    /// Keeps `record`, read when the generation was `read_at`.
    pub fn put(&self, secret_sha256: &str, record: ApiKeyRecord, read_at: u64) {
        if !self.live.load(Ordering::SeqCst) || read_at != self.generation() {
            return;
        }
        self.entries.insert(secret_sha256, Entry { record, at: Instant::now(), generation: read_at });
    }

    /// Forgets every key (a key changed, or changes may have been missed).
    pub fn invalidate(&self) {
        self.generation.fetch_add(1, Ordering::SeqCst);
        self.entries.clear();
    }

    fn set_live(&self, live: bool) {
        self.live.store(live, Ordering::SeqCst);
    }

    /// Follows `feed` for as long as the process runs: the cache serves only while it listens.
    pub async fn follow(self: Arc<Self>, mut feed: Box<dyn KeyChanges>) {
        loop {
            match feed.next().await {
                Ok(KeyChange::Changed) => self.invalidate(),
                Ok(KeyChange::Listening) => {
                    // Whatever changed while nobody listened is unknown: start empty.
                    self.invalidate();
                    self.set_live(true);
                }
                Ok(KeyChange::Interrupted) => {
                    self.set_live(false);
                    self.invalidate();
                    tracing::warn!("lost the API-key change feed; reading keys from the database");
                }
                Err(e) => {
                    self.set_live(false);
                    self.invalidate();
                    tracing::warn!(error = %e, "API-key change feed unavailable; reading keys from the database");
                    tokio::time::sleep(RECONNECT_AFTER).await;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(id: &str) -> ApiKeyRecord {
        ApiKeyRecord {
            id: id.into(),
            name: "fleet".into(),
            scopes: "query".into(),
            secret_sha256: format!("hash-{id}"),
            created_at_ms: 0,
            revoked_at_ms: None,
        }
    }

    #[test]
    fn serves_only_while_live_and_unchanged() {
        let cache = KeyCache::new(Duration::from_secs(60));
        cache.put("h", key("a"), cache.generation());
        assert!(cache.get("h").is_none(), "not live yet: nothing kept");
        cache.set_live(true);
        cache.put("h", key("a"), cache.generation());
        assert_eq!(cache.get("h").map(|k| k.id), Some("a".into()));
        assert!(cache.get("other").is_none());
        cache.invalidate();
        assert!(cache.get("h").is_none(), "a change empties it");
        cache.put("h", key("a"), cache.generation());
        cache.set_live(false);
        assert!(cache.get("h").is_none(), "a lost feed stops its use");
    }

    #[test]
    fn a_read_overtaken_by_a_change_is_not_kept() {
        let cache = KeyCache::new(Duration::from_secs(60));
        cache.set_live(true);
        let read_at = cache.generation();
        cache.invalidate(); // a revocation arrives while the key is being read
        cache.put("h", key("a"), read_at);
        assert!(cache.get("h").is_none());
    }

    #[test]
    fn entries_expire() {
        let cache = KeyCache::new(Duration::from_millis(20));
        cache.set_live(true);
        cache.put("h", key("a"), cache.generation());
        assert!(cache.get("h").is_some());
        std::thread::sleep(Duration::from_millis(30));
        assert!(cache.get("h").is_none());
    }

    struct Scripted(std::collections::VecDeque<KeyChange>);

    #[async_trait::async_trait]
    impl KeyChanges for Scripted {
        async fn next(&mut self) -> crate::storage::StorageResult<KeyChange> {
            match self.0.pop_front() {
                Some(c) => Ok(c),
                None => std::future::pending().await,
            }
        }
    }

    #[tokio::test]
    async fn follows_the_feed() {
        let cache = Arc::new(KeyCache::new(Duration::from_secs(60)));
        let feed = Scripted([KeyChange::Listening].into());
        tokio::spawn(cache.clone().follow(Box::new(feed)));
        tokio::time::sleep(Duration::from_millis(20)).await;
        cache.put("h", key("a"), cache.generation());
        assert!(cache.get("h").is_some(), "listening: served");

        let cache = Arc::new(KeyCache::new(Duration::from_secs(60)));
        let feed = Scripted([KeyChange::Listening, KeyChange::Changed, KeyChange::Interrupted].into());
        let before = cache.generation();
        tokio::spawn(cache.clone().follow(Box::new(feed)));
        tokio::time::sleep(Duration::from_millis(20)).await;
        cache.put("h", key("a"), cache.generation());
        assert!(cache.get("h").is_none(), "interrupted: not served");
        assert_eq!(cache.generation(), before + 3, "each event empties it");
    }
}
