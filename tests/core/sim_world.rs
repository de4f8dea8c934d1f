//! The simulated world and its satellite raster: hand-built worlds with known answers, tag
//! parsing through hand-built OSM data, and the real Munich extract.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;
use indicatif::ProgressBar;
use l2rsi::geo::UtmCrs;
use l2rsi::raster::Bounds;
use l2rsi::semantics::{BUILDING, ROAD, SIDEWALK, UNKNOWN, VEGETATION};
use l2rsi::sim::draw::{dist_to_segment, P2};
use l2rsi::sim::gap::TemporalGap;
use l2rsi::sim::osm::{OsmData, OsmRelation, OsmWay, Tags};
use l2rsi::sim::satellite::{self, FlawConfig, SatelliteConfig};
use l2rsi::sim::world::{
    Building, HeightSource, Origin, Polygon, Road, RoadKind, StripKind, Tree, World, WorldConfig,
};

const E0: f64 = 690_000.0;
const N0: f64 = 5_334_000.0;

fn crs() -> UtmCrs {
    UtmCrs::from_epsg(32632).unwrap()
}

fn square_world() -> World {
    World::empty(crs(), Bounds { min_e: E0, min_n: N0, max_e: E0 + 100.0, max_n: N0 + 100.0 }, 7)
}

fn road(line: Vec<P2>, width_m: f64) -> Road {
    Road {
        osm_id: 1,
        kind: RoadKind::Residential,
        link: false,
        line,
        width_m,
        oneway: false,
        layer: 0,
        bridge: false,
        tunnel: false,
    }
}

fn hidden() -> ProgressBar {
    ProgressBar::hidden()
}

#[test]
fn road_of_known_width_paints_exactly_its_pixels() {
    let mut w = square_world();
    // Horizontal 6 m road along n = N0 + 50 and a diagonal 4 m one.
    w.roads.push(road(vec![[E0 + 10.0, N0 + 50.0], [E0 + 90.0, N0 + 50.0]], 6.0));
    let (a, b) = ([E0 + 20.0, N0 + 10.0], [E0 + 80.0, N0 + 40.0]);
    w.roads.push(road(vec![a, b], 4.0));
    let r = satellite::render_clean(&w, None, 0.5, &hidden()).unwrap();
    assert_eq!((r.width, r.height), (200, 200));
    assert_eq!(r.transform.origin_e, E0);
    assert_eq!(r.transform.origin_n, N0 + 100.0);

    // The column through e = E0 + 50 holds 12 road pixels (centres 47.25 … 52.75 m).
    let col = 100;
    let n_road = (60..140).filter(|&row| r.data[row * r.width + col] == ROAD).count(); // n in 30…70 m
    assert_eq!(n_road, 12);

    // Every pixel: road iff its centre is within half a width of one of the centrelines.
    let h = [E0 + 10.0, N0 + 50.0];
    let h2 = [E0 + 90.0, N0 + 50.0];
    for row in 0..r.height {
        for col in 0..r.width {
            let (e, n) = r.transform.pixel_centre(col as f64, row as f64);
            let p = [e, n];
            let want = dist_to_segment(p, h, h2) <= 3.0 || dist_to_segment(p, a, b) <= 2.0;
            let got = r.data[row * r.width + col] == ROAD;
            // Pixels exactly on the rim may go either way through rounding; none here are.
            assert_eq!(got, want, "pixel ({col}, {row}) at ({e}, {n})");
        }
    }
}

#[test]
fn tree_crown_hides_the_road_and_buildings_keep_courtyards() {
    let mut w = square_world();
    w.roads.push(road(vec![[E0 + 10.0, N0 + 50.0], [E0 + 90.0, N0 + 50.0]], 6.0));
    w.trees.push(Tree {
        pos: [E0 + 50.0, N0 + 50.0],
        crown_radius_m: 2.5,
        height_m: 12.0,
        trunk_radius_m: 0.2,
        osm_id: 0,
        origin: Origin::Osm,
    });
    // A building ring with a courtyard (even-odd).
    let outer =
        vec![[E0 + 10.0, N0 + 70.0], [E0 + 40.0, N0 + 70.0], [E0 + 40.0, N0 + 95.0], [E0 + 10.0, N0 + 95.0]];
    let inner =
        vec![[E0 + 20.0, N0 + 78.0], [E0 + 30.0, N0 + 78.0], [E0 + 30.0, N0 + 88.0], [E0 + 20.0, N0 + 88.0]];
    w.buildings.push(Building {
        osm_id: 5,
        kind: "yes".into(),
        polygon: Polygon { rings: vec![outer, inner] },
        height_m: 15.0,
        min_height_m: 0.0,
        height_source: HeightSource::Height,
        origin: Origin::Osm,
    });
    let r = satellite::render_clean(&w, None, 0.5, &hidden()).unwrap();
    assert_eq!(r.class_at(E0 + 50.1, N0 + 50.1), VEGETATION);
    assert_eq!(r.class_at(E0 + 50.1, N0 + 52.1), VEGETATION);
    assert_eq!(r.class_at(E0 + 55.1, N0 + 50.1), ROAD);
    assert_eq!(r.class_at(E0 + 12.0, N0 + 72.0), BUILDING);
    assert_eq!(r.class_at(E0 + 25.0, N0 + 83.0), UNKNOWN, "courtyard");
    assert_eq!(r.class_at(E0 + 50.0, N0 + 80.0), UNKNOWN);
    // Building area: 30 × 25 − 10 × 10 = 650 m² = 2600 px.
    let n_b = r.data.iter().filter(|&&v| v == BUILDING).count();
    assert_eq!(n_b, 2600);
}

/// Hand-built OSM data in local metres around (E0, N0).
struct Osm {
    data: OsmData,
    next: i64,
}

impl Osm {
    fn new() -> Self {
        Self { data: OsmData::default(), next: 1 }
    }

    fn node(&mut self, e: f64, n: f64) -> i64 {
        let (lon, lat) = crs().to_lon_lat(E0 + e, N0 + n).unwrap();
        let id = self.next;
        self.next += 1;
        self.data.nodes.push((id, lon, lat));
        id
    }

    fn way(&mut self, pts: &[(f64, f64)], closed: bool, tags: &[(&str, &str)]) -> i64 {
        let mut nodes: Vec<i64> = pts.iter().map(|&(e, n)| self.node(e, n)).collect();
        if closed {
            nodes.push(nodes[0]);
        }
        let id = self.next;
        self.next += 1;
        self.data.ways.push(OsmWay { id, nodes, tags: Tags::from_pairs(tags.iter().copied()) });
        id
    }

    fn building(&mut self, x: f64, y: f64, tags: &[(&str, &str)]) -> i64 {
        self.way(&[(x, y), (x + 12.0, y), (x + 12.0, y + 10.0), (x, y + 10.0)], true, tags)
    }

    fn build(mut self, cfg: &WorldConfig) -> World {
        // A frame of far-apart nodes fixes the extent (and the crop) to 0…300 m.
        self.way(&[(0.0, 0.0), (300.0, 300.0)], false, &[("barrier", "fence")]);
        self.data.finish();
        World::from_osm(&self.data, cfg).unwrap()
    }
}

fn cfg() -> WorldConfig {
    WorldConfig { crs: Some(crs()), ..WorldConfig::default() }
}

#[test]
fn building_heights_come_from_height_levels_or_a_seeded_draw() {
    let mut osm = Osm::new();
    let h = osm.building(10.0, 10.0, &[("building", "yes"), ("height", "12.5 m")]);
    let f = osm.building(40.0, 10.0, &[("building", "yes"), ("height", "40'")]);
    let l = osm.building(70.0, 10.0, &[("building", "apartments"), ("building:levels", "4")]);
    let lr =
        osm.building(100.0, 10.0, &[("building", "house"), ("building:levels", "2"), ("roof:levels", "1")]);
    let s = osm.building(130.0, 10.0, &[("building", "house")]);
    let g = osm.building(160.0, 10.0, &[("building", "garage")]);
    let no = osm.building(190.0, 10.0, &[("building", "no")]);
    let w = osm.build(&cfg());
    let by_id = |id: i64| w.buildings.iter().find(|b| b.osm_id == id);

    let b = by_id(h).unwrap();
    assert_eq!((b.height_m, b.height_source), (12.5, HeightSource::Height));
    assert!((by_id(f).unwrap().height_m - 12.192).abs() < 1e-9);
    let b = by_id(l).unwrap();
    assert_eq!((b.height_m, b.height_source), (12.0, HeightSource::Levels));
    assert_eq!(by_id(lr).unwrap().height_m, 9.0);
    let b = by_id(s).unwrap();
    assert_eq!(b.height_source, HeightSource::Sampled);
    assert!((3.0..=12.0).contains(&b.height_m), "house {}", b.height_m);
    assert!((2.5..=4.0).contains(&by_id(g).unwrap().height_m));
    assert!(by_id(no).is_none());
    assert!((by_id(h).unwrap().polygon.area_m2() - 120.0).abs() < 0.5);
}

#[test]
fn sampled_heights_are_deterministic_per_seed() {
    let make = |seed: u64| {
        let mut osm = Osm::new();
        for k in 0..20 {
            osm.building(
                10.0 + 14.0 * (k % 10) as f64,
                10.0 + 14.0 * (k / 10) as f64,
                &[("building", "yes")],
            );
        }
        osm.build(&WorldConfig { seed, ..cfg() }).buildings.iter().map(|b| b.height_m).collect::<Vec<_>>()
    };
    assert_eq!(make(3), make(3));
    assert_ne!(make(3), make(4));
}

#[test]
fn roads_widths_sidewalks_and_graph_from_tags() {
    let mut osm = Osm::new();
    let a = osm.way(
        &[(20.0, 150.0), (150.0, 150.0)],
        false,
        &[("highway", "residential"), ("width", "6"), ("sidewalk", "both")],
    );
    // Shares its last node with the next road → a junction in the graph.
    let last = *osm.data.ways.last().unwrap().nodes.last().unwrap();
    let n1 = osm.node(280.0, 150.0);
    let bid = osm.next;
    osm.next += 1;
    osm.data.ways.push(OsmWay {
        id: bid,
        nodes: vec![last, n1],
        tags: Tags::from_pairs([("highway", "primary"), ("lanes", "3"), ("sidewalk", "no")]),
    });
    let c = osm.way(&[(20.0, 50.0), (150.0, 50.0)], false, &[("highway", "service")]);
    let t = osm.way(&[(20.0, 250.0), (150.0, 250.0)], false, &[("highway", "track")]);
    let fw =
        osm.way(&[(20.0, 100.0), (150.0, 100.0)], false, &[("highway", "footway"), ("footway", "sidewalk")]);
    let w = osm.build(&WorldConfig { synthetic_sidewalks: false, street_tree_share: 0.0, ..cfg() });

    let ra = w.roads.iter().find(|r| r.osm_id == a).unwrap();
    assert_eq!(ra.width_m, 6.0);
    assert_eq!(w.roads.iter().find(|r| r.osm_id == bid).unwrap().width_m, 3.0 * 3.25);
    assert_eq!(
        w.roads.iter().find(|r| r.osm_id == c).unwrap().width_m,
        RoadKind::Service.default_width_m(false)
    );
    assert!(w.roads.iter().all(|r| r.osm_id != t), "tracks are not roads");
    assert!(w.paths.iter().any(|p| p.osm_id == fw && p.kind == StripKind::Sidewalk));

    // sidewalk=both: two 2 m bands centred 4 m either side of the centreline.
    let sw: Vec<_> = w.paths.iter().filter(|p| p.osm_id == a).collect();
    assert_eq!(sw.len(), 2);
    let mut offsets: Vec<f64> = sw.iter().map(|s| s.line[0][1] - (N0 + 150.0)).collect();
    offsets.sort_by(f64::total_cmp);
    assert!((offsets[0] + 4.0).abs() < 1e-6 && (offsets[1] - 4.0).abs() < 1e-6, "{offsets:?}");
    assert!(sw.iter().all(|s| s.width_m == 2.0));

    // Graph: 3 roads, 2 + 1 + 1 segments, the junction node has degree 2.
    assert_eq!(w.graph.edges.len(), 3);
    assert_eq!(w.graph.nodes.len(), 5);
    let deg = w.graph.degrees();
    let j = w.graph.nodes.iter().position(|n| n.osm_id == last).unwrap();
    assert_eq!(deg[j], 2);
    assert!((w.graph.total_length_m() - (130.0 + 130.0 + 130.0)).abs() < 0.5);

    // Rendered: sidewalk just outside the road's kerb, road inside.
    let r = satellite::render_clean(&w, None, 0.5, &hidden()).unwrap();
    assert_eq!(r.class_at(E0 + 80.1, N0 + 150.1), ROAD);
    assert_eq!(r.class_at(E0 + 80.1, N0 + 153.9), SIDEWALK);
    assert_eq!(r.class_at(E0 + 80.1, N0 + 146.1), SIDEWALK);
    assert_eq!(r.class_at(E0 + 80.1, N0 + 156.1), UNKNOWN);
}

#[test]
fn multipolygons_trees_and_areas_from_tags() {
    let mut osm = Osm::new();
    // A park as a multipolygon of two open outer ways and a closed inner pond.
    let p = [osm.node(10.0, 10.0), osm.node(110.0, 10.0), osm.node(110.0, 90.0), osm.node(10.0, 90.0)];
    let w1 = osm.next;
    osm.next += 1;
    osm.data.ways.push(OsmWay { id: w1, nodes: vec![p[0], p[1], p[2]], tags: Tags::default() });
    let w2 = osm.next;
    osm.next += 1;
    osm.data.ways.push(OsmWay { id: w2, nodes: vec![p[0], p[3], p[2]], tags: Tags::default() });
    let pond = osm.way(&[(40.0, 40.0), (60.0, 40.0), (60.0, 60.0), (40.0, 60.0)], true, &[]);
    osm.data.relations.push(OsmRelation {
        id: 900,
        ways: vec![(w1, "outer".into()), (w2, "outer".into()), (pond, "inner".into())],
        tags: Tags::from_pairs([("type", "multipolygon"), ("leisure", "park")]),
    });
    // A mapped tree with a crown diameter, and a tree row.
    let t = osm.node(200.0, 200.0);
    osm.data
        .tagged_nodes
        .push((t, Tags::from_pairs([("natural", "tree"), ("diameter_crown", "8"), ("height", "20")])));
    osm.way(&[(150.0, 150.0), (220.0, 150.0)], false, &[("natural", "tree_row")]);
    osm.way(&[(150.0, 20.0), (250.0, 20.0), (250.0, 80.0), (150.0, 80.0)], true, &[("amenity", "parking")]);
    let w = osm.build(&cfg());

    let park = w.vegetation.iter().find(|v| v.osm_id == -900).unwrap();
    assert_eq!(park.kind, "park");
    assert_eq!(park.polygon.rings.len(), 2);
    assert!((park.polygon.area_m2() - (8000.0 - 400.0)).abs() < 2.0);
    let tree = w.trees.iter().find(|tr| tr.osm_id == t).unwrap();
    assert_eq!((tree.crown_radius_m, tree.height_m), (4.0, 20.0));
    // One mapped tree plus a row of 70 m at 7 m spacing (10 or 11 depending on mm rounding).
    assert!((11..=12).contains(&w.trees.iter().filter(|t| t.origin == Origin::Osm).count()));
    assert_eq!(w.paved.len(), 1);

    let r = satellite::render_clean(&w, None, 0.5, &hidden()).unwrap();
    assert_eq!(r.class_at(E0 + 20.0, N0 + 20.0), VEGETATION);
    assert_eq!(r.class_at(E0 + 50.0, N0 + 50.0), UNKNOWN, "inner ring");
    assert_eq!(r.class_at(E0 + 200.0, N0 + 50.0), ROAD, "parking is road (SPEC §1)");
    assert_eq!(r.class_at(E0 + 203.0, N0 + 200.0), VEGETATION);
}

#[test]
fn flaws_are_seeded_moderate_and_keep_class_shares() {
    let mut osm = Osm::new();
    for k in 0..12 {
        osm.building(10.0 + 24.0 * (k % 6) as f64, 20.0 + 30.0 * (k / 6) as f64, &[("building", "yes")]);
    }
    osm.way(&[(0.0, 120.0), (300.0, 120.0)], false, &[("highway", "secondary")]);
    osm.way(&[(0.0, 160.0), (300.0, 160.0), (300.0, 300.0), (0.0, 300.0)], true, &[("landuse", "grass")]);
    let w = osm.build(&cfg());
    let clean = satellite::render_clean(&w, None, 0.5, &hidden()).unwrap();
    let render = |seed| {
        let c = SatelliteConfig { pixel_m: 0.5, seed, flaws: FlawConfig::default() };
        satellite::render(&w, None, &c, &hidden()).unwrap()
    };
    let (a, b, c) = (render(1), render(1), render(2));
    assert_eq!(a.data, b.data, "same seed, same raster");
    assert_ne!(a.data, c.data);
    let changed = a.data.iter().zip(&clean.data).filter(|(x, y)| x != y).count() as f64 / a.data.len() as f64;
    assert!((0.003..0.08).contains(&changed), "changed share {changed}");
    let (sa, sc) = (satellite::class_shares(&a), satellite::class_shares(&clean));
    for k in 0..5 {
        assert!((sa[k] - sc[k]).abs() < 0.02, "class {k}: {} vs {}", sa[k], sc[k]);
    }
}

#[test]
fn temporal_gap_removes_and_adds_deterministically() {
    let mut osm = Osm::new();
    for k in 0..100 {
        osm.building(5.0 + 29.0 * (k % 10) as f64, 5.0 + 29.0 * (k / 10) as f64, &[("building", "house")]);
    }
    let w = osm.build(&WorldConfig { street_tree_share: 0.0, ..cfg() });
    assert_eq!(w.buildings.len(), 100);
    let gap = TemporalGap {
        buildings_removed: 0.2,
        buildings_added: 0.1,
        trees_removed: 0.0,
        trees_added: 0.0,
        ..TemporalGap::none()
    };
    let d1 = gap.apply(&w, 5);
    let d2 = gap.apply(&w, 5);
    assert_eq!(d1, d2);
    let kept = d1.buildings.iter().filter(|b| b.origin == Origin::Osm).count();
    let added = d1.buildings.iter().filter(|b| b.origin == Origin::GapAdded).count();
    assert!((65..=92).contains(&kept), "kept {kept}");
    assert!((1..=10).contains(&added), "added {added}");
    assert_eq!(TemporalGap::none().apply(&w, 5), w);
}

/// The road part of the gap: on a 1 km square with 200 short ways, severity 1 leaves about 5 %
/// of the ways off the map, draws about 6 % shifted by at most 4 m and adds about 4 % copies;
/// severity 0 changes nothing and the drive side keeps every road.
#[test]
fn temporal_gap_changes_roads_on_the_map_side() {
    let mut w =
        World::empty(crs(), Bounds { min_e: E0, min_n: N0, max_e: E0 + 1000.0, max_n: N0 + 1000.0 }, 7);
    for k in 0..200 {
        let (e, n) = (E0 + 100.0 + 40.0 * (k % 20) as f64, N0 + 100.0 + 40.0 * (k / 20) as f64);
        let mut r = road(vec![[e, n], [e + 30.0, n]], 6.0);
        r.osm_id = k as i64 + 1;
        w.roads.push(r);
    }
    let gap = TemporalGap::with_severity(1.0);
    gap.validate().unwrap();
    let map = gap.map_roads(w.clone(), 3);
    assert_eq!(map, gap.map_roads(w.clone(), 3), "deterministic");
    let by_id: std::collections::HashMap<i64, &Road> = map.roads.iter().map(|r| (r.osm_id, r)).collect();
    let (mut missing, mut moved) = (0, 0);
    for r in &w.roads {
        match by_id.get(&r.osm_id) {
            None => missing += 1,
            Some(m) if m.line != r.line => {
                moved += 1;
                let d = (m.line[0][0] - r.line[0][0]).hypot(m.line[0][1] - r.line[0][1]);
                assert!(d > 0.0 && d <= 4.0 + 1e-9, "a re-aligned way moves at most 4 m, got {d}");
                assert!((m.line[0][0] - r.line[0][0]).abs() < 1e-9, "perpendicular to an east-west way");
            }
            Some(_) => {}
        }
    }
    let copies = map.roads.iter().filter(|r| r.osm_id < 0).count();
    assert!((3..=20).contains(&missing), "{missing} ways built after the map");
    assert!((4..=24).contains(&moved), "{moved} ways re-aligned");
    assert_eq!(copies, 8, "4 % of 200 ways removed since the map are still drawn");
    assert_eq!(gap.apply(&w, 3).roads, w.roads, "the drive keeps its roads");
    assert_eq!(TemporalGap::with_severity(0.0).map_roads(w.clone(), 3), w);
    assert_eq!(TemporalGap::default().map_roads(w.clone(), 3), w, "the default gap leaves roads alone");
    let twice = TemporalGap::with_severity(2.0);
    assert!((twice.roads_added - 0.10).abs() < 1e-12 && (twice.buildings_removed - 0.06).abs() < 1e-12);
    assert!(TemporalGap { roads_added: 1.5, ..TemporalGap::none() }.validate().is_err());
}

#[test]
fn geotiff_round_trip_of_a_rendered_world() {
    let mut w = square_world();
    w.roads.push(road(vec![[E0 + 10.0, N0 + 50.0], [E0 + 90.0, N0 + 50.0]], 6.0));
    let r = satellite::render(&w, None, &SatelliteConfig::default(), &hidden()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("sat.tif");
    l2rsi::raster::geotiff::write(&r, &p).unwrap();
    let back = l2rsi::raster::geotiff::read(&p).unwrap();
    assert_eq!(back.data, r.data);
    assert_eq!(back.transform, r.transform);
    assert_eq!(back.crs, r.crs);
    let json = dir.path().join("w.json");
    w.save_json(&json).unwrap();
    assert_eq!(World::load_json(&json).unwrap(), w);
}

#[test]
fn munich_extract_gives_plausible_world_and_shares() {
    let path = common::shared_data("osm/munchen-2020.osm.pbf");
    if !path.exists() {
        assert!(
            std::env::var("L2RSI_TEST_DATA").as_deref() != Ok("require"),
            "L2RSI_TEST_DATA=require but the shared data is missing"
        );
        eprintln!("SKIPPED munich_extract_gives_plausible_world_and_shares: {} is missing", path.display());
        return;
    }
    let data = OsmData::read_pbf(&path, |_| {}).unwrap();
    let w = World::from_osm(&data, &WorldConfig::default()).unwrap();
    assert_eq!(w.crs.epsg(), 32632);
    let area_km2 = (w.bounds.max_e - w.bounds.min_e) * (w.bounds.max_n - w.bounds.min_n) / 1e6;
    assert!((1.0..6.0).contains(&area_km2), "extent {area_km2} km²");
    let s = w.stats();
    assert!(s.buildings > 1500, "{s:?}");
    assert!(s.roads > 300 && s.road_km > 25.0, "{s:?}");
    assert!(s.trees_osm > 300 && s.trees_synthetic > 100, "{s:?}");
    assert!(s.graph_nodes > 1000 && s.graph_edges > 1000, "{s:?}");
    assert!(s.buildings_levels > 100, "{s:?}");

    let r = satellite::render(&w, None, &SatelliteConfig::default(), &hidden()).unwrap();
    let sh = satellite::class_shares(&r);
    eprintln!("Munich shares (unknown, road, sidewalk, vegetation, building): {sh:?}");
    assert!((0.05..0.35).contains(&sh[0]), "unknown {sh:?}");
    assert!((0.05..0.25).contains(&sh[1]), "road {sh:?}");
    assert!((0.04..0.25).contains(&sh[2]), "sidewalk {sh:?}");
    assert!((0.08..0.35).contains(&sh[3]), "vegetation {sh:?}");
    assert!((0.25..0.60).contains(&sh[4]), "building {sh:?}");
}
