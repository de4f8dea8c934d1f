//! Spatial index over a map's submap centres, built once per map and cached by the caller.
//!
//! SPEC §3 puts every map submap centre on a grid of multiples of `grid_m` (20 m), so the index
//! is a compressed-row grid: the submaps sorted by (row, column), one offset per grid row of the
//! bounding box. A rectangle query is one binary search per row and a contiguous walk, and the
//! scoring code (see `stpe`) can share per-column and per-row integrals between all submaps of a
//! column or row. Positions in the sorted order also index the per-thread scoring scratch, so
//! neighbouring submaps of a row are neighbours in memory.

use super::RefineError;

/// How far (m) a centre may sit from its grid node and still count as on the grid.
const ON_GRID_TOL_M: f64 = 1e-3;
/// Upper bound on grid rows in a map's bounding box: 2^22 rows of 20 m is 84,000 km, so only
/// garbage coordinates hit it, and it keeps the row table below 16 MiB.
const MAX_ROWS: i64 = 1 << 22;
/// Grid indices must stay well inside `i32` so that `ix ± reach` never overflows.
const MAX_CELL_INDEX: f64 = (1u64 << 30) as f64;
/// The dense cell table is built while the rows' column spans total at most this many cells per
/// submap (plus a constant): road maps fill a third to a half of their bounding box, so it costs
/// 8–12 bytes per submap; a sparse map (far-apart parts) falls back to binary search per row.
const DENSE_CELLS_PER_SUBMAP: usize = 16;

/// Grid index over the submap centres of one map (not serialised; rebuild it from the centres).
#[derive(Debug, Clone)]
pub struct MapIndex {
    grid_m: f64,
    /// Centre of each submap, by submap id (the index into the map's submap array).
    centres: Vec<[f64; 2]>,
    /// Grid row of the first row-table entry.
    row0: i64,
    /// `row_start[i]..row_start[i + 1]` are the positions of grid row `row0 + i`.
    row_start: Vec<u32>,
    /// Grid column of each position (sorted within a row).
    cols: Vec<i32>,
    /// Submap id of each position.
    ids: Vec<u32>,
    /// Position of each submap id.
    pos_of: Vec<u32>,
    col_min: i64,
    col_max: i64,
    /// Per grid row, what a row walk needs in one cache line.
    meta: Vec<RowMeta>,
    /// Dense cells over each row's column span: `dense[meta.dense + (c − meta.first)]` is the
    /// position of the submap at column `c`, or `u32::MAX`. Empty when not built (sparse maps,
    /// or several submaps on one node), and rows are then binary-searched.
    dense: Vec<u32>,
}

#[derive(Debug, Clone, Copy)]
struct RowMeta {
    start: u32,
    end: u32,
    /// First and last column (`i32::MAX`, `i32::MIN` for an empty row).
    first: i32,
    last: i32,
    /// Offset of the row's dense cells, `u32::MAX` without them.
    dense: u32,
}

impl MapIndex {
    /// Builds the index. `centres[id]` is the (easting, northing) of submap `id` in the map CRS;
    /// every centre must lie on a multiple of `grid_m` on both axes (SPEC §3). Several submaps on
    /// one grid node are allowed.
    pub fn new(centres: &[[f64; 2]], grid_m: f64) -> Result<Self, RefineError> {
        if !(grid_m.is_finite() && grid_m > 0.0) {
            return Err(RefineError::InvalidMap(format!(
                "grid step must be a positive number, got {grid_m}"
            )));
        }
        if centres.len() >= u32::MAX as usize {
            return Err(RefineError::InvalidMap(format!(
                "{} submaps is more than u32 ids allow",
                centres.len()
            )));
        }
        let mut cells: Vec<(i64, i64, u32)> = Vec::with_capacity(centres.len());
        for (id, c) in centres.iter().enumerate() {
            let mut cell = [0i64; 2];
            for axis in 0..2 {
                let v = c[axis];
                let i = (v / grid_m).round();
                if !v.is_finite() || i.abs() > MAX_CELL_INDEX || (v - i * grid_m).abs() > ON_GRID_TOL_M {
                    return Err(RefineError::InvalidMap(format!(
                        "submap {id} centre ({}, {}) is not on the {grid_m} m grid",
                        c[0], c[1]
                    )));
                }
                cell[axis] = i as i64;
            }
            cells.push((cell[1], cell[0], id as u32));
        }
        cells.sort_unstable();
        let (row0, rows) = match (cells.first(), cells.last()) {
            (Some(a), Some(b)) => (a.0, b.0 - a.0 + 1),
            _ => (0, 0),
        };
        if rows > MAX_ROWS {
            return Err(RefineError::InvalidMap(format!(
                "submap centres span {rows} grid rows (more than {MAX_ROWS}); are the coordinates metric?"
            )));
        }
        let mut row_start = vec![0u32; rows as usize + 1];
        for &(iy, _, _) in &cells {
            row_start[(iy - row0) as usize + 1] += 1;
        }
        for i in 1..row_start.len() {
            row_start[i] += row_start[i - 1];
        }
        let mut cols = Vec::with_capacity(cells.len());
        let mut ids = Vec::with_capacity(cells.len());
        let mut pos_of = vec![0u32; cells.len()];
        let (mut col_min, mut col_max) = (i64::MAX, i64::MIN);
        for (p, &(_, ix, id)) in cells.iter().enumerate() {
            cols.push(ix as i32);
            ids.push(id);
            pos_of[id as usize] = p as u32;
            col_min = col_min.min(ix);
            col_max = col_max.max(ix);
        }
        let mut m = Self {
            grid_m,
            centres: centres.to_vec(),
            row0,
            row_start,
            cols,
            ids,
            pos_of,
            col_min,
            col_max,
            meta: Vec::new(),
            dense: Vec::new(),
        };
        m.build_rows();
        Ok(m)
    }

    fn build_rows(&mut self) {
        let rows = self.row_start.len().saturating_sub(1);
        let span = |i: usize| {
            let (a, b) = (self.row_start[i] as usize, self.row_start[i + 1] as usize);
            if a == b {
                0
            } else {
                (i64::from(self.cols[b - 1]) - i64::from(self.cols[a]) + 1) as usize
            }
        };
        let total: usize = (0..rows).map(span).sum();
        let shared_node = (0..rows).any(|i| {
            self.cols[self.row_start[i] as usize..self.row_start[i + 1] as usize]
                .windows(2)
                .any(|c| c[0] == c[1])
        });
        let table = !shared_node && total <= DENSE_CELLS_PER_SUBMAP * self.ids.len() + 65_536;
        let mut meta = Vec::with_capacity(rows);
        let mut dense = Vec::with_capacity(if table { total } else { 0 });
        for i in 0..rows {
            let (a, b) = (self.row_start[i], self.row_start[i + 1]);
            let row = &self.cols[a as usize..b as usize];
            let mut m = RowMeta { start: a, end: b, first: i32::MAX, last: i32::MIN, dense: u32::MAX };
            if let (Some(&first), Some(&last)) = (row.first(), row.last()) {
                (m.first, m.last) = (first, last);
                if table {
                    m.dense = dense.len() as u32;
                    dense.resize(dense.len() + (i64::from(last) - i64::from(first) + 1) as usize, u32::MAX);
                    for (k, &c) in row.iter().enumerate() {
                        dense[m.dense as usize + (i64::from(c) - i64::from(first)) as usize] = a + k as u32;
                    }
                }
            }
            meta.push(m);
        }
        (self.meta, self.dense) = (meta, dense);
    }

    /// Number of submaps.
    pub fn len(&self) -> usize {
        self.centres.len()
    }

    /// True when the map has no submaps.
    pub fn is_empty(&self) -> bool {
        self.centres.is_empty()
    }

    /// Grid step in metres.
    pub fn grid_m(&self) -> f64 {
        self.grid_m
    }

    /// Centre of submap `id`, if it exists.
    pub fn centre(&self, id: u32) -> Option<[f64; 2]> {
        self.centres.get(id as usize).copied()
    }

    /// All centres by submap id.
    pub fn centres(&self) -> &[[f64; 2]] {
        &self.centres
    }

    /// The submap on the grid node nearest to `(e, n)`, if there is one (the lowest id if several).
    pub fn at_node(&self, e: f64, n: f64) -> Option<u32> {
        let (ix, iy) = ((e / self.grid_m).round(), (n / self.grid_m).round());
        if !(ix.abs() <= MAX_CELL_INDEX && iy.abs() <= MAX_CELL_INDEX) {
            return None;
        }
        let (base, cols) = self.row(iy as i64);
        let k = cols.partition_point(|&c| i64::from(c) < ix as i64);
        (cols.get(k).copied().map(i64::from) == Some(ix as i64)).then(|| self.ids[base + k])
    }

    /// The submap whose centre is nearest to `(e, n)` within `radius` (inclusive; the lowest id
    /// of those equally near), if any.
    pub fn nearest_within(&self, e: f64, n: f64, radius: f64) -> Option<u32> {
        let mut best: Option<(f64, u32)> = None;
        self.scan_within(e, n, radius, |id| {
            let c = self.centre(id).unwrap_or([f64::NAN; 2]);
            let d = (c[0] - e).hypot(c[1] - n);
            if best.is_none_or(|(bd, bid)| d < bd || (d == bd && id < bid)) {
                best = Some((d, id));
            }
            true
        });
        best.map(|(_, id)| id)
    }

    /// Whether any submap centre is within `radius` (Euclidean, inclusive) of `(e, n)`: the
    /// test of [`Self::within`] without collecting the ids, stopping at the first.
    pub fn any_within(&self, e: f64, n: f64, radius: f64) -> bool {
        let mut found = false;
        self.scan_within(e, n, radius, |_| {
            found = true;
            false
        });
        found
    }

    /// Ids of the submaps whose centre is within `radius` (Euclidean, inclusive) of `(e, n)`, ascending.
    pub fn within(&self, e: f64, n: f64, radius: f64) -> Vec<u32> {
        let mut out = Vec::new();
        self.scan_within(e, n, radius, |id| {
            out.push(id);
            true
        });
        out.sort_unstable();
        out
    }

    /// Calls `f` with the id of each submap whose centre is within `radius` of `(e, n)` (none
    /// for a non-finite point or radius), until it returns `false`.
    fn scan_within(&self, e: f64, n: f64, radius: f64, mut f: impl FnMut(u32) -> bool) {
        if !(e.is_finite() && n.is_finite() && radius.is_finite() && radius >= 0.0) {
            return;
        }
        let Some((iy0, iy1)) = self.row_span(n - radius, n + radius) else { return };
        let Some((ix0, ix1)) = self.col_span(e - radius, e + radius) else { return };
        let mut go_on = true;
        for iy in iy0..=iy1 {
            self.for_each_in_row(iy, (ix0, ix1), |p, _| {
                let id = self.ids[p];
                let q = self.centres[id as usize];
                if go_on && (q[0] - e).powi(2) + (q[1] - n).powi(2) <= radius * radius {
                    go_on = f(id);
                }
            });
            if !go_on {
                return;
            }
        }
    }

    /// Grid rows whose node lies in `[lo, hi]`, clamped to the map; `None` when empty.
    pub(crate) fn row_span(&self, lo: f64, hi: f64) -> Option<(i64, i64)> {
        if self.row_start.len() < 2 {
            return None;
        }
        let last = self.row0 + self.row_start.len() as i64 - 2;
        span(lo, hi, self.grid_m, self.row0, last)
    }

    /// Grid columns whose node lies in `[lo, hi]`, clamped to the map; `None` when empty.
    pub(crate) fn col_span(&self, lo: f64, hi: f64) -> Option<(i64, i64)> {
        if self.ids.is_empty() {
            return None;
        }
        span(lo, hi, self.grid_m, self.col_min, self.col_max)
    }

    /// Grid extent `[col_min, col_max, row_min, row_max]`; `None` for an empty map.
    pub(crate) fn extent(&self) -> Option<[i64; 4]> {
        (!self.ids.is_empty())
            .then(|| [self.col_min, self.col_max, self.row0, self.row0 + self.row_start.len() as i64 - 2])
    }

    /// The positions of grid row `iy`: `(first position, columns)`.
    #[inline(always)]
    pub(crate) fn row(&self, iy: i64) -> (usize, &[i32]) {
        let i = iy - self.row0;
        if i < 0 || i + 1 >= self.row_start.len() as i64 {
            return (0, &[]);
        }
        let (a, b) = (self.row_start[i as usize] as usize, self.row_start[i as usize + 1] as usize);
        (a, &self.cols[a..b])
    }

    /// Calls `f(position, column)` for the submaps of grid row `iy` with column in `c0..=c1`,
    /// in column order.
    #[inline(always)]
    pub(crate) fn for_each_in_row(&self, iy: i64, (c0, c1): (i64, i64), mut f: impl FnMut(usize, i64)) {
        let i = iy - self.row0;
        if i < 0 || i >= self.meta.len() as i64 {
            return;
        }
        let m = self.meta[i as usize];
        let (lo, hi) = (c0.max(i64::from(m.first)), c1.min(i64::from(m.last)));
        if lo > hi {
            return;
        }
        if m.dense != u32::MAX {
            let at = m.dense as usize + (lo - i64::from(m.first)) as usize;
            for (k, &p) in self.dense[at..at + (hi - lo + 1) as usize].iter().enumerate() {
                if p != u32::MAX {
                    f(p as usize, lo + k as i64);
                }
            }
        } else {
            let (a, b) = (m.start as usize, m.end as usize);
            let row = &self.cols[a..b];
            let k0 = row.partition_point(|&c| i64::from(c) < lo);
            for (k, &c) in row[k0..].iter().enumerate() {
                if i64::from(c) > hi {
                    break;
                }
                f(a + k0 + k, i64::from(c));
            }
        }
    }

    /// Position (in the sorted order) of submap `id`; `id` must be valid.
    #[inline]
    pub(crate) fn pos_of(&self, id: u32) -> usize {
        self.pos_of[id as usize] as usize
    }

    /// Submap id at position `p`.
    #[inline]
    pub(crate) fn id_at(&self, p: usize) -> u32 {
        self.ids[p]
    }
}

/// Integer grid indices `i` with `i·g ∈ [lo, hi]`, clamped to `[min, max]`.
fn span(lo: f64, hi: f64, g: f64, min: i64, max: i64) -> Option<(i64, i64)> {
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    // `as` saturates, and the clamp below brings far-off values back to the map.
    let a = ((lo / g).ceil() as i64).max(min);
    let b = ((hi / g).floor() as i64).min(max);
    (a <= b).then_some((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cross() -> MapIndex {
        // A plus sign of 5 submaps around (100, 200), ids in scrambled order, plus a duplicate node.
        MapIndex::new(
            &[[120.0, 200.0], [100.0, 200.0], [100.0, 220.0], [80.0, 200.0], [100.0, 180.0], [100.0, 200.0]],
            20.0,
        )
        .unwrap()
    }

    #[test]
    fn within_finds_exactly_the_disc() {
        let m = cross();
        assert_eq!(m.len(), 6);
        assert_eq!(m.within(100.0, 200.0, 0.0), vec![1, 5]);
        assert_eq!(m.within(100.0, 200.0, 20.0), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(m.within(100.0, 200.0, 19.999), vec![1, 5]);
        assert_eq!(m.within(110.0, 210.0, 15.0), vec![0, 1, 2, 5]);
        assert!(m.within(1e6, 1e6, 100.0).is_empty());
    }

    #[test]
    fn nearest_within_picks_the_closest_centre_of_the_disc() {
        let m = cross();
        // (100, 200) holds ids 1 and 5: the lower id.
        assert_eq!(m.nearest_within(101.0, 201.0, 30.0), Some(1));
        assert_eq!(m.nearest_within(117.0, 203.0, 30.0), Some(0));
        // (140, 200): 20 m from id 0 only within 25 m; nothing within 19 m.
        assert_eq!(m.nearest_within(140.0, 200.0, 25.0), Some(0));
        assert_eq!(m.nearest_within(140.0, 200.0, 19.0), None);
        // Between 0 (120, 200) and 2 (100, 220), equally near: the lower id.
        assert_eq!(m.nearest_within(120.0, 220.0, 30.0), Some(0));
        assert_eq!(m.nearest_within(f64::NAN, 200.0, 30.0), None);
    }

    #[test]
    fn at_node_and_rows() {
        let m = cross();
        assert_eq!(m.at_node(121.0, 199.0), Some(0));
        assert_eq!(m.at_node(100.0, 200.0), Some(1));
        assert_eq!(m.at_node(140.0, 200.0), None);
        let (_, row) = m.row(10);
        assert_eq!(row, &[4, 5, 5, 6]);
        assert_eq!(m.row(9).1.len(), 1);
        assert!(m.row(12).1.is_empty());
        assert_eq!(m.row_span(150.0, 1e9), Some((9, 11)));
        assert_eq!(m.col_span(-1e300, 85.0), Some((4, 4)));
        assert_eq!(m.col_span(101.0, 119.0), None);
        assert_eq!(m.extent(), Some([4, 6, 9, 11]));
    }

    fn walk(m: &MapIndex, iy: i64, c: (i64, i64)) -> Vec<(usize, i64)> {
        let mut v = Vec::new();
        m.for_each_in_row(iy, c, |p, col| v.push((p, col)));
        v
    }

    #[test]
    fn dense_rows_agree_with_binary_search() {
        let sm = crate::refine::synth::road_map(3000, 4);
        let fast = MapIndex::new(&sm.centres, 20.0).unwrap();
        assert!(!fast.dense.is_empty());
        let mut slow = fast.clone();
        slow.dense.clear();
        slow.meta.iter_mut().for_each(|m| m.dense = u32::MAX);
        let [c0, c1, r0, r1] = fast.extent().unwrap();
        let mut seen = 0;
        for iy in r0 - 1..=r1 + 1 {
            for c in (c0 - 2..=c1 + 2).step_by(3) {
                let w = walk(&fast, iy, (c, c + 8));
                assert_eq!(w, walk(&slow, iy, (c, c + 8)), "row {iy} col {c}");
                assert!(w.iter().all(|&(p, col)| fast.cols[p] as i64 == col && (c..=c + 8).contains(&col)));
                seen += w.len();
            }
        }
        assert!(seen > 3000);
        for (e, n, rad) in [(500.0, 700.0, 75.0), (0.0, 0.0, 40.0), (1234.0, 987.0, 200.0)] {
            assert_eq!(fast.within(e, n, rad), slow.within(e, n, rad));
            let brute: Vec<u32> = (0..sm.centres.len() as u32)
                .filter(|&i| {
                    let c = sm.centres[i as usize];
                    (c[0] - e).powi(2) + (c[1] - n).powi(2) <= rad * rad
                })
                .collect();
            assert_eq!(fast.within(e, n, rad), brute);
        }
        // `any_within` is `within` without the ids, on both row layouts, road map and holes.
        for k in 0..2000 {
            let (e, n, rad) =
                ((k * 37 % 1500) as f64 - 100.0, (k * 53 % 1700) as f64 - 100.0, (k % 7) as f64 * 9.0);
            let expect = !fast.within(e, n, rad).is_empty();
            assert_eq!(
                (fast.any_within(e, n, rad), slow.any_within(e, n, rad)),
                (expect, expect),
                "{e} {n} {rad}"
            );
        }
        assert!(!fast.any_within(f64::NAN, 0.0, 10.0) && !fast.any_within(0.0, 0.0, -1.0));
        // Far-apart parts, or two submaps on one node: no dense table.
        let sparse = MapIndex::new(&[[0.0, 0.0], [4_000_000.0, 0.0], [20.0, 0.0]], 20.0).unwrap();
        assert!(sparse.dense.is_empty());
        assert_eq!(sparse.within(10.0, 0.0, 10.0), vec![0, 2]);
        assert_eq!(walk(&sparse, 0, (2, i64::MAX)), vec![(2, 200_000)]);
        assert!(cross().dense.is_empty());
    }

    #[test]
    fn refuses_bad_maps() {
        assert!(MapIndex::new(&[[10.0, 0.0]], 20.0).is_err());
        assert!(MapIndex::new(&[[f64::NAN, 0.0]], 20.0).is_err());
        assert!(MapIndex::new(&[[0.0, 0.0]], 0.0).is_err());
        assert!(MapIndex::new(&[[0.0, 0.0], [0.0, 1e9]], 20.0).is_err());
        let empty = MapIndex::new(&[], 20.0).unwrap();
        assert!(empty.is_empty());
        assert!(empty.within(0.0, 0.0, 100.0).is_empty());
        assert_eq!(empty.row_span(0.0, 100.0), None);
        // UTM-sized coordinates on the grid are fine.
        assert!(MapIndex::new(&[[500_020.0, 5_400_000.0]], 20.0).is_ok());
    }
}
