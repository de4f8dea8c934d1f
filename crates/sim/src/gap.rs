//! The temporal gap between the satellite map and the drive: buildings demolished or built,
//! trees felled or planted. A pure world → world function of the seed, so the drive
//! simulator can rebuild the drive-time world from the map-time one.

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
}

impl Default for TemporalGap {
    fn default() -> Self {
        Self { buildings_removed: 0.03, buildings_added: 0.02, trees_removed: 0.10, trees_added: 0.05 }
    }
}

impl TemporalGap {
    pub fn none() -> Self {
        Self { buildings_removed: 0.0, buildings_added: 0.0, trees_removed: 0.0, trees_added: 0.0 }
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
