//! Simulator: a 2.5D world built from OpenStreetMap and its satellite-view semantic raster.
//!
//! [`world`] holds the geometry (reused by LiDAR simulation) and the drivable road graph,
//! [`satellite`] paints it from above with the flaws of a real segmentation, [`gap`] changes it
//! between map time and drive time, [`drive`] simulates LiDAR drives through it. The command
//! line (`l2rsi sim …`) is in the `l2rsi` binary.

pub mod draw;
pub mod drive;
pub mod gap;
pub mod index;
pub mod noise;
pub mod osm;
pub mod preview;
pub mod satellite;
pub mod world;
