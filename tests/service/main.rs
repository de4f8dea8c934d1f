//! Integration tests of the service as users drive it: the real `l2rsi` binary on port 0 over a
//! real SQLite file and a fresh PostgreSQL database per test, the CLI, the dashboard in a real
//! browser. One test binary for all of them; `hostile.rs` and `pg_outage.rs` stay binaries of
//! their own because they time slow clients and database outages, which a binary running the
//! other tests beside them would blur.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on purpose

#[macro_use]
#[path = "../common/mod.rs"]
mod common;

mod auth_api;
mod balancer;
mod bench_cli;
mod dashboard_browser;
mod eval_cli;
mod http_api;
mod import_cli;
mod lidar_http;
mod sessions_api;
mod sessions_drive;
mod storage;
