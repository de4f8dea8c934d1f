//! What OSM leaves out, filled in by seeded draws: sidewalks beside urban roads, street trees.

use super::tags::*;
use super::*;
use crate::draw::{self, bbox, P2};
use crate::index::GridIndex;
use crate::noise::{self, rng_for};
use crate::osm::Tags;
use rand::Rng;
use std::collections::HashMap;

impl World {
    /// Sidewalks tagged on roads, plus synthetic bands beside urban roads where OSM is silent
    /// and no separately mapped sidewalk runs alongside.
    pub(super) fn add_sidewalks(
        &mut self,
        road_tags: &[&Tags],
        cfg: &WorldConfig,
        urban: &dyn Fn(P2) -> bool,
    ) {
        let mut mapped = GridIndex::new(25.0);
        let mapped_paths: Vec<usize> = (0..self.paths.len())
            .filter(|&i| {
                matches!(self.paths[i].kind, StripKind::Sidewalk | StripKind::Footway | StripKind::Cycleway)
            })
            .collect();
        let mut segs: Vec<(P2, P2)> = Vec::new();
        for &i in &mapped_paths {
            for s in self.paths[i].line.windows(2) {
                mapped.insert(bbox([s[0], s[1]]).unwrap_or([0.0; 4]), segs.len() as u32);
                segs.push((s[0], s[1]));
            }
        }
        let near_mapped = |p: P2, r: f64| {
            mapped.any_near(p, r, |i| draw::dist_to_segment(p, segs[i as usize].0, segs[i as usize].1) < r)
        };

        let mut new = Vec::new();
        for (road, tags) in self.roads.iter().zip(road_tags) {
            if road.tunnel {
                continue;
            }
            let (l, r) = sidewalk_sides(tags);
            for (side, known, sign) in [("left", l, 1.0), ("right", r, -1.0)] {
                let sw = sidewalk_width(tags, side, cfg.sidewalk_width_m);
                let off = sign * (road.width_m / 2.0 + sw / 2.0);
                match known {
                    Some(true) => new.push(Strip {
                        osm_id: road.osm_id,
                        kind: StripKind::Sidewalk,
                        line: draw::offset_polyline(&road.line, off),
                        width_m: sw,
                        origin: Origin::Osm,
                    }),
                    Some(false) => {}
                    None if cfg.synthetic_sidewalks
                        && road.kind.urban_sidewalk()
                        && !road.link
                        && (road.kind != RoadKind::Residential
                            || noise::unit(noise::hash3(
                                cfg.seed,
                                0x51de,
                                road.osm_id as u64 * 2 + (sign < 0.0) as u64,
                            )) < cfg.residential_sidewalk_share) =>
                    {
                        // Decide per ≤ 20 m piece so bands stop where the town or a mapped sidewalk does.
                        let dense = densify(&road.line, 20.0);
                        let offset = draw::offset_polyline(&dense, off);
                        let mut run: Vec<P2> = Vec::new();
                        for i in 0..offset.len().saturating_sub(1) {
                            let mid = [
                                (offset[i][0] + offset[i + 1][0]) / 2.0,
                                (offset[i][1] + offset[i + 1][1]) / 2.0,
                            ];
                            let ok = urban(mid) && !near_mapped(mid, sw / 2.0 + 3.0);
                            if ok {
                                if run.is_empty() {
                                    run.push(offset[i]);
                                }
                                run.push(offset[i + 1]);
                            } else if run.len() >= 2 {
                                new.push(synthetic_sidewalk(road.osm_id, std::mem::take(&mut run), sw));
                            } else {
                                run.clear();
                            }
                        }
                        if run.len() >= 2 {
                            new.push(synthetic_sidewalk(road.osm_id, run, sw));
                        }
                    }
                    None => {}
                }
            }
        }
        self.paths.extend(new);
    }

    /// Rows of synthetic street trees beside urban roads, away from mapped trees, junctions,
    /// roads and buildings.
    pub(super) fn add_street_trees(&mut self, cfg: &WorldConfig, urban: &dyn Fn(P2) -> bool) {
        if cfg.street_tree_share <= 0.0 {
            return;
        }
        let mut tree_grid = GridIndex::new(20.0);
        for (i, t) in self.trees.iter().enumerate() {
            tree_grid.insert_point(t.pos, i as u32);
        }
        let road_grid = self.road_segment_grid();
        let building_grid = self.building_grid();
        // Junction points (OSM nodes shared by several roads): keep trees out of the corners.
        let mut ends: HashMap<(i64, i64), u32> = HashMap::new();
        for r in self.roads.iter().filter(|r| !r.tunnel) {
            for p in [r.line[0], r.line[r.line.len() - 1]] {
                *ends.entry(((p[0] * 10.0) as i64, (p[1] * 10.0) as i64)).or_default() += 1;
            }
        }
        let mut junctions = GridIndex::new(30.0);
        let jpts: Vec<P2> = ends.keys().map(|&(e, n)| [e as f64 / 10.0, n as f64 / 10.0]).collect();
        for (i, p) in jpts.iter().enumerate() {
            junctions.insert_point(*p, i as u32);
        }
        let mut placed: Vec<Tree> = Vec::new();
        for (ri, road) in self.roads.iter().enumerate() {
            if road.tunnel || road.bridge || !road.kind.street_trees() || road.link {
                continue;
            }
            for (si, sign) in [(0u64, 1.0), (1u64, -1.0)] {
                let h =
                    noise::hash3(cfg.seed, 0x57ee7, (road.osm_id as u64).wrapping_mul(2).wrapping_add(si));
                if noise::unit(h) >= cfg.street_tree_share {
                    continue;
                }
                let off = sign * (road.width_m / 2.0 + cfg.sidewalk_width_m + 1.0);
                let line = draw::offset_polyline(&road.line, off);
                let start = 4.0 + noise::unit(noise::mix64(h)) * cfg.street_tree_spacing_m;
                for (k, (p, _)) in
                    draw::sample_polyline(&line, start, cfg.street_tree_spacing_m).into_iter().enumerate()
                {
                    let id = noise::mix64(h ^ k as u64);
                    // Jitter along and across the row.
                    let p = [
                        p[0] + (noise::unit(id) - 0.5) * 2.0,
                        p[1] + (noise::unit(noise::mix64(id)) - 0.5) * 2.0,
                    ];
                    if !urban(p) {
                        continue;
                    }
                    let near_tree =
                        tree_grid.any_near(p, 12.0, |i| dist(self.trees[i as usize].pos, p) < 12.0);
                    let near_junction = junctions.any_near(p, 12.0, |i| dist(jpts[i as usize], p) < 12.0);
                    let on_road = road_grid.0.any_near(p, 15.0, |i| {
                        let (a, b, half, r) = road_grid.1[i as usize];
                        r as usize != ri && draw::dist_to_segment(p, a, b) < half + 1.5
                            || r as usize == ri && draw::dist_to_segment(p, a, b) < half + 0.5
                    });
                    let in_building = building_grid.any_near(p, 1.0, |i| {
                        let b = &self.buildings[i as usize].polygon;
                        b.contains(p) || b.rings.iter().flatten().any(|q| dist(*q, p) < 2.0)
                    });
                    if near_tree || near_junction || on_road || in_building {
                        continue;
                    }
                    placed.push(sample_tree(p, None, cfg.seed, id, 0, Origin::Synthetic));
                }
            }
        }
        self.trees.extend(placed);
    }
}

pub(super) fn synthetic_sidewalk(osm_id: i64, line: Vec<P2>, width_m: f64) -> Strip {
    Strip { osm_id, kind: StripKind::Sidewalk, line, width_m, origin: Origin::Synthetic }
}

#[inline]
pub(super) fn dist(a: P2, b: P2) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Inserts points so no segment is longer than `max_m`.
pub fn densify(line: &[P2], max_m: f64) -> Vec<P2> {
    let mut out = Vec::with_capacity(line.len());
    for w in line.windows(2) {
        out.push(w[0]);
        let n = (dist(w[0], w[1]) / max_m).ceil() as usize;
        for k in 1..n {
            let t = k as f64 / n as f64;
            out.push([w[0][0] + t * (w[1][0] - w[0][0]), w[0][1] + t * (w[1][1] - w[0][1])]);
        }
    }
    if let Some(l) = line.last() {
        out.push(*l);
    }
    out
}

/// A tree at `p`: tags (`height`, `diameter_crown`, `circumference`) where given, else seeded.
pub fn sample_tree(p: P2, tags: Option<&Tags>, seed: u64, id: u64, osm_id: i64, origin: Origin) -> Tree {
    let mut rng = rng_for(seed, 0x7733, id);
    let tag_len = |k: &str| tags.and_then(|t| t.get(k)).and_then(parse_length_m);
    let height_m =
        tag_len("height").filter(|h| (1.0..=80.0).contains(h)).unwrap_or_else(|| rng.random_range(7.0..17.0));
    let crown_radius_m = tag_len("diameter_crown")
        .filter(|d| (0.5..=40.0).contains(d))
        .map(|d| d / 2.0)
        .unwrap_or_else(|| (0.28 * height_m * rng.random_range(0.8..1.2)).clamp(1.5, 7.0));
    let trunk_radius_m = tag_len("circumference")
        .filter(|c| (0.1..=15.0).contains(c))
        .map(|c| c / (2.0 * std::f64::consts::PI))
        .unwrap_or(0.02 * height_m);
    Tree { pos: p, crown_radius_m, height_m, trunk_radius_m, osm_id, origin }
}
