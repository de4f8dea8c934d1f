//! Procedural semantic cities for tests and benchmarks: an irregular road grid with sidewalks,
//! blocks of buildings, green patches and street trees. Deterministic for a seed. Real worlds
//! come from OpenStreetMap (`sim`); this exists so tests and the 100 km² memory benchmark need
//! no data files.

use super::{GeoTransform, SemanticRaster};
use crate::geo::UtmCrs;
use crate::semantics::{BUILDING, ROAD, SIDEWALK, VEGETATION};
use rand::{Rng, SeedableRng};

/// Size, resolution, placement and seed of a [`city`] raster (in the map's UTM CRS).
#[derive(Debug, Clone, Copy)]
pub struct CityParams {
    /// East–west extent, metres.
    pub width_m: f64,
    /// North–south extent, metres.
    pub height_m: f64,
    /// Pixel size, metres.
    pub pixel_m: f64,
    /// Easting of the west edge and northing of the south edge.
    pub origin_e: f64,
    /// Northing of the south edge, metres.
    pub origin_n: f64,
    /// Seed of the layout; the same seed gives the same city.
    pub seed: u64,
}

impl Default for CityParams {
    fn default() -> Self {
        Self {
            width_m: 1000.0,
            height_m: 1000.0,
            pixel_m: 0.5,
            origin_e: 500_000.0,
            origin_n: 5_200_000.0,
            seed: 1,
        }
    }
}

fn fill_rect(r: &mut SemanticRaster, c0: i64, r0: i64, c1: i64, r1: i64, v: u8) {
    let (w, h) = (r.width as i64, r.height as i64);
    let (c0, c1) = (c0.clamp(0, w), c1.clamp(0, w));
    let (r0, r1) = (r0.clamp(0, h), r1.clamp(0, h));
    if c1 <= c0 || r1 <= r0 {
        return;
    }
    for row in r0..r1 {
        let start = row as usize * r.width;
        r.data[start + c0 as usize..start + c1 as usize].fill(v);
    }
}

fn fill_disc(r: &mut SemanticRaster, cc: f64, rc: f64, rad: f64, v: u8) {
    let (w, h) = (r.width as i64, r.height as i64);
    for row in ((rc - rad).floor() as i64).max(0)..((rc + rad).ceil() as i64).min(h) {
        for col in ((cc - rad).floor() as i64).max(0)..((cc + rad).ceil() as i64).min(w) {
            let (dx, dy) = (col as f64 + 0.5 - cc, row as f64 + 0.5 - rc);
            if dx * dx + dy * dy <= rad * rad {
                r.data[row as usize * r.width + col as usize] = v;
            }
        }
    }
}

/// Road lines along one axis: (centre position in px, half width in px).
fn road_lines(len_px: usize, px_per_m: f64, rng: &mut impl Rng) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut pos = rng.random_range(10.0..60.0) * px_per_m;
    while pos < len_px as f64 {
        let half = rng.random_range(3.0..7.5) * px_per_m;
        out.push((pos, half));
        pos += rng.random_range(55.0..160.0) * px_per_m;
    }
    out
}

/// Generates a city raster. Memory: one byte per pixel, nothing else of that size.
pub fn city(p: &CityParams) -> SemanticRaster {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
    let ppm = 1.0 / p.pixel_m;
    let width = (p.width_m * ppm).round() as usize;
    let height = (p.height_m * ppm).round() as usize;
    let mut r = SemanticRaster {
        width,
        height,
        data: vec![0u8; width * height],
        transform: GeoTransform {
            origin_e: p.origin_e,
            origin_n: p.origin_n + p.height_m,
            pixel_w: p.pixel_m,
            pixel_h: p.pixel_m,
        },
        crs: UtmCrs { zone: 32, north: true },
    };
    let cols = road_lines(width, ppm, &mut rng);
    let rows = road_lines(height, ppm, &mut rng);
    // Blocks between consecutive roads: buildings, green patches, bare ground (unknown).
    let bounds = |lines: &[(f64, f64)], len: usize| {
        let mut b = vec![0.0];
        for &(c, h) in lines {
            b.push(c - h);
            b.push(c + h);
        }
        b.push(len as f64);
        b.chunks(2).map(|w| (w[0], w[1])).collect::<Vec<_>>()
    };
    for &(x0, x1) in &bounds(&cols, width) {
        for &(y0, y1) in &bounds(&rows, height) {
            if x1 - x0 < 4.0 || y1 - y0 < 4.0 {
                continue;
            }
            let kind: f64 = rng.random();
            if kind < 0.2 {
                fill_rect(&mut r, x0 as i64, y0 as i64, x1 as i64, y1 as i64, VEGETATION);
                continue;
            }
            let n_buildings = rng.random_range(1..8);
            for _ in 0..n_buildings {
                let bw = rng.random_range(8.0..40.0) * ppm;
                let bh = rng.random_range(8.0..40.0) * ppm;
                let bx = rng.random_range(x0..(x1 - 2.0).max(x0 + 1.0));
                let by = rng.random_range(y0..(y1 - 2.0).max(y0 + 1.0));
                fill_rect(
                    &mut r,
                    bx as i64,
                    by as i64,
                    (bx + bw).min(x1 - 4.0 * ppm) as i64,
                    (by + bh).min(y1 - 4.0 * ppm) as i64,
                    BUILDING,
                );
            }
            if rng.random::<f64>() < 0.5 {
                let gx = rng.random_range(x0..x1);
                let gy = rng.random_range(y0..y1);
                let s = rng.random_range(6.0..20.0) * ppm;
                fill_rect(
                    &mut r,
                    gx as i64,
                    gy as i64,
                    (gx + s).min(x1) as i64,
                    (gy + s).min(y1) as i64,
                    VEGETATION,
                );
            }
        }
    }
    // Roads with sidewalks; some road segments are dropped so the grid is irregular.
    let sidewalk = 2.5 * ppm;
    for &(c, h) in &cols {
        let mut y = 0.0;
        while y < height as f64 {
            let seg = rng.random_range(80.0..400.0) * ppm;
            if rng.random::<f64>() < 0.85 {
                fill_rect(
                    &mut r,
                    (c - h - sidewalk) as i64,
                    y as i64,
                    (c + h + sidewalk) as i64,
                    (y + seg) as i64,
                    SIDEWALK,
                );
                fill_rect(&mut r, (c - h) as i64, y as i64, (c + h) as i64, (y + seg) as i64, ROAD);
            }
            y += seg;
        }
    }
    for &(c, h) in &rows {
        let mut x = 0.0;
        while x < width as f64 {
            let seg = rng.random_range(80.0..400.0) * ppm;
            if rng.random::<f64>() < 0.85 {
                fill_rect(
                    &mut r,
                    x as i64,
                    (c - h - sidewalk) as i64,
                    (x + seg) as i64,
                    (c + h + sidewalk) as i64,
                    SIDEWALK,
                );
                fill_rect(&mut r, x as i64, (c - h) as i64, (x + seg) as i64, (c + h) as i64, ROAD);
            }
            x += seg;
        }
    }
    // Street trees: crowns over sidewalks and road edges, as seen from above.
    let n_trees = (p.width_m * p.height_m / 2500.0) as usize;
    for _ in 0..n_trees {
        let (c, h) = if rng.random::<bool>() && !cols.is_empty() {
            let &(c, h) = &cols[rng.random_range(0..cols.len())];
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            (c + side * (h + sidewalk * 0.5), rng.random_range(0.0..height as f64))
        } else if !rows.is_empty() {
            let &(c, h) = &rows[rng.random_range(0..rows.len())];
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            (rng.random_range(0.0..width as f64), c + side * (h + sidewalk * 0.5))
        } else {
            continue;
        };
        fill_disc(&mut r, c, h, rng.random_range(2.0..4.5) * ppm, VEGETATION);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn city_is_deterministic_and_has_every_class() {
        let p = CityParams { width_m: 400.0, height_m: 300.0, ..Default::default() };
        let a = city(&p);
        let b = city(&p);
        assert_eq!(a.data, b.data);
        assert_eq!((a.width, a.height), (800, 600));
        let mut counts = [0usize; 5];
        a.data.iter().for_each(|&v| counts[v as usize] += 1);
        for (class, &count) in counts.iter().enumerate().skip(1) {
            assert!(count as f64 / a.data.len() as f64 > 0.02, "class {class}: {counts:?}");
        }
        let c = city(&CityParams { seed: 2, ..p });
        assert_ne!(a.data, c.data);
    }
}
