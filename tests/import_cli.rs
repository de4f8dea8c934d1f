//! `l2rsi map import` as a user runs it: a GeoTIFF and a PNG + world file, a killed import that
//! leaves nothing visible, and refusals with a non-zero exit.

mod common;

use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::submap::{grid_centres, SubmapParams};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn l2rsi(dir: &Path, db_url: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_l2rsi"));
    let config = common::test_config(dir, db_url);
    let file = dir.join("config.toml");
    std::fs::write(&file, toml::to_string(&config).unwrap()).unwrap();
    c.arg("--config").arg(file).env("L2RSI_LOG", "warn");
    c
}

async fn stored(db_url: &str) -> Vec<(String, usize)> {
    let store = l2rsi::storage::connect(db_url, 1).await.unwrap();
    store.migrate().await.unwrap();
    store.list_maps().await.unwrap().into_iter().map(|m| (m.name, m.submap_count)).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn geotiff_and_png_imports_match_the_grid() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let raster = city(&CityParams { width_m: 400.0, height_m: 300.0, seed: 5, ..Default::default() });
    let expected = grid_centres(&raster, &SubmapParams::default()).len();
    assert!(expected > 50);
    let tif = dir.path().join("city.tif");
    l2rsi::raster::geotiff::write(&raster, &tif).unwrap();
    let out = l2rsi(dir.path(), &db.url)
        .args(["map", "import"])
        .arg(&tif)
        .args(["--name", "tif"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let png = dir.path().join("city.png");
    l2rsi::raster::png::write(&raster, &png).unwrap();
    let out = l2rsi(dir.path(), &db.url)
        .args(["map", "import"])
        .arg(&png)
        .args(["--name", "png", "--epsg", "32632"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(stored(&db.url).await, vec![("png".into(), expected), ("tif".into(), expected)]);

    // Refusals: a PNG without --epsg, a name that exists, a missing file — each exits non-zero with a message.
    for args in [
        vec!["map", "import", png.to_str().unwrap(), "--name", "x"],
        vec!["map", "import", tif.to_str().unwrap(), "--name", "tif"],
        vec!["map", "import", "/nonexistent.tif", "--name", "y"],
    ] {
        let out = l2rsi(dir.path(), &db.url).args(&args).output().unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("error:"), "{args:?}: {err}");
    }
    // Class values out of range are refused, naming the pixel.
    let mut bad = raster.clone();
    bad.data[3 * bad.width + 2] = 7;
    let bad_tif = dir.path().join("bad.tif");
    l2rsi::raster::geotiff::write(&bad, &bad_tif).unwrap();
    let out = l2rsi(dir.path(), &db.url)
        .args(["map", "import"])
        .arg(&bad_tif)
        .args(["--name", "bad"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("(col 2, row 3)"));
    assert_eq!(stored(&db.url).await.len(), 2);
}

/// Kill the importer at several moments: nothing is ever half-visible, and a re-run completes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_import_leaves_nothing_and_can_be_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let raster = city(&CityParams { width_m: 2000.0, height_m: 2000.0, seed: 9, ..Default::default() });
    let expected = grid_centres(&raster, &SubmapParams::default()).len();
    let tif = dir.path().join("big.tif");
    l2rsi::raster::geotiff::write(&raster, &tif).unwrap();
    for delay_ms in [200u64, 500, 800, 1100, 1400, 1800] {
        let mut child = l2rsi(dir.path(), &db.url)
            .args(["map", "import"])
            .arg(&tif)
            .args(["--name", "big"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        let _ = child.kill(); // SIGKILL: no cleanup code runs
        let _ = child.wait();
        // Atomic: either nothing, or the whole map with every submap.
        let maps = stored(&db.url).await;
        match maps.as_slice() {
            [] => {}
            [(name, n)] if name == "big" && *n == expected => {
                let store = l2rsi::storage::connect(&db.url, 1).await.unwrap();
                let rec = store.get_map("big").await.unwrap().unwrap();
                assert_eq!(store.load_submaps(&rec).await.unwrap().centres.len(), expected);
                break; // the import committed before the kill
            }
            other => panic!("killed after {delay_ms} ms, half-visible: {other:?}"),
        }
    }
    let out = l2rsi(dir.path(), &db.url)
        .args(["map", "import"])
        .arg(&tif)
        .args(["--name", "big", "--replace"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(stored(&db.url).await, vec![("big".into(), expected)]);
}
