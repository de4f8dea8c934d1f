//! Point labels with the errors of a real LiDAR segmentation network.
//!
//! Each scan is a range image (beam × azimuth). A point is *near a boundary* when a neighbour
//! in the range image (±1 beam, ±2 columns) lies within 1 m of it with another true label, or,
//! for ground points, when the ground class 0.75 m away differs. Boundary points flip
//! `boundary_factor` times as often as interior ones; the two rates are set per scan so the
//! expected point accuracy equals `accuracy`. A flipped boundary point usually takes the
//! neighbouring label (a blurred boundary); otherwise the label follows a confusion row of
//! plausible mistakes (road ↔ sidewalk, vegetation ↔ terrain, building ↔ vegetation, …).

use super::scene::kitti as k;
use crate::noise;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LabelNoise {
    /// Target share of points whose label is right (1 = perfect labels).
    pub accuracy: f64,
    /// How many times likelier a boundary point is mislabelled than an interior one.
    pub boundary_factor: f64,
    /// Chance that a mislabelled boundary point takes its neighbour's label.
    pub take_neighbour: f64,
}

impl Default for LabelNoise {
    fn default() -> Self {
        Self { accuracy: 0.88, boundary_factor: 5.0, take_neighbour: 0.6 }
    }
}

/// Plausible confusions of a true label: `(label, weight)`.
pub fn confusion_row(label: u32) -> &'static [(u32, f64)] {
    match label {
        k::ROAD => &[(k::SIDEWALK, 0.6), (k::TERRAIN, 0.15), (k::PARKING, 0.1), (k::OTHER_GROUND, 0.15)],
        k::PARKING => &[(k::ROAD, 0.5), (k::SIDEWALK, 0.4), (k::TERRAIN, 0.1)],
        k::SIDEWALK => &[(k::ROAD, 0.55), (k::TERRAIN, 0.3), (k::BUILDING, 0.15)],
        k::TERRAIN => &[(k::VEGETATION, 0.45), (k::SIDEWALK, 0.35), (k::ROAD, 0.2)],
        k::OTHER_GROUND => &[(k::TERRAIN, 0.4), (k::SIDEWALK, 0.3), (k::ROAD, 0.3)],
        k::VEGETATION => &[(k::BUILDING, 0.45), (k::TERRAIN, 0.35), (k::TRUNK, 0.2)],
        k::TRUNK => &[(k::VEGETATION, 0.6), (k::POLE, 0.2), (k::BUILDING, 0.2)],
        k::BUILDING => {
            &[(k::VEGETATION, 0.45), (k::OTHER_STRUCTURE, 0.25), (k::SIDEWALK, 0.15), (k::CAR, 0.15)]
        }
        k::CAR | k::MOVING_CAR => {
            &[(k::BUILDING, 0.3), (k::ROAD, 0.3), (k::VEGETATION, 0.2), (k::SIDEWALK, 0.2)]
        }
        _ => &[(k::TERRAIN, 0.5), (k::BUILDING, 0.5)],
    }
}

/// One cell of a range image.
#[derive(Debug, Clone, Copy)]
pub struct RangePoint {
    /// World position (map CRS, z up).
    pub p: [f64; 3],
    pub label: u32,
    pub ground: bool,
}

/// Returns the noisy labels of a range image (`rows × cols`, row-major; None = no return).
/// `ground_at(e, n)` gives the true ground label at a map point. `key` makes the draw a pure
/// function of the scan.
pub fn noisy_labels(
    img: &[Option<RangePoint>],
    rows: usize,
    cols: usize,
    noise_cfg: &LabelNoise,
    ground_at: impl Fn(f64, f64) -> u32,
    seed: u64,
    key: u64,
) -> Vec<u32> {
    let n = img.len();
    let mut out: Vec<u32> = img.iter().map(|c| c.map_or(0, |c| c.label)).collect();
    let err = (1.0 - noise_cfg.accuracy).clamp(0.0, 1.0);
    if err <= 0.0 || n == 0 {
        return out;
    }
    // Boundary detection: the neighbour label (if any) that differs.
    let mut boundary: Vec<Option<u32>> = vec![None; n];
    let mut valid = 0usize;
    let mut nb = 0usize;
    const D: f64 = 0.75;
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let Some(pt) = img[i] else { continue };
            valid += 1;
            let mut other = None;
            'nb: for dr in [-1i64, 0, 1] {
                let rr = r as i64 + dr;
                if rr < 0 || rr >= rows as i64 {
                    continue;
                }
                for dc in [-2i64, -1, 1, 2, 0] {
                    if dr == 0 && dc == 0 {
                        continue;
                    }
                    let cc = (c as i64 + dc).rem_euclid(cols as i64);
                    if let Some(q) = img[rr as usize * cols + cc as usize] {
                        if q.label != pt.label {
                            let d2 = (q.p[0] - pt.p[0]).powi(2)
                                + (q.p[1] - pt.p[1]).powi(2)
                                + (q.p[2] - pt.p[2]).powi(2);
                            if d2 < 1.0 {
                                other = Some(q.label);
                                break 'nb;
                            }
                        }
                    }
                }
            }
            if other.is_none() && pt.ground {
                for (dx, dy) in [(D, 0.0), (-D, 0.0), (0.0, D), (0.0, -D)] {
                    let g = ground_at(pt.p[0] + dx, pt.p[1] + dy);
                    if g != pt.label && g != k::NO_RETURN {
                        other = Some(g);
                        break;
                    }
                }
            }
            if other.is_some() {
                nb += 1;
            }
            boundary[i] = other;
        }
    }
    if valid == 0 {
        return out;
    }
    let f = nb as f64 / valid as f64;
    let kf = noise_cfg.boundary_factor.max(1.0);
    let mut p_int = err / (kf * f + 1.0 - f);
    let mut p_edge = kf * p_int;
    if p_edge > 0.8 {
        // Too few boundary points to carry the errors: cap and move the rest inside.
        p_edge = 0.8;
        p_int = if f < 1.0 { ((err - f * p_edge) / (1.0 - f)).clamp(0.0, 1.0) } else { 0.0 };
    }
    for i in 0..n {
        let Some(pt) = img[i] else { continue };
        let h = noise::hash3(seed, key, i as u64);
        let p = if boundary[i].is_some() { p_edge } else { p_int };
        if noise::unit(h) >= p {
            continue;
        }
        let h2 = noise::mix64(h);
        if let Some(o) = boundary[i] {
            if noise::unit(h2) < noise_cfg.take_neighbour {
                out[i] = o;
                continue;
            }
        }
        let row = confusion_row(pt.label);
        let total: f64 = row.iter().map(|r| r.1).sum();
        let mut x = noise::unit(noise::mix64(h2)) * total;
        for &(l, w) in row {
            if x < w {
                out[i] = l;
                break;
            }
            x -= w;
        }
    }
    out
}
