//! Dead reckoning with magnetometer alignment (SPEC §5 "Dead-reckoned track").
//!
//! The odometry frame is unrelated to the map (SPEC §2), so its translations are rotated into ENU
//! by `θ_align`, the circular mean of `(magnetometer yaw − odometry yaw)` — the paper's correction
//! of the direction "every 20 m" with the magnetometer (§ Spatial-Temporal Particle Estimation).
//!
//! **Segments.** Travel is cut into fixed segments by cumulative travelled distance `s` (the sum
//! of the lengths of the odometry increments; rotation does not change a length, so `s` does not
//! depend on `θ_align`): segment `k` holds the queries with `k·S ≤ s < (k+1)·S`, `S` being the
//! alignment segment length (20 m). Segment `k` is *completed* when a query with
//! `s ≥ (k+1)·S` arrives. `θ_align` is the circular mean over the queries of the most recent
//! completed segment that holds at least one query (a single increment longer than `S` skips
//! segments, which then hold none); before any segment is completed it is the first query's
//! offset. Query `t` joins its segment before its own increment is rotated, so the increment of
//! the query that completes a segment already uses that segment's mean. Boundaries are compared
//! in floating point, so a distance that should be exactly `(k+1)·S` may complete a query late.

use serde::{Deserialize, Serialize};

use super::OdomPose;

/// Running alignment estimate. `Default` is the state before the first query.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    /// Current `θ_align` (rad): ENU yaw = odometry yaw + `theta`.
    pub theta: f64,
    /// Index of the segment being filled.
    pub seg: u64,
    /// `(Σ cos, Σ sin)` of the offsets of the queries in that segment.
    pub sum: [f64; 2],
    /// Number of queries in that segment.
    pub n: u32,
    /// Whether a segment has been completed (otherwise `theta` is the first query's offset).
    pub completed: bool,
}

impl Alignment {
    /// Adds a query with offset `phi = mag − odom yaw` at travelled distance `dist`.
    fn push(&mut self, first: bool, phi: f64, dist: f64, segment_m: f64) {
        // Float → int `as` saturates, so absurd distances cannot wrap the segment index.
        let k = (dist / segment_m).floor().max(0.0) as u64;
        let v = [phi.cos(), phi.sin()];
        if first {
            *self = Self { theta: wrap(phi), seg: k, sum: v, n: 1, completed: false };
        } else if k > self.seg {
            // Leaves a degenerate (zero-length) resultant alone instead of returning atan2(0, 0).
            if self.sum[0].hypot(self.sum[1]) > 1e-9 * f64::from(self.n) {
                self.theta = self.sum[1].atan2(self.sum[0]);
            }
            self.completed = true;
            *self = Self { seg: k, sum: v, n: 1, ..*self };
        } else {
            self.sum = [self.sum[0] + v[0], self.sum[1] + v[1]];
            self.n += 1;
        }
    }
}

/// Dead-reckoned track `p̂_t` in an ENU frame whose origin is the first query (`p̂_0 = (0, 0)`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Track {
    /// `p̂_t` (m).
    pub pos: [f64; 2],
    /// Travelled distance since the first query (m).
    pub dist: f64,
    /// Odometry pose of the last query (`None` before the first).
    pub last_odom: Option<OdomPose>,
    /// The alignment estimator.
    pub align: Alignment,
}

impl Track {
    /// Takes query `t`'s odometry pose and magnetometer yaw and returns its ENU increment
    /// `p̂_t − p̂_{t−1}` (zero for the first query).
    pub fn advance(&mut self, odom: OdomPose, mag_yaw: f64, segment_m: f64) -> [f64; 2] {
        let first = self.last_odom.is_none();
        let d = match self.last_odom {
            Some(prev) => [odom.x - prev.x, odom.y - prev.y],
            None => [0.0, 0.0],
        };
        self.dist += d[0].hypot(d[1]);
        self.align.push(first, wrap(mag_yaw - odom.yaw), self.dist, segment_m);
        let (s, c) = self.align.theta.sin_cos();
        let inc = [c * d[0] - s * d[1], s * d[0] + c * d[1]];
        self.pos = [self.pos[0] + inc[0], self.pos[1] + inc[1]];
        self.last_odom = Some(odom);
        inc
    }
}

/// Wraps an angle to `(−π, π]`.
pub(crate) fn wrap(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = a.rem_euclid(TAU);
    if w > PI {
        w - TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn pose(x: f64, y: f64, yaw: f64) -> OdomPose {
        OdomPose { x, y, yaw }
    }

    #[test]
    fn segments_complete_at_each_20_m() {
        // Queries every 5 m along odom x; query i reports offset 0.01·i rad.
        let mut t = Track::default();
        let mut seen = Vec::new();
        for i in 0..13 {
            t.advance(pose(5.0 * i as f64, 0.0, 0.0), 0.01 * i as f64, 20.0);
            seen.push(t.align.theta);
        }
        let mean = |a: usize, b: usize| {
            let (s, c) = (a..b)
                .fold((0.0, 0.0), |(s, c), i| (s + (0.01 * i as f64).sin(), c + (0.01 * i as f64).cos()));
            f64::atan2(s, c)
        };
        // s = 0, 5, 10, 15: the first query's value; s = 20 completes segment 0 (queries 0..=3).
        for th in &seen[0..4] {
            assert_eq!(*th, 0.0);
        }
        for th in &seen[4..8] {
            assert!((th - mean(0, 4)).abs() < 1e-12);
        }
        assert!((seen[8] - mean(4, 8)).abs() < 1e-12);
        assert!((seen[12] - mean(8, 12)).abs() < 1e-12);
        assert!((mean(4, 8) - 0.055).abs() < 1e-4);
        assert!(t.align.completed);
    }

    #[test]
    fn long_jumps_use_the_last_segment_that_holds_queries() {
        let mut t = Track::default();
        t.advance(pose(0.0, 0.0, 0.0), 0.1, 20.0); // s = 0, seg 0
        t.advance(pose(15.0, 0.0, 0.0), 0.3, 20.0); // s = 15, seg 0
        t.advance(pose(70.0, 0.0, 0.0), 0.9, 20.0); // s = 70, seg 3: completes seg 0 (1, 2 empty)
        assert!((t.align.theta - 0.2).abs() < 1e-3);
        assert_eq!((t.align.seg, t.align.n), (3, 1));
        t.advance(pose(80.0, 0.0, 0.0), -0.5, 20.0); // s = 80, seg 4: completes seg 3 = {0.9}
        assert!((t.align.theta - 0.9).abs() < 1e-12);
    }

    #[test]
    fn circular_mean_wraps_at_pi() {
        let mut t = Track::default();
        let d = 179f64.to_radians();
        for (i, m) in [d, -d, d, -d, 0.0].iter().enumerate() {
            t.advance(pose(5.0 * i as f64, 0.0, 0.0), *m, 20.0);
        }
        assert!((t.align.theta.abs() - std::f64::consts::PI).abs() < 1e-9, "{}", t.align.theta);
    }

    #[test]
    fn constant_odometry_yaw_offset_is_removed_exactly() {
        // The odom frame is ENU rotated by −1.1 rad and shifted; a drive with turns.
        let theta0: f64 = 1.1;
        let (s0, c0) = (-theta0).sin_cos();
        let origin = [37.0, -12.0];
        let mut truth = [0.0f64, 0.0];
        let mut heading: f64 = 0.3;
        let mut t = Track::default();
        for i in 0..400 {
            if i % 40 == 39 {
                heading += std::f64::consts::FRAC_PI_2;
            }
            if i > 0 {
                truth = [truth[0] + 5.0 * heading.cos(), truth[1] + 5.0 * heading.sin()];
            }
            let o = pose(
                origin[0] + c0 * truth[0] - s0 * truth[1],
                origin[1] + s0 * truth[0] + c0 * truth[1],
                heading - theta0,
            );
            t.advance(o, heading, 20.0);
            assert!((t.pos[0] - truth[0]).abs() < 1e-9 && (t.pos[1] - truth[1]).abs() < 1e-9, "query {i}");
        }
        assert!((wrap(t.align.theta - theta0)).abs() < 1e-12);
        assert!((t.dist - 5.0 * 399.0).abs() < 1e-9);
    }

    #[test]
    fn magnetometer_noise_of_10_degrees_stays_small() {
        // ±10° uniform magnetometer noise, 2 km with a turn every 200 m. With 4 queries per
        // segment the mean's error has a standard deviation of about 10°/√3/√4 ≈ 2.9°, which
        // partly averages out along the track.
        let theta0: f64 = -2.0;
        let (s0, c0) = (-theta0).sin_cos();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut truth = [0.0f64, 0.0];
        let mut heading: f64 = 0.0;
        let mut t = Track::default();
        let (mut worst, mut sum_err, mut n) = (0.0f64, 0.0f64, 0usize);
        for i in 0..400 {
            if i % 40 == 39 {
                heading += if rng.random::<bool>() { 1.0 } else { -1.0 } * std::f64::consts::FRAC_PI_2;
            }
            if i > 0 {
                truth = [truth[0] + 5.0 * heading.cos(), truth[1] + 5.0 * heading.sin()];
            }
            let mag = heading + rng.random_range(-10f64..10.0).to_radians();
            t.advance(
                pose(c0 * truth[0] - s0 * truth[1], s0 * truth[0] + c0 * truth[1], heading - theta0),
                mag,
                20.0,
            );
            let err = (t.pos[0] - truth[0]).hypot(t.pos[1] - truth[1]);
            worst = worst.max(err);
            if t.align.completed {
                sum_err += wrap(t.align.theta - theta0).abs();
                n += 1;
            }
        }
        let mean_deg = (sum_err / n as f64).to_degrees();
        eprintln!("mag noise: mean θ error {mean_deg:.2}°, worst track error {worst:.1} m");
        assert!(mean_deg < 3.0, "mean |θ_align error| = {mean_deg}°");
        // 2 km with ~2.9° per-segment errors that partly cancel: 14 m at worst with this seed.
        assert!(worst < 25.0, "worst track error {worst} m");
        assert!(worst > 0.5, "noise should show: {worst} m");
    }

    #[test]
    fn wrap_range() {
        use std::f64::consts::PI;
        assert_eq!(wrap(PI), PI);
        assert!((wrap(-PI) - PI).abs() < 1e-15);
        assert!((wrap(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert_eq!(wrap(0.5), 0.5);
    }
}
