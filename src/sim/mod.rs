//! Simulator: an OpenStreetMap world and its satellite-view semantic raster.

pub mod cli;
