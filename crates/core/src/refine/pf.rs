//! Particle-filter baseline (paper appendix "More details comparing with particle filtering",
//! SPEC §5 PF).
//!
//! Particles start at the top-K centres of the first query. Each later query moves them by the
//! track increment plus Gaussian noise (the noise term of eq. 3), keeps those within `R` of any of
//! the query's top-K centres, and restarts from those centres when none survive. There is no
//! resampling: the SPEC's filter only ever removes particles until it restarts. The top-K are
//! ranked by the number of particles within `R`, ties by similarity.
//!
//! The noise is drawn from a ChaCha8 stream seeded by `(session seed, sequence number)`, with
//! `libm` transcendental functions, so two replicas holding the same state compute the same
//! particles.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::rank::{rival, Scored, TopN};
use super::{Candidate, Estimate, RefineParams};

/// PF session state.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PfState {
    /// Particle positions in map coordinates.
    pub particles: Vec<[f64; 2]>,
    /// Queries survived since the last (re)start.
    pub age: u32,
    /// Number of restarts after the first query.
    pub restarts: u32,
}

pub(crate) struct PfOutcome {
    pub top: Vec<Scored>,
    pub total: f64,
    pub rival: f64,
    pub scored: usize,
    pub estimate: Option<Estimate>,
}

/// SplitMix64 finaliser: decorrelates nearby seeds and sequence numbers.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The RNG seed of query `seq` in session `seed`.
pub fn noise_seed(seed: u64, seq: u64) -> u64 {
    splitmix(seed ^ splitmix(seq))
}

/// Two independent standard normals (Box–Muller).
fn normal_pair(rng: &mut ChaCha8Rng) -> (f64, f64) {
    let u1 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2 = rng.random::<f64>();
    let rad = libm::sqrt(-2.0 * libm::log(u1));
    let a = std::f64::consts::TAU * u2;
    (rad * libm::cos(a), rad * libm::sin(a))
}

/// One PF step for query `seq` with track increment `inc`.
pub(crate) fn step(
    st: &mut PfState,
    p: &RefineParams,
    cands: &[Candidate],
    inc: [f64; 2],
    (seed, seq): (u64, u64),
    grid_m: f64,
) -> PfOutcome {
    let top_k = &cands[..cands.len().min(p.pf_k)];
    let r2 = p.pf_r_m * p.pf_r_m;
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let restart = |st: &mut PfState| {
        st.particles = top_k.iter().map(|c| c.centre).collect();
        st.age = 0;
    };
    if st.particles.is_empty() {
        if st.age > 0 || st.restarts > 0 {
            st.restarts += 1;
        }
        restart(st);
    } else {
        let sigma = p.pf_noise_m;
        let mut rng = ChaCha8Rng::seed_from_u64(noise_seed(seed, seq));
        for q in &mut st.particles {
            let (nx, ny) = if sigma > 0.0 { normal_pair(&mut rng) } else { (0.0, 0.0) };
            *q = [q[0] + inc[0] + sigma * nx, q[1] + inc[1] + sigma * ny];
        }
        st.particles.retain(|&q| top_k.iter().any(|c| d2(c.centre, q) <= r2));
        if st.particles.is_empty() {
            st.restarts += 1;
            restart(st);
        } else {
            st.age = st.age.saturating_add(1);
        }
    }
    let all: Vec<Scored> = top_k
        .iter()
        .map(|c| Scored {
            id: c.submap,
            centre: c.centre,
            score: st.particles.iter().filter(|&&q| d2(c.centre, q) <= r2).count() as f64,
            sim: Some(c.similarity),
        })
        .collect();
    let mut top = TopN::new(p.top_n);
    for s in &all {
        top.push(*s);
    }
    let top = top.into_vec();
    let rv = top.first().map_or(0.0, |t| rival(all.iter().copied(), t.centre, 2.0 * p.pf_r_m));
    let estimate = top.first().and_then(|t| estimate(&st.particles, t.centre, p.r_m, grid_m));
    PfOutcome { total: all.iter().map(|s| s.score).sum(), rival: rv, scored: all.len(), top, estimate }
}

/// Mean and covariance of the particles inside the top submap's `2r × 2r` square, plus the
/// `g²/12` per-axis variance of candidate centres quantised to the `g` grid (particles restart
/// on submap centres, so a tight cloud does not mean a position known better than the grid).
fn estimate(particles: &[[f64; 2]], top: [f64; 2], r: f64, g: f64) -> Option<Estimate> {
    let inside: Vec<[f64; 2]> = particles
        .iter()
        .map(|q| [q[0] - top[0], q[1] - top[1]])
        .filter(|d| d[0].abs() <= r && d[1].abs() <= r)
        .collect();
    if inside.is_empty() {
        return None;
    }
    let n = inside.len() as f64;
    let m = inside.iter().fold([0.0, 0.0], |a, d| [a[0] + d[0] / n, a[1] + d[1] / n]);
    let c = inside.iter().fold([0.0; 3], |a, d| {
        let (x, y) = (d[0] - m[0], d[1] - m[1]);
        [a[0] + x * x / n, a[1] + x * y / n, a[2] + y * y / n]
    });
    let q = g * g / 12.0;
    Some(Estimate { position: [top[0] + m[0], top[1] + m[1]], cov: [[c[0] + q, c[1]], [c[1], c[2] + q]] })
}
