//! The temporal gap between the satellite map and the drive: buildings demolished or built,
//! trees felled or planted, road ways built, removed or re-aligned. Pure world → world functions
//! of the seed.
//!
//! Buildings and trees change from the map-time world to the drive-time one ([`TemporalGap::apply`]).
//! Roads change on the map side ([`TemporalGap::map_roads`]): the drive keeps the road graph it is
//! routed on, and the map loses the ways built since (`roads_added`), shows ways that have gone
//! since (`roads_removed`: a copy of a nearby way, shifted off the streets) and draws some ways a
//! few metres off (`roads_realigned`).
//!
//! [`TemporalGap::with_severity`] scales one set of shares measured between two real
//! OpenStreetMap snapshots three years apart (issue 17: inside a 2 km square about 5 % of the
//! buildings and 15 % of the road ways differed): severity 1 is that gap, 0 none, 2 twice it.

use super::draw::{self, P2};
use super::noise::{self, rng_for};
use super::world::{sample_building_height, sample_tree, Building, HeightSource, Origin, Polygon, World};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Shares of the map-time world that change by drive time (of the building/tree counts).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TemporalGap {
    pub buildings_removed: f64,
    pub buildings_added: f64,
    pub trees_removed: f64,
    pub trees_added: f64,
    /// Share of road ways built after the map (missing from it).
    #[serde(default)]
    pub roads_added: f64,
    /// Share of road ways removed after the map (still on it).
    #[serde(default)]
    pub roads_removed: f64,
    /// Share of road ways re-aligned (drawn shifted on the map).
    #[serde(default)]
    pub roads_realigned: f64,
    /// Largest shift of a re-aligned way, metres.
    #[serde(default = "default_realign_m")]
    pub realign_max_m: f64,
}

fn default_realign_m() -> f64 {
    4.0
}

impl Default for TemporalGap {
    fn default() -> Self {
        Self {
            buildings_removed: 0.03,
            buildings_added: 0.02,
            trees_removed: 0.10,
            trees_added: 0.05,
            roads_added: 0.0,
            roads_removed: 0.0,
            roads_realigned: 0.0,
            realign_max_m: default_realign_m(),
        }
    }
}

impl TemporalGap {
    pub fn none() -> Self {
        Self {
            buildings_removed: 0.0,
            buildings_added: 0.0,
            trees_removed: 0.0,
            trees_added: 0.0,
            roads_added: 0.0,
            roads_removed: 0.0,
            roads_realigned: 0.0,
            realign_max_m: default_realign_m(),
        }
    }

    /// The gap of two real snapshots three years apart, times `severity`: buildings 3 % removed
    /// and 2 % added (5 % differ), trees 10 % / 5 %, road ways 5 % added, 4 % removed and 6 %
    /// re-aligned (15 % differ). Shares are capped at 1.
    pub fn with_severity(severity: f64) -> Self {
        let s = |v: f64| (v * severity).clamp(0.0, 1.0);
        Self {
            buildings_removed: s(0.03),
            buildings_added: s(0.02),
            trees_removed: s(0.10),
            trees_added: s(0.05),
            roads_added: s(0.05),
            roads_removed: s(0.04),
            roads_realigned: s(0.06),
            realign_max_m: default_realign_m(),
        }
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        for (name, v) in [
            ("buildings removed", self.buildings_removed),
            ("buildings added", self.buildings_added),
            ("trees removed", self.trees_removed),
            ("trees added", self.trees_added),
            ("roads added", self.roads_added),
            ("roads removed", self.roads_removed),
            ("roads re-aligned", self.roads_realigned),
        ] {
            anyhow::ensure!(
                v.is_finite() && (0.0..=1.0).contains(&v),
                "gap share of {name} must be in [0, 1], got {v}"
            );
        }
        anyhow::ensure!(
            self.realign_max_m.is_finite() && (0.0..=50.0).contains(&self.realign_max_m),
            "the re-alignment shift must be in [0, 50] m"
        );
        Ok(())
    }

    /// The world the map is painted from: `world` with the road changes (see the module doc).
    /// Sidewalks on a road follow it. Tunnels, which the map cannot show, are left alone.
    /// Takes the world by value: the default gap changes no road and hands it back as it is.
    pub fn map_roads(&self, mut w: World, seed: u64) -> World {
        if self.roads_added <= 0.0 && self.roads_removed <= 0.0 && self.roads_realigned <= 0.0 {
            return w;
        }
        // The ways as they were: the removed ways the map still shows are copies of these.
        let original: Vec<super::world::Road> = w.roads.clone();
        let draw = |salt: u64, i: usize| noise::unit(noise::hash3(seed, salt, i as u64));
        // One decision per way: built after the map, re-aligned, or unchanged (in that order of
        // the unit draw, so the shares do not overlap).
        let mut gone: std::collections::HashSet<i64> = std::collections::HashSet::new();
        let mut shifted: std::collections::HashMap<i64, P2> = std::collections::HashMap::new();
        let mut roads = Vec::with_capacity(w.roads.len());
        for (i, mut r) in std::mem::take(&mut w.roads).into_iter().enumerate() {
            let u = draw(0x9b01, i);
            if r.tunnel || r.line.len() < 2 {
                roads.push(r);
            } else if u < self.roads_added {
                gone.insert(r.osm_id);
            } else if u < self.roads_added + self.roads_realigned {
                // A rigid shift perpendicular to the way's overall direction.
                let (a, b) = (r.line[0], r.line[r.line.len() - 1]);
                let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt().max(1e-9);
                let d = (draw(0x9b02, i) * 2.0 - 1.0) * self.realign_max_m;
                let off = [-(b[1] - a[1]) / len * d, (b[0] - a[0]) / len * d];
                shifted.insert(r.osm_id, off);
                r.line.iter_mut().for_each(|p| *p = [p[0] + off[0], p[1] + off[1]]);
                roads.push(r);
            } else {
                roads.push(r);
            }
        }
        w.paths.retain(|s| !gone.contains(&s.osm_id));
        for s in w.paths.iter_mut() {
            if let Some(off) = shifted.get(&s.osm_id) {
                s.line.iter_mut().for_each(|p| *p = [p[0] + off[0], p[1] + off[1]]);
            }
        }
        // Ways removed since the map: copies of existing ways moved 40–120 m off, where they
        // cross no building (a demolished lane the map still shows).
        let bgrid = w.building_grid();
        let n_add = (original.len() as f64 * self.roads_removed).round() as usize;
        let mut rng = rng_for(seed, 0x9b03, 0);
        let candidates: Vec<&super::world::Road> =
            original.iter().filter(|r| !r.tunnel && r.line.len() >= 2).collect();
        for k in 0..n_add {
            if candidates.is_empty() {
                break;
            }
            for _attempt in 0..20 {
                let t = candidates[rng.random_range(0..candidates.len())];
                let ang = rng.random_range(0.0..std::f64::consts::TAU);
                let d = rng.random_range(40.0..120.0);
                let (dx, dy) = (d * ang.cos(), d * ang.sin());
                let line: Vec<P2> = t.line.iter().map(|p| [p[0] + dx, p[1] + dy]).collect();
                let inside = line.iter().all(|p| {
                    p[0] >= w.bounds.min_e
                        && p[0] <= w.bounds.max_e
                        && p[1] >= w.bounds.min_n
                        && p[1] <= w.bounds.max_n
                });
                let hits_building = line
                    .iter()
                    .any(|&p| bgrid.any_near(p, t.width_m, |i| w.buildings[i as usize].polygon.contains(p)));
                if !inside || hits_building {
                    continue;
                }
                roads.push(super::world::Road { osm_id: -(k as i64) - 2_000_000_000_000, line, ..t.clone() });
                break;
            }
        }
        w.roads = roads;
        w
    }

    /// The drive-time world. Removal is decided per entity (hash of seed and index), additions
    /// are placed next to existing ones, clear of roads, buildings and other trees.
    pub fn apply(&self, map: &World, seed: u64) -> World {
        let mut w = map.clone();
        let keep = |salt: u64, i: usize, share: f64| noise::unit(noise::hash3(seed, salt, i as u64)) >= share;
        w.buildings = map
            .buildings
            .iter()
            .enumerate()
            .filter(|(i, _)| keep(0x9a9b, *i, self.buildings_removed))
            .map(|(_, b)| b.clone())
            .collect();
        w.trees = map
            .trees
            .iter()
            .enumerate()
            .filter(|(i, _)| keep(0x9a97, *i, self.trees_removed))
            .map(|(_, t)| t.clone())
            .collect();

        let (road_grid, segs) = map.road_segment_grid();
        let clear_of_roads = |p: P2, margin: f64| {
            !road_grid.any_near(p, 20.0, |i| {
                let (a, b, half, _) = segs[i as usize];
                draw::dist_to_segment(p, a, b) < half + margin
            })
        };

        // New buildings: copies of nearby footprints shifted into free space.
        let mut bgrid = w.building_grid();
        let templates: Vec<&Building> =
            map.buildings.iter().filter(|b| (30.0..=600.0).contains(&b.polygon.area_m2())).collect();
        let n_add = (map.buildings.len() as f64 * self.buildings_added).round() as usize;
        let mut rng = rng_for(seed, 0x9a9a, 0);
        for k in 0..n_add {
            if templates.is_empty() {
                break;
            }
            for _attempt in 0..30 {
                let t = templates[rng.random_range(0..templates.len())];
                let Some(bb) = t.polygon.bbox() else { break };
                let diag = ((bb[2] - bb[0]).powi(2) + (bb[3] - bb[1]).powi(2)).sqrt();
                let ang = rng.random_range(0.0..std::f64::consts::TAU);
                let d = diag * 0.6 + rng.random_range(3.0..12.0);
                let (dx, dy) = (d * ang.cos(), d * ang.sin());
                let rings: Vec<Vec<P2>> = t
                    .polygon
                    .rings
                    .iter()
                    .map(|r| r.iter().map(|p| [p[0] + dx, p[1] + dy]).collect())
                    .collect();
                let poly = Polygon { rings };
                let Some(nb) = poly.bbox() else { break };
                let grown = [nb[0] - 2.0, nb[1] - 2.0, nb[2] + 2.0, nb[3] + 2.0];
                let overlaps = bgrid.any_in(grown, |i| {
                    w.buildings[i as usize].polygon.bbox().is_some_and(|o| {
                        o[0] < grown[2] && o[2] > grown[0] && o[1] < grown[3] && o[3] > grown[1]
                    })
                });
                let centre = [(nb[0] + nb[2]) / 2.0, (nb[1] + nb[3]) / 2.0];
                let probes = poly.rings[0].iter().copied().chain(std::iter::once(centre));
                let off_road = probes.clone().all(|p| clear_of_roads(p, 2.5))
                    && !road_grid.any_in(grown, |i| {
                        let (a, b, _, _) = segs[i as usize];
                        [a, b, [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]]
                            .iter()
                            .any(|q| q[0] > grown[0] && q[0] < grown[2] && q[1] > grown[1] && q[1] < grown[3])
                    });
                let in_bounds = nb[0] >= map.bounds.min_e
                    && nb[2] <= map.bounds.max_e
                    && nb[1] >= map.bounds.min_n
                    && nb[3] <= map.bounds.max_n;
                if overlaps || !off_road || !in_bounds {
                    continue;
                }
                let height = sample_building_height(&t.kind, poly.area_m2(), &mut rng);
                bgrid.insert(nb, w.buildings.len() as u32);
                w.buildings.push(Building {
                    osm_id: -(k as i64) - 1_000_000_000_000,
                    kind: t.kind.clone(),
                    polygon: poly,
                    height_m: height,
                    min_height_m: 0.0,
                    height_source: HeightSource::Sampled,
                    origin: Origin::GapAdded,
                });
                break;
            }
        }

        // New trees: near existing ones (planting follows streets and parks), clear of roads
        // and buildings.
        let n_add = (map.trees.len() as f64 * self.trees_added).round() as usize;
        let mut rng = rng_for(seed, 0x9a96, 0);
        for k in 0..n_add {
            if map.trees.is_empty() {
                break;
            }
            for _attempt in 0..20 {
                let base = &map.trees[rng.random_range(0..map.trees.len())];
                let ang = rng.random_range(0.0..std::f64::consts::TAU);
                let d = rng.random_range(5.0..15.0);
                let p = [base.pos[0] + d * ang.cos(), base.pos[1] + d * ang.sin()];
                let in_building = bgrid.any_near(p, 2.0, |i| w.buildings[i as usize].polygon.contains(p));
                let near_tree = w
                    .trees
                    .iter()
                    .rev()
                    .take(64)
                    .any(|t| ((t.pos[0] - p[0]).powi(2) + (t.pos[1] - p[1]).powi(2)).sqrt() < 3.0);
                if in_building || near_tree || !clear_of_roads(p, 1.0) {
                    continue;
                }
                w.trees.push(sample_tree(
                    p,
                    None,
                    seed,
                    noise::hash3(seed, 0x9a95, k as u64),
                    0,
                    Origin::GapAdded,
                ));
                break;
            }
        }
        w
    }
}
