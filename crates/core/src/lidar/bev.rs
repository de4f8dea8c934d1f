//! Query BEV from labelled points (SPEC §3).
//!
//! Points in `base_link` (x forward, y left, z up) are rotated into ENU with the heading yaw
//! ψ (0 = east, counter-clockwise positive): `E = x cosψ − y sinψ`, `N = x sinψ + y cosψ`.
//! The `d × d` square centred on the origin is split into `input_px²` cells of side
//! `d / input_px`; cell `(col, row)` covers `E ∈ [−d/2 + col·c, −d/2 + (col+1)·c)` and
//! `N ∈ (d/2 − (row+1)·c, d/2 − row·c]`, so the output is north-up (row 0 = north edge,
//! column 0 = west edge) and a 90° change of heading maps cells exactly onto cells. Each cell
//! takes the class of its top-most (largest z) point among points of mapped classes; ties keep
//! the first point.

use super::LidarError;
use crate::bev::SemanticImage;
use crate::semantics::{LabelMap, NUM_CLASSES, UNKNOWN};
use serde::{Deserialize, Serialize};

/// A dense raw-label → class table (0 = ignored), indexed by the low 16 bits of a label.
#[derive(Clone)]
pub struct LabelLut {
    table: Box<[u8; 1 << 16]>,
}

impl LabelLut {
    /// Builds the table from a raw-label → class map; classes outside `0..NUM_CLASSES` become ignored.
    pub fn new(map: &LabelMap) -> Self {
        let mut table = Box::new([UNKNOWN; 1 << 16]);
        for (&raw, &class) in &map.map {
            // LabelMap refuses classes outside 1..=4 on construction; clamp anyway so a
            // hand-built map cannot put an out-of-range index into an image.
            table[raw as usize] = if (class as usize) < NUM_CLASSES { class } else { UNKNOWN };
        }
        Self { table }
    }

    /// Class of a raw label (low 16 bits used); 0 = ignored.
    #[inline]
    pub fn class_of(&self, raw_label: u32) -> u8 {
        self.table[(raw_label & 0xFFFF) as usize]
    }
}

impl Default for LabelLut {
    fn default() -> Self {
        Self::new(&LabelMap::default())
    }
}

impl From<&LabelMap> for LabelLut {
    fn from(map: &LabelMap) -> Self {
        Self::new(map)
    }
}

impl std::fmt::Debug for LabelLut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mapped = self.table.iter().filter(|&&c| c != UNKNOWN).count();
        f.debug_struct("LabelLut").field("mapped_labels", &mapped).finish()
    }
}

/// BEV geometry and filters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BevParams {
    /// Side `d` of the square, metres (SPEC default 60).
    pub submap_m: f64,
    /// Output side in pixels (the encoder's `l2rsi.input_px`, e.g. 128).
    pub input_px: usize,
    /// Points with z below this (metres, base_link) are dropped. Default −10 m: far below any
    /// ground a vehicle-mounted sensor sees within 30 m, so it only removes multipath ghosts
    /// reflected "under" the road.
    pub min_z: f32,
    /// Points with z above this are dropped. Default +30 m: keeps walls, roofs of buildings up
    /// to about ten storeys and tree canopies (all visible from above, as in the map), while
    /// removing spurious returns high above the scene (birds, rain, dust, sensor noise), which
    /// would otherwise win the top-most test in their cell.
    pub max_z: f32,
}

impl Default for BevParams {
    fn default() -> Self {
        Self { submap_m: 60.0, input_px: 128, min_z: -10.0, max_z: 30.0 }
    }
}

impl BevParams {
    /// Largest accepted `input_px` (keeps the per-call buffers small).
    pub const MAX_PX: usize = 4096;

    /// Defaults with another output side, pixels.
    pub fn with_px(input_px: usize) -> Self {
        Self { input_px, ..Self::default() }
    }

    /// Refuses a non-positive `submap_m`, `input_px` outside `1..=MAX_PX` or an empty z range.
    pub fn validate(&self) -> Result<(), LidarError> {
        if !(self.submap_m.is_finite() && self.submap_m > 0.0) {
            return Err(LidarError::InvalidParams(format!(
                "submap_m must be a positive length, got {}",
                self.submap_m
            )));
        }
        if self.input_px == 0 || self.input_px > Self::MAX_PX {
            return Err(LidarError::InvalidParams(format!(
                "input_px must be in 1..={}, got {}",
                Self::MAX_PX,
                self.input_px
            )));
        }
        if self.min_z.is_nan() || self.max_z.is_nan() || self.min_z > self.max_z {
            return Err(LidarError::InvalidParams(format!(
                "z range [{}, {}] is empty (min_z must not exceed max_z)",
                self.min_z, self.max_z
            )));
        }
        Ok(())
    }
}

/// Where the points went. Each point is counted once, in the first bucket that applies, in the
/// order `non_finite`, `ignored_class`, `z_filtered`, `out_of_square`, `kept`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BevStats {
    /// Every point of the cloud, including non-finite ones.
    pub points_in: usize,
    /// Points that landed in a cell (whether or not they were the top-most there).
    pub kept: usize,
    /// Points whose label maps to no class.
    pub ignored_class: usize,
    /// Points outside the `d × d` square around the vehicle.
    pub out_of_square: usize,
    /// Points with z outside `[min_z, max_z]`.
    pub z_filtered: usize,
    /// Points with a NaN or infinite coordinate.
    pub non_finite: usize,
    /// Cells that received a class.
    pub occupied_cells: usize,
}

/// Projects a labelled cloud into a north-up semantic BEV (SPEC §3). `yaw_enu` is the heading
/// of base_link's x axis in ENU radians (0 = east, CCW positive).
pub fn bev_from_points(
    cloud: &super::PointCloud,
    yaw_enu: f64,
    lut: &LabelLut,
    params: &BevParams,
) -> Result<(SemanticImage, BevStats), LidarError> {
    let mut acc = BevAccumulator::new(yaw_enu, lut, params)?;
    for (p, &label) in cloud.xyz.iter().zip(&cloud.labels) {
        acc.push(p[0], p[1], p[2], label);
    }
    Ok(acc.finish(cloud.len()))
}

/// Points buffered before they are projected together (a block fits in the L1 cache).
const BLOCK: usize = 64;

/// The loop of [`bev_from_points`], fed one point at a time, so that a parser can feed the
/// points of an upload straight in without building a cloud first (`kitti::bev_from_kitti`).
/// Points are buffered and projected a block at a time ([`project_block`], vectorised) before
/// each kept point is folded into its cell in input order, so the image and the statistics are
/// those of projecting and folding each point as it comes.
pub(crate) struct BevAccumulator<'a> {
    lut: &'a LabelLut,
    geometry: Geometry,
    min_z: f32,
    max_z: f32,
    top: Vec<f32>,
    img: SemanticImage,
    st: BevStats,
    /// The buffered block: `len` points' coordinates and classes.
    len: usize,
    xs: [f32; BLOCK],
    ys: [f32; BLOCK],
    zs: [f32; BLOCK],
    classes: [u8; BLOCK],
    /// Per buffered point, its cell, or −1 when it is not kept (set by [`project_block`]).
    cells: [i32; BLOCK],
}

/// What [`project_block`] needs to place a point: the rotation, the square and the z range.
#[derive(Clone, Copy)]
struct Geometry {
    half: f64,
    inv_cell: f64,
    pxf: f64,
    px: i32,
    sin: f64,
    cos: f64,
    /// `min_z` and `max_z` clamped to finite values, so that `lo ≤ z ≤ hi` also refuses a
    /// non-finite z (and means `min_z ≤ z ≤ max_z` for a finite one).
    lo: f32,
    hi: f32,
}

/// The cell of each buffered point (−1 when the point is not kept: unmapped class, z outside the
/// range, non-finite, or outside the square). Branch-free so that it vectorises; also compiled
/// for AVX2 and for SSE4.1 (whose `roundsd` is the floor; the x86-64 baseline calls libm's) and
/// picked at run time. The arithmetic is the per-point rule's, in the same order
/// (`E = x cosψ − y sinψ`, `u = (E + d/2) / c`, …; Rust never fuses it into FMAs), so every
/// point lands in the same cell either way.
#[multiversion::multiversion(targets("x86_64+avx2+fma", "x86_64+sse4.1"))]
fn project_block(
    g: &Geometry,
    (xs, ys, zs): (&[f32; BLOCK], &[f32; BLOCK], &[f32; BLOCK]),
    classes: &[u8; BLOCK],
    cells: &mut [i32; BLOCK],
) {
    // 1.5 · 2⁵²: adding it to an integer-valued f64 in [0, 2³¹) leaves that integer in the low
    // 32 bits of the sum, a conversion that vectorises (`as i32` saturates lane by lane).
    const TO_INT: f64 = 6_755_399_441_055_744.0;
    for k in 0..BLOCK {
        let (x, y, z) = (f64::from(xs[k]), f64::from(ys[k]), zs[k]);
        let e = x * g.cos - y * g.sin;
        let n = x * g.sin + y * g.cos;
        // Continuous cell coordinates; the half-open ranges follow the module doc. A NaN or
        // infinite x or y gives a non-finite u or v, which fails these comparisons.
        let u = (e + g.half) * g.inv_cell;
        let v = (g.half - n) * g.inv_cell;
        let kept = (classes[k] != UNKNOWN)
            & (z >= g.lo)
            & (z <= g.hi)
            & (u >= 0.0)
            & (u < g.pxf)
            & (v >= 0.0)
            & (v < g.pxf);
        // A kept u, v lies in [0, px): its floor is the truncation `u as usize` would give.
        let (u, v) = if kept { (u, v) } else { (0.0, 0.0) };
        let col = (u.floor() + TO_INT).to_bits() as i32;
        let row = (v.floor() + TO_INT).to_bits() as i32;
        cells[k] = if kept { row * g.px + col } else { -1 };
    }
}

impl<'a> BevAccumulator<'a> {
    pub(crate) fn new(yaw_enu: f64, lut: &'a LabelLut, params: &BevParams) -> Result<Self, LidarError> {
        params.validate()?;
        if !yaw_enu.is_finite() {
            return Err(LidarError::InvalidParams(format!("heading must be finite, got {yaw_enu}")));
        }
        let px = params.input_px;
        let (sin, cos) = yaw_enu.sin_cos();
        let geometry = Geometry {
            half: params.submap_m / 2.0,
            inv_cell: px as f64 / params.submap_m,
            pxf: px as f64,
            // validate() keeps input_px ≤ MAX_PX, so cells fit an i32.
            px: px as i32,
            sin,
            cos,
            lo: params.min_z.max(f32::MIN),
            hi: params.max_z.min(f32::MAX),
        };
        Ok(Self {
            lut,
            geometry,
            min_z: params.min_z,
            max_z: params.max_z,
            top: vec![f32::NEG_INFINITY; px * px],
            img: SemanticImage::empty(px, px),
            st: BevStats::default(),
            len: 0,
            xs: [0.0; BLOCK],
            ys: [0.0; BLOCK],
            zs: [0.0; BLOCK],
            classes: [UNKNOWN; BLOCK],
            cells: [-1; BLOCK],
        })
    }

    /// One point in `base_link`; counted in the first [`BevStats`] bucket that applies.
    #[inline]
    pub(crate) fn push(&mut self, x: f32, y: f32, z: f32, label: u32) {
        if self.len == BLOCK {
            self.flush();
        }
        let k = self.len;
        (self.xs[k], self.ys[k], self.zs[k]) = (x, y, z);
        self.classes[k] = self.lut.class_of(label);
        self.len = k + 1;
    }

    /// Whole KITTI records in place (`points` 16 bytes each, `labels` 4, as many of each), as
    /// [`Self::push`] of every one in order: copied straight into the block's columns, a block
    /// at a time, instead of one call (and one full-block test) per point.
    pub(crate) fn push_records(&mut self, points: &[u8], labels: &[u8]) {
        let (mut points, mut labels) = (points.chunks_exact(16), labels.chunks_exact(4));
        loop {
            if self.len == BLOCK {
                self.flush();
            }
            let k0 = self.len;
            let (xs, ys, zs, classes) =
                (&mut self.xs[k0..], &mut self.ys[k0..], &mut self.zs[k0..], &mut self.classes[k0..]);
            let mut filled = 0;
            // The block's free slots come first: a zip stops at its first iterator's end before
            // it takes an item from the second, so no record is taken for a full block.
            let slots = xs.iter_mut().zip(ys.iter_mut().zip(zs)).zip(classes);
            for (((x, (y, z)), class), (p, l)) in slots.zip(points.by_ref().zip(labels.by_ref())) {
                let label;
                (*x, *y, *z, label) = super::kitti::decode_record(p, l);
                *class = self.lut.class_of(label);
                filled += 1;
            }
            self.len = k0 + filled;
            if self.len < BLOCK {
                return;
            }
        }
    }

    /// Projects the buffered block and folds its points into their cells, in input order: a
    /// cell takes the class of its top-most point, the first one on a tie.
    fn flush(&mut self) {
        project_block(&self.geometry, (&self.xs, &self.ys, &self.zs), &self.classes, &mut self.cells);
        let n = std::mem::take(&mut self.len);
        for k in 0..n {
            let (z, class) = (self.zs[k], self.classes[k]);
            let Ok(cell) = usize::try_from(self.cells[k]) else {
                self.count_dropped(self.xs[k], self.ys[k], z, class);
                continue;
            };
            self.st.kept += 1;
            if let (Some(t), Some(c)) = (self.top.get_mut(cell), self.img.data.get_mut(cell)) {
                if z > *t {
                    *t = z;
                    *c = class;
                }
            }
        }
    }

    /// The bucket of a point that was not kept, in the order [`BevStats`] documents.
    fn count_dropped(&mut self, x: f32, y: f32, z: f32, class: u8) {
        let st = &mut self.st;
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            st.non_finite += 1;
        } else if class == UNKNOWN {
            st.ignored_class += 1;
        } else if z < self.min_z || z > self.max_z {
            st.z_filtered += 1;
        } else {
            st.out_of_square += 1;
        }
    }

    /// The image and its statistics; `points_in` is every point of the input.
    pub(crate) fn finish(mut self, points_in: usize) -> (SemanticImage, BevStats) {
        self.flush();
        self.st.points_in = points_in;
        self.st.occupied_cells = self.img.data.iter().filter(|&&v| v != UNKNOWN).count();
        (self.img, self.st)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lidar::PointCloud;
    use crate::semantics::{BUILDING, ROAD, SIDEWALK, VEGETATION};
    use std::f64::consts::{FRAC_PI_2, PI};

    fn params(px: usize) -> BevParams {
        BevParams { submap_m: 60.0, input_px: px, ..BevParams::default() }
    }

    fn cloud(points: &[([f32; 3], u32)]) -> PointCloud {
        PointCloud { xyz: points.iter().map(|p| p.0).collect(), labels: points.iter().map(|p| p.1).collect() }
    }

    #[test]
    fn facing_east_puts_forward_points_east() {
        // 6 px of 10 m. A building 25 m ahead, a road 25 m to the left, a sidewalk behind.
        let c = cloud(&[([25.0, 0.5, 0.0], 50), ([0.5, 25.0, -1.7], 40), ([-25.0, 0.5, -1.7], 48)]);
        let (img, st) = bev_from_points(&c, 0.0, &LabelLut::default(), &params(6)).unwrap();
        // Facing east: ahead = east (col 5), left = north (row 0), behind = west (col 0).
        // (25, 0.5) → E 25, N 0.5 → col 5, row 2.
        assert_eq!(img.get(5, 2), BUILDING);
        assert_eq!(img.get(3, 0), ROAD);
        assert_eq!(img.get(0, 2), SIDEWALK);
        assert_eq!((st.kept, st.occupied_cells), (3, 3));
        // Facing north: ahead = north, left = west.
        let (img, _) = bev_from_points(&c, FRAC_PI_2, &LabelLut::default(), &params(6)).unwrap();
        // (25, 0.5) → E −0.5, N 25 → col 2, row 0; (0.5, 25) → E −25 → col 0; behind → south.
        assert_eq!(img.get(2, 0), BUILDING);
        assert_eq!(img.get(0, 2), ROAD);
        assert_eq!(img.get(2, 5), SIDEWALK);
    }

    #[test]
    fn top_most_point_wins_and_ignored_classes_do_not_count() {
        let c = cloud(&[
            ([1.1, 1.3, -1.8], 40), // road
            ([1.2, 1.1, 3.0], 70),  // tree above it: wins
            ([1.1, 1.2, 5.0], 10),  // car (ignored) even higher: dropped before the test
            ([1.3, 1.3, 45.0], 50), // far above max_z: filtered
            ([1.0, 1.0, f32::NAN], 50),
            ([40.0, 0.0, 0.0], 50),  // outside the square
            ([-1.0, -1.0, 0.0], 48), // another cell
        ]);
        let (img, st) = bev_from_points(&c, 0.0, &LabelLut::default(), &params(60)).unwrap();
        assert_eq!(img.get(31, 28), VEGETATION); // E 1.2, N 1.1 → col 31, row 28
        assert_eq!(img.get(29, 31), SIDEWALK);
        assert_eq!(
            st,
            BevStats {
                points_in: 7,
                kept: 3,
                ignored_class: 1,
                out_of_square: 1,
                z_filtered: 1,
                non_finite: 1,
                occupied_cells: 2
            }
        );
    }

    #[test]
    fn square_edges_are_half_open() {
        // d = 60, 60 px of 1 m, facing east (E = x, N = y).
        let c = cloud(&[
            ([-30.0, 30.0, 0.0], 50), // west and north edge: inside, cell (0, 0)
            ([30.0, 0.0, 0.0], 50),   // east edge: outside
            ([0.0, -30.0, 0.0], 50),  // south edge: outside
            ([0.0, 0.0, 0.0], 40),    // origin: cell (30, 30)
        ]);
        let (img, st) = bev_from_points(&c, 0.0, &LabelLut::default(), &params(60)).unwrap();
        assert_eq!(img.get(0, 0), BUILDING);
        assert_eq!(img.get(30, 30), ROAD);
        assert_eq!((st.kept, st.out_of_square), (2, 2));
    }

    #[test]
    fn ninety_degrees_rotates_the_image() {
        let mut pts = Vec::new();
        for i in 0..2000u32 {
            let a = i as f32 * 0.7;
            let r = (i % 97) as f32 * 0.4;
            pts.push(([r * a.cos(), r * a.sin(), (i % 13) as f32 * 0.3], [40, 48, 50, 70][(i % 4) as usize]));
        }
        let c = cloud(&pts);
        let lut = LabelLut::default();
        let (a, _) = bev_from_points(&c, 0.3, &lut, &params(64)).unwrap();
        let (b, _) = bev_from_points(&c, 0.3 + FRAC_PI_2, &lut, &params(64)).unwrap();
        // +90°: (E, N) → (−N, E), i.e. cell (col, row) → (row, px − 1 − col).
        let mut same = 0;
        for r in 0..64 {
            for col in 0..64 {
                same += (a.get(col, r) == b.get(r, 63 - col)) as usize;
            }
        }
        assert!(same >= 4096 - 10, "{same}");
        let (c180, _) = bev_from_points(&c, 0.3 + PI, &lut, &params(64)).unwrap();
        assert_ne!(c180, a);
    }

    #[test]
    fn ties_keep_the_first_point_and_signed_zeros_tie() {
        let lut = LabelLut::default();
        let p = params(60);
        for (first, second) in [(0.0f32, -0.0f32), (-0.0, 0.0), (1.5, 1.5)] {
            let c = cloud(&[([0.2, 0.2, first], 40), ([0.3, 0.3, second], 50)]);
            let (img, _) = bev_from_points(&c, 0.0, &lut, &p).unwrap();
            assert_eq!(img.get(30, 29), ROAD, "{first} then {second}");
        }
        let c = cloud(&[([0.2, 0.2, -1.0], 40), ([0.3, 0.3, -0.5], 50), ([0.3, 0.2, -0.75], 48)]);
        assert_eq!(bev_from_points(&c, 0.0, &lut, &p).unwrap().0.get(30, 29), BUILDING);
    }

    /// The per-point rule as SPEC §3 states it (the accumulator before it projected in blocks):
    /// the oracle the blocked accumulator must equal, image and statistics.
    fn reference(cloud: &PointCloud, yaw: f64, lut: &LabelLut, p: &BevParams) -> (SemanticImage, BevStats) {
        let px = p.input_px;
        let (half, inv_cell, pxf) = (p.submap_m / 2.0, px as f64 / p.submap_m, px as f64);
        let (sin, cos) = yaw.sin_cos();
        let mut top = vec![f32::NEG_INFINITY; px * px];
        let mut img = SemanticImage::empty(px, px);
        let mut st = BevStats { points_in: cloud.len(), ..BevStats::default() };
        for (&[x, y, z], &label) in cloud.xyz.iter().zip(&cloud.labels) {
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                st.non_finite += 1;
                continue;
            }
            let class = lut.class_of(label);
            if class == UNKNOWN {
                st.ignored_class += 1;
                continue;
            }
            if z < p.min_z || z > p.max_z {
                st.z_filtered += 1;
                continue;
            }
            let (x, y) = (x as f64, y as f64);
            let (e, n) = (x * cos - y * sin, x * sin + y * cos);
            let (u, v) = ((e + half) * inv_cell, (half - n) * inv_cell);
            if !(u >= 0.0 && u < pxf && v >= 0.0 && v < pxf) {
                st.out_of_square += 1;
                continue;
            }
            let i = (v as usize) * px + (u as usize);
            st.kept += 1;
            if z > top[i] {
                top[i] = z;
                img.data[i] = class;
            }
        }
        st.occupied_cells = img.data.iter().filter(|&&v| v != UNKNOWN).count();
        (img, st)
    }

    #[test]
    fn blocks_equal_the_per_point_rule() {
        let lut = LabelLut::default();
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        // Points on cell edges (multiples of the cell side, the square's edges), ties, huge and
        // non-finite coordinates, unknown labels; lengths around the block size.
        let special =
            [0.0, -0.0, 30.0, -30.0, 29.999_998, -30.000_002, 1e30, -1e30, f32::MAX, f32::MIN_POSITIVE];
        let non_finite = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
        for n in [0, 1, BLOCK - 1, BLOCK, BLOCK + 1, 3 * BLOCK + 7, 5_000] {
            let mut c = PointCloud::default();
            for _ in 0..n {
                let mut coord = |scale: f32| match next() % 16 {
                    0 => special[(next() % special.len() as u64) as usize],
                    1 => non_finite[(next() % 3) as usize],
                    2 => ((next() % 129) as f32 - 64.0) * (60.0 / 128.0),
                    _ => ((next() % 20_000) as f32 / 10_000.0 - 1.0) * scale,
                };
                let (x, y, z) = (coord(40.0), coord(40.0), coord(15.0).clamp(-20.0, 40.0));
                let label = [40u32, 44, 48, 50, 70, 72, 0, 10, 252, (5 << 16) | 50][(next() % 10) as usize];
                let z = if next() % 20 == 0 { non_finite[(next() % 3) as usize] } else { z };
                c.push([x, y, z], label);
            }
            for (yaw, px, min_z, max_z) in [
                (0.0, 128, -10.0, 30.0),
                (0.7, 128, -10.0, 30.0),
                (FRAC_PI_2, 64, -10.0, 30.0),
                (-2.5, 7, f32::NEG_INFINITY, f32::INFINITY),
                (PI, 1, 0.0, 0.0),
                (1e3, 4096, -1.0, 2.0),
            ] {
                let p = BevParams { input_px: px, min_z, max_z, ..BevParams::default() };
                let got = bev_from_points(&c, yaw, &lut, &p).unwrap();
                assert_eq!(
                    got,
                    reference(&c, yaw, &lut, &p),
                    "{n} points, yaw {yaw}, {px} px, z [{min_z}, {max_z}]"
                );
            }
        }
    }

    #[test]
    fn params_are_validated() {
        let c = PointCloud::default();
        let lut = LabelLut::default();
        for p in [
            BevParams { input_px: 0, ..BevParams::default() },
            BevParams { submap_m: -1.0, ..BevParams::default() },
            BevParams { submap_m: f64::NAN, ..BevParams::default() },
            BevParams { min_z: 5.0, max_z: 1.0, ..BevParams::default() },
            BevParams { input_px: 100_000, ..BevParams::default() },
        ] {
            assert_eq!(bev_from_points(&c, 0.0, &lut, &p).unwrap_err().code(), "invalid_params", "{p:?}");
        }
        assert!(bev_from_points(&c, f64::NAN, &lut, &BevParams::default()).is_err());
        let (img, st) = bev_from_points(&c, 1.0, &lut, &BevParams::default()).unwrap();
        assert_eq!((img.width, img.height, st.points_in), (128, 128, 0));
    }

    #[test]
    fn custom_label_map() {
        let map = LabelMap::from_pairs([(7, ROAD)]).unwrap();
        let lut = LabelLut::from(&map);
        assert_eq!(lut.class_of(7 | (9 << 16)), ROAD);
        assert_eq!(lut.class_of(40), UNKNOWN);
        let bad = LabelMap { map: [(3u16, 9u8)].into_iter().collect() };
        assert_eq!(LabelLut::new(&bad).class_of(3), UNKNOWN);
    }
}
