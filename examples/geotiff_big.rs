//! Memory check for GeoTIFF import: `geotiff_big write FILE SIDE` writes a SIDE × SIDE class
//! raster (blocky pattern), `geotiff_big read FILE` reads it back and prints a checksum.
//! Run under `/usr/bin/time -v` to see the peak resident memory.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use l2rsi::geo::UtmCrs;
use l2rsi::raster::{geotiff, GeoTransform, SemanticRaster};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("write") => {
            let side: usize = args.get(3).map_or(Ok(20_000), |s| s.parse())?;
            let mut data = vec![0u8; side * side];
            for (row, line) in data.chunks_exact_mut(side).enumerate() {
                for (col, v) in line.iter_mut().enumerate() {
                    *v = (((row / 37) * 7 + (col / 23) * 3) % 5) as u8;
                }
            }
            let r = SemanticRaster {
                width: side,
                height: side,
                data,
                transform: GeoTransform {
                    origin_e: 500_000.0,
                    origin_n: 5_200_000.0,
                    pixel_w: 0.5,
                    pixel_h: 0.5,
                },
                crs: UtmCrs::from_epsg(32632)?,
            };
            let t = Instant::now();
            geotiff::write(&r, &args[2])?;
            println!("wrote {side} × {side} in {:.2} s", t.elapsed().as_secs_f64());
        }
        Some("read") => {
            let t = Instant::now();
            let r = geotiff::read(&args[2])?;
            let sum: u64 = r.data.iter().map(|&v| v as u64).sum();
            println!("read {} × {} in {:.2} s, checksum {sum}", r.width, r.height, t.elapsed().as_secs_f64());
        }
        _ => anyhow::bail!("usage: geotiff_big write FILE [SIDE] | read FILE"),
    }
    Ok(())
}
