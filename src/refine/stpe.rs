//! Spatial-temporal particle estimation (paper § Spatial-Temporal Particle Estimation, SPEC §5).
//!
//! Each query's top-K candidate centres become a Gaussian mixture once, on arrival (eqs. 4–7),
//! and are stored with the query's track position. At query `t` the mixtures of a subsample of
//! the window are shifted by `Δ_j = p̂_t − p̂_j` (eq. 8, the motion model of eq. 3 applied from
//! `j` to `t`), averaged into `P_t` (eq. 9), and each submap is scored by the mean of `P_t` over
//! its `2r × 2r` square (eq. 10, closed form with erf).
//!
//! **Truncation.** A component contributes only to submaps whose centre lies within
//! `r + reach_sigmas·σ` of its mean on both axes (default 5σ). Beyond that the square lies at
//! least 5σ from the mean on one axis, so the dropped contribution is below
//! `erfc(5/√2)/2 ≈ 2.9·10⁻⁷` of the component's total mass.
//!
//! **Scope `database`.** The submaps in reach are found through [`MapIndex`]'s grid; the axis
//! integrals are computed once per grid column and row of a component and multiplied per submap,
//! so the cost grows with the number of components and their reach, not with the map.

use std::cell::RefCell;
use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::mixture::{axis_moments, components, gauss_integral, grid_axis_integrals, Bound, Component};
use super::rank::{rival, Scored, TopN};
use super::{Candidate, Estimate, MapIndex, RefineParams, Scope};

/// STPE session state: the window of past queries, oldest first, already trimmed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StpeState {
    pub window: VecDeque<WindowQuery>,
}

/// What STPE keeps of a past query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowQuery {
    pub seq: u64,
    /// Track position `p̂_j`.
    pub pos: [f64; 2],
    /// Travelled distance at `j`.
    pub dist: f64,
    /// The query's mixture (eqs. 4–7), in map coordinates, unshifted.
    pub comps: Vec<Component>,
}

/// Result of one STPE step before it becomes a public [`super::StepOutput`].
pub(crate) struct StpeOutcome {
    pub top: Vec<Scored>,
    pub total: f64,
    pub rival: f64,
    pub scored: usize,
    pub estimate: Option<Estimate>,
    pub window_len: usize,
    pub used: usize,
}

/// Drops the queries `j` that left the window: `t − j ≥ len` or travelled distance from `j` to
/// `t` above `window_m`. Both grow towards the front, so trimming the front is enough.
pub fn trim_window(window: &mut VecDeque<WindowQuery>, seq: u64, dist: f64, len: usize, window_m: f64) {
    while let Some(f) = window.front() {
        if seq.saturating_sub(f.seq) >= len as u64 || dist - f.dist > window_m {
            window.pop_front();
        } else {
            break;
        }
    }
}

/// Indices (ascending) of the `⌈λ·n⌉` window queries to use, evenly spaced and counted back from
/// the newest (index `n − 1`, query `t`), which is always included. The spacing `n/m ≥ 1` keeps
/// the indices distinct. `λ·n` is nudged down by 1e-9 before the ceiling so that products such
/// as 0.1·30 = 3.0000000000000004 do not round up.
pub fn subsample(n: usize, lambda: f64) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let m = ((lambda * n as f64 - 1e-9).ceil().max(1.0) as usize).min(n);
    let mut idx: Vec<usize> = (0..m).map(|k| n - 1 - k * n / m).collect();
    idx.reverse();
    idx
}

/// The used queries' components with means shifted to time `t` (eq. 8).
pub(crate) fn shifted(window: &VecDeque<WindowQuery>, used: &[usize]) -> Vec<Component> {
    let Some(cur) = window.back() else { return Vec::new() };
    let mut out = Vec::new();
    for &i in used {
        let q = &window[i];
        let d = [cur.pos[0] - q.pos[0], cur.pos[1] - q.pos[1]];
        out.extend(q.comps.iter().map(|c| Component { mu: [c.mu[0] + d[0], c.mu[1] + d[1]], ..*c }));
    }
    out
}

/// Adds query `t` to the window and scores. `cands` are query `t`'s candidates (validated, sorted
/// by similarity); `pos`/`dist` its track position and travelled distance.
pub(crate) fn step(
    st: &mut StpeState,
    map: &MapIndex,
    p: &RefineParams,
    seq: u64,
    cands: &[Candidate],
    (pos, dist): ([f64; 2], f64),
) -> StpeOutcome {
    let pts: Vec<[f64; 2]> = cands.iter().take(p.k).map(|c| c.centre).collect();
    st.window.push_back(WindowQuery { seq, pos, dist, comps: components(&pts, p.eps_m, p.sigma_min_m) });
    trim_window(&mut st.window, seq, dist, p.window_len, p.window_m);
    let used = subsample(st.window.len(), p.lambda);
    let comps = shifted(&st.window, &used);
    // (1/|used|) of eq. 9 and 1/S = 1/(4r²) of eq. 10.
    let norm = 1.0 / (used.len() as f64 * 4.0 * p.r_m * p.r_m);
    let cands = &cands[..cands.len().min(p.top_c)];
    let s = match p.scope {
        Scope::Database => score_database(map, p, &comps, cands, norm),
        Scope::Candidates => score_candidates(p, &comps, cands, norm),
    };
    let estimate = s.top.first().and_then(|t| estimate(p, &comps, t.centre));
    StpeOutcome {
        top: s.top,
        total: s.total,
        rival: s.rival,
        scored: s.scored,
        estimate,
        window_len: st.window.len(),
        used: used.len(),
    }
}

struct Scores {
    top: Vec<Scored>,
    total: f64,
    rival: f64,
    scored: usize,
}

/// Whether a component reaches a submap centred at `c` (the truncation rule of the module doc).
#[inline]
fn reaches(comp: &Component, c: [f64; 2], r: f64, ks: f64) -> bool {
    (c[0] - comp.mu[0]).abs() <= r + ks * comp.sigma[0] && (c[1] - comp.mu[1]).abs() <= r + ks * comp.sigma[1]
}

/// Per-thread scoring buffers sized to the largest map seen. `stamp` marks the entries of the
/// current call (generation counter), so nothing map-sized is cleared per query.
#[derive(Default)]
struct Scratch {
    acc: Vec<f64>,
    stamp: Vec<u32>,
    sim: Vec<f32>,
    gen: u32,
    touched: Vec<u32>,
    ax: Vec<f64>,
    ay: Vec<f64>,
    bounds: Vec<Bound>,
}

impl Scratch {
    fn begin(&mut self, n: usize) {
        if self.acc.len() < n {
            self.acc.resize(n, 0.0);
            self.stamp.resize(n, 0);
            self.sim.resize(n, f32::NAN);
        }
        self.gen = self.gen.wrapping_add(1);
        if self.gen == 0 {
            self.stamp.fill(0);
            self.gen = 1;
        }
        self.touched.clear();
    }
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut s) => f(&mut s),
        // Only reachable through re-entrance; a fresh buffer is slower but correct.
        Err(_) => f(&mut Scratch::default()),
    })
}

fn score_database(
    map: &MapIndex,
    p: &RefineParams,
    comps: &[Component],
    cands: &[Candidate],
    norm: f64,
) -> Scores {
    with_scratch(|s| {
        s.begin(map.len());
        let Scratch { acc, stamp, sim, gen, touched, ax, ay, bounds } = s;
        let gen = *gen;
        let (g, r, ks) = (map.grid_m(), p.r_m, p.reach_sigmas);
        let mut add = |pi: usize, v: f64| {
            if stamp[pi] == gen {
                acc[pi] += v;
            } else {
                stamp[pi] = gen;
                acc[pi] = v;
                touched.push(pi as u32);
            }
        };
        for c in comps {
            let (rx, ry) = (r + ks * c.sigma[0], r + ks * c.sigma[1]);
            let Some(rows) = map.row_span(c.mu[1] - ry, c.mu[1] + ry) else { continue };
            let Some(cols) = map.col_span(c.mu[0] - rx, c.mu[0] + rx) else { continue };
            grid_axis_integrals(c.mu[0], c.sigma[0], cols, g, r, ax, bounds);
            grid_axis_integrals(c.mu[1], c.sigma[1], rows, g, r, ay, bounds);
            for (iy, &iy_int) in (rows.0..=rows.1).zip(ay.iter()) {
                let (base, row) = map.row(iy);
                if row.is_empty() {
                    continue;
                }
                let wy = c.a * iy_int;
                let start = row.partition_point(|&x| i64::from(x) < cols.0);
                for (k, &col) in row[start..].iter().enumerate() {
                    let col = i64::from(col);
                    if col > cols.1 {
                        break;
                    }
                    add(base + start + k, wy * ax[(col - cols.0) as usize]);
                }
            }
        }
        // Query t's candidates always rank: score 0 outside every reach, then ties by similarity.
        for cd in cands {
            let pi = map.pos_of(cd.submap);
            add(pi, 0.0);
            sim[pi] = cd.similarity;
        }
        let at = |pi: u32| {
            let pi = pi as usize;
            let id = map.id_at(pi);
            let sm = sim[pi];
            Scored {
                id,
                centre: map.centres()[id as usize],
                score: acc[pi] * norm,
                sim: (!sm.is_nan()).then_some(sm),
            }
        };
        let mut top = TopN::new(p.top_n);
        let mut total = 0.0;
        for &pi in touched.iter() {
            let sc = at(pi);
            total += sc.score;
            top.push(sc);
        }
        let top = top.into_vec();
        let rv = top.first().map_or(0.0, |t| rival(touched.iter().map(|&pi| at(pi)), t.centre, 2.0 * r));
        let scored = touched.len();
        for cd in cands {
            sim[map.pos_of(cd.submap)] = f32::NAN;
        }
        Scores { top, total, rival: rv, scored }
    })
}

fn score_candidates(p: &RefineParams, comps: &[Component], cands: &[Candidate], norm: f64) -> Scores {
    let (r, ks) = (p.r_m, p.reach_sigmas);
    let all: Vec<Scored> = cands
        .iter()
        .map(|cd| {
            let [u, v] = cd.centre;
            let score: f64 = comps
                .iter()
                .filter(|c| reaches(c, cd.centre, r, ks))
                .map(|c| {
                    c.a * gauss_integral(c.mu[0], c.sigma[0], u - r, u + r)
                        * gauss_integral(c.mu[1], c.sigma[1], v - r, v + r)
                })
                .sum();
            Scored { id: cd.submap, centre: cd.centre, score: score * norm, sim: Some(cd.similarity) }
        })
        .collect();
    let mut top = TopN::new(p.top_n);
    for s in &all {
        top.push(*s);
    }
    let top = top.into_vec();
    let rv = top.first().map_or(0.0, |t| rival(all.iter().copied(), t.centre, 2.0 * r));
    Scores { top, total: all.iter().map(|s| s.score).sum(), rival: rv, scored: all.len() }
}

/// Mean and covariance of `P_t` restricted to the top submap's square (truncated Gaussian
/// moments, closed form). The estimate therefore stays inside the winning submap; ambiguity
/// between places is what `share`, `margin` and `trusted` report. `None` when `P_t` has no mass
/// there.
pub(crate) fn estimate(p: &RefineParams, comps: &[Component], top: [f64; 2]) -> Option<Estimate> {
    let r = p.r_m;
    let [u, v] = top;
    let (mut w, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for c in comps.iter().filter(|c| reaches(c, top, r, p.reach_sigmas)) {
        let mx = axis_moments(c.mu[0], c.sigma[0], u - r, u + r, u);
        let my = axis_moments(c.mu[1], c.sigma[1], v - r, v + r, v);
        w += c.a * mx[0] * my[0];
        sx += c.a * mx[1] * my[0];
        sy += c.a * mx[0] * my[1];
        sxx += c.a * mx[2] * my[0];
        syy += c.a * mx[0] * my[2];
        sxy += c.a * mx[1] * my[1];
    }
    if !(w > 0.0 && w.is_finite()) {
        return None;
    }
    let (ex, ey) = (sx / w, sy / w);
    let cxy = sxy / w - ex * ey;
    Some(Estimate {
        position: [u + ex, v + ey],
        cov: [[(sxx / w - ex * ex).max(0.0), cxy], [cxy, (syy / w - ey * ey).max(0.0)]],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wq(seq: u64, dist: f64) -> WindowQuery {
        WindowQuery { seq, pos: [dist, 0.0], dist, comps: Vec::new() }
    }

    fn window(seqs: impl Iterator<Item = (u64, f64)>) -> VecDeque<WindowQuery> {
        seqs.map(|(s, d)| wq(s, d)).collect()
    }

    #[test]
    fn window_trims_by_count() {
        // 60 queries 1 m apart: only the count limit L = 50 bites.
        let mut w = window((0..60).map(|i| (i, i as f64)));
        trim_window(&mut w, 59, 59.0, 50, 250.0);
        assert_eq!(w.len(), 50);
        assert_eq!(w.front().map(|q| q.seq), Some(10));
        // Sequence gaps count: t − j < L uses sequence numbers, not positions in the window.
        let mut w = window([(0, 0.0), (5, 5.0), (48, 48.0), (49, 49.0)].into_iter());
        trim_window(&mut w, 52, 52.0, 50, 250.0);
        assert_eq!(w.iter().map(|q| q.seq).collect::<Vec<_>>(), vec![5, 48, 49]);
    }

    #[test]
    fn window_trims_by_distance() {
        // Queries 10 m apart: 250 m reaches back 25 queries (distance exactly 250 is kept).
        let mut w = window((0..40).map(|i| (i, 10.0 * i as f64)));
        trim_window(&mut w, 39, 390.0, 50, 250.0);
        assert_eq!(w.len(), 26);
        assert_eq!(w.front().map(|q| q.seq), Some(14));
        trim_window(&mut w, 39, 390.0, 50, 249.9);
        assert_eq!(w.front().map(|q| q.seq), Some(15));
        // Standing still: distance never trims, count does.
        let mut w = window((0..80).map(|i| (i, 0.0)));
        trim_window(&mut w, 79, 0.0, 50, 250.0);
        assert_eq!(w.len(), 50);
    }

    #[test]
    fn subsample_keeps_the_current_query_and_has_the_right_size() {
        assert_eq!(subsample(50, 0.3), vec![3, 6, 9, 13, 16, 19, 23, 26, 29, 33, 36, 39, 43, 46, 49]);
        for n in 1..=120usize {
            for lambda in [0.01, 0.1, 0.25, 0.3, 0.5, 0.77, 1.0] {
                let idx = subsample(n, lambda);
                let want = ((lambda * n as f64 - 1e-9).ceil() as usize).max(1);
                assert_eq!(idx.len(), want, "n={n} λ={lambda}");
                assert_eq!(idx.last(), Some(&(n - 1)));
                assert!(idx.windows(2).all(|w| w[0] < w[1]));
            }
        }
        assert_eq!(subsample(30, 0.1).len(), 3);
        assert_eq!(subsample(10, 1.0), (0..10).collect::<Vec<_>>());
        assert_eq!(subsample(7, 0.01), vec![6]);
        assert!(subsample(0, 0.3).is_empty());
    }
}
