//! The HNSW graph as search reads it: flat neighbour arrays over the map's own descriptors.
//!
//! `hnsw_rs` builds and persists the graph; its search allocates an `Arc` per candidate, keeps
//! visited points in a SipHash map and takes a read lock per node. [`SearchGraph`] copies the
//! reloaded graph's links into flat arrays once per load and runs the same search over them: the
//! same entry point, the same one greedy step per upper layer, the same beam at layer 0 with the
//! same binary heaps, the same neighbour order and the same distance, so it returns the same
//! neighbours in the same order as `Hnsw::search` (a test checks this on every query). It reads the
//! descriptors from the map's [`DescriptorMatrix`], so the map no longer holds them twice.

use super::{ClampedDotDistance, DescriptorMatrix, Hit};
use hnsw_rs::prelude::*;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Why a reloaded graph cannot be flattened over a map's descriptors.
#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    /// The graph's point ids are not the map's rows `0..n`, once each.
    #[error("graph point ids are not the rows 0..{0} once each")]
    Ids(usize),
    /// A point's stored descriptor differs from the map's row (the dump belongs to other descriptors).
    #[error("the graph's descriptor of row {0} differs from the map's")]
    Descriptor(usize),
    /// The entry point named by the dump is not a point of the graph's top layer.
    #[error("entry point {0} is not on the graph's top layer")]
    Entry(usize),
}

/// One layer's links: the neighbours of row `r` are `links[offsets[r]..offsets[r + 1]]`.
#[derive(Debug, Default)]
struct Layer {
    offsets: Vec<u32>,
    links: Vec<u32>,
}

impl Layer {
    #[inline]
    fn neighbours(&self, row: u32) -> &[u32] {
        let r = row as usize;
        &self.links[self.offsets[r] as usize..self.offsets[r + 1] as usize]
    }
}

/// A distance with the ordering `hnsw_rs` gives its heap entries (`PointWithOrder`): by value
/// only (`partial_cmp`, so −0 equals +0); the row rides along and never breaks a tie, so the heaps
/// hold their entries exactly where the crate's heaps hold them.
#[derive(Debug, Clone, Copy)]
struct Entry {
    dist: f32,
    row: u32,
}

impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        // Distances are `(1 − dot).max(0)`, never NaN (`max` drops a NaN).
        self.dist.partial_cmp(&other.dist).unwrap_or(Ordering::Equal)
    }
}

/// The links of a reloaded HNSW graph, by map row, and its entry point.
#[derive(Debug)]
pub struct SearchGraph {
    /// `layers[l]` holds every row's links on layer `l`, for the layers up to the entry point's.
    layers: Vec<Layer>,
    entry: u32,
    len: usize,
}

impl SearchGraph {
    /// Flattens `hnsw` over `descriptors`, whose row `i` must be the graph's point of data id
    /// `i`, stored bit for bit. `entry` is the entry point's data id, as the dump records it
    /// (`hnsw_rs` does not expose it).
    pub fn new(
        hnsw: &Hnsw<'_, f32, ClampedDotDistance>,
        descriptors: &DescriptorMatrix,
        entry: usize,
    ) -> Result<Self, GraphError> {
        let n = descriptors.len();
        let mut level: Vec<Option<usize>> = vec![None; n];
        let mut links: Vec<Vec<Vec<u32>>> = vec![Vec::new(); n];
        let mut top = 0usize;
        for point in hnsw.get_point_indexation() {
            let row = point.get_origin_id();
            if row >= n || level[row].is_some() {
                return Err(GraphError::Ids(n));
            }
            if point.get_v().iter().map(|x| x.to_bits()).ne(descriptors.row(row).iter().map(|x| x.to_bits()))
            {
                return Err(GraphError::Descriptor(row));
            }
            let own_level = point.get_point_id().0 as usize;
            level[row] = Some(own_level);
            top = top.max(own_level);
            // Every layer's list, not only those up to the point's own level: `hnsw_rs` graphs hold
            // links on layers above a point's level (and to points below the layer), and its
            // search follows them, so this one must too.
            let mut per_layer = Vec::new();
            for neighbours in point.get_neighborhood_id() {
                let mut ids = Vec::with_capacity(neighbours.len());
                for nb in neighbours {
                    if nb.d_id >= n {
                        return Err(GraphError::Ids(n));
                    }
                    ids.push(nb.d_id as u32);
                }
                per_layer.push(ids);
            }
            while per_layer.last().is_some_and(Vec::is_empty) {
                per_layer.pop();
            }
            links[row] = per_layer;
        }
        if level.iter().any(Option::is_none) {
            return Err(GraphError::Ids(n));
        }
        if n > 0 && (entry >= n || level[entry] != Some(top)) {
            return Err(GraphError::Entry(entry));
        }
        let mut layers: Vec<Layer> = (0..=top).map(|_| Layer::default()).collect();
        for (l, layer) in layers.iter_mut().enumerate() {
            layer.offsets.reserve(n + 1);
            layer.offsets.push(0);
            for row_links in &links {
                if let Some(ids) = row_links.get(l) {
                    layer.links.extend_from_slice(ids);
                }
                layer.offsets.push(layer.links.len() as u32);
            }
        }
        Ok(Self { layers, entry: entry as u32, len: n })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the graph holds no points.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// `Hnsw::search(query, k, ef)` over this graph: at most `k` hits, nearest first, each with
    /// similarity `1 − distance`.
    pub fn search(&self, descriptors: &DescriptorMatrix, query: &[f32], k: usize, ef: usize) -> Vec<Hit> {
        if self.len == 0 || k == 0 {
            return Vec::new();
        }
        let dist = |row: u32| ClampedDotDistance.eval(query, descriptors.row(row as usize));
        // Upper layers: one step to the nearest neighbour of the pivot, if it is nearer.
        let mut pivot = self.entry;
        let mut pivot_dist = dist(pivot);
        for layer in self.layers[1..].iter().rev() {
            let mut step = None;
            for &n in layer.neighbours(pivot) {
                let d = dist(n);
                if d < pivot_dist {
                    step = Some(n);
                    pivot_dist = d;
                }
            }
            if let Some(n) = step {
                pivot = n;
            }
        }
        let ef = ef.max(k);
        let nearest = beam_search(&self.layers[0], descriptors, query, pivot, ef);
        nearest
            .into_sorted_vec()
            .into_iter()
            .take(k)
            .map(|e| Hit { submap: e.row, similarity: 1.0 - e.dist })
            .collect()
    }
}

/// The beam search of `hnsw_rs`'s `search_layer` on layer 0 from `start`: the `ef` nearest
/// found, as a max-heap. Also compiled for AVX2 and picked at run time: the distance is nearly all
/// of its time, and the same adds and multiplies in the same order give the same distances.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn beam_search(
    layer0: &Layer,
    descriptors: &DescriptorMatrix,
    query: &[f32],
    start: u32,
    ef: usize,
) -> BinaryHeap<Entry> {
    let dist = |row: u32| ClampedDotDistance.eval(query, descriptors.row(row as usize));
    let capacity = ef.max(2);
    let mut nearest = BinaryHeap::with_capacity(capacity);
    // Candidates hold negated distances, so the max-heap pops the nearest first.
    let mut candidates = BinaryHeap::with_capacity(capacity);
    let mut visited = vec![0u64; descriptors.len().div_ceil(64)];
    let mut visit = |row: u32| {
        let (word, bit) = (row as usize / 64, 1u64 << (row % 64));
        let fresh = visited[word] & bit == 0;
        visited[word] |= bit;
        fresh
    };
    visit(start);
    let d = dist(start);
    candidates.push(Entry { dist: -d, row: start });
    nearest.push(Entry { dist: d, row: start });
    while let Some(c) = candidates.pop() {
        let farthest = nearest.peek().map_or(f32::INFINITY, |f: &Entry| f.dist);
        if -c.dist > farthest {
            break;
        }
        for &e in layer0.neighbours(c.row) {
            if !visit(e) {
                continue;
            }
            let farthest = nearest.peek().map_or(f32::INFINITY, |f: &Entry| f.dist);
            let d = dist(e);
            if d < farthest || nearest.len() < ef {
                candidates.push(Entry { dist: -d, row: e });
                nearest.push(Entry { dist: d, row: e });
                if nearest.len() > ef {
                    nearest.pop();
                }
            }
        }
    }
    nearest
}
