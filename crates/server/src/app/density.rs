//! The density a session's refiner holds now, on a grid, for dashboards: STPE's `P_t` (paper
//! eq. 9: the window's mixtures shifted by `Δ_j = p̂_t − p̂_j` and averaged), or PF's particles
//! as a normalised histogram.

use super::{AppError, Service};
use l2rsi_core::refine::stpe::subsample;
use l2rsi_core::refine::{FilterState, RefineParams, SessionState};
use serde::Serialize;
use utoipa::ToSchema;

/// Most cells a density request may ask for.
const MAX_CELLS: usize = 512 * 512;
/// Most `exp` terms (cells × mixture components) one STPE density request may evaluate:
/// about a second of one core.
const MAX_DENSITY_TERMS: f64 = 2e8;

#[derive(Debug, Serialize, ToSchema)]
pub struct DensityGrid {
    pub epsg: u32,
    /// West edge of column 0 and north edge of row 0 (map CRS, m).
    pub min_e: f64,
    pub max_n: f64,
    pub cell_m: f64,
    pub width: usize,
    pub height: usize,
    /// Row-major, row 0 = north; STPE: `P_t` at cell centres; PF: particles per cell.
    pub values: Vec<f32>,
    pub max: f32,
}

impl DensityGrid {
    /// Grayscale PNG scaled so the densest cell is white.
    pub fn to_png(&self) -> Vec<u8> {
        let scale = if self.max > 0.0 { 255.0 / self.max } else { 0.0 };
        let img = l2rsi_core::bev::SemanticImage {
            width: self.width,
            height: self.height,
            data: self.values.iter().map(|v| (v * scale).round().clamp(0.0, 255.0) as u8).collect(),
        };
        l2rsi_core::bev::png::encode_class_png(&img)
    }
}

/// The grid's values (CPU work: at most [`MAX_CELLS`] cells × the window's components).
fn density_values(
    state: &SessionState,
    lambda: f64,
    [min_e, max_n]: [f64; 2],
    cell_m: f64,
    width: usize,
    height: usize,
) -> Result<Vec<f32>, AppError> {
    Ok(match &state.filter {
        FilterState::Stpe(_) | FilterState::StpeRecover(_) => {
            let points: Vec<[f64; 2]> = (0..height)
                .flat_map(|r| {
                    (0..width)
                        .map(move |c| [min_e + (c as f64 + 0.5) * cell_m, max_n - (r as f64 + 0.5) * cell_m])
                })
                .collect();
            stpe_density(state, lambda, &points).into_iter().map(|v| v as f32).collect()
        }
        FilterState::Pf(pf) => {
            let mut v = vec![0f32; width * height];
            for p in &pf.particles {
                let (c, r) = ((p[0] - min_e) / cell_m, (max_n - p[1]) / cell_m);
                // Particles are finite (the filter's inputs are); NaN fails both tests.
                if (0.0..width as f64).contains(&c) && (0.0..height as f64).contains(&r) {
                    v[r as usize * width + c as usize] += 1.0;
                }
            }
            v
        }
        FilterState::None => {
            return Err(AppError::unprocessable("no_density", "a session with refiner `none` has no density"))
        }
    })
}

/// Components of the used queries of an STPE state with window λ `lambda` (0 for other
/// refiners).
fn stpe_component_count(state: &SessionState, lambda: f64) -> usize {
    let Some(st) = state.filter.stpe_window() else { return 0 };
    subsample(st.window.len(), lambda).iter().map(|&j| st.window[j].comps.len()).sum()
}

/// `P_t(x, y)` (eq. 9) at arbitrary points, from an STPE state after its last step, whose
/// window λ is `lambda` ([`RefineParams::window_lambda`]).
pub fn stpe_density(state: &SessionState, lambda: f64, points: &[[f64; 2]]) -> Vec<f64> {
    let Some(st) = state.filter.stpe_window() else { return vec![0.0; points.len()] };
    l2rsi_core::refine::stpe::density(&st.window, lambda, points)
}

/// Columns and rows of a density grid over `bbox` with `cell_m` cells, computed in f64 and
/// checked before anything is allocated: non-finite or inverted boxes, tiny or huge cells and
/// more than [`MAX_CELLS`] cells are 422, never a wrapped product.
pub fn grid_size(bbox: [f64; 4], cell_m: f64) -> Result<(usize, usize), AppError> {
    if !(cell_m.is_finite() && (0.5..=100_000.0).contains(&cell_m)) {
        return Err(AppError::unprocessable("bad_cell", "cell_m must be a number from 0.5 to 100000"));
    }
    let [min_e, min_n, max_e, max_n] = bbox;
    let finite = [min_e, min_n, max_e, max_n].iter().all(|v| v.is_finite() && v.abs() <= 1e8);
    if !(finite && max_e > min_e && max_n > min_n) {
        return Err(AppError::unprocessable("bad_bbox", "bbox must be finite (|v| ≤ 1e8 m) with min < max"));
    }
    let (w, h) = (((max_e - min_e) / cell_m).ceil(), ((max_n - min_n) / cell_m).ceil());
    // w and h are finite and positive here, so the product compares (no NaN).
    if w * h > MAX_CELLS as f64 {
        return Err(AppError::unprocessable(
            "bbox_too_large",
            format!("{w}×{h} cells; at most {MAX_CELLS}: use a larger cell_m or a smaller bbox"),
        ));
    }
    Ok((w as usize, h as usize))
}

impl Service {
    pub async fn session_density(
        &self,
        id: &str,
        bbox: Option<[f64; 4]>,
        cell_m: f64,
    ) -> Result<DensityGrid, AppError> {
        let rec = self.session_with_window(id).await?;
        let map = self.store.get_map(&rec.map_name).await?;
        let epsg = map.as_ref().map_or(0, |m| m.epsg);
        let state = super::session_state::decode(&rec.state, &rec.window_rows)?;
        let params: RefineParams =
            serde_json::from_str(&rec.params).map_err(|e| AppError::internal(e.to_string()))?;
        // What the session's refiner sums on this map (eq. 9).
        let lambda = map.as_ref().map_or(params.lambda, |m| {
            params.window_lambda(state.refiner(), m.submap_count, m.params.stride_m)
        });
        let [min_e, min_n, max_e, max_n] = match bbox {
            Some(b) => b,
            None => {
                let last: Option<super::sessions::QueryResult> =
                    rec.last_result.as_deref().and_then(|s| serde_json::from_str(s).ok());
                let Some(est) = last.and_then(|r| r.estimate) else {
                    return Err(AppError::unprocessable("no_estimate", "no query yet: give a bbox"));
                };
                [est.easting - 300.0, est.northing - 300.0, est.easting + 300.0, est.northing + 300.0]
            }
        };
        let (width, height) = grid_size([min_e, min_n, max_e, max_n], cell_m)?;
        let components = stpe_component_count(&state, lambda);
        let terms = (width * height) as f64 * components as f64;
        if terms > MAX_DENSITY_TERMS {
            return Err(AppError::unprocessable(
                "density_too_expensive",
                format!(
                    "{width}×{height} cells × {components} mixture components is more than {MAX_DENSITY_TERMS:e} terms: \
                     use a larger cell_m or a smaller bbox"
                ),
            ));
        }
        let values = self
            .compute
            .run(move || density_values(&state, lambda, [min_e, max_n], cell_m, width, height))
            .await??;
        let max = values.iter().cloned().fold(0.0f32, f32::max);
        Ok(DensityGrid { epsg, min_e, max_n, cell_m, width, height, values, max })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_sizes_are_checked_before_allocating() {
        assert_eq!(grid_size([0.0, 0.0, 100.0, 50.0], 10.0).unwrap(), (10, 5));
        // The product that wrapped in usize: 4294967296² cells.
        let huge = grid_size([0.0, 0.0, 42_949_672_960.0, 42_949_672_960.0], 10.0).unwrap_err();
        assert_eq!(huge.code, "bad_bbox");
        assert_eq!(grid_size([0.0, 0.0, 1e8, 1e8], 10.0).unwrap_err().code, "bbox_too_large");
        assert_eq!(grid_size([0.0, 0.0, f64::INFINITY, 1.0], 10.0).unwrap_err().code, "bad_bbox");
        assert_eq!(grid_size([0.0, 0.0, f64::NAN, 1.0], 10.0).unwrap_err().code, "bad_bbox");
        assert_eq!(grid_size([5.0, 0.0, 1.0, 1.0], 10.0).unwrap_err().code, "bad_bbox");
        assert_eq!(grid_size([0.0, 0.0, 1.0, 1.0], f64::NAN).unwrap_err().code, "bad_cell");
        assert_eq!(grid_size([0.0, 0.0, 1.0, 1.0], 0.0).unwrap_err().code, "bad_cell");
        assert_eq!(grid_size([0.0, 0.0, 5120.0, 5120.0], 10.0).unwrap(), (512, 512));
    }
}
