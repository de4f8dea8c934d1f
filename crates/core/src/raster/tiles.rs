//! A display pyramid of a semantic raster: 256 px palette PNG tiles, class 0 transparent.
//!
//! Zoom `max_zoom` is the native resolution; each lower zoom halves it, down to zoom 0 where the
//! whole raster fits one tile. Tile `(z, x, y)` covers pixels `[256x, 256x + 256)` ×
//! `[256y, 256y + 256)` of zoom `z`, counted from the raster's north-west corner — the layout of
//! Leaflet's `CRS.Simple` with a metre-scaled transformation, so a dashboard needs no projection.

use super::SemanticRaster;
use crate::lidar::PALETTE;
use crate::semantics::{NUM_CLASSES, UNKNOWN};
use std::borrow::Cow;

/// Side of a tile, pixels.
pub const TILE_PX: usize = 256;

/// The pyramid's geometry, derived from the raster's size alone (so the server can check a
/// tile request without reading tiles).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TilePyramid {
    /// Raster columns at native resolution, pixels.
    pub width: usize,
    /// Raster rows at native resolution, pixels.
    pub height: usize,
    /// Zoom of the native resolution; zoom 0 fits the whole raster in one tile.
    pub max_zoom: u8,
}

impl TilePyramid {
    /// Pyramid of a `width × height` raster: the least `max_zoom` (at most 24) with
    /// `256 · 2^max_zoom` ≥ the longer side.
    pub fn new(width: usize, height: usize) -> Self {
        let mut max_zoom = 0u8;
        while (TILE_PX << max_zoom) < width.max(height) && max_zoom < 24 {
            max_zoom += 1;
        }
        Self { width, height, max_zoom }
    }

    /// Pixels of zoom `z` (ceil of the native size over `2^(max_zoom − z)`).
    pub fn level_size(&self, z: u8) -> (usize, usize) {
        let f = 1usize << (self.max_zoom - z.min(self.max_zoom));
        (self.width.div_ceil(f), self.height.div_ceil(f))
    }

    /// Tiles across and down at zoom `z`.
    pub fn tiles_at(&self, z: u8) -> (u32, u32) {
        let (w, h) = self.level_size(z);
        (w.div_ceil(TILE_PX) as u32, h.div_ceil(TILE_PX) as u32)
    }

    /// Whether tile `(z, x, y)` exists.
    pub fn contains(&self, z: u8, x: u32, y: u32) -> bool {
        if z > self.max_zoom {
            return false;
        }
        let (nx, ny) = self.tiles_at(z);
        x < nx && y < ny
    }

    /// Tiles over all zooms.
    pub fn tile_count(&self) -> usize {
        (0..=self.max_zoom).map(|z| self.tiles_at(z)).map(|(a, b)| a as usize * b as usize).sum()
    }
}

/// One level of class indices: the native raster (borrowed) or a halved level (owned).
struct Level<'a> {
    width: usize,
    height: usize,
    data: Cow<'a, [u8]>,
}

/// Halves a level: each 2×2 block becomes its most frequent known class, so thin roads survive
/// zooming out better than with nearest-neighbour sampling. Ties go to the lower class index
/// (road first).
fn halve<'a>(l: &Level<'_>) -> Level<'a> {
    let (w, h) = (l.width.div_ceil(2), l.height.div_ceil(2));
    let mut data = vec![UNKNOWN; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut count = [0u8; NUM_CLASSES];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (sx, sy) = (2 * x + dx, 2 * y + dy);
                if sx < l.width && sy < l.height {
                    let c = l.data[sy * l.width + sx] as usize;
                    if c != UNKNOWN as usize && c < NUM_CLASSES {
                        count[c] += 1;
                    }
                }
            }
            let best = (1..NUM_CLASSES).fold(0usize, |b, c| if count[c] > count[b] { c } else { b });
            data[y * w + x] = best as u8;
        }
    }
    Level { width: w, height: h, data: Cow::Owned(data) }
}

/// Every tile of the pyramid, `(z, x, y, png)`, coarsest level first.
///
/// Levels are made finest first, each encoded and then halved into the next before it is
/// dropped: besides the raster itself at most two levels are held (a quarter and a sixteenth
/// of it), never a copy of the raster.
pub fn build_tiles(raster: &SemanticRaster) -> Vec<(u8, u32, u32, Vec<u8>)> {
    let pyramid = TilePyramid::new(raster.width, raster.height);
    let mut per_zoom = Vec::with_capacity(pyramid.max_zoom as usize + 1);
    let mut level = Level { width: raster.width, height: raster.height, data: Cow::Borrowed(&raster.data) };
    for z in (0..=pyramid.max_zoom).rev() {
        let (nx, ny) = pyramid.tiles_at(z);
        let mut tiles = Vec::with_capacity(nx as usize * ny as usize);
        for ty in 0..ny {
            for tx in 0..nx {
                tiles.push((z, tx, ty, encode_tile(&level, tx as usize * TILE_PX, ty as usize * TILE_PX)));
            }
        }
        per_zoom.push(tiles);
        if z > 0 {
            level = halve(&level);
        }
    }
    per_zoom.into_iter().rev().flatten().collect()
}

fn encode_tile(level: &Level<'_>, x0: usize, y0: usize) -> Vec<u8> {
    let mut px = vec![UNKNOWN; TILE_PX * TILE_PX];
    for y in 0..TILE_PX.min(level.height.saturating_sub(y0)) {
        let w = TILE_PX.min(level.width.saturating_sub(x0));
        let src = &level.data[(y0 + y) * level.width + x0..][..w];
        for (d, &s) in px[y * TILE_PX..][..w].iter_mut().zip(src) {
            *d = if (s as usize) < NUM_CLASSES { s } else { UNKNOWN };
        }
    }
    encode_palette_png(&px, TILE_PX as u32, TILE_PX as u32)
}

/// An indexed PNG in [`PALETTE`] colours with class 0 fully transparent.
pub fn encode_palette_png(classes: &[u8], width: u32, height: u32) -> Vec<u8> {
    let mut out = Vec::new();
    let palette: Vec<u8> = PALETTE.iter().flatten().copied().collect();
    let mut trns = vec![255u8; NUM_CLASSES];
    trns[UNKNOWN as usize] = 0;
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(png::ColorType::Indexed);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_palette(palette);
    enc.set_trns(trns);
    enc.set_compression(png::Compression::Fast);
    // Writing to a Vec cannot fail and the size and palette are valid by construction.
    if let Ok(mut w) = enc.write_header() {
        let _ = w.write_image_data(classes);
        let _ = w.finish();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::UtmCrs;
    use crate::raster::GeoTransform;

    fn raster(width: usize, height: usize, f: impl Fn(usize, usize) -> u8) -> SemanticRaster {
        let mut data = vec![0; width * height];
        for y in 0..height {
            for x in 0..width {
                data[y * width + x] = f(x, y);
            }
        }
        SemanticRaster {
            width,
            height,
            data,
            transform: GeoTransform { origin_e: 0.0, origin_n: 0.0, pixel_w: 0.5, pixel_h: 0.5 },
            crs: UtmCrs::from_epsg(32632).unwrap(),
        }
    }

    fn decode(png_bytes: &[u8]) -> (png::ColorType, Vec<u8>, Option<Vec<u8>>) {
        let mut dec = png::Decoder::new(std::io::Cursor::new(png_bytes));
        dec.set_transformations(png::Transformations::IDENTITY);
        let mut r = dec.read_info().unwrap();
        let trns = r.info().trns.as_ref().map(|t| t.to_vec());
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info.color_type, buf, trns)
    }

    /// The first form: every level held at once, the native one as a copy.
    fn build_tiles_all_levels_at_once(raster: &SemanticRaster) -> Vec<(u8, u32, u32, Vec<u8>)> {
        let pyramid = TilePyramid::new(raster.width, raster.height);
        let mut levels =
            vec![Level { width: raster.width, height: raster.height, data: Cow::Owned(raster.data.clone()) }];
        for _ in 0..pyramid.max_zoom {
            let Some(finer) = levels.last() else { break };
            let next = halve(finer);
            levels.push(next);
        }
        let mut out = Vec::with_capacity(pyramid.tile_count());
        for z in 0..=pyramid.max_zoom {
            let level = &levels[(pyramid.max_zoom - z) as usize];
            let (nx, ny) = pyramid.tiles_at(z);
            for ty in 0..ny {
                for tx in 0..nx {
                    out.push((z, tx, ty, encode_tile(level, tx as usize * TILE_PX, ty as usize * TILE_PX)));
                }
            }
        }
        out
    }

    #[test]
    fn streamed_levels_give_the_tiles_of_all_levels_at_once() {
        let r = raster(1000, 700, |x, y| ((x / 7 + y / 5 + x * y / 97) % 6) as u8);
        assert!(build_tiles(&r) == build_tiles_all_levels_at_once(&r));
    }

    #[test]
    fn pyramid_geometry() {
        let p = TilePyramid::new(1000, 300);
        assert_eq!(p.max_zoom, 2); // 1024 ≥ 1000
        assert_eq!(p.tiles_at(2), (4, 2));
        assert_eq!(p.tiles_at(1), (2, 1));
        assert_eq!(p.tiles_at(0), (1, 1));
        assert_eq!(p.tile_count(), 8 + 2 + 1);
        assert!(p.contains(2, 3, 1) && !p.contains(2, 4, 0) && !p.contains(3, 0, 0));
        assert_eq!(TilePyramid::new(256, 10).max_zoom, 0);
        assert_eq!(TilePyramid::new(257, 10).max_zoom, 1);
    }

    #[test]
    fn tiles_keep_classes_place_pixels_and_make_unknown_transparent() {
        // A road column at x = 300 and a building block; the rest unknown.
        let r = raster(600, 280, |x, y| match (x, y) {
            (300, _) => 1,
            (10..=19, 270..=279) => 4,
            _ => 0,
        });
        let tiles = build_tiles(&r);
        assert_eq!(tiles.len(), TilePyramid::new(600, 280).tile_count());
        let native = |x: u32, y: u32| tiles.iter().find(|t| t.0 == 2 && t.1 == x && t.2 == y).unwrap();
        let (color, px, trns) = decode(&native(1, 0).3);
        assert_eq!(color, png::ColorType::Indexed);
        assert_eq!(trns.unwrap()[0], 0, "class 0 is transparent");
        assert_eq!(px.len(), TILE_PX * TILE_PX);
        assert_eq!(px[5 * TILE_PX + (300 - 256)], 1);
        assert_eq!(px[5 * TILE_PX + (301 - 256)], 0);
        let (_, px, _) = decode(&native(0, 1).3);
        assert_eq!(px[(270 - 256) * TILE_PX + 10], 4);
        // Past the raster's edge a tile is transparent.
        assert_eq!(px[(280 - 256) * TILE_PX + 10], 0);
        // Zoomed out, the 1 px road survives (majority of known classes per 2×2 block).
        let (_, px, _) = decode(&tiles.iter().find(|t| t.0 == 0).unwrap().3);
        assert_eq!(px[10 * TILE_PX + 300 / 4], 1);
        assert_eq!(px[10 * TILE_PX + 300 / 4 + 1], 0);
    }
}
