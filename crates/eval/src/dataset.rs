//! Training data for the encoder (`l2rsi dataset export`): the LiDAR BEVs of simulated drives
//! and the satellite submaps of the map around them, as flat uint8 arrays a Python trainer can
//! memory-map (format in `training/README.md`).
//!
//! The BEVs are made by exactly the code the service runs on a query (SPEC §3, with the
//! magnetometer heading), and the map submaps by the importer's grid and cutter, so the encoder
//! learns on the images it will be given.

use anyhow::{bail, Context};
use l2rsi_core::drive::DriveManifest;
use l2rsi_core::lidar::{bev_from_points, BevParams, LabelLut, ParseOptions};
use l2rsi_core::raster::{Bounds, SemanticRaster};
use l2rsi_core::submap::{cut_submap, grid_centres, SubmapParams};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// One drive to export and the split its queries go to.
pub struct DriveInput {
    pub dir: PathBuf,
    /// `train` or `val`.
    pub split: String,
}

pub struct ExportOptions {
    pub drives: Vec<DriveInput>,
    /// Map submaps are exported inside this box (default: the drives' truths ± `margin_m`).
    pub map_bounds: Option<Bounds>,
    pub margin_m: f64,
    /// Drives whose queries no exported map submap or query may come near (the test drive).
    pub exclude: Vec<PathBuf>,
    /// Regions held back from training (a whole test region, not only its drives): no query or
    /// map submap within `exclude_radius_m` of any of these boxes is exported.
    pub exclude_boxes: Vec<Bounds>,
    pub exclude_radius_m: f64,
    /// Without `map_bounds`: export only map submaps within this distance of a query (a band
    /// along the drives, which holds the positives and the nearby hard negatives).
    pub map_band_m: Option<f64>,
    pub input_px: usize,
    pub lut: LabelLut,
    pub parse: ParseOptions,
}

#[derive(Serialize)]
struct QueryEntry {
    drive: String,
    seq: u64,
    truth: [f64; 2],
    split: String,
}

/// What was written.
#[derive(Debug, Serialize)]
pub struct ExportSummary {
    pub queries: usize,
    pub queries_excluded: usize,
    pub map_submaps: usize,
    pub map_submaps_excluded: usize,
    pub bounds: [f64; 4],
}

/// Is `p` within `r` of the box (inside it included)?
fn near_box(p: [f64; 2], b: &Bounds, r: f64) -> bool {
    let dx = (b.min_e - p[0]).max(p[0] - b.max_e).max(0.0);
    let dn = (b.min_n - p[1]).max(p[1] - b.max_n).max(0.0);
    dx.hypot(dn) < r.max(0.0) || (dx == 0.0 && dn == 0.0)
}

fn near_any(p: [f64; 2], points: &[[f64; 2]], r: f64) -> bool {
    points.iter().any(|q| (p[0] - q[0]).hypot(p[1] - q[1]) < r)
}

/// "Is a point within `r` of any of these?" over a hash grid of cell `r` (3 × 3 cells per test).
struct NearIndex {
    r: f64,
    cells: std::collections::HashMap<(i64, i64), Vec<[f64; 2]>>,
}

impl NearIndex {
    fn new(points: &[[f64; 2]], r: f64) -> Self {
        let r = r.max(1e-9);
        let mut cells: std::collections::HashMap<(i64, i64), Vec<[f64; 2]>> = Default::default();
        for p in points {
            cells.entry(((p[0] / r).floor() as i64, (p[1] / r).floor() as i64)).or_default().push(*p);
        }
        Self { r, cells }
    }

    fn near(&self, p: [f64; 2]) -> bool {
        let (cx, cy) = ((p[0] / self.r).floor() as i64, (p[1] / self.r).floor() as i64);
        (cx - 1..=cx + 1).any(|x| {
            (cy - 1..=cy + 1).any(|y| self.cells.get(&(x, y)).is_some_and(|v| near_any(p, v, self.r)))
        })
    }
}

fn write_images(path: &Path, images: impl Iterator<Item = Vec<u8>>) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    for img in images {
        w.write_all(&img)?;
    }
    w.flush()?;
    Ok(())
}

/// Writes `queries.u8`/`queries.json` and `map.u8`/`map.json` into `out`.
pub fn export(raster: &SemanticRaster, o: &ExportOptions, out: &Path) -> anyhow::Result<ExportSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut excluded_pts = Vec::new();
    for e in &o.exclude {
        let (m, _) = DriveManifest::load(e)?;
        excluded_pts.extend(m.queries.iter().map(|q| [q.truth.x, q.truth.y]));
    }
    let near_drives = NearIndex::new(&excluded_pts, o.exclude_radius_m);
    let excluded = |p: [f64; 2]| {
        near_drives.near(p) || o.exclude_boxes.iter().any(|b| near_box(p, b, o.exclude_radius_m))
    };
    let bev = BevParams::with_px(o.input_px);
    let mut entries = Vec::new();
    let mut images = Vec::new();
    let mut queries_excluded = 0;
    let mut truths = Vec::new();
    for d in &o.drives {
        if d.split != "train" && d.split != "val" {
            bail!("split {:?}: use train or val", d.split);
        }
        let (m, dir) = DriveManifest::load(&d.dir)?;
        if m.epsg != raster.crs.epsg() {
            bail!(
                "drive {} is in EPSG:{}, the raster in EPSG:{}",
                d.dir.display(),
                m.epsg,
                raster.crs.epsg()
            );
        }
        for q in &m.queries {
            let truth = [q.truth.x, q.truth.y];
            if excluded(truth) {
                queries_excluded += 1;
                continue;
            }
            let cloud = q.read_cloud(&dir, &o.parse)?;
            let (img, _) = bev_from_points(&cloud.cloud, q.mag_yaw, &o.lut, &bev)
                .with_context(|| format!("{} query {}", d.dir.display(), q.seq))?;
            images.push(img.data);
            truths.push(truth);
            entries.push(QueryEntry { drive: m.name.clone(), seq: q.seq, truth, split: d.split.clone() });
        }
    }
    if entries.is_empty() {
        bail!("no query left to export");
    }
    write_images(&out.join("queries.u8"), images.into_iter())?;
    std::fs::write(
        out.join("queries.json"),
        serde_json::to_string(&serde_json::json!({"px": o.input_px, "queries": entries}))?,
    )?;

    let params = SubmapParams::default();
    // The submap centres of a band lie within the band of a query: pad the box by the band too.
    let pad = o.margin_m.max(o.map_band_m.unwrap_or(0.0)) + params.submap_m / 2.0;
    let b = o.map_bounds.unwrap_or_else(|| Bounds {
        min_e: truths.iter().map(|t| t[0]).fold(f64::MAX, f64::min) - pad,
        min_n: truths.iter().map(|t| t[1]).fold(f64::MAX, f64::min) - pad,
        max_e: truths.iter().map(|t| t[0]).fold(f64::MIN, f64::max) + pad,
        max_n: truths.iter().map(|t| t[1]).fold(f64::MIN, f64::max) + pad,
    });
    let area = raster.crop(&b).context("the map box does not overlap the raster")?;
    let all = grid_centres(&area, &params);
    let band = match (o.map_bounds, o.map_band_m) {
        (None, Some(m)) => Some(NearIndex::new(&truths, m)),
        _ => None,
    };
    let all: Vec<_> = all.into_iter().filter(|c| band.as_ref().is_none_or(|b| b.near([c.e, c.n]))).collect();
    let (kept, dropped): (Vec<&l2rsi_core::submap::SubmapCentre>, Vec<_>) =
        all.iter().partition(|c| !excluded([c.e, c.n]));
    // Cut from the full raster so submaps at the box edge see past it, as at import.
    write_images(
        &out.join("map.u8"),
        kept.iter().map(|c| cut_submap(raster, c.e, c.n, params.submap_m, o.input_px).data),
    )?;
    let centres: Vec<[f64; 2]> = kept.iter().map(|c| [c.e, c.n]).collect();
    std::fs::write(
        out.join("map.json"),
        serde_json::to_string(&serde_json::json!({
            "px": o.input_px, "submap_m": params.submap_m, "epsg": raster.crs.epsg(), "centres": centres,
        }))?,
    )?;
    Ok(ExportSummary {
        queries: entries.len(),
        queries_excluded,
        map_submaps: kept.len(),
        map_submaps_excluded: dropped.len(),
        bounds: [b.min_e, b.min_n, b.max_e, b.max_n],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use l2rsi_core::drive::{DriveQuery, Pose2, DRIVE_FORMAT};
    use l2rsi_core::lidar::{write_kitti, PointCloud};
    use l2rsi_core::raster::synthetic::{city, CityParams};

    /// A drive of `n` queries going east along northing `n0`, each cloud a few labelled points.
    fn write_drive(dir: &Path, name: &str, start: [f64; 2], n: usize, epsg: u32) {
        std::fs::create_dir_all(dir.join("clouds")).expect("mkdir");
        let mut queries = Vec::new();
        for i in 0..n {
            let mut cloud = PointCloud::with_capacity(3);
            cloud.push([1.0, 0.0, 0.0], 40);
            cloud.push([0.0, 5.0, 2.0], 50);
            cloud.push([-3.0, -3.0, 0.0], 70);
            let (bin, labels) = write_kitti(&cloud);
            let (cb, lb) = (format!("clouds/{i:06}.bin"), format!("clouds/{i:06}.label"));
            std::fs::write(dir.join(&cb), bin).expect("write");
            std::fs::write(dir.join(&lb), labels).expect("write");
            let x = start[0] + 10.0 * i as f64;
            queries.push(DriveQuery {
                seq: i as u64,
                timestamp_s: i as f64,
                cloud: cb,
                labels: lb,
                points: 3,
                truth: Pose2 { x, y: start[1], yaw: 0.0 },
                mag_yaw: 0.3,
                odom: Pose2 { x: 10.0 * i as f64, y: 0.0, yaw: 0.0 },
                distance_m: 10.0 * i as f64,
            });
        }
        DriveManifest {
            format: DRIVE_FORMAT.into(),
            epsg,
            name: name.into(),
            seed: 1,
            params: serde_json::Value::Null,
            queries,
        }
        .save(dir)
        .expect("save");
    }

    /// The synthetic 600 × 400 m city both export tests cut from.
    fn test_city() -> SemanticRaster {
        city(&CityParams { width_m: 600.0, height_m: 400.0, pixel_m: 0.5, seed: 3, ..Default::default() })
    }

    /// Export options for one training drive into the box `b`, 32 px, nothing excluded.
    fn options(train: &Path, b: Bounds) -> ExportOptions {
        ExportOptions {
            drives: vec![DriveInput { dir: train.to_path_buf(), split: "train".into() }],
            map_bounds: Some(b),
            margin_m: 0.0,
            exclude: Vec::new(),
            exclude_boxes: Vec::new(),
            exclude_radius_m: 0.0,
            map_band_m: None,
            input_px: 32,
            lut: LabelLut::default(),
            parse: ParseOptions::default(),
        }
    }

    #[test]
    fn export_writes_bevs_and_map_submaps_away_from_the_test_drive() {
        let raster = test_city();
        let b = raster.bounds();
        let epsg = raster.crs.epsg();
        let tmp = tempfile::tempdir().expect("tempdir");
        let (train, test) = (tmp.path().join("train"), tmp.path().join("test"));
        write_drive(&train, "train", [b.min_e + 100.0, b.min_n + 200.0], 30, epsg);
        // The test drive overlaps the end of the training drive.
        write_drive(&test, "test", [b.min_e + 350.0, b.min_n + 200.0], 5, epsg);
        let opts =
            ExportOptions { exclude: vec![test.clone()], exclude_radius_m: 100.0, ..options(&train, b) };
        let out = tmp.path().join("data");
        let s = export(&raster, &opts, &out).expect("export");
        // Training queries east of 250 m come within 100 m of the test drive (starting at 350 m).
        assert_eq!(s.queries, 16, "{s:?}");
        assert_eq!(s.queries_excluded, 14);
        let q = std::fs::read(out.join("queries.u8")).expect("read");
        assert_eq!(q.len(), 16 * 32 * 32);
        // The exported BEV is the service's BEV of that cloud with the magnetometer yaw.
        let (m, dir) = DriveManifest::load(&train).expect("load");
        let cloud = m.queries[0].read_cloud(&dir, &ParseOptions::default()).expect("cloud");
        let (img, _) =
            bev_from_points(&cloud.cloud, 0.3, &LabelLut::default(), &BevParams::with_px(32)).expect("bev");
        assert_eq!(&q[..32 * 32], &img.data[..]);
        let map: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("map.json")).expect("read")).expect("json");
        let centres = map["centres"].as_array().expect("centres");
        assert_eq!(centres.len(), s.map_submaps);
        assert!(s.map_submaps > 0 && s.map_submaps_excluded > 0, "{s:?}");
        let test_pts: Vec<[f64; 2]> =
            (0..5).map(|i| [b.min_e + 350.0 + 10.0 * i as f64, b.min_n + 200.0]).collect();
        for c in centres {
            let p = [c[0].as_f64().expect("e"), c[1].as_f64().expect("n")];
            assert!(!near_any(p, &test_pts, 100.0), "{p:?} is near the test drive");
        }
        let map_u8 = std::fs::read(out.join("map.u8")).expect("read");
        assert_eq!(map_u8.len(), s.map_submaps * 32 * 32);
        let first = [centres[0][0].as_f64().expect("e"), centres[0][1].as_f64().expect("n")];
        assert_eq!(&map_u8[..32 * 32], &cut_submap(&raster, first[0], first[1], 60.0, 32).data[..]);

        // A band along the drive instead of a box: every submap within 50 m of a kept query.
        let band = ExportOptions { map_bounds: None, map_band_m: Some(50.0), ..opts };
        let s2 = export(&raster, &band, &out).expect("export");
        assert!(s2.map_submaps > 0 && s2.map_submaps < s.map_submaps, "{s2:?} vs {s:?}");
        let kept: Vec<[f64; 2]> =
            (0..16).map(|i| [b.min_e + 100.0 + 10.0 * i as f64, b.min_n + 200.0]).collect();
        let map: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("map.json")).expect("read")).expect("json");
        for c in map["centres"].as_array().expect("centres") {
            let p = [c[0].as_f64().expect("e"), c[1].as_f64().expect("n")];
            assert!(near_any(p, &kept, 50.0), "{p:?} is outside the band");
        }
    }

    #[test]
    fn a_held_back_box_keeps_its_queries_and_submaps_out() {
        let raster = test_city();
        let b = raster.bounds();
        let tmp = tempfile::tempdir().expect("tempdir");
        let train = tmp.path().join("train");
        // 30 queries every 10 m from 100 m to 390 m east of the raster's west edge.
        write_drive(&train, "train", [b.min_e + 100.0, b.min_n + 200.0], 30, raster.crs.epsg());
        // A box from 300 m east onwards, with a 50 m margin: queries east of 250 m are held back.
        let held = Bounds { min_e: b.min_e + 300.0, min_n: b.min_n, max_e: b.max_e, max_n: b.max_n };
        let opts = ExportOptions { exclude_boxes: vec![held], exclude_radius_m: 50.0, ..options(&train, b) };
        let out = tmp.path().join("data");
        let s = export(&raster, &opts, &out).expect("export");
        assert_eq!((s.queries, s.queries_excluded), (16, 14), "{s:?}");
        let map: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("map.json")).expect("read")).expect("json");
        let centres = map["centres"].as_array().expect("centres");
        assert!(!centres.is_empty() && s.map_submaps_excluded > 0, "{s:?}");
        for c in centres {
            let e = c[0].as_f64().expect("e");
            assert!(e <= b.min_e + 250.0, "submap at {e} is within 50 m of the held-back box");
        }
        assert!(near_box([b.min_e + 400.0, b.min_n + 10.0], &held, 0.0), "inside counts");
        assert!(!near_box([b.min_e + 240.0, b.min_n + 10.0], &held, 50.0));
    }
}
