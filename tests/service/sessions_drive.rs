//! The method end to end through HTTP, as a vehicle uses it: a ray-cast LiDAR drive through the
//! OpenStreetMap world of central Munich (`l2rsi sim world` + `sim drive`), the map imported with
//! the shipped trained encoder, and every submap posted as a KITTI point cloud to sessions with
//! the refiners `none`, `stpe`, `pf` and `stpe-recover`. STPE must beat single queries by a wide
//! margin, and `stpe-recover` must keep that margin through the HTTP path.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use serde_json::{json, Value};

fn within_30m(result: &Value, key: &str, truth: [f64; 2]) -> bool {
    result[key][0]["easting"]
        .as_f64()
        .zip(result[key][0]["northing"].as_f64())
        .is_some_and(|(e, n)| (e - truth[0]).hypot(n - truth[1]) <= 30.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stpe_beats_single_queries_on_a_simulated_lidar_drive() {
    let Some(osm) = common::munich_osm() else { return };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let db = common::TestDb::sqlite(d);
    let mut config = common::test_config(d, &db.url);
    // v1, the weaker of the shipped trained encoders: its candidates are noisy but informative
    // (single-query R@1 ≈ 50 % here), which is the regime STPE is for. With v2 `none` already
    // finds ≈ 80 % of these places and the margin left for STPE is smaller.
    config.encoder.model = common::root().join("models/l2rsi-cnn-v1.onnx");
    // 600 m of driving.
    let (_, drive) = common::munich_map(&osm, &config, d);

    let (manifest, drive_dir) = l2rsi::drive::DriveManifest::load(&drive).unwrap();
    assert!(manifest.queries.len() >= 100, "{} queries", manifest.queries.len());
    let server = common::Server::start(&config, d);
    let client = server.client();
    let mut recall = std::collections::BTreeMap::new();
    for refiner in ["none", "stpe", "pf", "stpe-recover"] {
        let r = client
            .post(server.url("/v1/sessions"))
            .json(&json!({"map": "munich", "refiner": refiner}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
        let (mut hits, mut n) = (0usize, 0usize);
        // Batches of 5 submaps (25 m of driving), each a KITTI cloud + labels in base_link.
        for batch in manifest.queries.chunks(5) {
            let mut items = Vec::new();
            let mut form = reqwest::multipart::Form::new();
            for q in batch {
                let (cp, lp) = (format!("c{}", q.seq), format!("l{}", q.seq));
                items.push(json!({
                    "seq": q.seq, "timestamp": q.timestamp_s, "yaw": q.mag_yaw,
                    "odom": {"x": q.odom.x, "y": q.odom.y, "yaw": q.odom.yaw},
                    "cloud_part": cp, "labels_part": lp, "format": "kitti",
                }));
                let bin = std::fs::read(drive_dir.join(&q.cloud)).unwrap();
                let labels = std::fs::read(drive_dir.join(&q.labels)).unwrap();
                form = form
                    .part(cp.clone(), reqwest::multipart::Part::bytes(bin).file_name(format!("{cp}.bin")))
                    .part(lp, reqwest::multipart::Part::bytes(labels));
            }
            let form = form.text("queries", json!({"queries": items}).to_string());
            let r = client
                .post(server.url(&format!("/v1/sessions/{id}/queries")))
                .multipart(form)
                .send()
                .await
                .unwrap();
            let status = r.status();
            let body: Value = r.json().await.unwrap();
            assert_eq!(status, 200, "{body}");
            for (res, q) in body["results"].as_array().unwrap().iter().zip(batch) {
                assert_eq!(res["seq"], q.seq);
                // The first 20 queries (100 m) fill the window; score the rest.
                if q.seq >= 20 {
                    n += 1;
                    hits += within_30m(res, "refined", [q.truth.x, q.truth.y]) as usize;
                }
            }
        }
        recall.insert(refiner, hits as f64 / n as f64);
    }
    eprintln!("Recall@1 (30 m) after the first 100 m, through HTTP: {recall:?}");
    let (none, stpe, pf) = (recall["none"], recall["stpe"], recall["pf"]);
    // The trained encoder alone finds about a third of the places on this map (eval: 31 %).
    assert!(none > 0.1 && none < 0.7, "none {none}");
    assert!(stpe >= none + 0.25, "STPE {stpe} must beat none {none} by a wide margin");
    assert!(stpe >= 0.6, "STPE {stpe}");
    // PF lies between them on the benchmark; here it must at least not fall below `none`.
    assert!(pf >= none, "PF {pf} vs none {none}");
    let recover = recall["stpe-recover"];
    assert!(
        recover >= none + 0.25 && recover >= stpe - 0.1,
        "stpe-recover {recover} vs STPE {stpe}, none {none}"
    );
}
