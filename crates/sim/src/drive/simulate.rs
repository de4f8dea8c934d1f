//! The drive: scans ray-cast along the trajectory, accumulated into submaps every few metres
//! (each in base_link of its latest scan, registered with the drifting odometry), written as
//! SemanticKITTI clouds plus a [`DriveManifest`].

use super::labels::{noisy_labels, LabelNoise, RangePoint};
use super::route::{LineGraph, RouteLimits, RouteMode, Trajectory};
use super::scene::{RayScratch, Scene, SceneConfig};
use crate::noise;
use crate::world::World;
use anyhow::Context;
use l2rsi_core::drive::{DriveManifest, DriveQuery, Pose2, DRIVE_FORMAT};
use l2rsi_core::lidar::PointCloud;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, VecDeque};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SensorPreset {
    /// Ouster OS1-64: 64 beams, +22.5° … −22.5°, 1024 columns.
    Os1_64,
    /// Velodyne HDL-64E: 64 beams, +2° … −24.8°, 1024 columns here (the real one: ~2000).
    Hdl64e,
    /// Velodyne VLP-32C: 32 beams, +15° … −25°, 1800 columns (0.2° at 10 Hz). Its real beams
    /// are denser near the horizon; here they are evenly spaced, as for the other presets.
    Vlp32c,
    /// Ouster OS1-128: 128 beams, +22.5° … −22.5°, 1024 columns.
    Os1_128,
}

impl SensorPreset {
    /// Every preset, for tests and sensor randomisation.
    pub const ALL: [SensorPreset; 4] =
        [SensorPreset::Os1_64, SensorPreset::Hdl64e, SensorPreset::Vlp32c, SensorPreset::Os1_128];
}

/// A spinning multi-beam LiDAR.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sensor {
    pub beams: usize,
    pub vfov_up_deg: f64,
    pub vfov_down_deg: f64,
    pub azimuth_steps: usize,
    pub max_range_m: f64,
    /// Height of the optical centre above the road, metres.
    pub height_m: f64,
    /// Standard deviation of the range error, metres.
    pub range_noise_m: f64,
}

impl Sensor {
    pub fn preset(p: SensorPreset) -> Self {
        match p {
            SensorPreset::Os1_64 => Self {
                beams: 64,
                vfov_up_deg: 22.5,
                vfov_down_deg: 22.5,
                azimuth_steps: 1024,
                max_range_m: 100.0,
                height_m: 1.8,
                range_noise_m: 0.02,
            },
            SensorPreset::Hdl64e => {
                Self { vfov_up_deg: 2.0, vfov_down_deg: 24.8, ..Self::preset(SensorPreset::Os1_64) }
            }
            SensorPreset::Vlp32c => Self {
                beams: 32,
                vfov_up_deg: 15.0,
                vfov_down_deg: 25.0,
                azimuth_steps: 1800,
                max_range_m: 100.0,
                height_m: 1.8,
                range_noise_m: 0.03,
            },
            // The OS1-64 with twice the beams over the same field of view.
            SensorPreset::Os1_128 => Self { beams: 128, ..Self::preset(SensorPreset::Os1_64) },
        }
    }

    /// Beam elevations, top beam first, radians.
    pub fn elevations(&self) -> Vec<f64> {
        let (up, down) = (self.vfov_up_deg.to_radians(), -self.vfov_down_deg.to_radians());
        if self.beams <= 1 {
            return vec![(up + down) / 2.0];
        }
        (0..self.beams).map(|i| up + (down - up) * i as f64 / (self.beams - 1) as f64).collect()
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!((1..=512).contains(&self.beams), "--beams must be 1..=512, got {}", self.beams);
        anyhow::ensure!(
            (4..=8192).contains(&self.azimuth_steps),
            "--azimuth-steps must be 4..=8192, got {}",
            self.azimuth_steps
        );
        anyhow::ensure!(
            self.vfov_up_deg.is_finite()
                && self.vfov_down_deg.is_finite()
                && self.vfov_up_deg < 90.0
                && self.vfov_down_deg < 90.0
                && self.vfov_up_deg > -self.vfov_down_deg,
            "vertical field of view +{}° / −{}° is empty or out of range",
            self.vfov_up_deg,
            self.vfov_down_deg
        );
        anyhow::ensure!(
            self.max_range_m.is_finite() && self.max_range_m > 1.0,
            "--max-range-m must exceed 1 m"
        );
        anyhow::ensure!(
            self.height_m.is_finite() && self.height_m > 0.3 && self.height_m < 10.0,
            "--sensor-height-m must be in (0.3, 10) m"
        );
        anyhow::ensure!(
            self.range_noise_m.is_finite() && self.range_noise_m >= 0.0,
            "range noise must be ≥ 0"
        );
        Ok(())
    }
}

/// Sensor randomisation for training drives (issue 17): every `every_m` metres of the route a new
/// LiDAR is drawn, so one drive shows the encoder many sensors. The scan pattern is one preset's
/// vertical field of view (each edge jittered by up to ±`vfov_jitter_deg`), the beams are
/// log-uniform, the rest uniform in their ranges.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorRandomisation {
    pub every_m: f64,
    pub beams: (usize, usize),
    pub vfov_jitter_deg: f64,
    pub azimuth_steps: (usize, usize),
    pub max_range_m: (f64, f64),
    pub height_m: (f64, f64),
    pub range_noise_m: (f64, f64),
    pub label_accuracy: (f64, f64),
}

impl Default for SensorRandomisation {
    fn default() -> Self {
        Self {
            every_m: 100.0,
            beams: (16, 128),
            vfov_jitter_deg: 3.0,
            azimuth_steps: (512, 2048),
            max_range_m: (60.0, 120.0),
            height_m: (1.5, 2.2),
            range_noise_m: (0.01, 0.04),
            label_accuracy: (0.80, 0.95),
        }
    }
}

/// One drawn sensor and the stretch of the route it scanned (recorded in drive.json).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorSegment {
    pub from_m: f64,
    pub pattern: SensorPreset,
    pub sensor: Sensor,
    pub label_accuracy: f64,
}

impl SensorRandomisation {
    pub fn validate(&self) -> anyhow::Result<()> {
        let range = |lo: f64, hi: f64, what: &str| -> anyhow::Result<()> {
            anyhow::ensure!(lo.is_finite() && hi.is_finite() && lo <= hi, "{what}: empty range {lo}..{hi}");
            Ok(())
        };
        anyhow::ensure!(
            self.every_m.is_finite() && self.every_m > 0.0,
            "the randomisation segment must be > 0 m"
        );
        range(self.beams.0 as f64, self.beams.1 as f64, "beams")?;
        range(self.azimuth_steps.0 as f64, self.azimuth_steps.1 as f64, "azimuth steps")?;
        range(self.max_range_m.0, self.max_range_m.1, "range")?;
        range(self.height_m.0, self.height_m.1, "mounting height")?;
        range(self.range_noise_m.0, self.range_noise_m.1, "range noise")?;
        range(self.label_accuracy.0, self.label_accuracy.1, "label accuracy")?;
        anyhow::ensure!(
            self.vfov_jitter_deg.is_finite() && (0.0..10.0).contains(&self.vfov_jitter_deg),
            "the field-of-view jitter must be in [0, 10)°"
        );
        // The extremes must make valid sensors.
        for (b, a, r, h) in [
            (self.beams.0, self.azimuth_steps.0, self.max_range_m.0, self.height_m.0),
            (self.beams.1, self.azimuth_steps.1, self.max_range_m.1, self.height_m.1),
        ] {
            Sensor {
                beams: b,
                azimuth_steps: a,
                max_range_m: r,
                height_m: h,
                ..Sensor::preset(SensorPreset::Os1_64)
            }
            .validate()?;
        }
        Ok(())
    }

    /// The sensor of `segment` (a pure function of the drive seed and the segment).
    pub fn draw(&self, seed: u64, segment: u64) -> SensorSegment {
        let mut rng = noise::rng_for(seed, 0x5E5, segment);
        let pattern = SensorPreset::ALL[rng.random_range(0..SensorPreset::ALL.len())];
        let mut uniform = |lo: f64, hi: f64| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let base = Sensor::preset(pattern);
        let j = self.vfov_jitter_deg;
        let beams = uniform((self.beams.0 as f64).ln(), (self.beams.1 as f64).ln()).exp().round() as usize;
        let sensor = Sensor {
            beams: beams.clamp(self.beams.0, self.beams.1),
            vfov_up_deg: base.vfov_up_deg + uniform(-j, j),
            vfov_down_deg: base.vfov_down_deg + uniform(-j, j),
            azimuth_steps: uniform(self.azimuth_steps.0 as f64, self.azimuth_steps.1 as f64).round() as usize,
            max_range_m: uniform(self.max_range_m.0, self.max_range_m.1),
            height_m: uniform(self.height_m.0, self.height_m.1),
            range_noise_m: uniform(self.range_noise_m.0, self.range_noise_m.1),
        };
        let label_accuracy = uniform(self.label_accuracy.0, self.label_accuracy.1);
        SensorSegment { from_m: segment as f64 * self.every_m, pattern, sensor, label_accuracy }
    }
}

/// Odometry drift (scan matching).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OdomNoise {
    /// σ of the translation error of each increment, as a share of its length (both axes).
    pub trans_sigma: f64,
    /// σ of the yaw error of each increment: degrees per √metre (a random walk).
    pub yaw_sigma_deg_per_sqrt_m: f64,
    /// Largest scale bias (drawn once per drive, uniform ±), share of distance.
    pub scale_bias: f64,
    /// Largest yaw bias (drawn once per drive, uniform ±), degrees per metre.
    pub yaw_bias_deg_per_m: f64,
}

impl Default for OdomNoise {
    fn default() -> Self {
        Self {
            trans_sigma: 0.01,
            yaw_sigma_deg_per_sqrt_m: 0.1,
            scale_bias: 0.005,
            yaw_bias_deg_per_m: 0.002,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveConfig {
    pub name: String,
    pub seed: u64,
    /// Driven distance covered by queries, metres (the route adds the first submap's history).
    pub length_m: f64,
    pub route: RouteMode,
    pub query_every_m: f64,
    pub submap_history_m: f64,
    pub scan_every_m: f64,
    pub speed_mps: f64,
    pub sensor: Sensor,
    /// When set, `sensor` and the label accuracy are redrawn every so many metres (training).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub randomise_sensor: Option<SensorRandomisation>,
    pub labels: LabelNoise,
    /// Magnetometer error: uniform ± this many degrees.
    pub heading_error_deg: f64,
    pub odom: OdomNoise,
    /// Voxel size of the submap down-sampling (0 = keep every point).
    pub voxel_m: f64,
    /// Points further than this (horizontally) from the reference scan are dropped.
    pub crop_m: f64,
    pub parked_cars_per_km: f64,
    pub moving_cars_per_km: f64,
    pub crown_porosity: f64,
    pub threads: usize,
}

impl Default for DriveConfig {
    fn default() -> Self {
        Self {
            name: "drive".into(),
            seed: 1,
            length_m: 5000.0,
            route: RouteMode::RandomWalk,
            query_every_m: 5.0,
            submap_history_m: 12.0,
            scan_every_m: 1.0,
            speed_mps: 10.0,
            sensor: Sensor::preset(SensorPreset::Os1_64),
            randomise_sensor: None,
            labels: LabelNoise::default(),
            heading_error_deg: 10.0,
            odom: OdomNoise::default(),
            voxel_m: 0.2,
            crop_m: 43.0,
            parked_cars_per_km: SceneConfig::default().parked_cars_per_km,
            moving_cars_per_km: SceneConfig::default().moving_cars_per_km,
            crown_porosity: SceneConfig::default().crown_porosity,
            threads: 0,
        }
    }
}

impl DriveConfig {
    pub fn validate(&self) -> anyhow::Result<()> {
        self.sensor.validate()?;
        if let Some(r) = &self.randomise_sensor {
            r.validate()?;
        }
        let pos = |v: f64, what: &str| -> anyhow::Result<()> {
            anyhow::ensure!(v.is_finite() && v > 0.0, "{what} must be a positive number, got {v}");
            Ok(())
        };
        pos(self.length_m, "--length-m")?;
        pos(self.query_every_m, "--query-every-m")?;
        pos(self.scan_every_m, "--scan-every-m")?;
        pos(self.speed_mps, "--speed-mps")?;
        pos(self.crop_m, "--crop-m")?;
        anyhow::ensure!(
            self.submap_history_m.is_finite() && self.submap_history_m >= 0.0,
            "--submap-history-m must be ≥ 0"
        );
        anyhow::ensure!(
            self.query_every_m + 1e-9 >= self.scan_every_m,
            "--query-every-m ({}) must not be below --scan-every-m ({})",
            self.query_every_m,
            self.scan_every_m
        );
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.labels.accuracy),
            "--label-accuracy must be in [0, 1], got {}",
            self.labels.accuracy
        );
        anyhow::ensure!(
            self.heading_error_deg.is_finite() && (0.0..=180.0).contains(&self.heading_error_deg),
            "--heading-error-deg must be in [0, 180]"
        );
        anyhow::ensure!(self.voxel_m.is_finite() && self.voxel_m >= 0.0, "--voxel-m must be ≥ 0");
        anyhow::ensure!((0.0..=1.0).contains(&self.crown_porosity), "--crown-porosity must be in [0, 1]");
        anyhow::ensure!(
            self.parked_cars_per_km >= 0.0 && self.moving_cars_per_km >= 0.0,
            "car densities must be ≥ 0"
        );
        Ok(())
    }

    pub fn scene_config(&self) -> SceneConfig {
        SceneConfig {
            reach_m: self
                .randomise_sensor
                .map_or(self.sensor.max_range_m, |r| r.max_range_m.1.max(self.sensor.max_range_m))
                .max(self.crop_m)
                + 5.0,
            parked_cars_per_km: self.parked_cars_per_km,
            moving_cars_per_km: self.moving_cars_per_km,
            crown_porosity: self.crown_porosity,
            seed: self.seed,
            ..SceneConfig::default()
        }
    }
}

/// One scan: points in its own base_link with true and noisy labels.
#[derive(Debug, Clone, Default)]
pub struct Scan {
    pub xyz: Vec<[f32; 3]>,
    pub truth_labels: Vec<u32>,
    pub labels: Vec<u32>,
}

/// Precomputed ray directions in the sensor frame and the ego-body mask.
/// Also carries the sensor and label-noise settings a scan needs.
pub struct RayTable {
    dirs: Vec<[f64; 3]>,
    rows: usize,
    cols: usize,
    sensor: Sensor,
    labels: LabelNoise,
}

impl RayTable {
    pub fn new(s: &Sensor, labels: &LabelNoise) -> Self {
        let el = s.elevations();
        let cols = s.azimuth_steps;
        let mut dirs = Vec::with_capacity(el.len() * cols);
        for &e in &el {
            let (se, ce) = e.sin_cos();
            for c in 0..cols {
                let az = std::f64::consts::TAU * c as f64 / cols as f64;
                let (sa, ca) = az.sin_cos();
                let d = [ce * ca, ce * sa, se];
                // The ego body: roof (to 1.5 m) and bonnet/boot (to 1.0 m).
                let blocked = ego_blocks(d, s.height_m);
                dirs.push(if blocked { [f64::NAN; 3] } else { d });
            }
        }
        Self { dirs, rows: el.len(), cols, sensor: s.clone(), labels: *labels }
    }
}

fn ego_blocks(d: [f64; 3], h: f64) -> bool {
    let boxes = [([-1.2, 0.8], [-0.9, 0.9], 1.5), ([-2.4, 2.1], [-0.95, 0.95], 1.0)];
    for (xr, yr, top) in boxes {
        if top >= h || d[2] >= 0.0 {
            continue;
        }
        let t = (top - h) / d[2];
        let (x, y) = (d[0] * t, d[1] * t);
        if x >= xr[0] && x <= xr[1] && y >= yr[0] && y <= yr[1] {
            return true;
        }
    }
    false
}

/// Casts one scan from the truth pose `(x, y, yaw)`.
pub fn cast_scan(
    scene: &Scene,
    table: &RayTable,
    pose: Pose2,
    seed: u64,
    key: u64,
    sc: &mut RayScratch,
) -> Scan {
    let (sensor, labels) = (&table.sensor, &table.labels);
    let (sy, cy) = pose.yaw.sin_cos();
    let o = [pose.x, pose.y, sensor.height_m];
    let mut img: Vec<Option<RangePoint>> = vec![None; table.dirs.len()];
    for (i, d) in table.dirs.iter().enumerate() {
        if d[0].is_nan() {
            continue;
        }
        let dw = [d[0] * cy - d[1] * sy, d[0] * sy + d[1] * cy, d[2]];
        let rk = noise::hash3(seed, key, i as u64);
        let Some(hit) = scene.cast(o, dw, sensor.max_range_m, rk, sc) else { continue };
        let mut p = hit.p;
        if sensor.range_noise_m > 0.0 {
            let n = gauss(noise::mix64(rk)) * sensor.range_noise_m;
            p = [p[0] + dw[0] * n, p[1] + dw[1] * n, p[2] + dw[2] * n];
        }
        img[i] = Some(RangePoint { p, label: hit.label, ground: hit.ground });
    }
    let noisy =
        noisy_labels(&img, table.rows, table.cols, labels, |e, n| scene.ground_label_at(e, n), seed, key);
    let mut scan = Scan::default();
    for (pt, l) in img.iter().zip(noisy) {
        let Some(pt) = pt else { continue };
        let (dx, dy) = (pt.p[0] - pose.x, pt.p[1] - pose.y);
        scan.xyz.push([(dx * cy + dy * sy) as f32, (-dx * sy + dy * cy) as f32, pt.p[2] as f32]);
        scan.truth_labels.push(pt.label);
        scan.labels.push(l);
    }
    scan
}

/// Standard normal from a hash (Box–Muller).
fn gauss(h: u64) -> f64 {
    let u1 = noise::unit(h).max(1e-12);
    let u2 = noise::unit(noise::mix64(h));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `a⁻¹ ∘ b`: pose b expressed in frame a.
pub fn relative(a: Pose2, b: Pose2) -> Pose2 {
    let (s, c) = a.yaw.sin_cos();
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    Pose2 { x: dx * c + dy * s, y: -dx * s + dy * c, yaw: wrap(b.yaw - a.yaw) }
}

/// `a ∘ d`.
pub fn compose(a: Pose2, d: Pose2) -> Pose2 {
    let (s, c) = a.yaw.sin_cos();
    Pose2 { x: a.x + d.x * c - d.y * s, y: a.y + d.x * s + d.y * c, yaw: wrap(a.yaw + d.yaw) }
}

pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut a = a % t;
    if a > std::f64::consts::PI {
        a -= t;
    } else if a <= -std::f64::consts::PI {
        a += t;
    }
    a
}

/// Accumulates scans (each with its odometry pose) into the frame of `reference`, cropped
/// to `crop_m` and voxel-down-sampled (the first point of a voxel wins; pass scans newest first).
pub fn accumulate(scans: &[(&Scan, Pose2)], reference: Pose2, crop_m: f64, voxel_m: f64) -> PointCloud {
    let cap: usize = scans.iter().map(|(s, _)| s.xyz.len()).sum();
    let mut cloud = PointCloud::with_capacity(cap / 2);
    let crop2 = (crop_m * crop_m) as f32;
    // Voxel occupancy as a dense bit set over the crop square and z ∈ [Z0, Z1); points outside
    // that z range go through a hash set.
    const Z0: f64 = -4.0;
    const Z1: f64 = 60.0;
    let (inv, nxy, nz) = if voxel_m > 0.0 {
        let n = ((2.0 * crop_m / voxel_m).ceil() as usize + 2).min(1 << 16);
        (1.0 / voxel_m, n, (((Z1 - Z0) / voxel_m).ceil() as usize).min(1 << 12))
    } else {
        (0.0, 0, 0)
    };
    let dense = voxel_m > 0.0 && nxy * nxy * nz <= 1 << 33;
    let mut bits: Vec<u64> = if dense { vec![0u64; (nxy * nxy * nz).div_ceil(64)] } else { Vec::new() };
    let mut seen: HashMap<u64, (), FastHash> = HashMap::with_hasher(FastHash);
    let (cropf, invf) = (crop_m as f32, inv as f32);
    for (scan, pose) in scans {
        let rel = relative(reference, *pose);
        let (s, c) = rel.yaw.sin_cos();
        let (s, c, tx, ty) = (s as f32, c as f32, rel.x as f32, rel.y as f32);
        for (p, &l) in scan.xyz.iter().zip(&scan.labels) {
            let x = p[0] * c - p[1] * s + tx;
            let y = p[0] * s + p[1] * c + ty;
            if x * x + y * y > crop2 {
                continue;
            }
            if voxel_m > 0.0 {
                let ix = ((x + cropf) * invf) as usize;
                let iy = ((y + cropf) * invf) as usize;
                let zf = (p[2] as f64 - Z0) * inv;
                if dense && zf >= 0.0 && (zf as usize) < nz && ix < nxy && iy < nxy {
                    let k = ((zf as usize) * nxy + iy) * nxy + ix;
                    let (w, b) = (k >> 6, 1u64 << (k & 63));
                    if bits[w] & b != 0 {
                        continue;
                    }
                    bits[w] |= b;
                } else {
                    let q = |v: f64| ((v * inv).floor() as i64 + (1 << 20)) as u64 & 0x1F_FFFF;
                    let k = q(x as f64) | (q(y as f64) << 21) | (q(p[2] as f64) << 42);
                    if seen.insert(k, ()).is_some() {
                        continue;
                    }
                }
            }
            cloud.push([x, y, p[2]], l);
        }
    }
    cloud
}

/// A hasher for already well-mixed integer keys.
#[derive(Clone, Copy, Default)]
pub struct FastHash;

pub struct FastHasher(u64);

impl std::hash::Hasher for FastHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = noise::mix64(self.0 ^ *b as u64);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 ^= (v ^ (v >> 29)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    }
}

impl std::hash::BuildHasher for FastHash {
    type Hasher = FastHasher;
    fn build_hasher(&self) -> FastHasher {
        FastHasher(0)
    }
}

/// What [`simulate`] produced besides the files.
#[derive(Debug, Clone, Default, Serialize)]
pub struct DriveReport {
    pub route_m: f64,
    pub scans: usize,
    pub queries: usize,
    pub points_total: u64,
    pub primitives: usize,
    pub parked_cars: usize,
    pub moving_cars: usize,
    pub forest_trees: usize,
    #[serde(skip)]
    pub scene_seconds: f64,
    #[serde(skip)]
    pub cast_seconds: f64,
    /// Measured label accuracy (noisy == true label) over all scan points.
    pub label_accuracy: f64,
    /// The sensors drawn along the route (only with sensor randomisation).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub sensor_segments: Vec<SensorSegment>,
}

/// Simulates a drive and writes `out_dir/drive.json` and `out_dir/clouds/`.
/// `progress(done, total)` is called after each query.
pub fn simulate(
    world: &World,
    cfg: &DriveConfig,
    limits: &RouteLimits,
    out_dir: &Path,
    mut progress: impl FnMut(u64, u64),
) -> anyhow::Result<(DriveManifest, DriveReport)> {
    cfg.validate()?;
    let t0 = std::time::Instant::now();
    let lg = LineGraph::build(world, limits)?;
    let states =
        lg.route(cfg.route, cfg.length_m + cfg.submap_history_m + 2.0 * cfg.scan_every_m, cfg.seed)?;
    let traj = Trajectory::from_states(world, &lg, &states);
    let scene = Scene::build(world, &traj.pts, &cfg.scene_config())?;
    let mut report = DriveReport {
        route_m: traj.length_m(),
        primitives: scene.primitives(),
        parked_cars: scene.n_parked,
        moving_cars: scene.n_moving,
        forest_trees: scene.n_forest_trees,
        scene_seconds: t0.elapsed().as_secs_f64(),
        ..DriveReport::default()
    };
    let clouds = out_dir.join("clouds");
    std::fs::create_dir_all(&clouds).with_context(|| format!("cannot create {}", clouds.display()))?;

    let wanted = cfg.length_m + cfg.submap_history_m;
    let n_scans = (traj.length_m().min(wanted + 1e-6) / cfg.scan_every_m).floor() as usize + 1;
    let truth: Vec<Pose2> = (0..n_scans)
        .map(|k| {
            let (p, yaw) = traj.pose_at(k as f64 * cfg.scan_every_m);
            Pose2 { x: p[0], y: p[1], yaw }
        })
        .collect();
    let odom = odometry(&truth, cfg);
    // Reference scans of the queries.
    let per_query = ((cfg.query_every_m / cfg.scan_every_m).round() as usize).max(1);
    let first = ((cfg.submap_history_m / cfg.scan_every_m).ceil() as usize).min(n_scans.saturating_sub(1));
    let hist_scans = (cfg.submap_history_m / cfg.scan_every_m).floor() as usize;
    let refs: Vec<usize> = (first..n_scans).step_by(per_query).collect();
    let total = refs.len() as u64;
    // One ray table per sensor segment (one segment when the sensor is fixed), built when the
    // casting reaches it and dropped once every scan of it is cast.
    let segment_of = |k: usize| -> u64 {
        cfg.randomise_sensor.map_or(0, |r| ((k as f64 * cfg.scan_every_m) / r.every_m).floor() as u64)
    };
    let mut tables: std::collections::BTreeMap<u64, RayTable> = std::collections::BTreeMap::new();
    let threads = if cfg.threads == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        cfg.threads
    }
    .clamp(1, 64);
    let mut scratches: Vec<RayScratch> = (0..threads).map(|_| scene.scratch()).collect();
    let mut cache: VecDeque<(usize, Scan)> = VecDeque::new();
    let mut queries = Vec::with_capacity(refs.len());
    let (mut correct, mut labelled) = (0u64, 0u64);
    let t_cast = std::time::Instant::now();
    let mut next_cast = 0usize;
    let chunk = 4 * threads;
    let batch = 2 * threads;
    for (bi, group) in refs.chunks(batch).enumerate() {
        let q0 = bi * batch;
        let last = group[group.len() - 1];
        // Make sure scans up to r are cast (in parallel chunks).
        while next_cast <= last {
            let end = (next_cast + chunk).min(n_scans);
            let ids: Vec<usize> = (next_cast..end).collect();
            let first_segment = segment_of(next_cast);
            tables.retain(|seg, _| *seg >= first_segment);
            for seg in first_segment..=segment_of(end - 1) {
                if tables.contains_key(&seg) {
                    continue;
                }
                let table = match cfg.randomise_sensor {
                    None => RayTable::new(&cfg.sensor, &cfg.labels),
                    Some(r) => {
                        let drawn = r.draw(cfg.seed, seg);
                        let labels = LabelNoise { accuracy: drawn.label_accuracy, ..cfg.labels };
                        let table = RayTable::new(&drawn.sensor, &labels);
                        report.sensor_segments.push(drawn);
                        table
                    }
                };
                tables.insert(seg, table);
            }
            let out = cast_scans(&scene, &tables, &segment_of, &truth, &ids, &mut scratches, cfg.seed)?;
            for (k, s) in out {
                for (a, b) in s.labels.iter().zip(&s.truth_labels) {
                    correct += (a == b) as u64;
                    labelled += 1;
                }
                cache.push_back((k, s));
            }
            next_cast = end;
            report.scans = next_cast;
        }
        while cache.front().is_some_and(|(k, _)| *k + hist_scans < group[0]) {
            cache.pop_front();
        }
        // Submaps of the batch in parallel: accumulate with odometry, crop, voxelise, write.
        let cache_ref = &cache;
        let odom_ref = &odom;
        let build = |qi: usize, r: usize| -> anyhow::Result<usize> {
            let used: Vec<(&Scan, Pose2)> = cache_ref
                .iter()
                .rev()
                .filter(|(k, _)| *k <= r && *k + hist_scans >= r)
                .map(|(k, s)| (s, odom_ref[*k]))
                .collect();
            let cloud = accumulate(&used, odom_ref[r], cfg.crop_m, cfg.voxel_m);
            let (bin, lab) = l2rsi_core::lidar::write_kitti(&cloud);
            let stem = format!("{qi:06}");
            let bin_p = out_dir.join(format!("clouds/{stem}.bin"));
            let lab_p = out_dir.join(format!("clouds/{stem}.label"));
            std::fs::write(&bin_p, bin).with_context(|| format!("cannot write {}", bin_p.display()))?;
            std::fs::write(&lab_p, lab).with_context(|| format!("cannot write {}", lab_p.display()))?;
            Ok(cloud.len())
        };
        let mut counts: Vec<anyhow::Result<usize>> = Vec::with_capacity(group.len());
        std::thread::scope(|s| {
            let build = &build;
            let handles: Vec<_> = (0..threads)
                .map(|ti| {
                    s.spawn(move || {
                        group
                            .iter()
                            .enumerate()
                            .skip(ti)
                            .step_by(threads)
                            .map(|(j, &r)| (j, build(q0 + j, r)))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            let mut all: Vec<(usize, anyhow::Result<usize>)> = Vec::new();
            for h in handles {
                match h.join() {
                    Ok(v) => all.extend(v),
                    Err(_) => all.push((usize::MAX, Err(anyhow::anyhow!("a submap thread panicked")))),
                }
            }
            all.sort_by_key(|(j, _)| *j);
            counts.extend(all.into_iter().map(|(_, c)| c));
        });
        anyhow::ensure!(counts.len() == group.len(), "a submap thread failed");
        for (j, (&r, points)) in group.iter().zip(counts).enumerate() {
            let points = points?;
            let qi = q0 + j;
            let s_ref = r as f64 * cfg.scan_every_m;
            let err = cfg.heading_error_deg.to_radians();
            let mag = truth[r].yaw
                + if err > 0.0 {
                    (noise::unit(noise::hash3(cfg.seed, 0x3A6, qi as u64)) * 2.0 - 1.0) * err
                } else {
                    0.0
                };
            report.points_total += points as u64;
            queries.push(DriveQuery {
                seq: qi as u64,
                timestamp_s: s_ref / cfg.speed_mps,
                cloud: format!("clouds/{qi:06}.bin"),
                labels: format!("clouds/{qi:06}.label"),
                points,
                truth: truth[r],
                mag_yaw: wrap(mag),
                odom: odom[r],
                distance_m: s_ref - refs[0] as f64 * cfg.scan_every_m,
            });
            progress(qi as u64 + 1, total);
        }
    }
    report.cast_seconds = t_cast.elapsed().as_secs_f64();
    report.queries = queries.len();
    report.label_accuracy = if labelled > 0 { correct as f64 / labelled as f64 } else { 1.0 };
    let params = manifest_params(cfg, limits, &report)?;
    let manifest = DriveManifest {
        format: DRIVE_FORMAT.to_string(),
        epsg: world.crs.epsg(),
        name: cfg.name.clone(),
        seed: cfg.seed,
        params,
        queries,
    };
    manifest.save(out_dir)?;
    Ok((manifest, report))
}

/// Odometry poses of the scans: an arbitrary start, then the true increments with the drift
/// model of `cfg.odom` (a scale and a yaw bias drawn once, Gaussian noise per increment).
fn odometry(truth: &[Pose2], cfg: &DriveConfig) -> Vec<Pose2> {
    let n_scans = truth.len();
    let mut rng = noise::rng_for(cfg.seed, 0x0D0, 0);
    let mut odom = Vec::with_capacity(n_scans);
    odom.push(Pose2 {
        x: rng.random_range(-1000.0..1000.0),
        y: rng.random_range(-1000.0..1000.0),
        yaw: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
    });
    let on = cfg.odom;
    let scale =
        1.0 + if on.scale_bias > 0.0 { rng.random_range(-on.scale_bias..=on.scale_bias) } else { 0.0 };
    let yaw_bias = if on.yaw_bias_deg_per_m > 0.0 {
        rng.random_range(-on.yaw_bias_deg_per_m..=on.yaw_bias_deg_per_m).to_radians()
    } else {
        0.0
    };
    for k in 1..n_scans {
        let d = relative(truth[k - 1], truth[k]);
        let len = d.x.hypot(d.y);
        let g = |h: u64| gauss(noise::hash3(cfg.seed, 0x0D1 + h, k as u64));
        let noisy = Pose2 {
            x: d.x * scale + g(0) * on.trans_sigma * len,
            y: d.y * scale + g(1) * on.trans_sigma * len,
            yaw: d.yaw + yaw_bias * len + g(2) * on.yaw_sigma_deg_per_sqrt_m.to_radians() * len.sqrt(),
        };
        let prev = odom[k - 1];
        odom.push(compose(prev, noisy));
    }
    odom
}

/// Casts the scans `ids`, spread over one thread per scratch buffer; returns them in `ids` order.
fn cast_scans(
    scene: &Scene,
    tables: &std::collections::BTreeMap<u64, RayTable>,
    segment_of: &(dyn Fn(usize) -> u64 + Sync),
    truth: &[Pose2],
    ids: &[usize],
    scratches: &mut [RayScratch],
    seed: u64,
) -> anyhow::Result<Vec<(usize, Scan)>> {
    let threads = scratches.len();
    let mut out: Vec<(usize, Scan)> = Vec::with_capacity(ids.len());
    std::thread::scope(|s| {
        let handles: Vec<_> = scratches
            .iter_mut()
            .enumerate()
            .map(|(ti, sc)| {
                let (scene, truth) = (&scene, &truth);
                s.spawn(move || {
                    ids.iter()
                        .skip(ti)
                        .step_by(threads)
                        .filter_map(|&k| {
                            let table = tables.get(&segment_of(k))?;
                            Some((k, cast_scan(scene, table, truth[k], seed, k as u64, sc)))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            if let Ok(v) = h.join() {
                out.extend(v);
            }
        }
    });
    anyhow::ensure!(out.len() == ids.len(), "a ray-casting thread failed");
    out.sort_by_key(|(k, _)| *k);
    Ok(out)
}

/// The settings written into drive.json: the drive configuration, the route limits and the report.
fn manifest_params(
    cfg: &DriveConfig,
    limits: &RouteLimits,
    report: &DriveReport,
) -> anyhow::Result<serde_json::Value> {
    let mut params = serde_json::to_value(cfg)?;
    if let Some(o) = params.as_object_mut() {
        o.insert(
            "route_limits".into(),
            serde_json::json!({
                "bbox": limits.bbox,
                "exclude_points": limits.exclude.len(),
                "exclude_radius_m": limits.exclude_radius_m,
            }),
        );
        o.insert("report".into(), serde_json::to_value(report)?);
    }
    Ok(params)
}
