//! Spatial-temporal particle estimation (paper § Spatial-Temporal Particle Estimation, SPEC §5).
//!
//! Paper: Z. Shi, X. Zhang, W. Xu, Y. Xia, Y. Zang, S. Shen, C. Wang, "L2RSI: Cross-view
//! LiDAR-based Place Recognition for Large-scale Urban Scenes via Remote Sensing Imagery",
//! NeurIPS 2025 (`docs/contracts.md` §5 states what this module does exactly).
//!
//! With `U` the used queries of the window (⌈λ·n⌉ of its n, [`subsample`]), component `m` of
//! query `j` having weight `A_m = N_m / K`, mean `μ` and deviations `σx, σy` (eqs. 4–7), and
//! `Δ_j = p̂_t − p̂_j` (eq. 8):
//!
//! ```text
//! P_t(x, y) = 1/|U| · Σ_{j∈U} Σ_m A_m · exp(−(x − μx − Δx)² / (2σx²) − (y − μy − Δy)² / (2σy²))   (eq. 9)
//!
//! score(u, v) = 1/(2r)² · ∫_{u−r}^{u+r} ∫_{v−r}^{v+r} P_t(x, y) dy dx                               (eq. 10)
//!             = 1/(|U|·(2r)²) · Σ_j Σ_m A_m · G(μx + Δx, σx; u ± r) · G(μy + Δy, σy; v ± r),
//! G(μ, σ; a, b) = σ·√(π/2) · (erf((b − μ)/(σ√2)) − erf((a − μ)/(σ√2)))
//! ```
//!
//! [`reference_score`] is that formula verbatim; [`density`] is `P_t`, what the dashboard shows.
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

use super::mixture::{
    axis_moments, components_weighted, grid_axis_integrals, Bound, Component, MemberWeights,
};
use super::rank::{rival, Scored, TopN};
use super::{Candidate, Estimate, MapIndex, RefineParams, Scope};

/// STPE session state: the window of past queries, oldest first, already trimmed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StpeState {
    /// The queries kept, oldest first: fewer than `L` sequence numbers and at most `window_m`
    /// of travel back from the latest (see [`trim_window`]).
    pub window: VecDeque<WindowQuery>,
}

/// What STPE keeps of a past query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowQuery {
    /// The query's sequence number `j`.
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
    /// Whether the mode of `P_t` that an ascent from the estimate reaches lies on the map (a
    /// submap centre within `r`; see [`local_mode`]). `true` when nothing was ranked or the
    /// check is off (`trust_mode_on_map`).
    pub mode_on_map: bool,
    pub window_len: usize,
    pub used: usize,
    /// The used queries as the trust rule counts them: `used` for `stpe`; `stpe-recover`, which
    /// may use more of its window, counts what λ would use (`super::recover`).
    pub evidence: usize,
}

/// Drops the queries `j` that left the window: `t − j ≥ len` (sequence numbers) or a track
/// distance from `j` to `t` above `window_m`. Track distance is the travelled path length (the
/// sum of odometry increment lengths), not the straight line `|p̂_t − p̂_j|`, so a loop does not
/// keep old queries alive. Both grow towards the front, so trimming the front is enough.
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
    let m = used_count(n, lambda);
    let mut idx: Vec<usize> = (0..m).map(|k| n - 1 - k * n / m).collect();
    idx.reverse();
    idx
}

/// How many of a window of `n` queries [`subsample`] uses: `⌈λ·n⌉`, at least 1 when `n > 0`.
pub fn used_count(n: usize, lambda: f64) -> usize {
    if n == 0 {
        return 0;
    }
    ((lambda * n as f64 - 1e-9).ceil().max(1.0) as usize).min(n)
}

/// `P_t(x, y)` (eq. 9) at `points`, after the window's last step: the density the dashboard
/// draws. Every used component, no truncation.
pub fn density(window: &VecDeque<WindowQuery>, lambda: f64, points: &[[f64; 2]]) -> Vec<f64> {
    let used = subsample(window.len(), lambda);
    let mut out = vec![0.0; points.len()];
    if used.is_empty() {
        return out;
    }
    for c in shifted(window, &used) {
        let (ix, iy) = (1.0 / (2.0 * c.sigma[0] * c.sigma[0]), 1.0 / (2.0 * c.sigma[1] * c.sigma[1]));
        for (o, p) in out.iter_mut().zip(points) {
            let (dx, dy) = (p[0] - c.mu[0], p[1] - c.mu[1]);
            *o += c.a * (-(dx * dx) * ix - dy * dy * iy).exp();
        }
    }
    let k = used.len() as f64;
    out.iter_mut().for_each(|v| *v /= k);
    out
}

/// The STPE score (eq. 10) of a submap centred at `centre`, by eqs. 8–10 verbatim: every used
/// component of the window, shifted by `Δ_j`, integrated over the `2r × 2r` square in closed
/// form, no truncation and no spatial index. The reference the fast scorer of [`super::step`]
/// is tested against (it agrees within 1e-6 of the top score).
pub fn reference_score(window: &VecDeque<WindowQuery>, lambda: f64, r_m: f64, centre: [f64; 2]) -> f64 {
    let used = subsample(window.len(), lambda);
    if used.is_empty() {
        return 0.0;
    }
    let [u, v] = centre;
    let sum: f64 = shifted(window, &used)
        .iter()
        .map(|c| {
            c.a * super::mixture::gauss_integral(c.mu[0], c.sigma[0], u - r_m, u + r_m)
                * super::mixture::gauss_integral(c.mu[1], c.sigma[1], v - r_m, v + r_m)
        })
        .sum();
    sum / (used.len() as f64 * (2.0 * r_m) * (2.0 * r_m))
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
/// by similarity); `pos`/`dist` its track position and travelled distance; `weights` how its
/// clusters' members weigh ([`MemberWeights::Count`], eq. 5, for `stpe`).
pub(crate) fn step(
    st: &mut StpeState,
    map: &MapIndex,
    p: &RefineParams,
    (seq, cands, weights): (u64, &[Candidate], MemberWeights),
    (pos, dist): ([f64; 2], f64),
) -> StpeOutcome {
    let pts: Vec<[f64; 2]> = cands.iter().take(p.k).map(|c| c.centre).collect();
    let comps = components_weighted(&pts, p.eps_m, p.sigma_min_m, weights);
    st.window.push_back(WindowQuery { seq, pos, dist, comps });
    trim_window(&mut st.window, seq, dist, p.window_len, p.window_m);
    let used = subsample(st.window.len(), p.lambda);
    // (1/|used|) of eq. 9 and 1/S = 1/(4r²) of eq. 10.
    let norm = 1.0 / (used.len() as f64 * 4.0 * p.r_m * p.r_m);
    let cands = &cands[..cands.len().min(p.top_c)];
    let s = with_scratch(|sc| match p.scope {
        Scope::Database => score_database(sc, map, p, (&st.window, &used), cands, norm),
        Scope::Candidates => score_candidates(sc, map.grid_m(), p, (&st.window, &used), cands, norm),
    });
    let comps = shifted(&st.window, &used);
    let estimate = s.top.first().and_then(|t| estimate(p, &comps, t.centre));
    // Only the trust rule reads it; with its check off, the ascent is not run.
    let mode_on_map = !p.trust_mode_on_map
        || s.top.first().is_none_or(|t| {
            let m = local_mode(&comps, estimate.as_ref().map_or(t.centre, |e| e.position));
            map.any_within(m[0], m[1], p.r_m)
        });
    StpeOutcome {
        top: s.top,
        total: s.total,
        rival: s.rival,
        scored: s.scored,
        estimate,
        mode_on_map,
        window_len: st.window.len(),
        used: used.len(),
        evidence: used.len(),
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

/// One axis of a shifted component in grid terms. The mean `μ + Δ` is written as `n·g + o` with
/// `n` the grid node nearest the unshifted mean and `o = (μ − n·g) + Δ` a small offset, so the
/// axis integrals of columns `n + k` depend only on `(σ, o)`: every singleton cluster of a query
/// (mean exactly on a node, σ = σ_min) shares one table, and the arithmetic stays in small
/// numbers rather than ~10⁶ m map coordinates.
#[derive(Clone, Copy)]
struct Axis {
    n: i64,
    o: f64,
    sigma: f64,
    /// Reached offsets `k0..=k1`: `|k·g − o| ≤ r + reach_sigmas·σ`.
    k: (i64, i64),
}

impl Axis {
    #[inline]
    fn new(mu: f64, delta: f64, sigma: f64, g: f64, reach: f64) -> Self {
        let n = floor_i64(mu / g + 0.5);
        let o = (mu - n as f64 * g) + delta;
        Self { n, o, sigma, k: (ceil_i64((o - reach) / g), floor_i64((o + reach) / g)) }
    }

    /// Reached grid indices clamped to `[lo, hi]`.
    #[inline]
    fn span(&self, lo: i64, hi: i64) -> Option<(i64, i64)> {
        let (a, b) = ((self.n + self.k.0).max(lo), (self.n + self.k.1).min(hi));
        (a <= b).then_some((a, b))
    }

    #[inline]
    fn contains(&self, i: i64) -> bool {
        let k = i - self.n;
        k >= self.k.0 && k <= self.k.1
    }
}

/// `⌊x⌋` for finite `x`, saturating. Plain `f64::floor` is a libm call on baseline x86-64, and
/// this runs a few times per component.
#[inline]
fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x {
        i.saturating_sub(1)
    } else {
        i
    }
}

/// `⌈x⌉` for finite `x`, saturating.
#[inline]
fn ceil_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) < x {
        i.saturating_add(1)
    } else {
        i
    }
}

/// Axis tables of the components of one used query, keyed by `(σ, o)` bit patterns. Index with
/// `table[i − first]` for grid index `i`.
#[derive(Default)]
struct Tables {
    buf: Vec<f64>,
    keys: Vec<(u64, u64, usize)>,
    bounds: Vec<Bound>,
}

impl Tables {
    fn clear(&mut self) {
        self.buf.clear();
        self.keys.clear();
    }

    /// `(start in buf, first grid index)` of the axis table, computing it on first use.
    fn get(&mut self, a: &Axis, g: f64, r: f64) -> (usize, i64) {
        let key = (a.sigma.to_bits(), a.o.to_bits());
        let start = match self.keys.iter().find(|e| (e.0, e.1) == key) {
            Some(e) => e.2,
            None => {
                let start = self.buf.len();
                grid_axis_integrals(a.o, a.sigma, a.k, g, r, &mut self.buf, &mut self.bounds);
                self.keys.push((key.0, key.1, start));
                start
            }
        };
        (start, a.n + a.k.0)
    }
}

/// Per-thread scoring buffers sized to the largest map seen. `acc` is all zeros between calls:
/// a call resets only the entries it touched, so nothing map-sized is cleared per query, and
/// 8 bytes per submap keep the working set small (random access into it is the main cost).
#[derive(Default)]
struct Scratch {
    acc: Vec<f64>,
    touched: Vec<u32>,
    /// Set while a call runs; still set at the next call only if one panicked half-way.
    dirty: bool,
    tx: Tables,
    ty: Tables,
}

impl Scratch {
    fn begin(&mut self, n: usize) {
        if self.dirty {
            self.acc.fill(0.0);
        }
        if self.acc.len() < n {
            self.acc.resize(n, 0.0);
        }
        self.touched.clear();
        self.dirty = true;
    }

    fn end(&mut self) {
        for &pi in &self.touched {
            self.acc[pi as usize] = 0.0;
        }
        self.dirty = false;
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

/// Calls `f(A, x axis, y axis)` for every component of the used queries, shifted to time `t`,
/// after resetting the table caches at each query.
fn for_each_axes(
    (window, used): (&VecDeque<WindowQuery>, &[usize]),
    g: f64,
    p: &RefineParams,
    tables: (&mut Tables, &mut Tables),
    mut f: impl FnMut(f64, Axis, Axis, &mut Tables, &mut Tables),
) {
    let Some(cur) = window.back() else { return };
    let (tx, ty) = tables;
    for &j in used {
        let q = &window[j];
        let d = [cur.pos[0] - q.pos[0], cur.pos[1] - q.pos[1]];
        tx.clear();
        ty.clear();
        for c in &q.comps {
            let ax = Axis::new(c.mu[0], d[0], c.sigma[0], g, p.r_m + p.reach_sigmas * c.sigma[0]);
            let ay = Axis::new(c.mu[1], d[1], c.sigma[1], g, p.r_m + p.reach_sigmas * c.sigma[1]);
            f(c.a, ax, ay, tx, ty);
        }
    }
}

/// Number of grid nodes within `d` of a node: bounds how many submaps can be near the winner.
fn nodes_within(d: f64, g: f64) -> usize {
    let m = (d / g).floor() as i64;
    let lim = (d / g) * (d / g);
    (-m..=m).map(|i| (-m..=m).filter(|j| (i * i + j * j) as f64 <= lim + 1e-9).count()).sum()
}

/// Top-`top_n` plus the rival from one pass. The `M` best entries, with `M` above the number of
/// grid nodes within `2r` of the winner, always include an entry beyond `2r` unless several
/// submaps share nodes, in which case the caller's full pass decides.
fn collect_top(
    p: &RefineParams,
    g: f64,
    items: impl Iterator<Item = (f64, u32)>,
    mut build: impl FnMut(u32) -> Scored,
) -> (Vec<Scored>, f64, usize) {
    let m = p.top_n.max(nodes_within(2.0 * p.r_m, g) + 1);
    let mut top = TopN::new(m);
    let (mut total, mut n) = (0.0, 0usize);
    for (score, key) in items {
        total += score;
        n += 1;
        if !top.rejects(score) {
            top.push(Scored { score, ..build(key) });
        }
    }
    (top.into_vec(), total, n)
}

/// The rival among the `M` best (0 without entries), or `None` when the full pass is needed.
fn rival_in_top(best: &[Scored], scored: usize, dist: f64) -> Option<f64> {
    let Some(t) = best.first() else { return Some(0.0) };
    let d2 = dist * dist;
    match best.iter().find(|s| (s.centre[0] - t.centre[0]).powi(2) + (s.centre[1] - t.centre[1]).powi(2) > d2)
    {
        Some(s) => Some(s.score),
        None if scored <= best.len() => Some(0.0),
        None => None,
    }
}

fn score_database(
    sc: &mut Scratch,
    map: &MapIndex,
    p: &RefineParams,
    win: (&VecDeque<WindowQuery>, &[usize]),
    cands: &[Candidate],
    norm: f64,
) -> Scores {
    sc.begin(map.len());
    let Scratch { acc, touched, tx, ty, .. } = &mut *sc;
    let (g, r) = (map.grid_m(), p.r_m);
    // Contributions are positive inside the reach, so a zero accumulator means "not yet touched".
    let mut add = |pi: usize, v: f64| {
        let c = &mut acc[pi];
        if *c == 0.0 {
            if v == 0.0 {
                return;
            }
            touched.push(pi as u32);
        }
        *c += v;
    };
    if let Some([c0, c1, r0, r1]) = map.extent() {
        for_each_axes(win, g, p, (tx, ty), |a, ax, ay, tx, ty| {
            let (Some(cols), Some(rows)) = (ax.span(c0, c1), ay.span(r0, r1)) else { return };
            let (sx, fx) = tx.get(&ax, g, r);
            let (sy, fy) = ty.get(&ay, g, r);
            for iy in rows.0..=rows.1 {
                let wy = a * ty.buf[sy + (iy - fy) as usize];
                map.for_each_in_row(iy, cols, |pi, col| add(pi, wy * tx.buf[sx + (col - fx) as usize]));
            }
        });
    }
    // Query t's candidates always rank: score 0 outside every reach, then ties by similarity.
    let mut sims: Vec<(u32, f32)> =
        cands.iter().map(|c| (map.pos_of(c.submap) as u32, c.similarity)).collect();
    sims.sort_unstable_by_key(|s| s.0);
    for &(pi, _) in &sims {
        if acc[pi as usize] == 0.0 {
            touched.push(pi);
        }
    }
    let build = |pi: u32| {
        let id = map.id_at(pi as usize);
        let sim = sims.binary_search_by_key(&pi, |s| s.0).ok().map(|k| sims[k].1);
        Scored { id, centre: map.centres()[id as usize], score: acc[pi as usize] * norm, sim }
    };
    let (mut top, total, scored) =
        collect_top(p, g, touched.iter().map(|&pi| (acc[pi as usize] * norm, pi)), build);
    let rv = rival_in_top(&top, scored, 2.0 * r).unwrap_or_else(|| {
        let c = top[0].centre;
        rival(touched.iter().map(|&pi| build(pi)), c, 2.0 * r)
    });
    top.truncate(p.top_n);
    sc.end();
    Scores { top, total, rival: rv, scored }
}

/// Scope `candidates`: the same tables and summation order as the database scope, so a
/// candidate gets bit for bit the score it would get there.
fn score_candidates(
    sc: &mut Scratch,
    g: f64,
    p: &RefineParams,
    win: (&VecDeque<WindowQuery>, &[usize]),
    cands: &[Candidate],
    norm: f64,
) -> Scores {
    // (column, row, index) sorted by column, so a component finds its columns by binary search.
    let mut cells: Vec<(i64, i64, usize)> = cands
        .iter()
        .enumerate()
        .map(|(i, c)| (floor_i64(c.centre[0] / g + 0.5), floor_i64(c.centre[1] / g + 0.5), i))
        .collect();
    cells.sort_unstable();
    let mut acc = vec![0.0f64; cands.len()];
    let r = p.r_m;
    for_each_axes(win, g, p, (&mut sc.tx, &mut sc.ty), |a, ax, ay, tx, ty| {
        let Some((c0, c1)) = ax.span(i64::MIN, i64::MAX) else { return };
        let from = cells.partition_point(|c| c.0 < c0);
        for &(ix, iy, i) in cells[from..].iter().take_while(|c| c.0 <= c1) {
            if ay.contains(iy) {
                let (sx, fx) = tx.get(&ax, g, r);
                let (sy, fy) = ty.get(&ay, g, r);
                acc[i] += a * ty.buf[sy + (iy - fy) as usize] * tx.buf[sx + (ix - fx) as usize];
            }
        }
    });
    let build = |i: u32| {
        let c = &cands[i as usize];
        Scored { id: c.submap, centre: c.centre, score: acc[i as usize] * norm, sim: Some(c.similarity) }
    };
    let (mut top, total, scored) =
        collect_top(p, g, (0..cands.len() as u32).map(|i| (acc[i as usize] * norm, i)), build);
    let rv = rival_in_top(&top, scored, 2.0 * r)
        .unwrap_or_else(|| rival((0..cands.len() as u32).map(build), top[0].centre, 2.0 * r));
    top.truncate(p.top_n);
    Scores { top, total, rival: rv, scored }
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

/// Ascent steps of [`local_mode`] at most, and the step (m) below which it has converged.
const MODE_MAX_STEPS: usize = 100;
const MODE_TOL_M: f64 = 0.05;

/// The mode of `P_t` (eq. 9, the density of `comps`) that a fixed-point ascent from `start`
/// reaches: mean shift for a mixture of axis-aligned Gaussians, where each step moves to
/// `Σ w_c μ_c / σ_c² / Σ w_c / σ_c²` per axis with `w_c` the component's density at the current
/// point (the point where the gradient of the density would vanish were the weights fixed).
///
/// The trust rule asks whether it lies on the map. A vehicle that has driven off the map carries
/// the mixtures of the queries it made on the map, which the track shifts onto its true position,
/// off the map; only map submaps are scored (eq. 10), so the nearest one on the map can still win
/// by a clear margin while the density's mode, beyond it, says where the vehicle is.
pub(crate) fn local_mode(comps: &[Component], start: [f64; 2]) -> [f64; 2] {
    let mut x = start;
    for _ in 0..MODE_MAX_STEPS {
        let (mut num, mut den) = ([0.0f64; 2], [0.0f64; 2]);
        for c in comps {
            let inv = [1.0 / (c.sigma[0] * c.sigma[0]), 1.0 / (c.sigma[1] * c.sigma[1])];
            let d = [x[0] - c.mu[0], x[1] - c.mu[1]];
            let w = c.a / (c.sigma[0] * c.sigma[1])
                * (-0.5 * (d[0] * d[0] * inv[0] + d[1] * d[1] * inv[1])).exp();
            for a in 0..2 {
                num[a] += w * inv[a] * c.mu[a];
                den[a] += w * inv[a];
            }
        }
        // Far from every component the weights underflow: stay where the ascent is.
        if !(den[0] > 0.0 && den[1] > 0.0 && den[0].is_finite() && den[1].is_finite()) {
            break;
        }
        let next = [num[0] / den[0], num[1] / den[1]];
        let step = (next[0] - x[0]).hypot(next[1] - x[1]);
        x = next;
        if step <= MODE_TOL_M {
            break;
        }
    }
    x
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
    fn local_mode_climbs_to_the_nearest_mode() {
        let comp = |a: f64, x: f64, s: f64| Component { a, mu: [x, 5.0], sigma: [s, s] };
        // One component: its mean, from anywhere within reach.
        let m = local_mode(&[comp(1.0, 100.0, 20.0)], [70.0, -20.0]);
        assert!((m[0] - 100.0).abs() < 0.5 && (m[1] - 5.0).abs() < 0.5, "{m:?}");
        // Two separated modes: the one on the start's side, even when the other is heavier.
        let two = [comp(1.0, 0.0, 20.0), comp(3.0, 300.0, 20.0)];
        let m = local_mode(&two, [40.0, 5.0]);
        assert!(m[0].abs() < 0.5, "{m:?}");
        assert!((local_mode(&two, [260.0, 5.0])[0] - 300.0).abs() < 0.5);
        // Nothing within reach: it stays put.
        assert_eq!(local_mode(&two, [1e6, 1e6]), [1e6, 1e6]);
        assert_eq!(local_mode(&[], [1.0, 2.0]), [1.0, 2.0]);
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
    fn fast_floor_and_ceil() {
        for x in [-2.5, -2.0, -1e-300, 0.0, 0.3, 1.0, 7.9999, 1e15 + 0.5, -1e15 - 0.5] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            assert_eq!(ceil_i64(x), x.ceil() as i64, "{x}");
        }
        assert_eq!(ceil_i64(1e300), i64::MAX);
        assert_eq!(floor_i64(-1e300), i64::MIN);
    }

    #[test]
    fn nodes_within_counts_the_disc() {
        assert_eq!(nodes_within(60.0, 20.0), 29);
        assert_eq!(nodes_within(0.0, 20.0), 1);
        assert_eq!(nodes_within(20.0, 20.0), 5);
        assert_eq!(nodes_within(30.0, 20.0), 9);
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
