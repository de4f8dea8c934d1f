//! `l2rsi eval`: a simulated drive evaluated against an imported map (SPEC §6).
//!
//! Pure library (no HTTP, no database): it takes an already-loaded [`LoadedMap`] and
//! [`Encoder`]; the `l2rsi eval` command opens them the way the service does.
//!
//! Per query, in driving order: the SemanticKITTI cloud is parsed, projected into a north-up BEV
//! with the query's magnetometer yaw ([`bev_from_points`], SPEC §3), embedded (many queries per
//! encoder call) and searched with the service's [`LoadedMap::search`] and search settings. The
//! candidates are computed once and shared: every refiner runs the same [`refine::step`] over the
//! drive with a fresh [`SessionState`], exactly as a session of the service would (the odometry
//! and magnetometer yaw come from the manifest).
//!
//! Candidates: the index is asked once for the largest `C` any selected refiner needs
//! ([`RefineParams::candidates_needed`]) with `ef = max(ef_search, C)`; each refiner gets the
//! prefix it would have asked for. Rankings are made at least 30 long (`top_n ≥ 30`) so that
//! Recall@30 is defined for every refiner; `top_n` does not change the order of the entries.
//!
//! The motion-noise table ([`noise`]) re-runs only the refinement with perturbed odometry.
//! Every figure except the timings is deterministic for a seed.

pub mod dataset;
pub mod metrics;
pub mod noise;
pub mod report;

use anyhow::{bail, Context};
use l2rsi_core::drive::DriveManifest;
use l2rsi_core::encoder::Encoder;
use l2rsi_core::index::SearchKind;
use l2rsi_core::lidar::{bev_from_points, BevParams, LabelLut, ParseOptions};
use l2rsi_core::map::LoadedMap;
use l2rsi_core::refine::{
    self, Candidate, MapIndex, OdomPose, QueryInput, RefineParams, Refiner, SessionState,
};
use metrics::{
    first_correct_rank, RecallSet, Robustness, TimeSummary, Unseen, RECALL_NS, RECALL_RADIUS_M,
    UNSEEN_CANDIDATES,
};
use noise::MotionNoise;
use report::{
    DriveInfo, MapInfo, NoiseCell, NoiseTable, PerQuery, RefinerResult, Report, SearchInfo, StageTimes,
};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Queries prepared per encoder call.
const EMBED_CHUNK: usize = 256;

/// Everything an evaluation needs besides the drive, the map and the encoder.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Refiners to run, in report order (no duplicates).
    pub refiners: Vec<Refiner>,
    /// Session parameters (validated; `top_n` is raised to 30 if lower).
    pub params: RefineParams,
    /// The service's search settings (`index.search`, `index.ef_search`).
    pub search: SearchKind,
    pub ef_search: usize,
    /// BEV geometry: `submap_m` and `input_px` must be the encoder's.
    pub bev: BevParams,
    pub parse: ParseOptions,
    pub lut: LabelLut,
    /// Session seed (PF noise) and the root of the noise-table seeds.
    pub seed: u64,
    /// Evaluate only the first `limit` queries.
    pub limit: Option<usize>,
    /// The motion-noise table, if wanted.
    pub noise: Option<NoiseOptions>,
    /// Free-form name of the run for the report.
    pub label: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseOptions {
    /// Runs per setting (the paper: 3).
    pub runs: usize,
    /// Only the diagonal of the grid instead of all 25 settings.
    pub diagonal: bool,
}

/// One query after retrieval: what the refiners need, plus its truth.
#[derive(Debug, Clone)]
pub struct RetrievedQuery {
    pub seq: u64,
    pub truth: [f64; 2],
    pub mag_yaw: f64,
    pub odom: OdomPose,
    /// Sorted by similarity, descending.
    pub candidates: Vec<Candidate>,
    pub reachable: bool,
    /// Distance to the nearest map submap centre (m); `None` for an empty map.
    pub nearest_m: Option<f64>,
    pub points: usize,
    pub occupied_cells: usize,
    pub times: QueryTimes,
    /// Path length driven up to this query (m).
    pub distance_m: f64,
}

/// Wall time of the shared stages of one query (ms).
#[derive(Debug, Clone, Copy, Default)]
pub struct QueryTimes {
    /// Reading and parsing the cloud files.
    pub load_ms: f64,
    pub bev_ms: f64,
    /// The encoder call's time divided by the queries in it.
    pub embed_ms: f64,
    pub search_ms: f64,
}

/// The outcome of one refiner over the drive.
#[derive(Debug, Clone)]
pub struct RefinedRun {
    /// First correct rank per query (1-based).
    pub ranks: Vec<Option<usize>>,
    /// The trust flag of each answer.
    pub trusted: Vec<bool>,
    /// What the trust rule weighed (module `l2rsi_core::refine`): the evidence (STPE used
    /// queries, PF age), the top-to-rival ratio and the estimate's spread.
    pub trust_evidence: Vec<usize>,
    pub trust_margin: Vec<Option<f64>>,
    pub trust_spread: Vec<Option<f64>>,
    /// Whether the density's mode lies on the map (STPE refiners; `None` for the others).
    pub trust_mode_on_map: Vec<Option<bool>>,
    /// The first result's submap centre (map CRS; `None`: an empty ranking).
    pub answer: Vec<Option<[f64; 2]>>,
    /// The stability check's distance (`StepOutput::answer_drift_m`).
    pub answer_drift_m: Vec<Option<f64>>,
    /// The estimate's position (`StepOutput::estimate`).
    pub estimate: Vec<Option<[f64; 2]>>,
    pub refine_ms: Vec<f64>,
}

/// Progress: stage name, done, total.
pub type Progress<'a> = &'a (dyn Fn(&str, usize, usize) + Sync);

/// Checks that the options fit the encoder and the map; returns the effective parameters.
pub fn effective_params(opts: &EvalOptions) -> anyhow::Result<RefineParams> {
    let mut p = opts.params.clone();
    p.top_n = p.top_n.max(RECALL_NS[RECALL_NS.len() - 1]);
    p.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    if opts.refiners.is_empty() {
        bail!("no refiner selected");
    }
    Ok(p)
}

/// Parse → BEV → embed → search for every query of the drive (up to `limit`).
pub fn retrieve(
    manifest: &DriveManifest,
    dir: &Path,
    map: &LoadedMap,
    encoder: &Encoder,
    opts: &EvalOptions,
    progress: Progress<'_>,
) -> anyhow::Result<Vec<RetrievedQuery>> {
    let params = effective_params(opts)?;
    let info = encoder.info();
    if opts.bev.input_px != info.input_px || (opts.bev.submap_m - info.submap_m).abs() > 1e-9 {
        bail!(
            "BEV settings ({} px, {} m) differ from the model's ({} px, {} m)",
            opts.bev.input_px,
            opts.bev.submap_m,
            info.input_px,
            info.submap_m
        );
    }
    if manifest.epsg != map.record.epsg {
        bail!(
            "the drive's truth is in EPSG:{} but map {:?} is in EPSG:{}",
            manifest.epsg,
            map.record.name,
            map.record.epsg
        );
    }
    let index = map.refine_index().map_err(|e| anyhow::anyhow!("{e}"))?;
    let c = opts.refiners.iter().map(|&r| params.candidates_needed(r)).max().unwrap_or(params.top_c);
    let ef = opts.ef_search.max(c);
    let queries = &manifest.queries[..manifest.queries.len().min(opts.limit.unwrap_or(usize::MAX))];
    let dim = encoder.dim();
    let mut out = Vec::with_capacity(queries.len());
    for chunk in queries.chunks(EMBED_CHUNK) {
        let mut images = Vec::with_capacity(chunk.len());
        for q in chunk {
            let t0 = Instant::now();
            let parsed = q.read_cloud(dir, &opts.parse)?;
            let t1 = Instant::now();
            let (bev, stats) = bev_from_points(&parsed.cloud, q.mag_yaw, &opts.lut, &opts.bev)
                .with_context(|| format!("query {}: BEV", q.seq))?;
            let t2 = Instant::now();
            let truth = [q.truth.x, q.truth.y];
            if !(truth[0].is_finite() && truth[1].is_finite()) {
                bail!("query {}: the truth position is not finite", q.seq);
            }
            let nearest_m = nearest_centre(index, truth);
            out.push(RetrievedQuery {
                seq: q.seq,
                truth,
                mag_yaw: q.mag_yaw,
                odom: OdomPose { x: q.odom.x, y: q.odom.y, yaw: q.odom.yaw },
                candidates: Vec::new(),
                reachable: nearest_m.is_some_and(|d| d <= RECALL_RADIUS_M),
                nearest_m,
                points: parsed.cloud.len(),
                occupied_cells: stats.occupied_cells,
                times: QueryTimes { load_ms: ms(t1 - t0), bev_ms: ms(t2 - t1), ..QueryTimes::default() },
                distance_m: q.distance_m,
            });
            images.push(bev);
        }
        let t = Instant::now();
        let descriptors = encoder.embed(&images).context("embedding the query BEVs")?;
        let embed_ms = ms(t.elapsed()) / chunk.len() as f64;
        let base = out.len() - chunk.len();
        for (i, rq) in out[base..].iter_mut().enumerate() {
            let t = Instant::now();
            let hits = map.search(&descriptors[i * dim..(i + 1) * dim], c, opts.search, ef);
            rq.times.search_ms = ms(t.elapsed());
            rq.times.embed_ms = embed_ms;
            rq.candidates = hits
                .iter()
                .filter_map(|h| {
                    let c = map.centres.get(h.submap as usize)?;
                    Some(Candidate { submap: h.submap, centre: [c.e, c.n], similarity: h.similarity })
                })
                .collect();
        }
        progress("retrieval", out.len(), queries.len());
    }
    Ok(out)
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Distance from `p` to the nearest submap centre, searching rings of growing radius.
fn nearest_centre(index: &MapIndex, p: [f64; 2]) -> Option<f64> {
    if index.is_empty() {
        return None;
    }
    let dist = |id: &u32| index.centre(*id).map(|c| ((c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2)).sqrt());
    let mut r = RECALL_RADIUS_M;
    while r < 1e5 {
        let ids = index.within(p[0], p[1], r);
        if let Some(d) = ids.iter().filter_map(dist).min_by(f64::total_cmp) {
            return Some(d);
        }
        r *= 4.0;
    }
    // Far outside the map: one scan (eval only, once per query).
    (0..index.len() as u32).filter_map(|id| dist(&id)).min_by(f64::total_cmp)
}

/// Runs `refiner` over the drive with a fresh session (seed `seed`), using `odom[i]` as query
/// `i`'s odometry.
pub fn refine_drive(
    queries: &[RetrievedQuery],
    odom: &[OdomPose],
    index: &MapIndex,
    params: &RefineParams,
    refiner: Refiner,
    seed: u64,
) -> anyhow::Result<RefinedRun> {
    let mut state = SessionState::new(refiner, seed);
    let c = params.candidates_needed(refiner);
    let mut run = RefinedRun {
        ranks: Vec::with_capacity(queries.len()),
        trusted: Vec::new(),
        trust_evidence: Vec::new(),
        trust_margin: Vec::new(),
        trust_spread: Vec::new(),
        trust_mode_on_map: Vec::new(),
        answer: Vec::new(),
        answer_drift_m: Vec::new(),
        estimate: Vec::new(),
        refine_ms: Vec::new(),
    };
    for (q, o) in queries.iter().zip(odom) {
        let cands = &q.candidates[..q.candidates.len().min(c)];
        let input = QueryInput { seq: q.seq, mag_yaw: q.mag_yaw, odom: *o, candidates: cands };
        let t = Instant::now();
        let step = refine::step(&mut state, index, params, &input)
            .with_context(|| format!("{refiner}: query {}", q.seq))?;
        run.refine_ms.push(ms(t.elapsed()));
        run.trusted.push(step.trusted);
        run.trust_evidence.push(step.trust_evidence);
        run.trust_margin.push(step.margin);
        // What STPE's rule compares with trust_max_spread (PF's rule does not look at it).
        run.trust_spread.push(match refiner {
            Refiner::Stpe | Refiner::StpeRecover => Some(refine::spread(params, step.estimate.as_ref())),
            _ => None,
        });
        run.trust_mode_on_map.push(step.mode_on_map);
        run.answer.push(step.ranking.first().map(|r| r.centre));
        run.answer_drift_m.push(step.answer_drift_m);
        run.estimate.push(step.estimate.as_ref().map(|e| e.position));
        run.ranks.push(first_correct_rank(step.ranking.iter().map(|r| r.centre), q.truth, RECALL_RADIUS_M));
    }
    Ok(run)
}

/// A seed for noise run `run` of setting `setting` (SplitMix64 of the inputs).
fn derive_seed(seed: u64, setting: usize, run: usize) -> u64 {
    let mut z = seed ^ ((setting as u64) << 32 | run as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The motion-noise table for the non-`none` refiners: Recall@1, mean over runs.
pub fn noise_table(
    queries: &[RetrievedQuery],
    index: &MapIndex,
    params: &RefineParams,
    refiners: &[Refiner],
    opts: NoiseOptions,
    seed: u64,
    progress: Progress<'_>,
) -> anyhow::Result<NoiseTable> {
    let refiners: Vec<Refiner> = refiners.iter().copied().filter(|&r| r != Refiner::None).collect();
    let settings = noise::settings(opts.diagonal);
    let runs = opts.runs.max(1);
    let clean: Vec<OdomPose> = queries.iter().map(|q| q.odom).collect();
    // Jobs: (setting, run, refiner). Run 0 of a setting uses the main session seed, so the
    // noise-free row's first run repeats the main result exactly.
    let mut jobs: Vec<(usize, usize, Refiner)> = Vec::new();
    for s in 0..settings.len() {
        for r in 0..runs {
            jobs.extend(refiners.iter().map(|&f| (s, r, f)));
        }
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(jobs.len().max(1));
    let results: Vec<anyhow::Result<(usize, usize, Refiner, f64)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (jobs, settings, clean, done) = (&jobs, &settings, &clean, &done);
                scope.spawn(move || {
                    let mut out = Vec::new();
                    for &(s, r, f) in jobs.iter().skip(t).step_by(threads) {
                        let noise: MotionNoise = settings[s];
                        let odom = noise::perturb(clean, noise, derive_seed(seed, s, r));
                        let session_seed = if r == 0 { seed } else { derive_seed(seed, usize::MAX, r) };
                        let res = refine_drive(queries, &odom, index, params, f, session_seed)
                            .map(|run| (s, r, f, metrics::recall_at(&run.ranks, 1)));
                        out.push(res);
                        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                        progress("noise table", n, jobs.len());
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| {
                h.join().unwrap_or_else(|_| vec![Err(anyhow::anyhow!("a noise-table worker panicked"))])
            })
            .collect()
    });
    let mut per_run = vec![vec![vec![f64::NAN; runs]; refiners.len()]; settings.len()];
    for r in results {
        let (s, run, f, recall) = r?;
        if let Some(k) = refiners.iter().position(|&x| x == f) {
            per_run[s][k][run] = recall;
        }
    }
    let cells = settings
        .iter()
        .enumerate()
        .flat_map(|(s, &noise)| {
            let per_run = &per_run;
            refiners.iter().enumerate().map(move |(k, &refiner)| {
                let v = &per_run[s][k];
                NoiseCell {
                    refiner,
                    yaw_deg: noise.yaw_deg,
                    xy_m: noise.xy_m,
                    recall_at_1: v.iter().sum::<f64>() / v.len() as f64,
                    runs: v.clone(),
                }
            })
        })
        .collect();
    Ok(NoiseTable {
        runs,
        diagonal: opts.diagonal,
        refiners,
        yaw_levels_deg: noise::YAW_LEVELS_DEG.to_vec(),
        xy_levels_m: noise::XY_LEVELS_M.to_vec(),
        translation_per_axis:
            "uniform in ±ε_xy/√2 on x and y of each increment (ε_xy = √(ε_x²+ε_y²), ε_x = ε_y)".into(),
        cells,
    })
}

/// The whole evaluation: retrieval, every refiner, optionally the noise table.
pub fn evaluate(
    manifest: &DriveManifest,
    dir: &Path,
    map: &LoadedMap,
    encoder: &Encoder,
    opts: &EvalOptions,
    progress: Progress<'_>,
) -> anyhow::Result<Report> {
    let params = effective_params(opts)?;
    let queries = retrieve(manifest, dir, map, encoder, opts, progress)?;
    let index = map.refine_index().map_err(|e| anyhow::anyhow!("{e}"))?;
    let odom: Vec<OdomPose> = queries.iter().map(|q| q.odom).collect();
    let reachable: Vec<bool> = queries.iter().map(|q| q.reachable).collect();
    let distance_m: Vec<f64> = queries.iter().map(|q| q.distance_m).collect();
    let seen: Vec<bool> = queries
        .iter()
        .map(|q| {
            let own = q.candidates.iter().take(UNSEEN_CANDIDATES).map(|c| c.centre);
            first_correct_rank(own, q.truth, RECALL_RADIUS_M).is_some()
        })
        .collect();
    let unseen_runs = Unseen::runs(&seen, &distance_m);
    let mut runs = Vec::new();
    for (i, &r) in opts.refiners.iter().enumerate() {
        runs.push((r, refine_drive(&queries, &odom, index, &params, r, opts.seed)?));
        progress("refinement", i + 1, opts.refiners.len());
    }
    let noise = match opts.noise {
        Some(n) => Some(noise_table(&queries, index, &params, &opts.refiners, n, opts.seed, progress)?),
        None => None,
    };
    let col =
        |f: fn(&QueryTimes) -> f64| TimeSummary::of(&queries.iter().map(|q| f(&q.times)).collect::<Vec<_>>());
    let times = StageTimes {
        load: col(|t| t.load_ms),
        bev: col(|t| t.bev_ms),
        embed: col(|t| t.embed_ms),
        search: col(|t| t.search_ms),
        refine: runs.iter().map(|(r, run)| (r.to_string(), TimeSummary::of(&run.refine_ms))).collect(),
    };
    // Query `i`'s value of one refiner run's field, by refiner name.
    fn by_refiner<T>(runs: &[(Refiner, RefinedRun)], f: impl Fn(&RefinedRun) -> T) -> BTreeMap<String, T> {
        runs.iter().map(|(r, run)| (r.to_string(), f(run))).collect()
    }
    let per_query = queries
        .iter()
        .enumerate()
        .map(|(i, q)| PerQuery {
            seq: q.seq,
            truth: q.truth,
            distance_m: q.distance_m,
            reachable: q.reachable,
            seen: seen[i],
            nearest_submap_m: q.nearest_m,
            points: q.points,
            occupied_cells: q.occupied_cells,
            top_similarity: q.candidates.first().map(|c| c.similarity),
            first_correct: by_refiner(&runs, |run| run.ranks[i]),
            trusted: by_refiner(&runs, |run| run.trusted[i]),
            trust_evidence: by_refiner(&runs, |run| run.trust_evidence[i]),
            trust_margin: by_refiner(&runs, |run| run.trust_margin[i]),
            trust_spread: by_refiner(&runs, |run| run.trust_spread[i]),
            trust_mode_on_map: by_refiner(&runs, |run| run.trust_mode_on_map[i]),
            answer: by_refiner(&runs, |run| run.answer[i]),
            trust_answer_drift_m: by_refiner(&runs, |run| run.answer_drift_m[i]),
            estimate: by_refiner(&runs, |run| run.estimate[i]),
        })
        .collect();
    let candidates = opts.refiners.iter().map(|&r| params.candidates_needed(r)).max().unwrap_or(params.top_c);
    let info = encoder.info();
    Ok(Report {
        label: opts.label.clone().unwrap_or_else(|| manifest.name.clone()),
        seed: opts.seed,
        recall_radius_m: RECALL_RADIUS_M,
        queries: queries.len(),
        unreachable: reachable.iter().filter(|&&r| !r).count(),
        unreachable_seqs: queries.iter().filter(|q| !q.reachable).map(|q| q.seq).collect(),
        unseen: Unseen::of(&seen, &unseen_runs),
        drive: DriveInfo {
            name: manifest.name.clone(),
            epsg: manifest.epsg,
            seed: manifest.seed,
            queries_total: manifest.queries.len(),
            length_m: manifest.queries[..queries.len()].last().map_or(0.0, |q| q.distance_m),
            params: manifest.params.clone(),
        },
        map: MapInfo {
            name: map.record.name.clone(),
            epsg: map.record.epsg,
            submaps: map.centres.len(),
            import_id: map.record.import_id.clone(),
            model_name: map.record.model_name.clone(),
            model_sha256: map.record.model_sha256.clone(),
        },
        model: info.name.clone(),
        model_sha256: info.sha256.clone(),
        search: SearchInfo { kind: opts.search, ef: opts.ef_search.max(candidates), candidates },
        bev: opts.bev,
        params,
        results: runs
            .iter()
            .map(|(r, run)| {
                let correct: Vec<bool> = run.ranks.iter().map(|k| *k == Some(1)).collect();
                RefinerResult {
                    refiner: *r,
                    recall: RecallSet::compute(&run.ranks, &reachable),
                    robustness: Robustness::compute(&correct, &run.trusted, &unseen_runs, &distance_m),
                }
            })
            .collect(),
        times,
        noise,
        per_query,
    })
}
