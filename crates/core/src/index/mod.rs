//! Descriptor search over one map: HNSW for speed, exact search as ground truth. `hnsw_rs`
//! builds and persists the graph; [`SearchGraph`] searches it, over the map's descriptors.
//!
//! Descriptors are L2-normalised, so similarity = dot product and the HNSW distance is
//! `1 − dot`, clamped at 0 (the crate's own `DistDot` asserts `1 − dot ≥ 0` and panics on a
//! query that is in the index, where rounding makes it slightly negative).

mod graph;

pub use graph::{GraphError, SearchGraph};
use hnsw_rs::prelude::*;
use std::path::{Path, PathBuf};

/// `hnsw` (approximate, fast) or `exact` (brute force).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq, Eq)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum SearchKind {
    /// The HNSW graph: approximate, fast.
    Hnsw,
    /// Brute force over every descriptor.
    Exact,
}

/// Row-major matrix of `n × dim` normalised descriptors; row `i` is submap `i` of the map.
#[derive(Debug, Clone, Default)]
pub struct DescriptorMatrix {
    /// Descriptor length `D`.
    pub dim: usize,
    /// `n × dim` floats, row-major.
    pub data: Vec<f32>,
}

impl DescriptorMatrix {
    /// Wraps row-major descriptors; `data.len()` must be a multiple of `dim`.
    pub fn new(dim: usize, data: Vec<f32>) -> Self {
        debug_assert!(dim > 0 && data.len() % dim == 0);
        Self { dim, data }
    }

    /// Number of rows (submaps).
    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.dim).unwrap_or(0)
    }

    /// Whether the matrix holds no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Descriptor of submap `i`; panics if out of range.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }
}

/// One search result: the submap's row in the map and its similarity to the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Row of the submap in its map's descriptor matrix.
    pub submap: u32,
    /// Dot product with the query; descriptors are L2-normalised, so at most 1 up to rounding.
    pub similarity: f32,
}

/// Dot product written so that it auto-vectorises (eight independent accumulators) without
/// `target-cpu=native`.
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f32; 8];
    let chunks = n / 8;
    for c in 0..chunks {
        let (x, y) = (&a[c * 8..c * 8 + 8], &b[c * 8..c * 8 + 8]);
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for i in chunks * 8..n {
        s += a[i] * b[i];
    }
    s
}

/// `1 − a·b`, never negative.
#[derive(Debug, Default, Clone, Copy)]
pub struct ClampedDotDistance;

impl Distance<f32> for ClampedDotDistance {
    fn eval(&self, va: &[f32], vb: &[f32]) -> f32 {
        (1.0 - dot(va, vb)).max(0.0)
    }
}

/// Exact top-k by dot product over every row.
pub fn exact_search(m: &DescriptorMatrix, query: &[f32], k: usize) -> Vec<Hit> {
    let k = k.min(m.len());
    if k == 0 {
        return Vec::new();
    }
    let mut sims: Vec<Hit> =
        (0..m.len()).map(|i| Hit { submap: i as u32, similarity: dot(m.row(i), query) }).collect();
    let cmp = |a: &Hit, b: &Hit| b.similarity.total_cmp(&a.similarity).then(a.submap.cmp(&b.submap));
    if k < sims.len() {
        sims.select_nth_unstable_by(k - 1, cmp);
        sims.truncate(k);
    }
    sims.sort_by(cmp);
    sims
}

/// HNSW construction settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HnswParams {
    /// Links per node (`M`).
    pub m: usize,
    /// Candidate list size while building (`efConstruction`).
    pub ef_construction: usize,
}

impl Default for HnswParams {
    fn default() -> Self {
        Self { m: 16, ef_construction: 200 }
    }
}

/// Why an HNSW graph could not be saved or reloaded.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    /// Reading or writing the dump failed.
    #[error("index files in {dir}: {reason}")]
    Files {
        /// The index folder.
        dir: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The reloaded graph does not match the map (a stale dump).
    #[error("index holds {index} points but the map has {map} submaps")]
    SizeMismatch {
        /// Points in the reloaded graph.
        index: usize,
        /// Submaps in the map.
        map: usize,
    },
}

/// A freshly built HNSW graph: written to a folder and reloaded before it is searched, so that
/// the replica that built it and every replica that reloads it search the same graph (a reload
/// re-sorts each node's links, so the in-memory graph of the build would answer differently).
pub struct BuiltGraph {
    hnsw: Hnsw<'static, f32, ClampedDotDistance>,
}

impl std::fmt::Debug for BuiltGraph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BuiltGraph").field("len", &self.hnsw.get_nb_point()).finish()
    }
}

/// An HNSW graph over a map's descriptors, ready to search (see [`SearchGraph`]).
#[derive(Debug)]
pub struct HnswIndex {
    graph: SearchGraph,
}

const BASENAME: &str = "index";

/// Size of the entry point record that closes a full `hnsw_rs` graph dump: data id (`usize`),
/// layer (`u8`), rank in the layer (`i32`), native byte order.
const ENTRY_RECORD: usize = std::mem::size_of::<usize>() + 1 + 4;

impl HnswIndex {
    /// Builds the graph (parallel insertion on all cores; not bit-for-bit deterministic). Save it
    /// with [`BuiltGraph::save`] and [`Self::load`] it, or make it searchable at once with
    /// [`BuiltGraph::into_index`].
    pub fn build(m: &DescriptorMatrix, params: HnswParams) -> BuiltGraph {
        let n = m.len();
        // hnsw_rs reloads only graphs built with its full 16 layers (NB_LAYER_MAX).
        let hnsw = Hnsw::new(params.m, n.max(1), 16, params.ef_construction, ClampedDotDistance);
        let rows: Vec<(&[f32], usize)> = (0..n).map(|i| (m.row(i), i)).collect();
        hnsw.parallel_insert_slice(&rows);
        BuiltGraph { hnsw }
    }

    /// Number of descriptors in the graph.
    pub fn len(&self) -> usize {
        self.graph.len()
    }

    /// Whether the graph holds no descriptors.
    pub fn is_empty(&self) -> bool {
        self.graph.is_empty()
    }

    /// Approximate top-`k` by similarity, best first; `ef` is the search list size (at least
    /// `k`). `descriptors` must be the matrix the graph was loaded over.
    pub fn search(&self, descriptors: &DescriptorMatrix, query: &[f32], k: usize, ef: usize) -> Vec<Hit> {
        debug_assert_eq!(descriptors.len(), self.graph.len());
        let mut hits = self.graph.search(descriptors, query, k.min(self.graph.len()), ef);
        // The clamped distance loses the order above similarity 1: sort by similarity, then row.
        hits.sort_by(|a, b| b.similarity.total_cmp(&a.similarity).then(a.submap.cmp(&b.submap)));
        hits
    }

    /// Reloads a graph written by [`BuiltGraph::save`] over `descriptors`, which must be the ones
    /// it was built from: a dump of another size or with other descriptors is refused.
    pub fn load(dir: &Path, descriptors: &DescriptorMatrix) -> Result<Self, IndexError> {
        let files_err = |reason: String| IndexError::Files { dir: dir.to_path_buf(), reason };
        let graph_file = dir.join(format!("{BASENAME}.hnsw.graph"));
        if !graph_file.is_file() || !dir.join(format!("{BASENAME}.hnsw.data")).is_file() {
            return Err(files_err("no index dump".into()));
        }
        let entry = dump_entry_point(&graph_file).map_err(|e| files_err(e.to_string()))?;
        let mut io = HnswIo::new(dir, BASENAME);
        let hnsw: Hnsw<'_, f32, ClampedDotDistance> =
            io.load_hnsw::<f32, ClampedDotDistance>().map_err(|e| files_err(e.to_string()))?;
        let len = hnsw.get_nb_point();
        if len != descriptors.len() {
            return Err(IndexError::SizeMismatch { index: len, map: descriptors.len() });
        }
        let graph = SearchGraph::new(&hnsw, descriptors, entry).map_err(|e| files_err(e.to_string()))?;
        Ok(Self { graph })
    }
}

/// The entry point's data id, from the record that ends a full graph dump (`hnsw_rs` keeps the
/// entry point private; [`SearchGraph::new`] checks the id against the graph's top layer).
fn dump_entry_point(graph_file: &Path) -> std::io::Result<usize> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = std::fs::File::open(graph_file)?;
    if file.metadata()?.len() < ENTRY_RECORD as u64 {
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, "graph dump too short"));
    }
    file.seek(SeekFrom::End(-(ENTRY_RECORD as i64)))?;
    let mut id = [0u8; std::mem::size_of::<usize>()];
    file.read_exact(&mut id)?;
    Ok(usize::from_ne_bytes(id))
}

impl BuiltGraph {
    /// Writes the graph into `dir` (created; replaced atomically by a rename of a sibling).
    pub fn save(&self, dir: &Path) -> Result<(), IndexError> {
        let files_err = |reason: String| IndexError::Files { dir: dir.to_path_buf(), reason };
        let parent = dir.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|e| files_err(e.to_string()))?;
        let tmp = parent.join(format!(
            ".{}.tmp-{}",
            dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).map_err(|e| files_err(e.to_string()))?;
        self.hnsw.file_dump(&tmp, BASENAME).map_err(|e| files_err(e.to_string()))?;
        let _ = std::fs::remove_dir_all(dir);
        std::fs::rename(&tmp, dir).map_err(|e| files_err(e.to_string()))?;
        Ok(())
    }

    /// The searchable graph over `descriptors` (the ones it was built from), saved to and
    /// reloaded from a temporary folder: for a graph that is not cached.
    pub fn into_index(self, descriptors: &DescriptorMatrix) -> Result<HnswIndex, IndexError> {
        let tmp = tempfile::tempdir()
            .map_err(|e| IndexError::Files { dir: std::env::temp_dir(), reason: e.to_string() })?;
        let dir = tmp.path().join(BASENAME);
        self.save(&dir)?;
        drop(self);
        HnswIndex::load(&dir, descriptors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    pub(crate) fn clustered(n: usize, dim: usize, seed: u64) -> DescriptorMatrix {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let centres: Vec<Vec<f32>> =
            (0..64).map(|_| (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()).collect();
        let mut data = Vec::with_capacity(n * dim);
        for i in 0..n {
            let c = &centres[i % centres.len()];
            let start = data.len();
            data.extend(c.iter().map(|x| x + rng.random_range(-0.6f32..0.6)));
            crate::encoder::normalise(&mut data[start..]);
        }
        DescriptorMatrix::new(dim, data)
    }

    #[test]
    fn exact_search_orders_by_similarity() {
        let m = clustered(500, 32, 1);
        let q = m.row(17).to_vec();
        let hits = exact_search(&m, &q, 10);
        assert_eq!(hits.len(), 10);
        assert_eq!(hits[0].submap, 17);
        assert!((hits[0].similarity - 1.0).abs() < 1e-5);
        assert!(hits.windows(2).all(|w| w[0].similarity >= w[1].similarity));
        assert_eq!(exact_search(&m, &q, 10_000).len(), 500);
    }

    #[test]
    fn hnsw_recall_and_reload() {
        let m = clustered(3000, 32, 2);
        let built = HnswIndex::build(&m, HnswParams::default());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map-1");
        built.save(&path).unwrap();
        let idx = HnswIndex::load(&path, &m).unwrap();
        let mut found = 0;
        let mut total = 0;
        for qi in (0..3000).step_by(97) {
            let q = m.row(qi);
            let truth: std::collections::HashSet<u32> =
                exact_search(&m, q, 10).iter().map(|h| h.submap).collect();
            let got = idx.search(&m, q, 10, 128);
            found += got.iter().filter(|h| truth.contains(&h.submap)).count();
            total += 10;
        }
        assert!(found as f64 / total as f64 > 0.95, "recall {found}/{total}");
        let again = built.into_index(&m).unwrap();
        assert_eq!(again.search(&m, m.row(5), 5, 128), idx.search(&m, m.row(5), 5, 128));
        let short = DescriptorMatrix::new(32, m.data[..2999 * 32].to_vec());
        assert!(matches!(HnswIndex::load(&path, &short), Err(IndexError::SizeMismatch { .. })));
        assert!(HnswIndex::load(&dir.path().join("none"), &m).is_err());
    }

    /// A dump of other descriptors with the same count (another model's embedding of the map)
    /// is refused, not searched with the wrong vectors.
    #[test]
    fn a_dump_of_other_descriptors_is_refused() {
        let m = clustered(400, 16, 3);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map");
        HnswIndex::build(&m, HnswParams::default()).save(&path).unwrap();
        let mut other = m.clone();
        other.data[7 * 16 + 3] += 1e-3;
        let err = HnswIndex::load(&path, &other).unwrap_err();
        assert!(err.to_string().contains("descriptor of row 7"), "{err}");
        assert!(HnswIndex::load(&path, &m).is_ok());
    }

    /// The flat search returns what `hnsw_rs`'s own search returns on the same reloaded graph:
    /// the same neighbours, in the same order, with the same distances, for every query, every
    /// `k` and `ef`, on a map with many exact ties (duplicated descriptors), on a sparse graph
    /// with many layers and on one point.
    #[test]
    fn flat_search_returns_what_hnsw_rs_returns() {
        let mut m = clustered(2500, 24, 4);
        // Rows 2000.. repeat rows 0..500: equal distances everywhere the heaps compare.
        let (head, tail) = m.data.split_at_mut(2000 * 24);
        tail.copy_from_slice(&head[..500 * 24]);
        let one = DescriptorMatrix::new(24, m.data[..24].to_vec());
        // M = 4 gives the graph six or seven layers, so the upper-layer steps are exercised too
        // (it found links above a point's own level, which M = 16 graphs rarely follow).
        let other = clustered(1500, 48, 11);
        for (name, m, params) in [
            ("clustered with ties", &m, HnswParams::default()),
            ("clustered with ties, M = 4", &m, HnswParams { m: 4, ef_construction: 40 }),
            ("clustered with ties, M = 8", &m, HnswParams { m: 8, ef_construction: 100 }),
            ("48-d, M = 32", &other, HnswParams { m: 32, ef_construction: 200 }),
            ("one point", &one, HnswParams::default()),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("g");
            HnswIndex::build(m, params).save(&path).unwrap();
            let flat = HnswIndex::load(&path, m).unwrap();
            let mut io = HnswIo::new(&path, BASENAME);
            let reference: Hnsw<'_, f32, ClampedDotDistance> = io.load_hnsw().unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let mut queries: Vec<Vec<f32>> =
                (0..m.len().min(300)).map(|i| m.row(i * 7 % m.len()).to_vec()).collect();
            for _ in 0..300 {
                let mut q: Vec<f32> = m
                    .row(rng.random_range(0..m.len()))
                    .iter()
                    .map(|x| x + rng.random_range(-0.3f32..0.3))
                    .collect();
                crate::encoder::normalise(&mut q);
                queries.push(q);
            }
            for (qi, q) in queries.iter().enumerate() {
                for (k, ef) in [(1, 1), (10, 16), (30, 64), (100, 128), (40, 300)] {
                    let want: Vec<(u32, u32)> = reference
                        .search(q, k, ef.max(k))
                        .iter()
                        .map(|nb| (nb.d_id as u32, (1.0 - nb.distance).to_bits()))
                        .collect();
                    let got: Vec<(u32, u32)> = flat
                        .graph
                        .search(m, q, k, ef.max(k))
                        .iter()
                        .map(|h| (h.submap, h.similarity.to_bits()))
                        .collect();
                    assert_eq!(got, want, "{name}: query {qi}, k {k}, ef {ef}");
                }
            }
        }
    }

    #[test]
    fn clamped_distance_never_negative() {
        let mut v = vec![0.3f32; 64];
        crate::encoder::normalise(&mut v);
        assert!(ClampedDotDistance.eval(&v, &v) >= 0.0);
    }
}
