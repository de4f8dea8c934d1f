//! Benchmarks run by `l2rsi bench …` (they print figures; none is a timed test).

pub mod load;

use crate::index::{exact_search, DescriptorMatrix, HnswIndex, HnswParams};
use rand::{Rng, SeedableRng};
use std::collections::HashSet;
use std::time::Instant;

/// `n` normalised `dim`-d descriptors around `clusters` centres: neighbouring submaps look alike,
/// as real map descriptors do.
pub fn clustered_descriptors(
    n: usize,
    dim: usize,
    clusters: usize,
    spread: f32,
    seed: u64,
) -> DescriptorMatrix {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let centres: Vec<Vec<f32>> =
        (0..clusters).map(|_| (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()).collect();
    let mut data = Vec::with_capacity(n * dim);
    for _ in 0..n {
        let c = &centres[rng.random_range(0..clusters)];
        let start = data.len();
        data.extend(c.iter().map(|x| x + rng.random_range(-spread..spread)));
        crate::encoder::normalise(&mut data[start..]);
    }
    DescriptorMatrix::new(dim, data)
}

/// The `p` quantile (nearest rank) of a sorted sample; NaN for none.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The median of the finite values of a sample.
fn median_of(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    percentile(&v, 0.5)
}

pub struct IndexBenchOptions {
    pub n: usize,
    pub dim: usize,
    pub queries: usize,
    pub k: usize,
    pub params: HnswParams,
    pub ef: Vec<usize>,
    pub seed: u64,
}

/// Build, dump/reload, then latency and recall@k against exact search for each `ef`.
pub fn run_index_bench(o: &IndexBenchOptions) -> anyhow::Result<String> {
    let mut report = String::new();
    let m = clustered_descriptors(o.n, o.dim, 2000, 0.5, o.seed);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(o.seed + 1);
    // Queries: perturbed copies of stored descriptors (a query is near, not equal to, its submap).
    let queries: Vec<Vec<f32>> = (0..o.queries)
        .map(|_| {
            let row = m.row(rng.random_range(0..m.len()));
            let mut q: Vec<f32> = row.iter().map(|x| x + rng.random_range(-0.02f32..0.02)).collect();
            crate::encoder::normalise(&mut q);
            q
        })
        .collect();
    let t = Instant::now();
    let truth: Vec<HashSet<u32>> =
        queries.iter().map(|q| exact_search(&m, q, o.k).iter().map(|h| h.submap).collect()).collect();
    let exact_ms = t.elapsed().as_secs_f64() * 1e3 / o.queries as f64;
    let t = Instant::now();
    let built = HnswIndex::build(&m, o.params);
    let build_s = t.elapsed().as_secs_f64();
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("bench");
    let t = Instant::now();
    built.save(&path)?;
    let dump_s = t.elapsed().as_secs_f64();
    drop(built);
    let t = Instant::now();
    let reloaded = HnswIndex::load(&path, &m)?;
    let reload_s = t.elapsed().as_secs_f64();
    report += &format!(
        "index bench: {} × {}-d clustered descriptors, M={}, ef_construction={}, {} queries, k={}, {} rayon threads\n",
        o.n,
        o.dim,
        o.params.m,
        o.params.ef_construction,
        o.queries,
        o.k,
        rayon_threads()
    );
    report += &format!("build {build_s:.2} s, dump {dump_s:.2} s, reload {reload_s:.2} s; exact search {exact_ms:.2} ms/query\n");
    let queries: Vec<&[f32]> = queries.iter().map(|q| q.as_slice()).collect();
    report += &ef_table(&reloaded, &m, &queries, &truth, o.k, &o.ef);
    Ok(report)
}

/// Latency and recall@k against `truth` (the exact top-k of each query) for each `ef`, as a
/// Markdown table.
fn ef_table(
    index: &HnswIndex,
    descriptors: &DescriptorMatrix,
    queries: &[&[f32]],
    truth: &[HashSet<u32>],
    k: usize,
    ef: &[usize],
) -> String {
    let mut table = String::from("| ef | p50 ms | p99 ms | recall@k |\n|---|---|---|---|\n");
    for &e in ef {
        let mut lat = Vec::with_capacity(queries.len());
        let mut found = 0usize;
        for (q, t_set) in queries.iter().zip(truth) {
            let t = Instant::now();
            let hits = index.search(descriptors, q, k, e);
            lat.push(t.elapsed().as_secs_f64() * 1e3);
            found += hits.iter().filter(|h| t_set.contains(&h.submap)).count();
        }
        lat.sort_by(f64::total_cmp);
        let recall = found as f64 / (queries.len() * k).max(1) as f64;
        table += &format!(
            "| {e} | {:.3} | {:.3} | {recall:.4} |\n",
            percentile(&lat, 0.5),
            percentile(&lat, 0.99)
        );
    }
    table
}

/// Recall@k of the map's HNSW graph against exact search for each `ef`, over the queries of a
/// drive: each cloud becomes a north-up BEV with its magnetometer yaw and is embedded, as the
/// service does.
pub fn run_index_recall(
    map: &crate::map::LoadedMap,
    encoder: &crate::encoder::Encoder,
    bev: &crate::lidar::BevParams,
    manifest: &crate::drive::DriveManifest,
    dir: &std::path::Path,
    k: usize,
    ef: &[usize],
) -> anyhow::Result<String> {
    use anyhow::Context;
    let Some(hnsw) = &map.hnsw else {
        anyhow::bail!("map {:?} has no HNSW graph (no submaps)", map.record.name)
    };
    let lut = crate::lidar::LabelLut::default();
    let parse = crate::lidar::ParseOptions::default();
    let mut images = Vec::with_capacity(manifest.queries.len());
    for q in &manifest.queries {
        let parsed = q.read_cloud(dir, &parse)?;
        let (img, _) = crate::lidar::bev_from_points(&parsed.cloud, q.mag_yaw, &lut, bev)
            .with_context(|| format!("query {}: BEV", q.seq))?;
        images.push(img);
    }
    let descriptors = encoder.embed(&images)?;
    let dim = encoder.dim();
    let queries: Vec<&[f32]> = descriptors.chunks_exact(dim).collect();
    let t = Instant::now();
    let truth: Vec<HashSet<u32>> = queries
        .iter()
        .map(|q| exact_search(&map.descriptors, q, k).iter().map(|h| h.submap).collect())
        .collect();
    let exact_ms = t.elapsed().as_secs_f64() * 1e3 / queries.len().max(1) as f64;
    let mut report = format!(
        "index recall: map {:?} ({} submaps, {}-d), {} queries of drive {:?}, k={k}; exact search {exact_ms:.2} ms/query\n",
        map.record.name,
        map.descriptors.len(),
        dim,
        queries.len(),
        manifest.name
    );
    report += &ef_table(hnsw, &map.descriptors, &queries, &truth, k, ef);
    Ok(report)
}

pub struct EncoderBenchOptions {
    pub dylib: std::path::PathBuf,
    pub models: Vec<std::path::PathBuf>,
    pub batch: usize,
    pub n: usize,
    pub threads: usize,
    pub repeats: usize,
}

/// This process's CPU time (user + system, all threads) in seconds, at nanosecond resolution
/// (`CLOCK_PROCESS_CPUTIME_ID`): /proc/self/stat counts 10 ms ticks, which is ±8 % of a
/// 256-BEV measurement at 0.5 ms per BEV.
fn process_cpu_s() -> f64 {
    cpu_time::ProcessTime::now().as_duration().as_secs_f64()
}

/// The CPU that benchmark figures come from, read from `/proc/cpuinfo`: machines of one kind
/// differ by up to 4× per BEV, so a figure is only comparable with others of the same CPU.
pub fn cpu_summary() -> String {
    std::fs::read_to_string("/proc/cpuinfo").map_or_else(|_| "unknown CPU".into(), |s| describe_cpu(&s))
}

/// Model name, family and model, the vector extensions the encoder's kernels use and the number
/// of logical CPUs of a `/proc/cpuinfo` text (its first processor's fields).
fn describe_cpu(cpuinfo: &str) -> String {
    let fields = || cpuinfo.lines().filter_map(|l| l.split_once(':')).map(|(k, v)| (k.trim(), v.trim()));
    let field = |name: &str| fields().find(|(k, _)| *k == name).map(|(_, v)| v);
    let flags: HashSet<&str> = field("flags").unwrap_or("").split_whitespace().collect();
    let extensions: Vec<&str> = ["avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8"]
        .into_iter()
        .filter(|f| flags.contains(f))
        .collect();
    format!(
        "{} (family {} model {}), {}, {} logical CPUs",
        field("model name").unwrap_or("unknown CPU"),
        field("cpu family").unwrap_or("?"),
        field("model").unwrap_or("?"),
        if extensions.is_empty() { "no AVX2".to_string() } else { extensions.join(" ") },
        fields().filter(|(k, _)| *k == "processor").count()
    )
}

/// Encoder CPU and wall ms per BEV for each model, side by side (see `bench encoder`).
pub fn run_encoder_bench(o: &EncoderBenchOptions) -> anyhow::Result<String> {
    use crate::encoder::{Encoder, EncoderOptions};
    anyhow::ensure!(o.batch > 0 && o.n > 0 && o.repeats > 0, "--batch, --n and --repeats must be at least 1");
    let encoders = o
        .models
        .iter()
        .map(|m| {
            Encoder::load(&EncoderOptions {
                model: m.clone(),
                dylib: o.dylib.clone(),
                threads: o.threads,
                batch_size: o.batch,
                spin_wait: false,
            })
            .map_err(|e| anyhow::anyhow!("{}: {e}", m.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let px = encoders[0].input_px();
    anyhow::ensure!(encoders.iter().all(|e| e.input_px() == px), "the models take different input sizes");
    let raster = crate::raster::synthetic::city(&crate::raster::synthetic::CityParams {
        width_m: 1000.0,
        height_m: 1000.0,
        ..Default::default()
    });
    let centres = crate::submap::grid_centres(&raster, &crate::submap::SubmapParams::default());
    anyhow::ensure!(!centres.is_empty(), "no submaps");
    let images: Vec<_> = (0..o.n)
        .map(|i| {
            let c = centres[i % centres.len()];
            crate::submap::cut_submap(&raster, c.e, c.n, 60.0, px)
        })
        .collect();
    for e in &encoders {
        e.embed(&images[..o.batch.min(images.len())])?; // warm-up
    }
    let mut cpu = vec![Vec::new(); encoders.len()];
    let mut wall = vec![Vec::new(); encoders.len()];
    for _ in 0..o.repeats {
        for (i, e) in encoders.iter().enumerate() {
            let (c0, t0) = (process_cpu_s(), Instant::now());
            for chunk in images.chunks(o.batch) {
                e.embed(chunk)?;
            }
            cpu[i].push((process_cpu_s() - c0) * 1e3 / o.n as f64);
            wall[i].push(t0.elapsed().as_secs_f64() * 1e3 / o.n as f64);
        }
    }
    let mut report = format!(
        "encoder bench: {} BEVs of {px} px per model and repeat, batch {}, {} thread(s), median of {} repeats\ncpu: {}\n",
        o.n,
        o.batch,
        o.threads,
        o.repeats,
        cpu_summary()
    );
    let base_cpu = median_of(cpu[0].clone());
    for (i, m) in o.models.iter().enumerate() {
        let c = median_of(cpu[i].clone());
        report += &format!(
            "  {}: CPU {c:.3} ms/BEV, wall {:.3} ms/BEV, CPU {:.2}× the first model\n",
            m.display(),
            median_of(wall[i].clone()),
            c / base_cpu
        );
    }
    Ok(report)
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// Session state read + write per query: `Store::update_session` (read the session, write it
/// with one new query row) with a state of `state_bytes`, on the session store `store_url`
/// names ("" = the database itself, else Redis or a Redis Cluster). For each concurrency in
/// `concurrency`: that many sessions updated at once, `n` updates in all.
pub async fn run_session_store_bench(
    db_url: &str,
    store_url: &str,
    n: usize,
    state_bytes: usize,
    concurrency: &[usize],
) -> anyhow::Result<String> {
    let sql = crate::storage::connect(db_url, 40).await?;
    sql.migrate().await?;
    let store = crate::storage::connect_sessions(store_url, &sql, 3_600_000, 256).await?;
    let mut report = format!(
        "session store bench ({}): state {state_bytes} B, one answer of 4000 B per update\n",
        store.session_backend()
    );
    for &sessions in concurrency {
        let sessions = sessions.max(1);
        let per_session = n.div_ceil(sessions);
        let t = Instant::now();
        let tasks: Vec<_> = (0..sessions)
            .map(|_| {
                let store = store.clone();
                tokio::spawn(async move { update_one_session(store, per_session, state_bytes).await })
            })
            .collect();
        let mut lat = Vec::with_capacity(n);
        for task in tasks {
            lat.extend(task.await??);
        }
        let wall = t.elapsed().as_secs_f64();
        lat.sort_by(f64::total_cmp);
        report += &format!(
            "  {sessions:>3} concurrent sessions: {} updates, p50 {:.3} ms, p99 {:.3} ms, {:.0} updates/s\n",
            lat.len(),
            percentile(&lat, 0.5),
            percentile(&lat, 0.99),
            lat.len() as f64 / wall
        );
    }
    Ok(report)
}

/// `n` updates of one new session in sequence; their latencies in ms. The session is deleted.
async fn update_one_session(
    store: crate::storage::DynSessionStore,
    n: usize,
    state_bytes: usize,
) -> anyhow::Result<Vec<f64>> {
    use crate::storage::{now_ms, QueryRow, SessionRecord};
    let id = format!("bench-{}", crate::app::sessions::new_session_id());
    let now = now_ms();
    store
        .create_session(&SessionRecord {
            id: id.clone(),
            map_name: "bench".into(),
            map_import_id: "bench".into(),
            refiner: "stpe".into(),
            params: "{}".into(),
            state: vec![b'0'; state_bytes],
            window_from_seq: None,
            window_rows: Vec::new(),
            last_seq: None,
            query_count: 0,
            last_result: None,
            created_at_ms: now,
            updated_at_ms: now,
            map_import_now: Default::default(),
        })
        .await?;
    let result = "x".repeat(4000); // about the size of one stored answer
    let mut lat = Vec::with_capacity(n);
    for seq in 0..n as u64 {
        let result = result.clone();
        let t = Instant::now();
        store
            .update_session(
                &id,
                &[seq],
                Box::new(move |mut rec, _stored| {
                    let result = result.clone();
                    Box::pin(async move {
                        rec.state[0] = rec.state[0].wrapping_add(1);
                        rec.last_seq = Some(seq);
                        rec.query_count += 1;
                        Ok((
                            rec,
                            vec![QueryRow { seq, track: [seq as f64, 0.0], result, window_entry: None }],
                        ))
                    })
                }),
            )
            .await?;
        lat.push(t.elapsed().as_secs_f64() * 1e3);
    }
    store.delete_session(&id).await?;
    Ok(lat)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_description_names_the_model_its_extensions_and_its_cpus() {
        let processor = |n: usize| {
            format!(
                "processor\t: {n}\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 1\n\
                 model name\t: AMD EPYC 7763\nflags\t\t: fpu sse2 avx fma avx2 bmi2\n\n"
            )
        };
        let info = processor(0) + &processor(1);
        assert_eq!(describe_cpu(&info), "AMD EPYC 7763 (family 25 model 1), avx2 fma, 2 logical CPUs");
        let xeon = "processor : 0\ncpu family : 6\nmodel : 143\nmodel name : Intel Xeon\n\
                    flags : avx2 fma avx512f avx512_vnni amx_int8\n";
        assert_eq!(
            describe_cpu(xeon),
            "Intel Xeon (family 6 model 143), avx2 fma avx512f avx512_vnni amx_int8, 1 logical CPUs"
        );
        assert_eq!(describe_cpu(""), "unknown CPU (family ? model ?), no AVX2, 0 logical CPUs");
    }

    #[test]
    fn process_cpu_time_resolves_below_a_scheduler_tick() {
        // The smallest step seen between two readings: a clock of 10 ms ticks (/proc/self/stat)
        // never steps by less than 10 ms; other threads of this process only make steps larger.
        let smallest_step = (0..50)
            .map(|_| {
                let t0 = process_cpu_s();
                loop {
                    let t = process_cpu_s();
                    if t > t0 {
                        break t - t0;
                    }
                }
            })
            .fold(f64::INFINITY, f64::min);
        assert!(smallest_step < 0.001, "{smallest_step} s");
    }
}
