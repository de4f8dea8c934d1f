//! `l2rsi sim …` subcommands (mounted by the main CLI).

use std::path::PathBuf;

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Build a 2.5D world from an OpenStreetMap extract and render its satellite semantic raster.
    World {
        /// The `.osm.pbf` extract.
        #[arg(long)]
        osm: PathBuf,
        /// Output folder (created).
        #[arg(long)]
        out_dir: PathBuf,
    },
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::World { .. } => anyhow::bail!("sim world: not implemented yet"),
    }
}
