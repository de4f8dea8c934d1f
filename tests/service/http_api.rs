//! The HTTP API end to end: the real server binary on port 0 over a real SQLite file or a fresh
//! PostgreSQL database, a generated city imported through the library's import path.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use base64::Engine;
use l2rsi::bev::png::encode_class_png;
use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::raster::SemanticRaster;
use l2rsi::submap::{cut_submap, grid_centres, SubmapParams};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};
use std::path::PathBuf;

fn test_city() -> SemanticRaster {
    city(&CityParams { width_m: 1000.0, height_m: 800.0, pixel_m: 0.5, seed: 7, ..Default::default() })
}

fn png_b64(img: &l2rsi::bev::SemanticImage) -> String {
    base64::engine::general_purpose::STANDARD.encode(encode_class_png(img))
}

async fn post_json(client: &reqwest::Client, url: &str, body: Value) -> (u16, Value) {
    let r = client.post(url).json(&body).send().await.unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

fn assert_error(status: u16, body: &Value, expected_status: u16, code: &str) {
    assert_eq!(status, expected_status, "{body}");
    assert_eq!(body["error"]["code"], code, "{body}");
    assert!(body["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "{body}");
}

async fn localisation(url: String, dir: PathBuf) {
    let mut config = common::test_config(&dir, &url);
    // Small enough that an oversized body still fits the loopback socket buffers, so the client
    // reads the 413 instead of a reset.
    config.server.max_body_bytes = 128 << 10;
    let raster = test_city();
    let count = common::import_city(&config, &raster).await;
    let centres = grid_centres(&raster, &SubmapParams::default());
    assert_eq!(count, centres.len());
    assert!(count > 800, "{count} submaps");

    let server = common::Server::start(&config, &dir);
    let client = server.client();
    let loc = server.url("/v1/maps/city/localize");

    // Metadata.
    let maps: Value = client.get(server.url("/v1/maps")).send().await.unwrap().json().await.unwrap();
    assert_eq!(maps["maps"][0]["name"], "city");
    assert_eq!(maps["maps"][0]["submap_count"], count);
    let info: Value = client.get(server.url("/v1/maps/city")).send().await.unwrap().json().await.unwrap();
    assert_eq!(info["epsg"], 32632);
    assert_eq!(info["bounds"]["min_e"], 500_000.0);
    let west = info["bounds_wgs84"]["west"].as_f64().unwrap();
    assert!((8.9..9.1).contains(&west), "UTM 32N easting 500 km is near 9°E: {west}");
    assert_eq!(client.get(server.url("/readyz")).send().await.unwrap().status(), 200);

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let picks: Vec<usize> = (0..40).map(|_| rng.random_range(0..count)).collect();

    // A BEV cut at a submap centre comes back first (exact search: always; HNSW: nearly always).
    let (mut exact_first, mut hnsw_first) = (0, 0);
    for &i in &picks {
        let c = centres[i];
        let img = cut_submap(&raster, c.e, c.n, 60.0, 128);
        for (search, counter) in [("exact", &mut exact_first), ("hnsw", &mut hnsw_first)] {
            let (s, body) = post_json(
                &client,
                &loc,
                json!({"image_png_base64": png_b64(&img), "compass_deg": 0.0, "top_n": 5, "search": search}),
            )
            .await;
            assert_eq!(s, 200, "{body}");
            // First, or tied for first with an identical-looking submap (equal similarity).
            let cands = body["candidates"].as_array().unwrap();
            let best = cands[0]["similarity"].as_f64().unwrap();
            if cands.iter().any(|k| {
                k["easting"] == c.e
                    && k["northing"] == c.n
                    && k["similarity"].as_f64().unwrap() >= best - 1e-6
            }) {
                *counter += 1;
            }
        }
    }
    eprintln!("cut-at-centre top-1: exact {exact_first}/40, hnsw {hnsw_first}/40");
    assert_eq!(exact_first, 40);
    assert!(hnsw_first >= 38, "hnsw {hnsw_first}/40");

    // A random 0–360° rotation undone by the given heading; then with ±10° heading error.
    let (mut rotated_first, mut noisy_within_30) = (0, 0);
    for &i in &picks {
        let c = centres[i];
        let yaw = rng.random_range(0.0..std::f64::consts::TAU);
        let heading_up = cut_submap(&raster, c.e, c.n, 60.0, 128).north_up_to_heading_up(yaw);
        let (s, body) =
            post_json(&client, &loc, json!({"image_png_base64": png_b64(&heading_up), "yaw": yaw})).await;
        assert_eq!(s, 200, "{body}");
        if body["candidates"][0]["easting"] == c.e && body["candidates"][0]["northing"] == c.n {
            rotated_first += 1;
        }
        let err = rng.random_range(-10f64..10.0).to_radians();
        let (_, body) =
            post_json(&client, &loc, json!({"image_png_base64": png_b64(&heading_up), "yaw": yaw + err}))
                .await;
        let (e, n) = (
            body["candidates"][0]["easting"].as_f64().unwrap(),
            body["candidates"][0]["northing"].as_f64().unwrap(),
        );
        if (e - c.e).hypot(n - c.n) <= 30.0 {
            noisy_within_30 += 1;
        }
    }
    eprintln!(
        "rotated top-1: {rotated_first}/40; ±10° heading error, top-1 within 30 m: {noisy_within_30}/40"
    );
    assert!(rotated_first >= 36, "{rotated_first}/40");
    assert!(noisy_within_30 >= 24, "{noisy_within_30}/40");

    // Multipart form, GeoJSON answer.
    let c = centres[picks[0]];
    let img = cut_submap(&raster, c.e, c.n, 60.0, 128);
    let form = reqwest::multipart::Form::new()
        .part("image", reqwest::multipart::Part::bytes(encode_class_png(&img)).file_name("bev.png"))
        .text("query", json!({"compass_deg": 0.0, "top_n": 3}).to_string());
    let r = client.post(&loc).header("accept", "application/geo+json").multipart(form).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/geo+json");
    let gj: Value = r.json().await.unwrap();
    assert_eq!(gj["type"], "FeatureCollection");
    assert_eq!(gj["features"].as_array().unwrap().len(), 3);
    let coords = &gj["features"][0]["geometry"]["coordinates"];
    assert!(coords[0].as_f64().unwrap() > 8.9 && coords[1].as_f64().unwrap() > 45.0, "[lon, lat]: {coords}");
    assert_eq!(gj["features"][0]["properties"]["easting"], c.e);

    // Bad input: each gets its documented status and code.
    let ok_png = png_b64(&img);
    let (s, b) = post_json(
        &client,
        &loc,
        json!({"image_png_base64": base64::engine::general_purpose::STANDARD.encode(b"garbage"), "yaw": 0.0}),
    )
    .await;
    assert_error(s, &b, 422, "bad_image");
    let (s, b) = post_json(
        &client,
        &loc,
        json!({"image_png_base64": png_b64(&l2rsi::bev::SemanticImage::empty(128, 64)), "yaw": 0.0}),
    )
    .await;
    assert_error(s, &b, 422, "image_size");
    let mut bad_class = img.clone();
    bad_class.set(5, 6, 9);
    let (s, b) = post_json(&client, &loc, json!({"image_png_base64": png_b64(&bad_class), "yaw": 0.0})).await;
    assert_error(s, &b, 422, "class_out_of_range");
    assert!(b["error"]["message"].as_str().unwrap().contains("(5, 6)"));
    let (s, b) = post_json(
        &client,
        &server.url("/v1/maps/nowhere/localize"),
        json!({"image_png_base64": ok_png, "yaw": 0.0}),
    )
    .await;
    assert_error(s, &b, 404, "map_not_found");
    let (s, b) = post_json(&client, &loc, json!({"image_png_base64": ok_png})).await;
    assert_error(s, &b, 422, "missing_heading");
    let (s, b) =
        post_json(&client, &loc, json!({"image_png_base64": ok_png, "yaw": 1.0, "compass_deg": 3.0})).await;
    assert_error(s, &b, 422, "ambiguous_heading");
    let r = client
        .post(&loc)
        .header("content-type", "application/json")
        .body(r#"{"image_png_base64": "x", "yaw": NaN}"#)
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    assert_error(s, &r.json().await.unwrap(), 400, "invalid_json");
    let (s, b) = post_json(&client, &loc, json!({"image_png_base64": ok_png, "yaw": "NaN"})).await;
    assert_error(s, &b, 422, "invalid_json");
    let (s, b) = post_json(&client, &loc, json!({"image_png_base64": ok_png, "yaw": 0.0, "top_n": 0})).await;
    assert_error(s, &b, 422, "bad_top_n");
    let big = vec![b'a'; 200 << 10];
    // The server answers 413 without reading the body and closes the connection: use a client
    // that does not pool it, so later requests do not land on the dead connection.
    let once = common::client_builder_with_key(&server.key).pool_max_idle_per_host(0).build().unwrap();
    let r = once.post(&loc).header("content-type", "application/json").body(big).send().await.unwrap();
    let s = r.status().as_u16();
    assert_error(s, &r.json().await.unwrap(), 413, "payload_too_large");
    let r = client.post(&loc).header("content-type", "text/plain").body("hi").send().await.unwrap();
    let s = r.status().as_u16();
    assert_error(s, &r.json().await.unwrap(), 415, "unsupported_media_type");
    let r = client.get(server.url("/v1/nothing")).send().await.unwrap();
    let s = r.status().as_u16();
    assert_error(s, &r.json().await.unwrap(), 404, "route_not_found");
    let form = reqwest::multipart::Form::new().text("query", json!({"yaw": 0.0}).to_string());
    let r = client.post(&loc).multipart(form).send().await.unwrap();
    let s = r.status().as_u16();
    assert_error(s, &r.json().await.unwrap(), 422, "missing_part");

    // A restarted server on the same database answers the same, without re-importing.
    let probe = json!({"image_png_base64": ok_png, "compass_deg": 0.0, "top_n": 10, "search": "exact"});
    let (_, before) = post_json(&client, &loc, probe.clone()).await;
    drop(server);
    let server = common::Server::start(&config, &dir);
    let (s, after) = post_json(&client, &server.url("/v1/maps/city/localize"), probe).await;
    assert_eq!(s, 200);
    assert_eq!(before["candidates"], after["candidates"]);
}

both_backends!(localize, localisation);

/// A server with another model refuses a map embedded with the baseline (SPEC §4).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn map_of_another_model_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let config = common::test_config(dir.path(), &db.url);
    let raster = city(&CityParams { width_m: 300.0, height_m: 300.0, seed: 2, ..Default::default() });
    common::import_city(&config, &raster).await;
    // Same architecture, different bytes (a metadata change) → a different model identity.
    let other = dir.path().join("other.onnx");
    let mut bytes = std::fs::read(common::baseline_model()).unwrap();
    let pos = bytes.windows(11).position(|w| w == b"baseline-v2").unwrap();
    bytes[pos + 10] = b'9';
    std::fs::write(&other, bytes).unwrap();
    let mut config2 = config.clone();
    config2.encoder.model = other;
    let server = common::Server::start(&config2, dir.path());
    let img = cut_submap(&raster, 500_100.0, 5_200_100.0, 60.0, 128);
    let (s, b) = post_json(
        &server.client(),
        &server.url("/v1/maps/city/localize"),
        json!({"image_png_base64": png_b64(&img), "yaw": 0.0}),
    )
    .await;
    assert_error(s, &b, 409, "model_mismatch");
}

/// `l2rsi health --url` (the container health check): exit 0 and the readiness answer for a
/// ready server, a non-zero exit and the reason for a port nothing answers on.
#[test]
fn health_command_reports_readiness() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let config = common::test_config(dir.path(), &db.url);
    let server = common::Server::start(&config, dir.path());
    let mut c = common::l2rsi_cmd(&server.config_file);
    c.args(["health", "--url", &server.base]);
    let out = c.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("ready: {"), "{:?}", out);
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let mut c = common::l2rsi_cmd(&server.config_file);
    c.args(["health", "--url", &format!("http://{closed}"), "--timeout-s", "2"]);
    let out = c.output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("did not answer"), "{:?}", out);
}

#[test]
fn committed_openapi_matches_the_code() {
    let committed = std::fs::read_to_string(common::root().join("openapi/openapi.yaml")).unwrap_or_default();
    let generated = l2rsi::http::openapi::yaml();
    assert!(generated.contains("openapi: 3.1"), "OpenAPI 3.1 expected");
    assert!(
        committed == generated,
        "openapi/openapi.yaml is stale: run `cargo run -- openapi > openapi/openapi.yaml`"
    );
}

/// HTTP conventions: HEAD, Location, 406, compression, ETag / If-None-Match, CORS, the version,
/// the open document and its viewer, GeoJSON session answers, no server paths in answers.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_conventions() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let mut config = common::test_config(dir.path(), &db.url);
    config.server.cors_allowed_origins = vec!["https://dash.example".into()];
    let raster = city(&CityParams { width_m: 400.0, height_m: 400.0, seed: 4, ..Default::default() });
    common::import_city(&config, &raster).await;
    let server = common::Server::start(&config, dir.path());
    let client = server.client();
    let anonymous = reqwest::Client::new();

    // HEAD wherever GET, with the same scope.
    let r = client.head(server.url("/v1/maps/city")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.bytes().await.unwrap().len(), 0);
    assert_eq!(anonymous.head(server.url("/v1/maps/city")).send().await.unwrap().status(), 401);

    // 201 with Location.
    let r = client.post(server.url("/v1/sessions")).json(&json!({"map": "city"})).send().await.unwrap();
    assert_eq!(r.status(), 201);
    let location = r.headers()["location"].to_str().unwrap().to_string();
    let body: Value = r.json().await.unwrap();
    assert_eq!(location, format!("/v1/sessions/{}", body["id"].as_str().unwrap()));
    assert_eq!(client.get(server.url(&location)).send().await.unwrap().status(), 200);

    // 406 when Accept allows nothing the route produces; */* and ranges are fine.
    let r = client.get(server.url("/v1/maps")).header("accept", "text/html").send().await.unwrap();
    assert_eq!(r.status(), 406);
    let b: Value = r.json().await.unwrap();
    assert_eq!(b["error"]["code"], "not_acceptable");
    for accept in ["*/*", "application/*", "text/html, application/json;q=0.5"] {
        let r = client.get(server.url("/v1/maps")).header("accept", accept).send().await.unwrap();
        assert_eq!(r.status(), 200, "{accept}");
    }

    // Compression by Accept-Encoding.
    let r = client.get(server.url("/openapi.json")).header("accept-encoding", "gzip").send().await.unwrap();
    assert_eq!(r.headers()["content-encoding"], "gzip");
    let r = client.get(server.url("/openapi.json")).header("accept-encoding", "br").send().await.unwrap();
    assert_eq!(r.headers()["content-encoding"], "br");

    // ETag and If-None-Match on map metadata, tile geometry and tiles.
    for path in ["/v1/maps/city", "/v1/maps/city/tiles", "/v1/maps/city/tiles/0/0/0"] {
        let r = client.get(server.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
        let tag = r.headers()["etag"].clone();
        let r = client.get(server.url(path)).header("if-none-match", tag.clone()).send().await.unwrap();
        assert_eq!(r.status(), 304, "{path}");
        assert_eq!(r.headers()["etag"], tag);
        let r = client.get(server.url(path)).header("if-none-match", "\"stale\"").send().await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
    }

    // CORS for the configured origin only.
    let pre = |origin: &'static str| {
        anonymous
            .request(reqwest::Method::OPTIONS, server.url("/v1/maps"))
            .header("origin", origin)
            .header("access-control-request-method", "GET")
            .header("access-control-request-headers", "authorization")
            .send()
    };
    let r = pre("https://dash.example").await.unwrap();
    assert_eq!(r.headers()["access-control-allow-origin"], "https://dash.example");
    let r = pre("https://evil.example").await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());

    // The version; the document and its viewer need no key.
    let v: Value = client.get(server.url("/v1/version")).send().await.unwrap().json().await.unwrap();
    assert_eq!(v["service"], env!("CARGO_PKG_VERSION"));
    assert_eq!(v["schema_version"], l2rsi::storage::SCHEMA_VERSION);
    assert_eq!(v["model"]["sha256"].as_str().unwrap().len(), 64);
    let doc: Value = anonymous.get(server.url("/openapi.json")).send().await.unwrap().json().await.unwrap();
    assert_eq!(doc["paths"]["/livez"]["get"]["security"], json!([]));
    let docs = anonymous.get(server.url("/docs")).send().await.unwrap();
    assert_eq!(docs.status(), 200);
    assert!(docs.text().await.unwrap().contains("swagger-ui-bundle.js"));
    let js =
        anonymous.get(server.url("/assets/vendor/swagger-ui/swagger-ui-bundle.js")).send().await.unwrap();
    assert_eq!(js.status(), 200);

    // No server file paths in answers.
    let info: Value = client.get(server.url("/v1/maps/city")).send().await.unwrap().json().await.unwrap();
    assert!(!info["raster"]["source"].as_str().unwrap().contains('/'), "{info}");

    // A session answer as GeoJSON: Points at [lon, lat] rounded to 1e-7°.
    let img = cut_submap(&raster, 500_200.0, 5_200_200.0, 60.0, 128);
    let q = json!({"queries": [{"seq": 0, "yaw": 1.25, "odom": {"x": 0.0, "y": 0.0, "yaw": 0.0},
                                "bev_png_base64": png_b64(&img)}]});
    let r = client.post(server.url(&format!("{location}/queries"))).header("accept", "application/geo+json");
    let r = r.json(&q).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/geo+json");
    let fc: Value = r.json().await.unwrap();
    assert_eq!(fc["type"], "FeatureCollection");
    let point = &fc["features"][0]["geometry"];
    assert_eq!(point["type"], "Point");
    let lon = point["coordinates"][0].as_f64().unwrap();
    assert!((8.9..9.1).contains(&lon), "{fc}");
    assert_eq!((lon * 1e7).round() / 1e7, lon);

    // The session itself as GeoJSON: its last estimate and, with ?track=true, its track placed
    // at that estimate (a LineString ending on the estimate's Point).
    let q = json!({"queries": [{"seq": 1, "yaw": 1.25, "odom": {"x": 5.0, "y": 0.0, "yaw": 0.0},
                                "bev_png_base64": png_b64(&img)}]});
    let r = client.post(server.url(&format!("{location}/queries"))).json(&q).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let r =
        client.get(server.url(&format!("{location}?track=true"))).header("accept", "application/geo+json");
    let r = r.send().await.unwrap();
    assert_eq!(r.headers()["content-type"], "application/geo+json");
    let fc: Value = r.json().await.unwrap();
    assert_eq!(fc["properties"]["query_count"], 2, "{fc}");
    let (point, line) = (&fc["features"][0]["geometry"], &fc["features"][1]["geometry"]);
    assert_eq!((point["type"].as_str(), line["type"].as_str()), (Some("Point"), Some("LineString")), "{fc}");
    let line = line["coordinates"].as_array().unwrap();
    assert_eq!(line.len(), 2);
    assert_eq!(line[1], point["coordinates"], "the track ends at the estimate");
    assert_ne!(line[0], line[1], "5 m of odometry apart");
    let without: Value = client
        .get(server.url(&location))
        .header("accept", "application/geo+json")
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(without["features"].as_array().unwrap().len(), 1, "no track unless asked: {without}");
}
