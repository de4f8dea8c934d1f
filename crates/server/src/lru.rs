//! A bounded, least-recently-used map by string key behind a mutex: the in-process caches of a
//! replica (session headers, checked API keys, written session windows) share it. A poisoned
//! lock reads as empty and keeps nothing, which is safe for a cache.

use std::sync::Mutex;

pub struct SharedLru<V> {
    entries: Mutex<hashlink::LruCache<String, V>>,
}

impl<V: Clone> SharedLru<V> {
    /// Holds at most `capacity` (at least 1) entries.
    pub fn new(capacity: usize) -> Self {
        Self { entries: Mutex::new(hashlink::LruCache::new(capacity.max(1))) }
    }

    /// A copy of the entry of `key`, which becomes the most recently used.
    pub fn get(&self, key: &str) -> Option<V> {
        self.entries.lock().ok()?.get(key).cloned()
    }

    pub fn insert(&self, key: &str, value: V) {
        if let Ok(mut entries) = self.entries.lock() {
            entries.insert(key.to_string(), value);
        }
    }

    pub fn forget(&self, key: &str) {
        if let Ok(mut entries) = self.entries.lock() {
            entries.remove(key);
        }
    }

    pub fn clear(&self) {
        if let Ok(mut entries) = self.entries.lock() {
            entries.clear();
        }
    }

    pub fn len(&self) -> usize {
        self.entries.lock().map(|c| c.len()).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
