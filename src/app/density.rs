//! The density a session's refiner holds now, on a grid, for dashboards: STPE's `P_t` (paper
//! eq. 9: the window's mixtures shifted by `Δ_j = p̂_t − p̂_j` and averaged), or PF's particles
//! as a normalised histogram.

use super::{AppError, Service};
use crate::refine::stpe::subsample;
use crate::refine::{FilterState, RefineParams, SessionState};
use serde::Serialize;
use utoipa::ToSchema;

/// Most cells a density request may ask for.
const MAX_CELLS: usize = 512 * 512;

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
        let img = crate::bev::SemanticImage {
            width: self.width,
            height: self.height,
            data: self.values.iter().map(|v| (v * scale).round().clamp(0.0, 255.0) as u8).collect(),
        };
        crate::bev::png::encode_class_png(&img)
    }
}

/// `P_t(x, y)` (eq. 9) at arbitrary points, from an STPE state after its last step.
pub fn stpe_density(state: &SessionState, params: &RefineParams, points: &[[f64; 2]]) -> Vec<f64> {
    let FilterState::Stpe(st) = &state.filter else { return vec![0.0; points.len()] };
    let n = st.window.len();
    if n == 0 {
        return vec![0.0; points.len()];
    }
    let used = subsample(n, params.lambda);
    let pt = state.track.pos;
    let mut out = vec![0.0; points.len()];
    for &j in &used {
        let q = &st.window[j];
        let shift = [pt[0] - q.pos[0], pt[1] - q.pos[1]];
        for c in &q.comps {
            let mu = [c.mu[0] + shift[0], c.mu[1] + shift[1]];
            let (ix, iy) = (1.0 / (2.0 * c.sigma[0] * c.sigma[0]), 1.0 / (2.0 * c.sigma[1] * c.sigma[1]));
            for (o, p) in out.iter_mut().zip(points) {
                let (dx, dy) = (p[0] - mu[0], p[1] - mu[1]);
                *o += c.a * (-(dx * dx) * ix - dy * dy * iy).exp();
            }
        }
    }
    let k = used.len() as f64;
    out.iter_mut().for_each(|v| *v /= k);
    out
}

impl Service {
    pub async fn session_density(
        &self,
        id: &str,
        bbox: Option<[f64; 4]>,
        cell_m: f64,
    ) -> Result<DensityGrid, AppError> {
        let rec = self.session(id).await?;
        let map = self.store.get_map(&rec.map_name).await?;
        let epsg = map.map(|m| m.epsg).unwrap_or(0);
        let state: SessionState = serde_json::from_slice(&rec.state)
            .map_err(|e| AppError::internal(format!("stored session state is unreadable: {e}")))?;
        let params: RefineParams =
            serde_json::from_str(&rec.params).map_err(|e| AppError::internal(e.to_string()))?;
        if !(cell_m.is_finite() && cell_m >= 0.5) {
            return Err(AppError::unprocessable("bad_cell", "cell_m must be at least 0.5"));
        }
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
        if !(min_e.is_finite() && min_n.is_finite() && max_e > min_e && max_n > min_n) {
            return Err(AppError::unprocessable("bad_bbox", "bbox must be finite with min < max"));
        }
        let width = ((max_e - min_e) / cell_m).ceil() as usize;
        let height = ((max_n - min_n) / cell_m).ceil() as usize;
        if width * height > MAX_CELLS {
            return Err(AppError::unprocessable(
                "bbox_too_large",
                format!("{width}×{height} cells; at most {MAX_CELLS}: use a larger cell_m or a smaller bbox"),
            ));
        }
        let values: Vec<f32> = match &state.filter {
            FilterState::Stpe(_) => {
                let points: Vec<[f64; 2]> = (0..height)
                    .flat_map(|r| {
                        (0..width).map(move |c| {
                            [min_e + (c as f64 + 0.5) * cell_m, max_n - (r as f64 + 0.5) * cell_m]
                        })
                    })
                    .collect();
                stpe_density(&state, &params, &points).into_iter().map(|v| v as f32).collect()
            }
            FilterState::Pf(pf) => {
                let mut v = vec![0f32; width * height];
                for p in &pf.particles {
                    let (c, r) = ((p[0] - min_e) / cell_m, (max_n - p[1]) / cell_m);
                    if c >= 0.0 && r >= 0.0 && (c as usize) < width && (r as usize) < height {
                        v[r as usize * width + c as usize] += 1.0;
                    }
                }
                v
            }
            FilterState::None => {
                return Err(AppError::unprocessable(
                    "no_density",
                    "a session with refiner `none` has no density",
                ))
            }
        };
        let max = values.iter().cloned().fold(0.0f32, f32::max);
        Ok(DensityGrid { epsg, min_e, max_n, cell_m, width, height, values, max })
    }
}
