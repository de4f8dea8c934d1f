//! Integration tests of the libraries, without a server: parsers, BEVs, rasters, the simulator
//! and the shipped models. One test binary (one link of the dependency graph) for all of them.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a test fails loudly on purpose

#[macro_use]
#[path = "../common/mod.rs"]
mod common;

mod lidar_bev_agreement;
mod lidar_proptest;
mod lidar_real_scan;
mod model_parity;
mod raster_georef;
mod sim_world;
