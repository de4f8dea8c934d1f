//! `l2rsi map …`: import, list and delete maps.

use super::open_store;
use crate::app::import::{import_raster, ImportOptions};
use crate::app::Service;
use crate::config::Config;
use crate::storage::RasterMeta;
use anyhow::{bail, Context};
use clap::Subcommand;
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, Subcommand)]
pub enum MapCommand {
    /// Import a semantic raster: a uint8 GeoTIFF, or a PNG with an ESRI world file and --epsg.
    Import {
        /// The raster (.tif/.tiff or .png).
        file: PathBuf,
        /// Map name (unique).
        #[arg(long)]
        name: String,
        /// EPSG code of a PNG's CRS (UTM: 326zz / 327zz).
        #[arg(long)]
        epsg: Option<u32>,
        /// World file of a PNG (default: the PNG's path with extension .pgw).
        #[arg(long)]
        world_file: Option<PathBuf>,
        /// Replace an existing map of the same name (atomically).
        #[arg(long)]
        replace: bool,
        /// Import only the part of the raster inside `min_e,min_n,max_e,max_n` (map CRS, metres):
        /// e.g. the S/M/L/G databases of the benchmark from one raster.
        #[arg(long, allow_hyphen_values = true)]
        crop_utm: Option<String>,
    },
    /// List the imported maps.
    List {
        /// Print the maps as JSON (as `GET /v1/maps` answers).
        #[arg(long)]
        json: bool,
    },
    /// Delete a map and its submaps.
    Delete { name: String },
}

pub fn read_raster(
    file: &Path,
    epsg: Option<u32>,
    world_file: Option<&Path>,
) -> anyhow::Result<crate::raster::SemanticRaster> {
    let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    Ok(match ext.as_str() {
        "tif" | "tiff" => {
            if epsg.is_some() {
                bail!("--epsg applies to PNG input; a GeoTIFF carries its CRS");
            }
            crate::raster::geotiff::read(file)?
        }
        "png" => {
            let Some(epsg) = epsg else { bail!("a PNG raster needs --epsg (e.g. 32632 for UTM 32N)") };
            crate::raster::png::read(file, world_file, epsg)?
        }
        _ => bail!(
            "unsupported raster {}: use a .tif/.tiff GeoTIFF or a .png with a world file",
            file.display()
        ),
    })
}

pub async fn map_command(config: Config, command: MapCommand) -> anyhow::Result<()> {
    match command {
        MapCommand::Import { file, name, epsg, world_file, replace, crop_utm } => {
            let started = std::time::Instant::now();
            let crop = crop_utm
                .as_deref()
                .map(crate::raster::Bounds::parse_csv)
                .transpose()
                .map_err(|e| anyhow::anyhow!("--crop-utm {e}"))?;
            let mut raster = read_raster(&file, epsg, world_file.as_deref())?;
            if let Some(b) = crop {
                let full = raster.bounds();
                raster = raster.crop(&b).with_context(|| {
                    format!(
                        "--crop-utm {b:?} does not overlap the raster ({:.0},{:.0},{:.0},{:.0})",
                        full.min_e, full.min_n, full.max_e, full.max_n
                    )
                })?;
            }
            let source_sha256 = crate::encoder::sha256_file(&file)?;
            let meta = RasterMeta {
                source: match crop_utm.as_deref() {
                    Some(c) => format!("{} (crop {c})", file.display()),
                    None => file.display().to_string(),
                },
                source_sha256,
                width: raster.width as u64,
                height: raster.height as u64,
                pixel_m: raster.transform.pixel_w,
            };
            eprintln!(
                "raster {}×{} px at {} m/px, EPSG:{}",
                raster.width,
                raster.height,
                raster.transform.pixel_w,
                raster.crs.epsg()
            );
            let service = Service::open(config.clone()).await?;
            let bar = ProgressBar::new(0);
            bar.set_style(crate::progress::style("{msg} [{bar:40}] {pos}/{len} submaps {rate} ETA {eta}"));
            bar.set_message("embedding");
            let pb = bar.clone();
            let progress: crate::app::import::Progress = Arc::new(move |done, total| {
                pb.set_length(total as u64);
                pb.set_position(done as u64);
            });
            let opts = ImportOptions {
                name,
                replace,
                params: config.submap_params(),
                import_id: crate::app::import::new_import_id(),
            };
            let record = import_raster(
                &service.store,
                &service.encoder,
                &config.index,
                Arc::new(raster),
                meta,
                &opts,
                progress,
            )
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            bar.finish_and_clear();
            println!(
                "imported map {:?}: {} submaps, EPSG:{}, model {} — {:.1} s",
                record.name,
                record.submap_count,
                record.epsg,
                record.model_name,
                started.elapsed().as_secs_f64()
            );
        }
        MapCommand::List { json } => {
            let store = open_store(&config).await?;
            let maps = store.list_maps().await?;
            if json {
                let maps: Vec<crate::http::maps::MapInfo> = maps.iter().map(Into::into).collect();
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "maps": maps }))?);
                return Ok(());
            }
            if maps.is_empty() {
                println!("no maps");
            }
            for m in maps {
                println!(
                    "{}\t{} submaps\tEPSG:{}\t[{:.0}, {:.0}] – [{:.0}, {:.0}]\tmodel {}",
                    m.name,
                    m.submap_count,
                    m.epsg,
                    m.bounds.min_e,
                    m.bounds.min_n,
                    m.bounds.max_e,
                    m.bounds.max_n,
                    m.model_name
                );
            }
        }
        MapCommand::Delete { name } => {
            let store = open_store(&config).await?;
            if !store.delete_map(&name).await? {
                bail!("no map named {name:?}");
            }
            println!("deleted map {name:?}");
        }
    }
    Ok(())
}
