//! Drive simulation on small hand-built worlds with known answers.

use super::labels::LabelNoise;
use super::route::{LineGraph, RouteLimits, RouteMode, Trajectory, MAX_TURN_DEG};
use super::scene::{kitti, Scene, SceneConfig};
use super::simulate::{
    cast_scan, simulate, DriveConfig, OdomNoise, RayTable, Sensor, SensorPreset, SensorRandomisation,
};
use crate::draw::{dist_to_segment, P2};
use crate::world::{
    Building, GraphEdge, GraphNode, HeightSource, Origin, Polygon, Road, RoadKind, Tree, World,
};
use l2rsi_core::drive::{DriveManifest, Pose2};
use l2rsi_core::geo::UtmCrs;
use l2rsi_core::lidar::{bev_from_points, BevParams, LabelLut, PointCloud};
use l2rsi_core::raster::Bounds;
use l2rsi_core::semantics::{BUILDING, ROAD, UNKNOWN, VEGETATION};

const E0: f64 = 690_000.0;
const N0: f64 = 5_334_000.0;

fn world(size: f64) -> World {
    let crs = UtmCrs::from_epsg(32632).unwrap();
    World::empty(crs, Bounds { min_e: E0 - size, min_n: N0 - size, max_e: E0 + size, max_n: N0 + size }, 7)
}

/// Adds a road and its graph segments (nodes shared by position).
fn add_road(w: &mut World, line: Vec<P2>, width_m: f64, oneway: bool) {
    let ri = w.roads.len() as u32;
    let mut ids = Vec::new();
    for p in &line {
        let id = match w
            .graph
            .nodes
            .iter()
            .position(|n| (n.pos[0] - p[0]).abs() < 1e-6 && (n.pos[1] - p[1]).abs() < 1e-6)
        {
            Some(i) => i as u32,
            None => {
                w.graph.nodes.push(GraphNode { osm_id: w.graph.nodes.len() as i64, pos: *p });
                (w.graph.nodes.len() - 1) as u32
            }
        };
        ids.push(id);
    }
    for k in 1..ids.len() {
        let (a, b) = (line[k - 1], line[k]);
        w.graph.edges.push(GraphEdge {
            from: ids[k - 1],
            to: ids[k],
            length_m: (b[0] - a[0]).hypot(b[1] - a[1]),
            road: ri,
        });
    }
    w.roads.push(Road {
        osm_id: ri as i64 + 1,
        kind: RoadKind::Primary,
        link: false,
        line,
        width_m,
        oneway,
        layer: 0,
        bridge: false,
        tunnel: false,
    });
}

fn rect(e0: f64, n0: f64, e1: f64, n1: f64) -> Polygon {
    Polygon { rings: vec![vec![[e0, n0], [e1, n0], [e1, n1], [e0, n1]]] }
}

fn building(poly: Polygon, h: f64) -> Building {
    Building {
        osm_id: 9,
        kind: "yes".into(),
        polygon: poly,
        height_m: h,
        min_height_m: 0.0,
        height_source: HeightSource::Height,
        origin: Origin::Osm,
    }
}

fn tree(pos: P2, r: f64, h: f64) -> Tree {
    Tree { pos, crown_radius_m: r, height_m: h, trunk_radius_m: 0.3, osm_id: 1, origin: Origin::Osm }
}

/// A street grid: `n × n` blocks of `block` metres, two-way, 8 m wide, centred on (E0, N0).
fn grid_world(n: usize, block: f64) -> World {
    let half = n as f64 * block / 2.0;
    let mut w = world(half + 200.0);
    for i in 0..=n {
        let c = -half + i as f64 * block;
        let xs: Vec<P2> = (0..=n).map(|j| [E0 - half + j as f64 * block, N0 + c]).collect();
        let ys: Vec<P2> = (0..=n).map(|j| [E0 + c, N0 - half + j as f64 * block]).collect();
        add_road(&mut w, xs, 8.0, false);
        add_road(&mut w, ys, 8.0, false);
    }
    w
}

fn exact_sensor(p: SensorPreset) -> Sensor {
    Sensor { range_noise_m: 0.0, azimuth_steps: 2048, ..Sensor::preset(p) }
}

fn perfect() -> LabelNoise {
    LabelNoise { accuracy: 1.0, ..LabelNoise::default() }
}

fn no_cars() -> SceneConfig {
    SceneConfig {
        parked_cars_per_km: 0.0,
        moving_cars_per_km: 0.0,
        crown_porosity: 0.0,
        ..SceneConfig::default()
    }
}

/// One scan from `pose` as a cloud in base_link.
fn scan_cloud(w: &World, pose: Pose2, sensor: &Sensor, labels: &LabelNoise) -> PointCloud {
    let path: Vec<P2> = (-20..=20).map(|k| [pose.x + k as f64, pose.y]).collect();
    let scene = Scene::build(w, &path, &no_cars()).unwrap();
    let table = RayTable::new(sensor, labels);
    let mut sc = scene.scratch();
    let s = cast_scan(&scene, &table, pose, 3, 0, &mut sc);
    PointCloud { xyz: s.xyz, labels: s.labels }
}

fn bev(cloud: &PointCloud, yaw: f64, px: usize) -> l2rsi_core::bev::SemanticImage {
    bev_from_points(
        cloud,
        yaw,
        &LabelLut::default(),
        &BevParams { submap_m: 60.0, input_px: px, ..BevParams::default() },
    )
    .unwrap()
    .0
}

/// BEV cell (col, row) of an ENU offset from the centre (60 m square).
fn cell(de: f64, dn: f64, px: usize) -> (usize, usize) {
    let c = 60.0 / px as f64;
    (((de + 30.0) / c).floor() as usize, ((30.0 - dn) / c).floor() as usize)
}

#[test]
fn wall_at_known_distance_and_occlusion_behind_it() {
    let mut w = world(400.0);
    add_road(&mut w, vec![[E0 - 300.0, N0], [E0 + 300.0, N0]], 8.0, false);
    // A 10 m tall block whose south wall is 10.25 m north of the sensor.
    w.buildings.push(building(rect(E0 - 20.0, N0 + 10.25, E0 + 20.0, N0 + 30.0), 10.0));
    // A tree hidden behind it and a control tree in the open at the same distance.
    w.trees.push(tree([E0, N0 + 36.0], 2.0, 6.0));
    w.trees.push(tree([E0, N0 - 20.0], 2.0, 6.0));
    let pose = Pose2 { x: E0, y: N0, yaw: 0.0 };
    let cloud = scan_cloud(&w, pose, &exact_sensor(SensorPreset::Os1_64), &perfect());
    let img = bev(&cloud, 0.0, 120);
    let at = |de: f64, dn: f64| {
        let (c, r) = cell(de, dn, 120);
        img.data[r * 120 + c]
    };
    for de in [-15.0, -7.3, 0.2, 4.9, 14.6] {
        assert_eq!(at(de, 10.4), BUILDING, "wall cell at e {de}");
        assert_ne!(at(de, 9.9), BUILDING, "just in front of the wall at e {de}");
        if de.abs() > 5.0 {
            // (Inside 4.3 m the lowest beam, at −22.5°, does not reach the ground.)
            assert_eq!(at(de, -3.5), ROAD, "road at e {de}");
        }
        // Inside the block (roof above the sensor, never seen) and behind it: nothing.
        for dn in [12.0, 20.0, 29.0] {
            assert_eq!(at(de, dn), UNKNOWN, "inside the building at e {de} n {dn}");
        }
    }
    // The wall is hit exactly at its plane.
    let wall: Vec<f32> = cloud
        .xyz
        .iter()
        .zip(&cloud.labels)
        .filter(|(_, &l)| l == kitti::BUILDING)
        .map(|(p, _)| p[1])
        .filter(|y| *y > 5.0 && *y < 12.0)
        .collect();
    assert!(wall.len() > 100);
    assert!(wall.iter().all(|y| (y - 10.25).abs() < 1e-3), "wall points off the plane");
    // Occlusion: the hidden tree is invisible, the control tree is seen.
    let around = |e: f64, n: f64| -> Vec<u8> {
        (-6..=6)
            .flat_map(|i| (-6..=6).map(move |j| (e + 0.5 * i as f64, n + 0.5 * j as f64)))
            .map(|(a, b)| at(a, b))
            .collect()
    };
    assert!(around(0.0, 36.0).iter().all(|&c| c == UNKNOWN), "the hidden tree is seen");
    assert!(around(0.0, -20.0).contains(&VEGETATION), "the tree in the open is not seen");
    // Any point with |x| < 15 m beyond the wall plane would have been seen through the wall.
    assert!(cloud.xyz.iter().all(|p| p[0].abs() >= 15.0 || p[1] < 10.26), "a point behind the building");
}

/// Every preset (OS1-64, HDL-64E, VLP-32C, OS1-128) is a valid sensor whose beams span its
/// field of view, and each sees a wall 10.25 m ahead exactly at its plane.
#[test]
fn every_sensor_preset_sees_the_wall_in_front_of_it() {
    let mut w = world(400.0);
    add_road(&mut w, vec![[E0 - 300.0, N0], [E0 + 300.0, N0]], 8.0, false);
    w.buildings.push(building(rect(E0 - 20.0, N0 + 10.25, E0 + 20.0, N0 + 30.0), 10.0));
    let pose = Pose2 { x: E0, y: N0, yaw: 0.0 };
    let mut points = Vec::new();
    for p in SensorPreset::ALL {
        let s = exact_sensor(p);
        s.validate().unwrap();
        let el = s.elevations();
        assert_eq!(el.len(), s.beams, "{p:?}");
        assert!((el[0] - s.vfov_up_deg.to_radians()).abs() < 1e-12, "{p:?}");
        assert!((el[s.beams - 1] + s.vfov_down_deg.to_radians()).abs() < 1e-12, "{p:?}");
        let cloud = scan_cloud(&w, pose, &s, &perfect());
        let img = bev(&cloud, 0.0, 120);
        let (c, r) = cell(0.2, 10.4, 120);
        assert_eq!(img.data[r * 120 + c], BUILDING, "{p:?}: the wall");
        let wall = cloud.xyz.iter().zip(&cloud.labels).filter(|(q, &l)| l == kitti::BUILDING && q[1] < 12.0);
        assert!(wall.clone().count() > 20, "{p:?}");
        assert!(
            wall.into_iter().all(|(q, _)| (q[1] - 10.25).abs() < 1e-3),
            "{p:?}: wall points off the plane"
        );
        points.push((p, cloud.len()));
    }
    // More beams, more points: the 128-beam sensor returns more than the 64-beam one of the
    // same field of view.
    let n = |p: SensorPreset| points.iter().find(|(q, _)| *q == p).map(|(_, n)| *n).unwrap_or(0);
    assert!(n(SensorPreset::Os1_128) > n(SensorPreset::Os1_64) * 3 / 2, "{points:?}");
}

#[test]
fn crown_over_road_is_road_for_lidar_and_vegetation_from_above() {
    let mut w = world(400.0);
    add_road(&mut w, vec![[E0 - 300.0, N0], [E0 + 300.0, N0]], 8.0, false);
    // Trunk beside the road, crown (r 4 m, bottom at 4 m) over the carriageway.
    let t = [E0 + 15.0, N0 + 6.0];
    w.trees.push(tree(t, 4.0, 12.0));
    let pose = Pose2 { x: E0, y: N0 - 2.0, yaw: 0.0 };
    let cloud = scan_cloud(&w, pose, &exact_sensor(SensorPreset::Hdl64e), &perfect());
    let img = bev(&cloud, 0.0, 120);
    let sat = crate::satellite::render_clean(&w, None, 0.25, &indicatif::ProgressBar::hidden()).unwrap();
    let (e, n) = (E0 + 15.0, N0 + 3.0);
    assert_eq!(sat.class_at(e, n), VEGETATION, "the satellite sees the crown");
    let (c, r) = cell(e - pose.x, n - pose.y, 120);
    assert_eq!(img.data[r * 120 + c], ROAD, "the LiDAR sees the road under the crown");
    // The trunk itself is seen (vegetation class in the BEV).
    let (c, r) = cell(t[0] - pose.x, t[1] - pose.y, 120);
    assert_eq!(img.data[r * 120 + c], VEGETATION);
}

#[test]
fn truth_pose_georeferences_points_to_the_centimetre() {
    let mut w = world(400.0);
    add_road(&mut w, vec![[E0 - 300.0, N0], [E0 + 300.0, N0]], 8.0, false);
    let t = [E0 + 7.3, N0 + 12.6];
    w.trees.push(Tree { trunk_radius_m: 0.2, ..tree(t, 1.5, 14.0) });
    let pose = Pose2 { x: E0 + 0.4, y: N0 - 0.2, yaw: 0.7 };
    let cloud = scan_cloud(&w, pose, &exact_sensor(SensorPreset::Os1_64), &perfect());
    let (s, c) = pose.yaw.sin_cos();
    let trunk: Vec<P2> = cloud
        .xyz
        .iter()
        .zip(&cloud.labels)
        .filter(|(_, &l)| l == kitti::TRUNK)
        .map(|(p, _)| {
            let (x, y) = (p[0] as f64, p[1] as f64);
            [pose.x + x * c - y * s, pose.y + x * s + y * c]
        })
        .collect();
    assert!(trunk.len() > 10);
    for p in &trunk {
        let d = (p[0] - t[0]).hypot(p[1] - t[1]);
        assert!((d - 0.2).abs() < 0.01, "trunk point {d} m from the axis");
    }
    // The BEV pixel of the trunk (SPEC §3 geometry) is the pixel of its UTM position.
    let img = bev(&cloud, pose.yaw, 240);
    let (col, row) = cell(t[0] - pose.x, t[1] - pose.y, 240);
    let near: Vec<u8> = (row - 1..=row + 1)
        .flat_map(|r| (col - 1..=col + 1).map(move |c| (r, c)))
        .map(|(r, c)| img.data[r * 240 + c])
        .collect();
    assert!(near.contains(&VEGETATION), "{near:?}");
    let sat = crate::satellite::render_clean(&w, None, 0.25, &indicatif::ProgressBar::hidden()).unwrap();
    let cut = l2rsi_core::submap::cut_submap(&sat, pose.x, pose.y, 60.0, 240);
    assert_eq!(cut.data[row * 240 + col], VEGETATION);
}

#[test]
fn routes_stay_on_roads_without_u_turns() {
    let mut w = grid_world(4, 120.0);
    // A dead-end spur: a route must never enter it (it would need a U-turn).
    add_road(&mut w, vec![[E0 + 0.0, N0 + 240.0], [E0 + 0.0, N0 + 320.0]], 6.0, false);
    let lg = LineGraph::build(&w, &RouteLimits::default()).unwrap();
    for mode in [RouteMode::RandomWalk, RouteMode::ShortestPaths] {
        let states = lg.route(mode, 3000.0, 5).unwrap();
        for p in states.windows(2) {
            let (a, b) = (p[0] as usize, p[1] as usize);
            assert_eq!(lg.to[a], lg.from[b], "states connect");
            assert_ne!(lg.to[b], lg.from[a], "U-turn");
            let h = |s: usize| {
                let (f, t) = (w.graph.nodes[lg.from[s] as usize].pos, w.graph.nodes[lg.to[s] as usize].pos);
                (t[1] - f[1]).atan2(t[0] - f[0])
            };
            let mut d = (h(b) - h(a)).abs() % std::f64::consts::TAU;
            if d > std::f64::consts::PI {
                d = std::f64::consts::TAU - d;
            }
            assert!(d <= MAX_TURN_DEG.to_radians() + 1e-9);
            assert!(w.graph.nodes[lg.to[b] as usize].pos[1] < N0 + 241.0, "entered the dead end");
        }
        let traj = Trajectory::from_states(&w, &lg, &states);
        assert!(traj.length_m() > 2900.0);
        let (g, segs) = w.road_segment_grid();
        for k in 0..(traj.length_m() as usize) {
            let (p, _) = traj.pose_at(k as f64);
            let on = g.any_near(p, 10.0, |i| {
                let (a, b, half, _) = segs[i as usize];
                dist_to_segment(p, a, b) <= half
            });
            assert!(on, "{mode:?}: trajectory leaves the road at {p:?}");
        }
        // Corners are rounded: the heading never swings by 72° or more within 2 m.
        for k in 0..(traj.length_m() as usize - 2) {
            let (_, y0) = traj.pose_at(k as f64);
            let (_, y1) = traj.pose_at(k as f64 + 2.0);
            assert!((y1 - y0).cos() > 0.3, "turn sharper than 72° within 2 m at {k} m");
        }
    }
}

#[test]
fn bbox_and_exclusions_are_respected() {
    let w = grid_world(8, 100.0);
    let excl: Vec<P2> = (0..10).map(|i| [E0 - 400.0 + i as f64 * 20.0, N0 - 400.0]).collect();
    let limits = RouteLimits { bbox: None, exclude: excl.clone(), exclude_radius_m: 200.0 };
    let lg = LineGraph::build(&w, &limits).unwrap();
    let states = lg.route(RouteMode::RandomWalk, 4000.0, 2).unwrap();
    let traj = Trajectory::from_states(&w, &lg, &states);
    for p in &traj.pts {
        for q in &excl {
            assert!((p[0] - q[0]).hypot(p[1] - q[1]) >= 200.0, "route {p:?} within 200 m of {q:?}");
        }
    }
    let bbox = Bounds { min_e: E0 - 200.0, min_n: N0 - 200.0, max_e: E0 + 300.0, max_n: N0 + 100.0 };
    let lg = LineGraph::build(&w, &RouteLimits { bbox: Some(bbox), ..RouteLimits::default() }).unwrap();
    let traj = Trajectory::from_states(&w, &lg, &lg.route(RouteMode::ShortestPaths, 3000.0, 4).unwrap());
    for p in &traj.pts {
        assert!(
            p[0] >= bbox.min_e - 2.0
                && p[0] <= bbox.max_e + 2.0
                && p[1] >= bbox.min_n - 2.0
                && p[1] <= bbox.max_n + 2.0
        );
    }
}

fn block_world() -> World {
    let mut w = grid_world(3, 100.0);
    for i in 0..3 {
        for j in 0..3 {
            let (e, n) = (E0 - 150.0 + i as f64 * 100.0, N0 - 150.0 + j as f64 * 100.0);
            w.buildings.push(building(rect(e + 12.0, n + 12.0, e + 60.0, n + 88.0), 12.0 + 3.0 * i as f64));
            w.trees.push(tree([e + 80.0, n + 30.0], 3.0, 10.0));
            w.vegetation.push(crate::world::VegetationArea {
                osm_id: 1,
                kind: "grass".into(),
                polygon: rect(e + 62.0, n + 10.0, e + 90.0, n + 90.0),
                height_m: 0.1,
            });
        }
    }
    w
}

fn small_cfg(seed: u64) -> DriveConfig {
    DriveConfig {
        seed,
        length_m: 120.0,
        sensor: Sensor { azimuth_steps: 256, beams: 32, ..Sensor::preset(SensorPreset::Os1_64) },
        threads: 2,
        ..DriveConfig::default()
    }
}

#[test]
fn drives_are_deterministic_and_well_formed() {
    let w = block_world();
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (m1, r1) = simulate(&w, &small_cfg(4), &RouteLimits::default(), d1.path(), |_, _| {}).unwrap();
    let (m2, _) = simulate(&w, &small_cfg(4), &RouteLimits::default(), d2.path(), |_, _| {}).unwrap();
    assert_eq!(m1, m2);
    assert_eq!(m1.queries.len(), 25, "a query every 5 m over 120 m");
    for q in &m1.queries {
        let a = std::fs::read(d1.path().join(&q.cloud)).unwrap();
        assert_eq!(a, std::fs::read(d2.path().join(&q.cloud)).unwrap());
        assert_eq!(a.len(), 16 * q.points);
        assert!(q.points > 1000);
        assert!((q.mag_yaw - q.truth.yaw).sin().abs() <= 10f64.to_radians().sin() + 1e-9);
    }
    let (m, _) = DriveManifest::load(d1.path()).unwrap();
    assert_eq!(m, m1);
    assert!((m.queries[1].distance_m - 5.0).abs() < 1e-9);
    assert!((r1.label_accuracy - 0.88).abs() < 0.02, "label accuracy {}", r1.label_accuracy);
    let (m3, _) = simulate(&w, &small_cfg(5), &RouteLimits::default(), d2.path(), |_, _| {}).unwrap();
    assert_ne!(m3.queries[0].truth, m1.queries[0].truth);
}

#[test]
fn submaps_are_georeferenced_by_the_truth_pose() {
    // No odometry drift, no range noise, perfect labels: every building point of every
    // submap, placed with the query's truth pose, lies on a wall.
    let w = block_world();
    let mut cfg = small_cfg(8);
    cfg.odom = OdomNoise {
        trans_sigma: 0.0,
        yaw_sigma_deg_per_sqrt_m: 0.0,
        scale_bias: 0.0,
        yaw_bias_deg_per_m: 0.0,
    };
    cfg.sensor.range_noise_m = 0.0;
    cfg.labels = perfect();
    cfg.voxel_m = 0.0;
    let d = tempfile::tempdir().unwrap();
    let (m, _) = simulate(&w, &cfg, &RouteLimits::default(), d.path(), |_, _| {}).unwrap();
    let walls: Vec<(P2, P2)> = w
        .buildings
        .iter()
        .flat_map(|b| {
            let r = &b.polygon.rings[0];
            (0..r.len()).map(move |i| (r[i], r[(i + 1) % r.len()]))
        })
        .collect();
    let mut checked = 0;
    for q in m.queries.iter().step_by(6) {
        let bin = std::fs::read(d.path().join(&q.cloud)).unwrap();
        let lab = std::fs::read(d.path().join(&q.labels)).unwrap();
        let c = l2rsi_core::lidar::parse_kitti(&bin, &lab, &Default::default()).unwrap().cloud;
        let (s, co) = q.truth.yaw.sin_cos();
        for (p, &l) in c.xyz.iter().zip(&c.labels) {
            if l != kitti::BUILDING {
                continue;
            }
            let (x, y) = (p[0] as f64, p[1] as f64);
            let e = [q.truth.x + x * co - y * s, q.truth.y + x * s + y * co];
            let d = walls.iter().map(|(a, b)| dist_to_segment(e, *a, *b)).fold(f64::MAX, f64::min);
            assert!(d < 0.01, "building point {d} m off the walls");
            checked += 1;
        }
    }
    assert!(checked > 1000, "{checked}");
}

#[test]
fn label_noise_hits_its_target_and_concentrates_on_boundaries() {
    let w = block_world();
    let sensor = Sensor { azimuth_steps: 1024, ..Sensor::preset(SensorPreset::Os1_64) };
    let path: Vec<P2> = (-60..=60).map(|k| [E0 + k as f64, N0 - 50.0]).collect();
    let scene = Scene::build(&w, &path, &no_cars()).unwrap();
    let mut sc = scene.scratch();
    for acc in [0.88, 0.95] {
        let noise = LabelNoise { accuracy: acc, ..LabelNoise::default() };
        let table = RayTable::new(&sensor, &noise);
        let (mut ok, mut n) = (0usize, 0usize);
        for k in 0..4 {
            let pose = Pose2 { x: E0 - 30.0 + 10.0 * k as f64, y: N0 - 52.0, yaw: 0.0 };
            let s = cast_scan(&scene, &table, pose, 1, k, &mut sc);
            ok += s.labels.iter().zip(&s.truth_labels).filter(|(a, b)| a == b).count();
            n += s.labels.len();
        }
        let got = ok as f64 / n as f64;
        assert!((got - acc).abs() < 0.015, "target {acc}, got {got}");
    }
    // Interior road far from any boundary is rarely wrong; road next to grass often is.
    let table = RayTable::new(&sensor, &LabelNoise::default());
    let pose = Pose2 { x: E0, y: N0 - 52.0, yaw: 0.0 };
    let s = cast_scan(&scene, &table, pose, 1, 9, &mut sc);
    let (mut e_in, mut n_in, mut e_edge, mut n_edge) = (0, 0, 0, 0);
    for ((p, l), t) in s.xyz.iter().zip(&s.labels).zip(&s.truth_labels) {
        if *t != kitti::ROAD {
            continue;
        }
        let lateral = (N0 - 52.0 + p[1] as f64 - (N0 - 50.0)).abs();
        if lateral < 2.0 {
            n_in += 1;
            e_in += (l != t) as usize;
        } else if lateral > 3.5 && lateral < 4.0 {
            n_edge += 1;
            e_edge += (l != t) as usize;
        }
    }
    let (r_in, r_edge) = (e_in as f64 / n_in as f64, e_edge as f64 / n_edge as f64);
    assert!(r_edge > 2.0 * r_in, "edge error {r_edge} vs interior {r_in}");
}

#[test]
fn randomised_sensors_change_along_the_drive_and_stay_in_their_ranges() {
    let w = block_world();
    let r = SensorRandomisation { every_m: 20.0, ..SensorRandomisation::default() };
    let cfg = DriveConfig { randomise_sensor: Some(r), ..small_cfg(9) };
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (m1, r1) = simulate(&w, &cfg, &RouteLimits::default(), d1.path(), |_, _| {}).unwrap();
    let (m2, r2) = simulate(&w, &cfg, &RouteLimits::default(), d2.path(), |_, _| {}).unwrap();
    assert_eq!(m1, m2, "deterministic for a seed");
    assert_eq!(r1.sensor_segments, r2.sensor_segments);
    // 120 m of queries plus the history: a new sensor every 20 m.
    assert!(r1.sensor_segments.len() >= 6, "{} segments", r1.sensor_segments.len());
    for (i, seg) in r1.sensor_segments.iter().enumerate() {
        assert!((seg.from_m - i as f64 * 20.0).abs() < 1e-9, "segments in route order");
        let s = &seg.sensor;
        assert!((16..=128).contains(&s.beams) && (512..=2048).contains(&s.azimuth_steps), "{s:?}");
        assert!((60.0..=120.0).contains(&s.max_range_m) && (1.5..=2.2).contains(&s.height_m), "{s:?}");
        assert!((0.80..=0.95).contains(&seg.label_accuracy));
        let base = Sensor::preset(seg.pattern);
        assert!((s.vfov_up_deg - base.vfov_up_deg).abs() <= 3.0 + 1e-9);
        s.validate().unwrap();
    }
    let beams: std::collections::BTreeSet<usize> =
        r1.sensor_segments.iter().map(|s| s.sensor.beams).collect();
    assert!(beams.len() >= 3, "the beams vary: {beams:?}");
    // The clouds differ from the fixed-sensor drive on the same route, and their density varies.
    let (fixed, _) = simulate(&w, &small_cfg(9), &RouteLimits::default(), d2.path(), |_, _| {}).unwrap();
    assert_eq!(fixed.queries.len(), m1.queries.len());
    assert_eq!(fixed.queries[3].truth, m1.queries[3].truth, "the same route");
    let points: Vec<usize> = m1.queries.iter().map(|q| q.points).collect();
    let (lo, hi) = (points.iter().min().unwrap(), points.iter().max().unwrap());
    assert!(*hi > lo * 3 / 2, "points per submap vary with the sensor: {lo}..{hi}");
    let drawn = m1.params.get("report").and_then(|r| r.get("sensor_segments")).and_then(|s| s.as_array());
    assert_eq!(drawn.map(Vec::len), Some(r1.sensor_segments.len()), "drive.json lists the sensors");
    // Validation: an inverted range is refused.
    let bad =
        DriveConfig { randomise_sensor: Some(SensorRandomisation { beams: (64, 16), ..r }), ..small_cfg(9) };
    assert!(bad.validate().is_err());
}
