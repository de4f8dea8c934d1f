//! The `l2rsi` command line: serve, maps, migrations, OpenAPI, simulator.

pub mod eval;
#[cfg(feature = "sim")]
pub mod sim;

use crate::app::import::{import_raster, ImportOptions};
use crate::app::Service;
use crate::config::{Config, LogFormat};
use crate::storage::RasterMeta;
use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, Parser)]
#[command(name = "l2rsi", version, about = "LiDAR place recognition against remote-sensing semantic maps")]
pub struct Cli {
    /// Configuration file (defaults: ./config.toml if present, else built-in defaults).
    #[arg(long, global = true, env = "L2RSI_CONFIG")]
    pub config: Option<PathBuf>,
    /// Database URL (overrides database.url).
    #[arg(long, global = true)]
    pub database_url: Option<String>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service.
    Serve {
        /// Address to listen on (overrides server.bind); port 0 picks a free port.
        #[arg(long)]
        bind: Option<String>,
        /// Write the bound address to this file once listening (for scripts and tests).
        #[arg(long)]
        addr_file: Option<PathBuf>,
    },
    /// Manage maps.
    Map {
        #[command(subcommand)]
        command: MapCommand,
    },
    /// Apply database migrations and exit.
    Migrate,
    /// Print the OpenAPI 3.1 document (YAML).
    Openapi,
    /// Query BEVs for trying the API.
    Bev {
        #[command(subcommand)]
        command: BevCommand,
    },
    /// Point-cloud files: convert between the formats the API accepts.
    Cloud {
        #[command(subcommand)]
        command: CloudCommand,
    },
    /// Benchmarks that print figures.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Evaluate a simulated drive against an imported map (SPEC §6): recall, timings, noise table.
    Eval(crate::cli::eval::EvalArgs),
    /// Training data for the encoder (see training/README.md).
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// API keys (stored as hashes; a secret is shown once).
    Key {
        #[command(subcommand)]
        command: KeyCommand,
    },
    /// Replay a simulated drive through the HTTP API as a vehicle (for demos and the dashboard).
    Replay(crate::replay::ReplayArgs),
    /// World and drive simulation from OpenStreetMap.
    #[cfg(feature = "sim")]
    Sim {
        #[command(subcommand)]
        command: Box<crate::cli::sim::SimCommand>,
    },
}

#[derive(Debug, Subcommand)]
pub enum MapCommand {
    /// Import a semantic raster: a uint8 GeoTIFF, or a PNG with an ESRI world file and --epsg.
    Import {
        /// The raster (.tif/.tiff or .png).
        file: PathBuf,
        /// Map name (unique).
        #[arg(long)]
        name: String,
        /// EPSG code of a PNG's CRS (UTM: 326zz / 327zz).
        #[arg(long)]
        epsg: Option<u32>,
        /// World file of a PNG (default: the PNG's path with extension .pgw).
        #[arg(long)]
        world_file: Option<PathBuf>,
        /// Replace an existing map of the same name (atomically).
        #[arg(long)]
        replace: bool,
        /// Import only the part of the raster inside `min_e,min_n,max_e,max_n` (map CRS, metres):
        /// e.g. the S/M/L/G databases of the benchmark from one raster.
        #[arg(long, allow_hyphen_values = true)]
        crop_utm: Option<String>,
    },
    /// List the imported maps.
    List {
        /// Print the maps as JSON (as `GET /v1/maps` answers).
        #[arg(long)]
        json: bool,
    },
    /// Delete a map and its submaps.
    Delete { name: String },
}

#[derive(Debug, Subcommand)]
pub enum KeyCommand {
    /// Create a key and print its secret (shown only now).
    Create {
        /// Who or what uses it, e.g. `fleet-backend-eu`.
        #[arg(long)]
        name: String,
        /// Scopes: admin, query, read (repeat or comma-separate).
        #[arg(long = "scope", required = true, value_delimiter = ',')]
        scopes: Vec<String>,
        /// Print `{"key": …, "secret": …}` instead of the secret alone.
        #[arg(long)]
        json: bool,
    },
    /// List keys (never their secrets).
    List {
        /// Print the keys as JSON (as `GET /v1/keys` answers).
        #[arg(long)]
        json: bool,
    },
    /// Revoke a key by id; it is refused at once by every server on this database.
    Revoke { id: String },
}

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Export LiDAR BEVs of drives and the satellite submaps around them as flat uint8 arrays
    /// (queries.u8/json, map.u8/json) for `training/train.py`.
    Export {
        /// The map raster (satellite.tif of `sim world`).
        #[arg(long)]
        raster: PathBuf,
        /// Training drive folders (repeatable).
        #[arg(long = "train", required = true)]
        train: Vec<PathBuf>,
        /// Validation drive folders (repeatable).
        #[arg(long = "val")]
        val: Vec<PathBuf>,
        /// Drives to stay away from (the test drive): no query or map submap within
        /// --exclude-radius-m of any of their queries is exported.
        #[arg(long = "exclude-near")]
        exclude_near: Vec<PathBuf>,
        #[arg(long, default_value_t = 200.0)]
        exclude_radius_m: f64,
        /// Map submaps inside `min_e,min_n,max_e,max_n`; default: the drives' extent ± --margin-m.
        #[arg(long, allow_hyphen_values = true)]
        bbox_utm: Option<String>,
        #[arg(long, default_value_t = 100.0)]
        margin_m: f64,
        /// Without --bbox-utm: only map submaps within this distance of a query (0 = the whole
        /// box of the drives ± --margin-m).
        #[arg(long, default_value_t = 300.0)]
        band_m: f64,
        #[arg(long, default_value_t = 128)]
        px: usize,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
pub enum BevCommand {
    /// Cut a heading-up BEV (class-index PNG) out of a map raster, as a vehicle with the given
    /// heading would see it there; prints the ground truth as JSON.
    Cut {
        /// The raster (.tif/.tiff or .png).
        raster: PathBuf,
        /// EPSG code of a PNG's CRS.
        #[arg(long)]
        epsg: Option<u32>,
        /// World file of a PNG.
        #[arg(long)]
        world_file: Option<PathBuf>,
        /// Centre `E,N` in the raster's CRS; default: a random road submap plus up to 10 m offset.
        #[arg(long, allow_hyphen_values = true)]
        at: Option<String>,
        /// ENU yaw in radians (0 = east, counter-clockwise); default: random.
        #[arg(long, allow_hyphen_values = true)]
        yaw: Option<f64>,
        /// Seed for the random choices.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output size in pixels.
        #[arg(long, default_value_t = 128)]
        px: usize,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
pub enum CloudCommand {
    /// Convert a labelled point cloud (SemanticKITTI .bin + .label, PCD, PLY) into another of
    /// these formats, told by the output's extension (.pcd binary with a `label` field, .ply
    /// binary with a `label` property, .bin + .label beside it). Points keep their labels.
    Convert {
        /// The input cloud (.bin, .pcd or .ply).
        input: PathBuf,
        /// The SemanticKITTI .label file of a .bin input (default: beside it, same stem).
        #[arg(long)]
        labels: Option<PathBuf>,
        /// The output file (.pcd, .ply or .bin).
        #[arg(long)]
        out: PathBuf,
    },
}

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
        #[arg(long, default_value = "32,64,128,256")]
        ef: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Session state read + write per query (the locked update transaction) on the configured
    /// database (`--database-url`).
    SessionStore {
        #[arg(long, default_value_t = 500)]
        n: usize,
        /// Serialised state size in bytes (STPE at L = 50 is about 68 KB of JSON).
        #[arg(long, default_value_t = 68_000)]
        state_bytes: usize,
    },
    /// Closed-loop load on `POST /v1/sessions/{id}/queries`: SESSIONS vehicles, each posting one
    /// BEV at a time (cut from RASTER along a northward drive). Without --url the service is
    /// started in this process on 127.0.0.1:0 with the configured database.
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
        #[arg(long, default_value_t = 32)]
        sessions: usize,
        /// Timed queries per session.
        #[arg(long, default_value_t = 25)]
        queries: usize,
        #[arg(long, default_value = "stpe")]
        refiner: String,
        #[arg(long, default_value_t = 128)]
        input_px: usize,
        #[arg(long, default_value_t = 5.0)]
        step_m: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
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

fn bench_command(command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::Index { n, dim, queries, k, m, ef_construction, ef, seed } => {
            let ef = ef.split(',').map(|v| v.trim().parse::<usize>()).collect::<Result<Vec<_>, _>>()?;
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
        BenchCommand::SessionStore { .. } | BenchCommand::SessionsLoad { .. } => {
            bail!("this benchmark runs on the async runtime")
        }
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

fn bev_command(config: &Config, command: BevCommand) -> anyhow::Result<()> {
    use rand::{Rng, SeedableRng};
    let BevCommand::Cut { raster, epsg, world_file, at, yaw, seed, px, out } = command;
    let raster = read_raster(&raster, epsg, world_file.as_deref())?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (e, n) = match at {
        Some(text) => {
            let v: Vec<f64> = text.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>()?;
            let [e, n] = v[..] else { bail!("--at takes E,N") };
            (e, n)
        }
        None => {
            let centres = crate::submap::grid_centres(&raster, &config.submap_params());
            if centres.is_empty() {
                bail!("the raster has no road submaps");
            }
            let c = centres[rng.random_range(0..centres.len())];
            (c.e + rng.random_range(-10.0..10.0), c.n + rng.random_range(-10.0..10.0))
        }
    };
    let yaw = yaw.unwrap_or_else(|| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
    let north_up = crate::submap::cut_submap(&raster, e, n, config.submaps.submap_m, px);
    let heading_up = north_up.north_up_to_heading_up(yaw);
    std::fs::write(&out, crate::bev::png::encode_class_png(&heading_up))
        .with_context(|| format!("writing {}", out.display()))?;
    let (lon, lat) = raster.crs.to_lon_lat(e, n).unwrap_or((f64::NAN, f64::NAN));
    println!(
        "{}",
        serde_json::json!({"file": out.display().to_string(), "easting": e, "northing": n,
            "epsg": raster.crs.epsg(), "lon": lon, "lat": lat, "yaw": yaw})
    );
    Ok(())
}

fn cloud_command(config: &Config, command: CloudCommand) -> anyhow::Result<()> {
    use crate::lidar::CloudFormat;
    let CloudCommand::Convert { input, labels, out } = command;
    let format_of = |p: &Path| {
        CloudFormat::from_file_name(&p.to_string_lossy())
            .with_context(|| format!("{}: use a .bin (KITTI), .pcd or .ply file", p.display()))
    };
    let (from, to) = (format_of(&input)?, format_of(&out)?);
    let data = std::fs::read(&input).with_context(|| format!("reading {}", input.display()))?;
    let label_bytes = match from {
        CloudFormat::Kitti => {
            let path = labels.unwrap_or_else(|| input.with_extension("label"));
            Some(std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?)
        }
        _ if labels.is_some() => {
            bail!("--labels applies to a KITTI .bin input; PCD and PLY carry labels inline")
        }
        _ => None,
    };
    let opts = crate::lidar::ParseOptions {
        label_field: config.lidar.label_field.clone(),
        max_points: usize::MAX,
        ..Default::default()
    };
    let parsed = crate::lidar::parse_cloud(from, &data, label_bytes.as_deref(), &opts)
        .map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
    let write = |path: &Path, bytes: &[u8]| {
        std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
    };
    match to {
        CloudFormat::Pcd => {
            write(&out, &crate::lidar::pcd::write_pcd(&parsed.cloud, crate::lidar::pcd::PcdEncoding::Binary))?
        }
        CloudFormat::Ply => write(
            &out,
            &crate::lidar::ply::write_ply(&parsed.cloud, crate::lidar::ply::PlyEncoding::BinaryLittleEndian),
        )?,
        CloudFormat::Kitti => {
            let (bin, label) = crate::lidar::kitti::write_kitti(&parsed.cloud);
            write(&out, &bin)?;
            write(&out.with_extension("label"), &label)?;
        }
    }
    eprintln!(
        "{} points ({} non-finite skipped) → {} ({to})",
        parsed.cloud.len(),
        parsed.skipped_non_finite,
        out.display()
    );
    Ok(())
}

/// The configured database, connected (one connection: a CLI command) and migrated.
async fn open_store(config: &Config) -> anyhow::Result<crate::storage::DynStore> {
    let store = crate::storage::connect(&config.database.url, 1).await?;
    store.migrate().await?;
    Ok(store)
}

pub fn load_config(cli: &Cli) -> anyhow::Result<Config> {
    let (path, explicit) = match &cli.config {
        Some(p) => (p.clone(), true),
        None => (PathBuf::from("config.toml"), false),
    };
    let mut config = Config::load(&path, explicit).map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    if let Some(url) = &cli.database_url {
        config.database.url = url.clone();
    }
    Ok(config)
}

pub fn init_tracing(config: &Config) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("L2RSI_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&config.log.level));
    // Colour codes only on a terminal: logs piped to a file or a collector stay plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi);
    let _ = match config.log.format {
        LogFormat::Json => builder.json().try_init(),
        LogFormat::Text => builder.try_init(),
    };
}

pub async fn run(cli: Cli) -> anyhow::Result<()> {
    let mut config = load_config(&cli)?;
    init_tracing(&config);
    match cli.command {
        Command::Serve { bind, addr_file } => {
            if let Some(b) = bind {
                config.server.bind = b;
            }
            let service = Service::open(config.clone()).await?;
            let maps = service.warm_up().await?;
            let listener = tokio::net::TcpListener::bind(&config.server.bind)
                .await
                .with_context(|| format!("cannot listen on {}", config.server.bind))?;
            let addr = listener.local_addr()?;
            tracing::info!(%addr, maps, model = %service.encoder.info().name, db = service.store.backend(), "listening");
            if let Some(f) = addr_file {
                std::fs::write(&f, addr.to_string()).with_context(|| format!("writing {}", f.display()))?;
            }
            crate::http::serve(listener, service).await?;
        }
        Command::Migrate => {
            let store = open_store(&config).await?;
            println!("migrations applied ({})", store.backend());
        }
        Command::Openapi => print!("{}", crate::http::openapi::yaml()),
        Command::Map { command } => map_command(config, command).await?,
        Command::Key { command } => key_command(&config, command).await?,
        Command::Replay(args) => {
            let summary = crate::replay::run(&args, |id| eprintln!("session {id}")).await?;
            if let Some(r) = summary.within_30m_after_100m {
                eprintln!(
                    "{} queries; estimate within 30 m of the truth for {:.1} % of them after the first 100 m",
                    summary.queries,
                    r * 100.0
                );
            }
        }
        Command::Bev { command } => bev_command(&config, command)?,
        Command::Cloud { command } => cloud_command(&config, command)?,
        Command::Bench { command: BenchCommand::SessionStore { n, state_bytes } } => {
            print!("{}", crate::bench::run_session_store_bench(&config.database.url, n, state_bytes).await?);
        }
        Command::Bench {
            command:
                BenchCommand::SessionsLoad {
                    map,
                    raster,
                    epsg,
                    world_file,
                    url,
                    key,
                    sessions,
                    queries,
                    refiner,
                    input_px,
                    step_m,
                    seed,
                },
        } => {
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
            let opts = crate::bench::load::LoadOptions {
                url,
                key,
                map,
                sessions,
                queries,
                refiner,
                input_px,
                step_m,
                seed,
            };
            let report = crate::bench::load::run(&raster, &opts).await;
            if let Some((server, service, key_id)) = server {
                server.abort();
                service.revoke_key(&key_id).await?;
            }
            print!("{}", report?);
        }
        Command::Bench { command } => tokio::task::spawn_blocking(move || bench_command(command)).await??,
        Command::Eval(args) => crate::cli::eval::run(config, args).await?,
        Command::Dataset {
            command:
                DatasetCommand::Export {
                    raster,
                    train,
                    val,
                    exclude_near,
                    exclude_radius_m,
                    bbox_utm,
                    margin_m,
                    band_m,
                    px,
                    out,
                },
        } => {
            let map_bounds = bbox_utm
                .as_deref()
                .map(crate::raster::Bounds::parse_csv)
                .transpose()
                .map_err(|e| anyhow::anyhow!("--bbox-utm {e}"))?;
            let drives = train
                .into_iter()
                .map(|dir| crate::dataset::DriveInput { dir, split: "train".into() })
                .chain(val.into_iter().map(|dir| crate::dataset::DriveInput { dir, split: "val".into() }))
                .collect();
            let opts = crate::dataset::ExportOptions {
                drives,
                map_bounds,
                margin_m,
                exclude: exclude_near,
                exclude_radius_m,
                map_band_m: (band_m > 0.0).then_some(band_m),
                input_px: px,
                lut: crate::lidar::LabelLut::default(),
                parse: crate::lidar::ParseOptions::default(),
            };
            let summary = tokio::task::spawn_blocking(move || {
                let raster = read_raster(&raster, None, None)?;
                crate::dataset::export(&raster, &opts, &out)
            })
            .await??;
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        #[cfg(feature = "sim")]
        Command::Sim { command } => {
            tokio::task::spawn_blocking(move || crate::cli::sim::run(*command)).await??;
        }
    }
    Ok(())
}

fn read_raster(
    file: &Path,
    epsg: Option<u32>,
    world_file: Option<&Path>,
) -> anyhow::Result<crate::raster::SemanticRaster> {
    let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    Ok(match ext.as_str() {
        "tif" | "tiff" => {
            if epsg.is_some() {
                bail!("--epsg applies to PNG input; a GeoTIFF carries its CRS");
            }
            crate::raster::geotiff::read(file)?
        }
        "png" => {
            let Some(epsg) = epsg else { bail!("a PNG raster needs --epsg (e.g. 32632 for UTM 32N)") };
            crate::raster::png::read(file, world_file, epsg)?
        }
        _ => bail!(
            "unsupported raster {}: use a .tif/.tiff GeoTIFF or a .png with a world file",
            file.display()
        ),
    })
}

async fn map_command(config: Config, command: MapCommand) -> anyhow::Result<()> {
    match command {
        MapCommand::Import { file, name, epsg, world_file, replace, crop_utm } => {
            let started = std::time::Instant::now();
            let crop = crop_utm
                .as_deref()
                .map(crate::raster::Bounds::parse_csv)
                .transpose()
                .map_err(|e| anyhow::anyhow!("--crop-utm {e}"))?;
            let mut raster = read_raster(&file, epsg, world_file.as_deref())?;
            if let Some(b) = crop {
                let full = raster.bounds();
                raster = raster.crop(&b).with_context(|| {
                    format!(
                        "--crop-utm {b:?} does not overlap the raster ({:.0},{:.0},{:.0},{:.0})",
                        full.min_e, full.min_n, full.max_e, full.max_n
                    )
                })?;
            }
            let source_sha256 = crate::encoder::sha256_file(&file)?;
            let meta = RasterMeta {
                source: match crop_utm.as_deref() {
                    Some(c) => format!("{} (crop {c})", file.display()),
                    None => file.display().to_string(),
                },
                source_sha256,
                width: raster.width as u64,
                height: raster.height as u64,
                pixel_m: raster.transform.pixel_w,
            };
            eprintln!(
                "raster {}×{} px at {} m/px, EPSG:{}",
                raster.width,
                raster.height,
                raster.transform.pixel_w,
                raster.crs.epsg()
            );
            let service = Service::open(config.clone()).await?;
            let bar = ProgressBar::new(0);
            bar.set_style(crate::progress::style("{msg} [{bar:40}] {pos}/{len} submaps {rate} ETA {eta}"));
            bar.set_message("embedding");
            let pb = bar.clone();
            let progress: crate::app::import::Progress = Arc::new(move |done, total| {
                pb.set_length(total as u64);
                pb.set_position(done as u64);
            });
            let opts = ImportOptions {
                name,
                replace,
                params: config.submap_params(),
                import_id: crate::app::import::new_import_id(),
            };
            let record = import_raster(
                &service.store,
                &service.encoder,
                &config.index,
                Arc::new(raster),
                meta,
                &opts,
                progress,
            )
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            bar.finish_and_clear();
            println!(
                "imported map {:?}: {} submaps, EPSG:{}, model {} — {:.1} s",
                record.name,
                record.submap_count,
                record.epsg,
                record.model_name,
                started.elapsed().as_secs_f64()
            );
        }
        MapCommand::List { json } => {
            let store = open_store(&config).await?;
            let maps = store.list_maps().await?;
            if json {
                let maps: Vec<crate::http::maps::MapInfo> = maps.iter().map(Into::into).collect();
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "maps": maps }))?);
                return Ok(());
            }
            if maps.is_empty() {
                println!("no maps");
            }
            for m in maps {
                println!(
                    "{}\t{} submaps\tEPSG:{}\t[{:.0}, {:.0}] – [{:.0}, {:.0}]\tmodel {}",
                    m.name,
                    m.submap_count,
                    m.epsg,
                    m.bounds.min_e,
                    m.bounds.min_n,
                    m.bounds.max_e,
                    m.bounds.max_n,
                    m.model_name
                );
            }
        }
        MapCommand::Delete { name } => {
            let store = open_store(&config).await?;
            if !store.delete_map(&name).await? {
                bail!("no map named {name:?}");
            }
            println!("deleted map {name:?}");
        }
    }
    Ok(())
}

async fn key_command(config: &Config, command: KeyCommand) -> anyhow::Result<()> {
    use crate::app::keys;
    let store = open_store(config).await?;
    match command {
        KeyCommand::Create { name, scopes, json } => {
            let scopes = crate::auth::parse_scopes(&scopes.join(",")).map_err(anyhow::Error::msg)?;
            let created = keys::create_key(store.as_ref(), keys::CreateKey { name, scopes }).await?;
            if json {
                println!("{}", serde_json::to_string(&created)?);
            } else {
                eprintln!(
                    "created key {} ({}); its secret is shown only now:",
                    created.key.id,
                    crate::auth::format_scopes(&created.key.scopes)
                );
                println!("{}", created.secret);
            }
        }
        KeyCommand::List { json } => {
            let list = keys::list_keys(store.as_ref()).await?;
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "keys": list }))?);
                return Ok(());
            }
            if list.is_empty() {
                println!("no keys");
            }
            for k in list {
                println!(
                    "{}\t{}\t{}\t{}",
                    k.id,
                    k.name,
                    crate::auth::format_scopes(&k.scopes),
                    if k.revoked_at_ms.is_some() { "revoked" } else { "active" }
                );
            }
        }
        KeyCommand::Revoke { id } => {
            keys::revoke_key(store.as_ref(), &id).await?;
            println!("revoked key {id}");
        }
    }
    Ok(())
}
