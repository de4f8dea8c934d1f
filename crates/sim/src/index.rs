//! A uniform grid over bounding boxes: cheap "what is near here" queries while building the
//! world (tens of thousands of items, queried a few times each).

use super::draw::P2;
use std::collections::HashMap;

#[derive(Debug, Clone)]
pub struct GridIndex {
    cell: f64,
    cells: HashMap<(i32, i32), Vec<u32>>,
}

impl GridIndex {
    pub fn new(cell_m: f64) -> Self {
        Self { cell: cell_m, cells: HashMap::new() }
    }

    #[inline]
    fn key(&self, e: f64, n: f64) -> (i32, i32) {
        ((e / self.cell).floor() as i32, (n / self.cell).floor() as i32)
    }

    /// Registers item `id` over the box `[min_e, min_n, max_e, max_n]`.
    pub fn insert(&mut self, b: [f64; 4], id: u32) {
        let (c0, r0) = self.key(b[0], b[1]);
        let (c1, r1) = self.key(b[2], b[3]);
        // A degenerate huge item (a whole-country forest) would flood the grid; cap the span.
        if (c1 - c0) as i64 * (r1 - r0) as i64 > 250_000 {
            return;
        }
        for c in c0..=c1 {
            for r in r0..=r1 {
                self.cells.entry((c, r)).or_default().push(id);
            }
        }
    }

    pub fn insert_point(&mut self, p: P2, id: u32) {
        self.insert([p[0], p[1], p[0], p[1]], id);
    }

    /// Calls `f(id)` for every item whose cells overlap the box (an item may come twice);
    /// stops early when `f` returns true, and returns whether it did.
    pub fn any_in(&self, b: [f64; 4], mut f: impl FnMut(u32) -> bool) -> bool {
        let (c0, r0) = self.key(b[0], b[1]);
        let (c1, r1) = self.key(b[2], b[3]);
        for c in c0..=c1 {
            for r in r0..=r1 {
                if let Some(v) = self.cells.get(&(c, r)) {
                    if v.iter().any(|&id| f(id)) {
                        return true;
                    }
                }
            }
        }
        false
    }

    /// Like [`Self::any_in`] around a point with a radius.
    pub fn any_near(&self, p: P2, radius: f64, f: impl FnMut(u32) -> bool) -> bool {
        self.any_in([p[0] - radius, p[1] - radius, p[0] + radius, p[1] + radius], f)
    }

    /// Number of items registered in the cell holding `p` and its 8 neighbours.
    pub fn count_3x3(&self, p: P2) -> usize {
        let (c, r) = self.key(p[0], p[1]);
        let mut n = 0;
        for dc in -1..=1 {
            for dr in -1..=1 {
                n += self.cells.get(&(c + dc, r + dr)).map_or(0, Vec::len);
            }
        }
        n
    }
}
