//! Point-cloud submaps through HTTP: localisation from a labelled cloud, the BEV render endpoint,
//! and refusals of broken uploads.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use l2rsi::lidar::{write_kitti, write_pcd, PcdEncoding, PointCloud};
use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::raster::SemanticRaster;
use l2rsi::semantics::{BUILDING, ROAD, SIDEWALK, VEGETATION};
use l2rsi::submap::{grid_centres, SubmapParams};
use serde_json::{json, Value};

/// The raster around `(ce, cn)` as a labelled cloud in base_link of a vehicle with `yaw`:
/// ground points with the raster's class (SemanticKITTI ids), buildings raised.
fn cloud_at(r: &SemanticRaster, ce: f64, cn: f64, yaw: f64) -> PointCloud {
    let mut cloud = PointCloud::with_capacity(20_000);
    let (s, c) = yaw.sin_cos();
    let mut y = -29.75;
    while y < 30.0 {
        let mut x = -29.75;
        while x < 30.0 {
            let (e, n) = (ce + x, cn + y);
            let (label, z) = match r.class_at(e, n) {
                ROAD => (40u32, -1.8f32),
                SIDEWALK => (48, -1.7),
                VEGETATION => (70, 1.0),
                BUILDING => (50, 6.0),
                _ => (10, -1.0), // a "car": ignored
            };
            // ENU offset → body frame.
            let bx = x * c + y * s;
            let by = -x * s + y * c;
            cloud.push([bx as f32, by as f32, z], label);
            x += 0.5;
        }
        y += 0.5;
    }
    cloud
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn point_clouds_localise_and_render() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let mut config = common::test_config(dir.path(), &db.url);
    config.lidar.max_points = 50_000;
    let raster = city(&CityParams { width_m: 600.0, height_m: 600.0, seed: 3, ..Default::default() });
    common::import_city(&config, &raster).await;
    let server = common::Server::start(&config, dir.path());
    let client = server.client();
    let centres = grid_centres(&raster, &SubmapParams::default());
    let mut first = 0;
    let picks: Vec<_> = centres.iter().step_by(centres.len() / 10).take(10).collect();
    for (i, c) in picks.iter().enumerate() {
        let yaw = 0.4 + i as f64 * 0.6;
        let pcd = write_pcd(&cloud_at(&raster, c.e, c.n, yaw), PcdEncoding::Binary);
        let form = reqwest::multipart::Form::new()
            .part("cloud", reqwest::multipart::Part::bytes(pcd).file_name("submap.pcd"))
            .text("query", json!({"yaw": yaw, "top_n": 5}).to_string());
        let r = client.post(server.url("/v1/maps/city/localize")).multipart(form).send().await.unwrap();
        let status = r.status();
        let b: Value = r.json().await.unwrap();
        assert_eq!(status, 200, "{b}");
        let top = &b["candidates"][0];
        if (top["easting"].as_f64().unwrap() - c.e).hypot(top["northing"].as_f64().unwrap() - c.n) <= 30.0 {
            first += 1;
        }
    }
    eprintln!("point-cloud queries at submap centres, top-1 within 30 m: {first}/10");
    assert!(first >= 8, "{first}/10");

    // The BEV endpoint: KITTI upload, class indices and colour.
    let c = centres[centres.len() / 2];
    let (bin, labels) = write_kitti(&cloud_at(&raster, c.e, c.n, 1.0));
    let form = || {
        reqwest::multipart::Form::new()
            .part("cloud", reqwest::multipart::Part::bytes(bin.clone()).file_name("000000.bin"))
            .part("labels", reqwest::multipart::Part::bytes(labels.clone()).file_name("000000.label"))
            .text("query", json!({"yaw": 1.0, "format": "kitti"}).to_string())
    };
    let r = client.post(server.url("/v1/bev")).multipart(form()).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.headers()["x-l2rsi-bev-stats"].to_str().unwrap().contains("kept="));
    let png = r.bytes().await.unwrap();
    let img = l2rsi::bev::png::decode_class_png(&png, 4096).unwrap();
    // The served BEV is exactly the scan's, read from the part's chunks as they arrived
    // (splits mid-record are covered by lidar::kitti's tests).
    let (whole, _) = l2rsi::lidar::bev_from_kitti(
        &bin,
        &labels,
        &l2rsi::lidar::ParseOptions::default(),
        1.0,
        &l2rsi::lidar::LabelLut::default(),
        &l2rsi::lidar::BevParams::default(),
    )
    .unwrap();
    assert!(img == whole, "the served BEV differs from the scan's");
    let expected = l2rsi::submap::cut_submap(&raster, c.e, c.n, 60.0, 128);
    let (mut same, mut total) = (0, 0);
    for (a, b) in img.data.iter().zip(&expected.data) {
        if *b != 0 {
            total += 1;
            same += (a == b) as usize;
        }
    }
    // Coarse test cloud (0.5 m spacing, rotated): the precise agreement test is lidar_bev_agreement.
    assert!(same as f64 / total as f64 > 0.85, "{same}/{total}");
    let r = client.post(server.url("/v1/bev?render=color")).multipart(form()).send().await.unwrap();
    let png = r.bytes().await.unwrap();
    let dec = png::Decoder::new(std::io::Cursor::new(png.to_vec())).read_info().unwrap();
    assert_eq!(dec.info().color_type, png::ColorType::Rgb);

    // Refusals.
    let post = |parts: Vec<(&'static str, Vec<u8>, &'static str)>, q: Value| {
        let mut f = reqwest::multipart::Form::new().text("query", q.to_string());
        for (name, bytes, file) in parts {
            f = f.part(name, reqwest::multipart::Part::bytes(bytes).file_name(file));
        }
        client.post(server.url("/v1/maps/city/localize")).multipart(f).send()
    };
    let pcd = write_pcd(&cloud_at(&raster, c.e, c.n, 0.0), PcdEncoding::Binary);
    let r = post(vec![("cloud", pcd[..pcd.len() - 7].to_vec(), "x.pcd")], json!({"yaw": 0.0})).await.unwrap();
    assert_eq!(r.status(), 422);
    let b: Value = r.json().await.unwrap();
    assert!(b["error"]["message"].as_str().unwrap().contains("truncated"), "{b}");
    let r = post(
        vec![("cloud", bin.clone(), "a.bin"), ("labels", labels[..labels.len() - 4].to_vec(), "a.label")],
        json!({"yaw": 0.0}),
    )
    .await
    .unwrap();
    assert_eq!(r.status(), 422);
    let r = post(vec![("cloud", pcd.clone(), "x.dat")], json!({"yaw": 0.0})).await.unwrap();
    let b: Value = r.json().await.unwrap();
    assert_eq!(b["error"]["code"], "unknown_format");
    let r = post(vec![("cloud", pcd.clone(), "x.pcd")], json!({"yaw": 0.0, "label_map": {"40": 9}}))
        .await
        .unwrap();
    assert_eq!(r.status(), 422);
    let mut big = PointCloud::with_capacity(60_000);
    for i in 0..60_000 {
        big.push([i as f32 * 0.001, 0.0, 0.0], 40);
    }
    let r = post(vec![("cloud", write_pcd(&big, PcdEncoding::Binary), "big.pcd")], json!({"yaw": 0.0}))
        .await
        .unwrap();
    assert_eq!(r.status(), 413);
    let r = post(vec![("cloud", pcd, "x.pcd")], json!({})).await.unwrap();
    let b: Value = r.json().await.unwrap();
    assert_eq!(b["error"]["code"], "missing_heading");
}
