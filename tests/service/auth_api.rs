//! API keys, scopes, the per-key rate limit, `/metrics` and the dashboard's map routes, through
//! the real server over SQLite and PostgreSQL.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use base64::Engine;
use l2rsi::auth::Scope;
use l2rsi::http::auth::{required_access, Access};
use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::submap::cut_submap;
use serde_json::{json, Value};
use std::path::PathBuf;

/// Every operation of the OpenAPI document, with its path parameters filled in.
fn operations(doc: &Value, session: &str) -> Vec<(reqwest::Method, String, String)> {
    let mut out = Vec::new();
    for (template, item) in doc["paths"].as_object().unwrap() {
        for method in ["get", "post", "delete", "put", "patch"] {
            if item.get(method).is_none() {
                continue;
            }
            let path = template
                .replace("{map}", "city")
                .replace("{id}", session)
                .replace("{z}", "0")
                .replace("{x}", "0")
                .replace("{y}", "0");
            out.push((method.to_uppercase().parse().unwrap(), template.clone(), path));
        }
    }
    out
}

async fn status(
    client: &reqwest::Client,
    method: &reqwest::Method,
    url: &str,
) -> (u16, Value, reqwest::header::HeaderMap) {
    let r = client
        .request(method.clone(), url)
        .header("content-type", "application/json")
        .body("{}")
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    let headers = r.headers().clone();
    (s, r.json().await.unwrap_or(Value::Null), headers)
}

async fn get_json(client: &reqwest::Client, url: &str) -> Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

async fn keys_and_scopes(url: String, dir: PathBuf) {
    let config = common::test_config(&dir, &url);
    let raster =
        city(&CityParams { width_m: 600.0, height_m: 500.0, pixel_m: 0.5, seed: 3, ..Default::default() });
    let submaps = common::import_city(&config, &raster).await;
    let server = common::Server::start(&config, &dir);
    let admin = server.client();

    // Keys by the admin route: the secret is shown once, listed keys never carry it.
    let mut keys = std::collections::BTreeMap::new();
    for scope in ["admin", "query", "read"] {
        let r = admin
            .post(server.url("/v1/keys"))
            .json(&json!({"name": format!("only-{scope}"), "scopes": [scope]}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let b: Value = r.json().await.unwrap();
        assert_eq!(b["key"]["scopes"], json!([scope]));
        let secret = b["secret"].as_str().unwrap().to_string();
        keys.insert(scope, (b["key"]["id"].as_str().unwrap().to_string(), secret));
    }
    let listed = get_json(&admin, &server.url("/v1/keys")).await;
    let text = listed.to_string();
    assert_eq!(listed["keys"].as_array().unwrap().len(), 4, "{listed}");
    for (_, secret) in keys.values() {
        assert!(!text.contains(secret.as_str()), "a listed key shows its secret");
    }
    assert!(!text.contains("sha256"), "{text}");
    let (s, b, _) = status(&admin, &reqwest::Method::POST, &server.url("/v1/keys")).await;
    assert_eq!((s, b["error"]["code"].as_str()), (422, Some("invalid_json")), "{b}");

    // A session with data, made with the query key.
    let query = common::client_with_key(&keys["query"].1);
    let read = common::client_with_key(&keys["read"].1);
    let r = query.post(server.url("/v1/sessions")).json(&json!({"map": "city"})).send().await.unwrap();
    assert_eq!(r.status(), 201);
    let session = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    let img = cut_submap(&raster, 500_300.0, 5_200_260.0, 60.0, 128);
    let png = base64::engine::general_purpose::STANDARD.encode(l2rsi::bev::png::encode_class_png(&img));
    let body = json!({"queries": [{"seq": 0, "yaw": 0.0, "odom": {"x": 0, "y": 0, "yaw": 0}, "bev_png_base64": png,
                                   "truth": {"easting": 500_300.0, "northing": 5_200_260.0}}]});
    let r =
        query.post(server.url(&format!("/v1/sessions/{session}/queries"))).json(&body).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let answer: Value = r.json().await.unwrap();
    assert!(answer["results"][0]["error_m"].as_f64().is_some(), "{answer}");
    // The session's data is not readable without scope read …
    let sess_url = server.url(&format!("/v1/sessions/{session}?track=true"));
    let (s, b, _) = status(&query, &reqwest::Method::GET, &sess_url).await;
    assert_eq!((s, b["error"]["code"].as_str()), (403, Some("forbidden")), "{b}");
    let (s, _, _) =
        status(&query, &reqwest::Method::GET, &server.url(&format!("/v1/sessions/{session}/density"))).await;
    assert_eq!(s, 403);
    let (s, _, _) =
        status(&common::client_with_key(&keys["admin"].1), &reqwest::Method::GET, &sess_url).await;
    assert_eq!(s, 403, "admin does not imply read");
    // … and is with it.
    let r = read.get(&sess_url).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let info: Value = r.json().await.unwrap();
    assert_eq!(info["last"]["truth"]["easting"], 500_300.0);
    let list: Value = get_json(&read, &server.url("/v1/maps/city/sessions")).await;
    assert_eq!(list["sessions"][0]["id"], session.as_str(), "{list}");
    // A read key cannot post queries or create keys.
    let (s, _, _) =
        status(&read, &reqwest::Method::POST, &server.url(&format!("/v1/sessions/{session}/queries"))).await;
    assert_eq!(s, 403);

    // Every route: no key → 401; wrong scope → 403; the right scope gets past authorisation.
    let doc = get_json(&admin, &server.url("/openapi.json")).await;
    let anonymous = reqwest::Client::new();
    let ops = operations(&doc, &session);
    assert!(ops.len() >= 18, "{} operations", ops.len());
    let mut checked = 0;
    for (method, template, path) in &ops {
        let access = required_access(method, template);
        let url = server.url(path);
        let (s, b, headers) = status(&anonymous, method, &url).await;
        let Access::Scope(scope) = access else {
            assert_ne!(s, 401, "{method} {template} is open");
            continue;
        };
        // Deleting keys, maps and sessions is checked below, not here where it would succeed.
        assert_eq!(s, 401, "{method} {template} without a key: {b}");
        assert_eq!(b["error"]["code"], "unauthorized");
        assert!(headers.get("www-authenticate").is_some_and(|v| v.to_str().unwrap().starts_with("Bearer")));
        let bogus = common::client_with_key("l2rsi_not-a-key");
        assert_eq!(status(&bogus, method, &url).await.0, 401, "{method} {template} with an unknown key");
        for other in Scope::ALL.iter().filter(|s| **s != scope) {
            let c = common::client_with_key(&keys[other.as_str()].1);
            let (s, b, _) = status(&c, method, &url).await;
            assert_eq!(s, 403, "{method} {template} with scope {other}: {b}");
        }
        if *method != reqwest::Method::DELETE {
            let c = common::client_with_key(&keys[scope.as_str()].1);
            let (s, b, _) = status(&c, method, &url).await;
            assert!(s != 401 && s != 403, "{method} {template} with scope {scope}: {s} {b}");
        }
        checked += 1;
    }
    assert!(checked >= 15, "{checked}");

    // A server answers for a key it has checked from memory (no read per request), once its
    // key-change feed listens: PostgreSQL's LISTEN, SQLite's first read of the change counter.
    let metrics = |server: &common::Server| {
        let url = server.url("/metrics");
        async move { reqwest::get(url).await.unwrap().text().await.unwrap() }
    };
    let from_cache = |text: &str| {
        text.lines()
            .find(|l| l.starts_with("l2rsi_key_checks_total{source=\"cache\"}"))
            .and_then(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
            .unwrap_or(0)
    };
    // The cache serves once the feed listens (moments after start).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let start = from_cache(&metrics(&server).await);
    while from_cache(&metrics(&server).await) == start {
        assert!(std::time::Instant::now() < deadline, "no key check was served from the cache");
        assert_eq!(status(&read, &reqwest::Method::GET, &server.url("/v1/maps")).await.0, 200);
    }
    let before = from_cache(&metrics(&server).await);
    for _ in 0..5 {
        assert_eq!(status(&read, &reqwest::Method::GET, &server.url("/v1/maps")).await.0, 200);
    }
    let cached = from_cache(&metrics(&server).await) - before;
    assert_eq!(cached, 5, "checks of a known key served from the cache");

    // Revoked (by the admin route, then by the CLI): 401 at once (by the CLI once the server
    // has heard of it: PostgreSQL's notification, SQLite's next read of the counter).
    let r = admin.delete(server.url(&format!("/v1/keys/{}", keys["read"].0))).send().await.unwrap();
    assert_eq!(r.status(), 204);
    let (s, b, _) = status(&read, &reqwest::Method::GET, &server.url("/v1/maps")).await;
    assert_eq!(s, 401);
    assert!(b["error"]["message"].as_str().unwrap().contains("revoked"), "{b}");
    assert_eq!(admin.delete(server.url("/v1/keys/knope")).send().await.unwrap().status(), 404);
    // The query key is checked (and so cached on PostgreSQL) just before the CLI revokes it.
    assert_eq!(status(&query, &reqwest::Method::GET, &server.url("/v1/maps")).await.0, 403);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(&server.config_file)
        .args(["key", "revoke", &keys["query"].0])
        .output()
        .unwrap();
    assert!(out.status.success());
    // The server cached the key; the CLI's revocation reaches it by PostgreSQL's notification,
    // milliseconds after the commit, or by SQLite's counter, within 250 ms.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(3);
    while status(&query, &reqwest::Method::GET, &server.url("/v1/maps")).await.0 != 401 {
        assert!(std::time::Instant::now() < deadline, "a key revoked by the CLI is still accepted");
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(&server.config_file)
        .args(["key", "list"])
        .output()
        .unwrap();
    let listing = String::from_utf8(out.stdout).unwrap();
    assert!(listing.lines().any(|l| l.starts_with(&keys["query"].0) && l.ends_with("revoked")), "{listing}");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(&server.config_file)
        .args(["key", "list", "--json"])
        .output()
        .unwrap();
    let listed: Value = serde_json::from_slice(&out.stdout).unwrap();
    let revoked =
        listed["keys"].as_array().unwrap().iter().find(|k| k["id"] == keys["query"].0.as_str()).unwrap();
    assert!(revoked["revoked_at_ms"].is_i64(), "{listed}");
    assert!(!String::from_utf8_lossy(&out.stdout).contains("l2rsi_"), "no secret in the listing");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(&server.config_file)
        .args(["map", "list", "--json"])
        .output()
        .unwrap();
    let maps: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(maps["maps"][0]["name"], "city", "{maps}");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(&server.config_file)
        .args(["key", "create", "--name", "x", "--scope", "root"])
        .output()
        .unwrap();
    assert!(!out.status.success());

    // Dashboard map routes: tile geometry, a tile, submap centres in a box.
    let meta: Value = get_json(&admin, &server.url("/v1/maps/city/tiles")).await;
    assert_eq!(meta["max_zoom"], 3, "{meta}"); // 1200 px → 2048 ≥ 1200 > 1024
    assert_eq!(meta["tile_count"], 5 * 4 + 3 * 2 + 2 + 1, "{meta}"); // 1200×1000, 600×500, 300×250, 150×125 px
    let r = admin.get(server.url("/v1/maps/city/tiles/3/4/3.png")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "image/png");
    let bytes = r.bytes().await.unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let (s, b, _) = status(&admin, &reqwest::Method::GET, &server.url("/v1/maps/city/tiles/3/5/0")).await;
    assert_eq!((s, b["error"]["code"].as_str()), (404, Some("tile_not_found")));
    let (s, _, _) = status(&admin, &reqwest::Method::GET, &server.url("/v1/maps/city/tiles/x/0/0")).await;
    assert_eq!(s, 404);
    let all: Value =
        get_json(&admin, &server.url("/v1/maps/city/submaps?bbox=0,0,1e7,1e7&limit=100000")).await;
    assert_eq!(all["submaps"].as_array().unwrap().len(), submaps);
    assert_eq!(all["truncated"], false);
    let few: Value = get_json(&admin, &server.url("/v1/maps/city/submaps?bbox=0,0,1e7,1e7&limit=3")).await;
    assert_eq!((few["submaps"].as_array().unwrap().len(), few["truncated"].as_bool()), (3, Some(true)));
    let (s, _, _) =
        status(&admin, &reqwest::Method::GET, &server.url("/v1/maps/city/submaps?bbox=1,2,3")).await;
    assert_eq!(s, 422);

    // The dashboard's files are open and built in.
    let page = anonymous.get(server.url("/")).send().await.unwrap();
    assert_eq!(page.status(), 200);
    assert!(page.headers()["content-type"].to_str().unwrap().starts_with("text/html"));
    assert!(page.text().await.unwrap().contains("/assets/app.js"));
    let js = anonymous.get(server.url("/assets/vendor/leaflet/leaflet.js")).send().await.unwrap();
    assert_eq!(
        (js.status().as_u16(), js.headers()["content-type"].to_str().unwrap()),
        (200, "text/javascript; charset=utf-8")
    );
    assert_eq!(anonymous.get(server.url("/assets/nope.js")).send().await.unwrap().status(), 404);
    assert_eq!(anonymous.get(server.url("/assets/../Cargo.toml")).send().await.unwrap().status(), 404);

    // Deleting a map is admin's.
    assert_eq!(
        common::client_with_key(&keys["admin"].1)
            .delete(server.url("/v1/maps/city"))
            .send()
            .await
            .unwrap()
            .status(),
        204
    );
    assert_eq!(admin.get(server.url("/v1/maps/city")).send().await.unwrap().status(), 404);
}

both_backends!(keys, keys_and_scopes);

async fn limits_and_metrics(url: String, dir: PathBuf) {
    let mut config = common::test_config(&dir, &url);
    config.auth.requests_per_s = 1;
    config.auth.burst = 3;
    let raster =
        city(&CityParams { width_m: 400.0, height_m: 400.0, pixel_m: 0.5, seed: 5, ..Default::default() });
    let submaps = common::import_city(&config, &raster).await;
    let server = common::Server::start(&config, &dir);
    let client = server.client();

    // Request ids: made up when missing, echoed when sent.
    let r = client.get(server.url("/v1/maps")).send().await.unwrap();
    assert!(r.headers().get("x-request-id").is_some_and(|v| v.len() >= 32));
    let r = client.get(server.url("/v1/maps")).header("x-request-id", "trace-me-1").send().await.unwrap();
    assert_eq!(r.headers()["x-request-id"], "trace-me-1");
    let r = client.post(server.url("/v1/sessions")).json(&json!({"map": "city"})).send().await.unwrap();
    assert_eq!(r.status(), 201);
    let session = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    // Burst used up: 429 with Retry-After, the JSON error shape, and other keys unaffected.
    let r = client.get(server.url("/v1/maps")).send().await.unwrap();
    assert_eq!(r.status(), 429);
    let retry: u64 = r.headers()["retry-after"].to_str().unwrap().parse().unwrap();
    assert!((1..=2).contains(&retry), "{retry}");
    let b: Value = r.json().await.unwrap();
    assert_eq!(b["error"]["code"], "rate_limited");
    let other = common::client_with_key(&common::create_key(&server.config_file, "query"));
    let img = cut_submap(&raster, 500_200.0, 5_200_200.0, 60.0, 128);
    let png = base64::engine::general_purpose::STANDARD.encode(l2rsi::bev::png::encode_class_png(&img));
    let body = json!({"queries": [{"seq": 0, "yaw": 0.0, "odom": {"x": 0, "y": 0, "yaw": 0}, "bev_png_base64": png}]});
    let r =
        other.post(server.url(&format!("/v1/sessions/{session}/queries"))).json(&body).send().await.unwrap();
    assert_eq!(r.status(), 200);
    // Probes and metrics need no key and are not limited.
    let anonymous = reqwest::Client::new();
    for _ in 0..5 {
        assert_eq!(anonymous.get(server.url("/livez")).send().await.unwrap().status(), 200);
    }
    assert_eq!(anonymous.get(server.url("/v1/nothing")).send().await.unwrap().status(), 404);

    let r = anonymous.get(server.url("/metrics")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.headers()["content-type"].to_str().unwrap().starts_with("text/plain; version=0.0.4"));
    let text = r.text().await.unwrap();
    assert!(!text.contains(&session), "a session id leaked into the metrics");
    let samples = parse_exposition(&text);
    let value = |name: &str, labels: &[(&str, &str)]| -> Option<f64> {
        samples
            .iter()
            .find(|s| {
                s.name == name && labels.iter().all(|(k, v)| s.labels.get(*k).map(String::as_str) == Some(*v))
            })
            .map(|s| s.value)
    };
    let requests = |route: &str, status: &str| {
        value("l2rsi_http_requests_total", &[("route", route), ("status", status)])
    };
    assert_eq!(requests("/v1/maps", "200"), Some(2.0));
    assert_eq!(requests("/v1/maps", "429"), Some(1.0));
    assert_eq!(requests("/v1/sessions/{id}/queries", "200"), Some(1.0));
    assert_eq!(requests("unmatched", "404"), Some(1.0));
    assert_eq!(value("l2rsi_rate_limited_total", &[]), Some(1.0));
    assert_eq!(value("l2rsi_map_submaps", &[("map", "city")]), Some(submaps as f64));
    assert_eq!(value("l2rsi_sessions_active", &[("map", "city")]), Some(1.0));
    assert_eq!(value("l2rsi_build_info", &[("version", env!("CARGO_PKG_VERSION"))]), Some(1.0));
    for stage in ["bev", "encoder", "search", "refine"] {
        assert_eq!(
            value("l2rsi_query_stage_duration_seconds_count", &[("stage", stage)]),
            Some(1.0),
            "{stage}"
        );
        assert_eq!(
            value("l2rsi_query_stage_duration_seconds_bucket", &[("stage", stage), ("le", "+Inf")]),
            Some(1.0),
            "{stage}"
        );
    }
    // Every family is declared with HELP and TYPE, as the format requires.
    for family in ["l2rsi_http_requests_total", "l2rsi_query_stage_duration_seconds", "l2rsi_sessions_active"]
    {
        assert!(text.contains(&format!("# HELP {family} ")), "{family}");
        assert!(text.contains(&format!("# TYPE {family} ")), "{family}");
    }
    assert!(samples.iter().any(|s| s.name == "l2rsi_http_request_duration_seconds_sum"));
    // No label value looks like an id: every route label is a template or `unmatched`.
    for s in &samples {
        if let Some(route) = s.labels.get("route") {
            assert!(route == "unmatched" || route.starts_with('/'), "{route}");
            assert!(!route.contains(&session));
        }
    }
}

both_backends!(limits, limits_and_metrics);

struct Sample {
    name: String,
    labels: std::collections::BTreeMap<String, String>,
    value: f64,
}

/// Parses the Prometheus text format's sample lines (`name{k="v",…} value`), with escapes in
/// label values; panics on a malformed line. (prometheus-parse cannot read the braces of route
/// templates such as `/v1/sessions/{id}` inside label values.)
fn parse_exposition(text: &str) -> Vec<Sample> {
    let mut out = Vec::new();
    for line in text.lines().filter(|l| !l.is_empty() && !l.starts_with('#')) {
        let name_end = line.find(['{', ' ']).unwrap_or_else(|| panic!("bad line {line:?}"));
        let name = line[..name_end].to_string();
        assert!(name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':'), "{line}");
        let mut labels = std::collections::BTreeMap::new();
        let mut rest = &line[name_end..];
        if let Some(inner) = rest.strip_prefix('{') {
            let mut chars = inner.char_indices();
            let (mut key, mut val, mut in_value, mut escaped) = (String::new(), String::new(), false, false);
            let mut end = None;
            while let Some((i, c)) = chars.next() {
                match (in_value, escaped, c) {
                    (false, _, '}') => {
                        end = Some(i);
                        break;
                    }
                    (false, _, '=') => {
                        assert_eq!(chars.next().map(|(_, c)| c), Some('"'), "{line}");
                        in_value = true;
                    }
                    (false, _, ',') => {}
                    (false, _, c) => key.push(c),
                    (true, true, c) => {
                        val.push(if c == 'n' { '\n' } else { c });
                        escaped = false;
                    }
                    (true, false, '\\') => escaped = true,
                    (true, false, '"') => {
                        labels.insert(std::mem::take(&mut key), std::mem::take(&mut val));
                        in_value = false;
                    }
                    (true, false, c) => val.push(c),
                }
            }
            let end = end.unwrap_or_else(|| panic!("unclosed labels in {line:?}"));
            rest = &inner[end + 1..];
        }
        let value = rest.trim().split(' ').next().unwrap_or_default();
        let value = match value {
            "+Inf" => f64::INFINITY,
            "-Inf" => f64::NEG_INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("bad value in {line:?}")),
        };
        out.push(Sample { name, labels, value });
    }
    out
}

/// `log.format = "json"`: one JSON line per request, carrying its request id and key id.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_logs_carry_the_request_id() {
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let mut config = common::test_config(dir.path(), &db.url);
    config.log.format = l2rsi::config::LogFormat::Json;
    let config_file = dir.path().join("config.toml");
    std::fs::write(&config_file, toml::to_string(&config).unwrap()).unwrap();
    let key = common::create_key(&config_file, "read");
    let addr_file = dir.path().join("addr");
    let log_file = dir.path().join("server.log");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(&config_file)
        .args(["serve", "--addr-file"])
        .arg(&addr_file)
        .env("L2RSI_LOG", "info")
        .stderr(std::fs::File::create(&log_file).unwrap())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let addr = loop {
        match std::fs::read_to_string(&addr_file) {
            Ok(a) if !a.is_empty() => break a,
            _ if std::time::Instant::now() < deadline => {
                std::thread::sleep(std::time::Duration::from_millis(50))
            }
            _ => panic!("server did not start"),
        }
    };
    let r = common::client_with_key(&key)
        .get(format!("http://{addr}/v1/maps"))
        .header("x-request-id", "log-me-7")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let _ = child.kill();
    let _ = child.wait();
    let text = std::fs::read_to_string(&log_file).unwrap();
    let lines: Vec<Value> =
        text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect();
    let line = lines
        .iter()
        .find(|l| l["span"]["request_id"] == "log-me-7")
        .unwrap_or_else(|| panic!("no log line of request log-me-7 in:\n{text}"));
    assert_eq!(line["level"], "INFO");
    assert_eq!(line["span"]["uri"], "/v1/maps");
    assert!(line["span"]["key"].as_str().is_some_and(|k| k.starts_with('k')), "{line}");
    assert!(!text.contains(&key), "a secret reached the log");
}
