//! Two replicas behind HAProxy (the `deploy/haproxy.cfg` that docker-compose.yml mounts) on one
//! PostgreSQL database: 32 vehicles drive through the balancer while one replica is killed
//! with SIGKILL and restarted. Every query is applied exactly once and every answer equals the
//! one an undisturbed run of the same queries gave.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use base64::Engine;
use l2rsi::bev::png::encode_class_png;
use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::raster::SemanticRaster;
use l2rsi::submap::cut_submap;
use serde_json::{json, Value};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const VEHICLES: usize = 32;
const QUERIES: usize = 10;

fn have_haproxy() -> bool {
    let found = Command::new("haproxy").arg("-v").stdout(Stdio::null()).status().is_ok_and(|s| s.success());
    if !found {
        assert!(
            std::env::var("L2RSI_TEST_HAPROXY").as_deref() != Ok("require"),
            "L2RSI_TEST_HAPROXY=require but haproxy is missing"
        );
        eprintln!("SKIPPED (HAProxy): the balancer test — install Debian's haproxy to run it (.ci/run does)");
    }
    found
}

struct Balancer(Child);

impl Drop for Balancer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// HAProxy with the deployment's configuration; only addresses and the check interval differ.
fn start_haproxy(bind: &str, replicas: [&str; 2]) -> Balancer {
    let child = Command::new("haproxy")
        .args(["-db", "-f"])
        .arg(common::root().join("deploy/haproxy.cfg"))
        .env("L2RSI_BALANCER_BIND", bind)
        .env("L2RSI_REPLICA_1", replicas[0])
        .env("L2RSI_REPLICA_2", replicas[1])
        .env("L2RSI_CHECK_INTER", "200ms")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn haproxy");
    Balancer(child)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Query `k` of vehicle `v`: it drives east or north along the grid of submap centres of the
/// city, so that every vehicle has its own place and its queries are reproducible.
fn query(raster: &SemanticRaster, v: usize, k: usize) -> Value {
    let b = raster.bounds();
    let east = v % 2 == 0;
    let start = [
        ((b.min_e + 80.0 + 20.0 * (v % 8) as f64) / 20.0).round() * 20.0,
        ((b.min_n + 80.0 + 60.0 * (v / 8) as f64) / 20.0).round() * 20.0,
    ];
    let p =
        if east { [start[0] + 20.0 * k as f64, start[1]] } else { [start[0], start[1] + 20.0 * k as f64] };
    let yaw = if east { 0.0 } else { std::f64::consts::FRAC_PI_2 };
    let img = cut_submap(raster, p[0], p[1], 60.0, 128).north_up_to_heading_up(yaw);
    let odom = json!({"x": p[0] - start[0], "y": p[1] - start[1], "yaw": yaw});
    json!({"queries": [{"seq": k, "yaw": yaw, "odom": odom,
           "bev_png_base64": base64::engine::general_purpose::STANDARD.encode(encode_class_png(&img))}]})
}

/// What must not depend on which replica answered, or on a retry.
fn essence(r: &Value) -> Value {
    json!({"seq": r["seq"], "refined": r["refined"], "estimate": r["estimate"], "track": r["track"],
           "trusted": r["trusted"], "raw": r["raw"]})
}

/// Posts until it gets an answer, as a client of the API does: a transport error or a 5xx is
/// retried with the same body (the same seq); any 4xx fails the test.
async fn post_until_answered(
    client: &reqwest::Client,
    url: &str,
    body: &Value,
    retries: &AtomicUsize,
) -> Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match client.post(url).json(body).send().await {
            Ok(r) if r.status().is_success() => return r.json().await.unwrap(),
            Ok(r) if r.status().is_client_error() => {
                panic!("{url}: {} {}", r.status(), r.text().await.unwrap_or_default())
            }
            Ok(_) | Err(_) => {
                retries.fetch_add(1, Ordering::SeqCst);
                assert!(Instant::now() < deadline, "{url}: no answer in 60 s");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
}

/// Drives every vehicle's queries through `base`; vehicle `v` posts to `sessions[v]`. Calls
/// `between` (once) when `at` queries in all have been answered.
async fn drive_all(
    client: &reqwest::Client,
    base: &str,
    sessions: &[String],
    queries: &Arc<Vec<Vec<Value>>>,
    retries: &Arc<AtomicUsize>,
    answered: &Arc<AtomicUsize>,
) -> Vec<Vec<Value>> {
    let mut tasks = Vec::new();
    for (v, id) in sessions.iter().enumerate() {
        let (client, queries, retries, answered) =
            (client.clone(), queries.clone(), retries.clone(), answered.clone());
        let url = format!("{base}/v1/sessions/{id}/queries");
        tasks.push(tokio::spawn(async move {
            let mut out = Vec::new();
            for body in &queries[v] {
                let b = post_until_answered(&client, &url, body, &retries).await;
                out.push(essence(&b["results"][0]));
                answered.fetch_add(1, Ordering::SeqCst);
            }
            out
        }));
    }
    let mut all = Vec::new();
    for t in tasks {
        all.push(t.await.unwrap());
    }
    all
}

async fn create_sessions(client: &reqwest::Client, base: &str) -> Vec<String> {
    let mut ids = Vec::new();
    for _ in 0..VEHICLES {
        let r = client
            .post(format!("{base}/v1/sessions"))
            .json(&json!({"map": "city", "refiner": "stpe"}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        ids.push(r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string());
    }
    ids
}

async fn wait_ready(client: &reqwest::Client, url: &str) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !client.get(url).send().await.is_ok_and(|r| r.status() == 200) {
        assert!(Instant::now() < deadline, "{url} not ready");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn replicas_behind_haproxy_survive_a_kill() {
    if !have_haproxy() {
        return;
    }
    let Some(db) = common::TestDb::postgres("replicas_behind_haproxy_survive_a_kill").await else { return };
    let dir = tempfile::tempdir().unwrap();
    let config = common::test_config(dir.path(), &db.url);
    let raster = city(&CityParams { width_m: 800.0, height_m: 800.0, seed: 4, ..Default::default() });
    common::import_city(&config, &raster).await;
    let addrs: Vec<String> = (0..3).map(|_| format!("127.0.0.1:{}", free_port())).collect();
    let replica_config = |i: usize| {
        let mut c = config.clone();
        c.server.bind = addrs[i].clone();
        c
    };
    let a = common::Server::start(&replica_config(0), dir.path());
    let b = common::Server::start(&replica_config(1), dir.path());
    let _haproxy = start_haproxy(&addrs[2], [&addrs[0], &addrs[1]]);
    let base = format!("http://{}", addrs[2]);
    let client = common::client_with_key(&a.key);
    wait_ready(&client, &format!("{base}/readyz")).await;

    let queries: Arc<Vec<Vec<Value>>> =
        Arc::new((0..VEHICLES).map(|v| (0..QUERIES).map(|k| query(&raster, v, k)).collect()).collect());
    // The undisturbed run.
    let (retries, answered) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let calm = create_sessions(&client, &base).await;
    let reference = drive_all(&client, &base, &calm, &queries, &retries, &answered).await;
    assert_eq!(retries.load(Ordering::SeqCst), 0, "no failures without a kill");

    // The same queries on new sessions; replica 1 is killed a third of the way and restarted.
    let stormy = create_sessions(&client, &base).await;
    let answered = Arc::new(AtomicUsize::new(0));
    let run = {
        let (client, base, stormy, queries, retries, answered) = (
            client.clone(),
            base.clone(),
            stormy.clone(),
            queries.clone(),
            retries.clone(),
            answered.clone(),
        );
        tokio::spawn(async move { drive_all(&client, &base, &stormy, &queries, &retries, &answered).await })
    };
    let total = VEHICLES * QUERIES;
    while answered.load(Ordering::SeqCst) < total / 3 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let mut a = a;
    a.child.kill().unwrap(); // SIGKILL: no shutdown, in-flight requests cut
    a.child.wait().unwrap();
    let killed_at = answered.load(Ordering::SeqCst);
    while answered.load(Ordering::SeqCst) < (2 * total / 3).max(killed_at + 1) && !run.is_finished() {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let a = common::Server::start(&replica_config(0), dir.path());
    let disturbed = run.await.unwrap();
    eprintln!(
        "balancer: {total} queries, replica 1 killed after {killed_at}, {} retried posts",
        retries.load(Ordering::SeqCst)
    );
    assert_eq!(disturbed, reference, "every answer as in the undisturbed run");

    // Exactly once: each session applied each query once, whichever replica is asked.
    for id in &stormy {
        for server in [&a, &b] {
            let info = common::get_json(&client, &server.url(&format!("/v1/sessions/{id}?track=true"))).await;
            assert_eq!(info["query_count"], QUERIES, "{info}");
            assert_eq!(info["track"].as_array().unwrap().len(), QUERIES);
        }
    }
    // The dashboard's session list is the same from both replicas.
    let list = "/v1/maps/city/sessions?limit=100";
    let (la, lb) =
        (common::get_json(&client, &a.url(list)).await, common::get_json(&client, &b.url(list)).await);
    assert_eq!(la, lb);
    assert_eq!(la["sessions"].as_array().map(Vec::len), Some(2 * VEHICLES), "{la}");
    drop((a, b));
    db.cleanup().await;
}
