//! l2rsi: LiDAR place recognition against remote-sensing semantic maps (L2RSI, NeurIPS 2025).
//!
//! Layout: pure core libraries (`semantics`, `bev`, `geo`, `raster`, `submap`, `lidar`, `encoder`,
//! `index`, `refine`, `eval`, `sim`) hold no HTTP or SQL; `storage` is the one persistence
//! interface (SQLite and PostgreSQL); `app` orchestrates import and localisation on top of
//! both; `http` is the thin axum layer; `config` and `cli` wire it together.

pub mod app;
pub mod auth;
pub mod bench;
pub mod bev;
pub mod cli;
pub mod config;
pub mod dataset;
pub mod encoder;
pub mod eval;
pub mod geo;
pub mod http;
pub mod index;
pub mod lidar;
pub mod metrics;
pub mod progress;
pub mod raster;
pub mod refine;
pub mod replay;
pub mod semantics;
pub mod sim;
pub mod storage;
pub mod submap;
