//! The on-disk format of a simulated drive: the contract between `l2rsi sim drive` (writer)
//! and `l2rsi eval` / training (readers).
//!
//! A drive folder holds `drive.json` (this struct) and `clouds/NNNNNN.bin` + `.label`
//! (SemanticKITTI layout: float32 x, y, z, intensity; uint32 label) per query, each cloud
//! in `base_link` of the query's reference scan (SPEC §2).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Format tag written into every manifest; readers refuse anything else.
pub const DRIVE_FORMAT: &str = "l2rsi-drive-1";

/// A pose in a plane: metres and radians (yaw 0 = east / odom x, CCW positive).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    /// Easting (map CRS) or odom x, metres.
    pub x: f64,
    /// Northing (map CRS) or odom y, metres.
    pub y: f64,
    /// Heading, radians: 0 = east / odom x, counter-clockwise positive.
    pub yaw: f64,
}

/// One query (a submap) of a drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveQuery {
    /// 0, 1, 2, … in driving order.
    pub seq: u64,
    /// Seconds since the start of the drive (of the reference scan).
    pub timestamp_s: f64,
    /// Cloud file relative to the drive folder (`clouds/000000.bin`).
    pub cloud: String,
    /// Label file relative to the drive folder (`clouds/000000.label`).
    pub labels: String,
    /// Number of points in the cloud.
    pub points: usize,
    /// Ground-truth pose of base_link in the map CRS (easting, northing, ENU yaw).
    pub truth: Pose2,
    /// Magnetometer heading, ENU yaw radians (truth + simulated error).
    pub mag_yaw: f64,
    /// Odometry pose of base_link in the vehicle's `odom` frame (drifting, unrelated to the map).
    pub odom: Pose2,
    /// Path length driven since the first query, metres (ground truth).
    pub distance_m: f64,
}

/// `drive.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveManifest {
    /// Always [`DRIVE_FORMAT`].
    pub format: String,
    /// EPSG code of the map CRS of `truth` (UTM 326zz/327zz).
    pub epsg: u32,
    /// Free-form name (e.g. `liechtenstein-test`).
    pub name: String,
    /// Seed of the simulator's random generator.
    pub seed: u64,
    /// Every simulator setting that produced this drive (for reports).
    pub params: serde_json::Value,
    /// The queries in driving order (`seq` 0, 1, 2, …).
    pub queries: Vec<DriveQuery>,
}

impl DriveManifest {
    /// Reads `DIR/drive.json` (or the given `.json` file) and checks the format tag and
    /// that sequence numbers run 0, 1, 2, …
    pub fn load(path: &Path) -> anyhow::Result<(Self, PathBuf)> {
        let (file, dir) = if path.is_dir() {
            (path.join("drive.json"), path.to_path_buf())
        } else {
            (path.to_path_buf(), path.parent().map(Path::to_path_buf).unwrap_or_default())
        };
        let text = std::fs::read_to_string(&file)
            .map_err(|e| anyhow::anyhow!("cannot read drive manifest {}: {e}", file.display()))?;
        let m: Self = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{} is not a drive manifest: {e}", file.display()))?;
        if m.format != DRIVE_FORMAT {
            anyhow::bail!("{}: format {:?}, expected {DRIVE_FORMAT:?}", file.display(), m.format);
        }
        for (i, q) in m.queries.iter().enumerate() {
            if q.seq != i as u64 {
                anyhow::bail!("{}: query {i} has seq {}, expected {i}", file.display(), q.seq);
            }
        }
        Ok((m, dir))
    }

    /// Writes `DIR/drive.json` atomically (a temporary file, then a rename).
    pub fn save(&self, dir: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(self)?;
        let tmp = dir.join("drive.json.tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, dir.join("drive.json"))?;
        Ok(())
    }
}

impl DriveQuery {
    /// Reads this query's SemanticKITTI cloud from the drive folder `dir`.
    pub fn read_cloud(
        &self,
        dir: &Path,
        opts: &crate::lidar::ParseOptions,
    ) -> anyhow::Result<crate::lidar::ParsedCloud> {
        use anyhow::Context;
        let read = |rel: &str| {
            let path = dir.join(rel);
            std::fs::read(&path)
                .with_context(|| format!("query {}: cannot read {}", self.seq, path.display()))
        };
        let (bin, labels) = (read(&self.cloud)?, read(&self.labels)?);
        crate::lidar::parse_kitti(&bin, &labels, opts)
            .with_context(|| format!("query {}: {} is not a SemanticKITTI cloud", self.seq, self.cloud))
    }
}
