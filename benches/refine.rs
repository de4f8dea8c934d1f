//! Refinement cost per query (SPEC §5): STPE (L = 50, K = 30, λ = 0.3, scope database) on a
//! 63,000-submap and a 3,000-submap synthetic road map, `stpe-recover` with the same settings,
//! and PF with K = 120.
//!
//! `cargo bench --bench refine` first prints p50/p99 of individually timed steps over a long
//! synthetic drive (one core, after a warm-up that fills the window), then runs criterion.
//! `REFINE_PERCENTILES_ONLY=1 cargo bench --bench refine` skips criterion; pin the run to one
//! core with `taskset -c 1` on the bench binary for steadier tails on a shared machine.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use std::hint::black_box;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use l2rsi::refine::synth::{self, CandidateModel, SensorModel};
use l2rsi::refine::{
    step, Candidate, MapIndex, OdomPose, QueryInput, RefineParams, Refiner, Scope, SessionState,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const QUERIES: usize = 3_000;
const WARMUP: usize = 100;

struct Drive {
    name: &'static str,
    map: MapIndex,
    sens: Vec<(OdomPose, f64)>,
    cands: Vec<Vec<Candidate>>,
}

fn drive(name: &'static str, submaps: usize, seed: u64) -> Drive {
    let sm = synth::road_map(submaps, seed);
    let map = MapIndex::new(&sm.centres, synth::GRID_M).expect("synthetic map is on the grid");
    let route = synth::drive(&sm, QUERIES, 5, seed);
    let noise = SensorModel {
        odom_rotation: 1.3,
        yaw_noise: 1f64.to_radians(),
        xy_noise: 0.5,
        mag_noise: 5f64.to_radians(),
    };
    let sens = synth::sensors(&route, &noise, seed);
    // C = 120 so that PF gets its K = 120; STPE clusters the top 30 and scores the map.
    let model = CandidateModel { c: 120, k: 30, p_hit: 0.6, p_top1: 0.4, neighbours: 3 };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cands = route.iter().map(|p| synth::candidates(&map, p.pos, &model, &mut rng)).collect();
    Drive { name, map, sens, cands }
}

fn query(d: &Drive, i: usize) -> QueryInput<'_> {
    let k = i % d.sens.len();
    let (odom, mag) = d.sens[k];
    QueryInput { seq: i as u64, mag_yaw: mag, odom, candidates: &d.cands[k] }
}

fn configs() -> Vec<(&'static str, Refiner, RefineParams)> {
    let base = RefineParams { top_c: 120, ..Default::default() };
    vec![
        ("stpe/database", Refiner::Stpe, base.clone()),
        ("stpe/candidates", Refiner::Stpe, RefineParams { scope: Scope::Candidates, ..base.clone() }),
        // STPE plus its consistency checks, which may run the STPE step again (up to 3 per query).
        ("stpe-recover/database", Refiner::StpeRecover, base.clone()),
        ("pf/k120", Refiner::Pf, base.clone()),
        ("none", Refiner::None, base),
    ]
}

fn percentiles(drives: &[Drive]) {
    println!("refine per-query time, {QUERIES} queries after {WARMUP} warm-up, one thread");
    println!(
        "{:<30} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8}",
        "case", "p50 ms", "p99 ms", "mean ms", "max ms", "scored", "used"
    );
    for d in drives {
        for (name, refiner, p) in configs() {
            let mut s = SessionState::new(refiner, 1);
            let mut times = Vec::with_capacity(QUERIES);
            let (mut scored, mut used) = (0usize, 0usize);
            for i in 0..QUERIES + WARMUP {
                let q = query(d, i);
                let t0 = Instant::now();
                let out = step(&mut s, &d.map, &p, &q).expect("valid synthetic query");
                let dt = t0.elapsed().as_secs_f64() * 1e3;
                if i >= WARMUP {
                    times.push(dt);
                    scored += out.scored;
                    used += out.used_queries;
                }
                black_box(out);
            }
            times.sort_by(f64::total_cmp);
            let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
            let mean = times.iter().sum::<f64>() / times.len() as f64;
            println!(
                "{:<30} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>8} {:>8.1}",
                format!("{}/{}", d.name, name),
                at(0.5),
                at(0.99),
                mean,
                at(1.0),
                scored / QUERIES,
                used as f64 / QUERIES as f64
            );
        }
    }
}

fn bench(c: &mut Criterion, drives: &[Drive]) {
    let mut g = c.benchmark_group("refine");
    g.sample_size(30).measurement_time(std::time::Duration::from_secs(3));
    for d in drives {
        for (name, refiner, p) in configs().into_iter().filter(|c| c.0 != "none") {
            let mut s = SessionState::new(refiner, 1);
            for i in 0..WARMUP {
                let _ = step(&mut s, &d.map, &p, &query(d, i));
            }
            let mut i = WARMUP;
            g.bench_function(format!("{}/{}", d.name, name), |b| {
                b.iter(|| {
                    let out = step(&mut s, &d.map, &p, &query(d, i));
                    i += 1;
                    black_box(out)
                })
            });
        }
    }
    g.finish();
}

fn all(c: &mut Criterion) {
    let drives = [drive("map63k", 63_000, 1), drive("map3k", 3_000, 2)];
    for d in &drives {
        println!("{}: {} submaps", d.name, d.map.len());
    }
    percentiles(&drives);
    if std::env::var_os("REFINE_PERCENTILES_ONLY").is_none() {
        bench(c, &drives);
    }
}

criterion_group!(benches, all);
criterion_main!(benches);
