//! The simulated world: 2.5D geometry in one UTM zone, built from OpenStreetMap.
//!
//! Ground is flat (z = 0). Surfaces (roads, sidewalks, paved and vegetation areas, water) are
//! footprints; buildings are extruded footprints `[min_height, height]`; trees are a trunk plus
//! a crown of a given radius whose top is at `height`. The satellite renderer paints these from
//! above; a LiDAR simulator can intersect rays with the same shapes. The drivable road graph
//! (OSM nodes and segments in UTM) is kept for the drive simulator.
//!
//! Everything OSM does not say (widths, heights, sidewalks, street trees, gardens) is filled in
//! by documented defaults and seeded draws that are pure functions of `(seed, OSM id)`.

//!
//! [`model`] holds the types, [`tags`] reads OSM tags (widths, heights, kinds), [`build`] turns an
//! extract into a world, [`synthetic`] fills in what OSM leaves out (sidewalks, street trees).

mod build;
mod model;
mod synthetic;
mod tags;

pub use build::assemble_rings;
pub use model::*;
pub use synthetic::{densify, sample_tree};
pub use tags::{building_height, parse_length_m, road_width_m, sample_building_height, sidewalk_sides};

use crate::draw::{self, bbox, P2};
use crate::index::GridIndex;
use std::path::Path;

impl World {
    /// Grid over the visible road segments: `(index, [(a, b, half width, road index)])`.
    pub fn road_segment_grid(&self) -> (GridIndex, Vec<(P2, P2, f64, u32)>) {
        let mut g = GridIndex::new(25.0);
        let mut segs = Vec::new();
        for (ri, r) in self.roads.iter().enumerate().filter(|(_, r)| !r.tunnel) {
            for s in r.line.windows(2) {
                if let Some(b) = bbox([s[0], s[1]]) {
                    g.insert(b, segs.len() as u32);
                    segs.push((s[0], s[1], r.width_m / 2.0, ri as u32));
                }
            }
        }
        (g, segs)
    }

    /// Grid over building bounding boxes (ids index [`World::buildings`]).
    pub fn building_grid(&self) -> GridIndex {
        let mut g = GridIndex::new(50.0);
        for (i, b) in self.buildings.iter().enumerate() {
            if let Some(bb) = b.polygon.bbox() {
                g.insert(bb, i as u32);
            }
        }
        g
    }

    pub fn stats(&self) -> WorldStats {
        WorldStats {
            roads: self.roads.len(),
            road_km: self.roads.iter().map(|r| draw::polyline_length(&r.line)).sum::<f64>() / 1000.0,
            paths: self.paths.len(),
            synthetic_sidewalk_km: self
                .paths
                .iter()
                .filter(|p| p.origin == Origin::Synthetic)
                .map(|p| draw::polyline_length(&p.line))
                .sum::<f64>()
                / 1000.0,
            buildings: self.buildings.len(),
            buildings_height_tag: self
                .buildings
                .iter()
                .filter(|b| b.height_source == HeightSource::Height)
                .count(),
            buildings_levels: self
                .buildings
                .iter()
                .filter(|b| b.height_source == HeightSource::Levels)
                .count(),
            vegetation_areas: self.vegetation.len(),
            paved_areas: self.paved.len(),
            water_areas: self.water.len(),
            garden_areas: self.gardens.areas.len(),
            trees_osm: self.trees.iter().filter(|t| t.origin == Origin::Osm).count(),
            trees_synthetic: self.trees.iter().filter(|t| t.origin != Origin::Osm).count(),
            graph_nodes: self.graph.nodes.len(),
            graph_edges: self.graph.edges.len(),
        }
    }

    /// Writes the world as JSON.
    pub fn save_json(&self, path: &Path) -> anyhow::Result<()> {
        let f = std::fs::File::create(path)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
        let mut out = std::io::BufWriter::with_capacity(1 << 20, f);
        serde_json::to_writer(&mut out, self)?;
        std::io::Write::flush(&mut out)?;
        Ok(())
    }

    pub fn load_json(path: &Path) -> anyhow::Result<Self> {
        let f =
            std::fs::File::open(path).map_err(|e| anyhow::anyhow!("cannot open {}: {e}", path.display()))?;
        Ok(serde_json::from_reader(std::io::BufReader::new(f))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::osm::Tags;

    #[test]
    fn lengths_parse_in_osm_units() {
        assert_eq!(parse_length_m("12"), Some(12.0));
        assert_eq!(parse_length_m("12.5 m"), Some(12.5));
        assert_eq!(parse_length_m("7,5m"), Some(7.5));
        assert!((parse_length_m("10'6\"").unwrap() - 3.2004).abs() < 1e-9);
        assert!((parse_length_m("20 ft").unwrap() - 6.096).abs() < 1e-9);
        assert_eq!(parse_length_m("tall"), None);
        assert_eq!(parse_length_m("-3"), None);
    }

    #[test]
    fn sidewalk_tags_resolve_per_side() {
        let t = |pairs: &[(&str, &str)]| sidewalk_sides(&Tags::from_pairs(pairs.iter().copied()));
        assert_eq!(t(&[("sidewalk", "both")]), (Some(true), Some(true)));
        assert_eq!(t(&[("sidewalk", "right")]), (Some(false), Some(true)));
        assert_eq!(t(&[("sidewalk", "separate")]), (Some(false), Some(false)));
        assert_eq!(t(&[("sidewalk:left", "yes")]), (Some(true), None));
        assert_eq!(t(&[("sidewalk:both", "no"), ("sidewalk:right", "yes")]), (Some(false), Some(true)));
        assert_eq!(t(&[]), (None, None));
    }

    #[test]
    fn rings_assemble_from_open_members() {
        let (a, b, c) = ([1i64, 2, 3][..].to_vec(), vec![3i64, 4, 5], vec![1i64, 6, 5]);
        let closed = vec![10i64, 11, 12, 10];
        let dangling = vec![20i64, 21];
        let rings = assemble_rings(&[&a, &b, &c, &closed, &dangling]);
        assert_eq!(rings.len(), 2);
        assert!(rings.iter().any(|r| r == &vec![10, 11, 12]));
        let big = rings.iter().find(|r| r.len() == 6).unwrap();
        let mut sorted = big.clone();
        sorted.sort();
        assert_eq!(sorted, vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn widths_follow_width_then_lanes_then_defaults() {
        let t = |pairs: &[(&str, &str)]| Tags::from_pairs(pairs.iter().copied());
        assert_eq!(road_width_m(&t(&[("width", "8.5")]), RoadKind::Residential, false), 8.5);
        assert_eq!(road_width_m(&t(&[("lanes", "2")]), RoadKind::Primary, false), 6.5);
        assert_eq!(road_width_m(&t(&[("width", "0.3")]), RoadKind::Service, false), 3.5);
        assert_eq!(RoadKind::from_highway("primary_link"), Some((RoadKind::Primary, true)));
        assert_eq!(RoadKind::from_highway("track"), None);
        assert_eq!(RoadKind::from_highway("footway"), None);
    }

    #[test]
    fn gardens_hit_their_share() {
        let g = Gardens::new(Vec::new(), 0.4, 8.0, 3);
        let n = 40_000;
        let hits = (0..n)
            .filter(|&i| {
                let (e, n) = ((i % 200) as f64 * 3.1, (i / 200) as f64 * 3.1);
                g.is_vegetation(e, n)
            })
            .count();
        let share = hits as f64 / n as f64;
        assert!((share - 0.4).abs() < 0.08, "share {share}");
        assert!(!Gardens::new(Vec::new(), 0.0, 8.0, 3).is_vegetation(1.0, 2.0));
    }
}
