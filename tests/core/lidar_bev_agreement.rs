//! The query side agrees with the map side: a labelled point cloud built from a known semantic
//! raster, expressed in base_link at a known position and heading, gives a BEV that matches
//! `cut_submap` of that raster at that position, cell by cell.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use l2rsi::geo::UtmCrs;
use l2rsi::lidar::{bev_from_points, BevParams, BevStats, LabelLut, PointCloud};
use l2rsi::raster::{GeoTransform, SemanticRaster};
use l2rsi::semantics::{BUILDING, ROAD, SIDEWALK, UNKNOWN, VEGETATION};
use l2rsi::submap::cut_submap;
use std::f64::consts::{FRAC_PI_2, PI};

const D: f64 = 60.0;
const PX: usize = 128;
/// Raw SemanticKITTI labels used below.
const L_ROAD: u32 = 40;
const L_PARKING: u32 = 44;
const L_LANE: u32 = 60;
const L_SIDEWALK: u32 = 48;
const L_OTHER_GROUND: u32 = 49; // ignored
const L_BUILDING: u32 = 50;
const L_VEG: u32 = 70;
const L_TRUNK: u32 = 71;
const L_TERRAIN: u32 = 72;
const L_CAR: u32 = 10; // ignored
const L_POLE: u32 = 80; // ignored

/// Deterministic hash noise in [0, 1).
fn noise(a: i64, b: i64, c: u64) -> f64 {
    let mut h = (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ c.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xD6E8_FEB8_6659_FD93);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// What the map shows from above: tree canopies hide the road, sidewalk or grass below them.
fn town_class(u: f64, v: f64) -> u8 {
    match ground_class(u, v) {
        BUILDING => BUILDING,
        UNKNOWN => UNKNOWN,
        _ if tree_at(u, v) => VEGETATION,
        g => g,
    }
}

/// A small town in local metres (u east, v north, origin at the raster's south-west corner):
/// an east–west avenue, a north–south street, a diagonal lane, sidewalks along them, building
/// blocks with gaps, grass and a patch of unmapped ground: the class of the ground itself.
fn ground_class(u: f64, v: f64) -> u8 {
    let avenue = (v - 58.0).abs() < 4.5;
    let street = (u - 71.0).abs() < 3.5;
    let lane = ((u - v) / std::f64::consts::SQRT_2 - 10.0).abs() < 2.0 && u < 64.0;
    if avenue || street || lane {
        return ROAD;
    }
    let walk = (v - 58.0).abs() < 7.0
        || (u - 71.0).abs() < 6.0
        || (((u - v) / 2f64.sqrt() - 10.0).abs() < 3.5 && u < 64.0);
    if walk {
        return SIDEWALK;
    }
    if (u - 42.0).powi(2) + (v - 38.0).powi(2) < 25.0 {
        return UNKNOWN; // e.g. a construction site the map does not classify
    }
    // Building blocks on a 17 m × 13 m grid, each shrunk by a hashed amount.
    let (bi, bj) = ((u / 17.0).floor() as i64, (v / 13.0).floor() as i64);
    let (fu, fv) = (u - bi as f64 * 17.0, v - bj as f64 * 13.0);
    let inset = 1.5 + 3.0 * noise(bi, bj, 1);
    if noise(bi, bj, 2) < 0.7
        && fu > inset
        && fu < 17.0 - inset * 0.6
        && fv > inset * 0.8
        && fv < 13.0 - inset
    {
        return BUILDING;
    }
    VEGETATION
}

/// `true` where trees stand (canopy points above the ground, over grass, sidewalks and roads).
fn tree_at(u: f64, v: f64) -> bool {
    let (i, j) = ((u / 6.0).floor() as i64, (v / 6.0).floor() as i64);
    let (cu, cv) = (i as f64 * 6.0 + 3.0, j as f64 * 6.0 + 3.0);
    noise(i, j, 3) < 0.45 && (u - cu).powi(2) + (v - cv).powi(2) < 2.2f64.powi(2)
}

fn building_height(u: f64, v: f64) -> f64 {
    let (bi, bj) = ((u / 17.0).floor() as i64, (v / 13.0).floor() as i64);
    4.0 + 12.0 * noise(bi, bj, 4)
}

struct Scene {
    raster: SemanticRaster,
    /// World points (E, N, z) with raw labels.
    points: Vec<([f64; 3], u32)>,
}

/// Builds the raster (`pixel_m` per pixel, origin `(origin_e, origin_n)` = north-west corner)
/// and a labelled point cloud sampled from it: `per_px × per_px` points per pixel.
fn scene(origin_e: f64, origin_n: f64, pixel_m: f64, size_px: usize, per_px: usize) -> Scene {
    let height_m = size_px as f64 * pixel_m;
    let mut data = vec![UNKNOWN; size_px * size_px];
    let local =
        |col: usize, row: usize| ((col as f64 + 0.5) * pixel_m, height_m - (row as f64 + 0.5) * pixel_m);
    for row in 0..size_px {
        for col in 0..size_px {
            let (u, v) = local(col, row);
            data[row * size_px + col] = town_class(u, v);
        }
    }
    let raster = SemanticRaster {
        width: size_px,
        height: size_px,
        data,
        transform: GeoTransform { origin_e, origin_n, pixel_w: pixel_m, pixel_h: pixel_m },
        crs: UtmCrs { zone: 32, north: true },
    };
    let class_at = |col: i64, row: i64| {
        if col < 0 || row < 0 || col >= size_px as i64 || row >= size_px as i64 {
            UNKNOWN
        } else {
            raster.data[row as usize * size_px + col as usize]
        }
    };
    let mut points = Vec::new();
    for row in 0..size_px {
        for col in 0..size_px {
            let class = raster.data[row * size_px + col];
            let (u, v) = local(col, row);
            let edge = [(-1, 0), (1, 0), (0, -1), (0, 1)]
                .iter()
                .any(|&(dc, dr)| class_at(col as i64 + dc, row as i64 + dr) != BUILDING);
            for a in 0..per_px {
                for b in 0..per_px {
                    let k = (a * per_px + b) as u64;
                    let jit =
                        |s: u64| (noise(col as i64, row as i64, k * 16 + s) - 0.5) * 0.1 / per_px as f64;
                    // Sub-pixel positions at (i + 0.5) / per_px: far from every pixel edge.
                    let e = origin_e
                        + (col as f64 + (a as f64 + 0.5) / per_px as f64) * pixel_m
                        + jit(5) * pixel_m;
                    let n = origin_n - (row as f64 + (b as f64 + 0.5) / per_px as f64) * pixel_m
                        + jit(6) * pixel_m;
                    let r = noise(col as i64, row as i64, k * 16 + 7);
                    let ground = -1.8 + 0.04 * (r - 0.5);
                    let ground_cls = ground_class(u, v);
                    match ground_cls {
                        ROAD => {
                            let lab = if r < 0.1 {
                                L_LANE
                            } else if r < 0.15 {
                                L_PARKING
                            } else {
                                L_ROAD
                            };
                            points.push(([e, n, ground], lab));
                            if noise(col as i64 / 9, row as i64 / 9, 8) < 0.2 {
                                // Parked cars on the road: above the road but ignored.
                                points.push(([e, n, -0.6], L_CAR));
                            }
                        }
                        SIDEWALK => {
                            points.push(([e, n, ground + 0.15], L_SIDEWALK));
                            if r > 0.995 {
                                points.push(([e, n, 3.5], L_POLE));
                            }
                        }
                        VEGETATION => points.push(([e, n, ground], L_TERRAIN)),
                        BUILDING => {
                            let h = building_height(u, v);
                            points.push(([e, n, h - 1.8], L_BUILDING));
                            if edge {
                                for s in 0..6 {
                                    points.push(([e, n, -1.8 + h * s as f64 / 6.0], L_BUILDING));
                                }
                            }
                        }
                        _ => points.push(([e, n, ground], L_OTHER_GROUND)),
                    }
                    // Tree canopies above whatever ground class (the map shows the canopy).
                    if class == VEGETATION && ground_cls != VEGETATION
                        || ground_cls == VEGETATION && tree_at(u, v)
                    {
                        points.push(([e, n, 2.0 + 4.0 * r], L_VEG));
                        if r < 0.2 {
                            points.push(([e, n, 0.5], L_TRUNK));
                        }
                    }
                    // Rare spurious returns far above the scene: must be removed by max_z.
                    if r > 0.9995 {
                        points.push(([e, n, 80.0], L_BUILDING));
                    }
                }
            }
        }
    }
    Scene { raster, points }
}

/// The cloud a vehicle at `(e0, n0)` with ENU heading `yaw` records: world → base_link.
fn to_base_link(points: &[([f64; 3], u32)], e0: f64, n0: f64, yaw: f64) -> PointCloud {
    let (s, c) = yaw.sin_cos();
    let mut cloud = PointCloud::with_capacity(points.len());
    for &([e, n, z], lab) in points {
        let (de, dn) = (e - e0, n - n0);
        cloud.push([(de * c + dn * s) as f32, (-de * s + dn * c) as f32, z as f32], lab);
    }
    cloud
}

/// Fraction of cells, among those non-empty in either image, that agree; and that count.
fn agreement(a: &[u8], b: &[u8], mask: Option<&[bool]>) -> (f64, usize) {
    let (mut same, mut total) = (0usize, 0usize);
    for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
        if mask.is_some_and(|m| !m[i]) || (x == UNKNOWN && y == UNKNOWN) {
            continue;
        }
        total += 1;
        same += (x == y) as usize;
    }
    (same as f64 / total.max(1) as f64, total)
}

fn bev(cloud: &PointCloud, yaw: f64) -> (Vec<u8>, BevStats) {
    let (img, st) = bev_from_points(cloud, yaw, &LabelLut::default(), &BevParams::with_px(PX)).unwrap();
    assert_eq!((img.width, img.height), (PX, PX));
    (img.data, st)
}

const HEADINGS: [f64; 8] = [0.0, 0.37, FRAC_PI_2, 2.2, PI, -2.7, -FRAC_PI_2 + 0.05, 1.0e-3];

/// Map raster at the BEV's own cell size (d / input_px), its pixel edges on the cells' edges:
/// every cell then covers exactly one map pixel, so agreement must be (nearly) total.
#[test]
fn bev_matches_map_submap_on_an_aligned_raster() {
    let cell = D / PX as f64;
    let size_px = 224; // 105 m: the 60 m square plus margins for every heading and position
    let (origin_e, origin_n) = (499_940.0, 5_220_060.0);
    let sc = scene(origin_e, origin_n, cell, size_px, 3);
    // Positions whose 60 m square starts on pixel edges (offsets in whole cells from the origin).
    let positions = [
        (origin_e + 64.0 * cell + 30.0, origin_n - 64.0 * cell - 30.0),
        (origin_e + 80.0 * cell + 30.0, origin_n - 40.0 * cell - 30.0),
    ];
    // Sanity: the scene holds every class in the submap.
    let map = cut_submap(&sc.raster, positions[0].0, positions[0].1, D, PX);
    let shares = l2rsi::bev::SemanticImage::new(PX, PX, map.data.clone()).unwrap().class_shares();
    println!("map submap shares (unknown, road, sidewalk, vegetation, building): {shares:.3?}");
    for (k, share) in shares.iter().enumerate().skip(1) {
        assert!(*share > 0.05, "class {k} share {share}");
    }
    assert!(shares[0] > 0.005, "the unmapped patch is in view");
    for &(e0, n0) in &positions {
        let map = cut_submap(&sc.raster, e0, n0, D, PX);
        for &yaw in &HEADINGS {
            let cloud = to_base_link(&sc.points, e0, n0, yaw);
            let (img, st) = bev(&cloud, yaw);
            let (agree, total) = agreement(&img, &map.data, None);
            println!("aligned ({e0}, {n0}) yaw {yaw:+.3}: agreement {:.4} over {total} cells; {st:?}", agree);
            assert!(total > PX * PX * 9 / 10, "too few non-empty cells: {total}");
            assert!(agree >= 0.99, "yaw {yaw}: agreement {agree}");
            assert!(st.ignored_class > 0 && st.z_filtered > 0 && st.out_of_square > 0, "{st:?}");
            assert_eq!(st.non_finite, 0);
            // The test can fail: a wrong heading sign, a heading off by 90° or a mirrored
            // image all disagree with the map.
            let (wrong, _) = agreement(&bev(&cloud, yaw + FRAC_PI_2).0, &map.data, None);
            assert!(wrong < 0.8, "yaw {yaw}: a 90° error still agrees {wrong}");
            if yaw.abs() > 0.2 && (yaw.abs() - PI).abs() > 0.2 {
                let (wrong, _) = agreement(&bev(&cloud, -yaw).0, &map.data, None);
                assert!(wrong < 0.8, "yaw {yaw}: the opposite sign still agrees {wrong}");
            }
            let mirrored: Vec<u8> = img.chunks(PX).flat_map(|r| r.iter().rev().copied()).collect();
            assert!(agreement(&mirrored, &map.data, None).0 < 0.8, "mirror image agrees");
        }
    }
}

/// A realistic map raster (0.5 m pixels, origin not on the BEV's cell grid): cells straddling
/// a class boundary may legitimately differ (the BEV takes the taller class, the map cut takes
/// the class at the cell centre), so agreement is required on cells whose whole footprint lies
/// in one class, and overall agreement is bounded below loosely.
#[test]
fn bev_matches_map_submap_on_an_unaligned_raster() {
    let size_px = 220;
    let (origin_e, origin_n) = (499_941.13, 5_220_058.71);
    let sc = scene(origin_e, origin_n, 0.5, size_px, 2);
    let (e0, n0) = (500_000.0, 5_220_000.0);
    let map = cut_submap(&sc.raster, e0, n0, D, PX);
    let cell = D / PX as f64;
    // A cell is "interior" when its four corners and centre read the same map class.
    let mut interior = vec![false; PX * PX];
    for r in 0..PX {
        for c in 0..PX {
            let w = e0 - D / 2.0 + c as f64 * cell;
            let nn = n0 + D / 2.0 - r as f64 * cell;
            let probes = [(0.02, 0.02), (0.98, 0.02), (0.02, 0.98), (0.98, 0.98), (0.5, 0.5)];
            let cls: Vec<u8> =
                probes.iter().map(|(a, b)| sc.raster.class_at(w + a * cell, nn - b * cell)).collect();
            interior[r * PX + c] = cls.iter().all(|&k| k == cls[0]);
        }
    }
    let n_interior = interior.iter().filter(|&&b| b).count();
    assert!(n_interior > PX * PX * 3 / 4, "{n_interior}");
    for &yaw in &HEADINGS {
        let cloud = to_base_link(&sc.points, e0, n0, yaw);
        let (img, _) = bev(&cloud, yaw);
        let (inner, total) = agreement(&img, &map.data, Some(&interior));
        let (all, _) = agreement(&img, &map.data, None);
        println!(
            "unaligned yaw {yaw:+.3}: interior agreement {inner:.4} over {total} cells, overall {all:.4}"
        );
        assert!(inner >= 0.99, "yaw {yaw}: interior agreement {inner}");
        assert!(all >= 0.95, "yaw {yaw}: overall agreement {all}");
        let (wrong, _) = agreement(&bev(&cloud, yaw + FRAC_PI_2).0, &map.data, Some(&interior));
        assert!(wrong < 0.8, "yaw {yaw}: a 90° error still agrees {wrong}");
    }
}

/// Sanity check of the helpers: the cloud carries what the map says, in the vehicle frame.
#[test]
fn vehicle_frame_is_x_forward_y_left() {
    // Facing north, a world point 10 m north is 10 m ahead; 10 m west is 10 m to the left.
    let pts = [([100.2, 110.0, 0.0], L_BUILDING), ([90.0, 101.0, 0.0], L_ROAD)];
    let c = to_base_link(&pts, 100.0, 100.0, FRAC_PI_2);
    assert!((c.xyz[0][0] - 10.0).abs() < 1e-5 && (c.xyz[0][1] + 0.2).abs() < 1e-5);
    assert!((c.xyz[1][0] - 1.0).abs() < 1e-5 && (c.xyz[1][1] - 10.0).abs() < 1e-5);
    let (img, _) = bev(&c, FRAC_PI_2);
    // E 0.2, N 10 → col ⌊30.2 / cell⌋ = 64, row ⌊20 / cell⌋ = 42.
    assert_eq!(img[42 * PX + 64], BUILDING);
    // E −10, N 1 → col ⌊20 / cell⌋ = 42, row ⌊29 / cell⌋ = 61.
    assert_eq!(img[61 * PX + 42], ROAD);
    assert_eq!(img.iter().filter(|&&v| v != UNKNOWN).count(), 2);
}
