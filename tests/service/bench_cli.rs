//! `l2rsi bench sessions-load` as `scripts/bench_server.sh` and `scripts/bench_scaleout.sh` run
//! it: a generated city imported as a map, the service started in the process, a few vehicles
//! in closed and in open loop, the report read back; and refusals of bad flags with a
//! non-zero exit.

use crate::common;

use l2rsi::raster::synthetic::{city, CityParams};
use std::path::PathBuf;

/// The number after `label` in `text` (e.g. `"requests "` → 12).
fn figure_after(text: &str, label: &str) -> f64 {
    let rest = &text[text.find(label).unwrap_or_else(|| panic!("no {label:?} in {text}")) + label.len()..];
    let end = rest.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(rest.len());
    rest[..end].parse().unwrap_or_else(|_| panic!("no figure after {label:?} in {text}"))
}

async fn sessions_load_drives_a_fleet_and_reports_it(db_url: String, dir: PathBuf) {
    let config = common::test_config(&dir, &db_url);
    let raster = city(&CityParams { width_m: 400.0, height_m: 400.0, seed: 3, ..Default::default() });
    common::import_city(&config, &raster).await;
    let tif = dir.join("city.tif");
    l2rsi::raster::geotiff::write(&raster, &tif).unwrap();

    // `--map city --sessions 3 --queries 4` unless `extra` sets them (clap refuses a flag twice).
    let run = |extra: &[&str]| {
        let mut args = vec!["bench", "sessions-load"];
        for (flag, default) in [("--map", "city"), ("--sessions", "3"), ("--queries", "4")] {
            if !extra.contains(&flag) {
                args.extend([flag, default]);
            }
        }
        common::l2rsi_on(&dir, &db_url).args(args).arg("--raster").arg(&tif).args(extra).output().unwrap()
    };
    for (extra, mode) in [
        (&["--refiner", "stpe-recover"][..], "closed loop"),
        (&["--rate-hz", "20"][..], "open loop at 20 Hz per vehicle"),
    ] {
        let out = run(extra);
        let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{extra:?}: {stderr}");
        assert!(stdout.contains(mode), "{stdout}");
        assert!(stdout.contains("3 sessions × 4 queries"), "{stdout}");
        // Every timed query answered (the warm-up query of each session is not counted).
        assert_eq!(figure_after(&stdout, "requests "), 12.0, "{stdout}");
        let p50 = figure_after(&stdout, "latency p50 ");
        let max = figure_after(&stdout, "max ");
        assert!(p50 > 0.0 && p50 <= max, "{stdout}");
        assert!(figure_after(&stdout, "embed ") > 0.0, "the server's stage timings are read back: {stdout}");
        let refiner = if extra.contains(&"stpe-recover") { "refiner stpe-recover" } else { "refiner stpe," };
        assert!(stdout.contains(refiner), "{stdout}");
        if mode.starts_with("open") {
            assert!(stdout.contains("open loop: 0 errors"), "{stdout}");
        }
    }

    for (extra, says) in [
        (&["--rate-hz", "-1"][..], "--rate-hz must be a finite number"),
        (&["--rate-hz", "NaN"][..], "--rate-hz must be a finite number"),
        (&["--sessions", "0"][..], "--sessions and --queries must be at least 1"),
        (&["--refiner", "kalman"][..], "unknown refiner \"kalman\""),
        (&["--map", "nowhere"][..], "nowhere"),
    ] {
        let out = run(extra);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{extra:?} was accepted");
        assert!(stderr.contains(says), "{extra:?}: {stderr}");
    }
}

both_backends!(sessions_load, sessions_load_drives_a_fleet_and_reports_it);
