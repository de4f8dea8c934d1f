//! `l2rsi bench …`: benchmarks that print figures.

use crate::app::Service;
use crate::cli::map::read_raster;
use crate::config::Config;
use anyhow::bail;
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// HNSW build/reload time, query latency and recall@k against exact search.
    Index {
        #[arg(long, default_value_t = 63_000)]
        n: usize,
        #[arg(long, default_value_t = 256)]
        dim: usize,
        #[arg(long, default_value_t = 1000)]
        queries: usize,
        #[arg(long, default_value_t = 30)]
        k: usize,
        #[arg(long, default_value_t = 16)]
        m: usize,
        #[arg(long, default_value_t = 200)]
        ef_construction: usize,
        /// Comma-separated ef values.
        #[arg(long, value_delimiter = ',', default_value = "32,64,128,256")]
        ef: Vec<usize>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Recall@k of HNSW against exact search for each `ef`, on an imported map's descriptors and
    /// the real queries of a simulated drive (their BEVs embedded as the service does).
    IndexRecall {
        /// The imported map.
        #[arg(long)]
        map: String,
        /// The drive (its folder or drive.json) whose queries are searched.
        #[arg(long)]
        drive: PathBuf,
        #[arg(long, default_value_t = 30)]
        k: usize,
        /// Comma-separated ef values.
        #[arg(long, value_delimiter = ',', default_value = "30,48,64,96,128,192,256")]
        ef: Vec<usize>,
    },
    /// Session state read + write per query (`SessionStore::update_session`) on the configured
    /// database (`--database-url`) or the session store `--store` (`redis://…`, `redis+cluster://…`).
    SessionStore {
        /// Updates in all, per concurrency.
        #[arg(long, default_value_t = 640)]
        n: usize,
        /// Serialised state size in bytes (a full STPE window, L = 50 × 30 components, is
        /// about 61 KB of postcard).
        #[arg(long, default_value_t = 61_000)]
        state_bytes: usize,
        /// Sessions updated at once (comma-separated: one run each).
        #[arg(long, value_delimiter = ',', default_value = "1,32")]
        concurrency: Vec<usize>,
        /// Session store URL (default: `sessions.store` of the configuration).
        #[arg(long)]
        store: Option<String>,
    },
    /// Load on `POST /v1/sessions/{id}/queries`: SESSIONS vehicles, each posting one BEV (cut
    /// from RASTER along a northward drive) when its last answer is back (closed loop) or at
    /// --rate-hz (open loop). Without --url the service is started in this process on
    /// 127.0.0.1:0 with the configured database.
    SessionsLoad {
        /// The imported map to drive on.
        #[arg(long)]
        map: String,
        /// The raster the map was imported from (BEVs are cut from it).
        #[arg(long)]
        raster: PathBuf,
        /// EPSG code for a PNG raster.
        #[arg(long)]
        epsg: Option<u32>,
        /// World file for a PNG raster (default: beside it).
        #[arg(long)]
        world_file: Option<PathBuf>,
        /// A running service (e.g. `http://127.0.0.1:8080`); default: one started in this
        /// process on the configured database, without a rate limit, with a key of its own.
        #[arg(long)]
        url: Option<String>,
        /// API key (scope query) for --url.
        #[arg(long, env = "L2RSI_KEY", hide_env_values = true)]
        key: Option<String>,
        #[command(flatten)]
        fleet: crate::bench::load::FleetPlan,
    },
    /// Encoder CPU and wall time per BEV (the process CPU clock, in ns), several models
    /// side by side: each repeat runs every model once, in turn; medians over the repeats.
    Encoder {
        /// A model to compare (repeatable; default: the configured encoder).
        #[arg(long = "model")]
        models: Vec<PathBuf>,
        #[arg(long, default_value_t = 32)]
        batch: usize,
        /// BEVs per model and repeat (submaps of a generated city).
        #[arg(long, default_value_t = 1024)]
        n: usize,
        /// ONNX Runtime intra-op threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// The CPU benchmark figures come from: model, family and model, vector extensions, logical
    /// CPUs (the bench scripts print it first).
    Cpu,
    /// Write a generated city as a uint8 GeoTIFF (for import time and memory measurements).
    SyntheticMap {
        #[arg(long, default_value_t = 10_000.0)]
        width_m: f64,
        #[arg(long, default_value_t = 10_000.0)]
        height_m: f64,
        #[arg(long, default_value_t = 0.5)]
        pixel_m: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn bench_command(command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::Index { n, dim, queries, k, m, ef_construction, ef, seed } => {
            let opts = crate::bench::IndexBenchOptions {
                n,
                dim,
                queries,
                k,
                params: crate::index::HnswParams { m, ef_construction },
                ef,
                seed,
            };
            print!("{}", crate::bench::run_index_bench(&opts)?);
        }
        BenchCommand::SessionStore { .. }
        | BenchCommand::SessionsLoad { .. }
        | BenchCommand::Encoder { .. }
        | BenchCommand::IndexRecall { .. } => {
            bail!("this benchmark runs on the async runtime")
        }
        BenchCommand::Cpu => println!("{}", crate::bench::cpu_summary()),
        BenchCommand::SyntheticMap { width_m, height_m, pixel_m, seed, out } => {
            let p = crate::raster::synthetic::CityParams {
                width_m,
                height_m,
                pixel_m,
                seed,
                ..Default::default()
            };
            let raster = crate::raster::synthetic::city(&p);
            crate::raster::geotiff::write(&raster, &out)?;
            println!(
                "wrote {} ({}×{} px, EPSG:{})",
                out.display(),
                raster.width,
                raster.height,
                raster.crs.epsg()
            );
        }
    }
    Ok(())
}

/// Runs a benchmark: the session-store and load benchmarks on the async runtime, the others on a blocking thread.
pub async fn run(config: &Config, command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::Encoder { models, batch, n, threads, repeats } => {
            let models = if models.is_empty() { vec![config.encoder.model.clone()] } else { models };
            let opts = crate::bench::EncoderBenchOptions {
                dylib: config.onnxruntime.dylib_path.clone(),
                models,
                batch,
                n,
                threads,
                repeats,
            };
            print!("{}", tokio::task::spawn_blocking(move || crate::bench::run_encoder_bench(&opts)).await??);
        }
        BenchCommand::SessionStore { n, state_bytes, concurrency, store } => {
            let store = store.unwrap_or_else(|| config.sessions.store.clone());
            let report = crate::bench::run_session_store_bench(
                &config.database.url,
                &store,
                n,
                state_bytes,
                &concurrency,
            )
            .await?;
            print!("{report}");
        }
        BenchCommand::SessionsLoad { map, raster, epsg, world_file, url, key, fleet } => {
            let raster = read_raster(&raster, epsg, world_file.as_deref())?;
            let (url, key, server) = match url {
                Some(u) => (u, key, None),
                None => {
                    let mut config = config.clone();
                    config.auth.requests_per_s = 0;
                    let service = Service::open(config).await?;
                    service.warm_up().await?;
                    let created = service
                        .create_key(crate::app::keys::CreateKey {
                            name: "bench sessions-load".into(),
                            scopes: vec![crate::auth::Scope::Query],
                        })
                        .await?;
                    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
                    let addr = listener.local_addr()?;
                    let server = tokio::spawn(crate::http::serve(listener, service.clone()));
                    (format!("http://{addr}"), Some(created.secret), Some((server, service, created.key.id)))
                }
            };
            let opts = crate::bench::load::LoadOptions { url, key, map, fleet };
            let report = crate::bench::load::run(&raster, &opts).await;
            if let Some((server, service, key_id)) = server {
                server.abort();
                service.revoke_key(&key_id).await?;
            }
            print!("{}", report?);
        }
        BenchCommand::IndexRecall { map, drive, k, ef } => {
            let service = Service::open(config.clone()).await?;
            let loaded = service.maps.get(&service.store, &service.encoder, &map).await?;
            let (manifest, dir) = crate::drive::DriveManifest::load(&drive)?;
            let (encoder, bev) = (service.encoder.clone(), service.bev_params());
            let report = tokio::task::spawn_blocking(move || {
                crate::bench::run_index_recall(&loaded, &encoder, &bev, &manifest, &dir, k, &ef)
            })
            .await??;
            print!("{report}");
        }
        command => tokio::task::spawn_blocking(move || bench_command(command)).await??,
    }
    Ok(())
}
