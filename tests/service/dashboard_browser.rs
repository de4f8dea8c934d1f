//! The dashboard end to end in a real browser: headless Chromium (Debian's `chromium`, driven by
//! `chromedriver` over WebDriver) opens the map page of the OpenStreetMap world of central
//! Munich, then the sessions page while `l2rsi replay` drives a ray-cast LiDAR drive through the
//! HTTP API, and must see the estimate move onto the truth, live, without reloading; last, the
//! home page must list a map import started over HTTP and, once it is done, its map.
//! Screenshots go to `target/browser-artifacts/` (CI keeps them).
//!
//! Skipped (loudly) without chromium/chromedriver unless `L2RSI_TEST_BROWSER=require` (CI).
//!
//! The W3C WebDriver calls it needs (new session, navigate, execute script, screenshot) are a
//! few JSON requests, sent with `reqwest`: a WebDriver client crate (fantoccini) would add ~50
//! crates to every CI build for them.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use base64::Engine;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn artifacts_dir() -> PathBuf {
    let dir = std::env::var_os("L2RSI_ARTIFACTS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| common::root().join("target/browser-artifacts"));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// chromedriver in a process group of its own: dropping it (also when the test panics before
/// closing the session) ends the group, so no Chromium it started outlives the test.
struct Driver(std::process::Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let group = format!("-{}", self.0.id());
        let _ = Command::new("kill").args(["-KILL", "--", &group]).status();
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

async fn browser() -> Option<(Driver, Client)> {
    let required = std::env::var("L2RSI_TEST_BROWSER").is_ok_and(|v| v == "require");
    let (chromium, chromedriver) = ("/usr/bin/chromium", "/usr/bin/chromedriver");
    if !Path::new(chromium).exists() || !Path::new(chromedriver).exists() {
        assert!(!required, "L2RSI_TEST_BROWSER=require but {chromium} or {chromedriver} is missing");
        eprintln!("SKIPPED (browser): install Debian's chromium and chromium-driver (.ci/run does)");
        return None;
    }
    let port = free_port();
    use std::os::unix::process::CommandExt;
    let child = Command::new(chromedriver)
        .arg(format!("--port={port}"))
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start chromedriver");
    let driver = Driver(child);
    let caps = json!({
        "goog:chromeOptions": {
            "binary": chromium,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1280,800", "--force-device-scale-factor=1"]
        }
    });
    let http = reqwest::Client::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let r = http
            .post(format!("http://127.0.0.1:{port}/session"))
            .json(&json!({"capabilities": {"alwaysMatch": caps}}))
            .send()
            .await;
        match r {
            Ok(r) => {
                let v: Value = r.json().await.expect("WebDriver answers JSON");
                let id =
                    v["value"]["sessionId"].as_str().unwrap_or_else(|| panic!("no WebDriver session: {v}"));
                let base = format!("http://127.0.0.1:{port}/session/{id}");
                return Some((driver, Client { http, base }));
            }
            Err(_) if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(200)).await,
            Err(e) => panic!("chromedriver does not answer: {e}"),
        }
    }
}

/// A W3C WebDriver session.
struct Client {
    http: reqwest::Client,
    base: String,
}

impl Client {
    async fn command(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Value>,
    ) -> Result<Value, String> {
        let mut req = self.http.request(method, format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req.json(&b);
        }
        let v: Value =
            req.send().await.map_err(|e| e.to_string())?.json().await.map_err(|e| e.to_string())?;
        match v["value"].get("error") {
            Some(e) => Err(format!("{e}: {}", v["value"]["message"])),
            None => Ok(v["value"].clone()),
        }
    }

    async fn goto(&self, url: &str) -> Result<(), String> {
        self.command(reqwest::Method::POST, "/url", Some(json!({"url": url}))).await.map(|_| ())
    }

    async fn current_url(&self) -> Result<String, String> {
        Ok(self.command(reqwest::Method::GET, "/url", None).await?.as_str().unwrap_or_default().to_string())
    }

    async fn execute(&self, script: &str) -> Result<Value, String> {
        self.command(reqwest::Method::POST, "/execute/sync", Some(json!({"script": script, "args": []})))
            .await
    }

    async fn screenshot(&self) -> Result<Vec<u8>, String> {
        let b64 = self.command(reqwest::Method::GET, "/screenshot", None).await?;
        base64::engine::general_purpose::STANDARD
            .decode(b64.as_str().unwrap_or_default())
            .map_err(|e| e.to_string())
    }

    async fn close(&self) -> Result<(), String> {
        self.command(reqwest::Method::DELETE, "", None).await.map(|_| ())
    }
}

async fn js(c: &Client, script: &str) -> Value {
    c.execute(script).await.unwrap_or_else(|e| panic!("{script}: {e}"))
}

/// Polls `script` until it returns a truthy value.
async fn wait_for(c: &Client, script: &str, timeout: Duration) -> Value {
    let deadline = Instant::now() + timeout;
    loop {
        let v = js(c, script).await;
        if !(v.is_null() || v == json!(false) || v == json!(0) || v == json!("")) {
            return v;
        }
        if Instant::now() > deadline {
            let body = js(c, "return document.body.innerText.slice(0, 2000)").await;
            panic!("timed out waiting for `{script}`; page says: {body}");
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

async fn screenshot(c: &Client, name: &str) -> PathBuf {
    let png = c.screenshot().await.unwrap();
    let path = artifacts_dir().join(name);
    std::fs::write(&path, png).unwrap();
    eprintln!("screenshot: {}", path.display());
    path
}

/// A script returning `#session-status`'s data attributes when `cond` (over `d`, the dataset) holds.
fn status_when(cond: &str) -> String {
    format!(
        "const s = document.getElementById('session-status'); if (!s) return null; const d = s.dataset; \
         return ({cond}) ? Object.assign({{}}, d) : null;"
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_shows_a_replayed_drive_converge_onto_the_truth() {
    let Some(osm) = common::munich_osm() else { return };
    let Some((_driver, browser)) = browser().await else { return };
    let started = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let db = common::TestDb::sqlite(d);
    let mut config = common::test_config(d, &db.url);
    config.encoder.model = common::root().join("models/l2rsi-cnn-v2.onnx");
    let (_, drive_dir) = common::munich_map(&osm, &config, d);
    eprintln!("world, drive and import: {:.1} s", started.elapsed().as_secs_f64());
    let server = common::Server::start(&config, d);
    let read_key = common::create_key(&server.config_file, "read");
    let query_key = common::create_key(&server.config_file, "query");
    let browser_started = Instant::now();

    // The map page: tiles through the bearer key, a coordinate read-out in UTM and lon/lat.
    browser.goto(&server.url(&format!("/#/map/munich?key={read_key}"))).await.unwrap();
    wait_for(&browser, "return parseInt(document.body.dataset.tilesLoaded) >= 4", Duration::from_secs(60))
        .await;
    let url = browser.current_url().await.unwrap();
    assert!(!url.contains(&read_key), "the key stays in the address bar: {url}");
    let info: Value =
        server.client().get(server.url("/v1/maps/munich")).send().await.unwrap().json().await.unwrap();
    let (e, n) = (
        (info["bounds"]["min_e"].as_f64().unwrap() + info["bounds"]["max_e"].as_f64().unwrap()) / 2.0,
        (info["bounds"]["min_n"].as_f64().unwrap() + info["bounds"]["max_n"].as_f64().unwrap()) / 2.0,
    );
    let shown = js(&browser, &format!("return window.l2rsi.showCoords({e}, {n})")).await;
    let (lon, lat) = l2rsi::geo::UtmCrs::from_epsg(32632).unwrap().to_lon_lat(e, n).unwrap();
    assert!((shown["lon"].as_f64().unwrap() - lon).abs() < 1e-6, "{shown} vs {lon}");
    assert!((shown["lat"].as_f64().unwrap() - lat).abs() < 1e-6, "{shown} vs {lat}");
    let readout = js(&browser, "return document.getElementById('coords').textContent").await;
    assert!(readout.as_str().unwrap().contains("EPSG:32632"), "{readout}");
    // Submap centres on demand, after zooming in.
    js(&browser, &format!("window.l2rsi.map.setView(window.l2rsi.toLatLng({e}, {n}), window.l2rsi.map.getMaxZoom() - 3); return true")).await;
    js(&browser, "document.getElementById('submaps-toggle').click(); return true").await;
    wait_for(
        &browser,
        "return document.querySelectorAll('.leaflet-overlay-pane path, .leaflet-overlay-pane canvas').length",
        Duration::from_secs(20),
    )
    .await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    screenshot(&browser, "dashboard-map.png").await;

    // The sessions page, following the newest session, opened before the drive starts.
    browser.goto(&server.url("/#/sessions/munich")).await.unwrap();
    js(&browser, "window.__notReloaded = true; return true").await;
    let replay = l2rsi::replay::ReplayArgs {
        drive: drive_dir,
        server: server.base.clone(),
        map: "munich".into(),
        key: query_key,
        refiner: None,
        rate_hz: 6.0,
        batch: 1,
        limit: None,
        no_truth: false,
    };
    let replay = tokio::spawn(async move { l2rsi::replay::run(&replay, |_| {}).await });
    // Early: the dashboard picks the session up with its first answers (the window is filling;
    // the estimate may still be elsewhere).
    let early = wait_for(&browser, &status_when("d.session && d.estE !== ''"), Duration::from_secs(60)).await;
    screenshot(&browser, "dashboard-session-early.png").await;
    eprintln!("early: {early}");
    let early_seq: u64 = early["seq"].as_str().unwrap().parse().unwrap();
    // Then: trusted, and within 30 m of the truth.
    let converged = wait_for(
        &browser,
        &status_when(&format!(
            "d.trusted === 'true' && d.errorM !== '' && parseFloat(d.errorM) <= 30 && parseInt(d.seq) >= {}",
            early_seq + 10
        )),
        Duration::from_secs(120),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    screenshot(&browser, "dashboard-session-converged.png").await;
    eprintln!("converged: {converged}");
    let summary = replay.await.unwrap().expect("replay");
    let last = js(&browser, &status_when("true")).await;
    eprintln!("last: {last}; replay: {summary:?}");
    assert_eq!(js(&browser, "return window.__notReloaded === true").await, json!(true), "the page reloaded");
    assert_eq!(converged["session"].as_str(), Some(summary.session.as_str()));
    let updates: u64 = last["updates"].as_str().unwrap().parse().unwrap();
    assert!(updates >= 8, "{updates} live updates");
    // The overlays are drawn: the density image and the 2σ ellipse / track paths.
    assert!(
        js(&browser, "return document.querySelectorAll('img.l2rsi-density').length").await.as_u64()
            >= Some(1)
    );
    assert_eq!(
        js(&browser, "return document.getElementById('trust-badge').textContent.trim()").await,
        json!("TRUSTED")
    );
    // The replay's own figure: the estimate holds the truth after the first 100 m.
    assert!(summary.within_30m_after_100m.unwrap() >= 0.6, "{summary:?}");

    // The home page lists imports: one started over HTTP shows up in its table, and its map in
    // the map list once the job has succeeded (the page polls; no reload).
    let city = l2rsi::raster::synthetic::city(&l2rsi::raster::synthetic::CityParams {
        width_m: 300.0,
        height_m: 300.0,
        seed: 4,
        ..Default::default()
    });
    let tif = d.join("city.tif");
    l2rsi::raster::geotiff::write(&city, &tif).unwrap();
    browser.goto(&server.url("/#/")).await.unwrap();
    wait_for(
        &browser,
        "return document.querySelectorAll('.home .maps tbody tr').length",
        Duration::from_secs(20),
    )
    .await;
    let form = reqwest::multipart::Form::new()
        .part(
            "import",
            reqwest::multipart::Part::text(r#"{"name": "imported"}"#).mime_str("application/json").unwrap(),
        )
        .part("raster", reqwest::multipart::Part::bytes(std::fs::read(&tif).unwrap()).file_name("city.tif"));
    let r = server.client().post(server.url("/v1/maps")).multipart(form).send().await.unwrap();
    assert_eq!(r.status(), 202);
    let listed = wait_for(
        &browser,
        "const job = [...document.querySelectorAll('.home .jobs tbody tr')].find(r => r.textContent.includes('imported')); \
         const map = [...document.querySelectorAll('.home .maps tbody td.name')].some(td => td.textContent === 'imported'); \
         return job && job.textContent.includes('succeeded') && map && !document.querySelector('.home .imports').hidden \
           ? job.textContent : null;",
        Duration::from_secs(60),
    )
    .await;
    eprintln!("imports table: {listed}");
    assert!(listed.as_str().unwrap().contains("city.tif"), "{listed}");
    screenshot(&browser, "dashboard-imports.png").await;
    eprintln!("browser part: {:.1} s", browser_started.elapsed().as_secs_f64());
    browser.close().await.unwrap();
}
