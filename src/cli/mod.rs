//! The `l2rsi` command line: serve, maps, migrations, OpenAPI, simulator.

pub mod bench;
pub mod bev;
pub mod cloud;
pub mod dataset;
pub mod eval;
pub mod key;
pub mod map;
#[cfg(feature = "sim")]
pub mod sim;

use bench::BenchCommand;
use bev::BevCommand;
use cloud::CloudCommand;
use dataset::DatasetCommand;
use key::KeyCommand;
use map::MapCommand;

use crate::app::Service;
use crate::config::{Config, LogFormat};
use anyhow::Context;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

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
    /// Exit 0 when the service at URL is ready (`GET /readyz` answers 200), 1 otherwise: a
    /// container health check that needs no curl in the image.
    Health {
        /// The service, e.g. `http://127.0.0.1:8080`.
        #[arg(long, default_value = "http://127.0.0.1:8080")]
        url: String,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 5)]
        timeout_s: u64,
    },
    /// World and drive simulation from OpenStreetMap.
    #[cfg(feature = "sim")]
    Sim {
        #[command(subcommand)]
        command: Box<crate::cli::sim::SimCommand>,
    },
}

/// The configured database, connected (one connection: a CLI command) and migrated.
async fn open_store(config: &Config) -> anyhow::Result<crate::storage::DynStore> {
    Ok(crate::storage::open_configured(&config.database, 1).await?)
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

/// The async runtime's worker threads for `serve` (`server.async_workers`); `None` for the
/// other commands (tokio's default).
pub fn async_workers(cli: &Cli, config: &Config) -> Option<usize> {
    if !matches!(cli.command, Command::Serve { .. }) {
        return None;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    Some(config.server.async_worker_threads(cores))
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

/// Runs the command with `config` ([`load_config`], read before the runtime was built).
pub async fn run(cli: Cli, mut config: Config) -> anyhow::Result<()> {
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
        Command::Map { command } => map::map_command(config, command).await?,
        Command::Key { command } => key::key_command(&config, command).await?,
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
        Command::Health { url, timeout_s } => health(&url, timeout_s).await?,
        Command::Bev { command } => bev::bev_command(&config, command)?,
        Command::Cloud { command } => cloud::cloud_command(&config, command)?,
        Command::Bench { command } => bench::run(&config, command).await?,
        Command::Eval(args) => crate::cli::eval::run(config, args).await?,
        Command::Dataset { command } => dataset::run(command).await?,
        #[cfg(feature = "sim")]
        Command::Sim { command } => {
            tokio::task::spawn_blocking(move || crate::cli::sim::run(*command)).await??;
        }
    }
    Ok(())
}

/// `l2rsi health`: `GET {url}/readyz` must answer 200.
async fn health(url: &str, timeout_s: u64) -> anyhow::Result<()> {
    let target = format!("{}/readyz", url.trim_end_matches('/'));
    let client =
        reqwest::Client::builder().timeout(std::time::Duration::from_secs(timeout_s.max(1))).build()?;
    let answer = client.get(&target).send().await.with_context(|| format!("{target} did not answer"))?;
    let status = answer.status();
    let body = answer.text().await.unwrap_or_default();
    if !status.is_success() {
        anyhow::bail!("{target} is not ready: {status} {}", body.trim());
    }
    println!("ready: {}", body.trim());
    Ok(())
}
