//! The l2rsi HTTP service on top of the pure core (`l2rsi-core`): [`config`], [`auth`] (API
//! keys and scopes), [`metrics`] (Prometheus), [`storage`] (one interface, SQLite and
//! PostgreSQL), [`app`] (import, localisation, sessions: the use cases, no HTTP) and [`http`]
//! (thin axum handlers, the dashboard, the OpenAPI document).

pub mod app;
pub mod auth;
pub mod config;
pub mod http;
pub mod lru;
pub mod metrics;
pub mod storage;
