//! l2rsi: LiDAR place recognition against remote-sensing semantic maps (L2RSI, NeurIPS 2025).
//!
//! This package is the `l2rsi` binary: its command line ([`cli`]), the load and storage
//! benchmarks ([`bench`]) and the drive replayer ([`replay`]). The libraries are the workspace's
//! crates, re-exported here under their module names so that the integration tests and the
//! benchmarks read `l2rsi::bev`, `l2rsi::app`, … whichever crate holds them:
//! `l2rsi-core` (pure: [`semantics`], [`geo`], [`raster`], [`bev`], [`submap`], [`lidar`],
//! [`encoder`], [`index`], [`map`], [`refine`], [`drive`]), `l2rsi-sim` ([`sim`]), `l2rsi-eval`
//! ([`eval`], [`dataset`]) and `l2rsi-server` ([`config`], [`auth`], [`metrics`], [`storage`],
//! [`app`], [`http`]).

pub mod bench;
pub mod cli;
pub mod replay;

pub use l2rsi_core::{
    bev, drive, encoder, geo, index, lidar, map, progress, raster, refine, semantics, submap, timings,
};
pub use l2rsi_eval as eval;
pub use l2rsi_eval::dataset;
pub use l2rsi_server::{app, auth, config, http, metrics, storage};
#[cfg(feature = "sim")]
pub use l2rsi_sim as sim;
