//! Semantic images (class-index rasters) as the encoder sees them, and the
//! heading rotation that turns a vehicle-frame BEV into a north-up one (SPEC §3).

pub mod png;

use crate::semantics::NUM_CLASSES;

/// A square-or-rectangular image of class indices, row-major, row 0 first.
/// For encoder input it is north-up: row 0 = north edge, column 0 = west edge.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SemanticImage {
    /// Columns, pixels.
    pub width: usize,
    /// Rows, pixels.
    pub height: usize,
    /// Class indices (contracts §1), `width × height` bytes, row-major.
    pub data: Vec<u8>,
}

/// Why a [`SemanticImage`] was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ImageError {
    /// The image is not the square size the caller requires.
    #[error("image is {width}×{height} px but must be {expected}×{expected} px")]
    WrongSize {
        /// Actual width, pixels.
        width: usize,
        /// Actual height, pixels.
        height: usize,
        /// Required side, pixels.
        expected: usize,
    },
    /// A pixel holds a value that is not a class index (contracts §1).
    #[error("pixel ({x}, {y}) holds class {value}; classes are 0..={max}")]
    ClassOutOfRange {
        /// Column of the first bad pixel.
        x: usize,
        /// Row of the first bad pixel.
        y: usize,
        /// The value found there.
        value: u8,
        /// Largest valid class index.
        max: u8,
    },
    /// The data buffer does not hold `width × height` bytes.
    #[error("image data holds {got} bytes, expected {expected}")]
    DataLength {
        /// Bytes given.
        got: usize,
        /// Bytes required (`width × height`).
        expected: usize,
    },
}

impl SemanticImage {
    /// Wraps row-major class data; refuses a buffer that is not `width × height` bytes long.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self, ImageError> {
        if data.len() != width * height {
            return Err(ImageError::DataLength { got: data.len(), expected: width * height });
        }
        Ok(Self { width, height, data })
    }

    /// An all-unknown (class 0) image.
    pub fn empty(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0; width * height] }
    }

    /// Class at column `x`, row `y`; panics outside the image.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }

    /// Sets the class at column `x`, row `y`; panics outside the image.
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: u8) {
        self.data[y * self.width + x] = v;
    }

    /// Refuses class values outside `0..NUM_CLASSES`, naming the first bad pixel.
    pub fn validate_classes(&self) -> Result<(), ImageError> {
        if let Some(i) = self.data.iter().position(|&v| v as usize >= NUM_CLASSES) {
            return Err(ImageError::ClassOutOfRange {
                x: i % self.width,
                y: i / self.width,
                value: self.data[i],
                max: (NUM_CLASSES - 1) as u8,
            });
        }
        Ok(())
    }

    /// Refuses an image that is not exactly `px × px`.
    pub fn require_square(&self, px: usize) -> Result<(), ImageError> {
        if self.width != px || self.height != px {
            return Err(ImageError::WrongSize { width: self.width, height: self.height, expected: px });
        }
        Ok(())
    }

    /// Share of each class among all pixels.
    pub fn class_shares(&self) -> [f64; NUM_CLASSES] {
        let mut counts = [0usize; NUM_CLASSES];
        for &v in &self.data {
            if (v as usize) < NUM_CLASSES {
                counts[v as usize] += 1;
            }
        }
        let n = self.data.len().max(1) as f64;
        counts.map(|c| c as f64 / n)
    }

    /// Nearest-neighbour resample to `px × px` (same footprint).
    pub fn resample(&self, px: usize) -> SemanticImage {
        if self.width == px && self.height == px {
            return self.clone();
        }
        let mut out = SemanticImage::empty(px, px);
        for r in 0..px {
            let sy = (((r as f64 + 0.5) * self.height as f64 / px as f64) as usize).min(self.height - 1);
            for c in 0..px {
                let sx = (((c as f64 + 0.5) * self.width as f64 / px as f64) as usize).min(self.width - 1);
                out.data[r * px + c] = self.data[sy * self.width + sx];
            }
        }
        out
    }

    /// Turns a heading-up BEV (row 0 = ahead, column 0 = the vehicle's left, centred on the
    /// vehicle) into a north-up image, given the vehicle yaw in ENU (0 = east, CCW positive).
    /// Nearest neighbour; cells that fall outside the source become unknown (0).
    pub fn heading_up_to_north_up(&self, yaw: f64) -> SemanticImage {
        self.rotate_view(yaw, true)
    }

    /// The inverse of [`Self::heading_up_to_north_up`]: what a vehicle with this yaw would
    /// see of a north-up image (used by tests and the simulator).
    pub fn north_up_to_heading_up(&self, yaw: f64) -> SemanticImage {
        self.rotate_view(yaw, false)
    }

    fn rotate_view(&self, yaw: f64, to_north_up: bool) -> SemanticImage {
        let (w, h) = (self.width, self.height);
        let mut out = SemanticImage::empty(w, h);
        // Output cell centres are `(u, v)` in "right, up" image units about the centre; `body`
        // axes are the vehicle's (x forward, y left), ENU is (east, north): north-up = (E, N),
        // heading-up = (-y, x). Each source coordinate is a sum of two products, one of the
        // column's `u` and one of the row's `v`, so the products are taken once per column and
        // once per row and only added per pixel: the same roundings, the same pixels as
        // rotating every cell (the tests compare both forms bit for bit).
        let (s, c) = yaw.sin_cos();
        let cx = w as f64 / 2.0;
        // Per column `(p, q)` and per row `(p, q)`: the source pixel is at `(su, sv)` about the
        // centre, north-up su = −(q_col + q_row), sv = p_col + p_row (ENU → body:
        // x = u cos + v sin, y = −u sin + v cos, source = (−y, x)); heading-up
        // su = p_row − p_col, sv = q_row + q_col (source ENU = R(yaw) · (v, −u)).
        let column_terms: Vec<(f64, f64)> = (0..w)
            .map(|col| {
                let u = col as f64 + 0.5 - cx;
                if to_north_up {
                    (u * c, -u * s)
                } else {
                    (-u * s, -u * c)
                }
            })
            .collect();
        sample_rotated(&self.data, &mut out.data, (w, h), &column_terms, (s, c), to_north_up);
        out
    }

    /// One-hot encoding `[NUM_CLASSES, H, W]` appended to `out` (encoder input, SPEC §4); a
    /// value past the last class counts as the last class.
    pub fn one_hot_into(&self, out: &mut Vec<f32>) {
        one_hot_planes(&self.data, out);
    }
}

/// `SemanticImage::one_hot_into` on the image's pixels. Also compiled for AVX2 and picked at run
/// time (eight comparisons per instruction instead of four); the values are the same either way.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn one_hot_planes(pixels: &[u8], out: &mut Vec<f32>) {
    out.reserve(NUM_CLASSES * pixels.len());
    // One pass per plane writes each value once (no zero fill, then scattered ones).
    for k in 0..NUM_CLASSES as u8 {
        let last = usize::from(k) == NUM_CLASSES - 1;
        out.extend(pixels.iter().map(|&v| f32::from(u8::from(v == k || (last && v > k)))));
    }
}

/// The per-pixel part of `SemanticImage::rotate_view`: each output row of `out` (`w × h`) takes
/// the source pixel its rotated centre falls in. Also compiled for AVX2 and picked at run time
/// (the coordinate arithmetic vectorises); the same operations in the same order, the same pixels.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn sample_rotated(
    src: &[u8],
    out: &mut [u8],
    (w, h): (usize, usize),
    column_terms: &[(f64, f64)],
    (s, c): (f64, f64),
    to_north_up: bool,
) {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    for (r, out_row) in out.chunks_exact_mut(w.max(1)).take(h).enumerate() {
        let v = cy - (r as f64 + 0.5);
        let (pr, qr) = if to_north_up { (v * s, v * c) } else { (v * c, v * s) };
        for (cell, &(pc, qc)) in out_row.iter_mut().zip(column_terms) {
            let (su, sv) = if to_north_up { (-(qc + qr), pc + pr) } else { (pr - pc, qr + qc) };
            // The source pixel is ⌊·⌋ of these. For a value ≥ 0 (NaN is not) that is the
            // truncating cast, and ⌊v⌋ ≥ 0 exactly when v ≥ 0: no call to libm's `floor`
            // (the baseline x86-64 target has no rounding instruction), same pixels.
            let (sc, sr) = (su + cx, cy - sv);
            if sc >= 0.0 && sr >= 0.0 && (sc as usize) < w && (sr as usize) < h {
                *cell = src[sr as usize * w + sc as usize];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(px: usize) -> SemanticImage {
        let mut img = SemanticImage::empty(px, px);
        for r in 0..px {
            for c in 0..px {
                img.set(c, r, ((r / 4 + c / 3) % 5) as u8);
            }
        }
        img
    }

    /// The scalar form the rotation was first written in (ENU → body: x = E cos + N sin,
    /// y = −E sin + N cos): the nalgebra form must give the same pixels, bit for bit.
    fn rotate_view_scalar(img: &SemanticImage, yaw: f64, to_north_up: bool) -> SemanticImage {
        let (w, h) = (img.width, img.height);
        let mut out = SemanticImage::empty(w, h);
        let (s, c) = yaw.sin_cos();
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        for r in 0..h {
            for col in 0..w {
                let u = col as f64 + 0.5 - cx;
                let v = cy - (r as f64 + 0.5);
                let (su, sv) = if to_north_up {
                    let x = u * c + v * s;
                    let y = -u * s + v * c;
                    (-y, x)
                } else {
                    let (x, y) = (v, -u);
                    (x * c - y * s, x * s + y * c)
                };
                let sc = (su + cx).floor();
                let sr = (cy - sv).floor();
                if sc >= 0.0 && sr >= 0.0 && (sc as usize) < w && (sr as usize) < h {
                    out.data[r * w + col] = img.data[sr as usize * w + sc as usize];
                }
            }
        }
        out
    }

    /// The nalgebra form the rotation had before it was made separable (shipped until
    /// 2026-12-22): the separable form must give its pixels, bit for bit.
    fn rotate_view_nalgebra(img: &SemanticImage, yaw: f64, to_north_up: bool) -> SemanticImage {
        use nalgebra::{Rotation2, Vector2};
        let (w, h) = (img.width, img.height);
        let mut out = SemanticImage::empty(w, h);
        let body_to_enu = Rotation2::new(yaw);
        let enu_to_body = body_to_enu.inverse();
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        for r in 0..h {
            for col in 0..w {
                let out_cell = Vector2::new(col as f64 + 0.5 - cx, cy - (r as f64 + 0.5));
                let src = if to_north_up {
                    let body = enu_to_body * out_cell;
                    Vector2::new(-body.y, body.x)
                } else {
                    body_to_enu * Vector2::new(out_cell.y, -out_cell.x)
                };
                let (sc, sr) = (src.x + cx, cy - src.y);
                if sc >= 0.0 && sr >= 0.0 && (sc as usize) < w && (sr as usize) < h {
                    out.data[r * w + col] = img.data[sr as usize * w + sc as usize];
                }
            }
        }
        out
    }

    #[test]
    fn rotation_matches_its_scalar_form_exactly() {
        let square = pattern(128);
        let mut wide = SemanticImage::empty(37, 20);
        for (i, v) in wide.data.iter_mut().enumerate() {
            *v = (i % 7 % 5) as u8;
        }
        let quarter = std::f64::consts::FRAC_PI_2;
        let yaws = (0..720).map(|k| (&square, -7.0 + k as f64 * 0.0194));
        let quarters = (-8..=8).map(|k| (&square, k as f64 * quarter));
        let odd_sizes = (0..90).map(|k| (&wide, -3.0 + k as f64 * 0.0731));
        for (img, yaw) in yaws.chain(quarters).chain(odd_sizes) {
            for to_north_up in [true, false] {
                let rotated = img.rotate_view(yaw, to_north_up);
                assert!(
                    rotated == rotate_view_scalar(img, yaw, to_north_up),
                    "yaw {yaw}, north-up {to_north_up}"
                );
                assert!(
                    rotated == rotate_view_nalgebra(img, yaw, to_north_up),
                    "yaw {yaw}, north-up {to_north_up}"
                );
            }
        }
    }

    #[test]
    fn facing_north_is_identity() {
        let img = pattern(32);
        assert_eq!(img.heading_up_to_north_up(std::f64::consts::FRAC_PI_2), img);
    }

    #[test]
    fn facing_east_rotates_clockwise_view() {
        // Vehicle faces east: what is ahead (top row of the heading-up image) lies east
        // (right column of the north-up image).
        let mut img = SemanticImage::empty(8, 8);
        for c in 0..8 {
            img.set(c, 0, 4);
        }
        let n = img.heading_up_to_north_up(0.0);
        for r in 0..8 {
            assert_eq!(n.get(7, r), 4, "row {r}");
            assert_eq!(n.get(0, r), 0);
        }
    }

    #[test]
    fn rotation_round_trips_inside_inscribed_circle() {
        let img = pattern(64);
        for yaw in [0.3f64, 1.0, 2.5, -2.0] {
            let back = img.north_up_to_heading_up(yaw).heading_up_to_north_up(yaw);
            let mut same = 0;
            let mut total = 0;
            for r in 0..64 {
                for c in 0..64 {
                    let (dx, dy) = (c as f64 + 0.5 - 32.0, r as f64 + 0.5 - 32.0);
                    if dx * dx + dy * dy < 28.0 * 28.0 {
                        total += 1;
                        same += (back.get(c, r) == img.get(c, r)) as usize;
                    }
                }
            }
            assert!(same as f64 / total as f64 > 0.9, "yaw {yaw}: {same}/{total}");
        }
    }

    #[test]
    fn one_hot_sets_exactly_one_channel() {
        let mut img = pattern(8);
        // A value past the last class (never in a validated image) counts as the last class.
        img.data[5] = 9;
        let mut v = vec![7.0];
        img.one_hot_into(&mut v);
        img.one_hot_into(&mut v);
        assert_eq!(v.len(), 1 + 2 * 5 * 64);
        assert_eq!(v[0], 7.0, "appends, keeps what was there");
        for image in 0..2 {
            let at = |k: usize, i: usize| v[1 + image * 5 * 64 + k * 64 + i];
            for i in 0..64 {
                let s: f32 = (0..5).map(|k| at(k, i)).sum();
                assert_eq!(s, 1.0);
                assert_eq!(at((img.data[i] as usize).min(4), i), 1.0);
            }
        }
    }

    #[test]
    fn validate_names_the_bad_pixel() {
        let mut img = SemanticImage::empty(4, 4);
        img.set(2, 3, 9);
        assert_eq!(img.validate_classes(), Err(ImageError::ClassOutOfRange { x: 2, y: 3, value: 9, max: 4 }));
    }
}
