//! End-to-end tests of `refine::step`.

use rand::seq::SliceRandom;
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::synth::{self, CandidateModel, SensorModel};
use super::*;

fn cand(map: &MapIndex, id: u32, sim: f32) -> Candidate {
    Candidate { submap: id, centre: map.centre(id).unwrap(), similarity: sim }
}

/// The first `n` of `ids` as a query's candidates, similarity falling by 0.005 per rank from 0.9.
fn ranked(map: &MapIndex, ids: &[u32], n: usize) -> Vec<Candidate> {
    ids.iter().take(n).enumerate().map(|(r, &i)| cand(map, i, 0.9 - r as f32 * 0.005)).collect()
}

/// Moves `first` (in its order, without repeats) to the front of `ids`.
fn put_first(ids: &mut Vec<u32>, first: &[u32]) {
    let mut front: Vec<u32> = Vec::new();
    for &i in first {
        if !front.contains(&i) {
            front.push(i);
        }
    }
    ids.retain(|i| !front.contains(i));
    ids.splice(0..0, front);
}

fn query(seq: u64, x: f64, candidates: &[Candidate]) -> QueryInput<'_> {
    QueryInput { seq, mag_yaw: 0.0, odom: OdomPose { x, y: 0.0, yaw: 0.0 }, candidates }
}

/// Two parallel streets 1 km apart, x = 0..=2000, on the 20 m grid: ids 0..=100 on y = 0,
/// 101..=201 on y = 1000.
fn two_streets() -> MapIndex {
    let mut c: Vec<[f64; 2]> = (0..=100).map(|i| [20.0 * i as f64, 0.0]).collect();
    c.extend((0..=100).map(|i| [20.0 * i as f64, 1000.0]));
    MapIndex::new(&c, 20.0).unwrap()
}

#[test]
fn none_keeps_the_similarity_ranking() {
    let map = two_streets();
    let c: Vec<Candidate> =
        [150u32, 3, 60, 7].iter().enumerate().map(|(i, &id)| cand(&map, id, 0.9 - i as f32 * 0.1)).collect();
    let p = RefineParams { top_n: 3, ..Default::default() };
    let mut s = SessionState::new(Refiner::None, 1);
    let out = step(&mut s, &map, &p, &query(0, 0.0, &c)).unwrap();
    assert_eq!(out.ranking.iter().map(|r| r.submap).collect::<Vec<_>>(), vec![150, 3, 60]);
    assert_eq!(out.ranking[0].share, None);
    assert_eq!(out.ranking[1].score, f64::from(c[1].similarity));
    let e = out.estimate.unwrap();
    assert_eq!(e.position, map.centre(150).unwrap());
    assert_eq!(e.cov, [[300.0, 0.0], [0.0, 300.0]]);
    assert!(!out.trusted);
}

/// Straight drive along the y = 0 street with perfect odometry, one query per grid node: each
/// query's true candidate is its own node, a decoy sits on the other street at a random place.
/// Shifting by the track difference must stack every true component exactly on the current node.
#[test]
fn straight_drive_stacks_the_shifted_mixtures_at_the_truth() {
    let map = two_streets();
    // σ_min fixed here: the figures below are worked out for 10 m.
    let p = RefineParams { k: 2, lambda: 1.0, sigma_min_m: 10.0, ..Default::default() };
    let mut s = SessionState::new(Refiner::Stpe, 1);
    let mut last = None;
    for t in 0..12u64 {
        let truth = 10 + t as u32;
        let decoy = 101 + ((t * 37) % 101) as u32;
        let c = [cand(&map, decoy, 0.9), cand(&map, truth, 0.8)];
        last = Some(step(&mut s, &map, &p, &query(t, 20.0 * t as f64, &c)).unwrap());
    }
    let out = last.unwrap();
    let FilterState::Stpe(st) = &s.filter else { panic!() };
    // 12 queries × 20 m = 220 m < 250 m: all in the window, all used (λ = 1).
    assert_eq!((out.window_queries, out.used_queries), (12, 12));
    let used: Vec<usize> = (0..12).collect();
    let comps = stpe::shifted(&st.window, &used);
    let truth_now = map.centre(21).unwrap();
    let stacked: Vec<_> = comps.iter().filter(|c| c.mu[1].abs() < 500.0).collect();
    assert_eq!(stacked.len(), 12);
    for c in &stacked {
        assert!((c.mu[0] - truth_now[0]).abs() < 1e-9 && c.mu[1].abs() < 1e-9, "{:?}", c.mu);
        assert_eq!((c.a, c.sigma), (0.5, [10.0, 10.0]));
    }
    assert_eq!(out.ranking[0].submap, 21);
    // Stacked singletons of weight 1/2 give the square mean ½·(10√(π/2)·2·erf(3/√2))²/3600 · ...
    // averaged over 12 queries (the decoys do not stack, and are 1 km away).
    let ax = synth_axis(10.0, 30.0);
    let want = 0.5 * ax * ax / 3600.0;
    assert!((out.ranking[0].score - want).abs() < 1e-12 * want, "{} vs {want}", out.ranking[0].score);
    let e = out.estimate.unwrap();
    assert!((e.position[0] - truth_now[0]).abs() < 1e-9 && e.position[1].abs() < 1e-9);
    assert!(e.cov[0][0] > 50.0 && e.cov[0][0] < 100.0, "{:?}", e.cov);
    assert!(out.trusted);
    // Exactly the submaps within reach (r + 5σ = 80 m per axis) of a component are scored.
    let in_reach = map
        .centres()
        .iter()
        .filter(|u| comps.iter().any(|c| (u[0] - c.mu[0]).abs() <= 80.0 && (u[1] - c.mu[1]).abs() <= 80.0))
        .count();
    assert_eq!(out.scored, in_reach);
    assert!(in_reach < map.len() / 2);
    assert!(out.margin.unwrap() > 5.0, "{:?}", out.margin);
    assert_eq!(out.ranking[0].similarity, Some(0.8));
}

fn synth_axis(sigma: f64, r: f64) -> f64 {
    mixture::gauss_integral(0.0, sigma, -r, r)
}

/// Database scope agrees with candidates scope on the candidates and with a brute-force sum over
/// the whole map, and misses no submap with a noticeable score.
#[test]
fn database_scope_matches_brute_force() {
    let sm = synth::road_map(3000, 5);
    let map = MapIndex::new(&sm.centres, synth::GRID_M).unwrap();
    let route = synth::drive(&sm, 40, 5, 5);
    let sens = synth::sensors(
        &route,
        &SensorModel { odom_rotation: 0.4, yaw_noise: 0.0, xy_noise: 0.0, mag_noise: 0.0 },
        5,
    );
    let model = CandidateModel { c: 100, k: 30, p_hit: 0.7, p_top1: 0.4, neighbours: 3 };
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let pd = RefineParams { top_n: 10_000, ..Default::default() };
    let pc = RefineParams { scope: Scope::Candidates, ..pd.clone() };
    let (mut sd, mut sc) = (SessionState::new(Refiner::Stpe, 0), SessionState::new(Refiner::Stpe, 0));
    for (t, (pose, (odom, mag))) in route.iter().zip(&sens).enumerate() {
        let c = synth::candidates(&map, pose.pos, &model, &mut rng);
        let q = QueryInput { seq: t as u64, mag_yaw: *mag, odom: *odom, candidates: &c };
        let od = step(&mut sd, &map, &pd, &q).unwrap();
        let oc = step(&mut sc, &map, &pc, &q).unwrap();
        if t < 39 {
            continue;
        }
        // Candidates scope ranks exactly the candidates, with the database scope's scores (bit for
        // bit: same tables, same summation order).
        assert_eq!(oc.ranking.len(), 100);
        for r in &oc.ranking {
            let d = od.ranking.iter().find(|x| x.submap == r.submap).unwrap();
            assert_eq!((d.score, d.similarity), (r.score, r.similarity));
        }
        // Brute force: eqs. 8–10 verbatim for every map submap, no truncation.
        let FilterState::Stpe(st) = &sd.filter else { panic!() };
        let brute: Vec<f64> = (0..map.len() as u32)
            .map(|id| stpe::reference_score(&st.window, pd.lambda, pd.r_m, map.centre(id).unwrap()))
            .collect();
        let max = brute.iter().cloned().fold(0.0, f64::max);
        assert!((od.ranking[0].score - max).abs() < 1e-6 * max);
        for r in &od.ranking {
            assert!((r.score - brute[r.submap as usize]).abs() < 1e-6 * max);
        }
        let missing = brute
            .iter()
            .enumerate()
            .filter(|(id, &b)| b > 1e-5 * max && !od.ranking.iter().any(|r| r.submap as usize == *id))
            .count();
        assert_eq!(missing, 0);
        let total: f64 = od.ranking.iter().map(|r| r.score).sum();
        let share: f64 = od.ranking.iter().map(|r| r.share.unwrap()).sum();
        assert!(od.ranking.len() == od.scored && (share - 1.0).abs() < 1e-9 && total > 0.0);
    }
}

#[test]
fn errors_leave_the_state_unchanged() {
    let map = two_streets();
    let p = RefineParams::default();
    let mut s = SessionState::new(Refiner::Stpe, 3);
    let good = [cand(&map, 5, 0.9), cand(&map, 6, 0.8)];
    step(&mut s, &map, &p, &query(10, 0.0, &good)).unwrap();
    let before = s.clone();
    let bad_sorted = [cand(&map, 5, 0.8), cand(&map, 6, 0.9)];
    let dup = [cand(&map, 5, 0.9), cand(&map, 5, 0.8)];
    let unknown = [Candidate { submap: 999, centre: [0.0, 0.0], similarity: 0.5 }];
    let moved = [Candidate { submap: 5, centre: [101.0, 0.0], similarity: 0.5 }];
    let nan = [Candidate { similarity: f32::NAN, ..good[0] }];
    let cases: Vec<(QueryInput<'_>, &str)> = vec![
        (query(10, 1.0, &good), "does not follow"),
        (query(9, 1.0, &good), "does not follow"),
        (query(11, f64::NAN, &good), "odometry x is NaN"),
        (query(11, 1.0, &bad_sorted), "sorted by similarity"),
        (query(11, 1.0, &dup), "appears twice"),
        (query(11, 1.0, &unknown), "not in the map"),
        (query(11, 1.0, &moved), "differs from the map"),
        (query(11, 1.0, &nan), "similarity NaN"),
        (QueryInput { mag_yaw: f64::INFINITY, ..query(11, 1.0, &good) }, "magnetometer yaw is inf"),
    ];
    for (q, msg) in cases {
        let e = step(&mut s, &map, &p, &q).unwrap_err().to_string();
        assert!(e.contains(msg), "{e} should contain {msg}");
        assert_eq!(s, before);
    }
    let e = step(&mut s, &map, &RefineParams { k: 0, ..p.clone() }, &query(11, 1.0, &good)).unwrap_err();
    assert!(matches!(e, RefineError::InvalidParam { name: "k", .. }));
    assert_eq!(s, before);
    // No candidates is not an error: nothing to rank.
    let out = step(&mut s, &map, &p, &query(11, 1.0, &[])).unwrap();
    assert!(out.ranking.is_empty() && out.estimate.is_none() && !out.trusted);
}

#[test]
fn params_defaults_serde_and_validation() {
    let p = RefineParams::default();
    assert_eq!(
        (p.k, p.window_len, p.r_m, p.lambda, p.window_m, p.align_segment_m),
        (30, 50, 30.0, 0.3, 250.0, 20.0)
    );
    assert_eq!((p.top_c, p.top_n, p.pf_k, p.scope), (100, 10, 120, Scope::Database));
    assert!(p.validate().is_ok());
    assert_eq!(p.candidates_needed(Refiner::Pf), 120);
    assert_eq!(p.candidates_needed(Refiner::Stpe), 100);
    let q: RefineParams = serde_json::from_str(r#"{"lambda": 0.5, "scope": "candidates"}"#).unwrap();
    assert_eq!((q.lambda, q.scope, q.k), (0.5, Scope::Candidates, 30));
    assert!(serde_json::from_str::<RefineParams>(r#"{"lamda": 0.5}"#).is_err());
    let bad = |f: fn(&mut RefineParams)| {
        let mut p = RefineParams::default();
        f(&mut p);
        p.validate().unwrap_err().to_string()
    };
    assert!(bad(|p| p.k = 0).contains("`k`: must be between 1 and 500, got 0"));
    assert!(bad(|p| p.lambda = 0.0).contains("`lambda`: must be in (0, 1], got 0"));
    assert!(bad(|p| p.lambda = 1.5).contains("`lambda`"));
    assert!(bad(|p| p.lambda = f64::NAN).contains("got NaN"));
    assert!(bad(|p| p.sigma_min_m = 0.0).contains("`sigma_min_m`"));
    assert!(bad(|p| p.window_m = -1.0).contains("`window_m`: must be in [0, 100000], got -1"));
    assert!(bad(|p| p.r_m = f64::INFINITY).contains("`r_m`"));
    assert!(bad(|p| p.pf_noise_m = -0.1).contains("`pf_noise_m`"));
    assert!(bad(|p| p.top_n = 0).contains("`top_n`"));
    assert!(bad(|p| p.trust_min_ratio = 0.5).contains("`trust_min_ratio`"));
    assert!(bad(|p| p.trust_max_spread = 0.0).contains("`trust_max_spread`"));
    assert!(bad(|p| p.trust_max_spread = f64::NAN).contains("`trust_max_spread`"));
    assert_eq!(serde_json::to_string(&Refiner::Pf).unwrap(), "\"pf\"");
}

/// Runs a synthetic session and returns (outputs, final state).
fn run(
    refiner: Refiner,
    p: &RefineParams,
    map: &MapIndex,
    route: &[synth::Pose],
    sens: &[(OdomPose, f64)],
    cands: &[Vec<Candidate>],
    seed: u64,
) -> (Vec<StepOutput>, SessionState) {
    let mut s = SessionState::new(refiner, seed);
    let outs = (0..route.len())
        .map(|t| {
            let (odom, mag) = sens[t];
            step(
                &mut s,
                map,
                p,
                &QueryInput { seq: 100 + t as u64, mag_yaw: mag, odom, candidates: &cands[t] },
            )
            .unwrap()
        })
        .collect();
    (outs, s)
}

fn recall_at_1(outs: &[StepOutput], route: &[synth::Pose], skip: usize) -> f64 {
    let hits = outs
        .iter()
        .zip(route)
        .skip(skip)
        .filter(|(o, p)| {
            o.ranking.first().is_some_and(|r| (r.centre[0] - p.pos[0]).hypot(r.centre[1] - p.pos[1]) <= 30.0)
        })
        .count();
    hits as f64 / (outs.len() - skip) as f64
}

struct Drive {
    map: MapIndex,
    route: Vec<synth::Pose>,
    sens: Vec<(OdomPose, f64)>,
    cands: Vec<Vec<Candidate>>,
}

fn drive(n: usize, model: CandidateModel, seed: u64) -> Drive {
    let sm = synth::road_map(3000, seed);
    let map = MapIndex::new(&sm.centres, synth::GRID_M).unwrap();
    let route = synth::drive(&sm, n, 5, seed);
    let noise = SensorModel {
        odom_rotation: 2.5,
        yaw_noise: 0.5f64.to_radians(),
        xy_noise: 0.2,
        mag_noise: 5f64.to_radians(),
    };
    let sens = synth::sensors(&route, &noise, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cands = route.iter().map(|p| synth::candidates(&map, p.pos, &model, &mut rng)).collect();
    Drive { map, route, sens, cands }
}

/// A 2 km drive on a 3,000-submap map, a query every 5 m. The true submap is in the top 30 with
/// probability 0.6 and first with probability 0.4 of that (single-query Recall@1 ≈ 0.24, the
/// paper's single-query level); everything else is random map submaps.
#[test]
fn synthetic_drive_stpe_beats_none_and_pf_sits_between() {
    let model = CandidateModel { c: 120, k: 30, p_hit: 0.6, p_top1: 0.4, neighbours: 2 };
    let d = drive(400, model, 11);
    let p = RefineParams { top_c: 120, ..Default::default() };
    let skip = 20;
    let (none, _) = run(Refiner::None, &p, &d.map, &d.route, &d.sens, &d.cands, 1);
    let (stpe, _) = run(Refiner::Stpe, &p, &d.map, &d.route, &d.sens, &d.cands, 1);
    let (pf, pf_state) = run(Refiner::Pf, &p, &d.map, &d.route, &d.sens, &d.cands, 1);
    let (rn, rs, rp) = (
        recall_at_1(&none, &d.route, skip),
        recall_at_1(&stpe, &d.route, skip),
        recall_at_1(&pf, &d.route, skip),
    );
    eprintln!("Recall@1 none {rn:.3} stpe {rs:.3} pf {rp:.3}");
    assert!((0.17..0.32).contains(&rn), "none {rn}");
    assert!(rs > 0.9, "stpe {rs}");
    assert!(rs > rn + 0.5);
    assert!(rp > rn + 0.04 && rp < rs - 0.3, "pf {rp}");
    let FilterState::Pf(pfs) = &pf_state.filter else { panic!() };
    assert!(pfs.restarts > 0);
    // Trusted answers are right far more often than the rest.
    let trusted: Vec<_> = stpe.iter().zip(&d.route).skip(skip).filter(|(o, _)| o.trusted).collect();
    let right = trusted
        .iter()
        .filter(|(o, p)| (o.ranking[0].centre[0] - p.pos[0]).hypot(o.ranking[0].centre[1] - p.pos[1]) <= 30.0)
        .count();
    eprintln!("stpe trusted {} of {}, {} right", trusted.len(), stpe.len() - skip, right);
    assert!(trusted.len() > (stpe.len() - skip) / 2);
    assert!(right as f64 / trusted.len() as f64 > 0.97);
    // The estimate is near the truth when right.
    let err: Vec<f64> = stpe
        .iter()
        .zip(&d.route)
        .skip(skip)
        .filter_map(|(o, p)| o.estimate.map(|e| (e.position[0] - p.pos[0]).hypot(e.position[1] - p.pos[1])))
        .filter(|&e| e <= 30.0)
        .collect();
    let mean = err.iter().sum::<f64>() / err.len() as f64;
    assert!(mean < 12.0, "mean estimate error {mean}");
}

/// Serialising the state mid-session and continuing from the copy gives identical results, and
/// PF noise depends on the seed only through (seed, seq).
#[test]
fn state_round_trips_and_steps_are_deterministic() {
    let model = CandidateModel { c: 120, k: 30, p_hit: 0.6, p_top1: 0.4, neighbours: 2 };
    let d = drive(80, model, 3);
    let p = RefineParams { top_c: 120, ..Default::default() };
    for refiner in [Refiner::Stpe, Refiner::Pf] {
        let (a, sa) = run(refiner, &p, &d.map, &d.route, &d.sens, &d.cands, 42);
        let (b, sb) = run(refiner, &p, &d.map, &d.route, &d.sens, &d.cands, 42);
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        // Persist after 40 queries and continue from the stored JSON. serde_json's default float
        // parser may be off by an ulp, so compare the continuation closely, not bit for bit;
        // two replicas reading the same JSON agree exactly.
        let mut s = SessionState::new(refiner, 42);
        for (t, want) in a.iter().enumerate() {
            if t == 40 {
                let json = serde_json::to_string(&s).unwrap();
                let (mut r1, mut r2): (SessionState, SessionState) =
                    (serde_json::from_str(&json).unwrap(), serde_json::from_str(&json).unwrap());
                for u in 40..80 {
                    let (odom, mag) = d.sens[u];
                    let q = QueryInput { seq: 100 + u as u64, mag_yaw: mag, odom, candidates: &d.cands[u] };
                    assert_eq!(
                        step(&mut r1, &d.map, &p, &q).unwrap(),
                        step(&mut r2, &d.map, &p, &q).unwrap()
                    );
                }
                s = serde_json::from_str(&json).unwrap();
            }
            let (odom, mag) = d.sens[t];
            let q = QueryInput { seq: 100 + t as u64, mag_yaw: mag, odom, candidates: &d.cands[t] };
            let o = step(&mut s, &d.map, &p, &q).unwrap();
            let ids = |o: &StepOutput| o.ranking.iter().map(|r| r.submap).collect::<Vec<_>>();
            assert_eq!(ids(&o), ids(want), "{refiner} query {t}");
            assert_eq!(
                (o.trusted, o.used_queries, o.particles),
                (want.trusted, want.used_queries, want.particles)
            );
            for (x, y) in o.ranking.iter().zip(&want.ranking) {
                assert!((x.score - y.score).abs() <= 1e-12 * y.score.abs().max(1e-300));
            }
        }
        if refiner == Refiner::Stpe {
            let FilterState::Stpe(st) = &s.filter else { panic!() };
            assert!(st.window.len() <= 50);
        }
    }
    let (_, s1) = run(Refiner::Pf, &p, &d.map, &d.route, &d.sens, &d.cands, 1);
    let (_, s2) = run(Refiner::Pf, &p, &d.map, &d.route, &d.sens, &d.cands, 2);
    assert_ne!(s1, s2);
    assert_ne!(pf::noise_seed(1, 5), pf::noise_seed(1, 6));
}

/// PF by hand: survival near the candidates, a restart when they jump, ranking by count.
#[test]
fn pf_survives_restarts_and_ranks_by_count() {
    let map = two_streets();
    // Two queries of evidence; the stability check (8 queries) has its own test.
    let p = RefineParams {
        pf_k: 4,
        pf_noise_m: 0.0,
        trust_min_used: 2,
        trust_stable_queries: 0,
        ..Default::default()
    };
    let mut s = SessionState::new(Refiner::Pf, 7);
    // Query 0 at x = 200 (id 10): candidates 10, 11, 12 on the street and 150 on the other.
    let c0 = [cand(&map, 150, 0.95), cand(&map, 10, 0.9), cand(&map, 11, 0.8), cand(&map, 12, 0.7)];
    let o = step(&mut s, &map, &p, &query(0, 0.0, &c0)).unwrap();
    assert_eq!(o.particles, 4);
    // Counts within 30 m: 10 → {10, 11}, 11 → {10, 11, 12}, 12 → {11, 12}, 150 → {150}.
    assert_eq!(
        o.ranking.iter().map(|r| (r.submap, r.score)).collect::<Vec<_>>(),
        vec![(11, 3.0), (10, 2.0), (12, 2.0), (150, 1.0)]
    );
    assert_eq!(o.ranking[0].share, Some(3.0 / 8.0));
    // Drive 20 m east: particles move to x = 220..260 and (1000, 1000) on the far street; candidates at
    // 11..13 keep the street particles and lose the far one.
    let c1 = [cand(&map, 12, 0.9), cand(&map, 13, 0.85), cand(&map, 11, 0.8), cand(&map, 190, 0.7)];
    let o = step(&mut s, &map, &p, &query(1, 20.0, &c1)).unwrap();
    assert_eq!((o.particles, o.pf_age), (3, 1));
    let FilterState::Pf(st) = &s.filter else { panic!() };
    assert_eq!(st.particles, vec![[220.0, 0.0], [240.0, 0.0], [260.0, 0.0]]);
    // 12 (x = 240) sees all three, 11 and 13 see two each; tie 13/11 broken by similarity.
    assert_eq!(o.ranking.iter().map(|r| r.submap).collect::<Vec<_>>(), vec![12, 13, 11, 190]);
    assert_eq!(o.ranking[3].score, 0.0);
    let e = o.estimate.unwrap();
    assert_eq!(e.position, [240.0, 0.0]);
    assert!((e.cov[0][0] - (800.0 / 3.0 + 400.0 / 12.0)).abs() < 1e-9);
    // The same query with a top similarity under the floor ranks the same, untrusted.
    let faint = step(&mut s.clone(), &map, &p, &query(2, 40.0, &[cand(&map, 13, 0.69), cand(&map, 14, 0.6)]))
        .unwrap();
    let o = step(&mut s, &map, &p, &query(2, 40.0, &[cand(&map, 13, 0.9), cand(&map, 14, 0.8)])).unwrap();
    assert_eq!(o.pf_age, 2);
    assert!(o.trusted, "no rival beyond 60 m and two queries survived");
    assert!(!faint.trusted);
    assert_eq!(
        faint.ranking.iter().map(|r| r.submap).collect::<Vec<_>>(),
        o.ranking.iter().map(|r| r.submap).collect::<Vec<_>>()
    );
    // Candidates jump to the far street: nobody survives, restart from them.
    let c3 = [cand(&map, 170, 0.9), cand(&map, 171, 0.8)];
    let o = step(&mut s, &map, &p, &query(3, 60.0, &c3)).unwrap();
    let FilterState::Pf(st) = &s.filter else { panic!() };
    assert_eq!((st.particles.clone(), st.age, st.restarts), (vec![[1380.0, 1000.0], [1400.0, 1000.0]], 0, 1));
    assert!(!o.trusted);
    assert_eq!(o.ranking[0].submap, 170);
}

/// Noise is applied: with σ = 1 m the particles spread but stay near the driven positions.
#[test]
fn pf_noise_is_seeded_gaussian() {
    let map = two_streets();
    let p = RefineParams { pf_k: 50, pf_noise_m: 1.0, ..Default::default() };
    let ids: Vec<u32> = (0..50).collect();
    let c: Vec<Candidate> = ids.iter().map(|&i| cand(&map, i, 0.9 - i as f32 * 0.001)).collect();
    let mut s = SessionState::new(Refiner::Pf, 99);
    step(&mut s, &map, &p, &query(0, 0.0, &c)).unwrap();
    step(&mut s, &map, &p, &query(1, 0.0, &c)).unwrap();
    let FilterState::Pf(st) = &s.filter else { panic!() };
    let dev: Vec<f64> =
        st.particles.iter().zip(&ids).map(|(q, &i)| q[1] - map.centre(i).unwrap()[1]).collect();
    let var = dev.iter().map(|d| d * d).sum::<f64>() / dev.len() as f64;
    assert_eq!(st.particles.len(), 50);
    assert!((0.5..1.6).contains(&var), "variance {var}");
}

/// Motion noise at the level the paper still tolerates (its table of motion-model noise: ±5° on
/// each increment's yaw, ±1 m on x and y) plus ±10° magnetometer noise, with a weaker retrieval
/// (true submap in the top 30 with probability 0.4): STPE still clearly beats the single query.
#[test]
fn synthetic_drive_with_motion_noise() {
    let model = CandidateModel { c: 120, k: 30, p_hit: 0.4, p_top1: 0.4, neighbours: 2 };
    let mut d = drive(400, model, 21);
    let noise = SensorModel {
        odom_rotation: -0.7,
        yaw_noise: 5f64.to_radians(),
        xy_noise: 1.0,
        mag_noise: 10f64.to_radians(),
    };
    d.sens = synth::sensors(&d.route, &noise, 21);
    let p = RefineParams { top_c: 120, ..Default::default() };
    let skip = 20;
    let (none, _) = run(Refiner::None, &p, &d.map, &d.route, &d.sens, &d.cands, 1);
    let (stpe, _) = run(Refiner::Stpe, &p, &d.map, &d.route, &d.sens, &d.cands, 1);
    let (pf, _) = run(Refiner::Pf, &p, &d.map, &d.route, &d.sens, &d.cands, 1);
    let (rn, rs, rp) = (
        recall_at_1(&none, &d.route, skip),
        recall_at_1(&stpe, &d.route, skip),
        recall_at_1(&pf, &d.route, skip),
    );
    let trusted: Vec<_> = stpe.iter().zip(&d.route).skip(skip).filter(|(o, _)| o.trusted).collect();
    let right = trusted
        .iter()
        .filter(|(o, p)| (o.ranking[0].centre[0] - p.pos[0]).hypot(o.ranking[0].centre[1] - p.pos[1]) <= 30.0)
        .count();
    eprintln!(
        "noisy: Recall@1 none {rn:.3} stpe {rs:.3} pf {rp:.3}; trusted {} right {right}",
        trusted.len()
    );
    assert!((0.12..0.24).contains(&rn), "none {rn}");
    assert!(rs > 0.9 && rs > rn + 0.6, "stpe {rs}");
    assert!(trusted.len() > 300 && right + 2 >= trusted.len());
    // PF's cloud dies whenever the truth misses the top K (60 % of queries here): it restarts
    // from the current candidates so often that it is no better than the single query.
    assert!(rp < rn + 0.05, "pf {rp}");
}

/// A perfect alias: a parallel street 1 km away whose submap shows up as often as the true one,
/// and moves with it. STPE cannot tell them apart, and the trust rule must say so.
#[test]
fn a_consistent_alias_is_not_trusted() {
    use rand::Rng;
    let map = two_streets();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let p = RefineParams::default();
    let mut s = SessionState::new(Refiner::Stpe, 0);
    let (mut trusted, mut right, mut n) = (0, 0, 0);
    for t in 0..120u64 {
        let x = 200.0 + 5.0 * t as f64;
        let truth = map.at_node(x, 0.0).unwrap();
        let alias = map.at_node(x, 1000.0).unwrap();
        let mut ids: Vec<u32> = Vec::new();
        while ids.len() < 30 {
            let id = rng.random_range(0..map.len() as u32);
            if id != truth && id != alias && !ids.contains(&id) {
                ids.push(id);
            }
        }
        for id in [truth, alias] {
            if rng.random_bool(0.6) {
                ids[rng.random_range(0..30)] = id;
            }
        }
        let c: Vec<Candidate> =
            ids.iter().enumerate().map(|(i, &id)| cand(&map, id, 0.9 - 0.01 * i as f32)).collect();
        let out = step(&mut s, &map, &p, &query(t, x - 200.0, &c)).unwrap();
        if t >= 20 {
            n += 1;
            trusted += usize::from(out.trusted);
            right += usize::from(out.ranking[0].centre[1] == 0.0);
        }
    }
    eprintln!("alias: top on the true street {right} of {n}, trusted {trusted}");
    assert!(trusted * 5 < n, "trusted {trusted} of {n}");
    assert!(right > n / 5 && right < n * 4 / 5, "{right} of {n}");
}

/// A flat estimate is not trusted: when the true street's candidate lands on a random node up
/// to 60 m from the truth (a submap that overlaps it), the density spreads over the top square
/// and the rule holds the answer back even where the top leads its rivals clearly; an exact
/// candidate stream gives sharp, trusted estimates. Trust never changes the ranking.
#[test]
fn a_flat_estimate_is_not_trusted() {
    use rand::Rng;
    let map = two_streets();
    // The rule before the stability check, so that only the spread tells the two apart.
    let strict = RefineParams {
        trust_min_used: 10,
        trust_min_ratio: 1.7,
        trust_stable_queries: 0,
        ..Default::default()
    };
    let open = RefineParams { trust_max_spread: 1.0, ..strict.clone() };
    assert_eq!(RefineParams::default().trust_max_spread, 0.96);
    for jitter in [0i32, 3] {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut a, mut b) = (SessionState::new(Refiner::Stpe, 0), SessionState::new(Refiner::Stpe, 0));
        let (mut trusted, mut held_back) = (0, 0);
        for t in 0..120u64 {
            let x = 200.0 + 5.0 * t as f64;
            let node = map.at_node(x, 0.0).unwrap() as i32 + rng.random_range(-jitter..=jitter);
            let mut ids: Vec<u32> = Vec::new();
            while ids.len() < 4 {
                let id = rng.random_range(101..map.len() as u32);
                if !ids.contains(&id) {
                    ids.push(id);
                }
            }
            ids[rng.random_range(0..4)] = node as u32;
            let c: Vec<Candidate> =
                ids.iter().enumerate().map(|(i, &id)| cand(&map, id, 0.9 - 0.01 * i as f32)).collect();
            let (oa, ob) = (
                step(&mut a, &map, &strict, &query(t, x - 200.0, &c)).unwrap(),
                step(&mut b, &map, &open, &query(t, x - 200.0, &c)).unwrap(),
            );
            assert_eq!((&oa.ranking, oa.margin, oa.estimate), (&ob.ranking, ob.margin, ob.estimate));
            let sd = spread(&strict, oa.estimate.as_ref());
            assert_eq!(oa.trusted, ob.trusted && sd <= 0.96, "query {t}: spread {sd}");
            if t >= 40 {
                trusted += usize::from(oa.trusted);
                held_back += usize::from(ob.trusted && !oa.trusted);
            }
        }
        eprintln!("jitter ±{jitter} nodes: trusted {trusted} of 80, held back for spread {held_back}");
        if jitter == 0 {
            assert!(trusted > 72 && held_back == 0);
        } else {
            assert!(held_back > 20, "held back {held_back}");
        }
    }
}

/// The persisted state stays small: the window is trimmed to L and a component is five numbers.
#[test]
fn state_stays_compact() {
    let model = CandidateModel { c: 120, k: 30, p_hit: 0.6, p_top1: 0.4, neighbours: 2 };
    let d = drive(120, model, 3);
    let p = RefineParams { top_c: 120, ..Default::default() };
    let (_, s) = run(Refiner::Stpe, &p, &d.map, &d.route, &d.sens, &d.cands, 42);
    let FilterState::Stpe(st) = &s.filter else { panic!() };
    let comps: usize = st.window.iter().map(|q| q.comps.len()).sum();
    let json = serde_json::to_string(&s).unwrap().len();
    // 50 queries of up to 30 components (random clutter is mostly singletons) at ~50 bytes each.
    assert!(st.window.len() == 50 && comps <= 1500, "{} queries, {comps} components", st.window.len());
    assert!(json < 75_000, "{json} bytes");
    let (_, s) = run(Refiner::Pf, &p, &d.map, &d.route, &d.sens, &d.cands, 42);
    assert!(serde_json::to_string(&s).unwrap().len() < 6_000);
}

#[test]
fn window_components_are_bounded() {
    // ⌈λ·L⌉ × K bounds an STPE step's work: 300 × 100 = 30,000 components are refused, while the
    // defaults (15 × 30) and the largest allowed K with the default window pass.
    let mut p = RefineParams { lambda: 1.0, window_len: 300, k: 100, ..Default::default() };
    let e = p.validate().unwrap_err();
    assert!(matches!(e, RefineError::InvalidParam { name: "k", .. }), "{e}");
    p.window_len = 200;
    assert!(p.validate().is_ok());
    assert!(RefineParams::default().validate().is_ok());
    assert!(RefineParams { k: 500, ..Default::default() }.validate().is_ok());
}

/// `road_map` with its holes and a 400 m margin filled: the same ids for its centres (the
/// candidates), then every other node of its extent and of the margin.
fn filled_map(road_map: &MapIndex) -> MapIndex {
    let mut centres = road_map.centres().to_vec();
    let on_road: std::collections::HashSet<(i64, i64)> =
        centres.iter().map(|c| ((c[0] / 20.0).round() as i64, (c[1] / 20.0).round() as i64)).collect();
    let (x1, y1) = centres.iter().fold((0.0f64, 0.0f64), |(x, y), c| (x.max(c[0]), y.max(c[1])));
    for iy in -20..=(y1 / 20.0) as i64 + 20 {
        for ix in -20..=(x1 / 20.0) as i64 + 20 {
            if !on_road.contains(&(ix, iy)) {
                centres.push([20.0 * ix as f64, 20.0 * iy as f64]);
            }
        }
    }
    MapIndex::new(&centres, 20.0).unwrap()
}

/// `stpe-recover` is STPE while its estimate stays supported and the track on the map: with the
/// cut out of reach, the snap, the hold and the rank weights off and the road map's holes and
/// margins filled with submaps (so no window query is ever put off the map), every ranking
/// equals `stpe`'s bit for bit.
#[test]
fn stpe_recover_without_a_cut_is_stpe() {
    let model = CandidateModel { c: 120, k: 30, p_hit: 0.6, p_top1: 0.4, neighbours: 2 };
    let d = drive(200, model, 12);
    let full = filled_map(&d.map);
    let p = RefineParams {
        top_c: 120,
        recover_k: 30,
        recover_lambda: 0.3,
        recover_disagree_m: 100_000.0,
        recover_snap_m: 0.0,
        recover_hold_m: 0.0,
        recover_rank_weights: false,
        ..Default::default()
    };
    let (stpe, _) = run(Refiner::Stpe, &p, &full, &d.route, &d.sens, &d.cands, 1);
    let (rec, s) = run(Refiner::StpeRecover, &p, &full, &d.route, &d.sens, &d.cands, 1);
    for (a, b) in stpe.iter().zip(&rec) {
        assert_eq!(a.ranking, b.ranking);
        assert_eq!((a.trusted, a.estimate), (b.trusted, b.estimate));
    }
    let FilterState::StpeRecover(st) = &s.filter else { panic!() };
    assert_eq!(st.cuts, 0);
    assert_eq!(rec[0].refiner, Refiner::StpeRecover);
}

/// A look-alike lock-in: for 300 m (a query every 5 m) the candidates show only two places on
/// the parallel street, first by turns (so the wrong estimate is never trusted, by member counts
/// or by rank), then only the true one. STPE
/// needs about half of its 250 m window to turn over; `stpe-recover` cuts its window once its
/// estimate has gone unsupported for more than 25 m.
#[test]
fn stpe_recover_leaves_a_look_alike_sooner_than_stpe() {
    let map = two_streets();
    let p = RefineParams::default();
    let switch = 60u64;
    let first_right = |refiner: Refiner| -> (u64, SessionState) {
        let mut s = SessionState::new(refiner, 1);
        let mut first = None;
        for t in 0..160u64 {
            let x = 5.0 * t as f64;
            let node = (x / 20.0).round() as u32;
            let alias = 101 + (node + 30) % 101;
            let c = if t < switch {
                let (a, b) = if t % 2 == 0 { (101 + node, alias) } else { (alias, 101 + node) };
                vec![cand(&map, a, 0.9), cand(&map, b, 0.89)]
            } else {
                vec![cand(&map, node, 0.9)]
            };
            let out = step(&mut s, &map, &p, &query(t, x, &c)).unwrap();
            let on_truth = out.ranking.first().is_some_and(|r| r.centre[1] == 0.0);
            if t < switch {
                assert!(!on_truth, "query {t}: the look-alike is all there is");
                assert!(t < 10 || !out.trusted, "query {t}: two look-alikes are never a clear winner");
            } else if on_truth && first.is_none() {
                first = Some(t - switch);
            } else if first.is_some() {
                assert!(on_truth, "query {t}: {refiner} stays right once recovered");
            }
        }
        (first.expect("recovers within 100 queries"), s)
    };
    let (stpe, _) = first_right(Refiner::Stpe);
    let (rec, s) = first_right(Refiner::StpeRecover);
    eprintln!("queries after the switch until right: stpe {stpe}, stpe-recover {rec}");
    assert!(rec <= 7, "stpe-recover took {rec} queries");
    assert!(stpe >= rec + 8, "stpe took {stpe} queries, stpe-recover {rec}");
    let FilterState::StpeRecover(st) = &s.filter else { panic!() };
    assert_eq!(st.cuts, 1, "one cut, at the switch");
}

/// A look-alike trusted at a drive's start: on a map with room for a window, for the first
/// `switch` queries (a query every 5 m) the candidates show only the parallel street 1 km away,
/// so STPE trusts it after a window's worth of queries; then only the true street. While its
/// trusted answers have agreed over less than half of `recover_hold_confirmed_m` (100 m), the
/// trusted look-alike is cut like an untrusted one once it has gone unsupported for 25 m; a
/// confirmed one is not second-guessed.
///
/// Against a trusted answer the cut's alternative must be the query's own first candidate
/// (`truth_second`: the truth is only second, behind a candidate that jumps). Returns the
/// queries after the switch until the first right answer, and the cuts.
fn start_on_a_trusted_look_alike(p: &RefineParams, switch: u64, truth_second: bool) -> (u64, u32) {
    let streets = two_streets();
    let map = filled_map(&streets);
    assert!(p.room_for_window(map.len(), map.grid_m()));
    let mut s = SessionState::new(Refiner::StpeRecover, 1);
    let mut first = None;
    for t in 0..switch + 200 {
        let x = 5.0 * t as f64;
        let node = (x / 20.0).round() as u32;
        let c = if t < switch {
            vec![cand(&map, 101 + node, 0.9)]
        } else if truth_second {
            // Behind a first candidate that jumps between unrelated places.
            vec![cand(&map, 202 + (t as u32 * 97) % 5000, 0.9), cand(&map, node, 0.89)]
        } else {
            vec![cand(&map, node, 0.9)]
        };
        let out = step(&mut s, &map, p, &query(t, x, &c)).unwrap();
        let on_truth = out.ranking.first().is_some_and(|r| r.centre[1] == 0.0);
        if t < switch {
            assert!(!on_truth, "query {t}: the look-alike is all there is");
            assert!(t < 25 || out.trusted, "query {t}: a clear winner over a window's worth of queries");
        } else if on_truth && first.is_none() {
            first = Some(t - switch);
        }
    }
    let FilterState::StpeRecover(st) = &s.filter else { panic!() };
    (first.expect("recovers within 200 queries"), st.cuts)
}

#[test]
fn stpe_recover_cuts_a_trusted_look_alike_until_a_fix_is_confirmed() {
    let p = RefineParams::default();
    // Trusted after a window's worth of queries, so when the cut may first fire (25 m after the
    // switch at query 32) its run of agreeing answers is short of 100 m (at 40 it is not).
    let (unconfirmed, cuts) = start_on_a_trusted_look_alike(&p, 32, false);
    // The same with the confirmation off: a trusted answer is never second-guessed.
    let off = RefineParams { recover_hold_confirmed_m: 0.0, ..p.clone() };
    let (never_cut, cuts_off) = start_on_a_trusted_look_alike(&off, 32, false);
    // At query 120 the look-alike has agreed with itself over ~480 m: a confirmed fix.
    let (confirmed, _) = start_on_a_trusted_look_alike(&p, 120, false);
    let (second, _) = start_on_a_trusted_look_alike(&p, 32, true);
    eprintln!(
        "queries after the switch until right: unconfirmed {unconfirmed} ({cuts} cuts), \
         rule off {never_cut} ({cuts_off} cuts), confirmed {confirmed}, the truth second {second}"
    );
    assert!(cuts >= 1 && unconfirmed <= 10, "unconfirmed: {unconfirmed} queries, {cuts} cuts");
    assert!(never_cut >= unconfirmed + 10, "rule off: {never_cut} queries");
    assert!(confirmed >= unconfirmed + 10, "confirmed: {confirmed} queries");
    assert!(second >= unconfirmed + 10, "the truth second: {second} queries");
}

/// A stretch where the queries see nothing: on the street y = 0 the candidates show the true
/// submap for 40 queries (200 m; trusted well before its end), then for 60 queries (300 m) one
/// unrelated submap each, scattered over the parallel street, then the truth again. STPE's
/// window carries the truth for a while, then follows the noise; `stpe-recover` answers its last
/// trusted answer moved on by the track through most of the stretch (here until an answer in
/// the noise is trusted near its end).
#[test]
fn stpe_recover_dead_reckons_through_a_blind_stretch() {
    let map = two_streets();
    let right = |refiner: Refiner, p: &RefineParams| -> Vec<bool> {
        let mut s = SessionState::new(refiner, 1);
        (0..120u64)
            .map(|t| {
                let x = 5.0 * t as f64;
                let node = (x / 20.0).round() as u32;
                let c = if (40..100).contains(&t) {
                    vec![cand(&map, 101 + (node * 37 + t as u32 * 11) % 101, 0.9)]
                } else {
                    vec![cand(&map, node, 0.9)]
                };
                let out = step(&mut s, &map, p, &query(t, x, &c)).unwrap();
                out.ranking.first().is_some_and(|r| (r.centre[0] - x).abs() <= 30.0 && r.centre[1] == 0.0)
            })
            .collect()
    };
    let p = RefineParams::default();
    let (stpe, rec) = (right(Refiner::Stpe, &p), right(Refiner::StpeRecover, &p));
    // Without the hold, stpe-recover's cut follows the noise too.
    let off = right(Refiner::StpeRecover, &RefineParams { recover_hold_m: 0.0, ..p.clone() });
    let blind = |v: &[bool]| v[40..100].iter().filter(|&&b| b).count();
    eprintln!(
        "right in the blind stretch (of 60): stpe {}, stpe-recover {}, without the hold {}",
        blind(&stpe),
        blind(&rec),
        blind(&off)
    );
    assert!(blind(&rec) >= 50 && blind(&stpe) + 10 <= blind(&rec), "stpe {stpe:?}, stpe-recover {rec:?}");
    assert!(blind(&off) + 10 <= blind(&rec), "without the hold: {off:?}");
    assert!(rec[110..].iter().all(|&b| b), "stpe-recover right again 50 m after the stretch: {rec:?}");
}

/// A map not much larger than the window: a 180 m square (81 submaps) that the vehicle
/// enters after 250 m of driving off it, where every query's candidates were noise spread over
/// the square. On the map the true submap and its neighbours are the first candidates. STPE keeps the noise of the
/// queries made off the map for most of the way across. `stpe-recover` drops the queries the
/// track puts off the map and is right from 45 m on the map; for the queries before that, the
/// vehicle has just driven onto the map if it is at the first candidate, and it answers with
/// that query's own ranking, so it is right from the first query on the map.
#[test]
fn stpe_recover_prunes_queries_made_off_a_small_map() {
    let centres: Vec<[f64; 2]> =
        (0..81).map(|i| [1000.0 + 20.0 * (i % 9) as f64, 20.0 * (i / 9) as f64]).collect();
    let map = MapIndex::new(&centres, 20.0).unwrap();
    // The disagreement cut out of reach, and first without the entry rule: the pruning alone.
    let p = RefineParams { recover_disagree_m: 100_000.0, recover_entry_queries: 0, ..Default::default() };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let queries: Vec<(f64, Vec<Candidate>)> = (0..86u64)
        .map(|t| {
            let x = 5.0 * t as f64 + 750.0; // on the map (x ≥ 1000 − 10) from t = 48
            let mut ids: Vec<u32> = (0..81).collect();
            ids.shuffle(&mut rng);
            if x >= 990.0 {
                // The true submap and its four neighbours first, as a real query's look.
                let truth = [x.clamp(1000.0, 1160.0), 80.0];
                let d =
                    |i: &u32| (centres[*i as usize][0] - truth[0]).hypot(centres[*i as usize][1] - truth[1]);
                let mut near: Vec<u32> = (0..81).filter(|i| d(i) <= 20.5).collect();
                near.sort_by(|a, b| d(a).total_cmp(&d(b)));
                put_first(&mut ids, &near);
            }
            (x, ranked(&map, &ids, 30))
        })
        .collect();
    let right_on_map = |refiner: Refiner, p: &RefineParams| -> Vec<bool> {
        let mut s = SessionState::new(refiner, 1);
        let mut right = Vec::new();
        for (t, (x, c)) in queries.iter().enumerate() {
            let q = QueryInput {
                seq: t as u64,
                mag_yaw: 0.0,
                odom: OdomPose { x: *x - 750.0, y: 80.0, yaw: 0.0 },
                candidates: c,
            };
            let out = step(&mut s, &map, p, &q).unwrap();
            if *x >= 990.0 {
                let top = out.ranking.first().map(|r| r.centre).unwrap();
                right.push((top[0] - x).hypot(top[1] - 80.0) <= 30.0);
            }
        }
        right
    };
    let (stpe, rec) = (right_on_map(Refiner::Stpe, &p), right_on_map(Refiner::StpeRecover, &p));
    let share = |v: &[bool]| v.iter().filter(|&&b| b).count() as f64 / v.len() as f64;
    eprintln!("right on the map: stpe {:.2}, stpe-recover {:.2} of {}", share(&stpe), share(&rec), rec.len());
    assert!(rec.iter().skip(9).all(|&b| b), "stpe-recover from the tenth query on the map (45 m): {rec:?}");
    assert!(!rec.iter().take(9).all(|&b| b), "the pruning alone misses some of the first queries: {rec:?}");
    assert!(share(&stpe) < 0.6 && share(&rec) > share(&stpe) + 0.3, "stpe {stpe:?}");
    // With the entry rule (the default), right from the first query on the map.
    let p = RefineParams { recover_entry_queries: RefineParams::default().recover_entry_queries, ..p };
    assert_eq!((p.recover_entry_queries, p.recover_entry_support), (50, 0.3));
    // With the evidence and ratio of the rule before the stability check (10, 1.7), right from
    // the first query on the map.
    let strict = RefineParams { trust_min_used: 10, trust_min_ratio: 1.7, ..p.clone() };
    let entering = right_on_map(Refiner::StpeRecover, &strict);
    assert!(entering.iter().all(|&b| b), "stpe-recover with the entry rule: {entering:?}");
    // With the defaults (8, 1.5) STPE's answer on the fourth query is trusted by the rule
    // `stpe-recover` reads (without the stability check, which holds it back in the reported
    // flag), so the entry rule leaves that one query to STPE. The benchmark's rows gained with
    // them (reports/accuracy/robust/README.md); this is the price, one query.
    let entering = right_on_map(Refiner::StpeRecover, &p);
    assert!(entering.iter().filter(|&&b| !b).count() <= 1, "stpe-recover with the entry rule: {entering:?}");
}

/// The entry rule needs the window to leave the map under the first candidate: on a map that
/// holds the whole track (the road map of `drive` and a margin), no step answers with the
/// single query's ranking, whatever `recover_entry_queries` is.
#[test]
fn stpe_recover_entry_rule_leaves_a_map_that_holds_the_track_alone() {
    let model = CandidateModel { c: 120, k: 30, p_hit: 0.6, p_top1: 0.4, neighbours: 2 };
    let d = drive(120, model, 3);
    let full = filled_map(&d.map);
    let base = RefineParams { top_c: 120, recover_disagree_m: 100_000.0, ..Default::default() };
    let (off, _) = run(
        Refiner::StpeRecover,
        &RefineParams { recover_entry_queries: 0, ..base.clone() },
        &full,
        &d.route,
        &d.sens,
        &d.cands,
        1,
    );
    let (on, _) = run(
        Refiner::StpeRecover,
        &RefineParams { recover_entry_queries: 1_000, ..base },
        &full,
        &d.route,
        &d.sens,
        &d.cands,
        1,
    );
    for (a, b) in off.iter().zip(&on) {
        assert_eq!(a.ranking, b.ranking);
    }
    assert!(RefineParams { recover_entry_queries: 1_001, ..Default::default() }.validate().is_err());
}

#[test]
fn stpe_recover_caps_k_on_small_maps_and_round_trips() {
    assert_eq!(recover::effective_k(30, 71), 7);
    assert_eq!(recover::effective_k(30, 20), 3);
    assert_eq!(recover::effective_k(30, 77_602), 30);
    assert_eq!(recover::effective_k(2, 71), 2);
    // On a 71-submap street the window's mixtures come from 7 candidates per query.
    let c: Vec<[f64; 2]> = (0..71).map(|i| [20.0 * i as f64, 0.0]).collect();
    let map = MapIndex::new(&c, 20.0).unwrap();
    let cands: Vec<Candidate> = (0..30u32).map(|i| cand(&map, i, 0.9 - i as f32 * 0.01)).collect();
    let mut s = SessionState::new(Refiner::StpeRecover, 1);
    step(&mut s, &map, &RefineParams { recover_k: 30, ..Default::default() }, &query(0, 0.0, &cands))
        .unwrap();
    let w = s.filter.stpe_window().unwrap();
    let weight: f64 = w.window[0].comps.iter().map(|c| c.a).sum();
    assert!((weight - 1.0).abs() < 1e-9, "A_m = N_m / K sums to one");
    let n: usize = w.window[0].comps.len();
    assert!(n <= 7, "{n} components from 7 candidates");
    assert!(w.window[0].comps.iter().all(|c| c.mu[0] <= 20.0 * 6.0 + 1e-9), "only the first 7 candidates");
    // The name and the state serialise and read back.
    assert_eq!(serde_json::to_string(&Refiner::StpeRecover).unwrap(), "\"stpe-recover\"");
    assert_eq!("STPE-Recover".parse::<Refiner>().unwrap(), Refiner::StpeRecover);
    let json = serde_json::to_string(&s).unwrap();
    assert_eq!(serde_json::from_str::<SessionState>(&json).unwrap(), s);
    assert_eq!(s.refiner(), Refiner::StpeRecover);
}

/// `stpe-recover` clusters `recover_k` candidates per query, whatever STPE's `k` says, and asks
/// the index for at least that many; `stpe` keeps `k`.
#[test]
fn stpe_recover_clusters_recover_k_candidates() {
    let c: Vec<[f64; 2]> = (0..400).map(|i| [20.0 * i as f64, 0.0]).collect();
    let map = MapIndex::new(&c, 20.0).unwrap();
    // Candidates 60 m apart: one DBSCAN cluster each.
    let cands: Vec<Candidate> = (0..40u32).map(|i| cand(&map, 3 * i, 0.9 - i as f32 * 0.01)).collect();
    let components = |refiner: Refiner, p: &RefineParams| {
        let mut s = SessionState::new(refiner, 1);
        step(&mut s, &map, p, &query(0, 0.0, &cands)).unwrap();
        s.filter.stpe_window().unwrap().window[0].comps.len()
    };
    let d = RefineParams::default();
    assert_eq!((d.k, d.recover_k), (30, 7));
    assert_eq!(components(Refiner::StpeRecover, &d), 7);
    assert_eq!(components(Refiner::StpeRecover, &RefineParams { k: 3, ..d.clone() }), 7);
    assert_eq!(components(Refiner::StpeRecover, &RefineParams { recover_k: 12, ..d.clone() }), 12);
    assert_eq!(components(Refiner::Stpe, &d), 30);
    let p = RefineParams { top_c: 5, recover_k: 40, ..d.clone() };
    assert_eq!((p.candidates_needed(Refiner::StpeRecover), p.candidates_needed(Refiner::Stpe)), (40, 30));
    // The mixture bound holds for either K.
    let big = RefineParams { recover_k: 500, window_len: 100, lambda: 1.0, ..d.clone() };
    assert!(matches!(big.validate(), Err(RefineError::InvalidParam { name: "recover_k", .. })), "{big:?}");
    assert!(RefineParams { recover_k: 200, ..big }.validate().is_ok());
}

/// `stpe-recover` sums every query of its window (`recover_lambda` 1) on a map with room for a
/// window, `lambda`'s 0.3 of them on a smaller one, while the trust rule counts the used queries
/// as `lambda` would on both: the first trusted answer comes no sooner than with λ = 0.3.
#[test]
fn stpe_recover_sums_the_whole_window_where_the_map_has_room_and_trusts_as_lambda_would() {
    let d = RefineParams::default();
    assert_eq!((d.lambda, d.recover_lambda), (0.3, 1.0));
    // The window's reach, a 2·250 m square on the 20 m grid: 625 submaps.
    assert_eq!(d.window_lambda(Refiner::StpeRecover, 625, 20.0), 1.0);
    assert_eq!(d.window_lambda(Refiner::StpeRecover, 624, 20.0), 0.3);
    assert_eq!(d.window_lambda(Refiner::StpeRecover, 157, 40.0), 1.0);
    assert_eq!(d.window_lambda(Refiner::Stpe, 77_602, 20.0), 0.3);
    // A query every 5 m along a street; the truth's submap first, then three random places
    // farther than 1 km (which do not move with the track).
    let run = |submaps: usize, p: &RefineParams| {
        let c: Vec<[f64; 2]> = (0..submaps).map(|i| [20.0 * i as f64, 0.0]).collect();
        let map = MapIndex::new(&c, 20.0).unwrap();
        let mut s = SessionState::new(Refiner::StpeRecover, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (0..60u64)
            .map(|t| {
                let x = 5.0 * t as f64;
                let here = (x / 20.0).round() as u32;
                let mut ids = vec![here];
                while ids.len() < 4 {
                    let far = rng.random_range(here + 50..submaps as u32);
                    if !ids.contains(&far) {
                        ids.push(far);
                    }
                }
                let out = step(&mut s, &map, p, &query(t, x, &ranked(&map, &ids, 4))).unwrap();
                assert_eq!(out.trust_evidence, stpe::used_count(out.window_queries, p.lambda));
                (out.window_queries, out.used_queries, out.trusted)
            })
            .collect::<Vec<_>>()
    };
    let first_trusted = |o: &[(usize, usize, bool)]| o.iter().position(|q| q.2);
    let (large, small) = (run(700, &d), run(600, &d));
    for &(n, used, _) in &large {
        assert_eq!(used, n, "λ = 1 on a map with room for the window");
    }
    for &(n, used, _) in &small {
        assert_eq!(used, stpe::used_count(n, 0.3), "λ = 0.3 on a smaller map");
    }
    let at_lambda = run(700, &RefineParams { recover_lambda: 0.3, ..d.clone() });
    assert!(at_lambda.iter().zip(&large).all(|(a, b)| a.0 == b.0));
    let first = first_trusted(&large).expect("trusted once the window holds enough queries");
    assert_eq!(Some(first), first_trusted(&at_lambda));
    // Trust needs `trust_min_used` (8) queries counted as λ = 0.3 counts them: 24 in the window.
    assert!(
        large[first].0 >= 24 && stpe::used_count(large[first].0, 0.3) >= d.trust_min_used,
        "{:?}",
        large[first]
    );
    // Counting the window itself would have trusted after 8 queries.
    let uncounted = run(700, &RefineParams { lambda: 1.0, ..d.clone() });
    assert!(first_trusted(&uncounted).unwrap() < first);
    // recover_lambda is bounded, and bounds the mixtures with recover_k.
    for bad in [0.0, -0.1, 1.01, f64::NAN] {
        let p = RefineParams { recover_lambda: bad, ..d.clone() };
        assert!(
            matches!(p.validate(), Err(RefineError::InvalidParam { name: "recover_lambda", .. })),
            "{bad}"
        );
    }
    let wide = RefineParams { recover_k: 300, window_len: 100, ..d.clone() };
    assert!(matches!(wide.validate(), Err(RefineError::InvalidParam { name: "recover_k", .. })));
    assert!(RefineParams { recover_lambda: 0.3, ..wide }.validate().is_ok());
}

#[test]
fn stpe_recover_parameters_are_bounded() {
    for p in [
        RefineParams { recover_k: 0, ..Default::default() },
        RefineParams { recover_k: 501, ..Default::default() },
        RefineParams { recover_support_k: 0, ..Default::default() },
        RefineParams { recover_support_k: 5_001, ..Default::default() },
        RefineParams { recover_disagree_m: f64::NAN, ..Default::default() },
        RefineParams { recover_disagree_m: -1.0, ..Default::default() },
        RefineParams { recover_keep_m: f64::INFINITY, ..Default::default() },
        RefineParams { recover_keep_m: 1e9, ..Default::default() },
        RefineParams { recover_hold_confirmed_m: -1.0, ..Default::default() },
        RefineParams { recover_hold_confirmed_m: f64::NAN, ..Default::default() },
        RefineParams { recover_hold_confirmed_m: 1e8, ..Default::default() },
    ] {
        assert!(matches!(p.validate(), Err(RefineError::InvalidParam { .. })), "{p:?}");
    }
}

/// A vehicle that drives off the end of the map keeps the mixtures of its last queries on the
/// map, which the track shifts onto where it now is, off the map. The nearest submap on the map
/// then wins by a clear margin, and without the mode check it is trusted although the truth is
/// beyond the correctness radius of every submap; with it (the default), no answer is trusted
/// once the vehicle is off the map, and every answer on the map keeps its flag.
#[test]
fn stpe_does_not_trust_an_answer_once_the_vehicle_has_left_the_map() {
    // Ten parallel streets 200 m apart, x = 0..=2000 on the 20 m grid; ids 0..=100 on y = 0.
    let centres: Vec<[f64; 2]> =
        (0..10).flat_map(|s| (0..=100).map(move |i| [20.0 * i as f64, 200.0 * s as f64])).collect();
    let map = MapIndex::new(&centres, 20.0).unwrap();
    let nearest = |x: f64| (x / 20.0).round().clamp(0.0, 100.0) as u32;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // A query every 2.5 m along y = 0 from x = 0 to 2600; the street (and the map) ends at 2000
    // (at 5 m, the clutter of the queries made off the map ends the trust sooner).
    let queries: Vec<(f64, Vec<Candidate>)> = (0..=1040u64)
        .map(|t| {
            let x = 2.5 * t as f64;
            let mut ids: Vec<u32> = (0..map.len() as u32).collect();
            ids.shuffle(&mut rng);
            if x <= 2000.0 {
                let n = nearest(x);
                put_first(&mut ids, &[n.saturating_sub(1), n, (n + 1).min(100)]);
            }
            (x, ranked(&map, &ids, 30))
        })
        .collect();
    let flags = |p: &RefineParams| -> Vec<(f64, bool, Option<bool>)> {
        let mut s = SessionState::new(Refiner::Stpe, 1);
        queries
            .iter()
            .enumerate()
            .map(|(t, (x, c))| {
                let out = step(&mut s, &map, p, &query(t as u64, *x, c)).unwrap();
                (*x, out.trusted, out.mode_on_map)
            })
            .collect()
    };
    let (with, without) = (
        flags(&RefineParams::default()),
        flags(&RefineParams { trust_mode_on_map: false, ..Default::default() }),
    );
    // Off the map: the truth more than r = 30 m from the last submap centre (x = 2000).
    let off = |x: f64| x > 2030.0;
    let trusted_off = |v: &[(f64, bool, Option<bool>)]| v.iter().filter(|(x, t, _)| off(*x) && *t).count();
    eprintln!(
        "trusted off the map: {} without the check, {} with it",
        trusted_off(&without),
        trusted_off(&with)
    );
    assert!(trusted_off(&without) >= 3, "the failure this check is for");
    assert!(
        with.iter().all(|(x, t, _)| !(*x > 2045.0 && *t)),
        "trusted beyond the map: {:?}",
        with.iter().filter(|(x, t, _)| off(*x) && *t).collect::<Vec<_>>()
    );
    // On the map, away from its end, the check changes no flag, and most answers are trusted.
    let inner: Vec<_> = with.iter().zip(&without).filter(|(a, _)| a.0 <= 1950.0).collect();
    assert!(inner.iter().all(|(a, b)| a.1 == b.1 && a.2 == Some(true)), "{inner:?}");
    assert!(inner.iter().filter(|(a, _)| a.1).count() > inner.len() * 3 / 4);
}

/// The entry rule's support check: on a map much larger than the window, a wrong first
/// candidate at the map's western edge, with the vehicle driving east, puts most of the window
/// off the map, as a vehicle that has just driven onto the map would. The few window queries it
/// leaves on the map saw nothing there (their candidates are at their true places and on a
/// distant row), so the step keeps STPE's answer; without the support check (the count alone)
/// it answers with the wrong candidate.
#[test]
fn stpe_recover_entry_rule_needs_support_under_the_first_candidate() {
    // x = 0..=2400, y = -200..=200 on the 20 m grid.
    let centres: Vec<[f64; 2]> =
        (0..21).flat_map(|r| (0..=120).map(move |i| [20.0 * i as f64, 20.0 * r as f64 - 200.0])).collect();
    let map = MapIndex::new(&centres, 20.0).unwrap();
    let id_at = |x: f64, y: f64| ((y + 200.0) / 20.0).round() as u32 * 121 + (x / 20.0).round() as u32;
    let wrong_first = id_at(0.0, 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    // East along y = 0 from x = 800, a query every 5 m; every 10th query from the 60th on sees
    // the western edge first.
    let queries: Vec<(f64, Vec<Candidate>)> = (0..160u64)
        .map(|t| {
            let x = 800.0 + 5.0 * t as f64;
            let n = id_at(x, 0.0);
            let mut ids = vec![n, n - 1, n + 1];
            let mut far: Vec<u32> = (0..=120).map(|i| id_at(20.0 * i as f64, 200.0)).collect();
            far.shuffle(&mut rng);
            ids.extend(far.into_iter().take(27));
            if t >= 60 && t % 10 == 0 {
                ids.insert(0, wrong_first);
                ids.pop();
            }
            (x, ranked(&map, &ids, ids.len()))
        })
        .collect();
    let tops = |refiner: Refiner, p: &RefineParams| -> Vec<u32> {
        let mut s = SessionState::new(refiner, 1);
        queries
            .iter()
            .enumerate()
            .map(|(t, (x, c))| {
                step(&mut s, &map, p, &query(t as u64, *x - 800.0, c)).unwrap().ranking[0].submap
            })
            .collect()
    };
    let p = RefineParams { recover_disagree_m: 100_000.0, trust_min_used: 1_000, ..Default::default() };
    let (stpe, with) = (tops(Refiner::Stpe, &p), tops(Refiner::StpeRecover, &p));
    let without = tops(Refiner::StpeRecover, &RefineParams { recover_entry_support: 0.0, ..p.clone() });
    let edge_steps: Vec<usize> = (60..160).step_by(10).collect();
    for &t in &edge_steps {
        assert_ne!(stpe[t], wrong_first, "STPE keeps the true place at query {t}");
        assert_eq!(with[t], stpe[t], "with the support check, query {t}");
        assert_eq!(without[t], wrong_first, "the count alone takes the edge at query {t}");
    }
}

/// The similarity floor: the drive of `straight_drive_stacks_the_shifted_mixtures_at_the_truth`
/// with every similarity below 0.7 ranks the same but is trusted only without the floor, for
/// both STPE refiners (PF: `pf_survives_restarts_and_ranks_by_count`).
#[test]
fn a_query_that_looks_like_nothing_on_the_map_is_not_trusted() {
    let map = two_streets();
    let last = |refiner: Refiner, sims: (f32, f32), floor: f64| {
        let p = RefineParams {
            k: 2,
            lambda: 1.0,
            sigma_min_m: 10.0,
            trust_min_similarity: floor,
            ..Default::default()
        };
        let mut s = SessionState::new(refiner, 1);
        let mut out = None;
        for t in 0..12u64 {
            let decoy = 101 + ((t * 37) % 101) as u32;
            let c = [cand(&map, decoy, sims.0), cand(&map, 10 + t as u32, sims.1)];
            out = Some(step(&mut s, &map, &p, &query(t, 20.0 * t as f64, &c)).unwrap());
        }
        out.unwrap()
    };
    assert_eq!(RefineParams::default().trust_min_similarity, 0.7);
    for refiner in [Refiner::Stpe, Refiner::StpeRecover] {
        let sharp = last(refiner, (0.9, 0.8), 0.7);
        let faint = last(refiner, (0.69, 0.6), 0.7);
        let unfloored = last(refiner, (0.69, 0.6), -1.0);
        assert!(sharp.trusted && !faint.trusted && unfloored.trusted, "{refiner}");
        let ids = |o: &StepOutput| o.ranking.iter().map(|r| r.submap).collect::<Vec<_>>();
        assert_eq!(ids(&faint), ids(&unfloored));
        assert_eq!(ids(&faint)[0], 21);
    }
    assert!(RefineParams { trust_min_similarity: 1.5, ..Default::default() }.validate().is_err());
    assert!(RefineParams { trust_min_similarity: f64::NAN, ..Default::default() }.validate().is_err());
}

#[test]
fn an_answer_that_jumps_is_not_trusted_until_it_has_moved_with_the_vehicle() {
    let map = two_streets();
    let base = RefineParams {
        k: 2,
        lambda: 1.0,
        sigma_min_m: 10.0,
        window_len: 10,
        trust_min_used: 3,
        ..Default::default()
    };
    assert_eq!((base.trust_stable_queries, base.trust_stable_m), (8, 30.0));
    let unchecked = RefineParams { trust_stable_queries: 0, ..base.clone() };
    for refiner in [Refiner::Stpe, Refiner::StpeRecover, Refiner::Pf] {
        let (mut checked_state, mut plain_state) =
            (SessionState::new(refiner, 5), SessionState::new(refiner, 5));
        let mut held_back = 0;
        let mut last = None;
        for t in 0..60u64 {
            // The vehicle drives along y = 0; from query 20 on, every query sees the street at
            // y = 1000 instead (a look-alike the answer moves to).
            // A second candidate scattered over the other street.
            let scattered = ((t * 37) % 101) as u32;
            let (here, decoy) =
                if t < 20 { (10 + t as u32, 101 + scattered) } else { (101 + 10 + t as u32, scattered) };
            let c = [cand(&map, here, 0.9), cand(&map, decoy, 0.8)];
            let q = query(t, 20.0 * t as f64, &c);
            let checked = step(&mut checked_state, &map, &base, &q).unwrap();
            let plain = step(&mut plain_state, &map, &unchecked, &q).unwrap();
            // The check changes the flag only.
            assert_eq!(checked.ranking, plain.ranking, "{refiner} query {t}");
            assert!(checked_state.recent_answers.len() <= 8 && plain_state.recent_answers.is_empty());
            assert_eq!(checked.answer_drift_m.is_some(), t >= 8, "{refiner} query {t}");
            assert!(checked.trusted <= plain.trusted, "{refiner} query {t}");
            if plain.trusted && !checked.trusted {
                // Held back only while the answer 8 queries ago, moved with the track, is elsewhere.
                assert!(checked.answer_drift_m.is_none_or(|d| d > 30.0), "{refiner} query {t}: {checked:?}");
                held_back += 1;
            }
            if (8..20).contains(&t) {
                // On the first street the answer follows the track exactly (the 20 m grid).
                assert!(checked.answer_drift_m.unwrap() < 1e-6, "{refiner} query {t}");
            }
            last = Some(checked);
        }
        assert!(held_back > 0, "{refiner}: the jump to the other street was never held back");
        let last = last.unwrap();
        assert!(
            last.trusted && last.ranking[0].centre[1] == 1000.0,
            "{refiner}: trusted again once it moved with the vehicle: {last:?}"
        );
    }
    let mut none = SessionState::new(Refiner::None, 5);
    for t in 0..12u64 {
        let c = [cand(&map, 10 + t as u32, 0.9)];
        let out = step(&mut none, &map, &base, &query(t, 20.0 * t as f64, &c)).unwrap();
        assert!(out.answer_drift_m.is_none() && none.recent_answers.is_empty());
    }
    for bad in [
        RefineParams { trust_stable_queries: 1_001, ..Default::default() },
        RefineParams { trust_stable_m: -1.0, ..Default::default() },
        RefineParams { trust_stable_m: f64::INFINITY, ..Default::default() },
    ] {
        assert!(bad.validate().is_err(), "{bad:?}");
    }
}

/// On a map with room for a window `stpe-recover` weighs a cluster by its members' ranks
/// (`recover_rank_weights`): a query that ranks the truth first and two adjacent look-alike
/// submaps second and third answers the truth, where counting members (eq. 5, as `stpe` does,
/// as the rule off does, and as `stpe-recover` does on a smaller map) answers the pair.
#[test]
fn stpe_recover_weighs_a_query_s_clusters_by_rank() {
    // 41 × 41 submaps 20 m apart (1,681: room for a window), id = 41·row + column.
    let grid: Vec<[f64; 2]> =
        (0..41).flat_map(|j| (0..41).map(move |i| [20.0 * i as f64, 20.0 * j as f64])).collect();
    let large = MapIndex::new(&grid, 20.0).unwrap();
    let id = |i: u32, j: u32| 41 * j + i;
    // The truth, the look-alike pair (one cluster), then four singletons far from everything.
    let on_large = [id(10, 10), id(30, 30), id(31, 30), id(0, 40), id(40, 0), id(0, 0), id(40, 40)];
    // The same on the two streets (202 submaps): truth 50, pair 160 and 161.
    let on_small = [50, 160, 161, 10, 90, 120, 195];
    let small = two_streets();
    let first = |map: &MapIndex, ids: &[u32], refiner: Refiner, p: &RefineParams| {
        let c = ranked(map, ids, 7);
        let mut s = SessionState::new(refiner, 1);
        step(&mut s, map, p, &query(0, 0.0, &c)).unwrap().ranking[0].submap
    };
    let p = RefineParams::default();
    let off = RefineParams { recover_rank_weights: false, ..p.clone() };
    assert!(p.recover_rank_weights);
    assert_eq!(first(&large, &on_large, Refiner::StpeRecover, &p), on_large[0]);
    assert!(on_large[1..3].contains(&first(&large, &on_large, Refiner::StpeRecover, &off)));
    assert!(on_small[1..3].contains(&first(&small, &on_small, Refiner::StpeRecover, &p)));
    for q in [&p, &off] {
        let stpe = first(&large, &on_large, Refiner::Stpe, q);
        assert!(on_large[1..3].contains(&stpe), "stpe counts members (eq. 5)");
    }
}
