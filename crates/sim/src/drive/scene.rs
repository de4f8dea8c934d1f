//! The drive-time world prepared for ray casting: a ground-class raster (tiles near the route)
//! and a uniform 2D grid over obstacle primitives (building walls and caps, tree trunks and
//! crowns, forest trees, parked and moving cars), traversed with a 2D DDA per ray.

use crate::draw::{Canvas, Grid, P2};
use crate::index::GridIndex;
use crate::noise;
use crate::world::{Polygon, StripKind, World};
use l2rsi_core::raster::GeoTransform;
use l2rsi_core::semantics::ROAD;
use rand::Rng;

/// SemanticKITTI label ids used by the simulator.
pub mod kitti {
    pub const NO_RETURN: u32 = 0;
    pub const CAR: u32 = 10;
    pub const ROAD: u32 = 40;
    pub const PARKING: u32 = 44;
    pub const SIDEWALK: u32 = 48;
    pub const OTHER_GROUND: u32 = 49;
    pub const BUILDING: u32 = 50;
    pub const OTHER_STRUCTURE: u32 = 52;
    pub const VEGETATION: u32 = 70;
    pub const TRUNK: u32 = 71;
    pub const TERRAIN: u32 = 72;
    pub const POLE: u32 = 80;
    pub const MOVING_CAR: u32 = 252;
}

/// Ground label bytes in the tile raster (compact codes, see [`ground_label`]).
const G_OTHER: u8 = 0;
const G_ROAD: u8 = 1;
const G_PARKING: u8 = 2;
const G_SIDEWALK: u8 = 3;
const G_TERRAIN: u8 = 4;
const G_NONE: u8 = 5;

/// Code → SemanticKITTI label of a ground hit (`NO_RETURN` for water).
#[inline]
pub fn ground_label(code: u8) -> u32 {
    match code {
        G_ROAD => kitti::ROAD,
        G_PARKING => kitti::PARKING,
        G_SIDEWALK => kitti::SIDEWALK,
        G_TERRAIN => kitti::TERRAIN,
        G_NONE => kitti::NO_RETURN,
        _ => kitti::OTHER_GROUND,
    }
}

/// Scene settings.
#[derive(Debug, Clone, Copy)]
pub struct SceneConfig {
    /// Ground raster resolution, metres.
    pub ground_px_m: f64,
    /// Obstacle grid cell, metres.
    pub cell_m: f64,
    /// Keep only what lies within this distance of the trajectory.
    pub reach_m: f64,
    /// Parked cars per km of road side (urban road kinds).
    pub parked_cars_per_km: f64,
    /// Moving (here: frozen in place) cars per km of lane.
    pub moving_cars_per_km: f64,
    /// Share of crown hits that pass through (foliage gaps).
    pub crown_porosity: f64,
    /// Spacing of trees synthesised inside forest/wood areas, metres.
    pub forest_tree_spacing_m: f64,
    pub seed: u64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            ground_px_m: 0.25,
            cell_m: 4.0,
            reach_m: 110.0,
            parked_cars_per_km: 40.0,
            moving_cars_per_km: 6.0,
            crown_porosity: 0.25,
            forest_tree_spacing_m: 7.0,
            seed: 1,
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Prim {
    /// Vertical wall `a → b` of a building, `z0..z1`.
    Wall { a: P2, b: P2, z0: f64, z1: f64 },
    /// Horizontal face of building `b` at height z (roofs below the sensor, overhang bottoms).
    Cap { b: u32, z: f64 },
    /// Vertical cylinder.
    Trunk { c: P2, r: f64, z1: f64 },
    /// Ellipsoid crown: horizontal radius r, vertical semi-axis h, centre height cz.
    Crown { c: P2, r: f64, h: f64, cz: f64 },
    /// Oriented box: centre, unit direction, half length/width, height.
    Car { c: P2, dir: [f64; 2], hl: f64, hw: f64, h: f64 },
}

/// A ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub p: [f64; 3],
    pub label: u32,
    /// True when the hit is on the ground.
    pub ground: bool,
}

/// Tiles of ground codes near the trajectory.
struct GroundTiles {
    origin: P2,
    tile_m: f64,
    px: usize,
    nx: usize,
    ny: usize,
    tiles: Vec<Option<Box<[u8]>>>,
}

impl GroundTiles {
    #[inline]
    fn code(&self, e: f64, n: f64) -> u8 {
        let fx = (e - self.origin[0]) / self.tile_m;
        let fy = (n - self.origin[1]) / self.tile_m;
        if !(fx >= 0.0 && fy >= 0.0) {
            return G_OTHER;
        }
        let (tx, ty) = (fx as usize, fy as usize);
        if tx >= self.nx || ty >= self.ny {
            return G_OTHER;
        }
        let Some(t) = &self.tiles[ty * self.nx + tx] else { return G_OTHER };
        let col = (((fx - tx as f64) * self.px as f64) as usize).min(self.px - 1);
        // Rows run north → south inside a tile.
        let row = self.px - 1 - (((fy - ty as f64) * self.px as f64) as usize).min(self.px - 1);
        t[row * self.px + col]
    }
}

/// The prepared scene.
pub struct Scene {
    origin: P2,
    cell_m: f64,
    nx: usize,
    ny: usize,
    cell_start: Vec<u32>,
    cell_items: Vec<u32>,
    cell_zmax: Vec<f32>,
    prims: Vec<Prim>,
    labels: Vec<u32>,
    /// Building polygons referenced by caps.
    polys: Vec<Polygon>,
    ground: GroundTiles,
    pub zmax: f64,
    porosity: f64,
    seed: u64,
    /// Counts for reports.
    pub n_parked: usize,
    pub n_moving: usize,
    pub n_forest_trees: usize,
}

/// Per-thread scratch for ray casting (mailboxing).
pub struct RayScratch {
    stamp: Vec<u32>,
    ray: u32,
}

impl Scene {
    pub fn scratch(&self) -> RayScratch {
        RayScratch { stamp: vec![0; self.prims.len()], ray: 0 }
    }

    /// Builds the scene for the region within `cfg.reach_m` of `path` (a dense polyline).
    /// `ego` is the driven path (cars are kept out of it).
    pub fn build(world: &World, path: &[P2], cfg: &SceneConfig) -> anyhow::Result<Self> {
        let mask = TileMask::around(path, cfg.reach_m)?;
        let ground =
            paint_ground(world, mask.origin, mask.tile_m, mask.tnx, mask.tny, &mask.near, cfg.ground_px_m)?;
        // Obstacle primitives, in a fixed order (the grid and every seeded draw depend on it).
        let mut ob = Obstacles::default();
        ob.add_buildings(world, &mask);
        for t in &world.trees {
            if mask.is_near(t.pos[0], t.pos[1]) {
                ob.add_tree(t.pos, t.crown_radius_m, t.height_m, t.trunk_radius_m);
            }
        }
        ob.add_forest_trees(world, &mask, cfg);
        ob.add_cars(world, path, &mask, cfg);
        let Obstacles { prims, labels, polys, n_forest_trees, n_parked, n_moving } = ob;

        // The uniform grid.
        let cell_m = cfg.cell_m;
        let nx = ((mask.tnx as f64 * mask.tile_m) / cell_m).ceil() as usize;
        let ny = ((mask.tny as f64 * mask.tile_m) / cell_m).ceil() as usize;
        let mut counts = vec![0u32; nx * ny + 1];
        let mut cell_zmax = vec![f32::NEG_INFINITY; nx * ny];
        let cell_range = |b: [f64; 4]| {
            let c0 = ((b[0] - mask.origin[0]) / cell_m).floor().max(0.0) as usize;
            let r0 = ((b[1] - mask.origin[1]) / cell_m).floor().max(0.0) as usize;
            let c1 = (((b[2] - mask.origin[0]) / cell_m).floor().max(0.0) as usize).min(nx - 1);
            let r1 = (((b[3] - mask.origin[1]) / cell_m).floor().max(0.0) as usize).min(ny - 1);
            (c0.min(nx - 1), r0.min(ny - 1), c1, r1)
        };
        let prim_box = |p: &Prim| -> ([f64; 4], f64) {
            match *p {
                Prim::Wall { a, b, z1, .. } => {
                    ([a[0].min(b[0]), a[1].min(b[1]), a[0].max(b[0]), a[1].max(b[1])], z1)
                }
                Prim::Cap { b, z } => (polys[b as usize].bbox().unwrap_or([0.0; 4]), z),
                Prim::Trunk { c, r, z1 } => ([c[0] - r, c[1] - r, c[0] + r, c[1] + r], z1),
                Prim::Crown { c, r, h, cz } => ([c[0] - r, c[1] - r, c[0] + r, c[1] + r], cz + h),
                Prim::Car { c, hl, h, .. } => {
                    let e = hl + 0.9;
                    ([c[0] - e, c[1] - e, c[0] + e, c[1] + e], h)
                }
            }
        };
        let boxes: Vec<([f64; 4], f64)> = prims.iter().map(prim_box).collect();
        let mut zmax: f64 = 0.0;
        for (b, z) in &boxes {
            zmax = zmax.max(*z);
            let (c0, r0, c1, r1) = cell_range(*b);
            for r in r0..=r1 {
                for c in c0..=c1 {
                    counts[r * nx + c] += 1;
                    let zm = &mut cell_zmax[r * nx + c];
                    *zm = zm.max(*z as f32);
                }
            }
        }
        let mut cell_start = vec![0u32; nx * ny + 1];
        for i in 0..nx * ny {
            cell_start[i + 1] = cell_start[i] + counts[i];
        }
        let mut fill = cell_start.clone();
        let mut cell_items = vec![0u32; cell_start[nx * ny] as usize];
        for (i, (b, _)) in boxes.iter().enumerate() {
            let (c0, r0, c1, r1) = cell_range(*b);
            for r in r0..=r1 {
                for c in c0..=c1 {
                    let k = r * nx + c;
                    cell_items[fill[k] as usize] = i as u32;
                    fill[k] += 1;
                }
            }
        }
        Ok(Self {
            origin: mask.origin,
            cell_m,
            nx,
            ny,
            cell_start,
            cell_items,
            cell_zmax,
            prims,
            labels,
            polys,
            ground,
            zmax,
            porosity: cfg.crown_porosity,
            seed: cfg.seed,
            n_parked,
            n_moving,
            n_forest_trees,
        })
    }

    /// Number of obstacle primitives.
    pub fn primitives(&self) -> usize {
        self.prims.len()
    }

    /// Ground code → label at a point (what a beam hitting the ground there sees).
    #[inline]
    pub fn ground_label_at(&self, e: f64, n: f64) -> u32 {
        ground_label(self.ground.code(e, n))
    }

    /// Casts a ray from `o` along the unit vector `d` up to `max_t`. `key` seeds the
    /// stochastic foliage gaps (a pure function of the ray).
    pub fn cast(&self, o: [f64; 3], d: [f64; 3], max_t: f64, key: u64, sc: &mut RayScratch) -> Option<Hit> {
        sc.ray = sc.ray.wrapping_add(1);
        if sc.ray == 0 {
            sc.stamp.fill(0);
            sc.ray = 1;
        }
        let ray = sc.ray;
        let mut t_end = max_t;
        let mut ground = false;
        if d[2] < -1e-9 {
            let tg = -o[2] / d[2];
            if tg < t_end {
                t_end = tg;
                ground = true;
            }
        }
        if d[2] > 1e-9 {
            let tz = (self.zmax - o[2]) / d[2];
            if tz < t_end {
                t_end = tz.max(0.0);
            }
        }
        let mut best_t = t_end;
        let mut best_label = 0u32;
        let mut hit_obj = false;
        // 2D DDA.
        let cm = self.cell_m;
        let lx = (o[0] - self.origin[0]) / cm;
        let ly = (o[1] - self.origin[1]) / cm;
        let (mut cx, mut cy) = (lx.floor() as i64, ly.floor() as i64);
        let step_x: i64 = if d[0] > 0.0 { 1 } else { -1 };
        let step_y: i64 = if d[1] > 0.0 { 1 } else { -1 };
        let inv_x = if d[0].abs() > 1e-12 { cm / d[0].abs() } else { f64::INFINITY };
        let inv_y = if d[1].abs() > 1e-12 { cm / d[1].abs() } else { f64::INFINITY };
        let mut t_max_x = if d[0] > 0.0 { (cx as f64 + 1.0 - lx) * inv_x } else { (lx - cx as f64) * inv_x };
        let mut t_max_y = if d[1] > 0.0 { (cy as f64 + 1.0 - ly) * inv_y } else { (ly - cy as f64) * inv_y };
        if !t_max_x.is_finite() {
            t_max_x = f64::INFINITY;
        }
        if !t_max_y.is_finite() {
            t_max_y = f64::INFINITY;
        }
        let mut t_enter = 0.0f64;
        loop {
            if t_enter > best_t {
                break;
            }
            let t_exit = t_max_x.min(t_max_y);
            if cx >= 0 && cy >= 0 && (cx as usize) < self.nx && (cy as usize) < self.ny {
                let k = cy as usize * self.nx + cx as usize;
                let zlow = o[2] + d[2] * if d[2] > 0.0 { t_enter } else { t_exit.min(best_t) };
                if (self.cell_zmax[k] as f64) >= zlow {
                    let (s, e) = (self.cell_start[k] as usize, self.cell_start[k + 1] as usize);
                    for &pi in &self.cell_items[s..e] {
                        let st = &mut sc.stamp[pi as usize];
                        if *st == ray {
                            continue;
                        }
                        *st = ray;
                        if let Some(t) = self.intersect(pi, o, d, best_t, key) {
                            if t < best_t {
                                best_t = t;
                                best_label = self.labels[pi as usize];
                                hit_obj = true;
                            }
                        }
                    }
                }
            } else if (cx < 0 && step_x < 0)
                || (cy < 0 && step_y < 0)
                || (cx >= 0 && cx as usize >= self.nx && step_x > 0)
                || (cy >= 0 && cy as usize >= self.ny && step_y > 0)
            {
                // Outside the grid and moving away from it.
                break;
            }
            if best_t <= t_exit {
                break;
            }
            t_enter = t_exit;
            if t_max_x < t_max_y {
                cx += step_x;
                t_max_x += inv_x;
            } else {
                cy += step_y;
                t_max_y += inv_y;
            }
        }
        let p = [o[0] + d[0] * best_t, o[1] + d[1] * best_t, o[2] + d[2] * best_t];
        if hit_obj {
            return Some(Hit { t: best_t, p, label: best_label, ground: false });
        }
        if ground {
            let label = self.ground_label_at(p[0], p[1]);
            if label == kitti::NO_RETURN {
                return None;
            }
            return Some(Hit { t: best_t, p: [p[0], p[1], 0.0], label, ground: true });
        }
        None
    }

    #[inline]
    fn intersect(&self, pi: u32, o: [f64; 3], d: [f64; 3], t_lim: f64, key: u64) -> Option<f64> {
        const EPS: f64 = 1e-6;
        match self.prims[pi as usize] {
            Prim::Wall { a, b, z0, z1 } => {
                let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                let den = d[0] * ey - d[1] * ex;
                if den.abs() < 1e-12 {
                    return None;
                }
                let (wx, wy) = (a[0] - o[0], a[1] - o[1]);
                let t = (wx * ey - wy * ex) / den;
                if t <= EPS || t >= t_lim {
                    return None;
                }
                let u = (wx * d[1] - wy * d[0]) / den;
                if !(0.0..=1.0).contains(&u) {
                    return None;
                }
                let z = o[2] + d[2] * t;
                (z >= z0 && z <= z1).then_some(t)
            }
            Prim::Cap { b, z } => {
                if d[2].abs() < 1e-12 {
                    return None;
                }
                let t = (z - o[2]) / d[2];
                if t <= EPS || t >= t_lim {
                    return None;
                }
                let p = [o[0] + d[0] * t, o[1] + d[1] * t];
                self.polys[b as usize].contains(p).then_some(t)
            }
            Prim::Trunk { c, r, z1 } => {
                let (ox, oy) = (o[0] - c[0], o[1] - c[1]);
                let a = d[0] * d[0] + d[1] * d[1];
                if a < 1e-12 {
                    return None;
                }
                let bq = ox * d[0] + oy * d[1];
                let cq = ox * ox + oy * oy - r * r;
                let disc = bq * bq - a * cq;
                if disc < 0.0 {
                    return None;
                }
                let t = (-bq - disc.sqrt()) / a;
                if t <= EPS || t >= t_lim {
                    return None;
                }
                let z = o[2] + d[2] * t;
                (z >= 0.0 && z <= z1).then_some(t)
            }
            Prim::Crown { c, r, h, cz } => {
                let s = r / h;
                let (ox, oy, oz) = (o[0] - c[0], o[1] - c[1], (o[2] - cz) * s);
                let (dx, dy, dz) = (d[0], d[1], d[2] * s);
                let a = dx * dx + dy * dy + dz * dz;
                let bq = ox * dx + oy * dy + oz * dz;
                let cq = ox * ox + oy * oy + oz * oz - r * r;
                let disc = bq * bq - a * cq;
                if disc < 0.0 {
                    return None;
                }
                let t = (-bq - disc.sqrt()) / a;
                if t <= EPS || t >= t_lim {
                    return None;
                }
                // Foliage gaps: some beams pass through the crown.
                if noise::unit(noise::hash3(self.seed ^ key, 0xC20, pi as u64)) < self.porosity {
                    return None;
                }
                Some(t)
            }
            Prim::Car { c, dir, hl, hw, h } => {
                // Into the box frame: u along dir, v left.
                let (ox, oy) = (o[0] - c[0], o[1] - c[1]);
                let ou = ox * dir[0] + oy * dir[1];
                let ov = -ox * dir[1] + oy * dir[0];
                let du = d[0] * dir[0] + d[1] * dir[1];
                let dv = -d[0] * dir[1] + d[1] * dir[0];
                let mut t0 = EPS;
                let mut t1 = t_lim;
                for (oo, dd, lo, hi) in [(ou, du, -hl, hl), (ov, dv, -hw, hw), (o[2], d[2], 0.15, h)] {
                    if dd.abs() < 1e-12 {
                        if oo < lo || oo > hi {
                            return None;
                        }
                    } else {
                        let (a, b) = ((lo - oo) / dd, (hi - oo) / dd);
                        let (a, b) = if a < b { (a, b) } else { (b, a) };
                        t0 = t0.max(a);
                        t1 = t1.min(b);
                        if t0 > t1 {
                            return None;
                        }
                    }
                }
                (t0 > EPS && t0 < t_lim).then_some(t0)
            }
        }
    }
}

/// The 64 m tiles within reach of the path: only what lies on them enters the scene.
struct TileMask {
    origin: P2,
    tile_m: f64,
    tnx: usize,
    tny: usize,
    near: Vec<bool>,
}

impl TileMask {
    fn around(path: &[P2], reach: f64) -> anyhow::Result<Self> {
        anyhow::ensure!(!path.is_empty(), "empty trajectory");
        let (mut min_e, mut min_n, mut max_e, mut max_n) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in path {
            min_e = min_e.min(p[0]);
            min_n = min_n.min(p[1]);
            max_e = max_e.max(p[0]);
            max_n = max_n.max(p[1]);
        }
        let tile_m = 64.0;
        let origin =
            [((min_e - reach) / tile_m).floor() * tile_m, ((min_n - reach) / tile_m).floor() * tile_m];
        let tnx = (((max_e + reach) - origin[0]) / tile_m).ceil() as usize + 1;
        let tny = (((max_n + reach) - origin[1]) / tile_m).ceil() as usize + 1;
        anyhow::ensure!(tnx * tny < 4_000_000, "route extent too large for the scene grid");
        // Tiles near the path: mark every tile within reach of a path sample (every 16 m).
        let mut near = vec![false; tnx * tny];
        let mut last: Option<P2> = None;
        for p in path {
            if last.is_some_and(|l| (l[0] - p[0]).hypot(l[1] - p[1]) < 16.0) {
                continue;
            }
            last = Some(*p);
            let r = reach + 16.0;
            let c0 = ((p[0] - r - origin[0]) / tile_m).floor().max(0.0) as usize;
            let c1 = (((p[0] + r - origin[0]) / tile_m).floor() as usize).min(tnx - 1);
            let r0 = ((p[1] - r - origin[1]) / tile_m).floor().max(0.0) as usize;
            let r1 = (((p[1] + r - origin[1]) / tile_m).floor() as usize).min(tny - 1);
            for ty in r0..=r1 {
                for tx in c0..=c1 {
                    let (cx, cy) =
                        (origin[0] + (tx as f64 + 0.5) * tile_m, origin[1] + (ty as f64 + 0.5) * tile_m);
                    // Distance from the path point to the tile box.
                    let dx = ((cx - p[0]).abs() - tile_m / 2.0).max(0.0);
                    let dy = ((cy - p[1]).abs() - tile_m / 2.0).max(0.0);
                    if dx.hypot(dy) <= reach {
                        near[ty * tnx + tx] = true;
                    }
                }
            }
        }
        Ok(Self { origin, tile_m, tnx, tny, near })
    }

    fn is_near(&self, e: f64, n: f64) -> bool {
        let fx = (e - self.origin[0]) / self.tile_m;
        let fy = (n - self.origin[1]) / self.tile_m;
        fx >= 0.0
            && fy >= 0.0
            && (fx as usize) < self.tnx
            && (fy as usize) < self.tny
            && self.near[fy as usize * self.tnx + fx as usize]
    }

    fn bbox_near(&self, b: [f64; 4]) -> bool {
        let (origin, tile_m, tnx, tny) = (self.origin, self.tile_m, self.tnx, self.tny);
        let c0 = ((b[0] - origin[0]) / tile_m).floor().max(0.0) as usize;
        let r0 = ((b[1] - origin[1]) / tile_m).floor().max(0.0) as usize;
        let c1f = ((b[2] - origin[0]) / tile_m).floor();
        let r1f = ((b[3] - origin[1]) / tile_m).floor();
        if c1f < 0.0 || r1f < 0.0 {
            return false;
        }
        let (c1, r1) = ((c1f as usize).min(tnx - 1), (r1f as usize).min(tny - 1));
        (r0..=r1).any(|r| (c0..=c1).any(|c| self.near[r * tnx + c]))
    }
}

/// How cars stand along one kerb or lane: mean gap, gap spread (a share of the gap), half
/// length and height ranges (m), whether they face against the line, their KITTI label.
struct CarRow {
    gap_m: f64,
    spacing: std::ops::Range<f64>,
    half_length_m: std::ops::Range<f64>,
    height_m: std::ops::Range<f64>,
    reverse: bool,
    label: u32,
}

/// The scene's obstacle primitives with their KITTI labels, and the polygons their caps use.
#[derive(Default)]
struct Obstacles {
    prims: Vec<Prim>,
    labels: Vec<u32>,
    polys: Vec<Polygon>,
    n_forest_trees: usize,
    n_parked: usize,
    n_moving: usize,
}

impl Obstacles {
    /// Building walls; roofs of buildings low enough to be seen from above the sensor, and the
    /// undersides of raised ones.
    fn add_buildings(&mut self, world: &World, mask: &TileMask) {
        let sensor_z = 1.8;
        for b in &world.buildings {
            let Some(bb) = b.polygon.bbox() else { continue };
            if !mask.bbox_near(bb) || b.height_m <= b.min_height_m {
                continue;
            }
            for ring in &b.polygon.rings {
                let n = ring.len();
                if n < 2 {
                    continue;
                }
                for i in 0..n {
                    let (a, c) = (ring[i], ring[(i + 1) % n]);
                    if a == c {
                        continue;
                    }
                    self.prims.push(Prim::Wall { a, b: c, z0: b.min_height_m, z1: b.height_m });
                    self.labels.push(kitti::BUILDING);
                }
            }
            let needs_roof = b.height_m < sensor_z + 0.5;
            if needs_roof || b.min_height_m > 0.0 {
                let bi = self.polys.len() as u32;
                self.polys.push(b.polygon.clone());
                if needs_roof {
                    self.prims.push(Prim::Cap { b: bi, z: b.height_m });
                    self.labels.push(kitti::BUILDING);
                }
                if b.min_height_m > 0.0 {
                    self.prims.push(Prim::Cap { b: bi, z: b.min_height_m });
                    self.labels.push(kitti::BUILDING);
                }
            }
        }
    }

    /// A tree: a trunk, and a crown (an ellipsoid whose top is at `height`, bottom at least
    /// 2.5 m above ground).
    fn add_tree(&mut self, pos: P2, r: f64, height: f64, trunk: f64) {
        let h = r.min(((height - 2.5) / 2.0).max(0.5));
        let cz = height - h;
        self.prims.push(Prim::Trunk { c: pos, r: trunk.max(0.08), z1: cz });
        self.labels.push(kitti::TRUNK);
        self.prims.push(Prim::Crown { c: pos, r, h, cz });
        self.labels.push(kitti::VEGETATION);
    }

    /// Trees inside forests and woods (OSM maps the area, not the trees).
    fn add_forest_trees(&mut self, world: &World, mask: &TileMask, cfg: &SceneConfig) {
        let sp = cfg.forest_tree_spacing_m.max(2.0);
        for (vi, v) in world.vegetation.iter().enumerate() {
            if v.height_m < 5.0 {
                continue;
            }
            let Some(bb) = v.polygon.bbox() else { continue };
            if !mask.bbox_near(bb) {
                continue;
            }
            let (i0, i1) = ((bb[0] / sp).floor() as i64, (bb[2] / sp).ceil() as i64);
            let (j0, j1) = ((bb[1] / sp).floor() as i64, (bb[3] / sp).ceil() as i64);
            if (i1 - i0) * (j1 - j0) > 50_000_000 {
                continue;
            }
            for j in j0..j1 {
                for i in i0..i1 {
                    let cx = (i as f64 + 0.5) * sp;
                    let cy = (j as f64 + 0.5) * sp;
                    if !mask.is_near(cx, cy) {
                        continue;
                    }
                    let id = (i as u64).wrapping_mul(0x9E37_79B9)
                        ^ (j as u64).wrapping_mul(0x85EB_CA77)
                        ^ vi as u64;
                    let mut rng = noise::rng_for(cfg.seed, 0xF0_2E57, id);
                    let p =
                        [cx + rng.random_range(-0.35..0.35) * sp, cy + rng.random_range(-0.35..0.35) * sp];
                    if !v.polygon.contains(p) {
                        continue;
                    }
                    let height = v.height_m * rng.random_range(0.6..1.0);
                    let r = (0.25 * height * rng.random_range(0.8..1.2)).clamp(1.5, sp * 0.6);
                    self.add_tree(p, r, height, 0.015 * height + 0.05);
                    self.n_forest_trees += 1;
                }
            }
        }
    }

    /// Cars strewn along `line` (of length `total`) at `row.gap_m` on average; those `keep`
    /// refuses are skipped after their draws, so the others stay where they were. Returns how
    /// many were placed.
    fn place_cars(
        &mut self,
        line: &[P2],
        total: f64,
        row: &CarRow,
        rng: &mut impl Rng,
        keep: &dyn Fn(P2) -> bool,
    ) -> usize {
        let mut placed = 0;
        let mut s = rng.random_range(0.0..row.gap_m);
        while s < total {
            let (p, mut dir) = point_along(line, s);
            s += row.gap_m * rng.random_range(row.spacing.clone());
            let hl = rng.random_range(row.half_length_m.clone());
            if !keep(p) {
                continue;
            }
            if row.reverse {
                dir = [-dir[0], -dir[1]];
            }
            let h = rng.random_range(row.height_m.clone());
            self.prims.push(Prim::Car { c: p, dir, hl, hw: 0.9, h });
            self.labels.push(row.label);
            placed += 1;
        }
        placed
    }

    /// Parked cars at the kerbs and frozen traffic in the lanes, kept out of the ego path.
    fn add_cars(&mut self, world: &World, path: &[P2], mask: &TileMask, cfg: &SceneConfig) {
        let mut ego = GridIndex::new(10.0);
        for (i, w) in path.windows(2).enumerate() {
            if let Some(b) = crate::draw::bbox([w[0], w[1]]) {
                ego.insert(b, i as u32);
            }
        }
        // A car whose centre comes within 1.9 m of the ego path would overlap the ego car.
        let clear_of_ego = |c: P2| {
            !ego.any_near(c, 3.0, |i| {
                let i = i as usize;
                crate::draw::dist_to_segment(c, path[i], path[i + 1]) < 1.9
            })
        };
        let keep = |p: P2| mask.is_near(p[0], p[1]) && clear_of_ego(p);
        for (ri, road) in world.roads.iter().enumerate() {
            use crate::world::RoadKind as K;
            if road.tunnel {
                continue;
            }
            let Some(bb) = crate::draw::bbox(road.line.iter().copied()) else { continue };
            if !mask.bbox_near(bb) {
                continue;
            }
            let parking = matches!(
                road.kind,
                K::Secondary | K::Tertiary | K::Residential | K::Unclassified | K::LivingStreet | K::Road
            ) && !road.link
                && !road.bridge;
            let total = crate::draw::polyline_length(&road.line);
            let mut rng = noise::rng_for(cfg.seed, 0xCA25, ri as u64);
            // Parked cars at both kerbs (half on the kerb on narrow streets).
            if parking && cfg.parked_cars_per_km > 0.0 {
                for sign in [1.0, -1.0] {
                    let lat =
                        if road.width_m >= 9.0 { road.width_m / 2.0 - 1.0 } else { road.width_m / 2.0 + 0.1 };
                    let line = crate::draw::offset_polyline(&road.line, sign * lat);
                    let row = CarRow {
                        gap_m: 1000.0 / cfg.parked_cars_per_km,
                        spacing: 0.4..1.6,
                        half_length_m: 2.0..2.45,
                        height_m: 1.4..1.75,
                        reverse: false,
                        label: kitti::CAR,
                    };
                    self.n_parked += self.place_cars(&line, total, &row, &mut rng, &keep);
                }
            }
            // Traffic in the lanes (frozen: one position per drive).
            if cfg.moving_cars_per_km > 0.0 {
                let lanes: &[f64] = if road.oneway { &[0.0] } else { &[1.0, -1.0] };
                for &sign in lanes {
                    let lat = sign * super::route::lane_offset_m(road.width_m, road.oneway);
                    let line = crate::draw::offset_polyline(&road.line, -lat);
                    let row = CarRow {
                        gap_m: 1000.0 / cfg.moving_cars_per_km,
                        spacing: 0.3..1.7,
                        half_length_m: 2.0..2.5,
                        height_m: 1.4..1.8,
                        reverse: sign < 0.0,
                        label: kitti::MOVING_CAR,
                    };
                    self.n_moving += self.place_cars(&line, total, &row, &mut rng, &keep);
                }
            }
        }
    }
}

fn point_along(line: &[P2], s: f64) -> (P2, [f64; 2]) {
    let mut acc = 0.0;
    for w in line.windows(2) {
        let l = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        if l > 0.0 && acc + l >= s {
            let t = (s - acc) / l;
            let dir = [(w[1][0] - w[0][0]) / l, (w[1][1] - w[0][1]) / l];
            return ([w[0][0] + t * (w[1][0] - w[0][0]), w[0][1] + t * (w[1][1] - w[0][1])], dir);
        }
        acc += l;
    }
    let n = line.len();
    if n >= 2 {
        let (a, b) = (line[n - 2], line[n - 1]);
        let l = (b[0] - a[0]).hypot(b[1] - a[1]).max(1e-12);
        return (b, [(b[0] - a[0]) / l, (b[1] - a[1]) / l]);
    }
    (line.first().copied().unwrap_or([0.0, 0.0]), [1.0, 0.0])
}

/// Paints the ground (what lies *under* crowns and cars) into the marked tiles, in the
/// satellite renderer's order minus roofs and crowns.
fn paint_ground(
    world: &World,
    origin: P2,
    tile_m: f64,
    nx: usize,
    ny: usize,
    near: &[bool],
    px_m: f64,
) -> anyhow::Result<GroundTiles> {
    anyhow::ensure!(px_m > 0.0 && px_m <= tile_m, "ground pixel {px_m} m out of range");
    let px = (tile_m / px_m).round() as usize;
    // One index over every ground item, ids = (layer << 24 | index) in paint order.
    #[derive(Clone, Copy)]
    enum Item {
        Garden(usize),
        Veg(usize),
        Water(usize),
        Bare(usize),
        PavedRoad(usize),
        Road(usize),
        PavedOther(usize),
        Path(usize),
    }
    let mut items: Vec<(i64, Item)> = Vec::new();
    let mut index = GridIndex::new(tile_m);
    let add =
        |index: &mut GridIndex, items: &mut Vec<(i64, Item)>, b: Option<[f64; 4]>, order: i64, it: Item| {
            if let Some(b) = b {
                index.insert(b, items.len() as u32);
                items.push((order, it));
            }
        };
    let pad = |b: Option<[f64; 4]>, w: f64| b.map(|b| [b[0] - w, b[1] - w, b[2] + w, b[3] + w]);
    let big = 1i64 << 40;
    for (i, a) in world.gardens.areas.iter().enumerate() {
        add(&mut index, &mut items, a.bbox(), i as i64, Item::Garden(i));
    }
    for (i, v) in world.vegetation.iter().enumerate() {
        add(&mut index, &mut items, v.polygon.bbox(), big + i as i64, Item::Veg(i));
    }
    for (i, w) in world.water.iter().enumerate() {
        add(&mut index, &mut items, w.bbox(), 2 * big + i as i64, Item::Water(i));
    }
    for (i, s) in world.bare_strips.iter().enumerate() {
        add(
            &mut index,
            &mut items,
            pad(crate::draw::bbox(s.line.iter().copied()), s.width_m),
            3 * big + i as i64,
            Item::Bare(i),
        );
    }
    for (i, a) in world.paved.iter().enumerate().filter(|(_, a)| a.class == ROAD) {
        add(&mut index, &mut items, a.polygon.bbox(), 4 * big + i as i64, Item::PavedRoad(i));
    }
    for (i, r) in world.roads.iter().enumerate().filter(|(_, r)| !r.tunnel) {
        let order = 5 * big + (r.layer as i64 + 128) * (1 << 30) + i as i64;
        add(
            &mut index,
            &mut items,
            pad(crate::draw::bbox(r.line.iter().copied()), r.width_m),
            order,
            Item::Road(i),
        );
    }
    for (i, a) in world.paved.iter().enumerate().filter(|(_, a)| a.class != ROAD) {
        add(&mut index, &mut items, a.polygon.bbox(), 7 * big + i as i64, Item::PavedOther(i));
    }
    for (i, p) in world.paths.iter().enumerate() {
        add(
            &mut index,
            &mut items,
            pad(crate::draw::bbox(p.line.iter().copied()), p.width_m),
            8 * big + i as i64,
            Item::Path(i),
        );
    }
    let mut tiles: Vec<Option<Box<[u8]>>> = vec![None; nx * ny];
    let mut cand: Vec<u32> = Vec::new();
    for ty in 0..ny {
        for tx in 0..nx {
            if !near[ty * nx + tx] {
                continue;
            }
            let (e0, n0) = (origin[0] + tx as f64 * tile_m, origin[1] + ty as f64 * tile_m);
            let transform =
                GeoTransform { origin_e: e0, origin_n: n0 + tile_m, pixel_w: px_m, pixel_h: px_m };
            let mut data = vec![G_OTHER; px * px];
            cand.clear();
            index.any_in([e0, n0, e0 + tile_m, n0 + tile_m], |id| {
                cand.push(id);
                false
            });
            cand.sort_unstable_by_key(|&id| items[id as usize].0);
            cand.dedup();
            let mut c = Canvas { grid: Grid { width: px, height: px, transform }, data: &mut data };
            for &id in &cand {
                match items[id as usize].1 {
                    Item::Garden(i) => {
                        let g = &world.gardens;
                        c.polygon_with(&g.areas[i].rings, |row, col, p| {
                            let (e, n) = transform.pixel_centre(col as f64, row as f64);
                            if g.is_vegetation(e, n) {
                                *p = G_TERRAIN;
                            }
                        });
                    }
                    Item::Veg(i) => c.polygon(&world.vegetation[i].polygon.rings, G_TERRAIN),
                    Item::Water(i) => c.polygon(&world.water[i].rings, G_NONE),
                    Item::Bare(i) => {
                        let s = &world.bare_strips[i];
                        let code = if matches!(s.kind, StripKind::River | StripKind::Canal) {
                            G_NONE
                        } else {
                            G_OTHER
                        };
                        c.polyline(&s.line, s.width_m, code);
                    }
                    Item::PavedRoad(i) => {
                        let a = &world.paved[i];
                        let code = if a.kind.contains("parking") { G_PARKING } else { G_ROAD };
                        c.polygon(&a.polygon.rings, code);
                    }
                    Item::Road(i) => {
                        let r = &world.roads[i];
                        c.polyline(&r.line, r.width_m, G_ROAD);
                    }
                    Item::PavedOther(i) => c.polygon(&world.paved[i].polygon.rings, G_SIDEWALK),
                    Item::Path(i) => {
                        let p = &world.paths[i];
                        c.polyline(&p.line, p.width_m, G_SIDEWALK);
                    }
                }
            }
            tiles[ty * nx + tx] = Some(data.into_boxed_slice());
        }
    }
    Ok(GroundTiles { origin, tile_m, px, nx, ny, tiles })
}
