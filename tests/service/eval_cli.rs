//! `l2rsi eval` as a user runs it: a generated city imported as a map, a small drive written
//! next to it (clouds sampled from the map raster), the report checked against a direct
//! computation; and refusals of bad input with a non-zero exit.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use l2rsi::drive::{DriveManifest, DriveQuery, Pose2, DRIVE_FORMAT};
use l2rsi::eval::report::Report;
use l2rsi::lidar::{
    bev_from_points, parse_kitti, write_kitti, BevParams, LabelLut, ParseOptions, PointCloud,
};
use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::raster::SemanticRaster;
use l2rsi::submap::{cut_submap, grid_centres, SubmapParams};
use std::collections::HashSet;
use std::path::Path;

/// The longest walk over neighbouring grid centres (20 m steps, going straight when it can,
/// never revisiting), up to `max` centres.
fn walk(raster: &SemanticRaster, max: usize) -> Vec<(f64, f64)> {
    let g = 20.0;
    let nodes: Vec<(i64, i64)> = grid_centres(raster, &SubmapParams::default())
        .iter()
        .map(|c| ((c.e / g).round() as i64, (c.n / g).round() as i64))
        .collect();
    let set: HashSet<(i64, i64)> = nodes.iter().copied().collect();
    let mut best: Vec<(i64, i64)> = Vec::new();
    for &start in nodes.iter().step_by(7) {
        for d0 in [(1, 0), (0, 1), (-1, 0), (0, -1)] {
            let (mut path, mut seen, mut d) = (vec![start], HashSet::from([start]), d0);
            while path.len() < max {
                let p = path[path.len() - 1];
                let next = [d, (-d.1, d.0), (d.1, -d.0)]
                    .into_iter()
                    .map(|dd| (dd, (p.0 + dd.0, p.1 + dd.1)))
                    .find(|(_, q)| set.contains(q) && !seen.contains(q));
                let Some((dd, q)) = next else { break };
                d = dd;
                path.push(q);
                seen.insert(q);
            }
            if path.len() > best.len() {
                best = path;
            }
        }
        if best.len() >= max {
            break;
        }
    }
    best.iter().map(|&(i, j)| (i as f64 * g, j as f64 * g)).collect()
}

fn label_of(class: u8) -> u32 {
    match class {
        1 => 40,
        2 => 48,
        3 => 70,
        4 => 50,
        _ => 0,
    }
}

/// A clean cloud in base_link: one point per non-empty cell of the north-up submap cut at the
/// truth, at the cell centre.
fn sampled_cloud(raster: &SemanticRaster, e: f64, n: f64, yaw: f64, px: usize) -> PointCloud {
    let img = cut_submap(raster, e, n, 60.0, px);
    let cell = 60.0 / px as f64;
    let (s, c) = yaw.sin_cos();
    let mut cloud = PointCloud::default();
    for row in 0..px {
        for col in 0..px {
            let class = img.data[row * px + col];
            if class == 0 {
                continue;
            }
            let de = -30.0 + (col as f64 + 0.5) * cell;
            let dn = 30.0 - (row as f64 + 0.5) * cell;
            let (x, y) = (c * de + s * dn, -s * de + c * dn);
            cloud.push([x as f32, y as f32, if class == 4 { 6.0 } else { -1.7 }], label_of(class));
        }
    }
    cloud
}

/// Writes a drive along `path` plus `extra_far` queries far outside the map; returns the truth.
fn write_drive(dir: &Path, raster: &SemanticRaster, path: &[(f64, f64)], extra_far: usize) {
    std::fs::create_dir_all(dir.join("clouds")).unwrap();
    let mut pts = path.to_vec();
    let (le, ln) = pts[pts.len() - 1];
    for k in 0..extra_far {
        pts.push((le + 2000.0 + 20.0 * k as f64, ln));
    }
    let (rot, off) = (0.7f64, (150.0, -80.0));
    let (rs, rc) = rot.sin_cos();
    let mut queries = Vec::new();
    let mut dist = 0.0;
    let mut yaw = 0.0;
    for (i, &(e, n)) in pts.iter().enumerate() {
        if let Some(&(ne, nn)) = pts.get(i + 1) {
            yaw = (nn - n).atan2(ne - e);
        }
        if i > 0 {
            let (pe, pn) = pts[i - 1];
            dist += ((e - pe).powi(2) + (n - pn).powi(2)).sqrt();
        }
        let cloud = if i < path.len() {
            sampled_cloud(raster, e, n, yaw, 128)
        } else {
            // Far away: a plain road patch.
            let mut c = PointCloud::default();
            for k in 0..400 {
                c.push([(k % 20) as f32 - 10.0, (k / 20) as f32 - 10.0, -1.7], 40);
            }
            c
        };
        let (bin, lab) = write_kitti(&cloud);
        let (cf, lf) = (format!("clouds/{i:06}.bin"), format!("clouds/{i:06}.label"));
        std::fs::write(dir.join(&cf), bin).unwrap();
        std::fs::write(dir.join(&lf), lab).unwrap();
        let (x, y) = (rc * e - rs * n + off.0, rs * e + rc * n + off.1);
        queries.push(DriveQuery {
            seq: i as u64,
            timestamp_s: i as f64 * 2.0,
            cloud: cf,
            labels: lf,
            points: cloud.len(),
            truth: Pose2 { x: e, y: n, yaw },
            mag_yaw: yaw + 0.03 * ((i % 5) as f64 - 2.0) / 2.0,
            odom: Pose2 { x, y, yaw: yaw + rot },
            distance_m: dist,
        });
    }
    let m = DriveManifest {
        format: DRIVE_FORMAT.into(),
        epsg: raster.crs.epsg(),
        name: "test-drive".into(),
        seed: 3,
        params: serde_json::json!({"generator": "tests/eval_cli.rs"}),
        queries,
    };
    m.save(dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eval_reports_recall_timings_and_noise_table() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let config = common::test_config(dir.path(), &db.url);
    let raster = city(&CityParams { width_m: 600.0, height_m: 600.0, seed: 3, ..Default::default() });
    let submaps = common::import_city(&config, &raster).await;
    let path = walk(&raster, 40);
    assert!(path.len() >= 30, "walk of {} centres", path.len());
    let drive = dir.path().join("drive");
    write_drive(&drive, &raster, &path, 2);
    let n_queries = path.len() + 2;

    let out_dir = dir.path().join("out");
    let out = common::l2rsi_on(dir.path(), &db.url)
        .args(["eval", "--map", "city", "--noise-table", "--noise-runs", "2", "--seed", "5", "--label", "t"])
        .arg("--drive")
        .arg(&drive)
        .arg("--out-dir")
        .arg(&out_dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    println!("{stdout}");
    assert!(stdout.contains("## Recall (%)"), "{stdout}");
    let md = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    assert_eq!(md, stdout);
    let report: Report =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("report.json")).unwrap()).unwrap();

    assert_eq!(report.queries, n_queries);
    assert_eq!(report.drive.queries_total, n_queries);
    assert_eq!(report.map.submaps, submaps);
    assert_eq!(report.map.name, "city");
    assert_eq!(report.unreachable, 2);
    assert_eq!(report.unreachable_seqs, vec![path.len() as u64, path.len() as u64 + 1]);
    assert_eq!(report.per_query.len(), n_queries);
    assert_eq!(report.params.top_n, 30);
    let names: Vec<String> = report.results.iter().map(|r| r.refiner.to_string()).collect();
    assert_eq!(names, ["none", "pf", "stpe", "stpe-recover"]);
    for r in &report.results {
        let v: Vec<f64> = r.recall.recall.iter().map(|x| x.recall).collect();
        assert_eq!(r.recall.recall.iter().map(|x| x.n).collect::<Vec<_>>(), [1, 5, 10, 30]);
        assert!(v.iter().all(|x| (0.0..=1.0).contains(x)), "{v:?}");
        assert!(v.windows(2).all(|w| w[0] <= w[1]), "{}: {v:?}", r.refiner);
        // The two far queries can never count.
        assert!(r.recall.recall[3].hits <= path.len());
        let reach = r.recall.recall_reachable[0].recall.unwrap();
        assert!((reach - r.recall.recall[0].hits as f64 / path.len() as f64).abs() < 1e-12);
        // The robustness figures count the same answers as Recall@1.
        let b = &r.robustness;
        assert_eq!(b.correct, r.recall.recall[0].hits, "{}", r.refiner);
        assert!(b.trusted_correct <= b.trusted.min(b.correct));
        // The per-query trust flags and ranks add up to the same counts.
        let name = r.refiner.to_string();
        let flags: Vec<(bool, bool)> =
            report.per_query.iter().map(|q| (q.trusted[&name], q.first_correct[&name] == Some(1))).collect();
        assert_eq!(flags.iter().filter(|f| f.0).count(), b.trusted, "{name}");
        assert_eq!(flags.iter().filter(|f| f.0 && f.1).count(), b.trusted_correct, "{name}");
        // What the rule weighed is in per_query too, and replaying the rule from it gives each
        // flag back (what scripts/trust_sweep.py relies on to try other rules offline).
        let p = &report.params;
        let stpe_like = |n: &str| n == "stpe" || n == "stpe-recover";
        for (i, q) in report.per_query.iter().enumerate() {
            let replayed = name != "none"
                && q.trust_evidence[&name] >= p.trust_min_used
                && q.trust_margin[&name].is_none_or(|m| m >= p.trust_min_ratio)
                && q.trust_spread[&name].is_none_or(|s| s <= p.trust_max_spread)
                && (!p.trust_mode_on_map || q.trust_mode_on_map[&name] != Some(false))
                && q.top_similarity.is_some_and(|s| f64::from(s) >= p.trust_min_similarity)
                && (p.trust_stable_queries == 0
                    || q.trust_answer_drift_m[&name].is_some_and(|d| d <= p.trust_stable_m));
            assert_eq!(replayed, q.trusted[&name], "{name} query {}", q.seq);
            assert_eq!(q.trust_mode_on_map[&name].is_some(), stpe_like(&name), "{name} query {}", q.seq);
            // The stability check compares each answer with the one `trust_stable_queries` back.
            let with_drift = name != "none" && i >= p.trust_stable_queries;
            assert_eq!(q.trust_answer_drift_m[&name].is_some(), with_drift, "{name} query {}", q.seq);
            // The answer is the first result: within 30 m of the truth exactly when Recall@1 counts it.
            let a = q.answer[&name].unwrap_or_else(|| panic!("{name} query {}: no answer", q.seq));
            let within = (a[0] - q.truth[0]).hypot(a[1] - q.truth[1]) <= report.recall_radius_m;
            assert_eq!(within, q.first_correct[&name] == Some(1), "{name} query {}", q.seq);
            // Every refiner's estimate lies in its answer's square (STPE: P_t restricted to it).
            let e = q.estimate[&name].unwrap_or_else(|| panic!("{name} query {}: no estimate", q.seq));
            let r = report.params.r_m + 1e-9;
            assert!(
                (e[0] - a[0]).abs() <= r && (e[1] - a[1]).abs() <= r,
                "{name} query {}: {e:?} {a:?}",
                q.seq
            );
        }
        // The two far queries at the end are wrong: the drive ends on a wrong stretch.
        assert!(b.ends_wrong && b.longest_wrong_m >= 0.0, "{}: {b:?}", r.refiner);
        assert!(b.first_correct_m.is_some() == (b.correct > 0));
    }
    // Each query's first candidate's similarity is reported (a cosine similarity).
    assert!(
        report.per_query.iter().all(|q| q.top_similarity.is_some_and(|s| (-1.0..=1.0001).contains(&s))),
        "top_similarity"
    );
    assert!(stdout.contains("| longest wrong stretch (m) |"), "{stdout}");
    for t in [&report.times.bev, &report.times.embed, &report.times.search] {
        assert_eq!(t.samples, n_queries);
        assert!(t.median_ms >= 0.0 && t.p90_ms >= t.median_ms);
    }
    assert_eq!(report.times.refine.len(), 4);

    // Noise table: 25 settings × pf, stpe, stpe-recover, 2 runs each; each refiner's noise-free
    // cell's first run repeats the main result.
    let noise = report.noise.as_ref().unwrap();
    assert_eq!(noise.cells.len(), 75);
    for c in &noise.cells {
        assert_eq!(c.runs.len(), 2);
        assert!((0.0..=1.0).contains(&c.recall_at_1));
        if c.yaw_deg == 0.0 && c.xy_m == 0.0 {
            let main = report.results.iter().find(|r| r.refiner == c.refiner).unwrap();
            assert_eq!(c.runs[0], main.recall.recall[0].recall, "{}", c.refiner);
        }
    }

    // `none` Recall@1 by a direct call of the service's pieces: parse, BEV, embed, search.
    let service = l2rsi::app::Service::open(config.clone()).await.unwrap();
    let map = service.maps.get(&service.store, &service.encoder, "city").await.unwrap();
    let (manifest, ddir) = DriveManifest::load(&drive).unwrap();
    let info = service.encoder.info();
    let bev = BevParams { submap_m: info.submap_m, input_px: info.input_px, ..BevParams::default() };
    let mut hits = 0;
    for (q, pq) in manifest.queries.iter().zip(&report.per_query) {
        let bin = std::fs::read(ddir.join(&q.cloud)).unwrap();
        let lab = std::fs::read(ddir.join(&q.labels)).unwrap();
        let cloud = parse_kitti(&bin, &lab, &ParseOptions::default()).unwrap().cloud;
        let (img, _) = bev_from_points(&cloud, q.mag_yaw, &LabelLut::default(), &bev).unwrap();
        let d = service.encoder.embed(&[img]).unwrap();
        let top = map.search(&d, report.search.candidates, config.index.search, report.search.ef);
        let c = &map.centres[top[0].submap as usize];
        let ok = (c.e - q.truth.x).hypot(c.n - q.truth.y) <= 30.0;
        hits += usize::from(ok);
        assert_eq!(ok, pq.first_correct["none"] == Some(1), "query {}", q.seq);
        // `none` ranks the first 30 candidates: a query sees its truth when one of them is right.
        assert_eq!(pq.seen, pq.first_correct["none"].is_some(), "query {}", q.seq);
        assert_eq!(pq.distance_m, q.distance_m, "query {}", q.seq);
    }
    scripts_read_the_report(dir.path(), &out_dir, &report);

    let none = &report.results[0];
    assert_eq!(none.recall.recall[0].hits, hits);
    // Clean clouds at grid centres look like the map's own submaps.
    let r1 = none.recall.recall_reachable[0].recall.unwrap();
    assert!(r1 >= 0.8, "none R@1 over reachable = {r1}");

    // Deterministic for a seed: a second run gives the same figures.
    let out_dir2 = dir.path().join("out2");
    let out = common::l2rsi_on(dir.path(), &db.url)
        .args(["eval", "--map", "city", "--refiners", "stpe,pf,none", "--seed", "5", "--limit", "30"])
        .args(["--set", "k=5", "--set", "pf_k=10"])
        .arg("--drive")
        .arg(&drive)
        .arg("--out-dir")
        .arg(&out_dir2)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r2: Report =
        serde_json::from_str(&std::fs::read_to_string(out_dir2.join("report.json")).unwrap()).unwrap();
    println!("{}", String::from_utf8_lossy(&out.stdout));
    assert_eq!(r2.queries, 30);
    assert!(r2.noise.is_none());
    assert_eq!((r2.params.k, r2.params.pf_k), (5, 10));
    // On a map this small, K = 30 (a tenth of the map) blurs STPE; with a small K the drive's
    // exact odometry must carry both filters to a high Recall@1.
    for (i, min) in [(0, 0.7), (1, 0.6)] {
        let r = &r2.results[i];
        assert!(r.recall.recall[0].recall >= min, "{}: {:?}", r.refiner, r.recall);
    }
    for (a, b) in report.per_query[..30].iter().zip(&r2.per_query) {
        assert_eq!(a.first_correct["none"], b.first_correct["none"]);
    }
    db.cleanup().await;
}

/// `scripts/summarize_seeds.py` and `scripts/wrong_answers.py` on the report as a one-seed row:
/// their figures are the report's (what the benchmark tables are made of).
fn scripts_read_the_report(dir: &Path, out_dir: &Path, report: &Report) {
    let row = dir.join("row");
    std::fs::create_dir_all(row.join("seed-1")).unwrap();
    std::fs::copy(out_dir.join("report.json"), row.join("seed-1/report.json")).unwrap();
    let run = |script: &str, args: &[&str]| {
        let out = std::process::Command::new("python3")
            .arg(common::root().join("scripts").join(script))
            .args(args)
            .arg(format!("t={}", row.display()))
            .output()
            .unwrap();
        assert!(out.status.success(), "{script}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    };
    // The table row of `refiner`, its cells trimmed.
    let cells = |table: &str, refiner: Option<&str>| -> Vec<String> {
        table
            .lines()
            .map(|l| l.trim_matches('|').split('|').map(|c| c.trim().to_string()).collect::<Vec<_>>())
            .find(|c| c[0] == "t" && refiner.is_none_or(|r| c[1] == r))
            .unwrap_or_else(|| panic!("no row for {refiner:?} in {table}"))
    };
    let n = report.queries as f64;
    let pct = |k: usize| format!("{:.1}", 100.0 * k as f64 / n);
    let summary = run("summarize_seeds.py", &[]);
    for r in &report.results {
        let name = r.refiner.to_string();
        let b = &r.robustness;
        let c = cells(&summary, Some(&name));
        let one = |v: f64, digits: usize| format!("{v:.digits$} ({v:.digits$}–{v:.digits$})");
        assert_eq!(c[3], one(100.0 * r.recall.recall[0].recall, 1), "{name}: {c:?}");
        assert_eq!(c[4], one(b.longest_wrong_m, 0), "{name}: {c:?}");
        let first = b.first_correct_m.map_or("–".to_string(), |m| one(m, 0));
        assert_eq!((&c[5], &c[6]), (&first, &one(b.max_recovery_m.unwrap_or(0.0), 0)), "{name}: {c:?}");

        // Each wrong answer in one class: off the map, before the first correct, later.
        // `--seeds 1` reads the one seed folder there is (as scripts/bench_robust.sh calls it).
        let wrong_table = run("wrong_answers.py", &["--refiner", &name, "--seeds", "1"]);
        let w = cells(&wrong_table, None);
        let correct: Vec<bool> = report.per_query.iter().map(|q| q.first_correct[&name] == Some(1)).collect();
        let first = correct.iter().position(|&c| c).unwrap_or(correct.len());
        let (mut off, mut start, mut later) = (0, 0, 0);
        for (i, q) in report.per_query.iter().enumerate().filter(|(i, _)| !correct[*i]) {
            match (q.reachable, i < first) {
                (false, _) => off += 1,
                (true, true) => start += 1,
                (true, false) => later += 1,
            }
        }
        assert_eq!(off + start + later, report.queries - b.correct, "{name}");
        assert_eq!(off, report.unreachable, "{name}: the far queries are always wrong");
        // Unseen: runs of queries whose own candidates hold nothing within the radius, along the
        // driven path; at the start: those beginning before the refiner's first correct answer.
        // Recomputed here from the `none` rankings, against the report's and the script's.
        let (unseen, unseen_at_start) = unseen_stretches(report, first);
        assert!(unseen > 0.0, "the two far queries are unseen");
        assert_eq!(report.unseen.longest_m, unseen);
        assert_eq!(b.unseen_at_start_m, unseen_at_start, "{name}");
        let expected = [
            report.queries.to_string(),
            pct(off + start + later),
            pct(off),
            pct(start),
            pct(later),
            pct(report.queries - report.unreachable),
            format!("{unseen:.0}"),
            format!("{unseen_at_start:.0}"),
        ];
        assert_eq!(w[2..], expected, "{name}: {w:?}");
    }
}

/// The longest run of queries whose `none` ranking holds no result within the radius, and the
/// longest such run that begins before query `first` (m along the driven path, to the query
/// after the run, or to the last one).
fn unseen_stretches(report: &Report, first: usize) -> (f64, f64) {
    let q = &report.per_query;
    let unseen = |i: usize| q[i].first_correct["none"].is_none();
    let (mut longest, mut at_start, mut i) = (0.0f64, 0.0f64, 0);
    while i < q.len() {
        if !unseen(i) {
            i += 1;
            continue;
        }
        let run_start = i;
        while i < q.len() && unseen(i) {
            i += 1;
        }
        let len = q[i.min(q.len() - 1)].distance_m - q[run_start].distance_m;
        longest = longest.max(len);
        if run_start < first {
            at_start = at_start.max(len);
        }
    }
    (longest, at_start)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eval_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    // A valid but tiny drive (the map does not exist).
    let raster = city(&CityParams { width_m: 200.0, height_m: 200.0, seed: 2, ..Default::default() });
    let good = dir.path().join("good");
    let path = walk(&raster, 3);
    write_drive(&good, &raster, &path, 0);
    // Wrong format tag.
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let text = std::fs::read_to_string(good.join("drive.json")).unwrap();
    std::fs::write(bad.join("drive.json"), text.replace(DRIVE_FORMAT, "l2rsi-drive-0")).unwrap();
    let missing = dir.path().join("missing");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["--drive".into(), missing.display().to_string(), "--map".into(), "city".into()],
            "cannot read drive manifest",
        ),
        (vec!["--drive".into(), bad.display().to_string(), "--map".into(), "city".into()], "l2rsi-drive-0"),
        (
            vec!["--drive".into(), good.display().to_string(), "--map".into(), "nowhere".into()],
            "no map named \"nowhere\"",
        ),
        (
            vec![
                "--drive".into(),
                good.display().to_string(),
                "--map".into(),
                "city".into(),
                "--refiners".into(),
                "kalman".into(),
            ],
            "unknown refiner",
        ),
        (
            vec![
                "--drive".into(),
                good.display().to_string(),
                "--map".into(),
                "city".into(),
                "--set".into(),
                "lambda=2".into(),
            ],
            "lambda",
        ),
        (
            vec![
                "--drive".into(),
                good.display().to_string(),
                "--map".into(),
                "city".into(),
                "--set".into(),
                "lamda=0.2".into(),
            ],
            "lamda",
        ),
    ];
    for (args, msg) in cases {
        let out = common::l2rsi_on(dir.path(), &db.url)
            .arg("eval")
            .args(&args)
            .arg("--out-dir")
            .arg(dir.path().join("out"))
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("error:") && err.contains(msg), "{args:?}: {err}");
    }
    assert!(!dir.path().join("out").join("report.json").exists());
    db.cleanup().await;
}
