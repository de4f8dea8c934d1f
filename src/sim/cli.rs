//! `l2rsi sim …` subcommands (mounted by the main CLI).

use super::gap::TemporalGap;
use super::osm::OsmData;
use super::satellite::{self, FlawConfig, SatelliteConfig};
use super::world::{World, WorldConfig};
use crate::geo::UtmCrs;
use crate::raster::Bounds;
use crate::semantics::CLASS_NAMES;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Build a 2.5D world from an OpenStreetMap extract and render its satellite semantic raster.
    ///
    /// Writes into OUT_DIR: world.json (map time), world_drive.json (after the temporal gap),
    /// satellite.tif (uint8 GeoTIFF with segmentation flaws), preview.png (+ .pgw) and
    /// summary.json; with --write-clean also satellite_clean.tif.
    World {
        /// The `.osm.pbf` extract.
        #[arg(long)]
        osm: PathBuf,
        /// Output folder (created if missing).
        #[arg(long)]
        out_dir: PathBuf,
        /// Raster pixel size in metres.
        #[arg(long, default_value_t = 0.5)]
        pixel_m: f64,
        /// Seed of every random choice (heights, street trees, flaws, gap).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Crop in WGS84: `min_lon,min_lat,max_lon,max_lat`.
        #[arg(long, conflicts_with = "bbox_utm", allow_hyphen_values = true)]
        bbox: Option<String>,
        /// Crop in the world's UTM zone (see --epsg): `min_e,min_n,max_e,max_n`.
        #[arg(long, allow_hyphen_values = true)]
        bbox_utm: Option<String>,
        /// UTM zone to build in (EPSG 326zz/327zz); default: the zone of the data (or crop) centre.
        #[arg(long)]
        epsg: Option<u32>,
        /// Render without segmentation flaws (ignores the flaw settings).
        #[arg(long)]
        no_flaws: bool,
        /// Largest displacement of class boundaries, metres.
        #[arg(long, default_value_t = FlawConfig::default().edge_warp_m)]
        edge_warp_m: f64,
        /// Feature size of the boundary displacement, metres.
        #[arg(long, default_value_t = FlawConfig::default().edge_warp_scale_m)]
        edge_warp_scale_m: f64,
        /// Probability that a boundary pixel takes its neighbour's class.
        #[arg(long, default_value_t = FlawConfig::default().boundary_flip)]
        boundary_flip: f64,
        /// Misclassified blobs per hectare.
        #[arg(long, default_value_t = FlawConfig::default().blobs_per_ha)]
        blobs_per_ha: f64,
        /// Largest blob radius, metres (smallest: 0.6 m).
        #[arg(long, default_value_t = FlawConfig::default().blob_radius_m[1])]
        blob_radius_max_m: f64,
        /// Share of buildings demolished between map and drive.
        #[arg(long, default_value_t = TemporalGap::default().buildings_removed)]
        gap_buildings_removed: f64,
        /// Share of buildings built between map and drive.
        #[arg(long, default_value_t = TemporalGap::default().buildings_added)]
        gap_buildings_added: f64,
        /// Share of trees felled between map and drive.
        #[arg(long, default_value_t = TemporalGap::default().trees_removed)]
        gap_trees_removed: f64,
        /// Share of trees planted between map and drive.
        #[arg(long, default_value_t = TemporalGap::default().trees_added)]
        gap_trees_added: f64,
        /// Do not add sidewalk bands beside urban roads that OSM leaves untagged.
        #[arg(long)]
        no_synthetic_sidewalks: bool,
        /// Share of urban road sides lined with synthetic street trees (where OSM maps none).
        #[arg(long, default_value_t = WorldConfig::default().street_tree_share)]
        street_tree_share: f64,
        /// Vegetation share of unmapped gardens in residential land.
        #[arg(long, default_value_t = WorldConfig::default().garden_share)]
        garden_share: f64,
        /// Longest side of the preview PNG in pixels.
        #[arg(long, default_value_t = 4096)]
        preview_px: usize,
        /// Also write the flawless raster as satellite_clean.tif.
        #[arg(long)]
        write_clean: bool,
    },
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
    let style = ProgressStyle::with_template(
        "{msg:>10} [{elapsed_precise}] {wide_bar} {pos}/{len} {per_sec:>12} ETA {eta}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    ProgressBar::new(len).with_style(style).with_message(msg)
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::World {
            osm,
            out_dir,
            pixel_m,
            seed,
            bbox,
            bbox_utm,
            epsg,
            no_flaws,
            edge_warp_m,
            edge_warp_scale_m,
            boundary_flip,
            blobs_per_ha,
            blob_radius_max_m,
            gap_buildings_removed,
            gap_buildings_added,
            gap_trees_removed,
            gap_trees_added,
            no_synthetic_sidewalks,
            street_tree_share,
            garden_share,
            preview_px,
            write_clean,
        } => {
            let t_all = Instant::now();
            std::fs::create_dir_all(&out_dir)
                .with_context(|| format!("cannot create {}", out_dir.display()))?;

            let t = Instant::now();
            let spinner = ProgressBar::new_spinner()
                .with_style(
                    ProgressStyle::with_template(
                        "{spinner} {msg} {pos} elements [{elapsed_precise}] {per_sec}",
                    )
                    .unwrap_or_else(|_| ProgressStyle::default_spinner()),
                )
                .with_message(format!("reading {}", osm.display()));
            spinner.enable_steady_tick(Duration::from_millis(200));
            let data = OsmData::read_pbf(&osm, |n| spinner.set_position(n))?;
            spinner.finish_and_clear();
            println!(
                "read {}: {} nodes, {} ways, {} multipolygons in {:.1} s",
                osm.display(),
                data.nodes.len(),
                data.ways.len(),
                data.relations.len(),
                t.elapsed().as_secs_f64()
            );

            let lonlat = bbox.as_deref().map(|s| parse4(s, "--bbox")).transpose()?;
            let crs = match (epsg, lonlat) {
                (Some(e), _) => UtmCrs::from_epsg(e)?,
                (None, Some(b)) => UtmCrs::for_lon_lat((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0),
                (None, None) => {
                    let ext = data.data_extent().context("the extract holds no ways with known nodes")?;
                    UtmCrs::for_lon_lat((ext.0 + ext.2) / 2.0, (ext.1 + ext.3) / 2.0)
                }
            };
            let crop = match (lonlat, bbox_utm.as_deref()) {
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

            let t = Instant::now();
            let wcfg = WorldConfig {
                seed,
                crs: Some(crs),
                crop,
                synthetic_sidewalks: !no_synthetic_sidewalks,
                street_tree_share,
                garden_share,
                ..WorldConfig::default()
            };
            let world = World::from_osm(&data, &wcfg)?;
            drop(data);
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

            let gap = TemporalGap {
                buildings_removed: gap_buildings_removed,
                buildings_added: gap_buildings_added,
                trees_removed: gap_trees_removed,
                trees_added: gap_trees_added,
            };
            let t = Instant::now();
            let drive = gap.apply(&world, seed);
            world.save_json(&out_dir.join("world.json"))?;
            drive.save_json(&out_dir.join("world_drive.json"))?;
            println!(
                "drive-time world: {} → {} buildings, {} → {} trees; worlds written in {:.1} s",
                world.buildings.len(),
                drive.buildings.len(),
                world.trees.len(),
                drive.trees.len(),
                t.elapsed().as_secs_f64()
            );
            drop(drive);

            let flaws = if no_flaws {
                FlawConfig::none()
            } else {
                FlawConfig {
                    edge_warp_m,
                    edge_warp_scale_m,
                    boundary_flip,
                    blobs_per_ha,
                    blob_radius_m: [
                        FlawConfig::default().blob_radius_m[0].min(blob_radius_max_m),
                        blob_radius_max_m,
                    ],
                }
            };
            let scfg = SatelliteConfig { pixel_m, seed, flaws };
            let t = Instant::now();
            let pb = bar(0, "paint");
            let mut raster = satellite::render_clean(&world, None, pixel_m, &pb)?;
            pb.finish_and_clear();
            println!("painted {} × {} px in {:.1} s", raster.width, raster.height, t.elapsed().as_secs_f64());
            if write_clean {
                crate::raster::geotiff::write(&raster, out_dir.join("satellite_clean.tif"))?;
            }
            if !flaws.is_none() {
                let t = Instant::now();
                let pb = bar(0, "flaws");
                satellite::apply_flaws(&mut raster, &flaws, seed, &pb);
                pb.finish_and_clear();
                println!("flaws applied in {:.1} s", t.elapsed().as_secs_f64());
            }

            let t = Instant::now();
            let tif = out_dir.join("satellite.tif");
            crate::raster::geotiff::write(&raster, &tif)?;
            let (pw, ph) = super::preview::write_preview(&raster, &out_dir.join("preview.png"), preview_px)?;
            println!(
                "wrote {} and preview.png ({pw} × {ph}) in {:.1} s",
                tif.display(),
                t.elapsed().as_secs_f64()
            );

            let b = raster.bounds();
            let shares = satellite::class_shares(&raster);
            println!(
                "raster {} × {} px at {} m, EPSG:{}, bounds E {:.1}–{:.1} N {:.1}–{:.1} ({:.2} km²)",
                raster.width,
                raster.height,
                pixel_m,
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
                "osm": osm.display().to_string(),
                "epsg": raster.crs.epsg(),
                "width": raster.width,
                "height": raster.height,
                "pixel_m": pixel_m,
                "bounds": b,
                "class_shares": CLASS_NAMES.iter().zip(shares).map(|(n, s)| (n.to_string(), s)).collect::<std::collections::BTreeMap<_, _>>(),
                "world": stats,
                "world_config": wcfg,
                "satellite": scfg,
                "gap": gap,
                "seconds": t_all.elapsed().as_secs_f64(),
            });
            std::fs::write(out_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
            println!("done in {:.1} s", t_all.elapsed().as_secs_f64());
            Ok(())
        }
    }
}
