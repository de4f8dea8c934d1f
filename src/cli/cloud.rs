//! `l2rsi cloud …`: point-cloud files between the formats the API accepts.

use crate::config::Config;
use anyhow::{bail, Context};
use clap::Subcommand;
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum CloudCommand {
    /// Convert a labelled point cloud (SemanticKITTI .bin + .label, PCD, PLY) into another of
    /// these formats, told by the output's extension (.pcd binary with a `label` field, .ply
    /// binary with a `label` property, .bin + .label beside it). Points keep their labels.
    Convert {
        /// The input cloud (.bin, .pcd or .ply).
        input: PathBuf,
        /// The SemanticKITTI .label file of a .bin input (default: beside it, same stem).
        #[arg(long)]
        labels: Option<PathBuf>,
        /// The output file (.pcd, .ply or .bin).
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn cloud_command(config: &Config, command: CloudCommand) -> anyhow::Result<()> {
    use crate::lidar::CloudFormat;
    let CloudCommand::Convert { input, labels, out } = command;
    let format_of = |p: &Path| {
        CloudFormat::from_file_name(&p.to_string_lossy())
            .with_context(|| format!("{}: use a .bin (KITTI), .pcd or .ply file", p.display()))
    };
    let (from, to) = (format_of(&input)?, format_of(&out)?);
    let data = std::fs::read(&input).with_context(|| format!("reading {}", input.display()))?;
    let label_bytes = match from {
        CloudFormat::Kitti => {
            let path = labels.unwrap_or_else(|| input.with_extension("label"));
            Some(std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?)
        }
        _ if labels.is_some() => {
            bail!("--labels applies to a KITTI .bin input; PCD and PLY carry labels inline")
        }
        _ => None,
    };
    let opts = crate::lidar::ParseOptions {
        label_field: config.lidar.label_field.clone(),
        max_points: usize::MAX,
        ..Default::default()
    };
    let parsed = crate::lidar::parse_cloud(from, &data, label_bytes.as_deref(), &opts)
        .map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
    let write = |path: &Path, bytes: &[u8]| {
        std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
    };
    match to {
        CloudFormat::Pcd => {
            write(&out, &crate::lidar::pcd::write_pcd(&parsed.cloud, crate::lidar::pcd::PcdEncoding::Binary))?
        }
        CloudFormat::Ply => write(
            &out,
            &crate::lidar::ply::write_ply(&parsed.cloud, crate::lidar::ply::PlyEncoding::BinaryLittleEndian),
        )?,
        CloudFormat::Kitti => {
            let (bin, label) = crate::lidar::kitti::write_kitti(&parsed.cloud);
            write(&out, &bin)?;
            write(&out.with_extension("label"), &label)?;
        }
    }
    eprintln!(
        "{} points ({} non-finite skipped) → {} ({to})",
        parsed.cloud.len(),
        parsed.skipped_non_finite,
        out.display()
    );
    Ok(())
}
