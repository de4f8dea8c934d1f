//! `l2rsi eval`: opens the database, the encoder and the map as the service does, then runs
//! [`l2rsi_eval::evaluate`] and writes `report.json` and `report.md`.

use crate::app::Service;
use crate::config::Config;
use crate::drive::DriveManifest;
use crate::lidar::{BevParams, LabelLut, ParseOptions};
use crate::refine::{RefineParams, Refiner};
use anyhow::{bail, Context};
use indicatif::ProgressBar;
use l2rsi_eval::{EvalOptions, NoiseOptions};
use std::path::PathBuf;
use std::sync::Mutex;

/// Evaluate a simulated drive against an imported map (SPEC §6): Recall@1/5/10/30 per refiner,
/// per-stage time per query and, with --noise-table, the motion-model noise table.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Drive folder (holding drive.json) or the manifest file itself.
    #[arg(long)]
    pub drive: PathBuf,
    /// Name of the imported map.
    #[arg(long)]
    pub map: String,
    /// Comma-separated refiners to run: none, pf, stpe, stpe-recover.
    #[arg(long, value_delimiter = ',', default_value = "none,pf,stpe,stpe-recover")]
    pub refiners: Vec<String>,
    /// Refinement parameters as a JSON object (inline, or the path of a .json file); missing
    /// ones take their defaults, unknown ones are refused.
    #[arg(long)]
    pub params: Option<String>,
    /// Override one refinement parameter, `KEY=VALUE` (repeatable; applied after --params).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output folder for report.json and report.md (created if missing).
    #[arg(long, default_value = "eval-out")]
    pub out_dir: PathBuf,
    /// Also compute the motion-model noise table (paper table 5).
    #[arg(long)]
    pub noise_table: bool,
    /// Runs per noise setting.
    #[arg(long, default_value_t = 3)]
    pub noise_runs: usize,
    /// Only the diagonal of the noise grid ((0°, 0 m), (5°, 1 m), … (30°, 16 m)) instead of all 25 settings.
    #[arg(long)]
    pub noise_diagonal: bool,
    /// Seed of the sessions (PF noise) and of the noise table.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Evaluate only the first N queries.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Name of the run in the report (default: the drive's name).
    #[arg(long)]
    pub label: Option<String>,
}

/// Parses `none,pf,stpe`, refusing unknown names and duplicates.
pub fn parse_refiners(names: &[String]) -> anyhow::Result<Vec<Refiner>> {
    let mut out = Vec::new();
    for n in names.iter().map(|n| n.trim()).filter(|n| !n.is_empty()) {
        let r: Refiner = n.parse().map_err(|e: String| anyhow::anyhow!(e))?;
        if out.contains(&r) {
            bail!("refiner {r} is named twice");
        }
        out.push(r);
    }
    if out.is_empty() {
        bail!("--refiners names no refiner: use none, pf, stpe and/or stpe-recover");
    }
    Ok(out)
}

/// Defaults ← `--params` (inline JSON or a file) ← each `--set KEY=VALUE`, then validated.
/// A VALUE is read as JSON when it parses as JSON (`30`, `0.3`, `true`), else as a string
/// (`scope=candidates`).
pub fn parse_params(params: Option<&str>, set: &[String]) -> anyhow::Result<RefineParams> {
    let mut v = serde_json::to_value(RefineParams::default())?;
    if let Some(p) = params {
        let text = if p.trim_start().starts_with('{') {
            p.to_string()
        } else {
            std::fs::read_to_string(p)
                .with_context(|| format!("--params: {p:?} is neither a JSON object nor a readable file"))?
        };
        let given: serde_json::Value = serde_json::from_str(&text).context("--params is not valid JSON")?;
        let Some(obj) = given.as_object() else { bail!("--params must be a JSON object") };
        for (k, val) in obj {
            v[k] = val.clone();
        }
    }
    for kv in set {
        let Some((k, val)) = kv.split_once('=') else { bail!("--set takes KEY=VALUE, got {kv:?}") };
        let val = val.trim();
        v[k.trim()] =
            serde_json::from_str(val).unwrap_or_else(|_| serde_json::Value::String(val.to_string()));
    }
    let p: RefineParams =
        serde_json::from_value(v).map_err(|e| anyhow::anyhow!("refinement parameters: {e}"))?;
    p.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(p)
}

fn bar(msg: &str) -> ProgressBar {
    let b = ProgressBar::new(0);
    b.set_style(crate::progress::style("{msg} [{bar:40}] {pos}/{len} {rate} ETA {eta}"));
    b.set_message(msg.to_string());
    b
}

pub async fn run(config: Config, args: EvalArgs) -> anyhow::Result<()> {
    // Everything that can be checked without the database and the encoder comes first.
    let refiners = parse_refiners(&args.refiners)?;
    let params = parse_params(args.params.as_deref(), &args.set)?;
    if args.noise_table && args.noise_runs == 0 {
        bail!("--noise-runs must be at least 1");
    }
    if args.noise_table && refiners.iter().all(|&r| r == Refiner::None) {
        bail!("--noise-table needs pf or stpe among --refiners");
    }
    if args.limit == Some(0) {
        bail!("--limit must be at least 1");
    }
    let (manifest, dir) = DriveManifest::load(&args.drive)?;
    if manifest.queries.is_empty() {
        bail!("drive {} has no queries", args.drive.display());
    }
    let service = Service::open(config.clone()).await?;
    let map = service
        .maps
        .get(&service.store, &service.encoder, &args.map)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let info = service.encoder.info();
    let opts = EvalOptions {
        refiners,
        params,
        search: config.index.search,
        ef_search: config.index.ef_search,
        bev: BevParams {
            submap_m: info.submap_m,
            input_px: info.input_px,
            min_z: config.lidar.min_z,
            max_z: config.lidar.max_z,
        },
        parse: ParseOptions { max_points: config.lidar.max_points, ..Default::default() },
        lut: LabelLut::default(),
        seed: args.seed,
        limit: args.limit,
        noise: args
            .noise_table
            .then_some(NoiseOptions { runs: args.noise_runs, diagonal: args.noise_diagonal }),
        label: args.label.clone(),
    };
    std::fs::create_dir_all(&args.out_dir)
        .with_context(|| format!("cannot create {}", args.out_dir.display()))?;
    let encoder = service.encoder.clone();
    let report = tokio::task::spawn_blocking(move || {
        let current: Mutex<Option<(String, ProgressBar)>> = Mutex::new(None);
        let progress = |stage: &str, done: usize, total: usize| {
            if let Ok(mut cur) = current.lock() {
                if cur.as_ref().is_none_or(|(s, _)| s != stage) {
                    if let Some((_, b)) = cur.take() {
                        b.finish_and_clear();
                    }
                    *cur = Some((stage.to_string(), bar(stage)));
                }
                if let Some((_, b)) = cur.as_ref() {
                    b.set_length(total as u64);
                    b.set_position(done as u64);
                }
            }
        };
        let r = l2rsi_eval::evaluate(&manifest, &dir, &map, &encoder, &opts, &progress);
        if let Ok(mut cur) = current.lock() {
            if let Some((_, b)) = cur.take() {
                b.finish_and_clear();
            }
        }
        r
    })
    .await
    .context("evaluation task failed")??;
    let md = report.to_markdown();
    let json_path = args.out_dir.join("report.json");
    let md_path = args.out_dir.join("report.md");
    std::fs::write(&json_path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", json_path.display()))?;
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    print!("{md}");
    eprintln!("wrote {} and {}", json_path.display(), md_path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refiner_lists() {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        assert_eq!(
            parse_refiners(&s(&["none", "PF", "stpe"])).unwrap(),
            vec![Refiner::None, Refiner::Pf, Refiner::Stpe]
        );
        assert!(parse_refiners(&s(&["stpe", "stpe"])).is_err());
        assert!(parse_refiners(&s(&["kalman"])).unwrap_err().to_string().contains("kalman"));
        assert!(parse_refiners(&s(&[""])).is_err());
    }

    #[test]
    fn params_merge_and_validate() {
        let p = parse_params(
            Some(r#"{"k": 20, "lambda": 0.5}"#),
            &["sigma_min_m=7.5".into(), "scope=candidates".into()],
        )
        .unwrap();
        assert_eq!((p.k, p.lambda, p.sigma_min_m), (20, 0.5, 7.5));
        assert_eq!(p.scope, crate::refine::Scope::Candidates);
        assert_eq!(p.top_c, RefineParams::default().top_c);
        assert!(parse_params(None, &["kk=3".into()]).unwrap_err().to_string().contains("kk"));
        assert!(parse_params(None, &["lambda=0".into()]).unwrap_err().to_string().contains("lambda"));
        assert!(parse_params(None, &["lambda".into()]).is_err());
        assert!(parse_params(Some("[1]"), &[]).is_err());
        assert!(parse_params(Some("/nonexistent/params.json"), &[]).is_err());
        assert_eq!(parse_params(None, &[]).unwrap(), RefineParams::default());
    }
}
