//! Routes on the drivable road graph and the ground-truth trajectory along them.
//!
//! The graph is turned into its *line graph*: a state is one road segment driven in one
//! direction (one-way roads only forwards); a transition `a→b` then `b→c` is allowed when
//! `c ≠ a` and the turn is at most [`MAX_TURN_DEG`] (no U-turns, not even across a dual
//! carriageway junction). Routes live in the largest strongly connected component of the
//! allowed states, so a random walk never gets stuck in a dead end. The trajectory follows
//! the centreline shifted into the right-hand lane, with junction corners rounded.

use crate::draw::{self, P2};
use crate::index::GridIndex;
use crate::noise;
use crate::world::World;
use l2rsi_core::raster::Bounds;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Largest heading change at a junction, degrees.
pub const MAX_TURN_DEG: f64 = 135.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RouteMode {
    /// At each junction a random allowed exit (straight on favoured, recently driven streets avoided).
    RandomWalk,
    /// Shortest paths between random states, chained.
    ShortestPaths,
}

/// Which road segments a route may use.
#[derive(Debug, Clone, Default)]
pub struct RouteLimits {
    /// Keep the whole route inside this box (map CRS).
    pub bbox: Option<Bounds>,
    /// Stay at least `exclude_radius_m` away from these points (e.g. another drive's queries).
    pub exclude: Vec<P2>,
    pub exclude_radius_m: f64,
}

/// The directed line graph of the drivable network.
pub struct LineGraph {
    /// State `s` drives graph edge `edge[s]` from node `from[s]` to node `to[s]`.
    pub from: Vec<u32>,
    pub to: Vec<u32>,
    pub edge: Vec<u32>,
    pub length: Vec<f64>,
    /// ENU heading of each state's segment.
    headings: Vec<f64>,
    /// Allowed successor states (CSR).
    succ_start: Vec<u32>,
    succ: Vec<u32>,
    /// States of the largest strongly connected component.
    pub component: Vec<u32>,
    in_component: Vec<bool>,
}

fn heading(a: P2, b: P2) -> f64 {
    (b[1] - a[1]).atan2(b[0] - a[0])
}

fn wrap(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

impl LineGraph {
    pub fn build(world: &World, limits: &RouteLimits) -> anyhow::Result<Self> {
        let g = &world.graph;
        let inside = |p: P2| {
            let b = world.bounds;
            let in_world = p[0] >= b.min_e && p[0] <= b.max_e && p[1] >= b.min_n && p[1] <= b.max_n;
            in_world
                && limits
                    .bbox
                    .is_none_or(|b| p[0] >= b.min_e && p[0] <= b.max_e && p[1] >= b.min_n && p[1] <= b.max_n)
        };
        let mut excl = GridIndex::new(limits.exclude_radius_m.max(10.0));
        for (i, p) in limits.exclude.iter().enumerate() {
            excl.insert_point(*p, i as u32);
        }
        let r = limits.exclude_radius_m;
        let (mut from, mut to, mut edge, mut length) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (ei, e) in g.edges.iter().enumerate() {
            let Some(road) = world.roads.get(e.road as usize) else { continue };
            if road.tunnel || e.from == e.to {
                continue;
            }
            let (a, b) = (g.nodes[e.from as usize].pos, g.nodes[e.to as usize].pos);
            let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            if len < 1e-3 || !inside(a) || !inside(b) {
                continue;
            }
            if !limits.exclude.is_empty() {
                let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
                // 5 m spare for the lane offset and rounded corners of the driven line.
                let near = excl.any_near(mid, r + 5.0 + len / 2.0, |i| {
                    draw::dist_to_segment(limits.exclude[i as usize], a, b) < r + 5.0
                });
                if near {
                    continue;
                }
            }
            let mut push = |f: u32, t: u32| {
                from.push(f);
                to.push(t);
                edge.push(ei as u32);
                length.push(len);
            };
            push(e.from, e.to);
            if !road.oneway {
                push(e.to, e.from);
            }
        }
        anyhow::ensure!(
            !from.is_empty(),
            "no drivable road segment satisfies the route limits (bbox / exclusions)"
        );
        // States leaving each node.
        let mut by_node: Vec<Vec<u32>> = vec![Vec::new(); g.nodes.len()];
        for (s, &f) in from.iter().enumerate() {
            by_node[f as usize].push(s as u32);
        }
        let max_turn = MAX_TURN_DEG.to_radians();
        let pos = |n: u32| g.nodes[n as usize].pos;
        let mut succ_start = Vec::with_capacity(from.len() + 1);
        let mut succ = Vec::new();
        for s in 0..from.len() {
            succ_start.push(succ.len() as u32);
            let h_in = heading(pos(from[s]), pos(to[s]));
            for &n in &by_node[to[s] as usize] {
                let n_us = n as usize;
                if to[n_us] == from[s] {
                    continue;
                }
                let h_out = heading(pos(from[n_us]), pos(to[n_us]));
                if wrap(h_out - h_in).abs() <= max_turn {
                    succ.push(n);
                }
            }
        }
        succ_start.push(succ.len() as u32);
        let headings = (0..from.len()).map(|s| heading(pos(from[s]), pos(to[s]))).collect();
        let mut lg = Self {
            headings,
            from,
            to,
            edge,
            length,
            succ_start,
            succ,
            component: Vec::new(),
            in_component: Vec::new(),
        };
        lg.component = lg.largest_scc();
        lg.in_component = vec![false; lg.from.len()];
        for &s in &lg.component {
            lg.in_component[s as usize] = true;
        }
        Ok(lg)
    }

    pub fn successors(&self, s: u32) -> &[u32] {
        &self.succ[self.succ_start[s as usize] as usize..self.succ_start[s as usize + 1] as usize]
    }

    /// Iterative Tarjan; returns the states of the largest SCC (by total length).
    fn largest_scc(&self) -> Vec<u32> {
        let n = self.from.len();
        const UNSEEN: u32 = u32::MAX;
        let mut index = vec![UNSEEN; n];
        let mut low = vec![0u32; n];
        let mut on_stack = vec![false; n];
        let mut stack: Vec<u32> = Vec::new();
        let mut next = 0u32;
        let mut best: Vec<u32> = Vec::new();
        let mut best_len = 0.0;
        // Call stack of (state, next successor position).
        let mut calls: Vec<(u32, u32)> = Vec::new();
        for root in 0..n as u32 {
            if index[root as usize] != UNSEEN {
                continue;
            }
            calls.push((root, self.succ_start[root as usize]));
            index[root as usize] = next;
            low[root as usize] = next;
            next += 1;
            stack.push(root);
            on_stack[root as usize] = true;
            while let Some(&mut (v, ref mut pos)) = calls.last_mut() {
                let end = self.succ_start[v as usize + 1];
                if *pos < end {
                    let w = self.succ[*pos as usize];
                    *pos += 1;
                    if index[w as usize] == UNSEEN {
                        index[w as usize] = next;
                        low[w as usize] = next;
                        next += 1;
                        stack.push(w);
                        on_stack[w as usize] = true;
                        calls.push((w, self.succ_start[w as usize]));
                    } else if on_stack[w as usize] {
                        low[v as usize] = low[v as usize].min(index[w as usize]);
                    }
                } else {
                    calls.pop();
                    if let Some(&(parent, _)) = calls.last() {
                        low[parent as usize] = low[parent as usize].min(low[v as usize]);
                    }
                    if low[v as usize] == index[v as usize] {
                        let mut comp = Vec::new();
                        while let Some(w) = stack.pop() {
                            on_stack[w as usize] = false;
                            comp.push(w);
                            if w == v {
                                break;
                            }
                        }
                        let len: f64 = comp.iter().map(|&s| self.length[s as usize]).sum();
                        if comp.len() > 1 && len > best_len {
                            best_len = len;
                            best = comp;
                        }
                    }
                }
            }
        }
        best.sort_unstable();
        best
    }

    /// Total length of the component's states (each direction counted), metres.
    pub fn component_length_m(&self) -> f64 {
        self.component.iter().map(|&s| self.length[s as usize]).sum()
    }

    fn dijkstra(&self, src: u32, dst: u32) -> Option<Vec<u32>> {
        let n = self.from.len();
        let mut dist = vec![f64::INFINITY; n];
        let mut prev = vec![u32::MAX; n];
        let mut heap = BinaryHeap::new();
        dist[src as usize] = 0.0;
        heap.push(Reverse((0u64, src)));
        while let Some(Reverse((dk, s))) = heap.pop() {
            let d = dk as f64 / 1000.0;
            if d > dist[s as usize] + 1e-6 {
                continue;
            }
            if s == dst {
                break;
            }
            for &t in self.successors(s) {
                if !self.in_component[t as usize] {
                    continue;
                }
                let nd = d + self.length[t as usize];
                if nd < dist[t as usize] {
                    dist[t as usize] = nd;
                    prev[t as usize] = s;
                    heap.push(Reverse(((nd * 1000.0) as u64, t)));
                }
            }
        }
        if !dist[dst as usize].is_finite() {
            return None;
        }
        let mut path = vec![dst];
        let mut c = dst;
        while c != src {
            c = prev[c as usize];
            if c == u32::MAX {
                return None;
            }
            path.push(c);
        }
        path.reverse();
        Some(path)
    }

    /// A sequence of states of at least `length_m` metres, starting anywhere in the component.
    pub fn route(&self, mode: RouteMode, length_m: f64, seed: u64) -> anyhow::Result<Vec<u32>> {
        anyhow::ensure!(
            !self.component.is_empty(),
            "the drivable road network inside the limits has no loop a car could drive (no strongly connected part)"
        );
        let mut rng = noise::rng_for(seed, 0x00d7_17e5, 0);
        let comp = &self.component;
        let mut states = vec![comp[rng.random_range(0..comp.len())]];
        let mut len = self.length[states[0] as usize];
        let mut visits = vec![0u32; self.from.len()];
        visits[states[0] as usize] += 1;
        let max_states = 10_000_000usize;
        while len < length_m {
            anyhow::ensure!(states.len() < max_states, "route generation did not reach {length_m} m");
            let cur = *states.last().unwrap_or(&comp[0]);
            match mode {
                RouteMode::RandomWalk => {
                    let g = &self.successors(cur);
                    let cand: Vec<u32> =
                        g.iter().copied().filter(|&t| self.in_component[t as usize]).collect();
                    // Every state of an SCC with > 1 state has a successor inside it.
                    let h_in = self.heading_of(cur);
                    let w: Vec<f64> = cand
                        .iter()
                        .map(|&t| {
                            let turn = wrap(self.heading_of(t) - h_in).abs();
                            let straight = if turn < 30f64.to_radians() { 3.0 } else { 1.0 };
                            straight / (1.0 + 4.0 * visits[t as usize] as f64)
                        })
                        .collect();
                    let total: f64 = w.iter().sum();
                    let mut x = rng.random::<f64>() * total;
                    let mut pick = cand.first().copied().unwrap_or(cur);
                    for (t, wt) in cand.iter().zip(&w) {
                        if x < *wt {
                            pick = *t;
                            break;
                        }
                        x -= wt;
                    }
                    visits[pick as usize] += 1;
                    len += self.length[pick as usize];
                    states.push(pick);
                }
                RouteMode::ShortestPaths => {
                    let dst = comp[rng.random_range(0..comp.len())];
                    if dst == cur {
                        continue;
                    }
                    let Some(path) = self.dijkstra(cur, dst) else { continue };
                    for &s in path.iter().skip(1) {
                        len += self.length[s as usize];
                        states.push(s);
                    }
                }
            }
        }
        Ok(states)
    }

    fn heading_of(&self, s: u32) -> f64 {
        self.headings.get(s as usize).copied().unwrap_or(0.0)
    }
}

/// Lateral offset of the driven line to the right of the centreline: the middle of the right
/// lane on two-way roads (at most 1.75 m), the middle on one-way roads.
pub fn lane_offset_m(width_m: f64, oneway: bool) -> f64 {
    if oneway {
        0.0
    } else {
        (width_m / 4.0).min(1.75)
    }
}

/// The ground-truth path: a polyline with cumulative arc length.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub pts: Vec<P2>,
    pub cum: Vec<f64>,
    /// The graph states driven (for placing traffic away from the ego lane).
    pub states: Vec<u32>,
}

impl Trajectory {
    pub fn from_states(world: &World, lg: &LineGraph, states: &[u32]) -> Self {
        let g = &world.graph;
        let mut nodes: Vec<P2> = Vec::with_capacity(states.len() + 1);
        let mut offs: Vec<f64> = Vec::with_capacity(states.len());
        for (k, &s) in states.iter().enumerate() {
            let s = s as usize;
            if k == 0 {
                nodes.push(g.nodes[lg.from[s] as usize].pos);
            }
            nodes.push(g.nodes[lg.to[s] as usize].pos);
            let e = &g.edges[lg.edge[s] as usize];
            let road = &world.roads[e.road as usize];
            offs.push(lane_offset_m(road.width_m, road.oneway));
        }
        // Offset each vertex to the right with a (capped) mitre, per-vertex offset = mean of
        // the adjacent segments' offsets.
        let n = nodes.len();
        let normal = |a: P2, b: P2| {
            let (vx, vy) = (b[0] - a[0], b[1] - a[1]);
            let l = (vx * vx + vy * vy).sqrt().max(1e-12);
            [-vy / l, vx / l]
        };
        let mut off_pts = Vec::with_capacity(n);
        for i in 0..n {
            let (nrm, d) = if i == 0 {
                (normal(nodes[0], nodes[1]), offs[0])
            } else if i == n - 1 {
                (normal(nodes[n - 2], nodes[n - 1]), offs[n - 2])
            } else {
                let (n1, n2) = (normal(nodes[i - 1], nodes[i]), normal(nodes[i], nodes[i + 1]));
                let m = [n1[0] + n2[0], n1[1] + n2[1]];
                let ml = (m[0] * m[0] + m[1] * m[1]).sqrt();
                let nrm = if ml < 1e-9 {
                    n1
                } else {
                    let cos_half = (ml / 2.0).max(0.5);
                    [m[0] / ml / cos_half, m[1] / ml / cos_half]
                };
                (nrm, (offs[i - 1] + offs[i]) / 2.0)
            };
            off_pts.push([nodes[i][0] - nrm[0] * d, nodes[i][1] - nrm[1] * d]);
        }
        // Round the corners: densify to 6 m, then Chaikin corner cutting (turns of ~3 m radius).
        let mut pts = crate::world::densify(&off_pts, 6.0);
        for _ in 0..3 {
            pts = chaikin(&pts);
        }
        let mut cum = Vec::with_capacity(pts.len());
        let mut acc = 0.0;
        for (i, p) in pts.iter().enumerate() {
            if i > 0 {
                acc += ((p[0] - pts[i - 1][0]).powi(2) + (p[1] - pts[i - 1][1]).powi(2)).sqrt();
            }
            cum.push(acc);
        }
        Self { pts, cum, states: states.to_vec() }
    }

    pub fn length_m(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    /// Position and heading (ENU yaw of the path tangent) at arc length `s`.
    pub fn pose_at(&self, s: f64) -> (P2, f64) {
        let n = self.pts.len();
        if n < 2 {
            return (self.pts.first().copied().unwrap_or([0.0, 0.0]), 0.0);
        }
        let s = s.clamp(0.0, self.length_m());
        let i = match self.cum.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        };
        let (a, b) = (self.pts[i], self.pts[i + 1]);
        let seg = (self.cum[i + 1] - self.cum[i]).max(1e-12);
        let t = ((s - self.cum[i]) / seg).clamp(0.0, 1.0);
        ([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])], heading(a, b))
    }
}

fn chaikin(p: &[P2]) -> Vec<P2> {
    if p.len() < 3 {
        return p.to_vec();
    }
    let mut out = Vec::with_capacity(2 * p.len());
    out.push(p[0]);
    for w in p.windows(2) {
        let (a, b) = (w[0], w[1]);
        out.push([0.75 * a[0] + 0.25 * b[0], 0.75 * a[1] + 0.25 * b[1]]);
        out.push([0.25 * a[0] + 0.75 * b[0], 0.25 * a[1] + 0.75 * b[1]]);
    }
    if let Some(l) = p.last() {
        out.push(*l);
    }
    out
}
