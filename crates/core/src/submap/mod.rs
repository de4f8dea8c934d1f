//! Cutting map submaps from a semantic raster (SPEC §3): `d = 60 m` squares on a 20 m grid of
//! centres aligned to multiples of 20 m in the map CRS, kept only where the central
//! 30 m × 30 m holds road.

use crate::bev::SemanticImage;
use crate::raster::SemanticRaster;
use crate::semantics::ROAD;
use serde::{Deserialize, Serialize};

/// Submap geometry shared by import and queries.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SubmapParams {
    /// Side of a submap in metres (`d`).
    pub submap_m: f64,
    /// Spacing of the grid of centres in metres.
    pub stride_m: f64,
    /// Side of the central square that must hold road, in metres.
    pub road_core_m: f64,
}

impl Default for SubmapParams {
    fn default() -> Self {
        Self { submap_m: 60.0, stride_m: 20.0, road_core_m: 30.0 }
    }
}

/// A submap centre on the map grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SubmapCentre {
    /// Easting of the centre, metres, map CRS (a multiple of `stride_m`, contracts §3).
    pub e: f64,
    /// Northing of the centre, metres, map CRS (a multiple of `stride_m`, contracts §3).
    pub n: f64,
}

/// Samples the `submap_m × submap_m` square centred on `(centre_e, centre_n)` into a north-up
/// `px × px` image by nearest class (cell centres sampled); outside the raster is unknown (0).
pub fn cut_submap(
    raster: &SemanticRaster,
    centre_e: f64,
    centre_n: f64,
    submap_m: f64,
    px: usize,
) -> SemanticImage {
    let mut img = SemanticImage::empty(px, px);
    let cell = submap_m / px as f64;
    let west = centre_e - submap_m / 2.0;
    let north = centre_n + submap_m / 2.0;
    let t = raster.transform;
    // Column/row lookups are separable on a north-up raster: precompute them once.
    let cols: Vec<Option<usize>> = (0..px)
        .map(|c| {
            let e = west + (c as f64 + 0.5) * cell;
            let x = ((e - t.origin_e) / t.pixel_w).floor();
            (x >= 0.0 && (x as usize) < raster.width).then_some(x as usize)
        })
        .collect();
    for r in 0..px {
        let n = north - (r as f64 + 0.5) * cell;
        let y = ((t.origin_n - n) / t.pixel_h).floor();
        if y < 0.0 || y as usize >= raster.height {
            continue;
        }
        let row = &raster.data[y as usize * raster.width..(y as usize + 1) * raster.width];
        for (c, col) in cols.iter().enumerate() {
            if let Some(x) = col {
                img.data[r * px + c] = row[*x];
            }
        }
    }
    img
}

/// Whether the central `core_m × core_m` square around a centre holds at least one road pixel.
pub fn core_has_road(raster: &SemanticRaster, centre_e: f64, centre_n: f64, core_m: f64) -> bool {
    let t = raster.transform;
    let half = core_m / 2.0;
    let (c0, r0) = t.to_pixel(centre_e - half, centre_n + half);
    let (c1, r1) = t.to_pixel(centre_e + half, centre_n - half);
    // Pixels whose centres fall inside the core square.
    let c0 = (c0 - 0.5).ceil().max(0.0) as usize;
    let r0 = (r0 - 0.5).ceil().max(0.0) as usize;
    let c1 = ((c1 - 0.5).floor() as i64).min(raster.width as i64 - 1);
    let r1 = ((r1 - 0.5).floor() as i64).min(raster.height as i64 - 1);
    if c1 < c0 as i64 || r1 < r0 as i64 {
        return false;
    }
    (r0..=r1 as usize)
        .any(|r| raster.data[r * raster.width + c0..=r * raster.width + c1 as usize].contains(&ROAD))
}

/// All grid centres whose full submap lies inside the raster and whose core holds road,
/// in row-major order from the north-west (deterministic for a given raster).
pub fn grid_centres(raster: &SemanticRaster, params: &SubmapParams) -> Vec<SubmapCentre> {
    let b = raster.bounds();
    let half = params.submap_m / 2.0;
    let s = params.stride_m;
    // A tiny tolerance keeps a submap whose edge lies exactly on the raster edge.
    let eps = 1e-6;
    let e_first = ((b.min_e + half - eps) / s).ceil() as i64;
    let e_last = ((b.max_e - half + eps) / s).floor() as i64;
    let n_first = ((b.min_n + half - eps) / s).ceil() as i64;
    let n_last = ((b.max_n - half + eps) / s).floor() as i64;
    let mut out = Vec::new();
    for j in (n_first..=n_last).rev() {
        for i in e_first..=e_last {
            let (e, n) = (i as f64 * s, j as f64 * s);
            if core_has_road(raster, e, n, params.road_core_m) {
                out.push(SubmapCentre { e, n });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::UtmCrs;
    use crate::raster::GeoTransform;

    /// 200 m × 100 m at 1 m/px, west edge at e=1000, north edge at n=5100.
    fn raster_with_road_column(road_e: f64) -> SemanticRaster {
        let (w, h) = (200, 100);
        let mut data = vec![0u8; w * h];
        let col = (road_e - 1000.0) as usize;
        for r in 0..h {
            data[r * w + col] = ROAD;
        }
        SemanticRaster {
            width: w,
            height: h,
            data,
            transform: GeoTransform { origin_e: 1000.0, origin_n: 5100.0, pixel_w: 1.0, pixel_h: 1.0 },
            crs: UtmCrs { zone: 32, north: true },
        }
    }

    #[test]
    fn grid_is_aligned_and_filtered_by_road_core() {
        // Full submaps fit for centres e in [1030, 1170], n in [5030, 5070]: e ∈ {1040..1160},
        // n ∈ {5040, 5060}. A road at e = 1100.5 (pixel column 100) lies within 15 m of centres
        // 1100 (dist 0.5), 1080 (20.5: no), 1120 (19.5: no) → only e = 1100 survives.
        let raster = raster_with_road_column(1100.0);
        let centres = grid_centres(&raster, &SubmapParams::default());
        assert_eq!(
            centres,
            vec![SubmapCentre { e: 1100.0, n: 5060.0 }, SubmapCentre { e: 1100.0, n: 5040.0 }]
        );
        // Road at e = 1114.5: within 15 m of 1100 (14.5) and of 1120 (5.5).
        let raster = raster_with_road_column(1114.0);
        let es: Vec<f64> = grid_centres(&raster, &SubmapParams::default()).iter().map(|c| c.e).collect();
        assert_eq!(es, vec![1100.0, 1120.0, 1100.0, 1120.0]);
        // Without road nothing is kept.
        let mut raster = raster_with_road_column(1100.0);
        raster.data.iter_mut().for_each(|v| *v = 3);
        assert!(grid_centres(&raster, &SubmapParams::default()).is_empty());
    }

    #[test]
    fn cut_is_north_up_and_centred() {
        let raster = raster_with_road_column(1100.0);
        let img = cut_submap(&raster, 1100.0, 5060.0, 60.0, 60);
        // Road pixel column 100 covers e ∈ [1100, 1101) → image column 30 (e ∈ [1100, 1101)).
        for r in 0..60 {
            assert_eq!(img.get(30, r), ROAD);
            assert_eq!(img.get(29, r), 0);
        }
        // Outside the raster reads unknown.
        let img = cut_submap(&raster, 1100.0, 5100.0, 60.0, 60);
        assert_eq!(img.get(30, 0), 0);
        assert_eq!(img.get(30, 59), ROAD);
    }
}
