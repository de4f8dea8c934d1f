//! Motion-model noise (SPEC §6, paper table 5): extra uniform noise on every odometry increment.
//!
//! An increment is the pose of query `i` in the frame of query `i − 1`
//! (`Δ = (R(−ψ_{i−1}) (p_i − p_{i−1}), ψ_i − ψ_{i−1})`). Noise is added to the increment and the
//! poses are re-integrated from the first one, which stays as it is. The paper defines the
//! translation noise as `ε_xy = √(ε_x² + ε_y²)` with `ε_x = ε_y`, so a setting of `±ε_xy` draws
//! `x` and `y` each uniformly from `±ε_xy / √2` (in the previous pose's frame); the yaw noise is
//! uniform in `±ε_yaw`.

use l2rsi_core::refine::OdomPose;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// The paper's table 5 levels: ±{0, 5, 10, 15, 30}° of yaw.
pub const YAW_LEVELS_DEG: [f64; 5] = [0.0, 5.0, 10.0, 15.0, 30.0];
/// The paper's table 5 levels: ±{0, 1, 4, 9, 16} m of translation.
pub const XY_LEVELS_M: [f64; 5] = [0.0, 1.0, 4.0, 9.0, 16.0];

/// One noise setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionNoise {
    /// Yaw noise bound ε_yaw, degrees.
    pub yaw_deg: f64,
    /// Translation noise bound ε_xy, metres (per axis: ε_xy / √2).
    pub xy_m: f64,
}

impl MotionNoise {
    pub fn is_zero(&self) -> bool {
        self.yaw_deg == 0.0 && self.xy_m == 0.0
    }

    /// Per-axis bound on the translation noise (m).
    pub fn axis_m(&self) -> f64 {
        self.xy_m / std::f64::consts::SQRT_2
    }
}

/// The settings of the table: the full 5 × 5 grid (as in the paper), or only its diagonal
/// `(0°, 0 m), (5°, 1 m), … (30°, 16 m)`.
pub fn settings(diagonal: bool) -> Vec<MotionNoise> {
    if diagonal {
        YAW_LEVELS_DEG.iter().zip(XY_LEVELS_M).map(|(&yaw_deg, xy_m)| MotionNoise { yaw_deg, xy_m }).collect()
    } else {
        XY_LEVELS_M
            .iter()
            .flat_map(|&xy_m| YAW_LEVELS_DEG.iter().map(move |&yaw_deg| MotionNoise { yaw_deg, xy_m }))
            .collect()
    }
}

/// Increment of `b` in the frame of `a`.
pub fn increment(a: &OdomPose, b: &OdomPose) -> OdomPose {
    let (s, c) = a.yaw.sin_cos();
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    OdomPose { x: c * dx + s * dy, y: -s * dx + c * dy, yaw: b.yaw - a.yaw }
}

/// `a` followed by the increment `d` (the inverse of [`increment`]).
pub fn compose(a: &OdomPose, d: &OdomPose) -> OdomPose {
    let (s, c) = a.yaw.sin_cos();
    OdomPose { x: a.x + c * d.x - s * d.y, y: a.y + s * d.x + c * d.y, yaw: a.yaw + d.yaw }
}

/// The odometry with noise added to each increment, re-integrated from `odom[0]`. Zero noise
/// returns the poses unchanged (bit for bit). Deterministic for a seed.
pub fn perturb(odom: &[OdomPose], noise: MotionNoise, seed: u64) -> Vec<OdomPose> {
    if noise.is_zero() || odom.is_empty() {
        return odom.to_vec();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (a, y) = (noise.axis_m(), noise.yaw_deg.to_radians());
    let mut draw = |b: f64| if b > 0.0 { rng.random_range(-b..=b) } else { 0.0 };
    let mut out = Vec::with_capacity(odom.len());
    out.push(odom[0]);
    for w in odom.windows(2) {
        let mut d = increment(&w[0], &w[1]);
        d.x += draw(a);
        d.y += draw(a);
        d.yaw += draw(y);
        let prev = out[out.len() - 1];
        out.push(compose(&prev, &d));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive() -> Vec<OdomPose> {
        (0..60)
            .map(|i| {
                let t = i as f64;
                OdomPose { x: 5.0 * t, y: 0.02 * t * t, yaw: 0.3 + 0.01 * t }
            })
            .collect()
    }

    #[test]
    fn increments_round_trip() {
        let a = OdomPose { x: 3.0, y: -2.0, yaw: 1.1 };
        let b = OdomPose { x: 7.5, y: 4.0, yaw: -0.4 };
        let back = compose(&a, &increment(&a, &b));
        assert!(
            (back.x - b.x).abs() < 1e-12 && (back.y - b.y).abs() < 1e-12 && (back.yaw - b.yaw).abs() < 1e-12
        );
    }

    #[test]
    fn zero_noise_is_the_original() {
        let d = drive();
        assert_eq!(perturb(&d, MotionNoise { yaw_deg: 0.0, xy_m: 0.0 }, 7), d);
        assert!(perturb(&[], MotionNoise { yaw_deg: 5.0, xy_m: 1.0 }, 7).is_empty());
    }

    #[test]
    fn noise_is_bounded_per_increment_and_deterministic() {
        let d = drive();
        for n in settings(false) {
            let p = perturb(&d, n, 42);
            assert_eq!(p.len(), d.len());
            assert_eq!(p[0], d[0]);
            assert_eq!(p, perturb(&d, n, 42));
            let (a, y) = (n.axis_m(), n.yaw_deg.to_radians());
            let mut max = [0.0f64; 3];
            for i in 1..d.len() {
                let (clean, noisy) = (increment(&d[i - 1], &d[i]), increment(&p[i - 1], &p[i]));
                let e = [(noisy.x - clean.x).abs(), (noisy.y - clean.y).abs(), (noisy.yaw - clean.yaw).abs()];
                assert!(e[0] <= a + 1e-9 && e[1] <= a + 1e-9 && e[2] <= y + 1e-9, "{n:?} {i}: {e:?}");
                for k in 0..3 {
                    max[k] = max[k].max(e[k]);
                }
            }
            if !n.is_zero() {
                assert_ne!(p, perturb(&d, n, 43));
                // The bounds are used, not just respected.
                if n.xy_m > 0.0 {
                    assert!(max[0] > 0.5 * a, "{n:?}: {max:?}");
                }
                if n.yaw_deg > 0.0 {
                    assert!(max[2] > 0.5 * y, "{n:?}: {max:?}");
                }
            }
        }
    }

    #[test]
    fn settings_cover_the_paper_table() {
        let full = settings(false);
        assert_eq!(full.len(), 25);
        assert_eq!(full[0], MotionNoise { yaw_deg: 0.0, xy_m: 0.0 });
        assert_eq!(full[24], MotionNoise { yaw_deg: 30.0, xy_m: 16.0 });
        let diag = settings(true);
        assert_eq!(diag.len(), 5);
        assert_eq!(diag[2], MotionNoise { yaw_deg: 10.0, xy_m: 4.0 });
    }
}
