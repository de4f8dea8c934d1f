//! Synthetic maps, drives, sensors and candidate lists for the refinement tests and benchmark.
//! Not used by the service: real maps come from submap import, real candidates from the index.
//!
//! The map is a road network of straight streets on a 20 m grid with irregular block sizes plus a
//! few diagonal avenues; a submap is kept where a street passes within 20 m of its centre (a band
//! three cells wide), mimicking SPEC §3's "central 30 m × 30 m holds road". The candidate model
//! is noisy but informative: the true submap is among the top K with probability `p_hit` (at rank
//! 1 with probability `p_top1` then), with a few of its neighbours behind it, and everything else
//! is random map submaps.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Candidate, MapIndex, OdomPose};

/// Grid step of the synthetic maps (SPEC §3).
pub const GRID_M: f64 = 20.0;

/// A synthetic map.
#[derive(Clone, Debug)]
pub struct SynthMap {
    /// Submap centres by id.
    pub centres: Vec<[f64; 2]>,
    /// x of the north–south streets, ascending (m, multiples of 20).
    pub xs: Vec<i64>,
    /// y of the east–west streets, ascending.
    pub ys: Vec<i64>,
    /// Bounds the drive stays within: `[x_min, x_max, y_min, y_max]`.
    pub drive_bounds: [i64; 4],
}

/// A ground-truth pose: position and heading (ENU yaw of the direction of travel from here).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position (x = east, y = north), metres.
    pub pos: [f64; 2],
    /// ENU yaw of the direction of travel, radians (0 = east, counter-clockwise positive).
    pub heading: f64,
}

fn streets(rng: &mut ChaCha8Rng, extent: i64) -> Vec<i64> {
    let mut v = vec![0i64];
    while let Some(&last) = v.last() {
        let next = last + [160, 200, 240, 300, 360][rng.random_range(0..5)];
        if next > extent {
            break;
        }
        v.push(next);
    }
    v
}

/// A road-network map with exactly `n` submaps (ids in row-major order, south to north).
pub fn road_map(n: usize, seed: u64) -> SynthMap {
    let mut side = ((n as f64 / 0.45).sqrt().ceil() as i64).max(10);
    loop {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let extent = side * 20;
        let (xs, ys) = (streets(&mut rng, extent), streets(&mut rng, extent));
        // Diagonal avenues x − y = d and x + y = d.
        let diag: Vec<(i64, i64)> = (0..3)
            .map(|i| (if i % 2 == 0 { 1 } else { -1 }, rng.random_range(0..extent / 20) * 20))
            .collect();
        let near = |v: i64, s: &[i64]| s.iter().any(|&a| (v - a).abs() <= 20);
        let mut centres = Vec::new();
        for iy in 0..=side {
            for ix in 0..=side {
                let (x, y) = (ix * 20, iy * 20);
                let on_diag = diag.iter().any(|&(sgn, d)| {
                    let off = if sgn > 0 { x - y } else { x + y - extent };
                    ((off - d + extent / 2) as f64).abs() / std::f64::consts::SQRT_2 <= 15.0
                });
                if near(x, &xs) || near(y, &ys) || on_diag {
                    centres.push([x as f64, y as f64]);
                }
            }
        }
        if centres.len() >= n {
            centres.truncate(n);
            let top = centres.last().map_or(0.0, |c| c[1]) as i64 - 40;
            let top_street = ys.iter().copied().filter(|&y| y <= top).max().unwrap_or(0);
            let right = xs.last().copied().unwrap_or(0);
            return SynthMap { centres, xs, ys, drive_bounds: [0, right, 0, top_street] };
        }
        side += side / 10 + 1;
    }
}

/// A drive along the streets, a pose every `step_m` metres, turning at random at intersections
/// (never back) and staying within the map's drive bounds.
pub fn drive(map: &SynthMap, n: usize, step_m: i64, seed: u64) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xD71F);
    let [x0, x1, y0, y1] = map.drive_bounds;
    let xs: Vec<i64> = map.xs.iter().copied().filter(|&x| x >= x0 && x <= x1).collect();
    let ys: Vec<i64> = map.ys.iter().copied().filter(|&y| y >= y0 && y <= y1).collect();
    let mut pos = [xs[xs.len() / 2], ys[ys.len() / 2]];
    let dirs = [[1i64, 0], [0, 1], [-1, 0], [0, -1]];
    // Whether a street continues from an intersection in direction d.
    let open = |p: [i64; 2], d: [i64; 2]| match d {
        [1, 0] => xs.iter().any(|&x| x > p[0]),
        [-1, 0] => xs.iter().any(|&x| x < p[0]),
        [0, 1] => ys.iter().any(|&y| y > p[1]),
        _ => ys.iter().any(|&y| y < p[1]),
    };
    let mut dir = 0usize;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        if xs.contains(&pos[0]) && ys.contains(&pos[1]) {
            let mut options: Vec<usize> =
                [dir, (dir + 1) % 4, (dir + 3) % 4].into_iter().filter(|&d| open(pos, dirs[d])).collect();
            if options.is_empty() {
                options.push((dir + 2) % 4);
            }
            // Straight ahead twice as likely as each turn.
            if options[0] == dir {
                options.push(dir);
            }
            dir = options[rng.random_range(0..options.len())];
        }
        let d = dirs[dir];
        out.push(Pose { pos: [pos[0] as f64, pos[1] as f64], heading: (d[1] as f64).atan2(d[0] as f64) });
        pos = [pos[0] + d[0] * step_m, pos[1] + d[1] * step_m];
    }
    out
}

/// Sensor noise of the synthetic drive.
#[derive(Clone, Copy, Debug)]
pub struct SensorModel {
    /// Rotation of the odometry frame relative to ENU (rad): odom yaw = heading − this.
    pub odom_rotation: f64,
    /// Uniform noise bound on each odometry increment's yaw (rad).
    pub yaw_noise: f64,
    /// Uniform noise bound on each odometry increment's x and y (m, body frame).
    pub xy_noise: f64,
    /// Uniform noise bound on the magnetometer yaw (rad).
    pub mag_noise: f64,
}

/// Odometry poses and magnetometer yaws for a drive.
pub fn sensors(drive: &[Pose], m: &SensorModel, seed: u64) -> Vec<(OdomPose, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5E45);
    let mut u = |b: f64| if b > 0.0 { rng.random_range(-b..b) } else { 0.0 };
    let mut out = Vec::with_capacity(drive.len());
    let mut odom =
        OdomPose { x: 100.0, y: -50.0, yaw: drive.first().map_or(0.0, |p| p.heading) - m.odom_rotation };
    for (i, p) in drive.iter().enumerate() {
        if i > 0 {
            let prev = drive[i - 1];
            let d = [p.pos[0] - prev.pos[0], p.pos[1] - prev.pos[1]];
            let (s, c) = prev.heading.sin_cos();
            let body = [c * d[0] + s * d[1] + u(m.xy_noise), -s * d[0] + c * d[1] + u(m.xy_noise)];
            let (s, c) = odom.yaw.sin_cos();
            odom = OdomPose {
                x: odom.x + c * body[0] - s * body[1],
                y: odom.y + s * body[0] + c * body[1],
                yaw: odom.yaw + (p.heading - prev.heading) + u(m.yaw_noise),
            };
        }
        out.push((odom, p.heading + u(m.mag_noise)));
    }
    out
}

/// The candidate model.
#[derive(Clone, Copy, Debug)]
pub struct CandidateModel {
    /// Candidates per query (C).
    pub c: usize,
    /// Ranks the true submap and its neighbours can take (K).
    pub k: usize,
    /// Probability that the true submap is among the top K.
    pub p_hit: f64,
    /// Given a hit, probability that it is at rank 1.
    pub p_top1: f64,
    /// Neighbours of the true submap (within 30 m) placed behind it on a hit.
    pub neighbours: usize,
}

/// Candidates for a query at `truth`, sorted by similarity (strictly decreasing).
pub fn candidates(map: &MapIndex, truth: [f64; 2], m: &CandidateModel, rng: &mut impl Rng) -> Vec<Candidate> {
    let mut slots: Vec<Option<u32>> = vec![None; m.c];
    let mut used: Vec<u32> = Vec::new();
    if let Some(t) = map.at_node(truth[0], truth[1]).filter(|_| rng.random_bool(m.p_hit.clamp(0.0, 1.0))) {
        let k = m.k.clamp(1, m.c);
        let rank =
            if rng.random_bool(m.p_top1.clamp(0.0, 1.0)) || k == 1 { 0 } else { rng.random_range(1..k) };
        slots[rank] = Some(t);
        used.push(t);
        let c = map.centre(t).unwrap_or(truth);
        let mut nb: Vec<u32> = map.within(c[0], c[1], 30.0).into_iter().filter(|&i| i != t).collect();
        nb.shuffle(rng);
        for id in nb.into_iter().take(m.neighbours) {
            if rank + 1 < k {
                let r = rng.random_range(rank + 1..k);
                if slots[r].is_none() {
                    slots[r] = Some(id);
                    used.push(id);
                }
            }
        }
    }
    let n = map.len() as u32;
    let mut out = Vec::with_capacity(m.c);
    for (rank, s) in slots.into_iter().enumerate() {
        let id = match s {
            Some(id) => id,
            None if n as usize > used.len() => loop {
                let id = rng.random_range(0..n);
                if !used.contains(&id) {
                    used.push(id);
                    break id;
                }
            },
            None => continue,
        };
        let centre = map.centre(id).unwrap_or([0.0, 0.0]);
        out.push(Candidate { submap: id, centre, similarity: 0.9 - 0.002 * rank as f32 });
    }
    out
}
