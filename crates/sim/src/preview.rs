//! Downscaled overviews of class rasters as palette PNGs (class colours of
//! [`l2rsi_core::raster::png::CLASS_COLOURS`]); the PNG keeps the class indices and gets a `.pgw`.

use l2rsi_core::raster::{GeoTransform, RasterError, SemanticRaster};
use l2rsi_core::semantics::NUM_CLASSES;
use std::path::Path;

/// Majority-vote downscaling by the smallest integer factor that fits `max_side`.
pub fn downscale_majority(r: &SemanticRaster, max_side: usize) -> SemanticRaster {
    let f = r.width.max(r.height).div_ceil(max_side.max(1)).max(1);
    let (ow, oh) = (r.width.div_ceil(f), r.height.div_ceil(f));
    let mut out = vec![0u8; ow * oh];
    let mut counts = vec![0u32; ow * (NUM_CLASSES + 1)];
    for orow in 0..oh {
        counts.fill(0);
        for row in orow * f..((orow + 1) * f).min(r.height) {
            for (col, &v) in r.data[row * r.width..(row + 1) * r.width].iter().enumerate() {
                counts[(col / f) * (NUM_CLASSES + 1) + (v as usize).min(NUM_CLASSES)] += 1;
            }
        }
        for ocol in 0..ow {
            let c = &counts[ocol * (NUM_CLASSES + 1)..(ocol + 1) * (NUM_CLASSES + 1)];
            // `max_by_key` keeps the last maximum: ties go to the higher class.
            let best = (0..NUM_CLASSES).max_by_key(|&k| c[k]).unwrap_or(0);
            out[orow * ow + ocol] = best as u8;
        }
    }
    let t = r.transform;
    SemanticRaster {
        width: ow,
        height: oh,
        data: out,
        transform: GeoTransform {
            origin_e: t.origin_e,
            origin_n: t.origin_n,
            pixel_w: t.pixel_w * f as f64,
            pixel_h: t.pixel_h * f as f64,
        },
        crs: r.crs,
    }
}

/// Writes a `max_side`-bounded overview PNG (+ `.pgw`); returns its size.
pub fn write_preview(
    r: &SemanticRaster,
    path: &Path,
    max_side: usize,
) -> Result<(usize, usize), RasterError> {
    let small = downscale_majority(r, max_side);
    l2rsi_core::raster::png::write(&small, path)?;
    Ok((small.width, small.height))
}
