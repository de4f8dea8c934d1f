//! What a query post needs to know about its session before its update runs: its map,
//! the map's import, its refiner and parameters. These never change after the session is
//! created (ids are random and never reused), so each replica keeps them in a bounded LRU cache
//! and a post of a known session reads the session once, inside its update, instead of
//! twice (issue 15). What can change — the state, `last_seq`, deletion and idle expiry — is
//! decided inside that update, never from the cache.

use l2rsi_core::refine::{RefineParams, Refiner};
use std::sync::Arc;

/// The immutable part of a session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionHeader {
    pub map_name: String,
    pub map_import_id: String,
    pub refiner: Refiner,
    pub params: RefineParams,
}

/// A bounded, least-recently-used cache of [`SessionHeader`]s by session id (about 300 bytes
/// each).
pub type SessionHeaders = crate::lru::SharedLru<Arc<SessionHeader>>;

#[cfg(test)]
mod tests {
    use super::*;

    fn header(map: &str) -> Arc<SessionHeader> {
        Arc::new(SessionHeader {
            map_name: map.into(),
            map_import_id: "i1".into(),
            refiner: Refiner::Stpe,
            params: RefineParams::default(),
        })
    }

    #[test]
    fn keeps_the_most_recently_used_within_its_capacity() {
        let h = SessionHeaders::new(2);
        h.insert("a", header("m1"));
        h.insert("b", header("m2"));
        assert_eq!(h.get("a").unwrap().map_name, "m1"); // a is now the most recent
        h.insert("c", header("m3"));
        assert!(h.get("b").is_none(), "the least recently used one is evicted");
        assert!(h.get("a").is_some() && h.get("c").is_some());
        assert_eq!(h.len(), 2);
        h.forget("a");
        assert!(h.get("a").is_none());
        assert_eq!(h.len(), 1);
    }
}
