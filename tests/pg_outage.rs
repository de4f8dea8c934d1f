//! A PostgreSQL outage: the service answers 503 quickly while the database is down (every
//! request within ~2.5 s, `/readyz` within ~1.5 s, `/livez` at once) and recovers by itself when
//! it is back, continuing the session exactly where it was.
//!
//! The test runs its own PostgreSQL instance (initdb into a temporary folder, on a free port),
//! so stopping it disturbs no other test. It needs PostgreSQL's server binaries
//! (`/usr/lib/postgresql/*/bin`): without them it skips loudly, unless `L2RSI_TEST_POSTGRES_URL`
//! is set (as in CI), where it fails.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

mod common;

use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

struct PrivatePostgres {
    bin: PathBuf,
    data: PathBuf,
    port: u16,
    as_postgres_user: bool,
    _dir: tempfile::TempDir,
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

fn postgres_bin() -> Option<PathBuf> {
    let mut dirs: Vec<PathBuf> =
        std::fs::read_dir("/usr/lib/postgresql").ok()?.flatten().map(|e| e.path().join("bin")).collect();
    dirs.sort();
    dirs.into_iter().rev().find(|d| d.join("pg_ctl").exists() && d.join("initdb").exists())
}

impl PrivatePostgres {
    fn start() -> Option<Self> {
        let Some(bin) = postgres_bin() else {
            assert!(
                std::env::var_os("L2RSI_TEST_POSTGRES_URL").is_none(),
                "PostgreSQL server binaries are missing but L2RSI_TEST_POSTGRES_URL is set"
            );
            eprintln!("SKIPPED (PostgreSQL outage): no /usr/lib/postgresql/*/bin/pg_ctl");
            return None;
        };
        let dir = tempfile::Builder::new().prefix("l2rsi-pg-").tempdir_in("/tmp").unwrap();
        let as_postgres_user = is_root();
        if as_postgres_user {
            // initdb refuses to run as root: the instance belongs to the `postgres` user.
            let ok = Command::new("chown").args(["-R", "postgres:"]).arg(dir.path()).status().unwrap();
            assert!(ok.success(), "chown of the test database folder");
        }
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let pg = Self { bin, data: dir.path().join("data"), port, as_postgres_user, _dir: dir };
        let data = pg.data.to_str().unwrap().to_string();
        pg.run("initdb", &["-D", &data, "-A", "trust", "-U", "postgres", "--no-sync"]);
        pg.ctl_start();
        Some(pg)
    }

    fn run(&self, tool: &str, args: &[&str]) {
        let exe = self.bin.join(tool);
        let mut c = if self.as_postgres_user {
            let mut c = Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(&exe);
            c
        } else {
            Command::new(&exe)
        };
        let out = c.args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{tool} {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn ctl_start(&self) {
        let data = self.data.to_str().unwrap();
        let log = format!("{data}/../server.log");
        // fsync=off is safe here (the machine does not crash, the OS keeps what was written);
        // synchronous_commit must stay on: with it off, a commit answers before its WAL leaves
        // PostgreSQL's buffers, and the immediate stop of the outage then loses the session
        // the test just wrote (it did, once, in CI).
        let opts = format!(
            "-p {} -k {} -c listen_addresses=127.0.0.1 -c fsync=off",
            self.port,
            self.data.parent().unwrap().display()
        );
        self.run("pg_ctl", &["-D", data, "-o", &opts, "-l", &log, "-w", "-t", "60", "start"]);
    }

    fn ctl_stop(&self) {
        self.run("pg_ctl", &["-D", self.data.to_str().unwrap(), "-m", "immediate", "-w", "stop"]);
    }

    fn url(&self) -> String {
        format!("postgres://postgres@127.0.0.1:{}/postgres", self.port)
    }
}

impl Drop for PrivatePostgres {
    fn drop(&mut self) {
        let exe = self.bin.join("pg_ctl");
        let data = self.data.to_str().unwrap_or_default().to_string();
        let mut c = if self.as_postgres_user {
            let mut c = Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(exe);
            c
        } else {
            Command::new(exe)
        };
        let _ = c.args(["-D", &data, "-m", "immediate", "stop"]).output();
    }
}

async fn timed(req: reqwest::RequestBuilder) -> (u16, Value, Duration) {
    let t = Instant::now();
    let r = req.timeout(Duration::from_secs(20)).send().await.unwrap();
    let status = r.status().as_u16();
    let body = r.json().await.unwrap_or(Value::Null);
    (status, body, t.elapsed())
}

fn query(seq: u64) -> Value {
    let mut img = l2rsi::bev::SemanticImage::empty(128, 128);
    for i in 0..128 {
        img.set(i, 60, 1);
    }
    let png = l2rsi::bev::png::encode_class_png(&img);
    let b64 = base64::Engine::encode(&base64::engine::general_purpose::STANDARD, png);
    json!({"seq": seq, "yaw": 0.0, "odom": {"x": seq as f64 * 5.0, "y": 0.0, "yaw": 0.0}, "bev_png_base64": b64})
}

/// The tests' config on `pg` (rate limit off) with a `side_m` square synthetic city imported as
/// map `city`.
async fn config_with_city(
    pg: &PrivatePostgres,
    dir: &std::path::Path,
    side_m: f64,
    seed: u64,
) -> l2rsi::config::Config {
    let mut config = common::test_config(dir, &pg.url());
    config.auth.requests_per_s = 0;
    let raster = l2rsi::raster::synthetic::city(&l2rsi::raster::synthetic::CityParams {
        width_m: side_m,
        height_m: side_m,
        pixel_m: 0.5,
        seed,
        ..Default::default()
    });
    common::import_city(&config, &raster).await;
    config
}

/// Opens a session on map `city` and posts its query 0 (both must succeed); returns the
/// session's queries URL and the answer.
async fn session_with_first_query(server: &common::Server) -> (String, Value) {
    let client = server.client();
    let (s, b, _) = timed(client.post(server.url("/v1/sessions")).json(&json!({"map": "city"}))).await;
    assert_eq!(s, 201, "{b}");
    let queries = server.url(&format!("/v1/sessions/{}/queries", b["id"].as_str().unwrap()));
    let (s, b, _) = timed(client.post(&queries).json(&json!({"queries": [query(0)]}))).await;
    assert_eq!(s, 200, "{b}");
    (queries, b)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_outage_answers_503_quickly_and_recovers() {
    let Some(pg) = PrivatePostgres::start() else { return };
    let dir = tempfile::tempdir().unwrap();
    let mut config = config_with_city(&pg, dir.path(), 400.0, 5).await;
    // The outage is answered within the production default's wait for a connection, not the
    // tests' longer one.
    config.database.acquire_timeout_ms = l2rsi::config::DatabaseConfig::default().acquire_timeout_ms;
    let server = common::Server::start(&config, dir.path());
    let client = server.client();
    let (queries, _) = session_with_first_query(&server).await;

    pg.ctl_stop();
    let outage = Instant::now();
    let mut worst = [Duration::ZERO; 4];
    while outage.elapsed() < Duration::from_secs(5) {
        let (s, b, t) = timed(client.get(server.url("/readyz"))).await;
        assert_eq!((s, b["error"]["code"].as_str()), (503, Some("storage_unavailable")), "{b}");
        worst[0] = worst[0].max(t);
        let (s, b, t) = timed(client.post(&queries).json(&json!({"queries": [query(1)]}))).await;
        assert_eq!((s, b["error"]["code"].as_str()), (503, Some("storage_unavailable")), "{b}");
        worst[1] = worst[1].max(t);
        let (s, _, t) = timed(client.get(server.url("/v1/maps"))).await;
        assert_eq!(s, 503);
        worst[2] = worst[2].max(t);
        let (s, _, t) = timed(client.get(server.url("/livez"))).await;
        assert_eq!(s, 200);
        worst[3] = worst[3].max(t);
    }
    eprintln!(
        "during the outage (worst): /readyz {:?}, session query {:?}, /v1/maps {:?}, /livez {:?}",
        worst[0], worst[1], worst[2], worst[3]
    );
    assert!(worst[0] <= Duration::from_millis(1500), "/readyz took {:?}", worst[0]);
    assert!(worst[1] <= Duration::from_millis(2500), "a session query took {:?}", worst[1]);
    assert!(worst[2] <= Duration::from_millis(2500), "/v1/maps took {:?}", worst[2]);
    assert!(worst[3] <= Duration::from_millis(500), "/livez took {:?}", worst[3]);

    pg.ctl_start();
    let back = Instant::now();
    loop {
        let (s, _, _) = timed(client.get(server.url("/readyz"))).await;
        if s == 200 {
            break;
        }
        assert!(back.elapsed() < Duration::from_secs(15), "the service did not recover");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    eprintln!("ready again {:?} after PostgreSQL was back", back.elapsed());
    // The session continues where it was: the failed posts applied nothing.
    let (s, b, _) = timed(client.post(&queries).json(&json!({"queries": [query(1)]}))).await;
    assert_eq!(s, 200, "{b}");
    assert_eq!(b["results"][0]["seq"], 1);
    assert_eq!(b["results"][0]["replayed"], false);
}

/// A replica started while its database is down (a restart, or compose and Kubernetes starting
/// both at once) waits for it for `database.startup_timeout_ms`, then serves as if it had been up;
/// past that wait it exits non-zero with the database's error instead of hanging.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_started_before_its_database_waits_for_it() {
    let Some(pg) = PrivatePostgres::start() else { return };
    let dir = tempfile::tempdir().unwrap();
    let mut config = config_with_city(&pg, dir.path(), 300.0, 6).await;
    let waits_briefly = {
        let mut c = config.clone();
        // Each try waits up to acquire_timeout_ms (sqlx retries a refused connection within it).
        c.database.acquire_timeout_ms = 1000;
        c.database.startup_timeout_ms = 3000;
        common::write_config(&c, dir.path())
    };
    config.database.startup_timeout_ms = 60_000;
    let config_file = common::write_config(&config, dir.path());
    let key = common::create_key(&config_file, "admin,query,read");
    pg.ctl_stop();

    // Past its wait, a start fails with the database's error.
    let started = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(&waits_briefly)
        .args(["serve", "--bind", "127.0.0.1:0"])
        .env("L2RSI_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "serve started without its database: {stderr}");
    assert!(stderr.contains("not reachable yet"), "no retry was logged: {stderr}");
    assert!(stderr.contains("database error"), "{stderr}");
    let gave_up = started.elapsed();
    assert!(gave_up >= Duration::from_secs(3), "gave up after {gave_up:?}, before its 3 s wait");
    assert!(gave_up < Duration::from_secs(20), "gave up only after {gave_up:?}");

    // Within it, the server waits without listening, and serves once the database is back.
    let mut server = common::Server::spawn(config_file, key, dir.path());
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(server.child.try_wait().unwrap().is_none(), "serve exited while it should wait");
    assert!(!server.listening(), "serve listened before it had its database");
    pg.ctl_start();
    let back = Instant::now();
    server.wait_listening(Duration::from_secs(60));
    eprintln!("listening {:?} after PostgreSQL was back", back.elapsed());
    let (_, b) = session_with_first_query(&server).await;
    assert_eq!(b["results"][0]["seq"], 0);
}
