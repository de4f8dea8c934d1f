//! Map import as a user runs it. The CLI (`l2rsi map import`): a GeoTIFF and a PNG + world file,
//! a killed import that leaves nothing visible, refusals with a non-zero exit. Over HTTP
//! (`POST /v1/maps` + `GET /v1/jobs/{id}`), on both databases: the same map as the CLI's,
//! refusals before a job exists, failed jobs that leave maps untouched, one job per name, and a
//! job ended by a kill -9 of its server.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::submap::{grid_centres, SubmapParams};
use std::process::Stdio;
use std::time::Duration;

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
    let out = common::l2rsi_on(dir.path(), &db.url)
        .args(["map", "import"])
        .arg(&tif)
        .args(["--name", "tif"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let png = dir.path().join("city.png");
    l2rsi::raster::png::write(&raster, &png).unwrap();
    let out = common::l2rsi_on(dir.path(), &db.url)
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
        let out = common::l2rsi_on(dir.path(), &db.url).args(&args).output().unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("error:"), "{args:?}: {err}");
    }
    // Class values out of range are refused, naming the pixel.
    let mut bad = raster.clone();
    bad.data[3 * bad.width + 2] = 7;
    let bad_tif = dir.path().join("bad.tif");
    l2rsi::raster::geotiff::write(&bad, &bad_tif).unwrap();
    let out = common::l2rsi_on(dir.path(), &db.url)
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
        let mut child = common::l2rsi_on(dir.path(), &db.url)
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
    let out = common::l2rsi_on(dir.path(), &db.url)
        .args(["map", "import"])
        .arg(&tif)
        .args(["--name", "big", "--replace"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(stored(&db.url).await, vec![("big".into(), expected)]);
}

fn import_form(import: serde_json::Value, file_name: &str, raster: Vec<u8>) -> reqwest::multipart::Form {
    reqwest::multipart::Form::new()
        .part(
            "import",
            reqwest::multipart::Part::text(import.to_string()).mime_str("application/json").unwrap(),
        )
        .part("raster", reqwest::multipart::Part::bytes(raster).file_name(file_name.to_string()))
}

async fn post_import(
    server: &common::Server,
    form: reqwest::multipart::Form,
) -> (u16, serde_json::Value, Option<String>) {
    let r = server.client().post(server.url("/v1/maps")).multipart(form).send().await.unwrap();
    let status = r.status().as_u16();
    let location = r.headers().get("location").map(|v| v.to_str().unwrap().to_string());
    (status, r.json().await.unwrap(), location)
}

async fn job(server: &common::Server, id: &str) -> serde_json::Value {
    let r = server.client().get(server.url(&format!("/v1/jobs/{id}"))).send().await.unwrap();
    assert_eq!(r.status(), 200);
    r.json().await.unwrap()
}

/// Polls the job until `done(job)` holds (or fails the test after two minutes).
async fn wait_job(
    server: &common::Server,
    id: &str,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        let j = job(server, id).await;
        if done(&j) {
            return j;
        }
        assert!(std::time::Instant::now() < deadline, "job never got there: {j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn ended(j: &serde_json::Value) -> bool {
    j["state"] == "succeeded" || j["state"] == "failed"
}

async fn http_import(db_url: String, dir: std::path::PathBuf) {
    let mut config = common::test_config(&dir, &db_url);
    // Larger than loopback's socket buffers, so that a refusal read before the body ends is
    // only seen because the server reads the rest (drain_rest), not by luck.
    config.import.max_upload_bytes = 32 << 20;
    config.import.heartbeat_timeout_s = 2;
    config.import.spool_dir = dir.join("spool");
    let mut server = common::Server::start(&config, &dir);
    let raster = city(&CityParams { width_m: 400.0, height_m: 300.0, seed: 5, ..Default::default() });
    let expected = grid_centres(&raster, &SubmapParams::default()).len();
    let tif = dir.join("city.tif");
    l2rsi::raster::geotiff::write(&raster, &tif).unwrap();
    let tif_bytes = std::fs::read(&tif).unwrap();

    // A GeoTIFF: 202 with the queued job at its Location, then succeeded with every submap.
    let (status, queued, location) = post_import(
        &server,
        import_form(serde_json::json!({"name": "http"}), "/home/me/city.tif", tif_bytes.clone()),
    )
    .await;
    assert_eq!(status, 202, "{queued}");
    let id = queued["id"].as_str().unwrap().to_string();
    assert_eq!(location.as_deref(), Some(format!("/v1/jobs/{id}").as_str()));
    assert_eq!((queued["state"].as_str(), queued["map"].as_str()), (Some("queued"), Some("http")));
    let done = wait_job(&server, &id, ended).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(
        (done["done"].as_u64(), done["total"].as_u64()),
        (Some(expected as u64), Some(expected as u64))
    );
    assert_eq!(done["source"], "city.tif", "the client's file name, without its folders");
    let map: serde_json::Value =
        server.client().get(server.url("/v1/maps/http")).send().await.unwrap().json().await.unwrap();
    assert_eq!(map["submap_count"].as_u64(), Some(expected as u64));
    assert_eq!(map["raster"]["source"], "city.tif");
    assert_eq!(map["raster"]["source_sha256"], l2rsi::encoder::sha256_file(&tif).unwrap());
    assert_eq!(std::fs::read_dir(dir.join("spool")).unwrap().count(), 0, "the spooled upload is deleted");

    // Exactly what the CLI imports from the same file: same centres, same descriptors.
    let out = common::l2rsi_cmd(&server.config_file)
        .args(["map", "import"])
        .arg(&tif)
        .args(["--name", "cli"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let store = l2rsi::storage::connect(&db_url, 1).await.unwrap();
    let (via_http, via_cli) =
        (store.get_map("http").await.unwrap().unwrap(), store.get_map("cli").await.unwrap().unwrap());
    assert_eq!(via_http.import_id, id, "the job's id is the map's import id");
    let (a, b) = (store.load_submaps(&via_http).await.unwrap(), store.load_submaps(&via_cli).await.unwrap());
    assert_eq!(a.centres, b.centres);
    assert_eq!(a.descriptors.data, b.descriptors.data);
    assert_eq!(
        (via_http.bounds, via_http.epsg, via_http.params),
        (via_cli.bounds, via_cli.epsg, via_cli.params)
    );

    // A PNG with its world file and CRS.
    let png = dir.join("city.png");
    l2rsi::raster::png::write(&raster, &png).unwrap();
    let world = std::fs::read_to_string(l2rsi::raster::png::default_world_file(&png)).unwrap();
    let form = import_form(
        serde_json::json!({"name": "png", "epsg": 32632}),
        "city.png",
        std::fs::read(&png).unwrap(),
    )
    .part("world_file", reqwest::multipart::Part::text(world.clone()));
    let (status, queued, _) = post_import(&server, form).await;
    assert_eq!(status, 202, "{queued}");
    let done = wait_job(&server, queued["id"].as_str().unwrap(), ended).await;
    assert_eq!(
        (done["state"].as_str(), done["total"].as_u64()),
        (Some("succeeded"), Some(expected as u64)),
        "{done}"
    );

    // Refused before any job exists, in the one error shape.
    let png_bytes = std::fs::read(&png).unwrap();
    let refusals: Vec<(reqwest::multipart::Form, u16, &str)> = vec![
        (import_form(serde_json::json!({"name": "http"}), "city.tif", tif_bytes.clone()), 409, "map_exists"),
        (import_form(serde_json::json!({"name": "x"}), "city.png", png_bytes.clone()), 422, "missing_epsg"),
        (
            import_form(serde_json::json!({"name": "x", "epsg": 32632}), "city.png", png_bytes.clone()),
            422,
            "missing_part",
        ),
        (
            import_form(serde_json::json!({"name": "x", "epsg": 32632}), "city.tif", tif_bytes.clone())
                .part("world_file", reqwest::multipart::Part::text(world.clone())),
            422,
            "georef_not_applicable",
        ),
        (
            import_form(serde_json::json!({"name": "x"}), "a.gif", b"GIF89a....".to_vec()),
            415,
            "unsupported_raster",
        ),
        // Over the upload limit and within the route's body limit (1 MiB more): the rest is
        // read, so a client still writing reads the 413.
        (
            import_form(serde_json::json!({"name": "x"}), "big.tif", vec![0x49; (32 << 20) + (512 << 10)]),
            413,
            "upload_too_large",
        ),
        // Refused at the first part, 30 MiB of raster still to come.
        (import_form(serde_json::json!({"nme": "x"}), "big.tif", vec![0x49; 30 << 20]), 422, "invalid_json"),
        (import_form(serde_json::json!({"name": " "}), "city.tif", tif_bytes.clone()), 400, "bad_map_name"),
        (import_form(serde_json::json!({"nme": "x"}), "city.tif", tif_bytes.clone()), 422, "invalid_json"),
        (
            import_form(
                serde_json::json!({"name": "x", "crop_utm": [0, 0, 1, 1]}),
                "city.tif",
                tif_bytes.clone(),
            ),
            202,
            "",
        ),
        (
            reqwest::multipart::Form::new()
                .part("raster", reqwest::multipart::Part::bytes(tif_bytes.clone())),
            422,
            "missing_part",
        ),
        (
            import_form(serde_json::json!({"name": "x"}), "city.tif", tif_bytes.clone())
                .part("extra", reqwest::multipart::Part::text("1")),
            422,
            "unknown_part",
        ),
    ];
    for (i, (form, status, code)) in refusals.into_iter().enumerate() {
        let (got, body, _) = post_import(&server, form).await;
        assert_eq!(got, status, "case {i}: {body}");
        if status == 202 {
            // A crop outside the raster is only known once it is read: the job fails, no map.
            let done = wait_job(&server, body["id"].as_str().unwrap(), ended).await;
            assert_eq!(
                (done["state"].as_str(), done["error"]["code"].as_str()),
                (Some("failed"), Some("bad_crop"))
            );
        } else {
            assert_eq!(body["error"]["code"], code, "case {i}: {body}");
        }
    }
    // Raw requests, which read the answer while writing: refused at the first part with 30 MiB
    // of raster to come, the server reads the rest (drain_rest) and answers, so the whole body
    // is written; far over the body limit it stops reading, and the 413 still arrives.
    let raw_import = |request: &'static str, raster_bytes: usize| {
        let (base, key) = (server.base.clone(), server.key.clone());
        tokio::task::spawn_blocking(move || {
            let boundary = "l2rsi-test-boundary";
            let mut body = format!(
                "--{boundary}\r\ncontent-disposition: form-data; name=\"import\"\r\n\r\n{request}\r\n\
                 --{boundary}\r\ncontent-disposition: form-data; name=\"raster\"; filename=\"a.tif\"\r\n\r\n"
            )
            .into_bytes();
            body.resize(body.len() + raster_bytes, 0x49);
            body.extend_from_slice(format!("\r\n--{boundary}--\r\n").as_bytes());
            common::raw_exchange(
                &base,
                format!(
                    "POST /v1/maps HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {key}\r\n\
                     content-type: multipart/form-data; boundary={boundary}\r\ncontent-length: {}\r\n\r\n",
                    body.len()
                ),
                common::RawBody::Plain(body),
            )
        })
    };
    let (status, body, written) = raw_import(r#"{"nme": "x"}"#, 30 << 20).await.unwrap();
    assert_eq!(
        (status, body["error"]["code"].as_str(), written),
        (422, Some("invalid_json"), true),
        "{body}"
    );
    // (Whether its writer got the whole body out depends on the machine's socket buffers.)
    let (status, body, _) = raw_import(r#"{"name": "x"}"#, 48 << 20).await.unwrap();
    assert_eq!((status, body["error"]["code"].as_str()), (413, Some("upload_too_large")), "{body}");
    // A raster with a value that is no class: the job fails with the CLI's message, no map.
    let mut bad = raster.clone();
    bad.data[3 * bad.width + 2] = 7;
    let bad_tif = dir.join("bad.tif");
    l2rsi::raster::geotiff::write(&bad, &bad_tif).unwrap();
    let (status, queued, _) = post_import(
        &server,
        import_form(
            serde_json::json!({"name": "http", "replace": true}),
            "bad.tif",
            std::fs::read(&bad_tif).unwrap(),
        ),
    )
    .await;
    assert_eq!(status, 202);
    let failed = wait_job(&server, queued["id"].as_str().unwrap(), ended).await;
    assert_eq!(failed["error"]["code"], "class_out_of_range", "{failed}");
    assert!(failed["error"]["message"].as_str().unwrap().contains("(col 2, row 3)"));
    assert_eq!(
        store.get_map("http").await.unwrap().unwrap().import_id,
        id,
        "a failed replace leaves the map as it was"
    );
    // Importing needs scope admin.
    let reader = common::client_with_key(&common::create_key(&server.config_file, "query,read"));
    let r = reader
        .post(server.url("/v1/maps"))
        .multipart(import_form(serde_json::json!({"name": "y"}), "city.tif", tif_bytes.clone()))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403);
    let listed: serde_json::Value =
        reader.get(server.url("/v1/jobs?limit=50")).send().await.unwrap().json().await.unwrap();
    assert_eq!(listed["jobs"].as_array().unwrap().len(), 4, "{listed}");
    assert_eq!(listed["jobs"][0]["id"], queued["id"], "newest first");

    // One job per map name; kill -9 of the server mid-job ends the job, and the map is untouched.
    let big = city(&CityParams { width_m: 2000.0, height_m: 2000.0, seed: 9, ..Default::default() });
    let big_tif = dir.join("big.tif");
    l2rsi::raster::geotiff::write(&big, &big_tif).unwrap();
    let big_bytes = std::fs::read(&big_tif).unwrap();
    assert!(big_bytes.len() < 4 << 20, "{} bytes", big_bytes.len());
    let (status, queued, _) =
        post_import(&server, import_form(serde_json::json!({"name": "big"}), "big.tif", big_bytes.clone()))
            .await;
    assert_eq!(status, 202);
    let big_id = queued["id"].as_str().unwrap().to_string();
    let (status, body, _) =
        post_import(&server, import_form(serde_json::json!({"name": "big"}), "big.tif", big_bytes.clone()))
            .await;
    assert_eq!((status, body["error"]["code"].as_str()), (409, Some("import_running")), "{body}");
    let embedding =
        wait_job(&server, &big_id, |j| j["state"] == "running" && j["done"].as_u64() > Some(0) || ended(j))
            .await;
    assert_eq!(
        embedding["state"], "running",
        "the big import finished too soon to be interrupted: {embedding}"
    );
    assert!(embedding["done"].as_u64() < embedding["total"].as_u64(), "{embedding}");
    let _ = server.child.kill(); // SIGKILL: no cleanup code runs
    let _ = server.child.wait();
    let config_file = server.config_file.clone();
    drop(server);
    let server = common::Server::start(&l2rsi::config::Config::load(&config_file, true).unwrap(), &dir);
    let interrupted = wait_job(&server, &big_id, ended).await;
    assert_eq!(
        (interrupted["state"].as_str(), interrupted["error"]["code"].as_str()),
        (Some("failed"), Some("import_interrupted")),
        "{interrupted}"
    );
    assert!(store.get_map("big").await.unwrap().is_none(), "an interrupted import leaves no map");
    // And the name is free again.
    let (status, queued, _) = post_import(
        &server,
        import_form(serde_json::json!({"name": "big", "crop_utm": [0, 0, 1, 1]}), "big.tif", big_bytes),
    )
    .await;
    assert_eq!(status, 202, "{queued}");
    wait_job(&server, queued["id"].as_str().unwrap(), ended).await;
}

both_backends!(over_http, http_import);
