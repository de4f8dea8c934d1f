//! `cargo bench --bench lidar`: BEV of a ~125,000-point submap and parsing the same cloud as
//! PCD (binary, the target; ascii and binary_compressed for reference), KITTI and PLY, and
//! the service's one-pass KITTI BEV against parsing then projecting, and the rotation of a
//! posted heading-up BEV to north-up.
//! Uses the real SemanticKITTI scan when `../shared/data` has it, else a synthetic cloud.
//! Prints median and p99 of plain repeated timings first (targets on one core: BEV ≤ 2 ms,
//! binary PCD ≤ 5 ms), then runs the same cases under criterion.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use criterion::Criterion;
use l2rsi::bev::SemanticImage;
use l2rsi::lidar::{
    bev_from_kitti, bev_from_points, parse_kitti, parse_pcd, parse_ply, write_kitti, write_pcd, write_ply,
    BevParams, LabelLut, ParseOptions, PcdEncoding, PlyEncoding, PointCloud,
};
use std::hint::black_box;
use std::time::{Duration, Instant};

const BIN: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/semantickitti/sequences/00/velodyne/000000.bin");
const LABEL: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/semantickitti/sequences/00/labels/000000.label");

fn load_cloud() -> (PointCloud, &'static str) {
    if let (Ok(b), Ok(l)) = (std::fs::read(BIN), std::fs::read(LABEL)) {
        if let Ok(p) = parse_kitti(&b, &l, &ParseOptions::default()) {
            return (p.cloud, "SemanticKITTI 00/000000");
        }
    }
    eprintln!("*** real scan not found at {BIN}: using a synthetic cloud ***");
    // 125,000 points on rings like a 64-beam scanner, labels cycling through the classes.
    let mut c = PointCloud::with_capacity(125_000);
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    for i in 0..125_000u32 {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let a = (s % 36_000) as f32 * 0.01f32.to_radians();
        let r = 2.0 + (i % 64) as f32 * 1.2;
        let z = -1.8 + ((s >> 20) % 1000) as f32 * 0.01;
        c.push([r * a.cos(), r * a.sin(), z], [40, 48, 50, 70, 10, 72][(s >> 40) as usize % 6]);
    }
    (c, "synthetic")
}

/// Runs `f` repeatedly and prints median and p99 wall time.
fn time<R>(name: &str, target_ms: Option<f64>, iters: usize, mut f: impl FnMut() -> R) {
    for _ in 0..iters.div_ceil(10) {
        black_box(f());
    }
    let mut t: Vec<Duration> = (0..iters)
        .map(|_| {
            let t0 = Instant::now();
            black_box(f());
            t0.elapsed()
        })
        .collect();
    t.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let median = ms(t[t.len() / 2]);
    let p99 = ms(t[(t.len() * 99 / 100).min(t.len() - 1)]);
    let verdict = match target_ms {
        Some(tgt) if median <= tgt => format!("  (target ≤ {tgt} ms: met)"),
        Some(tgt) => format!("  (target ≤ {tgt} ms: MISSED)"),
        None => String::new(),
    };
    println!("{name:<34} median {median:>8.3} ms   p99 {p99:>8.3} ms   ({iters} runs){verdict}");
}

fn main() {
    let (cloud, source) = load_cloud();
    let n = cloud.len();
    let lut = LabelLut::default();
    let params = BevParams::default();
    let opts = ParseOptions::default();
    let pcd_bin = write_pcd(&cloud, PcdEncoding::Binary);
    let pcd_ascii = write_pcd(&cloud, PcdEncoding::Ascii);
    let pcd_lzf = write_pcd(&cloud, PcdEncoding::BinaryCompressed);
    let ply_bin = write_ply(&cloud, PlyEncoding::BinaryLittleEndian);
    let (kb, kl) = write_kitti(&cloud);
    println!(
        "\nlidar bench: {n} points ({source}); binary PCD {} KiB, ascii {} KiB, compressed {} KiB; one thread",
        pcd_bin.len() / 1024,
        pcd_ascii.len() / 1024,
        pcd_lzf.len() / 1024
    );
    time("bev 60 m / 128 px", Some(2.0), 500, || bev_from_points(&cloud, 0.7, &lut, &params));
    time("parse pcd binary", Some(5.0), 500, || parse_pcd(&pcd_bin, &opts));
    time("parse pcd binary_compressed", None, 100, || parse_pcd(&pcd_lzf, &opts));
    time("parse pcd ascii", None, 20, || parse_pcd(&pcd_ascii, &opts));
    time("parse kitti bin+label", None, 500, || parse_kitti(&kb, &kl, &opts));
    time("parse ply binary_little_endian", None, 500, || parse_ply(&ply_bin, &opts));
    time("parse pcd binary + bev", None, 300, || {
        parse_pcd(&pcd_bin, &opts).map(|p| bev_from_points(&p.cloud, 0.7, &lut, &params))
    });
    // The service's KITTI path before and after it stopped building the cloud, alternated so
    // that both see the same machine.
    for _ in 0..2 {
        time("parse kitti + bev (two passes)", None, 300, || {
            parse_kitti(&kb, &kl, &opts).map(|p| bev_from_points(&p.cloud, 0.7, &lut, &params))
        });
        time("bev from kitti (one pass)", None, 300, || bev_from_kitti(&kb, &kl, &opts, 0.7, &lut, &params));
    }
    // A posted BEV PNG's rotation to north-up (every BEV query pays it once).
    let mut heading_up = SemanticImage::empty(128, 128);
    for (i, v) in heading_up.data.iter_mut().enumerate() {
        *v = ((i / 128 / 4 + i % 128 / 3) % 5) as u8;
    }
    time("rotate 128 px BEV to north-up", None, 3000, || heading_up.heading_up_to_north_up(0.7));
    // Its one-hot encoding into the encoder's input (every BEV pays it once).
    let mut input = Vec::with_capacity(5 * 128 * 128);
    time("one-hot 128 px BEV", None, 3000, || {
        input.clear();
        heading_up.one_hot_into(&mut input);
        input.len()
    });
    println!();

    let mut c = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args();
    c.bench_function("lidar/bev_125k", |b| b.iter(|| bev_from_points(black_box(&cloud), 0.7, &lut, &params)));
    c.bench_function("lidar/parse_pcd_binary", |b| b.iter(|| parse_pcd(black_box(&pcd_bin), &opts)));
    c.bench_function("lidar/parse_pcd_binary_compressed", |b| {
        b.iter(|| parse_pcd(black_box(&pcd_lzf), &opts))
    });
    c.bench_function("lidar/parse_pcd_ascii", |b| b.iter(|| parse_pcd(black_box(&pcd_ascii), &opts)));
    c.final_summary();
}
