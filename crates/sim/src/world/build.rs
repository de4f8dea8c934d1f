//! An OpenStreetMap extract turned into a world: projection, crop, areas, linear features, trees, the road graph.

use super::synthetic::dist;
use super::tags::*;
use super::*;
use crate::draw::{self, bbox, P2};
use crate::index::GridIndex;
use crate::osm::{OsmData, OsmRelation, Tags};
use l2rsi_core::geo::UtmCrs;
use l2rsi_core::raster::Bounds;
use std::collections::HashMap;

impl World {
    /// An empty world (for hand-built tests and tools).
    pub fn empty(crs: UtmCrs, bounds: Bounds, seed: u64) -> Self {
        Self {
            crs,
            bounds,
            seed,
            roads: Vec::new(),
            paths: Vec::new(),
            bare_strips: Vec::new(),
            paved: Vec::new(),
            vegetation: Vec::new(),
            water: Vec::new(),
            gardens: Gardens::new(Vec::new(), 0.0, 6.0, seed),
            buildings: Vec::new(),
            trees: Vec::new(),
            graph: RoadGraph::default(),
        }
    }

    /// Builds the world from parsed OSM data: project the extract, crop it, then add areas,
    /// linear features and trees, what OSM leaves out (sidewalks, street trees), and the road graph.
    pub fn from_osm(osm: &OsmData, cfg: &WorldConfig) -> anyhow::Result<Self> {
        let Some(ext) = osm.data_extent() else {
            anyhow::bail!("the OSM data holds no ways with known nodes");
        };
        let crs = match cfg.crs {
            Some(c) => c,
            None => UtmCrs::for_lon_lat((ext.0 + ext.2) / 2.0, (ext.1 + ext.3) / 2.0),
        };
        let proj = Projected::new(osm, crs);
        // Without a crop the extract's own area crops: whole ways reaching far out are dropped.
        let bounds = cfg.crop.unwrap_or_else(|| data_bounds(ext, crs));
        let keep = |b: Option<[f64; 4]>| b.is_some_and(|b| intersects(b, &bounds, 50.0));

        let mut w = World::empty(crs, bounds, cfg.seed);
        let gardens = w.add_areas(&proj, &keep, cfg);
        // Urban density from building footprints.
        let mut urban_grid = GridIndex::new(100.0);
        for (i, b) in w.buildings.iter().enumerate() {
            if let Some(c) = b.polygon.centroid() {
                urban_grid.insert_point(c, i as u32);
            }
        }
        let urban = |p: P2| urban_grid.count_3x3(p) >= cfg.urban_min_buildings;
        let (road_tags, road_nodes) = w.add_linear_features(&proj, &keep, cfg, &urban);
        w.add_node_trees(&proj, &keep, cfg);
        w.add_sidewalks(&road_tags, cfg, &urban);
        w.add_street_trees(cfg, &urban);
        w.graph = build_graph(&road_nodes, &|id| proj.pt(id));
        w.gardens = Gardens::new(gardens, cfg.garden_share, 8.0, cfg.seed);
        Ok(w)
    }

    /// Areas (closed ways and multipolygon relations): buildings, vegetation, water, paved
    /// areas. Returns the residential land, where unmapped gardens go.
    fn add_areas(
        &mut self,
        p: &Projected<'_>,
        keep: &dyn Fn(Option<[f64; 4]>) -> bool,
        cfg: &WorldConfig,
    ) -> Vec<Polygon> {
        let osm = p.osm;
        let mut gardens = Vec::new();
        let mut area_sources: Vec<(i64, &Tags, Polygon)> = Vec::new();
        for way in &osm.ways {
            let t = &way.tags;
            if t.0.is_empty() || t.has("highway") && !t.is("area", "yes") && !t.has("area:highway") {
                continue;
            }
            if let Some(p) = p.closed_polygon(&way.nodes) {
                area_sources.push((way.id, t, p));
            }
        }
        for rel in &osm.relations {
            if let Some(p) = p.relation_polygon(rel) {
                area_sources.push((-rel.id, &rel.tags, p));
            }
        }
        for (id, t, poly) in area_sources {
            if !keep(poly.bbox()) {
                continue;
            }
            if let Some(b) = t.get("building").filter(|b| *b != "no") {
                if !t.has("building:part") && !t.is("location", "underground") && !t.is("layer", "-1") {
                    let (height_m, min_height_m, height_source) =
                        building_height(t, poly.area_m2(), cfg.seed, id);
                    self.buildings.push(Building {
                        osm_id: id,
                        kind: b.to_string(),
                        polygon: poly.clone(),
                        height_m,
                        min_height_m,
                        height_source,
                        origin: Origin::Osm,
                    });
                }
            }
            if let Some((kind, height_m)) = vegetation_kind(t) {
                self.vegetation.push(VegetationArea { osm_id: id, kind, polygon: poly.clone(), height_m });
            }
            if is_water(t) {
                self.water.push(poly.clone());
            }
            if let Some((kind, class)) = paved_kind(t) {
                if !hidden_from_above(t) {
                    self.paved.push(PavedArea { osm_id: id, kind, polygon: poly.clone(), class });
                }
            }
            if t.is("landuse", "residential") {
                gardens.push(poly);
            }
        }

        gardens
    }

    /// Linear features: roads (stored in their direction of travel), tree rows, paths,
    /// rivers, canals and rail beds. Returns each road's tags and node ids, in road order.
    fn add_linear_features<'a>(
        &mut self,
        p: &Projected<'a>,
        keep: &dyn Fn(Option<[f64; 4]>) -> bool,
        cfg: &WorldConfig,
        urban: &dyn Fn(P2) -> bool,
    ) -> (Vec<&'a Tags>, Vec<Vec<i64>>) {
        let osm = p.osm;
        let mut road_tags: Vec<&Tags> = Vec::new();
        let mut road_nodes: Vec<Vec<i64>> = Vec::new();
        for way in &osm.ways {
            let t = &way.tags;
            if t.0.is_empty() {
                continue;
            }
            let line = || p.line(&way.nodes);
            if let Some((kind, link)) = t.get("highway").and_then(RoadKind::from_highway) {
                if t.is("area", "yes") {
                    continue; // painted as a paved area
                }
                let l = line();
                if l.len() < 2 || !keep(bbox(l.iter().copied())) {
                    continue;
                }
                let oneway = matches!(t.get("oneway"), Some("yes" | "true" | "1" | "-1"))
                    || (kind == RoadKind::Motorway && !t.is("oneway", "no"))
                    || t.is("junction", "roundabout");
                let mut l = l;
                let mut ids = way.nodes.clone();
                if t.is("oneway", "-1") {
                    // Store one-way roads in their direction of travel.
                    l.reverse();
                    ids.reverse();
                }
                road_nodes.push(ids);
                self.roads.push(Road {
                    osm_id: way.id,
                    kind,
                    link,
                    line: l,
                    width_m: road_width_m(t, kind, link),
                    oneway,
                    layer: t.get("layer").and_then(|v| v.trim().parse().ok()).unwrap_or(0),
                    bridge: t.get("bridge").is_some_and(|v| v != "no"),
                    tunnel: hidden_from_above(t),
                });
                road_tags.push(t);
                continue;
            }
            if t.is("natural", "tree_row") {
                let l = line();
                if !keep(bbox(l.iter().copied())) {
                    continue;
                }
                for (k, (p, _)) in draw::sample_polyline(&l, 0.0, 7.0).into_iter().enumerate() {
                    let id = (way.id as u64).wrapping_mul(1024).wrapping_add(k as u64);
                    self.trees.push(sample_tree(p, None, cfg.seed, id, way.id, Origin::Osm));
                }
                continue;
            }
            if t.has("highway") && !hidden_from_above(t) && !t.is("area", "yes") {
                let l = line();
                if l.len() < 2 || !keep(bbox(l.iter().copied())) {
                    continue;
                }
                let mid = l[l.len() / 2];
                if let Some((kind, width_m)) = path_kind(t, urban(mid)) {
                    self.paths.push(Strip { osm_id: way.id, kind, line: l, width_m, origin: Origin::Osm });
                }
                continue;
            }
            let bare = match (t.get("waterway"), t.get("railway")) {
                (Some("river"), _) => Some((StripKind::River, 15.0)),
                (Some("canal"), _) => Some((StripKind::Canal, 8.0)),
                (_, Some("rail" | "light_rail" | "narrow_gauge")) => Some((StripKind::Rail, 3.5)),
                _ => None,
            };
            if let Some((kind, default_w)) = bare {
                if hidden_from_above(t) {
                    continue;
                }
                let l = line();
                if l.len() < 2 || !keep(bbox(l.iter().copied())) {
                    continue;
                }
                let width_m = t
                    .get("width")
                    .and_then(parse_length_m)
                    .filter(|v| (0.5..=300.0).contains(v))
                    .unwrap_or(default_w);
                self.bare_strips.push(Strip { osm_id: way.id, kind, line: l, width_m, origin: Origin::Osm });
            }
        }

        (road_tags, road_nodes)
    }

    /// Trees mapped as nodes.
    fn add_node_trees(
        &mut self,
        proj: &Projected<'_>,
        keep: &dyn Fn(Option<[f64; 4]>) -> bool,
        cfg: &WorldConfig,
    ) {
        let osm = proj.osm;
        for (id, t) in &osm.tagged_nodes {
            if let Some(p) = proj.pt(*id) {
                if keep(Some([p[0], p[1], p[0], p[1]])) {
                    self.trees.push(sample_tree(p, Some(t), cfg.seed, *id as u64, *id, Origin::Osm));
                }
            }
        }
    }
}

/// Joins member ways into closed rings of node ids (first != last); open leftovers are dropped.
pub fn assemble_rings(ways: &[&[i64]]) -> Vec<Vec<i64>> {
    let mut rings = Vec::new();
    let mut open: Vec<Vec<i64>> = Vec::new();
    for w in ways {
        if w.len() < 2 {
            continue;
        }
        if w.len() >= 4 && w.first() == w.last() {
            rings.push(w[..w.len() - 1].to_vec());
        } else {
            open.push(w.to_vec());
        }
    }
    while let Some(mut chain) = open.pop() {
        loop {
            let (first, last) = (chain[0], chain[chain.len() - 1]);
            if first == last && chain.len() >= 4 {
                chain.pop();
                rings.push(chain);
                break;
            }
            let Some(i) = open.iter().position(|o| o[0] == last || o[o.len() - 1] == last) else {
                break; // cannot close (member outside the extract): drop it
            };
            let mut next = open.swap_remove(i);
            if next[0] != last {
                next.reverse();
            }
            chain.extend_from_slice(&next[1..]);
        }
    }
    rings
}

/// Rounds to millimetres (compact JSON, no false precision).
#[inline]
pub(super) fn mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

pub(super) fn intersects(b: [f64; 4], c: &Bounds, margin: f64) -> bool {
    b[2] >= c.min_e - margin
        && b[0] <= c.max_e + margin
        && b[3] >= c.min_n - margin
        && b[1] <= c.max_n + margin
}

/// The road graph over all drivable roads (tunnels included): one node per OSM node.
pub(super) fn build_graph(road_nodes: &[Vec<i64>], pt: &dyn Fn(i64) -> Option<P2>) -> RoadGraph {
    let mut g = RoadGraph::default();
    let mut index: HashMap<i64, u32> = HashMap::new();
    for (ri, ids) in road_nodes.iter().enumerate() {
        let mut prev: Option<(u32, P2)> = None;
        for &id in ids.iter() {
            let Some(p) = pt(id) else {
                prev = None;
                continue;
            };
            let n = *index.entry(id).or_insert_with(|| {
                g.nodes.push(GraphNode { osm_id: id, pos: p });
                (g.nodes.len() - 1) as u32
            });
            if let Some((pn, pp)) = prev {
                if pn != n {
                    g.edges.push(GraphEdge { from: pn, to: n, length_m: mm(dist(pp, p)), road: ri as u32 });
                }
            }
            prev = Some((n, p));
        }
    }
    g
}

/// The extract projected into the world's zone once (positions parallel to `osm.nodes`, in
/// millimetre steps), and the lines and polygons made of its nodes.
pub(super) struct Projected<'a> {
    osm: &'a OsmData,
    proj: Vec<P2>,
}

impl<'a> Projected<'a> {
    fn new(osm: &'a OsmData, crs: UtmCrs) -> Self {
        let proj = osm
            .nodes
            .iter()
            .map(|&(_, lon, lat)| {
                let (e, n) = crs.from_lon_lat(lon, lat);
                [mm(e), mm(n)]
            })
            .collect();
        Self { osm, proj }
    }

    fn pt(&self, id: i64) -> Option<P2> {
        self.osm.nodes.binary_search_by_key(&id, |n| n.0).ok().map(|i| self.proj[i])
    }

    /// The known nodes of a way, in order.
    fn line(&self, ids: &[i64]) -> Vec<P2> {
        ids.iter().filter_map(|&id| self.pt(id)).collect()
    }

    /// A ring (first != last) of at least three known nodes.
    fn ring(&self, ids: &[i64]) -> Option<Vec<P2>> {
        let mut r = self.line(ids);
        if r.len() >= 2 && r.first() == r.last() {
            r.pop();
        }
        (r.len() >= 3).then_some(r)
    }

    fn closed_polygon(&self, ids: &[i64]) -> Option<Polygon> {
        (ids.len() >= 4 && ids.first() == ids.last())
            .then(|| self.ring(ids))
            .flatten()
            .map(|r| Polygon { rings: vec![r] })
    }

    fn relation_polygon(&self, rel: &OsmRelation) -> Option<Polygon> {
        let members: Vec<&[i64]> =
            rel.ways.iter().filter_map(|(id, _)| self.osm.way(*id)).map(|w| &w.nodes[..]).collect();
        let rings: Vec<Vec<P2>> = assemble_rings(&members).iter().filter_map(|r| self.ring(r)).collect();
        (!rings.is_empty()).then_some(Polygon { rings })
    }
}

/// The extract's lon/lat extent as a box in `crs`.
fn data_bounds(ext: (f64, f64, f64, f64), crs: UtmCrs) -> Bounds {
    let (min_e, min_n, max_e, max_n) = [(ext.0, ext.1), (ext.2, ext.1), (ext.0, ext.3), (ext.2, ext.3)]
        .iter()
        .map(|&(lon, lat)| crs.from_lon_lat(lon, lat))
        .fold((f64::MAX, f64::MAX, f64::MIN, f64::MIN), |b, (e, n)| {
            (b.0.min(e), b.1.min(n), b.2.max(e), b.3.max(n))
        });
    Bounds { min_e, min_n, max_e, max_n }
}
