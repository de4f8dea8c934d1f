//! `l2rsi replay`: drives a simulated drive (`l2rsi sim drive`) through the HTTP API the way a
//! vehicle would — one session, each submap posted as a KITTI point cloud with its heading,
//! odometry and (for the dashboard and field-test figures) its ground truth — at a set pace.

use crate::drive::DriveManifest;
use anyhow::{bail, Context};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// Drive folder (holds drive.json).
    pub drive: PathBuf,
    /// Base URL of the service.
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    pub server: String,
    /// Map to localise on.
    #[arg(long)]
    pub map: String,
    /// API key with scope `query`.
    #[arg(long, env = "L2RSI_KEY", hide_env_values = true)]
    pub key: String,
    /// `stpe-recover`, `stpe`, `pf` or `none` (default: the server's, `stpe-recover`).
    #[arg(long)]
    pub refiner: Option<String>,
    /// Queries per second (0 = as fast as the server answers).
    #[arg(long, default_value_t = 4.0)]
    pub rate_hz: f64,
    /// Queries per request.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Stop after this many queries.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Leave the truth out of the queries.
    #[arg(long)]
    pub no_truth: bool,
}

/// What a replay reached.
#[derive(Debug, Clone)]
pub struct ReplaySummary {
    pub session: String,
    pub queries: usize,
    /// Share of queries after the first 100 m whose estimate is within 30 m of the truth.
    pub within_30m_after_100m: Option<f64>,
    pub last_error_m: Option<f64>,
}

async fn check(r: reqwest::Response, what: &str) -> anyhow::Result<Value> {
    let status = r.status();
    let body: Value = r.json().await.with_context(|| format!("{what}: the answer is not JSON"))?;
    if !status.is_success() {
        bail!("{what}: {status}: {}", body["error"]["message"].as_str().unwrap_or("(no message)"));
    }
    Ok(body)
}

pub async fn run(args: &ReplayArgs, on_session: impl FnOnce(&str)) -> anyhow::Result<ReplaySummary> {
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    if !(args.rate_hz >= 0.0 && args.rate_hz.is_finite()) {
        bail!("--rate-hz must be a finite number ≥ 0");
    }
    let (manifest, dir) = DriveManifest::load(&args.drive)?;
    let base = args.server.trim_end_matches('/');
    let client = reqwest::Client::new();
    let auth = format!("Bearer {}", args.key);
    let created = check(
        client
            .post(format!("{base}/v1/sessions"))
            .header("authorization", &auth)
            .json(&match &args.refiner {
                Some(refiner) => json!({"map": args.map, "refiner": refiner}),
                None => json!({"map": args.map}),
            })
            .send()
            .await
            .with_context(|| format!("cannot reach {base}"))?,
        "create session",
    )
    .await?;
    let session = created["id"].as_str().context("no session id in the answer")?.to_string();
    on_session(&session);
    let queries = &manifest.queries[..args.limit.unwrap_or(usize::MAX).min(manifest.queries.len())];
    let period = if args.rate_hz > 0.0 {
        Duration::from_secs_f64(args.batch as f64 / args.rate_hz)
    } else {
        Duration::ZERO
    };
    let (mut scored, mut hits, mut last_error) = (0usize, 0usize, None);
    let started = Instant::now();
    for (b, batch) in queries.chunks(args.batch).enumerate() {
        let mut items = Vec::with_capacity(batch.len());
        let mut form = reqwest::multipart::Form::new();
        for q in batch {
            let (cp, lp) = (format!("c{}", q.seq), format!("l{}", q.seq));
            let mut item = json!({
                "seq": q.seq, "timestamp": q.timestamp_s, "yaw": q.mag_yaw,
                "odom": {"x": q.odom.x, "y": q.odom.y, "yaw": q.odom.yaw},
                "cloud_part": cp, "labels_part": lp, "format": "kitti",
            });
            if !args.no_truth {
                item["truth"] = json!({"easting": q.truth.x, "northing": q.truth.y});
            }
            items.push(item);
            let read = |rel: &str| {
                let p = dir.join(rel);
                std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))
            };
            form = form
                .part(
                    cp.clone(),
                    reqwest::multipart::Part::bytes(read(&q.cloud)?).file_name(format!("{cp}.bin")),
                )
                .part(lp, reqwest::multipart::Part::bytes(read(&q.labels)?));
        }
        let form = form.text("queries", json!({"queries": items}).to_string());
        let answer = check(
            client
                .post(format!("{base}/v1/sessions/{session}/queries"))
                .header("authorization", &auth)
                .multipart(form)
                .send()
                .await?,
            "post queries",
        )
        .await?;
        for (res, q) in answer["results"].as_array().into_iter().flatten().zip(batch) {
            let error = res["estimate"]["easting"]
                .as_f64()
                .zip(res["estimate"]["northing"].as_f64())
                .map(|(e, n)| (e - q.truth.x).hypot(n - q.truth.y));
            last_error = error;
            if q.distance_m >= 100.0 {
                scored += 1;
                hits += error.is_some_and(|e| e <= 30.0) as usize;
            }
            println!(
                "seq {:>4}  {:>6.0} m driven  error {:>8}  {}",
                q.seq,
                q.distance_m,
                error.map(|e| format!("{e:.1} m")).unwrap_or_else(|| "-".into()),
                if res["trusted"].as_bool() == Some(true) { "trusted" } else { "not trusted yet" }
            );
        }
        // Pace against the start, so slow answers do not add up.
        let due = started + period * (b as u32 + 1);
        tokio::time::sleep_until(due.into()).await;
    }
    Ok(ReplaySummary {
        session,
        queries: queries.len(),
        within_30m_after_100m: (scored > 0).then(|| hits as f64 / scored as f64),
        last_error_m: last_error,
    })
}
