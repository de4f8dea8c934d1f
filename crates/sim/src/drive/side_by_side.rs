//! Side-by-side PNGs: the satellite submap cut from the map raster beside the LiDAR BEV of a
//! query at the same ground-truth position (north-up, palette of [`l2rsi_core::lidar::render`]).

use l2rsi_core::bev::SemanticImage;
use l2rsi_core::drive::Pose2;
use l2rsi_core::lidar::{bev_from_points, BevParams, LabelLut, PointCloud, PALETTE};
use l2rsi_core::raster::SemanticRaster;

/// The two north-up images (satellite, LiDAR) of side `submap_m` at `px` pixels.
pub fn images(
    raster: &SemanticRaster,
    cloud: &PointCloud,
    truth: Pose2,
    submap_m: f64,
    px: usize,
) -> anyhow::Result<(SemanticImage, SemanticImage)> {
    let sat = l2rsi_core::submap::cut_submap(raster, truth.x, truth.y, submap_m, px);
    let params = BevParams { submap_m, input_px: px, ..BevParams::default() };
    let (bev, _) = bev_from_points(cloud, truth.yaw, &LabelLut::default(), &params)
        .map_err(|e| anyhow::anyhow!("BEV of the query failed: {e}"))?;
    Ok((sat, bev))
}

/// An RGB PNG: satellite left, LiDAR right, a white gap between, a white dot at the centre.
pub fn render_png(sat: &SemanticImage, bev: &SemanticImage) -> anyhow::Result<Vec<u8>> {
    anyhow::ensure!(sat.width == bev.width && sat.height == bev.height, "images differ in size");
    let (w, h, gap) = (sat.width, sat.height, 6usize);
    let total_w = 2 * w + gap;
    let mut rgb = vec![255u8; total_w * h * 3];
    for (img, x0) in [(sat, 0usize), (bev, w + gap)] {
        for r in 0..h {
            for c in 0..w {
                let v = img.data[r * w + c] as usize;
                let col = PALETTE.get(v).copied().unwrap_or([255, 0, 255]);
                let o = (r * total_w + x0 + c) * 3;
                rgb[o..o + 3].copy_from_slice(&col);
            }
        }
        // Mark the query position.
        for dr in -1i64..=1 {
            for dc in -1i64..=1 {
                let (r, c) = ((h / 2) as i64 + dr, (w / 2) as i64 + dc);
                let o = (r as usize * total_w + x0 + c as usize) * 3;
                rgb[o..o + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, total_w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header()?;
        wr.write_image_data(&rgb)?;
        wr.finish()?;
    }
    Ok(out)
}
