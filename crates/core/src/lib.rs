//! The pure core of l2rsi (L2RSI, NeurIPS 2025): no HTTP, no SQL, no async runtime.
//!
//! A map is a semantic raster ([`raster`], classes in [`semantics`], georeferenced by [`geo`])
//! cut into submaps ([`submap`]); a query is a LiDAR submap ([`lidar`]) or its bird's-eye view
//! ([`bev`]). Both are embedded by the same [`encoder`] and matched by [`index`] over a
//! [`map::LoadedMap`]; [`refine`] re-ranks the candidates of a session (STPE, PF). [`drive`] is
//! the on-disk format of a simulated drive, [`timings`] the per-stage times of a query.

#![warn(missing_docs)]

pub mod bev;
pub mod drive;
pub mod encoder;
pub mod geo;
pub mod index;
pub mod lidar;
pub mod map;
pub mod progress;
pub mod raster;
pub mod refine;
pub mod semantics;
pub mod submap;
pub mod timings;
