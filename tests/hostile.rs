//! A hostile client against the real server: every request that once crashed, froze or wrapped
//! is a regression test here. Each case asserts the status, the JSON error code and that the
//! server still answers `/livez`; the liveness test measures `/livez` while the server is abused.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

mod common;

use base64::Engine;
use l2rsi::bev::png::encode_class_png;
use l2rsi::bev::SemanticImage;
use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::raster::SemanticRaster;
use serde_json::{json, Value};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn small_city() -> SemanticRaster {
    city(&CityParams { width_m: 500.0, height_m: 400.0, pixel_m: 0.5, seed: 3, ..Default::default() })
}

fn png_b64(img: &SemanticImage) -> String {
    base64::engine::general_purpose::STANDARD.encode(encode_class_png(img))
}

fn bev_b64() -> String {
    let mut img = SemanticImage::empty(128, 128);
    for i in 0..128 {
        img.set(i, 64, 1);
        img.set(64, i, 4);
    }
    png_b64(&img)
}

fn query(seq: u64, bev: &str) -> Value {
    let x = (seq % 1000) as f64 * 5.0;
    json!({"seq": seq, "yaw": 0.3, "odom": {"x": x, "y": 0.0, "yaw": 0.0}, "bev_png_base64": bev})
}

/// The status and JSON body of a response; panics unless the body is the error shape (or JSON).
async fn answer(r: reqwest::Response) -> (u16, Value) {
    let status = r.status().as_u16();
    let text = r.text().await.unwrap();
    let body: Value = serde_json::from_str(&text).unwrap_or_else(|_| panic!("not JSON ({status}): {text:?}"));
    (status, body)
}

fn assert_error(got: &(u16, Value), status: u16, code: &str) {
    assert_eq!(got.0, status, "{}", got.1);
    assert_eq!(got.1["error"]["code"], code, "{}", got.1);
    assert!(got.1["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "{}", got.1);
}

async fn assert_alive(client: &reqwest::Client, server: &common::Server) {
    let r = client.get(server.url("/livez")).timeout(Duration::from_secs(5)).send().await.unwrap();
    assert_eq!(r.status(), 200);
}

async fn session(client: &reqwest::Client, server: &common::Server, refiner: &str) -> String {
    let r = client.post(server.url("/v1/sessions")).json(&json!({"map": "city", "refiner": refiner})).send();
    let (s, b) = answer(r.await.unwrap()).await;
    assert_eq!(s, 201, "{b}");
    b["id"].as_str().unwrap().to_string()
}

/// An all-scope server on a small imported city, with short connection timeouts.
async fn hostile_server(db_url: &str, dir: &Path) -> common::Server {
    let mut config = common::test_config(dir, db_url);
    config.server.header_read_timeout_s = 2;
    config.auth.requests_per_s = 0;
    common::import_city(&config, &small_city()).await;
    common::Server::start(&config, dir)
}

async fn hostile_inputs(db_url: String, dir: PathBuf) {
    let server = hostile_server(&db_url, &dir).await;
    let client = server.client();
    let bev = bev_b64();

    // Density: the cell count that wrapped (and aborted the process allocating 64 GB), infinite
    // and NaN boxes, null cells; on STPE and PF sessions.
    for refiner in ["stpe", "pf"] {
        let id = session(&client, &server, refiner).await;
        let url = server.url(&format!("/v1/sessions/{id}/queries"));
        let r =
            answer(client.post(&url).json(&json!({"queries": [query(0, &bev)]})).send().await.unwrap()).await;
        assert_eq!(r.0, 200, "{}", r.1);
        for (q, code) in [
            ("bbox=0,0,42949672960,42949672960&cell_m=10", "bad_bbox"),
            ("bbox=0,0,10000000,10000000&cell_m=10", "bbox_too_large"),
            ("bbox=0,0,inf,inf", "bad_bbox"),
            ("bbox=0,0,NaN,5", "bad_bbox"),
            ("bbox=-inf,-inf,inf,inf&cell_m=100000", "bad_bbox"),
            ("bbox=0,0,100,100&cell_m=0", "bad_cell"),
            ("bbox=0,0,100,100&cell_m=1e-300", "bad_cell"),
            ("cell_m=null", "bad_query_string"),
        ] {
            let r = client.get(server.url(&format!("/v1/sessions/{id}/density?{q}"))).send().await.unwrap();
            assert_error(&answer(r).await, 422, code);
        }
        assert_alive(&client, &server).await;
    }

    // Sequence numbers: beyond 2^53 (2^64 − 1 once made a session unusable for good), a batch
    // that would overflow, and the session still takes seq 0 afterwards.
    let id = session(&client, &server, "stpe").await;
    let url = server.url(&format!("/v1/sessions/{id}/queries"));
    for seqs in [vec![u64::MAX], vec![(1 << 53) + 1], vec![u64::MAX - 1, u64::MAX]] {
        let queries: Vec<Value> = seqs.iter().map(|&s| query(s, &bev)).collect();
        let r = client.post(&url).json(&json!({ "queries": queries })).send().await.unwrap();
        assert_error(&answer(r).await, 422, "bad_sequence");
    }
    let r = answer(client.post(&url).json(&json!({"queries": [query(0, &bev)]})).send().await.unwrap()).await;
    assert_eq!(r.0, 200, "{}", r.1);
    let r = answer(client.post(&url).json(&json!({"queries": [query(1 << 53, &bev)]})).send().await.unwrap())
        .await;
    assert_error(&r, 409, "sequence_conflict");

    // Headings and odometry out of range, truth not finite.
    let mut q = query(1, &bev);
    q["yaw"] = json!(1e308);
    let r = client.post(&url).json(&json!({ "queries": [q] })).send().await.unwrap();
    assert_error(&answer(r).await, 422, "bad_heading");
    let mut q = query(1, &bev);
    q["odom"]["x"] = json!(1e300);
    let r = client.post(&url).json(&json!({ "queries": [q] })).send().await.unwrap();
    assert_error(&answer(r).await, 422, "bad_odometry");
    let mut q = query(1, &bev);
    q["truth"] = json!({"easting": 1e200, "northing": 0.0});
    let r = client.post(&url).json(&json!({ "queries": [q] })).send().await.unwrap();
    assert_error(&answer(r).await, 422, "bad_truth");

    // A batch far over sessions.max_batch is refused before any image is decoded.
    let big =
        base64::engine::general_purpose::STANDARD.encode(encode_class_png(&SemanticImage::empty(2048, 2048)));
    let queries: Vec<Value> = (0..2000).map(|s| query(1 + s, &big)).collect();
    let t = Instant::now();
    let r = client.post(&url).json(&json!({ "queries": queries })).send().await.unwrap();
    assert_error(&answer(r).await, 422, "batch_too_large");
    eprintln!("2,000-query batch refused in {:.0} ms", t.elapsed().as_secs_f64() * 1e3);
    // 64 queries of 2048² PNGs declare 268 Mpx, more than server.max_request_pixels.
    let queries: Vec<Value> = (0..64).map(|s| query(1 + s, &big)).collect();
    let r = client.post(&url).json(&json!({ "queries": queries })).send().await.unwrap();
    assert_error(&answer(r).await, 413, "payload_too_large");
    // A decompression bomb: a few hundred bytes whose header claims 60,000² pixels.
    let mut bomb = encode_class_png(&SemanticImage::empty(16, 16));
    bomb[16..20].copy_from_slice(&60_000u32.to_be_bytes());
    bomb[20..24].copy_from_slice(&60_000u32.to_be_bytes());
    let bomb_b64 = base64::engine::general_purpose::STANDARD.encode(&bomb);
    let r = client.post(&url).json(&json!({"queries": [query(1, &bomb_b64)]})).send().await.unwrap();
    assert_error(&answer(r).await, 413, "payload_too_large");
    let loc = server.url("/v1/maps/city/localize");
    let r = client.post(&loc).json(&json!({"image_png_base64": bomb_b64, "yaw": 0.0})).send().await.unwrap();
    assert_error(&answer(r).await, 413, "payload_too_large");
    let form = reqwest::multipart::Form::new()
        .text("query", r#"{"yaw": 0.0}"#)
        .part("image", reqwest::multipart::Part::bytes(bomb.clone()).file_name("bomb.png"));
    let r = client.post(&loc).multipart(form).send().await.unwrap();
    assert_error(&answer(r).await, 413, "payload_too_large");
    // Not a PNG at all.
    let r = client
        .post(&loc)
        .json(&json!({"image_png_base64": "aGVsbG8gd29ybGQsIHRoaXMgaXMgbm90IGEgUE5H", "yaw": 0.0}))
        .send()
        .await
        .unwrap();
    assert_error(&answer(r).await, 422, "bad_image");
    assert_alive(&client, &server).await;

    // Point clouds that lie: a PCD header declaring 10^8 points, a PLY declaring 10^9 vertices,
    // a KITTI .bin whose length is no multiple of 16 bytes.
    let pcd = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n\
               WIDTH 100000000\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 100000000\nDATA binary\n";
    let ply = "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\n\
               property float y\nproperty float z\nproperty uint label\nend_header\n";
    for (name, data, status) in [
        ("lie.pcd", pcd.as_bytes().to_vec(), 413),
        ("lie.ply", ply.as_bytes().to_vec(), 413),
        ("odd.bin", vec![0u8; 17], 422),
    ] {
        let mut form = reqwest::multipart::Form::new()
            .text("query", r#"{"yaw": 0.0}"#)
            .part("cloud", reqwest::multipart::Part::bytes(data).file_name(name));
        if name.ends_with(".bin") {
            form = form.part("labels", reqwest::multipart::Part::bytes(vec![0u8; 4]).file_name("odd.label"));
        }
        let r = answer(client.post(&loc).multipart(form).send().await.unwrap()).await;
        assert_eq!(r.0, status, "{name}: {}", r.1);
        assert!(r.1["error"]["code"].is_string(), "{name}: {}", r.1);
    }
    assert_alive(&client, &server).await;

    // Too many multipart parts, refused before the handler sees any.
    let mut body =
        String::from("--B\r\ncontent-disposition: form-data; name=\"queries\"\r\n\r\n{\"queries\": []}\r\n");
    for i in 0..300 {
        body.push_str(&format!("--B\r\ncontent-disposition: form-data; name=\"p{i}\"\r\n\r\nx\r\n"));
    }
    body.push_str("--B--\r\n");
    let (base, key, path) =
        (server.base.clone(), server.key.clone(), url.trim_start_matches(&server.base).to_string());
    let parts = tokio::task::spawn_blocking(move || {
        common::raw_request(
            &base,
            format!(
                "POST {path} HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {key}\r\n\
                 content-type: multipart/form-data; boundary=B\r\ncontent-length: {}\r\n\r\n",
                body.len()
            ),
            common::RawBody::Plain(body.into_bytes()),
        )
    })
    .await
    .unwrap();
    assert_error(&parts, 413, "too_many_parts");

    // Deeply nested JSON.
    let nested = format!("{{\"queries\": {}{}}}", "[".repeat(100_000), "]".repeat(100_000));
    let r = client.post(&url).header("content-type", "application/json").body(nested).send().await.unwrap();
    let r = answer(r).await;
    assert!(r.0 == 400 || r.0 == 422, "{}", r.1);
    assert_eq!(r.1["error"]["code"], "invalid_json");

    // Content types are enforced on every body route.
    for path in ["/v1/sessions", "/v1/keys", "/v1/maps/city/localize", &format!("/v1/sessions/{id}/queries")]
    {
        let r = client
            .post(server.url(path))
            .header("content-type", "text/plain")
            .body("{}")
            .send()
            .await
            .unwrap();
        assert_error(&answer(r).await, 415, "unsupported_media_type");
    }
    let r = client.post(server.url("/v1/bev")).json(&json!({})).send().await.unwrap();
    assert_error(&answer(r).await, 415, "unsupported_media_type");

    // Query-string and path errors are JSON too.
    for path in [
        "/v1/maps/city/sessions?limit=-1",
        &format!("/v1/sessions/{id}?track=6"),
        "/v1/maps/city/submaps",
        "/v1/maps/city/submaps?bbox=0,0,1,1&limit=x",
        "/v1/maps/city/localize?x=1",
    ] {
        let r = client.get(server.url(path)).send().await.unwrap();
        let r = answer(r).await;
        assert!(r.0 == 422 || r.0 == 405, "{path}: {}", r.1);
        assert!(r.1["error"]["code"].is_string(), "{path}: {}", r.1);
    }
    let r = client.get(server.url("/v1/maps/city/submaps?bbox=0,0,inf,inf")).send().await.unwrap();
    assert_error(&answer(r).await, 422, "bad_bbox");
    let r = client.get(server.url("/v1/maps/city/tiles/99/4294967295/4294967295")).send().await.unwrap();
    assert_error(&answer(r).await, 404, "tile_not_found");
    let r = client.get(server.url("/v1/maps/city/tiles/1/99999999999999999999/0")).send().await.unwrap();
    assert_error(&answer(r).await, 404, "tile_not_found");

    // Bodies of 100 MB, declared and chunked, against the 64 MiB limit: 413 while reading.
    let base = server.base.clone();
    let key = server.key.clone();
    let declared = tokio::task::spawn_blocking(move || {
        common::raw_request(
            &base,
            format!(
                "POST /v1/maps/city/localize HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {key}\r\n\
                 content-type: application/json\r\ncontent-length: 100000000\r\n\r\n"
            ),
            common::RawBody::None,
        )
    })
    .await
    .unwrap();
    assert_error(&declared, 413, "payload_too_large");
    let (base, key) = (server.base.clone(), server.key.clone());
    let chunked = tokio::task::spawn_blocking(move || {
        let chunk = format!("{:x}\r\n{}\r\n", 1 << 20, "7".repeat(1 << 20)).into_bytes();
        common::raw_request(
            &base,
            format!(
                "POST /v1/maps/city/localize HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {key}\r\n\
                 content-type: application/json\r\ntransfer-encoding: chunked\r\n\r\n"
            ),
            common::RawBody::Chunked(chunk, 100),
        )
    })
    .await
    .unwrap();
    assert_error(&chunked, 413, "payload_too_large");
    assert_alive(&client, &server).await;

    // Keys: the last active admin key cannot be revoked, by itself or anyone.
    let keys: Value = client.get(server.url("/v1/keys")).send().await.unwrap().json().await.unwrap();
    let own = keys["keys"][0]["id"].as_str().unwrap().to_string();
    let r = client.delete(server.url(&format!("/v1/keys/{own}"))).send().await.unwrap();
    assert_error(&answer(r).await, 409, "last_admin_key");
    let r = client.post(server.url("/v1/keys")).json(&json!({"name": "second", "scopes": ["admin"]})).send();
    let (s, second) = answer(r.await.unwrap()).await;
    assert_eq!(s, 201, "{second}");
    // With another admin key, revoking one's own is allowed; the other is then the last.
    assert_eq!(client.delete(server.url(&format!("/v1/keys/{own}"))).send().await.unwrap().status(), 204);
    let other = common::client_with_key(second["secret"].as_str().unwrap());
    let second_id = second["key"]["id"].as_str().unwrap();
    let r = other.delete(server.url(&format!("/v1/keys/{second_id}"))).send().await.unwrap();
    assert_error(&answer(r).await, 409, "last_admin_key");
    let r = other.delete(server.url("/v1/keys/knope")).send().await.unwrap();
    assert_error(&answer(r).await, 404, "key_not_found");
    assert_alive(&other, &server).await;
}

both_backends!(hostile, hostile_inputs);

/// Connections whose headers never finish are closed after `server.header_read_timeout_s`;
/// meanwhile every other request is served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_headers_are_cut_off() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let server = hostile_server(&db.url, dir.path()).await;
    let addr = server.base.trim_start_matches("http://").to_string();
    let slow: Vec<std::net::TcpStream> = (0..300)
        .map(|_| {
            let mut s = std::net::TcpStream::connect(&addr).unwrap();
            s.write_all(b"GET /livez HTTP/1.1\r\nhost: x\r\nx-slow: ").unwrap();
            s
        })
        .collect();
    let client = server.client();
    for _ in 0..5 {
        assert_alive(&client, &server).await;
    }
    let started = Instant::now();
    let closed = tokio::task::spawn_blocking(move || {
        slow.into_iter()
            .filter_map(|mut s| {
                s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
                let mut buf = [0u8; 512];
                // Closed by the server: EOF, or an answer (408) and then EOF, or a reset.
                loop {
                    match s.read(&mut buf) {
                        Ok(0) => return Some(()),
                        Ok(_) => continue,
                        Err(e)
                            if e.kind() == std::io::ErrorKind::WouldBlock
                                || e.kind() == std::io::ErrorKind::TimedOut =>
                        {
                            return None
                        }
                        Err(_) => return Some(()),
                    }
                }
            })
            .count()
    })
    .await
    .unwrap();
    assert_eq!(closed, 300, "every slow connection is closed");
    assert!(started.elapsed() < Duration::from_secs(9), "closed after {:?}", started.elapsed());
    // A fresh connection: the header-read timeout also closed the client's idle pooled one.
    let fresh = common::client_builder_with_key(&server.key).pool_max_idle_per_host(0).build().unwrap();
    assert_alive(&fresh, &server).await;
}

/// While clients send oversized and expensive batches and slow-header connections for ~10 s,
/// `/livez` answers every probe quickly and a well-behaved session keeps getting answers.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn liveness_under_abuse() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let server = hostile_server(&db.url, dir.path()).await;
    let client = server.client();
    let bev = bev_b64();
    let big =
        base64::engine::general_purpose::STANDARD.encode(encode_class_png(&SemanticImage::empty(2048, 2048)));
    let oversized =
        serde_json::to_vec(&json!({"queries": (0..2000).map(|s| query(s, &big)).collect::<Vec<_>>()}))
            .unwrap();
    // Four 2048² BEVs: within every limit, and about as expensive as a request may be.
    let heavy =
        serde_json::to_vec(&json!({"queries": (0..4).map(|s| query(s, &big)).collect::<Vec<_>>()})).unwrap();
    let until = Instant::now() + Duration::from_secs(10);
    let mut abusers = Vec::new();
    // Two clients keep sending batches far over sessions.max_batch, one keeps sending valid but
    // expensive ones (the most CPU a request may cost), and slow-header connections pile up.
    for i in 0..3 {
        let (client, body) = (client.clone(), if i < 2 { oversized.clone() } else { heavy.clone() });
        let id = session(&client, &server, "stpe").await;
        let url = server.url(&format!("/v1/sessions/{id}/queries"));
        abusers.push(tokio::spawn(async move {
            let mut sent = 0;
            while Instant::now() < until {
                let r = client
                    .post(&url)
                    .header("content-type", "application/json")
                    .body(body.clone())
                    .send()
                    .await;
                if let Ok(r) = r {
                    let _ = r.bytes().await;
                }
                sent += 1;
            }
            sent
        }));
    }
    let addr = server.base.trim_start_matches("http://").to_string();
    let slowloris = tokio::task::spawn_blocking(move || {
        let (mut open, mut made) = (std::collections::VecDeque::new(), 0usize);
        while Instant::now() < until {
            for _ in 0..20 {
                if let Ok(mut s) = std::net::TcpStream::connect(&addr) {
                    let _ = s.write_all(b"POST /v1/sessions HTTP/1.1\r\nhost: x\r\n");
                    open.push_back(s);
                    made += 1;
                }
            }
            // Stay well under the test process's file-descriptor limit.
            while open.len() > 300 {
                open.pop_front();
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        made
    });
    let good = {
        let client = client.clone();
        let id = session(&client, &server, "stpe").await;
        let url = server.url(&format!("/v1/sessions/{id}/queries"));
        tokio::spawn(async move {
            let (mut answers, mut seq) = (Vec::new(), 0);
            while Instant::now() < until {
                let t = Instant::now();
                let r = client.post(&url).json(&json!({"queries": [query(seq, &bev)]})).send().await.unwrap();
                let status = r.status().as_u16();
                let _ = r.bytes().await;
                assert_eq!(status, 200, "the well-behaved session was refused");
                answers.push(t.elapsed().as_secs_f64() * 1e3);
                seq += 1;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            answers
        })
    };
    let probe = reqwest::Client::builder().timeout(Duration::from_secs(5)).build().unwrap();
    let mut latencies = Vec::new();
    while Instant::now() < until {
        let t = Instant::now();
        let r = probe.get(server.url("/livez")).send().await.unwrap();
        assert_eq!(r.status(), 200);
        latencies.push(t.elapsed().as_secs_f64() * 1e3);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let sent: Vec<usize> = futures_join(abusers).await;
    let mut good_ms = good.await.unwrap();
    good_ms.sort_by(f64::total_cmp);
    let answered = good_ms.len();
    let slow = slowloris.await.unwrap();
    latencies.sort_by(f64::total_cmp);
    let p = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    eprintln!(
        "liveness under abuse: {} probes, /livez p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms; abusive requests {:?}, \
         slow connections {slow}, well-behaved answers {answered} (median {:.0} ms, max {:.0} ms)",
        latencies.len(),
        p(0.5),
        p(0.99),
        p(1.0),
        sent,
        good_ms[answered / 2],
        good_ms[answered - 1],
    );
    assert!(p(0.99) <= 250.0, "/livez p99 {:.1} ms under abuse", p(0.99));
    // It shares two cores and a fair queue with an abuser's valid, expensive batches (no rate
    // limit here): every answer is a 200 and none waits long.
    assert!(answered >= 5, "the well-behaved session got only {answered} answers in 10 s");
    assert!(good_ms[answered - 1] <= 5000.0, "a well-behaved answer took {:.0} ms", good_ms[answered - 1]);
}

async fn futures_join(handles: Vec<tokio::task::JoinHandle<usize>>) -> Vec<usize> {
    let mut out = Vec::new();
    for h in handles {
        out.push(h.await.unwrap());
    }
    out
}

/// Bodies held in memory at once are bounded by `server.max_inflight_body_bytes`: while one
/// client stalls a declared 4 MiB upload, another upload is refused with 503 `overloaded`
/// (reads are not), and admitted again once the first is gone.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upload_memory_is_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let mut config = common::test_config(dir.path(), &db.url);
    config.server.max_inflight_body_bytes = 4 << 20;
    common::import_city(&config, &small_city()).await;
    let server = common::Server::start(&config, dir.path());
    let client = server.client();
    let addr = server.base.trim_start_matches("http://").to_string();
    let mut stalled = std::net::TcpStream::connect(&addr).unwrap();
    let head = format!(
        "POST /v1/maps/city/localize HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {}\r\n\
         content-type: application/json\r\ncontent-length: {}\r\n\r\n{{",
        server.key,
        4 << 20
    );
    stalled.write_all(head.as_bytes()).unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let upload = || {
        client
            .post(server.url("/v1/maps/city/localize"))
            .json(&json!({"image_png_base64": "x".repeat(1 << 20), "yaw": 0.0}))
            .send()
    };
    let refused = upload().await.unwrap();
    // Refused before its body was read: the server closes that connection (the client must not
    // send its next request on it), and the next request gets a fresh one.
    assert_eq!(refused.headers().get("connection").and_then(|v| v.to_str().ok()), Some("close"));
    let r = answer(refused).await;
    assert_error(&r, 503, "overloaded");
    assert_eq!(client.get(server.url("/v1/maps/city")).send().await.unwrap().status(), 200);
    drop(stalled);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let r = answer(upload().await.unwrap()).await;
        if r.0 != 503 {
            assert_error(&r, 422, "bad_image");
            break;
        }
        assert!(Instant::now() < deadline, "the budget was not given back");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
