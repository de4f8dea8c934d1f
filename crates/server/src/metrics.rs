//! Prometheus metrics of the service (text exposition at `/metrics`). Labels are bounded:
//! route templates (never raw paths), status codes, stage and map names; never a vehicle,
//! session or key id.

use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts, Registry,
    TextEncoder,
};

/// Latency buckets (s) from 0.1 ms to 10 s: a search takes well under 1 ms, a batch of clouds
/// several seconds.
const LATENCY_BUCKETS: &[f64] =
    &[0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

pub struct Metrics {
    registry: Registry,
    pub http_requests: IntCounterVec,
    pub http_duration: HistogramVec,
    /// Per query: `bev`, `encoder`, `search`, `refine`.
    pub stage_duration: HistogramVec,
    pub auth_failures: IntCounterVec,
    /// API-key checks answered from the replica's cache, and read from the database: the two
    /// series of `l2rsi_key_checks_total{source}`, resolved once (every request counts one).
    pub key_checks_cached: IntCounter,
    pub key_checks_read: IntCounter,
    pub rate_limited: IntCounter,
    pub sessions_active: IntGaugeVec,
    pub map_submaps: IntGaugeVec,
    pub maps_loaded: IntGauge,
    /// CPU-bound jobs waiting for a compute worker.
    pub compute_queue_depth: IntGauge,
    /// Jobs refused because the compute queue was full (503 `overloaded`).
    pub compute_shed: IntCounter,
    pub panics: IntCounter,
    /// Requests refused because the in-flight body budget was spent.
    pub body_budget_shed: IntCounter,
    /// Import jobs ended here: `succeeded`, `failed`.
    pub import_jobs: IntCounterVec,
}

impl Metrics {
    /// The registry with every metric. Fails only on an invalid metric definition (a bug).
    pub fn new(model_name: &str) -> Result<Self, prometheus::Error> {
        let registry = Registry::new();
        let http_requests = IntCounterVec::new(
            Opts::new("l2rsi_http_requests_total", "HTTP requests by method, route template and status"),
            &["method", "route", "status"],
        )?;
        let http_duration = HistogramVec::new(
            HistogramOpts::new(
                "l2rsi_http_request_duration_seconds",
                "HTTP request latency by route template",
            )
            .buckets(LATENCY_BUCKETS.to_vec()),
            &["method", "route"],
        )?;
        let stage_duration = HistogramVec::new(
            HistogramOpts::new(
                "l2rsi_query_stage_duration_seconds",
                "Per-query time of each localisation stage: bev, encoder, search, refine",
            )
            .buckets(LATENCY_BUCKETS.to_vec()),
            &["stage"],
        )?;
        let auth_failures = IntCounterVec::new(
            Opts::new(
                "l2rsi_auth_failures_total",
                "Refused requests by reason: missing, unknown, revoked, scope",
            ),
            &["reason"],
        )?;
        let key_checks = IntCounterVec::new(
            Opts::new(
                "l2rsi_key_checks_total",
                "API-key checks by where the key was read: cache (PostgreSQL only) or database",
            ),
            &["source"],
        )?;
        let rate_limited =
            IntCounter::new("l2rsi_rate_limited_total", "Requests refused by the per-key rate limit (429)")?;
        let sessions_active = IntGaugeVec::new(
            Opts::new("l2rsi_sessions_active", "Sessions updated within the idle timeout, by map"),
            &["map"],
        )?;
        let map_submaps =
            IntGaugeVec::new(Opts::new("l2rsi_map_submaps", "Submaps of each stored map"), &["map"])?;
        let maps_loaded = IntGauge::new("l2rsi_maps_loaded", "Maps held in memory by this process")?;
        let compute_queue_depth = IntGauge::new(
            "l2rsi_compute_queue_depth",
            "CPU-bound request jobs waiting for a compute worker (at most server.compute_queue)",
        )?;
        let compute_shed = IntCounter::new(
            "l2rsi_compute_shed_total",
            "Requests refused with 503 overloaded because the compute queue was full",
        )?;
        let body_budget_shed = IntCounter::new(
            "l2rsi_body_budget_shed_total",
            "Requests refused with 503 overloaded because server.max_inflight_body_bytes was held",
        )?;
        let import_jobs = IntCounterVec::new(
            Opts::new("l2rsi_import_jobs_total", "Map import jobs run by this process, by outcome"),
            &["outcome"],
        )?;
        let panics = IntCounter::new("l2rsi_panics_total", "Requests whose handler panicked (answered 500)")?;
        let build_info = IntGaugeVec::new(
            Opts::new("l2rsi_build_info", "Always 1; the labels say what runs"),
            &["version", "model"],
        )?;
        build_info.with_label_values(&[env!("CARGO_PKG_VERSION"), model_name]).set(1);
        for c in [
            Box::new(http_requests.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(http_duration.clone()),
            Box::new(stage_duration.clone()),
            Box::new(auth_failures.clone()),
            Box::new(key_checks.clone()),
            Box::new(rate_limited.clone()),
            Box::new(sessions_active.clone()),
            Box::new(map_submaps.clone()),
            Box::new(maps_loaded.clone()),
            Box::new(compute_queue_depth.clone()),
            Box::new(compute_shed.clone()),
            Box::new(body_budget_shed.clone()),
            Box::new(import_jobs.clone()),
            Box::new(panics.clone()),
            Box::new(build_info),
        ] {
            registry.register(c)?;
        }
        Ok(Self {
            registry,
            http_requests,
            http_duration,
            stage_duration,
            auth_failures,
            key_checks_cached: key_checks.with_label_values(&["cache"]),
            key_checks_read: key_checks.with_label_values(&["database"]),
            rate_limited,
            sessions_active,
            map_submaps,
            maps_loaded,
            compute_queue_depth,
            compute_shed,
            panics,
            body_budget_shed,
            import_jobs,
        })
    }

    /// One query's stage times, as its answer carries them; `refined` for session queries.
    pub fn observe_stages(&self, t: &l2rsi_core::timings::StageTimings, refined: bool) {
        let s = &self.stage_duration;
        s.with_label_values(&["bev"]).observe(t.bev_ms / 1e3);
        s.with_label_values(&["encoder"]).observe(t.embed_ms / 1e3);
        s.with_label_values(&["search"]).observe(t.search_ms / 1e3);
        if refined {
            s.with_label_values(&["refine"]).observe(t.refine_ms / 1e3);
        }
    }

    /// The text exposition format (version 0.0.4).
    pub fn render(&self) -> String {
        let mut buf = Vec::new();
        // Encoding gathered families into a Vec cannot fail.
        let _ = TextEncoder::new().encode(&self.registry.gather(), &mut buf);
        String::from_utf8(buf).unwrap_or_default()
    }
}
