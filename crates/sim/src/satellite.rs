//! The world seen from above as a semantic raster, with the flaws of a real segmentation.
//!
//! Paint order, low to high: gardens, vegetation areas, water and rail beds (unknown), paved
//! road areas and roads, paved sidewalk areas and sidewalks/paths, building roofs, tree crowns
//! (a crown hides what is under it). Flaws, all seeded: noise-displaced class boundaries,
//! boundary pixels flipped to a neighbour's class, and small misclassified blobs.

use super::draw::{Canvas, P2};
use super::noise;
use super::world::World;
use indicatif::ProgressBar;
use l2rsi_core::raster::{Bounds, GeoTransform, SemanticRaster};
use l2rsi_core::semantics::{BUILDING, NUM_CLASSES, ROAD, SIDEWALK, UNKNOWN, VEGETATION};
use serde::{Deserialize, Serialize};

/// Segmentation flaws. `Default` is moderate; [`FlawConfig::none`] gives the clean raster.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlawConfig {
    /// Largest displacement of class boundaries (metres); smooth noise, so edges wobble.
    pub edge_warp_m: f64,
    /// Feature size of the displacement noise (metres).
    pub edge_warp_scale_m: f64,
    /// Probability that a pixel on a class boundary takes a neighbour's class.
    pub boundary_flip: f64,
    /// Misclassified blobs per hectare.
    pub blobs_per_ha: f64,
    /// Blob radius range (metres).
    pub blob_radius_m: [f64; 2],
}

impl Default for FlawConfig {
    fn default() -> Self {
        Self {
            edge_warp_m: 0.75,
            edge_warp_scale_m: 5.0,
            boundary_flip: 0.2,
            blobs_per_ha: 2.0,
            blob_radius_m: [0.6, 2.5],
        }
    }
}

impl FlawConfig {
    pub fn none() -> Self {
        Self {
            edge_warp_m: 0.0,
            edge_warp_scale_m: 5.0,
            boundary_flip: 0.0,
            blobs_per_ha: 0.0,
            blob_radius_m: [0.6, 2.5],
        }
    }

    pub fn is_none(&self) -> bool {
        self.edge_warp_m <= 0.0 && self.boundary_flip <= 0.0 && self.blobs_per_ha <= 0.0
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SatelliteConfig {
    pub pixel_m: f64,
    pub seed: u64,
    pub flaws: FlawConfig,
}

impl Default for SatelliteConfig {
    fn default() -> Self {
        Self { pixel_m: 0.5, seed: 1, flaws: FlawConfig::default() }
    }
}

/// The raster grid covering `bounds` at `pixel_m`, snapped outwards to whole pixels of a
/// 10 m-aligned grid when the pixel size divides 10 m (stable across re-renders).
pub fn grid_for(bounds: &Bounds, pixel_m: f64) -> anyhow::Result<(usize, usize, GeoTransform)> {
    anyhow::ensure!(pixel_m.is_finite() && pixel_m > 0.0, "pixel size {pixel_m} m must be positive");
    anyhow::ensure!(bounds.max_e > bounds.min_e && bounds.max_n > bounds.min_n, "empty bounds {bounds:?}");
    let per10 = 10.0 / pixel_m;
    let snap = if (per10 - per10.round()).abs() < 1e-9 { 10.0 } else { pixel_m };
    let min_e = (bounds.min_e / snap).floor() * snap;
    let max_n = (bounds.max_n / snap).ceil() * snap;
    let width = ((bounds.max_e - min_e) / pixel_m).ceil().max(1.0);
    let height = ((max_n - bounds.min_n) / pixel_m).ceil().max(1.0);
    anyhow::ensure!(
        width * height <= 4.0e9,
        "raster of {width} × {height} px is too large; crop or use larger pixels"
    );
    Ok((
        width as usize,
        height as usize,
        GeoTransform { origin_e: min_e, origin_n: max_n, pixel_w: pixel_m, pixel_h: pixel_m },
    ))
}

/// Paints the world without flaws. `bounds` defaults to the world's.
pub fn render_clean(
    world: &World,
    bounds: Option<Bounds>,
    pixel_m: f64,
    pb: &ProgressBar,
) -> anyhow::Result<SemanticRaster> {
    let (width, height, transform) = grid_for(&bounds.unwrap_or(world.bounds), pixel_m)?;
    let mut r =
        SemanticRaster { width, height, data: vec![UNKNOWN; width * height], transform, crs: world.crs };
    let total = world.gardens.areas.len()
        + world.vegetation.len()
        + world.water.len()
        + world.bare_strips.len()
        + world.paved.len()
        + world.roads.len()
        + world.paths.len()
        + world.buildings.len()
        + world.trees.len();
    pb.set_length(total as u64);
    pb.set_position(0);
    let mut c = Canvas::new(&mut r);

    let g = &world.gardens;
    for a in &g.areas {
        let t = transform;
        c.polygon_with(&a.rings, |row, col, px| {
            let (e, n) = t.pixel_centre(col as f64, row as f64);
            if g.is_vegetation(e, n) {
                *px = VEGETATION;
            }
        });
        pb.inc(1);
    }
    for v in &world.vegetation {
        c.polygon(&v.polygon.rings, VEGETATION);
        pb.inc(1);
    }
    for w in &world.water {
        c.polygon(&w.rings, UNKNOWN);
        pb.inc(1);
    }
    for s in &world.bare_strips {
        c.polyline(&s.line, s.width_m, UNKNOWN);
        pb.inc(1);
    }
    for a in world.paved.iter().filter(|a| a.class == ROAD) {
        c.polygon(&a.polygon.rings, ROAD);
        pb.inc(1);
    }
    // Lower layers first so a bridge's road stays on top of what it crosses.
    let mut roads: Vec<_> = world.roads.iter().filter(|r| !r.tunnel).collect();
    roads.sort_by_key(|r| r.layer);
    for rd in roads {
        c.polyline(&rd.line, rd.width_m, ROAD);
        pb.inc(1);
    }
    for a in world.paved.iter().filter(|a| a.class != ROAD) {
        c.polygon(&a.polygon.rings, a.class);
        pb.inc(1);
    }
    for p in &world.paths {
        c.polyline(&p.line, p.width_m, SIDEWALK);
        pb.inc(1);
    }
    for b in &world.buildings {
        c.polygon(&b.polygon.rings, BUILDING);
        pb.inc(1);
    }
    for t in &world.trees {
        c.disc(t.pos, t.crown_radius_m, VEGETATION);
        pb.inc(1);
    }
    pb.set_position(total as u64);
    Ok(r)
}

/// Renders the world and applies the flaws.
pub fn render(
    world: &World,
    bounds: Option<Bounds>,
    cfg: &SatelliteConfig,
    pb: &ProgressBar,
) -> anyhow::Result<SemanticRaster> {
    let mut r = render_clean(world, bounds, cfg.pixel_m, pb)?;
    apply_flaws(&mut r, &cfg.flaws, cfg.seed, pb);
    Ok(r)
}

/// Value noise (same lattice as [`noise::value_noise`]) evaluated row by row: the two lattice
/// rows bracketing the raster row are cached, so a pixel costs a few multiplications.
struct RowNoise {
    seed: u64,
    inv_scale: f64,
    iy: i64,
    top: Vec<f64>,
    bot: Vec<f64>,
    sy: f64,
}

impl RowNoise {
    fn new(seed: u64, width_px: usize, scale_px: f64) -> Self {
        let n = (width_px as f64 / scale_px).ceil() as usize + 2;
        Self { seed, inv_scale: 1.0 / scale_px, iy: i64::MIN, top: vec![0.0; n], bot: vec![0.0; n], sy: 0.0 }
    }

    /// Moves to raster row coordinate `y` (pixels).
    fn set_row(&mut self, y: f64) {
        let yl = y * self.inv_scale;
        let iy = yl.floor() as i64;
        if iy != self.iy {
            let seed = self.seed;
            if iy == self.iy + 1 {
                std::mem::swap(&mut self.top, &mut self.bot);
            } else {
                for (ix, v) in self.top.iter_mut().enumerate() {
                    *v = noise::lattice(seed, ix as i64, iy);
                }
            }
            for (ix, v) in self.bot.iter_mut().enumerate() {
                *v = noise::lattice(seed, ix as i64, iy + 1);
            }
            self.iy = iy;
        }
        let ty = yl - iy as f64;
        self.sy = ty * ty * (3.0 - 2.0 * ty);
    }

    #[inline]
    fn at(&self, x: f64) -> f64 {
        let xl = x * self.inv_scale;
        let ix = xl as usize;
        let tx = xl - ix as f64;
        let sx = tx * tx * (3.0 - 2.0 * tx);
        let a = self.top[ix] + (self.top[ix + 1] - self.top[ix]) * sx;
        let b = self.bot[ix] + (self.bot[ix + 1] - self.bot[ix]) * sx;
        a + (b - a) * self.sy
    }
}

/// Applies the segmentation flaws in place (memory: a few raster rows besides the raster).
pub fn apply_flaws(r: &mut SemanticRaster, f: &FlawConfig, seed: u64, pb: &ProgressBar) {
    let px = r.transform.pixel_w.min(r.transform.pixel_h);
    if f.edge_warp_m > 0.0 {
        warp_edges(r, f.edge_warp_m / px, (f.edge_warp_scale_m / px).max(1.0), seed, pb);
    }
    if f.boundary_flip > 0.0 {
        flip_boundaries(r, f.boundary_flip, seed, pb);
    }
    if f.blobs_per_ha > 0.0 {
        paint_blobs(r, f, seed);
    }
}

/// Resamples every pixel from a smoothly displaced position: class boundaries wobble by up to
/// `amp_px` pixels with features of `scale_px`, as segmentation edges of imagery do.
fn warp_edges(r: &mut SemanticRaster, amp_px: f64, scale_px: f64, seed: u64, pb: &ProgressBar) {
    let (w, h) = (r.width, r.height);
    let reach = amp_px.ceil() as usize + 1;
    let slots = 2 * reach + 1;
    // Ring of original rows: slot k % slots holds original row k while it may still be read.
    let mut ring = vec![0u8; slots * w];
    let copy_row = |ring: &mut [u8], data: &[u8], k: usize| {
        ring[(k % slots) * w..(k % slots + 1) * w].copy_from_slice(&data[k * w..(k + 1) * w]);
    };
    for k in 0..reach.min(h) {
        copy_row(&mut ring, &r.data, k);
    }
    pb.set_length(h as u64);
    pb.set_position(0);
    let (sx_seed, sy_seed) = (noise::hash3(seed, 0x3a4, 1), noise::hash3(seed, 0x3a4, 2));
    let mut nx = RowNoise::new(sx_seed, w, scale_px);
    let mut ny = RowNoise::new(sy_seed, w, scale_px);
    // Finer second octave for raggedness at the pixel scale.
    let mut nx2 = RowNoise::new(sx_seed ^ 0x99, w, scale_px / 3.0);
    let mut ny2 = RowNoise::new(sy_seed ^ 0x99, w, scale_px / 3.0);
    let (mut vert, mut left, mut right) = (vec![0u8; w], vec![0usize; w], vec![0usize; w]);
    for row in 0..h {
        if row + reach < h {
            copy_row(&mut ring, &r.data, row + reach);
        }
        let y = row as f64 + 0.5;
        for n in [&mut nx, &mut ny, &mut nx2, &mut ny2] {
            n.set_row(y);
        }
        // Skip the noise where every pixel the warp could read has one class (most of a map):
        // `vert[c]` is that class if the window's rows agree in column c, else 255, and the
        // runs of equal `vert` to the left/right say whether the columns agree too.
        let (r0, r1) = (row.saturating_sub(reach), (row + reach).min(h - 1));
        vert.copy_from_slice(&ring[(r0 % slots) * w..(r0 % slots + 1) * w]);
        for k in r0 + 1..=r1 {
            let other = &ring[(k % slots) * w..(k % slots + 1) * w];
            for (v, &o) in vert.iter_mut().zip(other) {
                // Branch-free so it vectorises.
                *v |= 0u8.wrapping_sub((*v != o) as u8);
            }
        }
        for c in 0..w {
            left[c] = if c > 0 && vert[c] == vert[c - 1] { left[c - 1] + 1 } else { 0 };
        }
        for c in (0..w).rev() {
            right[c] = if c + 1 < w && vert[c] == vert[c + 1] { right[c + 1] + 1 } else { 0 };
        }
        let out = &mut r.data[row * w..(row + 1) * w];
        for (col, o) in out.iter_mut().enumerate() {
            if vert[col] != 255 && left[col] >= reach.min(col) && right[col] >= reach.min(w - 1 - col) {
                *o = vert[col];
                continue;
            }
            let x = col as f64 + 0.5;
            let dx = amp_px * (0.75 * nx.at(x) + 0.25 * nx2.at(x));
            let dy = amp_px * (0.75 * ny.at(x) + 0.25 * ny2.at(x));
            let sc = (x + dx).floor().clamp(0.0, (w - 1) as f64) as usize;
            let sr = (y + dy).floor().clamp(r0 as f64, r1 as f64) as usize;
            *o = ring[(sr % slots) * w + sc];
        }
        if row % 256 == 0 {
            pb.set_position(row as u64);
        }
    }
    pb.set_position(h as u64);
}

/// Flips boundary pixels (a 4-neighbour of another class) to that neighbour's class with
/// probability `p`.
fn flip_boundaries(r: &mut SemanticRaster, p: f64, seed: u64, pb: &ProgressBar) {
    let (w, h) = (r.width, r.height);
    let mut prev = vec![0u8; w];
    let mut cur = vec![0u8; w];
    let salt = noise::hash3(seed, 0xf11b, 0);
    let thresh = (p.clamp(0.0, 1.0) * (u32::MAX as f64)) as u64;
    pb.set_length(h as u64);
    pb.set_position(0);
    for row in 0..h {
        std::mem::swap(&mut prev, &mut cur);
        cur.copy_from_slice(&r.data[row * w..(row + 1) * w]);
        // Rows below are still original; the row above is `prev` (original copy).
        let (head, tail) = r.data.split_at_mut((row + 1) * w);
        let out = &mut head[row * w..];
        let below = if row + 1 < h { Some(&tail[..w]) } else { None };
        for col in 0..w {
            let c = cur[col];
            let mut cand = [c; 4];
            let mut n = 0;
            let mut push = |v: u8| {
                if v != c {
                    cand[n] = v;
                    n += 1;
                }
            };
            if col > 0 {
                push(cur[col - 1]);
            }
            if col + 1 < w {
                push(cur[col + 1]);
            }
            if row > 0 {
                push(prev[col]);
            }
            if let Some(b) = below {
                push(b[col]);
            }
            if n == 0 {
                continue;
            }
            let hsh = noise::mix64(salt ^ (row * w + col) as u64);
            if (hsh & 0xffff_ffff) < thresh {
                out[col] = cand[((hsh >> 32) as usize) % n];
            }
        }
        if row % 256 == 0 {
            pb.set_position(row as u64);
        }
    }
    pb.set_position(h as u64);
}

/// The class a segmentation plausibly confuses `c` with: cars and shadows on roads, bare soil
/// in vegetation, vegetation on flat roofs, …
fn confused_class(c: u8, u: f64) -> u8 {
    let table: &[(u8, f64)] = match c {
        ROAD => &[(UNKNOWN, 0.45), (SIDEWALK, 0.3), (VEGETATION, 0.25)],
        SIDEWALK => &[(ROAD, 0.5), (VEGETATION, 0.3), (UNKNOWN, 0.2)],
        VEGETATION => &[(UNKNOWN, 0.6), (ROAD, 0.2), (BUILDING, 0.2)],
        BUILDING => &[(UNKNOWN, 0.4), (ROAD, 0.3), (VEGETATION, 0.3)],
        _ => &[(VEGETATION, 0.55), (ROAD, 0.25), (BUILDING, 0.2)],
    };
    let mut acc = 0.0;
    for &(k, p) in table {
        acc += p;
        if u < acc {
            return k;
        }
    }
    table[table.len() - 1].0
}

/// Small irregular blobs of a confused class, uniformly over the raster.
fn paint_blobs(r: &mut SemanticRaster, f: &FlawConfig, seed: u64) {
    let b = r.bounds();
    let area_ha = (b.max_e - b.min_e) * (b.max_n - b.min_n) / 10_000.0;
    let count = (area_ha * f.blobs_per_ha).round() as u64;
    let [rmin, rmax] = [f.blob_radius_m[0].max(0.0), f.blob_radius_m[1].max(f.blob_radius_m[0])];
    let mut shapes = Vec::with_capacity(count as usize);
    for i in 0..count {
        let h = |k: u64| noise::unit(noise::hash3(seed, 0xb10b + k, i));
        let c: P2 = [b.min_e + h(0) * (b.max_e - b.min_e), b.min_n + h(1) * (b.max_n - b.min_n)];
        let under = r.class_at(c[0], c[1]);
        let class = confused_class(under, h(2));
        let radius = rmin + (rmax - rmin) * h(3) * h(3); // mostly small
        let aspect = 0.5 + 0.5 * h(4);
        let rot = h(5) * std::f64::consts::PI;
        let ring: Vec<P2> = (0..12)
            .map(|k| {
                let a = k as f64 / 12.0 * std::f64::consts::TAU;
                let jitter = 0.75 + 0.5 * noise::unit(noise::hash3(seed, 0xb1e, i * 16 + k));
                let (x, y) = (a.cos() * radius * jitter, a.sin() * radius * aspect * jitter);
                [c[0] + x * rot.cos() - y * rot.sin(), c[1] + x * rot.sin() + y * rot.cos()]
            })
            .collect();
        shapes.push((ring, class));
    }
    let mut canvas = Canvas::new(r);
    for (ring, class) in shapes {
        canvas.polygon(std::slice::from_ref(&ring), class);
    }
}

/// Pixel counts per class (index ≥ NUM_CLASSES counted in the last slot).
pub fn class_counts(r: &SemanticRaster) -> [u64; NUM_CLASSES + 1] {
    let mut hist = [0u64; 256];
    for &v in &r.data {
        hist[v as usize] += 1;
    }
    let mut out = [0u64; NUM_CLASSES + 1];
    for (v, &n) in hist.iter().enumerate() {
        out[v.min(NUM_CLASSES)] += n;
    }
    out
}

/// Share of pixels per class (unknown, road, sidewalk, vegetation, building).
pub fn class_shares(r: &SemanticRaster) -> [f64; NUM_CLASSES] {
    let c = class_counts(r);
    let total = r.data.len().max(1) as f64;
    std::array::from_fn(|i| c[i] as f64 / total)
}
