//! Simulated LiDAR drives through a [`super::world::World`].
//!
//! [`route`] picks a drive on the road graph, [`scene`] prepares the drive-time world for
//! ray casting, [`simulate`] casts the scans, accumulates submaps and writes them with a
//! [`l2rsi_core::drive::DriveManifest`], [`labels`] adds segmentation errors, [`side_by_side`]
//! renders satellite-vs-LiDAR comparison images.

pub mod labels;
pub mod route;
pub mod scene;
pub mod side_by_side;
pub mod simulate;

#[cfg(test)]
mod tests;
