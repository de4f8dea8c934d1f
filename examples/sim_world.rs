//! Runs `l2rsi sim …` without the main binary: `cargo run --release --example sim_world -- world --osm … --out-dir …`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use clap::Parser;

#[derive(Parser)]
struct Args {
    #[command(subcommand)]
    cmd: l2rsi::cli::sim::SimCommand,
}

fn main() -> anyhow::Result<()> {
    l2rsi::cli::sim::run(Args::parse().cmd)
}
