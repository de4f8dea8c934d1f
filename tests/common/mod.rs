//! Shared test harness: real databases (a SQLite file, or a fresh PostgreSQL database per
//! test), the real server binary on port 0, and a generated city map.
#![allow(dead_code)]

use l2rsi::config::Config;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A file of the shared data folder (`L2RSI_SHARED_DIR`, set by scripts/test.sh, else the
/// `shared` folder beside the repository), e.g. `shared_data("osm/munchen-2020.osm.pbf")`.
pub fn shared_data(rel: &str) -> PathBuf {
    std::env::var_os("L2RSI_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared"))
        .join("data")
        .join(rel)
}

pub fn ort_dylib() -> PathBuf {
    std::env::var_os("L2RSI_ONNXRUNTIME__DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".deps/python/onnxruntime/capi/libonnxruntime.so.1.31.1"))
}

pub fn baseline_model() -> PathBuf {
    root().join("models/baseline-pyramid-pool-v2.onnx")
}

/// A configuration for tests: everything under `dir`, the given database.
pub fn test_config(dir: &Path, db_url: &str) -> Config {
    let mut c = Config::default();
    c.database.url = db_url.to_string();
    c.database.max_connections = 4;
    // The first connection of a fresh pool must open within this; 2 s (the default) was seen
    // to run out on a loaded 2-core machine (SQLite, a CI run beside a training job).
    c.database.acquire_timeout_ms = 15_000;
    c.onnxruntime.dylib_path = ort_dylib();
    c.encoder.model = baseline_model();
    c.index.cache_dir = dir.join("index");
    c.server.bind = "127.0.0.1:0".into();
    c
}

/// A database for one test; PostgreSQL ones are created fresh and dropped by `cleanup`.
pub struct TestDb {
    pub url: String,
    pg_admin: Option<(String, String)>,
    _dir: Option<tempfile::TempDir>,
}

impl TestDb {
    pub fn sqlite(dir: &Path) -> Self {
        Self { url: format!("sqlite://{}", dir.join("l2rsi.db").display()), pg_admin: None, _dir: None }
    }

    /// A fresh PostgreSQL database, or `None` (with a loud message) when
    /// `L2RSI_TEST_POSTGRES_URL` is unset.
    pub async fn postgres(test: &str) -> Option<Self> {
        let Ok(admin) = std::env::var("L2RSI_TEST_POSTGRES_URL") else {
            assert!(
                std::env::var("L2RSI_TEST_DATA").as_deref() != Ok("require"),
                "L2RSI_TEST_DATA=require but the shared data is missing"
            );
            eprintln!("SKIPPED (PostgreSQL): {test} — set L2RSI_TEST_POSTGRES_URL to run it (.ci/run does)");
            return None;
        };
        use sqlx::Connection;
        let name = format!("l2rsi_test_{}_{}", std::process::id(), rand_suffix());
        let mut conn = sqlx::PgConnection::connect(&admin).await.expect("connect to L2RSI_TEST_POSTGRES_URL");
        sqlx::query(&format!("CREATE DATABASE {name}"))
            .execute(&mut conn)
            .await
            .expect("create test database");
        let base = admin.rsplit_once('/').map(|(b, _)| b.to_string()).unwrap_or(admin.clone());
        Some(Self { url: format!("{base}/{name}"), pg_admin: Some((admin, name)), _dir: None })
    }

    pub async fn cleanup(self) {
        if let Some((admin, name)) = &self.pg_admin {
            use sqlx::Connection;
            if let Ok(mut conn) = sqlx::PgConnection::connect(admin).await {
                let _ = sqlx::query(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
                    .execute(&mut conn)
                    .await;
            }
        }
    }
}

fn rand_suffix() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    format!("{t:x}{}", N.fetch_add(1, Ordering::Relaxed))
}

/// Creates an API key with `l2rsi key create` against the config's database; returns its secret.
pub fn create_key(config_file: &Path, scopes: &str) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_l2rsi"))
        .arg("--config")
        .arg(config_file)
        .args(["key", "create", "--name", "test", "--scope", scopes])
        .env("L2RSI_LOG", "warn")
        .output()
        .expect("run l2rsi key create");
    assert!(out.status.success(), "key create failed: {}", String::from_utf8_lossy(&out.stderr));
    let secret = String::from_utf8(out.stdout).unwrap().trim().to_string();
    assert!(secret.starts_with("l2rsi_"), "{secret}");
    secret
}

/// A client that sends `key` as its bearer token on every request.
pub fn client_with_key(key: &str) -> reqwest::Client {
    client_builder_with_key(key).build().unwrap()
}

pub fn client_builder_with_key(key: &str) -> reqwest::ClientBuilder {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(reqwest::header::AUTHORIZATION, format!("Bearer {key}").parse().unwrap());
    reqwest::Client::builder().default_headers(headers)
}

/// The real `l2rsi serve` process on port 0, killed on drop. It holds an API key with every
/// scope (`client()` sends it).
pub struct Server {
    pub child: Child,
    pub base: String,
    pub key: String,
    pub config_file: PathBuf,
    addr_file: PathBuf,
}

/// Writes `config` into a new TOML file in `dir` (what `l2rsi --config` reads).
pub fn write_config(config: &Config, dir: &Path) -> PathBuf {
    let config_file = dir.join(format!("config-{}.toml", rand_suffix()));
    std::fs::write(&config_file, toml::to_string(config).unwrap()).unwrap();
    config_file
}

impl Server {
    pub fn start(config: &Config, dir: &Path) -> Self {
        let config_file = write_config(config, dir);
        let key = create_key(&config_file, "admin,query,read");
        let mut server = Self::spawn(config_file, key, dir);
        server.wait_listening(Duration::from_secs(120));
        server
    }

    /// Starts `l2rsi serve` with `config_file` and does not wait for it: [`Self::wait_listening`]
    /// does. `key` is what `client()` sends.
    pub fn spawn(config_file: PathBuf, key: String, dir: &Path) -> Self {
        let addr_file = dir.join(format!("addr-{}", rand_suffix()));
        let child = Command::new(env!("CARGO_BIN_EXE_l2rsi"))
            .args([
                "--config",
                config_file.to_str().unwrap(),
                "serve",
                "--addr-file",
                addr_file.to_str().unwrap(),
            ])
            .env("L2RSI_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn l2rsi serve");
        Self { child, base: String::new(), key, config_file, addr_file }
    }

    /// Whether the server has written its address (it listens) yet.
    pub fn listening(&mut self) -> bool {
        if let Ok(addr) = std::fs::read_to_string(&self.addr_file) {
            if !addr.is_empty() {
                self.base = format!("http://{addr}");
                return true;
            }
        }
        false
    }

    /// Waits until the server listens; panics if it exits first or takes longer than `timeout`.
    pub fn wait_listening(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while !self.listening() {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("l2rsi serve exited early: {status}");
            }
            assert!(Instant::now() < deadline, "server did not start in time");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// A client sending this server's all-scope key.
    pub fn client(&self) -> reqwest::Client {
        client_with_key(&self.key)
    }
}

/// GET `url` and its JSON body (panics on a transport error or a body that is not JSON).
pub async fn get_json(client: &reqwest::Client, url: &str) -> serde_json::Value {
    client.get(url).send().await.unwrap().json().await.unwrap()
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs an async test body against SQLite and (when configured) PostgreSQL: the body gets
/// `(database url, dir)`.
#[macro_export]
macro_rules! both_backends {
    ($name:ident, $body:path) => {
        mod $name {
            use super::*;
            $crate::both_backends!(@databases $body);
        }
    };
    // The two database tests; `$store` (if any) is passed between the url and the dir.
    (@databases $body:path $(, $store:expr)?) => {
        #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
        async fn sqlite() {
            let dir = tempfile::tempdir().unwrap();
            let db = common::TestDb::sqlite(dir.path());
            $body(db.url.clone(), $($store,)? dir.path().to_path_buf()).await;
        }
        #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
        async fn postgres() {
            let Some(db) = common::TestDb::postgres(concat!(module_path!(), "::postgres")).await else {
                return;
            };
            let dir = tempfile::tempdir().unwrap();
            $body(db.url.clone(), $($store,)? dir.path().to_path_buf()).await;
            db.cleanup().await;
        }
    };
}

/// Imports `raster` as map `city` through the library's import path; returns the submap count.
pub async fn import_city(config: &Config, raster: &l2rsi::raster::SemanticRaster) -> usize {
    import_city_as(config, raster, false).await
}

/// Imports `raster` as map `city` again, replacing the one there (a new import id).
pub async fn reimport_city(config: &Config, raster: &l2rsi::raster::SemanticRaster) -> usize {
    import_city_as(config, raster, true).await
}

async fn import_city_as(config: &Config, raster: &l2rsi::raster::SemanticRaster, replace: bool) -> usize {
    let service = l2rsi::app::Service::open(config.clone()).await.unwrap();
    let meta = l2rsi::storage::RasterMeta {
        source: "synthetic".into(),
        source_sha256: "0".repeat(64),
        width: raster.width as u64,
        height: raster.height as u64,
        pixel_m: raster.transform.pixel_w,
    };
    let opts = l2rsi::app::import::ImportOptions {
        name: "city".into(),
        replace,
        params: l2rsi::submap::SubmapParams::default(),
        import_id: l2rsi::app::import::new_import_id(),
    };
    let rec = l2rsi::app::import::import_raster(
        &service.store,
        &service.encoder,
        &config.index,
        std::sync::Arc::new(raster.clone()),
        meta,
        &opts,
        std::sync::Arc::new(|_, _| {}),
    )
    .await
    .unwrap();
    rec.submap_count
}

/// `l2rsi --config FILE`, quiet.
pub fn l2rsi_cmd(config_file: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_l2rsi"));
    c.arg("--config").arg(config_file).env("L2RSI_LOG", "warn");
    c
}

/// `l2rsi --config DIR/config.toml`, quiet, that file written from [`test_config`] for `db_url`.
pub fn l2rsi_on(dir: &Path, db_url: &str) -> Command {
    let file = dir.join("config.toml");
    std::fs::write(&file, toml::to_string(&test_config(dir, db_url)).unwrap()).unwrap();
    l2rsi_cmd(&file)
}

/// Runs `c` and fails the test with its stderr unless it succeeds.
pub fn run_ok(mut c: Command) {
    let out = c.output().expect("run l2rsi");
    assert!(out.status.success(), "{:?} failed: {}", c, String::from_utf8_lossy(&out.stderr));
}

/// The OpenStreetMap extract of central Munich, or `None` (loudly) when the shared data folder
/// is not beside the repository.
pub fn munich_osm() -> Option<PathBuf> {
    let osm = shared_data("osm/munchen-2020.osm.pbf");
    if !osm.exists() {
        assert!(
            std::env::var("L2RSI_TEST_DATA").as_deref() != Ok("require"),
            "L2RSI_TEST_DATA=require but {} is missing",
            osm.display()
        );
        eprintln!(
            "SKIPPED: {} is missing (the shared data folder sits beside the repository)",
            osm.display()
        );
        return None;
    }
    Some(osm)
}

/// The Munich world (`sim world`) and a 600 m ray-cast drive through its drive-time version
/// (`sim drive`, seed 11: temporal gap, label noise, ±10° magnetometer, odometry drift), built
/// once per test process under cargo's target tmp folder and shared by every test that needs
/// them: both commands are deterministic, and building the world is the slow part.
pub fn munich_fixture(osm: &Path) -> &'static Path {
    static FIXTURE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir =
            PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("munich-fixture-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let config_file = dir.join("config.toml");
        let config = test_config(&dir, &format!("sqlite://{}", dir.join("unused.db").display()));
        std::fs::write(&config_file, toml::to_string(&config).unwrap()).unwrap();
        let mut c = l2rsi_cmd(&config_file);
        c.args(["sim", "world", "--osm"]).arg(osm).arg("--out-dir").arg(dir.join("world"));
        run_ok(c);
        let mut c = l2rsi_cmd(&config_file);
        c.args(["sim", "drive", "--world"]).arg(dir.join("world/world_drive.json"));
        c.arg("--out-dir").arg(dir.join("drive"));
        c.args(["--length-m", "600", "--seed", "11"]);
        run_ok(c);
        dir
    })
}

/// Writes `config` to `dir/config.toml` and imports the satellite raster of the shared Munich
/// world ([`munich_fixture`]) as map `munich`. Returns the config file and the drive folder.
pub fn munich_map(osm: &Path, config: &Config, dir: &Path) -> (PathBuf, PathBuf) {
    let fixture = munich_fixture(osm);
    let config_file = dir.join("config.toml");
    std::fs::write(&config_file, toml::to_string(config).unwrap()).unwrap();
    let mut c = l2rsi_cmd(&config_file);
    c.args(["map", "import"]).arg(fixture.join("world/satellite.tif")).args(["--name", "munich"]);
    run_ok(c);
    (config_file, fixture.join("drive"))
}

/// A private Redis for one test: one `redis-server` (nothing kept on disk) or a three-node
/// Redis Cluster made with `redis-cli --cluster create`, on free ports, stopped on drop.
/// `None` (loudly) where `redis-server` is missing, unless `L2RSI_TEST_REDIS=require`.
pub struct TestRedis {
    /// `redis://…` or `redis+cluster://…`, for `sessions.store`.
    pub url: String,
    nodes: Vec<Child>,
    ports: Vec<u16>,
    _dir: tempfile::TempDir,
}

fn have_redis(test: &str) -> bool {
    let found = Command::new("redis-server")
        .arg("--version")
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !found {
        assert!(
            std::env::var("L2RSI_TEST_REDIS").as_deref() != Ok("require"),
            "L2RSI_TEST_REDIS=require but redis-server is missing"
        );
        eprintln!("SKIPPED (Redis): {test} — install redis-server (Debian package redis-server) to run it");
    }
    found
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn redis_cli(port: u16, args: &[&str]) -> String {
    let out =
        Command::new("redis-cli").arg("-p").arg(port.to_string()).args(args).output().expect("redis-cli");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Starts `redis-server` on `port` (a cluster node with its bus on `bus_port`) and waits for it to
/// answer. `None` when it exits first: its port (or, for a cluster node, the bus port, which is
/// otherwise `port + 10000` and then may be taken or beyond 65535) was not free after all.
fn try_start_redis_node(dir: &Path, port: u16, bus_port: Option<u16>) -> Option<Child> {
    let node_dir = dir.join(port.to_string());
    std::fs::create_dir_all(&node_dir).unwrap();
    let mut cmd = Command::new("redis-server");
    cmd.current_dir(&node_dir).args([
        "--port",
        &port.to_string(),
        "--bind",
        "127.0.0.1",
        "--save",
        "",
        "--appendonly",
        "no",
        "--logfile",
        "redis.log",
    ]);
    if let Some(bus) = bus_port {
        cmd.args(["--cluster-enabled", "yes", "--cluster-config-file", "nodes.conf"]);
        cmd.args(["--cluster-port", &bus.to_string()]);
    }
    let mut child = cmd.stdout(Stdio::null()).stderr(Stdio::inherit()).spawn().expect("spawn redis-server");
    let deadline = Instant::now() + Duration::from_secs(30);
    let log = || std::fs::read_to_string(node_dir.join("redis.log")).unwrap_or_default();
    loop {
        let answered = redis_cli(port, &["ping"]).trim() == "PONG";
        // Checked after the ping too: a PONG from another test's server on the same port is not ours.
        if child.try_wait().expect("redis-server status").is_some() {
            eprintln!(
                "redis-server on port {port} exited before it answered; retrying elsewhere:\n{}",
                log()
            );
            return None;
        }
        if answered {
            return Some(child);
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("redis-server on port {port} did not answer within 30 s:\n{}", log());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A new node on free ports (a few tries: another process may take a port between
/// `free_port` and the server's bind); returns its port.
fn start_fresh_redis_node(dir: &Path, cluster: bool) -> (u16, Child) {
    for _ in 0..5 {
        let port = free_port();
        let bus = cluster.then(|| std::iter::repeat_with(free_port).find(|&b| b != port).unwrap());
        if let Some(child) = try_start_redis_node(dir, port, bus) {
            return (port, child);
        }
    }
    panic!("redis-server did not start on five pairs of free ports");
}

impl TestRedis {
    pub fn node(test: &str) -> Option<Self> {
        if !have_redis(test) {
            return None;
        }
        let dir = tempfile::tempdir().unwrap();
        let (port, node) = start_fresh_redis_node(dir.path(), false);
        Some(Self {
            url: format!("redis://127.0.0.1:{port}"),
            nodes: vec![node],
            ports: vec![port],
            _dir: dir,
        })
    }

    pub fn cluster(test: &str) -> Option<Self> {
        if !have_redis(test) {
            return None;
        }
        let dir = tempfile::tempdir().unwrap();
        let (ports, nodes): (Vec<u16>, Vec<Child>) =
            (0..3).map(|_| start_fresh_redis_node(dir.path(), true)).unzip();
        let addrs: Vec<String> = ports.iter().map(|p| format!("127.0.0.1:{p}")).collect();
        let status = Command::new("redis-cli")
            .arg("--cluster")
            .arg("create")
            .args(&addrs)
            .args(["--cluster-replicas", "0", "--cluster-yes"])
            .stdout(Stdio::null())
            .status()
            .expect("redis-cli --cluster create");
        assert!(status.success(), "redis-cli --cluster create failed");
        let deadline = Instant::now() + Duration::from_secs(20);
        while !ports.iter().all(|&p| redis_cli(p, &["cluster", "info"]).contains("cluster_state:ok")) {
            assert!(Instant::now() < deadline, "the Redis cluster did not become ready");
            std::thread::sleep(Duration::from_millis(50));
        }
        Some(Self { url: format!("redis+cluster://{}", addrs.join(",")), nodes, ports, _dir: dir })
    }

    /// Kills a single node with SIGKILL (nothing is kept on disk: its data is gone).
    pub fn kill(&mut self) {
        for n in &mut self.nodes {
            let _ = n.kill();
            let _ = n.wait();
        }
    }

    /// Starts a killed single node again on its port, empty.
    pub fn restart(&mut self) {
        assert_eq!(self.ports.len(), 1, "restart is for a single node");
        let node = try_start_redis_node(self._dir.path(), self.ports[0], None);
        self.nodes =
            vec![node.unwrap_or_else(|| panic!("redis-server did not restart on port {}", self.ports[0]))];
    }
}

impl Drop for TestRedis {
    fn drop(&mut self) {
        for n in &mut self.nodes {
            let _ = n.kill();
            let _ = n.wait();
        }
    }
}

/// Runs an async session-store test body against SQLite, PostgreSQL (when configured), one
/// Redis node and a Redis Cluster: the body gets `(database url, session store url, dir)`,
/// the session store url "" meaning "in the database".
#[macro_export]
macro_rules! session_backends {
    ($name:ident, $body:path) => {
        mod $name {
            use super::*;
            $crate::both_backends!(@databases $body, String::new());
            #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn redis() {
                let Some(redis) = common::TestRedis::node(concat!(module_path!(), "::redis")) else { return };
                let dir = tempfile::tempdir().unwrap();
                let db = common::TestDb::sqlite(dir.path());
                $body(db.url.clone(), redis.url.clone(), dir.path().to_path_buf()).await;
            }
            #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn redis_cluster() {
                let Some(redis) = common::TestRedis::cluster(concat!(module_path!(), "::redis_cluster"))
                else {
                    return;
                };
                let dir = tempfile::tempdir().unwrap();
                let db = common::TestDb::sqlite(dir.path());
                $body(db.url.clone(), redis.url.clone(), dir.path().to_path_buf()).await;
            }
        }
    };
}

/// How [`raw_request`] sends a body.
pub enum RawBody {
    None,
    /// These bytes, as they are (the head declares their length).
    Plain(Vec<u8>),
    /// This chunk `n` times, then the chunked-encoding terminator.
    Chunked(Vec<u8>, usize),
}

/// Writes `head` (and then the body, from another thread, until the server stops reading) on a
/// raw connection and returns the status and body of the answer. Unlike an HTTP client, it reads
/// the answer while still writing, so a 413 sent before the body is read is seen, not a reset.
pub fn raw_request(base: &str, head: String, body: RawBody) -> (u16, serde_json::Value) {
    let (status, body, _) = raw_exchange(base, head, body);
    (status, body)
}

/// [`raw_request`], and whether the whole body was written (false when the server stopped
/// reading and closed the connection first).
pub fn raw_exchange(base: &str, head: String, body: RawBody) -> (u16, serde_json::Value, bool) {
    use std::io::{Read, Write};
    let addr = base.trim_start_matches("http://");
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    stream.write_all(head.as_bytes()).unwrap();
    let mut w = stream.try_clone().unwrap();
    let writer = std::thread::spawn(move || match body {
        RawBody::None => true,
        RawBody::Plain(data) => w.write_all(&data).is_ok(),
        RawBody::Chunked(chunk, times) => {
            (0..times).all(|_| w.write_all(&chunk).is_ok()) && w.write_all(b"0\r\n\r\n").is_ok()
        }
    });
    let mut got = Vec::new();
    let mut buf = [0u8; 8192];
    // Read until the headers and the declared body have arrived (or the server closes).
    loop {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if got.is_empty() => panic!("no answer: {e}"),
            Err(_) => break,
        }
        let text = String::from_utf8_lossy(&got);
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let len = head
                .lines()
                .find_map(|l| {
                    l.to_ascii_lowercase().strip_prefix("content-length:").map(|v| v.trim().to_string())
                })
                .and_then(|v| v.parse::<usize>().ok());
            if len.is_some_and(|n| body.len() >= n) {
                break;
            }
        }
    }
    let _ = stream.shutdown(std::net::Shutdown::Both);
    let written = writer.join().unwrap_or(false);
    let text = String::from_utf8_lossy(&got).to_string();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or_else(|| panic!("no HTTP answer: {text:?}"));
    let status: u16 = head.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap();
    (status, serde_json::from_str(body).unwrap_or_else(|_| panic!("not JSON: {body:?}")), written)
}
