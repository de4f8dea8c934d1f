//! `report.json` (every figure and the parameters used) and `report.md` (the human tables).

use super::metrics::{RecallSet, Robustness, TimeSummary, Unseen, UNSEEN_CANDIDATES};
use l2rsi_core::index::SearchKind;
use l2rsi_core::lidar::BevParams;
use l2rsi_core::refine::{RefineParams, Refiner};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    pub label: String,
    pub seed: u64,
    pub recall_radius_m: f64,
    /// Queries evaluated.
    pub queries: usize,
    /// Queries with no map submap centre within the recall radius of their truth.
    pub unreachable: usize,
    pub unreachable_seqs: Vec<u64>,
    /// Queries whose own candidates do not see their truth (absent in reports made before).
    #[serde(default)]
    pub unseen: Unseen,
    pub drive: DriveInfo,
    pub map: MapInfo,
    /// The encoder that embedded the queries (the map's model, checked on load).
    pub model: String,
    pub model_sha256: String,
    pub search: SearchInfo,
    pub bev: BevParams,
    /// Effective refinement parameters.
    pub params: RefineParams,
    pub results: Vec<RefinerResult>,
    pub times: StageTimes,
    pub noise: Option<NoiseTable>,
    pub per_query: Vec<PerQuery>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DriveInfo {
    pub name: String,
    pub epsg: u32,
    pub seed: u64,
    pub queries_total: usize,
    /// Path length up to the last evaluated query (m).
    pub length_m: f64,
    /// The simulator's settings, as in `drive.json`.
    pub params: serde_json::Value,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MapInfo {
    pub name: String,
    pub epsg: u32,
    pub submaps: usize,
    pub import_id: String,
    pub model_name: String,
    pub model_sha256: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SearchInfo {
    pub kind: SearchKind,
    pub ef: usize,
    /// Candidates asked of the index per query (the largest C of the refiners).
    pub candidates: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RefinerResult {
    pub refiner: Refiner,
    #[serde(flatten)]
    pub recall: RecallSet,
    /// Wrong stretches and the trust flag over the drive (absent in reports made before).
    #[serde(default)]
    pub robustness: Robustness,
}

/// Per-query time of each stage (ms).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageTimes {
    /// Reading and parsing the cloud.
    pub load: TimeSummary,
    pub bev: TimeSummary,
    pub embed: TimeSummary,
    pub search: TimeSummary,
    /// By refiner name.
    pub refine: BTreeMap<String, TimeSummary>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NoiseTable {
    pub runs: usize,
    pub diagonal: bool,
    pub refiners: Vec<Refiner>,
    pub yaw_levels_deg: Vec<f64>,
    pub xy_levels_m: Vec<f64>,
    pub translation_per_axis: String,
    pub cells: Vec<NoiseCell>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NoiseCell {
    pub refiner: Refiner,
    pub yaw_deg: f64,
    pub xy_m: f64,
    /// Mean over the runs.
    pub recall_at_1: f64,
    pub runs: Vec<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PerQuery {
    pub seq: u64,
    pub truth: [f64; 2],
    /// Path length driven up to this query (m), along which the report's stretches are measured.
    #[serde(default)]
    pub distance_m: f64,
    pub reachable: bool,
    /// Whether one of the query's own first 30 candidates (what `none` ranks) lies within the
    /// radius of its truth ([`Unseen`]; `false` in reports made before).
    #[serde(default)]
    pub seen: bool,
    pub nearest_submap_m: Option<f64>,
    pub points: usize,
    pub occupied_cells: usize,
    /// Cosine similarity of the query's first candidate (`None`: no candidate).
    #[serde(default)]
    pub top_similarity: Option<f32>,
    /// Refiner name → rank (1-based) of the first result within the radius, if any.
    pub first_correct: BTreeMap<String, Option<usize>>,
    /// Refiner name → the answer's trust flag (the per-query view of the trusted precision and
    /// recall of each result).
    pub trusted: BTreeMap<String, bool>,
    /// Refiner name → the trust rule's evidence (STPE used queries as the rule counts them, PF
    /// age); with `trust_margin` and `trust_spread` it lets another rule be replayed offline
    /// (`scripts/trust_sweep.py`).
    #[serde(default)]
    pub trust_evidence: BTreeMap<String, usize>,
    /// Refiner name → the top score over the best rival's (`None`: no rival).
    #[serde(default)]
    pub trust_margin: BTreeMap<String, Option<f64>>,
    /// Refiner name → the estimate's spread (`l2rsi_core::refine::spread`) for the STPE
    /// refiners; `None` for PF and `none`, whose rule does not check it.
    #[serde(default)]
    pub trust_spread: BTreeMap<String, Option<f64>>,
    /// Refiner name → whether the mode of STPE's density near its estimate lies on the map
    /// (`trust_mode_on_map`); `None` for PF and `none`.
    #[serde(default)]
    pub trust_mode_on_map: BTreeMap<String, Option<bool>>,
    /// Refiner name → the first result's submap centre (map CRS), so that where a wrong answer
    /// lies (a near miss or a look-alike far away) and whether two refiners agree can be read
    /// offline; `None`: an empty ranking.
    #[serde(default)]
    pub answer: BTreeMap<String, Option<[f64; 2]>>,
    /// Refiner name → how far the answer `trust_stable_queries` queries back, shifted by the
    /// track since, lies from this one (the trust rule's stability check; `None`: nothing to
    /// compare yet, or the check is off).
    #[serde(default)]
    pub trust_answer_drift_m: BTreeMap<String, Option<f64>>,
    /// Refiner name → the estimate's position (map CRS; STPE: the mean of `P_t` over the top
    /// submap's square), so that how far it sits from the answer's centre can be read offline.
    #[serde(default)]
    pub estimate: BTreeMap<String, Option<[f64; 2]>>,
}

fn pct(v: f64) -> String {
    format!("{:.2}", 100.0 * v)
}

fn ms(v: f64) -> String {
    if v >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

impl Report {
    /// The human summary.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let sha = |h: &str| h.chars().take(12).collect::<String>();
        let _ = writeln!(s, "# l2rsi eval — {}\n", self.label);
        let _ = writeln!(
            s,
            "- drive `{}`: {} of {} queries, {:.0} m, EPSG:{}, simulator seed {}",
            self.drive.name,
            self.queries,
            self.drive.queries_total,
            self.drive.length_m,
            self.drive.epsg,
            self.drive.seed
        );
        let _ = writeln!(
            s,
            "- map `{}`: {} submaps, EPSG:{}, model {} (sha256 {}…)",
            self.map.name,
            self.map.submaps,
            self.map.epsg,
            self.map.model_name,
            sha(&self.map.model_sha256)
        );
        let kind = match self.search.kind {
            SearchKind::Hnsw => "hnsw",
            SearchKind::Exact => "exact",
        };
        let _ = writeln!(
            s,
            "- search {kind} (ef {}), {} candidates per query; C = {}, K = {} (stpe-recover {}), PF K = {}, σ_min = {} m, λ = {} (stpe-recover {} on maps with room for a window), L = {}, scope {:?}; seed {}",
            self.search.ef,
            self.search.candidates,
            self.params.top_c,
            self.params.k,
            self.params.recover_k,
            self.params.pf_k,
            self.params.sigma_min_m,
            self.params.lambda,
            self.params.recover_lambda,
            self.params.window_len,
            self.params.scope,
            self.seed
        );
        let _ = writeln!(
            s,
            "- unreachable (no submap centre within {} m of the truth): {} of {} queries",
            self.recall_radius_m, self.unreachable, self.queries
        );
        let _ = writeln!(
            s,
            "- unseen (none of the query's own first {UNSEEN_CANDIDATES} candidates within {} m of the truth): {} of {} queries, the longest run {:.0} m\n",
            self.recall_radius_m, self.unseen.queries, self.queries, self.unseen.longest_m
        );
        let _ = writeln!(s, "## Recall (%) at {} m\n", self.recall_radius_m);
        let _ = writeln!(s, "| refiner | R@1 | R@5 | R@10 | R@30 | R@1 reachable | R@10 reachable |");
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|");
        for r in &self.results {
            let cells: Vec<String> = r.recall.recall.iter().map(|x| pct(x.recall)).collect();
            let reach = |n: usize| {
                r.recall
                    .recall_reachable
                    .iter()
                    .find(|x| x.n == n)
                    .and_then(|x| x.recall)
                    .map_or_else(|| "–".to_string(), pct)
            };
            let _ = writeln!(s, "| {} | {} | {} | {} |", r.refiner, cells.join(" | "), reach(1), reach(10));
        }
        let _ = writeln!(
            s,
            "\n## Robustness over the drive (correct = rank 1 within {} m)\n",
            self.recall_radius_m
        );
        let _ = writeln!(
            s,
            "| refiner | longest wrong stretch (m) | unseen at the start (m) | first correct after (m) | recoveries | mean / longest recovery (m) | ends wrong | trusted | trusted precision | trusted recall |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---|---:|---:|---:|");
        let opt_m = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |m| format!("{m:.0}"));
        let opt_pct = |v: Option<f64>| v.map_or_else(|| "–".to_string(), pct);
        for r in &self.results {
            let b = &r.robustness;
            let _ = writeln!(
                s,
                "| {} | {:.0} | {:.0} | {} | {} | {} / {} | {} | {} | {} | {} |",
                r.refiner,
                b.longest_wrong_m,
                b.unseen_at_start_m,
                opt_m(b.first_correct_m),
                b.recoveries,
                opt_m(b.mean_recovery_m),
                opt_m(b.max_recovery_m),
                if b.ends_wrong { "yes" } else { "no" },
                b.trusted,
                opt_pct(b.trusted_precision),
                opt_pct(b.trusted_recall)
            );
        }
        let _ = writeln!(s, "\n## Time per query (ms)\n");
        let _ = writeln!(s, "| stage | median | p90 | mean |");
        let _ = writeln!(s, "|---|---:|---:|---:|");
        let mut row = |name: &str, t: &TimeSummary| {
            let _ = writeln!(s, "| {name} | {} | {} | {} |", ms(t.median_ms), ms(t.p90_ms), ms(t.mean_ms));
        };
        row("read + parse", &self.times.load);
        row("BEV", &self.times.bev);
        row("embedding", &self.times.embed);
        row("search", &self.times.search);
        for r in &self.results {
            if let Some(t) = self.times.refine.get(&r.refiner.to_string()) {
                row(&format!("refinement ({})", r.refiner), t);
            }
        }
        if let Some(n) = &self.noise {
            let _ = writeln!(
                s,
                "\n## Motion-model noise: Recall@1 (%), mean of {} run{}\n\nExtra uniform noise on each odometry increment: yaw ±ε_yaw, translation ±ε_xy (per axis ±ε_xy/√2).\n",
                n.runs,
                if n.runs == 1 { "" } else { "s" }
            );
            for &f in &n.refiners {
                let get = |yaw: f64, xy: f64| {
                    n.cells
                        .iter()
                        .find(|c| c.refiner == f && c.yaw_deg == yaw && c.xy_m == xy)
                        .map(|c| c.recall_at_1)
                };
                let _ = writeln!(s, "### {f}\n");
                if n.diagonal {
                    let _ = writeln!(s, "| ε_yaw, ε_xy | R@1 |\n|---|---:|");
                    for (&yaw, &xy) in n.yaw_levels_deg.iter().zip(&n.xy_levels_m) {
                        let v = get(yaw, xy).map_or_else(|| "–".into(), pct);
                        let _ = writeln!(s, "| ±{yaw}°, ±{xy} m | {v} |");
                    }
                } else {
                    let head: Vec<String> = n.yaw_levels_deg.iter().map(|y| format!("ε_yaw ±{y}°")).collect();
                    let _ = writeln!(s, "| | {} |", head.join(" | "));
                    let _ = writeln!(s, "|---|{}", "---:|".repeat(head.len()));
                    for &xy in &n.xy_levels_m {
                        let cells: Vec<String> = n
                            .yaw_levels_deg
                            .iter()
                            .map(|&yaw| get(yaw, xy).map_or_else(|| "–".into(), pct))
                            .collect();
                        let _ = writeln!(s, "| ε_xy ±{xy} m | {} |", cells.join(" | "));
                    }
                }
                let _ = writeln!(s);
            }
        }
        s
    }
}
