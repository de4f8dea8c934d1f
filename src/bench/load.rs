//! `l2rsi bench sessions-load`: a load generator for `POST /v1/sessions/{id}/queries`.
//!
//! Each simulated vehicle owns one session and posts one BEV at a time. Closed loop (the
//! default): it sends the next as soon as the answer is back, so `sessions` is the concurrency.
//! Open loop (`rate_hz > 0`): it posts on a fixed schedule (vehicles staggered over the period),
//! and latency is measured from the scheduled time, so a server that falls behind shows it
//! (no coordinated omission); a query still unanswered at the next slot delays that one (a
//! session's queries are sequential) and counts as a late send. BEVs are cut
//! from the map's own raster along a northward drive and PNG-encoded before the clock starts, so
//! the figures are the service's, not the generator's.

use super::{median_of, percentile};
use crate::bev::png::encode_class_png;
use crate::raster::SemanticRaster;
use crate::submap::{cut_submap, grid_centres, SubmapParams};
use anyhow::{bail, Context};
use base64::Engine;
use rand::{Rng, SeedableRng};
use serde_json::json;
use std::time::{Duration, Instant};

/// Where the load goes.
pub struct LoadOptions {
    /// Base URL of a running service, e.g. `http://127.0.0.1:8080`.
    pub url: String,
    /// Bearer key (scope query), when the service requires one.
    pub key: Option<String>,
    pub map: String,
    pub fleet: FleetPlan,
}

/// What the simulated fleet does: the flags of `l2rsi bench sessions-load` (flattened into
/// the command, so a flag is declared once).
#[derive(Clone, Debug, clap::Args)]
pub struct FleetPlan {
    /// Vehicles, one session each (closed loop: the number of queries in flight).
    #[arg(long, default_value_t = 32)]
    pub sessions: usize,
    /// Timed queries per session (after one untimed warm-up query each).
    #[arg(long, default_value_t = 25)]
    pub queries: usize,
    /// The sessions' refiner: `none`, `stpe`, `pf` or `stpe-recover`.
    #[arg(long, default_value = "stpe")]
    pub refiner: crate::refine::Refiner,
    /// BEV side in pixels.
    #[arg(long, default_value_t = 128)]
    pub input_px: usize,
    /// Metres driven between queries.
    #[arg(long, default_value_t = 5.0)]
    pub step_m: f64,
    /// Seed of the drives' start submaps.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Open loop: each vehicle posts at this rate (Hz) whatever the answers do, latency
    /// measured from the scheduled send; 0 = closed loop (the next query when the answer
    /// is back).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub rate_hz: f64,
}

/// One vehicle's pre-encoded queries: (base64 PNG, odometry x).
struct Drive {
    queries: Vec<(String, f64)>,
}

/// Northward drives starting at random road submaps; the BEV is north-up, posted with
/// `yaw = π/2` (facing north), so heading-up and north-up coincide.
fn make_drives(raster: &SemanticRaster, fleet: &FleetPlan) -> anyhow::Result<Vec<Drive>> {
    let params = SubmapParams::default();
    let centres = grid_centres(raster, &params);
    if centres.is_empty() {
        bail!("the raster has no road submaps to drive on");
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(fleet.seed);
    let b64 = base64::engine::general_purpose::STANDARD;
    let mut drives = Vec::with_capacity(fleet.sessions);
    for _ in 0..fleet.sessions {
        let start = centres[rng.random_range(0..centres.len())];
        let queries = (0..=fleet.queries)
            .map(|i| {
                let n = start.n + i as f64 * fleet.step_m;
                let img = cut_submap(raster, start.e, n, params.submap_m, fleet.input_px);
                (b64.encode(encode_class_png(&img)), i as f64 * fleet.step_m)
            })
            .collect();
        drives.push(Drive { queries });
    }
    Ok(drives)
}

/// Latencies and server-side stage timings of one session's timed queries.
#[derive(Default)]
struct SessionFigures {
    latency_ms: Vec<f64>,
    stages: Vec<[f64; 4]>,
    /// Failed posts (open loop: counted and re-sent; closed loop: the run stops).
    errors: usize,
    /// Open loop: sends that left more than 1 ms after their slot.
    late: usize,
    /// The first error, for the report.
    first_error: Option<String>,
}

/// Open-loop attempts per query before the vehicle gives up.
const OPEN_LOOP_ATTEMPTS: usize = 3;

async fn post_query(
    client: &reqwest::Client,
    url: &str,
    seq: u64,
    bev: &str,
    odom_x: f64,
) -> anyhow::Result<(f64, [f64; 4])> {
    let body = json!({"queries": [{
        "seq": seq,
        "yaw": std::f64::consts::FRAC_PI_2,
        "odom": {"x": odom_x, "y": 0.0, "yaw": 0.0},
        "bev_png_base64": bev,
    }]});
    let t = Instant::now();
    let resp = client.post(url).json(&body).send().await?;
    let status = resp.status();
    let text = resp.text().await?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    if !status.is_success() {
        bail!("POST {url} seq {seq}: {status}: {text}");
    }
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let t = &v["results"][0]["timings"];
    let f = |k: &str| t[k].as_f64().unwrap_or(f64::NAN);
    Ok((ms, [f("bev_ms"), f("embed_ms"), f("search_ms"), f("refine_ms")]))
}

/// Runs the load and returns a printable report.
pub async fn run(raster: &SemanticRaster, o: &LoadOptions) -> anyhow::Result<String> {
    if o.fleet.sessions == 0 || o.fleet.queries == 0 {
        bail!("--sessions and --queries must be at least 1");
    }
    if !(o.fleet.rate_hz.is_finite() && o.fleet.rate_hz >= 0.0) {
        bail!("--rate-hz must be a finite number ≥ 0 (0 = closed loop), not {}", o.fleet.rate_hz);
    }
    let drives = make_drives(raster, &o.fleet)?;
    let base = o.url.trim_end_matches('/').to_string();
    let mut headers = reqwest::header::HeaderMap::new();
    if let Some(key) = &o.key {
        let value = format!("Bearer {key}").parse().context("--key is not a valid header value")?;
        headers.insert(reqwest::header::AUTHORIZATION, value);
    }
    let client = reqwest::Client::builder()
        .default_headers(headers)
        .pool_max_idle_per_host(o.fleet.sessions)
        .timeout(Duration::from_secs(60))
        .build()?;

    // One session per vehicle, and one untimed warm-up query each (loads the map, fills caches).
    let mut ids = Vec::with_capacity(o.fleet.sessions);
    for d in &drives {
        let resp = client
            .post(format!("{base}/v1/sessions"))
            .json(&json!({"map": o.map, "refiner": o.fleet.refiner}))
            .send()
            .await
            .with_context(|| format!("cannot reach {base}"))?;
        let status = resp.status();
        let v: serde_json::Value = resp.json().await?;
        let Some(id) = v["id"].as_str() else { bail!("POST /v1/sessions: {status}: {v}") };
        let url = format!("{base}/v1/sessions/{id}/queries");
        post_query(&client, &url, 0, &d.queries[0].0, d.queries[0].1).await?;
        ids.push(id.to_string());
    }

    let started = Instant::now();
    let (vehicles, rate_hz) = (o.fleet.sessions, o.fleet.rate_hz);
    let tasks: Vec<_> = drives
        .into_iter()
        .zip(&ids)
        .enumerate()
        .map(|(v, (d, id))| {
            let client = client.clone();
            let url = format!("{base}/v1/sessions/{id}/queries");
            tokio::spawn(async move {
                let mut f = SessionFigures::default();
                if rate_hz <= 0.0 {
                    for (seq, (bev, x)) in d.queries.iter().enumerate().skip(1) {
                        let (ms, stages) = post_query(&client, &url, seq as u64, bev, *x).await?;
                        f.latency_ms.push(ms);
                        f.stages.push(stages);
                    }
                    return anyhow::Ok(f);
                }
                let period = Duration::from_secs_f64(1.0 / rate_hz);
                let first = started + period.mul_f64(v as f64 / vehicles as f64);
                for (i, (seq, (bev, x))) in d.queries.iter().enumerate().skip(1).enumerate() {
                    let due = first + period * i as u32;
                    tokio::time::sleep_until(due.into()).await;
                    f.late += (Instant::now() > due + Duration::from_millis(1)) as usize;
                    let mut attempts = 0;
                    loop {
                        match post_query(&client, &url, seq as u64, bev, *x).await {
                            Ok((_, stages)) => {
                                f.latency_ms.push(due.elapsed().as_secs_f64() * 1e3);
                                f.stages.push(stages);
                                break;
                            }
                            Err(e) => {
                                f.errors += 1;
                                f.first_error.get_or_insert_with(|| format!("{e:#}"));
                                attempts += 1;
                                if attempts == OPEN_LOOP_ATTEMPTS {
                                    return Err(e.context(format!("{OPEN_LOOP_ATTEMPTS} attempts failed")));
                                }
                            }
                        }
                    }
                }
                anyhow::Ok(f)
            })
        })
        .collect();
    let mut all = SessionFigures::default();
    for t in tasks {
        let f = t.await??;
        all.latency_ms.extend(f.latency_ms);
        all.stages.extend(f.stages);
        all.errors += f.errors;
        all.late += f.late;
        all.first_error = all.first_error.or(f.first_error);
    }
    let wall_s = started.elapsed().as_secs_f64();
    for id in &ids {
        let _ = client.delete(format!("{base}/v1/sessions/{id}")).send().await;
    }

    let n = all.latency_ms.len();
    all.latency_ms.sort_by(f64::total_cmp);
    let stage = |i: usize| median_of(all.stages.iter().map(|s| s[i]).collect());
    let mode = if o.fleet.rate_hz > 0.0 {
        format!("open loop at {} Hz per vehicle, latency from the scheduled send", o.fleet.rate_hz)
    } else {
        "closed loop".to_string()
    };
    let open_loop = if o.fleet.rate_hz > 0.0 {
        let first = all.first_error.as_deref().map(|e| format!(" (first: {e})")).unwrap_or_default();
        format!(
            "open loop: {} errors (re-sent){first}, {} of {n} sends left more than 1 ms after their slot\n",
            all.errors, all.late
        )
    } else {
        String::new()
    };
    Ok(format!(
        "sessions load: {} sessions × {} queries (refiner {}, one {}-px BEV per POST, {mode}) against {base}, map {}\n\
         requests {n} in {wall_s:.2} s: {:.1} queries/s; latency p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms\n\
         {open_loop}server stage medians: bev {:.3} ms, embed {:.3} ms, search {:.3} ms, refine {:.3} ms\n",
        o.fleet.sessions,
        o.fleet.queries,
        o.fleet.refiner,
        o.fleet.input_px,
        o.map,
        n as f64 / wall_s,
        percentile(&all.latency_ms, 0.5),
        percentile(&all.latency_ms, 0.9),
        percentile(&all.latency_ms, 0.99),
        all.latency_ms.last().copied().unwrap_or(f64::NAN),
        stage(0),
        stage(1),
        stage(2),
        stage(3),
    ))
}
