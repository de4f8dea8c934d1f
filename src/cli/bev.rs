//! `l2rsi bev …`: query BEVs for trying the API.

use crate::cli::map::read_raster;
use crate::config::Config;
use anyhow::{bail, Context};
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Debug, Subcommand)]
pub enum BevCommand {
    /// Cut a heading-up BEV (class-index PNG) out of a map raster, as a vehicle with the given
    /// heading would see it there; prints the ground truth as JSON.
    Cut {
        /// The raster (.tif/.tiff or .png).
        raster: PathBuf,
        /// EPSG code of a PNG's CRS.
        #[arg(long)]
        epsg: Option<u32>,
        /// World file of a PNG.
        #[arg(long)]
        world_file: Option<PathBuf>,
        /// Centre `E,N` in the raster's CRS; default: a random road submap plus up to 10 m offset.
        #[arg(long, allow_hyphen_values = true)]
        at: Option<String>,
        /// ENU yaw in radians (0 = east, counter-clockwise); default: random.
        #[arg(long, allow_hyphen_values = true)]
        yaw: Option<f64>,
        /// Seed for the random choices.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output size in pixels.
        #[arg(long, default_value_t = 128)]
        px: usize,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn bev_command(config: &Config, command: BevCommand) -> anyhow::Result<()> {
    use rand::{Rng, SeedableRng};
    let BevCommand::Cut { raster, epsg, world_file, at, yaw, seed, px, out } = command;
    let raster = read_raster(&raster, epsg, world_file.as_deref())?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (e, n) = match at {
        Some(text) => {
            let v: Vec<f64> = text.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>()?;
            let [e, n] = v[..] else { bail!("--at takes E,N") };
            (e, n)
        }
        None => {
            let centres = crate::submap::grid_centres(&raster, &config.submap_params());
            if centres.is_empty() {
                bail!("the raster has no road submaps");
            }
            let c = centres[rng.random_range(0..centres.len())];
            (c.e + rng.random_range(-10.0..10.0), c.n + rng.random_range(-10.0..10.0))
        }
    };
    let yaw = yaw.unwrap_or_else(|| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
    let north_up = crate::submap::cut_submap(&raster, e, n, config.submaps.submap_m, px);
    let heading_up = north_up.north_up_to_heading_up(yaw);
    std::fs::write(&out, crate::bev::png::encode_class_png(&heading_up))
        .with_context(|| format!("writing {}", out.display()))?;
    let (lon, lat) = raster.crs.to_lon_lat(e, n).unwrap_or((f64::NAN, f64::NAN));
    println!(
        "{}",
        serde_json::json!({"file": out.display().to_string(), "easting": e, "northing": n,
            "epsg": raster.crs.epsg(), "lon": lon, "lat": lat, "yaw": yaw})
    );
    Ok(())
}
