//! `l2rsi dataset …`: training data for the encoder (see training/README.md).

use crate::cli::map::read_raster;
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Export LiDAR BEVs of drives and the satellite submaps around them as flat uint8 arrays
    /// (queries.u8/json, map.u8/json) for `training/train.py`.
    Export {
        /// The map raster (satellite.tif of `sim world`).
        #[arg(long)]
        raster: PathBuf,
        /// Training drive folders (repeatable).
        #[arg(long = "train", required = true)]
        train: Vec<PathBuf>,
        /// Validation drive folders (repeatable).
        #[arg(long = "val")]
        val: Vec<PathBuf>,
        /// Drives to stay away from (the test drive): no query or map submap within
        /// --exclude-radius-m of any of their queries is exported.
        #[arg(long = "exclude-near")]
        exclude_near: Vec<PathBuf>,
        /// A region held back from training, `min_e,min_n,max_e,max_n` (repeatable): no query or
        /// map submap inside it or within --exclude-radius-m of it is exported.
        #[arg(long = "exclude-bbox-utm", allow_hyphen_values = true)]
        exclude_bbox_utm: Vec<String>,
        #[arg(long, default_value_t = 200.0)]
        exclude_radius_m: f64,
        /// Map submaps inside `min_e,min_n,max_e,max_n`; default: the drives' extent ± --margin-m.
        #[arg(long, allow_hyphen_values = true)]
        bbox_utm: Option<String>,
        #[arg(long, default_value_t = 100.0)]
        margin_m: f64,
        /// Without --bbox-utm: only map submaps within this distance of a query (0 = the whole
        /// box of the drives ± --margin-m).
        #[arg(long, default_value_t = 300.0)]
        band_m: f64,
        #[arg(long, default_value_t = 128)]
        px: usize,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Exports a training set.
pub async fn run(command: DatasetCommand) -> anyhow::Result<()> {
    match command {
        DatasetCommand::Export {
            raster,
            train,
            val,
            exclude_near,
            exclude_bbox_utm,
            exclude_radius_m,
            bbox_utm,
            margin_m,
            band_m,
            px,
            out,
        } => {
            let map_bounds = bbox_utm
                .as_deref()
                .map(crate::raster::Bounds::parse_csv)
                .transpose()
                .map_err(|e| anyhow::anyhow!("--bbox-utm {e}"))?;
            let exclude_boxes = exclude_bbox_utm
                .iter()
                .map(|b| crate::raster::Bounds::parse_csv(b))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| anyhow::anyhow!("--exclude-bbox-utm {e}"))?;
            let drives = train
                .into_iter()
                .map(|dir| crate::dataset::DriveInput { dir, split: "train".into() })
                .chain(val.into_iter().map(|dir| crate::dataset::DriveInput { dir, split: "val".into() }))
                .collect();
            let opts = crate::dataset::ExportOptions {
                drives,
                map_bounds,
                margin_m,
                exclude: exclude_near,
                exclude_boxes,
                exclude_radius_m,
                map_band_m: (band_m > 0.0).then_some(band_m),
                input_px: px,
                lut: crate::lidar::LabelLut::default(),
                parse: crate::lidar::ParseOptions::default(),
            };
            let summary = tokio::task::spawn_blocking(move || {
                let raster = read_raster(&raster, None, None)?;
                crate::dataset::export(&raster, &opts, &out)
            })
            .await??;
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
    }
    Ok(())
}
