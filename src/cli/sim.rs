//! `l2rsi sim …` subcommands (mounted by the main CLI).

use crate::geo::UtmCrs;
use crate::raster::Bounds;
use crate::semantics::CLASS_NAMES;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use l2rsi_sim::drive::labels::LabelNoise;
use l2rsi_sim::drive::route::{RouteLimits, RouteMode};
use l2rsi_sim::drive::simulate::{DriveConfig, OdomNoise, Sensor, SensorPreset, SensorRandomisation};
use l2rsi_sim::gap::TemporalGap;
use l2rsi_sim::osm::OsmData;
use l2rsi_sim::satellite::{self, FlawConfig, SatelliteConfig};
use l2rsi_sim::world::{World, WorldConfig};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Build a 2.5D world from an OpenStreetMap extract and render its satellite semantic raster.
    ///
    /// Writes into OUT_DIR: world.json (map time), world_drive.json (after the temporal gap),
    /// satellite.tif (uint8 GeoTIFF with segmentation flaws), preview.png (+ .pgw) and
    /// summary.json; with --write-clean also satellite_clean.tif.
    World(WorldArgs),
    /// Simulate a LiDAR drive through a drive-time world (`world_drive.json` of `sim world`).
    ///
    /// Writes OUT_DIR/drive.json (queries with truth, magnetometer and odometry poses) and
    /// OUT_DIR/clouds/NNNNNN.bin + .label (SemanticKITTI, each submap in base_link of its
    /// latest scan); with --side-by-side N and --raster, N comparison PNGs into
    /// OUT_DIR/side_by_side/.
    Drive(DriveArgs),
}

/// `l2rsi sim world`.
#[derive(Debug, clap::Args)]
pub struct WorldArgs {
    /// The OpenStreetMap extract: `.osm.pbf`, `.osm` (XML) or `.osm.gz` (gzip-compressed XML).
    #[arg(long)]
    pub osm: PathBuf,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out_dir: PathBuf,
    /// Raster pixel size in metres.
    #[arg(long, default_value_t = 0.5)]
    pub pixel_m: f64,
    /// Seed of every random choice (heights, street trees, flaws, gap).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seed of the temporal gap alone (which buildings, trees and road ways change), default
    /// `--seed`: several gaps of one severity over one world, whose drives then serve them all
    /// (the gap table's realisations).
    #[arg(long)]
    pub gap_seed: Option<u64>,
    /// Crop in WGS84: `min_lon,min_lat,max_lon,max_lat`.
    #[arg(long, conflicts_with = "bbox_utm", allow_hyphen_values = true)]
    pub bbox: Option<String>,
    /// Crop in the world's UTM zone (see --epsg): `min_e,min_n,max_e,max_n`.
    #[arg(long, allow_hyphen_values = true)]
    pub bbox_utm: Option<String>,
    /// UTM zone to build in (EPSG 326zz/327zz); default: the zone of the data (or crop) centre.
    #[arg(long)]
    pub epsg: Option<u32>,
    #[command(flatten)]
    pub flaws: FlawArgs,
    #[command(flatten)]
    pub gap: GapArgs,
    /// Leave every building out of the world and the raster (a roads-only map: a region whose map
    /// source holds few buildings).
    #[arg(long)]
    pub no_buildings: bool,
    /// Do not add sidewalk bands beside urban roads that OSM leaves untagged.
    #[arg(long)]
    pub no_synthetic_sidewalks: bool,
    /// Share of urban road sides lined with synthetic street trees (where OSM maps none).
    #[arg(long, default_value_t = WorldConfig::default().street_tree_share)]
    pub street_tree_share: f64,
    /// Vegetation share of unmapped gardens in residential land.
    #[arg(long, default_value_t = WorldConfig::default().garden_share)]
    pub garden_share: f64,
    /// Longest side of the preview PNG in pixels.
    #[arg(long, default_value_t = 4096)]
    pub preview_px: usize,
    /// Also write the flawless raster as satellite_clean.tif.
    #[arg(long)]
    pub write_clean: bool,
}

/// The segmentation flaws painted into the satellite raster.
#[derive(Debug, clap::Args)]
#[group(id = "flaw_args")]
pub struct FlawArgs {
    /// Render without segmentation flaws (ignores the flaw settings).
    #[arg(long)]
    pub no_flaws: bool,
    /// Largest displacement of class boundaries, metres.
    #[arg(long, default_value_t = FlawConfig::default().edge_warp_m)]
    pub edge_warp_m: f64,
    /// Feature size of the boundary displacement, metres.
    #[arg(long, default_value_t = FlawConfig::default().edge_warp_scale_m)]
    pub edge_warp_scale_m: f64,
    /// Probability that a boundary pixel takes its neighbour's class.
    #[arg(long, default_value_t = FlawConfig::default().boundary_flip)]
    pub boundary_flip: f64,
    /// Misclassified blobs per hectare.
    #[arg(long, default_value_t = FlawConfig::default().blobs_per_ha)]
    pub blobs_per_ha: f64,
    /// Largest blob radius, metres (smallest: 0.6 m).
    #[arg(long, default_value_t = FlawConfig::default().blob_radius_m[1])]
    pub blob_radius_max_m: f64,
}

impl From<&FlawArgs> for FlawConfig {
    fn from(a: &FlawArgs) -> Self {
        if a.no_flaws {
            return FlawConfig::none();
        }
        FlawConfig {
            edge_warp_m: a.edge_warp_m,
            edge_warp_scale_m: a.edge_warp_scale_m,
            boundary_flip: a.boundary_flip,
            blobs_per_ha: a.blobs_per_ha,
            blob_radius_m: [
                FlawConfig::default().blob_radius_m[0].min(a.blob_radius_max_m),
                a.blob_radius_max_m,
            ],
        }
    }
}

/// What changes between map time and drive time.
#[derive(Debug, clap::Args)]
#[group(id = "gap_args")]
pub struct GapArgs {
    /// Share of buildings demolished between map and drive.
    #[arg(long, default_value_t = TemporalGap::default().buildings_removed)]
    pub gap_buildings_removed: f64,
    /// Share of buildings built between map and drive.
    #[arg(long, default_value_t = TemporalGap::default().buildings_added)]
    pub gap_buildings_added: f64,
    /// Share of trees felled between map and drive.
    #[arg(long, default_value_t = TemporalGap::default().trees_removed)]
    pub gap_trees_removed: f64,
    /// Share of trees planted between map and drive.
    #[arg(long, default_value_t = TemporalGap::default().trees_added)]
    pub gap_trees_added: f64,
    /// Share of road ways built between map and drive (missing from the map).
    #[arg(long, default_value_t = 0.0)]
    pub gap_roads_added: f64,
    /// Share of road ways removed between map and drive (still on the map).
    #[arg(long, default_value_t = 0.0)]
    pub gap_roads_removed: f64,
    /// Share of road ways re-aligned (drawn up to 4 m off on the map).
    #[arg(long, default_value_t = 0.0)]
    pub gap_roads_realigned: f64,
    /// The whole gap as one severity: 1 = two real OpenStreetMap snapshots three years apart
    /// (5 % of buildings and 15 % of road ways differ), 0 = none, 2 = twice that. Overrides
    /// every --gap-* share.
    #[arg(long)]
    pub gap_severity: Option<f64>,
    /// Put the whole gap on the map side: the drive-time world is the extract as it is and the
    /// raster shows the changed one (buildings and trees too), so drives of one world serve maps
    /// of every gap severity (the benchmark's gap table).
    #[arg(long)]
    pub gap_on_map: bool,
}

impl GapArgs {
    fn gap(&self) -> anyhow::Result<TemporalGap> {
        let gap = match self.gap_severity {
            Some(s) => {
                anyhow::ensure!(
                    s.is_finite() && (0.0..=10.0).contains(&s),
                    "--gap-severity must be in [0, 10]"
                );
                TemporalGap::with_severity(s)
            }
            None => TemporalGap {
                buildings_removed: self.gap_buildings_removed,
                buildings_added: self.gap_buildings_added,
                trees_removed: self.gap_trees_removed,
                trees_added: self.gap_trees_added,
                roads_added: self.gap_roads_added,
                roads_removed: self.gap_roads_removed,
                roads_realigned: self.gap_roads_realigned,
                ..TemporalGap::none()
            },
        };
        gap.validate()?;
        Ok(gap)
    }
}

/// `l2rsi sim drive`.
#[derive(Debug, clap::Args)]
pub struct DriveArgs {
    /// The drive-time world (`world_drive.json`).
    #[arg(long)]
    pub world: PathBuf,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out_dir: PathBuf,
    /// Name written into drive.json (default: the output folder's name).
    #[arg(long)]
    pub name: Option<String>,
    /// Seed of the route, the scene's traffic and every noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Distance covered by queries, metres.
    #[arg(long, default_value_t = 5000.0)]
    pub length_m: f64,
    /// How the route is chosen on the road graph.
    #[arg(long, value_enum, default_value_t = RouteMode::RandomWalk)]
    pub route: RouteMode,
    /// A query (submap) every this many metres.
    #[arg(long, default_value_t = 5.0)]
    pub query_every_m: f64,
    /// Each submap accumulates the scans of the last this many metres.
    #[arg(long, default_value_t = DriveConfig::default().submap_history_m)]
    pub submap_history_m: f64,
    /// A scan every this many metres (1 m = 10 Hz at 36 km/h).
    #[arg(long, default_value_t = DriveConfig::default().scan_every_m)]
    pub scan_every_m: f64,
    /// Vehicle speed (for timestamps only), m/s.
    #[arg(long, default_value_t = DriveConfig::default().speed_mps)]
    pub speed_mps: f64,
    #[command(flatten)]
    pub sensor: SensorArgs,
    #[command(flatten)]
    pub labels: LabelNoiseArgs,
    /// Magnetometer heading error: uniform ± this many degrees.
    #[arg(long, default_value_t = 10.0)]
    pub heading_error_deg: f64,
    #[command(flatten)]
    pub odom: OdomNoiseArgs,
    /// Parked cars per km of kerb (urban streets); label 10 (car), ignored by the BEV.
    #[arg(long, default_value_t = DriveConfig::default().parked_cars_per_km)]
    pub cars_per_km: f64,
    /// Other traffic per km of lane (frozen in place; label 252).
    #[arg(long, default_value_t = DriveConfig::default().moving_cars_per_km)]
    pub moving_cars_per_km: f64,
    /// Share of beams that pass through a tree crown (foliage gaps).
    #[arg(long, default_value_t = DriveConfig::default().crown_porosity)]
    pub crown_porosity: f64,
    /// Voxel size of the submap down-sampling, metres (0 = keep every point).
    #[arg(long, default_value_t = DriveConfig::default().voxel_m)]
    pub voxel_m: f64,
    /// Drop points further than this from the reference scan, metres (a 60 m BEV square at any
    /// heading lies within 42.43 m).
    #[arg(long, default_value_t = DriveConfig::default().crop_m)]
    pub crop_m: f64,
    /// Another drive (drive.json or its folder) whose queries this drive must stay away from.
    #[arg(long, num_args = 1..)]
    pub exclude_near: Vec<PathBuf>,
    /// How far from those queries this drive stays, metres.
    #[arg(long, default_value_t = 200.0)]
    pub exclude_radius_m: f64,
    /// Keep the route inside `min_e,min_n,max_e,max_n` (the world's CRS).
    #[arg(long, allow_hyphen_values = true)]
    pub bbox_utm: Option<String>,
    /// Ray-casting threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write this many side-by-side PNGs (needs --raster).
    #[arg(long, default_value_t = 0)]
    pub side_by_side: usize,
    /// The map raster (satellite.tif) for --side-by-side.
    #[arg(long)]
    pub raster: Option<PathBuf>,
}

/// The simulated LiDAR: a preset, and what of it to override.
#[derive(Debug, clap::Args)]
#[group(id = "sensor_args")]
pub struct SensorArgs {
    /// The sensor's scan pattern and defaults.
    #[arg(long, value_enum, default_value_t = SensorPreset::Os1_64)]
    pub sensor: SensorPreset,
    /// Number of beams (default: the preset's).
    #[arg(long)]
    pub beams: Option<usize>,
    /// Upper edge of the vertical field of view, degrees above horizontal (default: preset).
    #[arg(long, allow_hyphen_values = true)]
    pub vfov_up_deg: Option<f64>,
    /// Lower edge of the vertical field of view, degrees below horizontal (default: preset).
    #[arg(long, allow_hyphen_values = true)]
    pub vfov_down_deg: Option<f64>,
    /// Columns per revolution (default: the preset's).
    #[arg(long)]
    pub azimuth_steps: Option<usize>,
    /// Longest range, metres.
    #[arg(long, default_value_t = 100.0)]
    pub max_range_m: f64,
    /// Mounting height above the road, metres.
    #[arg(long, default_value_t = 1.8)]
    pub sensor_height_m: f64,
    /// Range noise σ, metres.
    #[arg(long, default_value_t = 0.02)]
    pub range_noise_m: f64,
    /// For training data: draw a new LiDAR every this many metres (beams 16–128, any preset's
    /// field of view ±3°, 512–2048 columns, range 60–120 m, mounting height 1.5–2.2 m, label
    /// accuracy 0.80–0.95; the drawn sensors are listed in drive.json). 0 = the one sensor above.
    #[arg(long, default_value_t = 0.0)]
    pub randomise_sensor_every_m: f64,
}

impl From<&SensorArgs> for Sensor {
    fn from(a: &SensorArgs) -> Self {
        let mut s = Sensor::preset(a.sensor);
        s.beams = a.beams.unwrap_or(s.beams);
        s.vfov_up_deg = a.vfov_up_deg.unwrap_or(s.vfov_up_deg);
        s.vfov_down_deg = a.vfov_down_deg.unwrap_or(s.vfov_down_deg);
        s.azimuth_steps = a.azimuth_steps.unwrap_or(s.azimuth_steps);
        s.max_range_m = a.max_range_m;
        s.height_m = a.sensor_height_m;
        s.range_noise_m = a.range_noise_m;
        s
    }
}

/// Errors of the simulated point-label segmentation.
#[derive(Debug, clap::Args)]
#[group(id = "label_noise_args")]
pub struct LabelNoiseArgs {
    /// Target point-label accuracy of the simulated segmentation (1 = perfect labels).
    #[arg(long, default_value_t = LabelNoise::default().accuracy)]
    pub label_accuracy: f64,
    /// Boundary points (within ~1 m of another class) are this many times likelier mislabelled.
    #[arg(long, default_value_t = LabelNoise::default().boundary_factor)]
    pub label_boundary_factor: f64,
}

impl From<&LabelNoiseArgs> for LabelNoise {
    fn from(a: &LabelNoiseArgs) -> Self {
        LabelNoise {
            accuracy: a.label_accuracy,
            boundary_factor: a.label_boundary_factor,
            ..LabelNoise::default()
        }
    }
}

/// Odometry drift: per-increment noise and biases drawn once per drive.
#[derive(Debug, clap::Args)]
#[group(id = "odom_noise_args")]
pub struct OdomNoiseArgs {
    /// Odometry: σ of each increment's translation error, share of its length.
    #[arg(long, default_value_t = OdomNoise::default().trans_sigma)]
    pub odom_trans_sigma: f64,
    /// Odometry: σ of each increment's yaw error, degrees per √m (random walk).
    #[arg(long, default_value_t = OdomNoise::default().yaw_sigma_deg_per_sqrt_m)]
    pub odom_yaw_sigma_deg: f64,
    /// Odometry: largest scale bias (uniform ±, drawn once), share of distance.
    #[arg(long, default_value_t = OdomNoise::default().scale_bias)]
    pub odom_scale_bias: f64,
    /// Odometry: largest yaw bias (uniform ±, drawn once), degrees per metre.
    #[arg(long, default_value_t = OdomNoise::default().yaw_bias_deg_per_m)]
    pub odom_yaw_bias_deg_per_m: f64,
}

impl From<&OdomNoiseArgs> for OdomNoise {
    fn from(a: &OdomNoiseArgs) -> Self {
        OdomNoise {
            trans_sigma: a.odom_trans_sigma,
            yaw_sigma_deg_per_sqrt_m: a.odom_yaw_sigma_deg,
            scale_bias: a.odom_scale_bias,
            yaw_bias_deg_per_m: a.odom_yaw_bias_deg_per_m,
        }
    }
}

fn parse4(s: &str, what: &str) -> anyhow::Result<[f64; 4]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what} {s:?}: expected four comma-separated numbers"))?;
    let [a, b, c, d] = v[..] else { anyhow::bail!("{what} {s:?}: expected four numbers, got {}", v.len()) };
    anyhow::ensure!(a < c && b < d, "{what} {s:?}: min must be below max");
    Ok([a, b, c, d])
}

fn bar(len: u64, msg: &'static str) -> ProgressBar {
    let style =
        crate::progress::style("{msg:>10} [{elapsed_precise}] {wide_bar} {pos}/{len} {rate:>9} ETA {eta}");
    ProgressBar::new(len).with_style(style).with_message(msg)
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::World(args) => run_world(&args),
        SimCommand::Drive(args) => run_drive(&args),
    }
}

/// `sim world`: read the extract, build the world, derive its drive-time version, paint the
/// satellite raster, write everything and a summary.
fn run_world(a: &WorldArgs) -> anyhow::Result<()> {
    let t_all = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("cannot create {}", a.out_dir.display()))?;
    let (data, stray_nodes) = read_osm(&a.osm)?;
    let (crs, crop) = world_crs_and_crop(a, &data)?;
    let wcfg = WorldConfig {
        seed: a.seed,
        crs: Some(crs),
        crop,
        synthetic_sidewalks: !a.no_synthetic_sidewalks,
        street_tree_share: a.street_tree_share,
        garden_share: a.garden_share,
        ..WorldConfig::default()
    };
    let mut world = build_world(&data, &wcfg)?;
    drop(data);
    if a.no_buildings {
        println!("--no-buildings: leaving out {} buildings", world.buildings.len());
        world.buildings.clear();
    }
    if world.roads.is_empty() {
        anyhow::bail!(
            "the world has no roads ({} buildings): nothing drivable of the extract lies inside its \
             bounds in EPSG:{} (check --bbox / --bbox-utm, and give --epsg with --bbox-utm)",
            world.buildings.len(),
            crs.epsg()
        );
    }
    let gap = a.gap.gap()?;
    let gap_seed = a.gap_seed.unwrap_or(a.seed);
    // The map is painted from the map-time roads; the drive keeps the roads it is routed on.
    let (world, drive) = if a.gap.gap_on_map {
        (gap.apply(&gap.map_roads(world.clone(), gap_seed), gap_seed), world)
    } else {
        let drive = gap.apply(&world, gap_seed);
        (gap.map_roads(world, gap_seed), drive)
    };
    write_worlds(&world, &drive, &a.out_dir)?;
    let scfg = SatelliteConfig { pixel_m: a.pixel_m, seed: a.seed, flaws: FlawConfig::from(&a.flaws) };
    let raster =
        paint_satellite(&world, &scfg, a.write_clean.then(|| a.out_dir.join("satellite_clean.tif")))?;

    let t = Instant::now();
    let tif = a.out_dir.join("satellite.tif");
    crate::raster::geotiff::write(&raster, &tif)?;
    let (pw, ph) = l2rsi_sim::preview::write_preview(&raster, &a.out_dir.join("preview.png"), a.preview_px)?;
    println!("wrote {} and preview.png ({pw} × {ph}) in {:.1} s", tif.display(), t.elapsed().as_secs_f64());

    let b = raster.bounds();
    let shares = satellite::class_shares(&raster);
    println!(
        "raster {} × {} px at {} m, EPSG:{}, bounds E {:.1}–{:.1} N {:.1}–{:.1} ({:.2} km²)",
        raster.width,
        raster.height,
        a.pixel_m,
        raster.crs.epsg(),
        b.min_e,
        b.max_e,
        b.min_n,
        b.max_n,
        (b.max_e - b.min_e) * (b.max_n - b.min_n) / 1e6
    );
    let share_text: Vec<String> =
        CLASS_NAMES.iter().zip(shares).map(|(n, s)| format!("{n} {:.2} %", s * 100.0)).collect();
    println!("class shares: {}", share_text.join(", "));

    let summary = serde_json::json!({
        "osm": a.osm.display().to_string(),
        "stray_nodes_dropped": stray_nodes,
        "epsg": raster.crs.epsg(),
        "width": raster.width,
        "height": raster.height,
        "pixel_m": a.pixel_m,
        "bounds": b,
        "class_shares": CLASS_NAMES.iter().zip(shares).map(|(n, s)| (n.to_string(), s)).collect::<std::collections::BTreeMap<_, _>>(),
        "world": world.stats(),
        "world_config": wcfg,
        "satellite": scfg,
        "gap": gap,
        "gap_seed": gap_seed,
        "seconds": t_all.elapsed().as_secs_f64(),
    });
    std::fs::write(a.out_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    println!("done in {:.1} s", t_all.elapsed().as_secs_f64());
    Ok(())
}

/// Reads the extract with a spinner counting elements.
/// The extract, with the stray nodes of a header-less one dropped (and how many).
fn read_osm(osm: &Path) -> anyhow::Result<(OsmData, usize)> {
    let t = Instant::now();
    let spinner = ProgressBar::new_spinner()
        .with_style(
            ProgressStyle::with_template("{spinner} {msg} {pos} elements [{elapsed_precise}] {rate}")
                .map(|s| {
                    s.with_key("rate", |st: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = w.write_str(&crate::progress::format_rate(st.per_sec()));
                    })
                })
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        )
        .with_message(format!("reading {}", osm.display()));
    spinner.enable_steady_tick(Duration::from_millis(200));
    let mut data = OsmData::read_path(osm, |n| spinner.set_position(n))?;
    spinner.finish_and_clear();
    let strays = data.drop_stray_nodes(STRAY_MARGIN_M);
    if strays > 0 {
        eprintln!(
            "warning: dropped {strays} nodes more than {} km outside the dense core of {} (the extract has no header bounding box)",
            STRAY_MARGIN_M / 1000.0,
            osm.display()
        );
    }
    println!(
        "read {}: {} nodes, {} ways, {} multipolygons in {:.1} s",
        osm.display(),
        data.nodes.len(),
        data.ways.len(),
        data.relations.len(),
        t.elapsed().as_secs_f64()
    );
    Ok((data, strays))
}

/// Nodes this far outside the dense core of a header-less extract are strays (dropped).
const STRAY_MARGIN_M: f64 = 5_000.0;

/// The UTM zone to build in (--epsg, else the zone of the crop's or the data's centre) and the
/// crop in it (--bbox in WGS84, or --bbox-utm).
fn world_crs_and_crop(a: &WorldArgs, data: &OsmData) -> anyhow::Result<(UtmCrs, Option<Bounds>)> {
    let lonlat = a.bbox.as_deref().map(|s| parse4(s, "--bbox")).transpose()?;
    let crs = match (a.epsg, lonlat) {
        (Some(e), _) => UtmCrs::from_epsg(e)?,
        (None, Some(b)) => UtmCrs::for_lon_lat((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0),
        // A UTM box says nothing of its zone: take the zone that holds most of the data.
        (None, None) if a.bbox_utm.is_some() => {
            data.dominant_zone().context("the extract holds no ways with known nodes")?
        }
        (None, None) => {
            let ext = data.data_extent().context("the extract holds no ways with known nodes")?;
            UtmCrs::for_lon_lat((ext.0 + ext.2) / 2.0, (ext.1 + ext.3) / 2.0)
        }
    };
    let crop = match (lonlat, a.bbox_utm.as_deref()) {
        (Some(b), _) => {
            let pts = [(b[0], b[1]), (b[2], b[1]), (b[0], b[3]), (b[2], b[3])]
                .map(|(lo, la)| crs.from_lon_lat(lo, la));
            Some(Bounds {
                min_e: pts.iter().map(|p| p.0).fold(f64::MAX, f64::min),
                min_n: pts.iter().map(|p| p.1).fold(f64::MAX, f64::min),
                max_e: pts.iter().map(|p| p.0).fold(f64::MIN, f64::max),
                max_n: pts.iter().map(|p| p.1).fold(f64::MIN, f64::max),
            })
        }
        (None, Some(s)) => {
            let b = parse4(s, "--bbox-utm")?;
            Some(Bounds { min_e: b[0], min_n: b[1], max_e: b[2], max_n: b[3] })
        }
        (None, None) => None,
    };
    Ok((crs, crop))
}

/// Builds the map-time world and prints what it holds.
fn build_world(data: &OsmData, wcfg: &WorldConfig) -> anyhow::Result<World> {
    let t = Instant::now();
    let world = World::from_osm(data, wcfg)?;
    let stats = world.stats();
    println!(
        "world in {:.1} s: {} roads ({:.1} km), {} paths ({:.1} km synthetic sidewalk), {} buildings \
         ({} with height, {} with levels), {} vegetation areas, {} paved areas, {} trees ({} OSM, {} synthetic), \
         graph {} nodes / {} edges",
        t.elapsed().as_secs_f64(),
        stats.roads,
        stats.road_km,
        stats.paths,
        stats.synthetic_sidewalk_km,
        stats.buildings,
        stats.buildings_height_tag,
        stats.buildings_levels,
        stats.vegetation_areas,
        stats.paved_areas,
        stats.trees_osm + stats.trees_synthetic,
        stats.trees_osm,
        stats.trees_synthetic,
        stats.graph_nodes,
        stats.graph_edges,
    );
    Ok(world)
}

/// Writes world.json and the drive-time world after the temporal gap, world_drive.json.
fn write_worlds(world: &World, drive: &World, out_dir: &Path) -> anyhow::Result<()> {
    let t = Instant::now();
    world.save_json(&out_dir.join("world.json"))?;
    drive.save_json(&out_dir.join("world_drive.json"))?;
    println!(
        "drive-time world: {} → {} buildings, {} → {} trees, {} → {} road ways; worlds written in {:.1} s",
        world.buildings.len(),
        drive.buildings.len(),
        world.trees.len(),
        drive.trees.len(),
        world.roads.len(),
        drive.roads.len(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Paints the clean raster (written to `clean_path` when given), then its segmentation flaws.
fn paint_satellite(
    world: &World,
    scfg: &SatelliteConfig,
    clean_path: Option<PathBuf>,
) -> anyhow::Result<l2rsi_core::raster::SemanticRaster> {
    let t = Instant::now();
    let pb = bar(0, "paint");
    let mut raster = satellite::render_clean(world, None, scfg.pixel_m, &pb)?;
    pb.finish_and_clear();
    println!("painted {} × {} px in {:.1} s", raster.width, raster.height, t.elapsed().as_secs_f64());
    if let Some(path) = clean_path {
        crate::raster::geotiff::write(&raster, path)?;
    }
    if !scfg.flaws.is_none() {
        let t = Instant::now();
        let pb = bar(0, "flaws");
        satellite::apply_flaws(&mut raster, &scfg.flaws, scfg.seed, &pb);
        pb.finish_and_clear();
        println!("flaws applied in {:.1} s", t.elapsed().as_secs_f64());
    }
    Ok(raster)
}

/// `sim drive`: load the world, pick a route, cast the scans, write the drive and, on request,
/// side-by-side images against the map raster.
fn run_drive(a: &DriveArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.side_by_side == 0 || a.raster.is_some(), "--side-by-side needs --raster satellite.tif");
    anyhow::ensure!(
        a.exclude_radius_m.is_finite() && a.exclude_radius_m >= 0.0,
        "--exclude-radius-m must be ≥ 0"
    );
    let t_all = Instant::now();
    std::fs::create_dir_all(&a.out_dir).with_context(|| format!("cannot create {}", a.out_dir.display()))?;
    let t = Instant::now();
    let w = World::load_json(&a.world).with_context(|| format!("cannot load world {}", a.world.display()))?;
    println!(
        "loaded {} in {:.1} s: {} roads, {} buildings, {} trees, graph {} nodes / {} edges",
        a.world.display(),
        t.elapsed().as_secs_f64(),
        w.roads.len(),
        w.buildings.len(),
        w.trees.len(),
        w.graph.nodes.len(),
        w.graph.edges.len()
    );
    let limits = route_limits(a, &w)?;
    let name = a.name.clone().unwrap_or_else(|| {
        a.out_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "drive".into())
    });
    let cfg = DriveConfig {
        name,
        seed: a.seed,
        length_m: a.length_m,
        route: a.route,
        query_every_m: a.query_every_m,
        submap_history_m: a.submap_history_m,
        scan_every_m: a.scan_every_m,
        speed_mps: a.speed_mps,
        sensor: Sensor::from(&a.sensor),
        randomise_sensor: (a.sensor.randomise_sensor_every_m != 0.0).then(|| SensorRandomisation {
            every_m: a.sensor.randomise_sensor_every_m,
            ..SensorRandomisation::default()
        }),
        labels: LabelNoise::from(&a.labels),
        heading_error_deg: a.heading_error_deg,
        odom: OdomNoise::from(&a.odom),
        voxel_m: a.voxel_m,
        crop_m: a.crop_m,
        parked_cars_per_km: a.cars_per_km,
        moving_cars_per_km: a.moving_cars_per_km,
        crown_porosity: a.crown_porosity,
        threads: a.threads,
    };
    let pb = bar(0, "submaps");
    let (manifest, report) = l2rsi_sim::drive::simulate::simulate(&w, &cfg, &limits, &a.out_dir, |d, n| {
        pb.set_length(n);
        pb.set_position(d);
    })?;
    pb.finish_and_clear();
    let n = manifest.queries.len().max(1) as f64;
    println!(
        "route {:.0} m, {} scans, {} queries; scene ({} primitives: {} parked + {} moving cars, {} forest trees) in {:.1} s",
        report.route_m,
        report.scans,
        report.queries,
        report.primitives,
        report.parked_cars,
        report.moving_cars,
        report.forest_trees,
        report.scene_seconds
    );
    println!(
        "simulated in {:.1} s: {:.1} submaps/s, {:.0} points per submap, label accuracy {:.3}",
        report.cast_seconds,
        report.queries as f64 / report.cast_seconds.max(1e-9),
        report.points_total as f64 / n,
        report.label_accuracy
    );
    if let (true, Some(raster)) = (a.side_by_side > 0, &a.raster) {
        write_side_by_side(&manifest, &a.out_dir, raster, a.side_by_side)?;
    }
    println!("wrote {} in {:.1} s", a.out_dir.join("drive.json").display(), t_all.elapsed().as_secs_f64());
    Ok(())
}

/// Where the route may go: inside --bbox-utm, away from the queries of --exclude-near drives.
fn route_limits(a: &DriveArgs, w: &World) -> anyhow::Result<RouteLimits> {
    let mut exclude = Vec::new();
    for p in &a.exclude_near {
        let (m, _) = l2rsi_core::drive::DriveManifest::load(p)?;
        anyhow::ensure!(
            m.epsg == w.crs.epsg(),
            "{}: drive is in EPSG:{}, the world in EPSG:{}",
            p.display(),
            m.epsg,
            w.crs.epsg()
        );
        exclude.extend(m.queries.iter().map(|q| [q.truth.x, q.truth.y]));
    }
    let bbox = a
        .bbox_utm
        .as_deref()
        .map(|s| {
            parse4(s, "--bbox-utm").map(|b| Bounds { min_e: b[0], min_n: b[1], max_e: b[2], max_n: b[3] })
        })
        .transpose()?;
    Ok(RouteLimits { bbox, exclude, exclude_radius_m: a.exclude_radius_m })
}

/// `count` PNGs of satellite crop beside LiDAR BEV, spread evenly over the drive.
fn write_side_by_side(
    manifest: &l2rsi_core::drive::DriveManifest,
    out_dir: &Path,
    raster: &Path,
    count: usize,
) -> anyhow::Result<()> {
    let r = crate::raster::geotiff::read(raster)
        .with_context(|| format!("cannot read raster {}", raster.display()))?;
    anyhow::ensure!(
        r.crs.epsg() == manifest.epsg,
        "raster is EPSG:{}, the drive EPSG:{}",
        r.crs.epsg(),
        manifest.epsg
    );
    let dir = out_dir.join("side_by_side");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let k = count.min(manifest.queries.len());
    for i in 0..k {
        let qi = if k <= 1 { 0 } else { i * (manifest.queries.len() - 1) / (k - 1) };
        let q = &manifest.queries[qi];
        let bin = std::fs::read(out_dir.join(&q.cloud))?;
        let lab = std::fs::read(out_dir.join(&q.labels))?;
        let parsed = crate::lidar::parse_kitti(
            &bin,
            &lab,
            &crate::lidar::ParseOptions { max_points: usize::MAX, ..Default::default() },
        )
        .map_err(|e| anyhow::anyhow!("{}: {e}", q.cloud))?;
        let (sat, bev) = l2rsi_sim::drive::side_by_side::images(&r, &parsed.cloud, q.truth, 60.0, 256)?;
        let occupied = bev.data.iter().filter(|&&c| c != 0).count();
        let agree = bev.data.iter().zip(&sat.data).filter(|(b, s)| **b != 0 && b == s).count();
        println!(
            "  query {qi}: LiDAR BEV fills {:.0} % of the cells; {:.0} % of those match the satellite class",
            100.0 * occupied as f64 / bev.data.len() as f64,
            100.0 * agree as f64 / occupied.max(1) as f64
        );
        let png = l2rsi_sim::drive::side_by_side::render_png(&sat, &bev)?;
        std::fs::write(dir.join(format!("{qi:06}.png")), png)?;
    }
    println!("wrote {k} side-by-side PNGs into {}", dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use l2rsi_sim::osm::{to_xml, OsmData};
    use std::io::Write;
    use std::path::Path;

    fn gzip(s: &str) -> Vec<u8> {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(s.as_bytes()).unwrap();
        gz.finish().unwrap()
    }

    /// `l2rsi sim world --osm ARGS…` through the real command-line parser and runner.
    /// An extract of the shared data folder (`L2RSI_SHARED_DIR`, else `shared` beside the repository).
    fn shared_osm(name: &str) -> String {
        let dir = std::env::var("L2RSI_SHARED_DIR")
            .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../shared").to_string());
        format!("{dir}/data/osm/{name}")
    }

    /// The shared extracts `names`, or `None` where one is missing: the test is then skipped,
    /// loudly, unless `L2RSI_TEST_DATA=require`.
    fn shared_extracts<const N: usize>(test: &str, names: [&str; N]) -> Option<[String; N]> {
        let paths = names.map(shared_osm);
        if let Some(missing) = paths.iter().find(|p| !Path::new(p).exists()) {
            assert!(
                std::env::var("L2RSI_TEST_DATA").as_deref() != Ok("require"),
                "L2RSI_TEST_DATA=require but {missing} is missing"
            );
            eprintln!("SKIPPED {test}: {missing} is missing");
            return None;
        }
        Some(paths)
    }

    fn sim_world(args: &[&str]) -> anyhow::Result<()> {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(subcommand)]
            cmd: super::SimCommand,
        }
        let argv = ["sim", "world"].iter().chain(args);
        super::run(Cli::try_parse_from(argv)?.cmd)
    }

    #[test]
    fn cli_world_from_pbf_and_from_xml_gz_is_identical() {
        let dir = tempfile::tempdir().unwrap();
        let txt = dir.path().join("extract.txt");
        std::fs::write(&txt, "<osm version=\"0.6\"></osm>").unwrap();
        let out = dir.path().join("never");
        let e = sim_world(&["--osm", txt.to_str().unwrap(), "--out-dir", out.to_str().unwrap()]);
        let e = format!("{:#}", e.unwrap_err());
        assert!(e.contains(".osm.pbf") && e.contains(".osm.gz"), "{e}");

        let Some([pbf]) =
            shared_extracts("cli_world_from_pbf_and_from_xml_gz_is_identical", ["monaco-2016.osm.pbf"])
        else {
            return;
        };
        let pbf = &pbf;
        let gz = dir.path().join("monaco.osm.gz");
        std::fs::write(&gz, gzip(&to_xml(&OsmData::read_pbf(Path::new(pbf), |_| {}).unwrap()))).unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        for (osm, out) in [(Path::new(pbf), &a), (gz.as_path(), &b)] {
            let common = ["--bbox", "7.420,43.728,7.428,43.734", "--pixel-m", "2", "--preview-px", "256"];
            let mut args = vec!["--osm", osm.to_str().unwrap(), "--out-dir", out.to_str().unwrap()];
            args.extend(common);
            sim_world(&args).unwrap();
        }
        for f in ["world.json", "world_drive.json", "satellite.tif", "preview.png"] {
            let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
            assert!(x == y, "{f} differs between the PBF and the XML extract");
        }
    }

    /// A crop that holds nothing of the extract is refused with a reason, not written as an
    /// empty world; `--bbox-utm` without `--epsg` crops in the zone of the data.
    #[test]
    fn an_empty_crop_is_refused_and_bbox_utm_uses_the_data_zone() {
        let Some([pbf]) = shared_extracts(
            "an_empty_crop_is_refused_and_bbox_utm_uses_the_data_zone",
            ["monaco-2016.osm.pbf"],
        ) else {
            return;
        };
        let pbf = &pbf;
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("w");
        let far = ["--bbox-utm", "300000,4000000,301000,4001000", "--epsg", "32632"];
        let mut args = vec!["--osm", pbf, "--out-dir", out.to_str().unwrap(), "--pixel-m", "2"];
        args.extend(far);
        let e = format!("{:#}", sim_world(&args).unwrap_err());
        assert!(e.contains("the world has no roads") && e.contains("EPSG:32632"), "{e}");
        assert!(!out.join("satellite.tif").exists());
        // Central Monaco in EPSG:32632 (the zone of the data), given without --epsg.
        let args = [
            "--osm",
            pbf,
            "--out-dir",
            out.to_str().unwrap(),
            "--pixel-m",
            "2",
            "--preview-px",
            "64",
            "--bbox-utm",
            "371000,4840000,376000,4846000",
        ];
        sim_world(&args).unwrap();
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["epsg"], 32632);
        assert!(summary["world"]["roads"].as_u64().unwrap() > 10, "{}", summary["world"]);
    }

    /// `--gap-seed` draws another gap of one severity over the same world: with `--gap-on-map`
    /// the drive-time world is the same whatever the gap seed (so one set of drives serves every
    /// realisation), the map-time world differs, and no `--gap-seed` means `--seed`'s.
    #[test]
    fn the_gap_seed_changes_the_gap_alone() {
        let Some([pbf]) = shared_extracts("the_gap_seed_changes_the_gap_alone", ["monaco-2016.osm.pbf"])
        else {
            return;
        };
        let pbf = &pbf;
        let dir = tempfile::tempdir().unwrap();
        let world = |name: &str, extra: &[&str]| {
            let out = dir.path().join(name);
            let mut args = vec!["--osm", pbf, "--out-dir", out.to_str().unwrap(), "--seed", "5"];
            args.extend(["--bbox", "7.420,43.728,7.428,43.734", "--pixel-m", "2", "--preview-px", "64"]);
            args.extend(["--gap-on-map", "--gap-severity", "2"]);
            args.extend(extra);
            sim_world(&args).unwrap();
            let read = |f: &str| std::fs::read(out.join(f)).unwrap();
            let summary: serde_json::Value = serde_json::from_slice(&read("summary.json")).unwrap();
            (read("world.json"), read("world_drive.json"), read("satellite.tif"), summary["gap_seed"].clone())
        };
        let unset = world("unset", &[]);
        let (five, six) = (world("five", &["--gap-seed", "5"]), world("six", &["--gap-seed", "6"]));
        assert!(unset.0 == five.0 && unset.2 == five.2, "no --gap-seed is --seed's gap");
        assert_eq!((unset.3.as_u64(), six.3.as_u64()), (Some(5), Some(6)));
        assert!(five.1 == six.1, "the drive-time world does not depend on the gap seed");
        assert!(five.0 != six.0 && five.2 != six.2, "another gap seed, another map");
    }

    /// Monaco without its header box, contaminated with ways of the Andorra extract (500 km
    /// away, another UTM zone) and a few nodes on another continent: the strays are dropped and
    /// counted, the world is Monaco's, in its zone, at its size.
    #[test]
    fn a_contaminated_extract_builds_the_world_of_its_data() {
        let test = "a_contaminated_extract_builds_the_world_of_its_data";
        let Some([monaco, andorra]) = shared_extracts(test, ["monaco-2016.osm.pbf", "andorra-2020.osm.pbf"])
        else {
            return;
        };
        let mut data = OsmData::read_pbf(Path::new(&monaco), |_| {}).unwrap();
        data.header_bbox = None;
        let clean_nodes = data.nodes.len();
        let dir = tempfile::tempdir().unwrap();
        let clean_osm = dir.path().join("clean.osm.gz");
        std::fs::write(&clean_osm, gzip(&to_xml(&data))).unwrap();
        let far = OsmData::read_pbf(Path::new(&andorra), |_| {}).unwrap();
        const SHIFT: i64 = 1 << 40; // ids that cannot clash with Monaco's
        let mut added = std::collections::BTreeMap::new();
        for w in far.ways.iter().filter(|w| w.tags.has("highway")).take(40) {
            let mut w = w.clone();
            for id in &mut w.nodes {
                if let Some((lon, lat)) = far.node(*id) {
                    added.insert(*id + SHIFT, (lon, lat));
                }
                *id += SHIFT;
            }
            w.id += SHIFT;
            data.ways.push(w);
        }
        // A road whose middle nodes were mis-geocoded to Baltimore's longitude.
        let base = 2 * SHIFT;
        for k in 0..6 {
            let lon = if (2..4).contains(&k) { -76.6 } else { 7.4245 + k as f64 * 1e-4 };
            added.insert(base + k, (lon, 43.731));
        }
        data.ways.push(l2rsi_sim::osm::OsmWay {
            id: base,
            nodes: (base..base + 6).collect(),
            tags: l2rsi_sim::osm::Tags::from_pairs([("highway", "service")]),
        });
        let strays = added.len() - 4; // the Andorra nodes and the two in Baltimore
        data.nodes.extend(added.into_iter().map(|(id, (lon, lat))| (id, lon, lat)));
        data.finish();
        assert_eq!(data.nodes.len(), clean_nodes + strays + 4);
        let osm = dir.path().join("contaminated.osm.gz");
        std::fs::write(&osm, gzip(&to_xml(&data))).unwrap();

        let world = |osm: &Path, name: &str| {
            let out = dir.path().join(name);
            let (osm, out_s) = (osm.to_str().unwrap(), out.to_str().unwrap());
            sim_world(&["--osm", osm, "--out-dir", out_s, "--pixel-m", "4", "--preview-px", "64"]).unwrap();
            serde_json::from_slice::<serde_json::Value>(&std::fs::read(out.join("summary.json")).unwrap())
                .unwrap()
        };
        let (clean, dirty) = (world(&clean_osm, "clean"), world(&osm, "dirty"));
        assert_eq!(clean["stray_nodes_dropped"], 0);
        assert_eq!(dirty["stray_nodes_dropped"], strays as u64);
        assert_eq!(dirty["epsg"], 32632);
        // The extent of the data, not of the strays: as the clean extract's to a few pixels
        // (the two kept nodes of the broken road move the quantiles a little at most).
        for k in ["width", "height"] {
            let (c, d) = (clean[k].as_i64().unwrap(), dirty[k].as_i64().unwrap());
            assert!((c - d).abs() <= c / 100 + 2, "{k}: clean {c}, contaminated {d}");
        }
        assert_eq!(dirty["world"]["buildings"], clean["world"]["buildings"]);
    }
}
