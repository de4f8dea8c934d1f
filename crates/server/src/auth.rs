//! API keys: scopes, secrets and their hashes. Pure (no HTTP, no SQL): the application layer
//! stores [`hash_secret`] of a key and compares hashes; the secret itself is shown once.
//!
//! A secret is `l2rsi_` + 32 random bytes in URL-safe base64. Its SHA-256 is enough to store:
//! with 256 bits of entropy there is nothing for a slow password hash to protect against.

use base64::Engine;
use rand::RngCore;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;

/// What a key may do. Scopes are independent: `admin` does not imply `read`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    /// Maps and keys.
    Admin,
    /// Localisation and vehicle sessions (the POST routes).
    Query,
    /// Dashboards and GET routes.
    Read,
}

impl Scope {
    pub const ALL: [Scope; 3] = [Scope::Admin, Scope::Query, Scope::Read];

    pub fn as_str(self) -> &'static str {
        match self {
            Scope::Admin => "admin",
            Scope::Query => "query",
            Scope::Read => "read",
        }
    }
}

impl fmt::Display for Scope {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Scope {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "admin" => Ok(Scope::Admin),
            "query" => Ok(Scope::Query),
            "read" => Ok(Scope::Read),
            other => Err(format!("unknown scope {other:?} (admin, query, read)")),
        }
    }
}

/// Parses `admin,read` (as stored, or as typed); sorted, without repeats, never empty.
pub fn parse_scopes(s: &str) -> Result<Vec<Scope>, String> {
    normalize_scopes(s.split(',').filter(|p| !p.trim().is_empty()).map(str::parse).collect::<Result<_, _>>()?)
}

/// Sorts and de-duplicates scopes; an empty set is an error.
pub fn normalize_scopes(mut scopes: Vec<Scope>) -> Result<Vec<Scope>, String> {
    scopes.sort();
    scopes.dedup();
    if scopes.is_empty() {
        return Err("a key needs at least one scope (admin, query, read)".into());
    }
    Ok(scopes)
}

pub fn format_scopes(scopes: &[Scope]) -> String {
    scopes.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(",")
}

pub const SECRET_PREFIX: &str = "l2rsi_";

/// A new key: its public id (`k` + 12 hex digits, safe to log) and its secret.
pub fn generate_key() -> (String, String) {
    let mut rng = rand::rng();
    let mut id = [0u8; 6];
    rng.fill_bytes(&mut id);
    let mut secret = [0u8; 32];
    rng.fill_bytes(&mut secret);
    (
        format!("k{}", hex::encode(id)),
        format!("{SECRET_PREFIX}{}", base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(secret)),
    )
}

/// Lower-case hex SHA-256 of a secret, as stored.
pub fn hash_secret(secret: &str) -> String {
    hex::encode(Sha256::digest(secret.as_bytes()))
}

/// The token of an `Authorization: Bearer …` header value, if it is one.
pub fn bearer_token(header: &str) -> Option<&str> {
    let (scheme, token) = header.trim().split_once(' ')?;
    let token = token.trim();
    (scheme.eq_ignore_ascii_case("bearer") && !token.is_empty()).then_some(token)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_unique_and_hash_deterministically() {
        let (id1, s1) = generate_key();
        let (id2, s2) = generate_key();
        assert_ne!(id1, id2);
        assert_ne!(s1, s2);
        assert!(s1.starts_with(SECRET_PREFIX) && s1.len() == SECRET_PREFIX.len() + 43, "{s1}");
        assert_eq!(id1.len(), 13);
        assert_eq!(hash_secret(&s1), hash_secret(&s1));
        assert_ne!(hash_secret(&s1), hash_secret(&s2));
        assert_eq!(hash_secret(&s1).len(), 64);
    }

    #[test]
    fn scopes_parse_sorted_and_refuse_unknown_or_empty() {
        assert_eq!(parse_scopes("read, admin,read").unwrap(), vec![Scope::Admin, Scope::Read]);
        assert_eq!(format_scopes(&parse_scopes("query,admin").unwrap()), "admin,query");
        assert!(parse_scopes("root").is_err());
        assert!(parse_scopes(" , ").is_err());
    }

    #[test]
    fn bearer_header_parsing() {
        assert_eq!(bearer_token("Bearer abc"), Some("abc"));
        assert_eq!(bearer_token("bearer   abc "), Some("abc"));
        assert_eq!(bearer_token("Basic abc"), None);
        assert_eq!(bearer_token("Bearer "), None);
        assert_eq!(bearer_token("abc"), None);
    }
}
