//! Settings: `config.toml` defaults, overridden by `L2RSI_<SECTION>__<KEY>` environment
//! variables, then by CLI flags (applied by the caller).

use figment::providers::{Env, Format, Serialized, Toml};
use figment::Figment;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub server: ServerConfig,
    pub database: DatabaseConfig,
    pub onnxruntime: OrtConfig,
    pub encoder: EncoderConfig,
    pub index: IndexConfig,
    pub submaps: SubmapConfig,
    pub localize: LocalizeConfig,
    pub sessions: SessionConfig,
    pub import: ImportConfig,
    pub lidar: LidarConfig,
    pub auth: AuthConfig,
    pub log: LogConfig,
}

/// API keys and the per-key request rate.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// Require `Authorization: Bearer <key>` on every route but /livez, /readyz, /metrics.
    pub enabled: bool,
    /// Sustained requests per second per key (token bucket); 0 = unlimited.
    pub requests_per_s: u32,
    /// Requests a key may send at once above the sustained rate.
    pub burst: u32,
    /// How long a server may answer from memory for a key it has checked, in seconds (0: read
    /// the key on every request). A change to any key, committed by any process, empties every
    /// replica's cache when PostgreSQL notifies it (SQLite: within 250 ms, when the server next
    /// reads the change counter); this bound only matters should a notification be lost
    /// without the connection failing.
    pub key_cache_s: u64,
}

impl Default for AuthConfig {
    fn default() -> Self {
        Self { enabled: true, requests_per_s: 200, burst: 400, key_cache_s: 5 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    pub max_points: usize,
    pub label_field: String,
    pub min_z: f32,
    pub max_z: f32,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self { max_points: 2_000_000, label_field: "label".into(), min_z: -10.0, max_z: 30.0 }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SessionConfig {
    pub idle_timeout_s: u64,
    pub max_batch: usize,
    /// Where session state lives: "" in `database.url`; `redis://host:port[/db]` on one Redis
    /// node, `redis+cluster://host:port,host:port,…` on a Redis Cluster (the rate limit is then
    /// shared by every replica through the same Redis).
    pub store: String,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self { idle_timeout_s: 3600, max_batch: 64, store: String::new() }
    }
}

impl SessionConfig {
    /// Answers a Redis session keeps for replays: four batches (a client re-sends its last one).
    pub fn answers_kept(&self) -> u64 {
        4 * self.max_batch.max(1) as u64
    }
}

/// Map imports over HTTP (`POST /v1/maps`, admin).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ImportConfig {
    /// Largest uploaded raster in bytes; it is streamed to `spool_dir`, never held in memory.
    pub max_upload_bytes: u64,
    /// Largest raster in pixels (width × height, read from the file's header before decoding;
    /// decoding holds one byte per pixel). 2 Gi: a whole small country at 0.5 m/px.
    pub max_raster_pixels: u64,
    /// Longest upload in seconds (instead of `server.request_timeout_s`).
    pub upload_timeout_s: u64,
    /// Folder for uploads while their job runs; "" = the system's temporary folder.
    pub spool_dir: PathBuf,
    /// Imports that run at once on this server; further jobs wait in state `queued`.
    pub max_running: usize,
    /// An active job whose server wrote no heartbeat for this many seconds is ended
    /// (`import_interrupted`): its server stopped. Heartbeats are written 4× as often.
    pub heartbeat_timeout_s: u64,
}

impl Default for ImportConfig {
    fn default() -> Self {
        Self {
            max_upload_bytes: 4 << 30,
            max_raster_pixels: 2 << 30,
            upload_timeout_s: 600,
            spool_dir: PathBuf::new(),
            max_running: 1,
            heartbeat_timeout_s: 30,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    pub bind: String,
    pub max_body_bytes: usize,
    pub max_image_px: usize,
    /// Sum of the declared pixels of every BEV image in one request (checked before decoding).
    pub max_request_pixels: u64,
    /// Most multipart parts in one request.
    pub max_parts: usize,
    pub shutdown_grace_s: u64,
    /// A request not answered within this many seconds gets 503 `request_timeout`.
    pub request_timeout_s: u64,
    /// A connection whose request headers are not complete within this many seconds is closed.
    pub header_read_timeout_s: u64,
    /// A connection that moves no byte for this many seconds is closed.
    pub idle_timeout_s: u64,
    /// Open connections at most; further ones are closed at once.
    pub max_connections: usize,
    /// Threads running CPU-bound request work (decoding, BEV, encoder, search, refinement);
    /// 0 = one per CPU core.
    pub compute_workers: usize,
    /// Jobs that may wait for a compute worker; beyond that requests get 503 `overloaded`.
    pub compute_queue: usize,
    /// Worker threads of `l2rsi serve`'s async runtime (connections, HTTP, database I/O);
    /// 0 = half the CPU cores, at least one. See [`ServerConfig::async_worker_threads`].
    pub async_workers: usize,
    /// `/readyz` answers 503 when the database does not answer within this many milliseconds.
    pub readiness_timeout_ms: u64,
    /// Request bodies held in memory at once, in bytes (by their declared length; a chunked body
    /// counts as `max_body_bytes`); beyond it requests get 503 `overloaded`.
    pub max_inflight_body_bytes: u64,
    /// Origins allowed to call the API from a browser (CORS), e.g. `https://dash.example.com`;
    /// `*` allows any; empty (default): CORS off.
    pub cors_allowed_origins: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct DatabaseConfig {
    pub url: String,
    pub max_connections: u32,
    /// Longest wait for a pooled connection (milliseconds) before 503 `storage_unavailable`.
    pub acquire_timeout_ms: u64,
    /// How long start-up waits for a PostgreSQL database that is not reachable yet (refused or
    /// timed-out connections, "the database system is starting up"), retrying with back-off,
    /// before it fails (milliseconds; 0: after the first try). Each try waits up to
    /// `acquire_timeout_ms`. A wrong URL, password or database name fails at once whatever this
    /// says; SQLite never waits.
    pub startup_timeout_ms: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct OrtConfig {
    pub dylib_path: PathBuf,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    pub model: PathBuf,
    pub threads: usize,
    pub batch_size: usize,
    /// ONNX Runtime's intra-op threads spin while waiting for work (`session.intra_op.allow_spinning`).
    pub spin_wait: bool,
    /// How long the encoder worker waits for more requests' BEVs before it runs a batch (µs); it
    /// always takes those already queued. 0 (the default): no wait.
    pub max_wait_us: u64,
    /// Requests that may wait for the encoder worker; beyond that 503 `overloaded`.
    pub queue: usize,
}

pub use l2rsi_core::index::SearchKind;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct IndexConfig {
    pub cache_dir: PathBuf,
    pub search: SearchKind,
    pub m: usize,
    pub ef_construction: usize,
    pub ef_search: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SubmapConfig {
    pub submap_m: f64,
    pub stride_m: f64,
    pub road_core_m: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LocalizeConfig {
    pub default_top_n: usize,
    pub max_top_n: usize,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    pub format: LogFormat,
    pub level: String,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8080".into(),
            max_body_bytes: 64 << 20,
            max_image_px: 2048,
            max_request_pixels: 16 << 20,
            max_parts: 200,
            shutdown_grace_s: 10,
            request_timeout_s: 30,
            header_read_timeout_s: 10,
            idle_timeout_s: 60,
            max_connections: 4096,
            compute_workers: 0,
            compute_queue: 64,
            async_workers: 0,
            readiness_timeout_ms: 1000,
            max_inflight_body_bytes: 1 << 30,
            cors_allowed_origins: Vec::new(),
        }
    }
}

impl ServerConfig {
    /// The async runtime's worker threads on a machine of `cores` CPU cores: `async_workers`, or
    /// when 0 half the cores, at least one. The CPU-heavy work of a request runs on the compute
    /// pool and the encoder's thread, so the async workers mostly wait; each one that parks and
    /// is woken again for the next step of a request costs a context switch, and tokio's default
    /// of one per core made a KITTI query cost ≈ 9 more of them (`reports/throughput.md`).
    pub fn async_worker_threads(&self, cores: usize) -> usize {
        if self.async_workers > 0 {
            self.async_workers
        } else {
            (cores / 2).max(1)
        }
    }
}

impl Default for DatabaseConfig {
    fn default() -> Self {
        Self {
            url: "sqlite://var/l2rsi.db".into(),
            max_connections: 8,
            acquire_timeout_ms: 2000,
            startup_timeout_ms: 30_000,
        }
    }
}
impl Default for OrtConfig {
    fn default() -> Self {
        Self { dylib_path: ".deps/python/onnxruntime/capi/libonnxruntime.so.1.31.1".into() }
    }
}
impl Default for EncoderConfig {
    fn default() -> Self {
        Self {
            model: "models/l2rsi-cnn-v4-small-int8.onnx".into(),
            threads: 1,
            batch_size: 32,
            spin_wait: false,
            max_wait_us: 0,
            queue: 256,
        }
    }
}
impl Default for IndexConfig {
    fn default() -> Self {
        Self {
            cache_dir: "var/index".into(),
            search: SearchKind::Hnsw,
            m: 16,
            ef_construction: 200,
            ef_search: 128,
        }
    }
}
impl Default for SubmapConfig {
    fn default() -> Self {
        Self { submap_m: 60.0, stride_m: 20.0, road_core_m: 30.0 }
    }
}
impl Default for LocalizeConfig {
    fn default() -> Self {
        Self { default_top_n: 10, max_top_n: 200 }
    }
}
impl Default for LogConfig {
    fn default() -> Self {
        Self { format: LogFormat::Text, level: "info,hnsw_rs=warn".into() }
    }
}

impl Config {
    /// Defaults ← `file` (if it exists, or required when `explicit`) ← `L2RSI_…` environment.
    pub fn load(file: &Path, explicit: bool) -> Result<Self, Box<figment::Error>> {
        if explicit && !file.is_file() {
            return Err(Box::new(figment::Error::from(format!("config file {} not found", file.display()))));
        }
        Figment::from(Serialized::defaults(Config::default()))
            .merge(Toml::file(file))
            // Only SECTION__KEY variables are settings; other L2RSI_* variables (test knobs) are not.
            .merge(Env::prefixed("L2RSI_").filter(|k| k.as_str().contains("__")).split("__"))
            .extract()
            .map_err(Box::new)
    }

    pub fn submap_params(&self) -> l2rsi_core::submap::SubmapParams {
        l2rsi_core::submap::SubmapParams {
            submap_m: self.submaps.submap_m,
            stride_m: self.submaps.stride_m,
            road_core_m: self.submaps.road_core_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_toml_equals_defaults() {
        // config.toml documents every setting with its default: the two must not drift.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config.toml");
        let from_file: Config = Figment::from(Serialized::defaults(Config::default()))
            .merge(Toml::file(&path))
            .extract()
            .unwrap();
        assert_eq!(from_file, Config::default());
        let text = std::fs::read_to_string(&path).unwrap();
        let raw: toml::Value = toml::from_str(&text).unwrap();
        let defaults = toml::Value::try_from(Config::default()).unwrap();
        assert_eq!(raw, defaults, "config.toml must list every setting");
    }

    #[test]
    fn async_workers_default_to_half_the_cores() {
        let auto = ServerConfig::default();
        assert_eq!([1, 2, 4, 16].map(|cores| auto.async_worker_threads(cores)), [1, 1, 2, 8]);
        let three = ServerConfig { async_workers: 3, ..ServerConfig::default() };
        assert_eq!(three.async_worker_threads(2), 3);
    }

    #[test]
    fn unknown_keys_are_refused() {
        let r: Result<Config, _> = Figment::from(Serialized::defaults(Config::default()))
            .merge(Toml::string("[server]\nbnd = 1"))
            .extract();
        assert!(r.is_err());
    }
}
