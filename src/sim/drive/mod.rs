//! Simulated LiDAR drives through a [`super::world::World`].

pub mod manifest;
