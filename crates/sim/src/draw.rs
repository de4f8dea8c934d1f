//! Rasterisation onto a north-up class raster: scanline polygon filling (even-odd, holes for
//! free), thick polylines as unions of capsules, discs. A pixel belongs to a shape when its
//! centre does, so shapes sharing an edge never both paint a pixel and never both miss one.
//!
//! Everything works in metres relative to the raster origin (small numbers, exact for any pixel
//! aspect) and emits horizontal spans, so the cost is proportional to the painted area plus the
//! number of edges per row.

use l2rsi_core::raster::{GeoTransform, SemanticRaster};

/// A point in the map CRS, `[easting, northing]` metres.
pub type P2 = [f64; 2];

/// Raster geometry needed to turn shapes into pixel spans.
#[derive(Debug, Clone, Copy)]
pub struct Grid {
    pub width: usize,
    pub height: usize,
    pub transform: GeoTransform,
}

impl Grid {
    pub fn of(r: &SemanticRaster) -> Self {
        Self { width: r.width, height: r.height, transform: r.transform }
    }

    /// Local coordinates: x east, y SOUTH from the origin (rows grow with y), metres.
    #[inline]
    fn local(&self, p: P2) -> (f64, f64) {
        (p[0] - self.transform.origin_e, self.transform.origin_n - p[1])
    }

    /// Local y of the centre of `row`.
    #[inline]
    fn row_y(&self, row: usize) -> f64 {
        (row as f64 + 0.5) * self.transform.pixel_h
    }

    /// Rows whose centres lie in `[y0, y1]` (local metres), clipped to the raster.
    fn rows(&self, y0: f64, y1: f64) -> std::ops::Range<usize> {
        let ph = self.transform.pixel_h;
        let r0 = ((y0 / ph - 0.5).ceil()).max(0.0);
        let r1 = ((y1 / ph - 0.5).floor() + 1.0).min(self.height as f64);
        // NaN bounds fall through to the empty range too.
        if r1.partial_cmp(&r0) != Some(std::cmp::Ordering::Greater) {
            return 0..0;
        }
        r0 as usize..r1 as usize
    }

    /// Columns whose centres lie in `[x0, x1]` (closed, local metres), clipped; None if empty.
    #[inline]
    fn cols_closed(&self, x0: f64, x1: f64) -> Option<(usize, usize)> {
        let pw = self.transform.pixel_w;
        let c0 = (x0 / pw - 0.5).ceil().max(0.0);
        let c1 = (x1 / pw - 0.5).floor().min(self.width as f64 - 1.0);
        (c1 >= c0).then_some((c0 as usize, c1 as usize))
    }

    /// Columns whose centres lie in `[x0, x1)` (half-open, for polygon spans), clipped.
    #[inline]
    fn cols_half_open(&self, x0: f64, x1: f64) -> Option<(usize, usize)> {
        let pw = self.transform.pixel_w;
        let c0 = (x0 / pw - 0.5).ceil().max(0.0);
        let c1 = ((x1 / pw - 0.5).ceil() - 1.0).min(self.width as f64 - 1.0);
        (c1 >= c0).then_some((c0 as usize, c1 as usize))
    }

    /// Calls `span(row, c0, c1)` (inclusive columns) for the pixels whose centres lie inside the
    /// rings under the even-odd rule. Rings are implicitly closed.
    pub fn polygon_spans(&self, rings: &[Vec<P2>], mut span: impl FnMut(usize, usize, usize)) {
        struct Edge {
            y0: f64,
            y1: f64,
            x0: f64,
            slope: f64,
        }
        let mut edges: Vec<Edge> = Vec::new();
        for ring in rings {
            let n = ring.len();
            if n < 3 {
                continue;
            }
            for i in 0..n {
                let (ax, ay) = self.local(ring[i]);
                let (bx, by) = self.local(ring[(i + 1) % n]);
                if ay == by || !(ax.is_finite() && ay.is_finite() && bx.is_finite() && by.is_finite()) {
                    continue;
                }
                let (x0, y0, x1, y1) = if ay < by { (ax, ay, bx, by) } else { (bx, by, ax, ay) };
                edges.push(Edge { y0, y1, x0, slope: (x1 - x0) / (y1 - y0) });
            }
        }
        if edges.is_empty() {
            return;
        }
        edges.sort_unstable_by(|a, b| a.y0.total_cmp(&b.y0));
        let ymin = edges[0].y0;
        let ymax = edges.iter().fold(f64::MIN, |m, e| m.max(e.y1));
        let mut next = 0usize;
        let mut active: Vec<usize> = Vec::new();
        let mut xs: Vec<f64> = Vec::new();
        for row in self.rows(ymin, ymax) {
            let y = self.row_y(row);
            while next < edges.len() && edges[next].y0 <= y {
                active.push(next);
                next += 1;
            }
            // Half-open in y: an edge covers rows with y0 <= y < y1 (vertices counted once).
            active.retain(|&i| edges[i].y1 > y);
            xs.clear();
            xs.extend(active.iter().filter(|&&i| edges[i].y0 <= y).map(|&i| {
                let e = &edges[i];
                e.x0 + (y - e.y0) * e.slope
            }));
            xs.sort_unstable_by(f64::total_cmp);
            for pair in xs.chunks_exact(2) {
                if let Some((c0, c1)) = self.cols_half_open(pair[0], pair[1]) {
                    span(row, c0, c1);
                }
            }
        }
    }

    /// Spans of the capsule (segment `a`–`b` swept by a disc of `radius` metres).
    pub fn capsule_spans(&self, a: P2, b: P2, radius: f64, mut span: impl FnMut(usize, usize, usize)) {
        if radius.is_nan() || radius <= 0.0 {
            return;
        }
        let (ax, ay) = self.local(a);
        let (bx, by) = self.local(b);
        let (vx, vy) = (bx - ax, by - ay);
        let len = (vx * vx + vy * vy).sqrt();
        let r2 = radius * radius;
        let (dx, dy) = if len > 1e-9 { (vx / len, vy / len) } else { (1.0, 0.0) };
        const EPS: f64 = 1e-12;
        for row in self.rows(ay.min(by) - radius, ay.max(by) + radius) {
            let y = self.row_y(row);
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for (px, py) in [(ax, ay), (bx, by)] {
                let dy2 = (y - py) * (y - py);
                if dy2 <= r2 {
                    let s = (r2 - dy2).sqrt();
                    lo = lo.min(px - s);
                    hi = hi.max(px + s);
                }
            }
            if len > 1e-9 {
                // Rectangle: 0 ≤ (q−a)·d ≤ len and |(q−a)·n| ≤ r, n = (−dy, dx); linear in x.
                let yy = y - ay;
                let mut rlo = f64::NEG_INFINITY;
                let mut rhi = f64::INFINITY;
                let mut empty = false;
                // t = X·dx + yy·dy ∈ [0, len]
                if dx.abs() > EPS {
                    let (p, q) = ((-yy * dy) / dx, (len - yy * dy) / dx);
                    rlo = rlo.max(p.min(q));
                    rhi = rhi.min(p.max(q));
                } else if !(0.0..=len).contains(&(yy * dy)) {
                    empty = true;
                }
                // u = −X·dy + yy·dx ∈ [−r, r]
                if dy.abs() > EPS {
                    let (p, q) = ((yy * dx - radius) / dy, (yy * dx + radius) / dy);
                    rlo = rlo.max(p.min(q));
                    rhi = rhi.min(p.max(q));
                } else if (yy * dx).abs() > radius {
                    empty = true;
                }
                if !empty && rlo <= rhi {
                    lo = lo.min(rlo + ax);
                    hi = hi.max(rhi + ax);
                }
            }
            if lo <= hi {
                if let Some((c0, c1)) = self.cols_closed(lo, hi) {
                    span(row, c0, c1);
                }
            }
        }
    }

    /// Spans of a disc.
    pub fn disc_spans(&self, c: P2, radius: f64, span: impl FnMut(usize, usize, usize)) {
        self.capsule_spans(c, c, radius, span);
    }
}

/// Paints classes onto a raster.
pub struct Canvas<'a> {
    pub grid: Grid,
    pub data: &'a mut [u8],
}

impl<'a> Canvas<'a> {
    pub fn new(raster: &'a mut SemanticRaster) -> Self {
        Self { grid: Grid::of(raster), data: &mut raster.data }
    }

    #[inline]
    fn fill(&mut self, row: usize, c0: usize, c1: usize, class: u8) {
        let w = self.grid.width;
        self.data[row * w + c0..=row * w + c1].fill(class);
    }

    /// Fills the rings (even-odd) with `class`.
    pub fn polygon(&mut self, rings: &[Vec<P2>], class: u8) {
        let grid = self.grid;
        grid.polygon_spans(rings, |r, c0, c1| self.fill(r, c0, c1, class));
    }

    /// Paints a polyline of total width `width_m` with round joins and caps.
    pub fn polyline(&mut self, line: &[P2], width_m: f64, class: u8) {
        let grid = self.grid;
        let r = width_m / 2.0;
        match line {
            [] => {}
            [p] => grid.disc_spans(*p, r, |row, c0, c1| self.fill(row, c0, c1, class)),
            _ => {
                for seg in line.windows(2) {
                    grid.capsule_spans(seg[0], seg[1], r, |row, c0, c1| self.fill(row, c0, c1, class));
                }
            }
        }
    }

    pub fn disc(&mut self, c: P2, radius: f64, class: u8) {
        let grid = self.grid;
        grid.disc_spans(c, radius, |r, c0, c1| self.fill(r, c0, c1, class));
    }

    /// Calls `f(row, col, &mut pixel)` for every pixel inside the polygon (for textures).
    pub fn polygon_with(&mut self, rings: &[Vec<P2>], mut f: impl FnMut(usize, usize, &mut u8)) {
        let grid = self.grid;
        let w = grid.width;
        grid.polygon_spans(rings, |r, c0, c1| {
            for (i, px) in self.data[r * w + c0..=r * w + c1].iter_mut().enumerate() {
                f(r, c0 + i, px);
            }
        });
    }
}

/// Axis-aligned bounding box `(min_e, min_n, max_e, max_n)` of points.
pub fn bbox(points: impl IntoIterator<Item = P2>) -> Option<[f64; 4]> {
    let mut b: Option<[f64; 4]> = None;
    for p in points {
        let e = b.get_or_insert([p[0], p[1], p[0], p[1]]);
        *e = [e[0].min(p[0]), e[1].min(p[1]), e[2].max(p[0]), e[3].max(p[1])];
    }
    b
}

/// Even-odd point-in-polygon over all rings.
pub fn point_in_rings(rings: &[Vec<P2>], p: P2) -> bool {
    let mut inside = false;
    for ring in rings {
        let n = ring.len();
        if n < 3 {
            continue;
        }
        let mut j = n - 1;
        for i in 0..n {
            let (a, b) = (ring[i], ring[j]);
            if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
                inside = !inside;
            }
            j = i;
        }
    }
    inside
}

/// Signed area of a ring (positive counter-clockwise).
pub fn ring_area(ring: &[P2]) -> f64 {
    let n = ring.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        let (a, b) = (ring[i], ring[(i + 1) % n]);
        s += a[0] * b[1] - b[0] * a[1];
    }
    s / 2.0
}

/// Distance from `p` to segment `a`–`b`.
pub fn dist_to_segment(p: P2, a: P2, b: P2) -> f64 {
    let (vx, vy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = vx * vx + vy * vy;
    let t = if l2 > 0.0 { (((p[0] - a[0]) * vx + (p[1] - a[1]) * vy) / l2).clamp(0.0, 1.0) } else { 0.0 };
    let (qx, qy) = (a[0] + t * vx - p[0], a[1] + t * vy - p[1]);
    (qx * qx + qy * qy).sqrt()
}

/// Polyline offset sideways by `d` metres (positive = left of the direction of travel), with
/// mitred joins limited to 2·|d| so sharp corners do not spike.
pub fn offset_polyline(line: &[P2], d: f64) -> Vec<P2> {
    let n = line.len();
    if n < 2 {
        return line.to_vec();
    }
    let normal = |a: P2, b: P2| {
        let (vx, vy) = (b[0] - a[0], b[1] - a[1]);
        let l = (vx * vx + vy * vy).sqrt().max(1e-12);
        [-vy / l, vx / l]
    };
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let nrm = if i == 0 {
            normal(line[0], line[1])
        } else if i == n - 1 {
            normal(line[n - 2], line[n - 1])
        } else {
            let (n1, n2) = (normal(line[i - 1], line[i]), normal(line[i], line[i + 1]));
            let m = [n1[0] + n2[0], n1[1] + n2[1]];
            let ml = (m[0] * m[0] + m[1] * m[1]).sqrt();
            if ml < 1e-9 {
                n1
            } else {
                // Miter: scale so the offset edges stay at distance d, capped at 2×.
                let cos_half = (ml / 2.0).max(0.5);
                [m[0] / ml / cos_half, m[1] / ml / cos_half]
            }
        };
        out.push([line[i][0] + nrm[0] * d, line[i][1] + nrm[1] * d]);
    }
    out
}

/// Length of a polyline in metres.
pub fn polyline_length(line: &[P2]) -> f64 {
    line.windows(2).map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt()).sum()
}

/// Points every `step` metres along a polyline (starting at `start` metres), with the unit
/// direction there.
pub fn sample_polyline(line: &[P2], start: f64, step: f64) -> Vec<(P2, [f64; 2])> {
    let mut out = Vec::new();
    if step <= 0.0 {
        return out;
    }
    let mut next = start;
    let mut acc = 0.0;
    for w in line.windows(2) {
        let (vx, vy) = (w[1][0] - w[0][0], w[1][1] - w[0][1]);
        let l = (vx * vx + vy * vy).sqrt();
        if l <= 1e-9 {
            continue;
        }
        while next <= acc + l {
            let t = (next - acc) / l;
            out.push(([w[0][0] + t * vx, w[0][1] + t * vy], [vx / l, vy / l]));
            next += step;
        }
        acc += l;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use l2rsi_core::geo::UtmCrs;

    fn raster(w: usize, h: usize, px: f64) -> SemanticRaster {
        SemanticRaster {
            width: w,
            height: h,
            data: vec![0; w * h],
            transform: GeoTransform { origin_e: 1000.0, origin_n: 2000.0, pixel_w: px, pixel_h: px },
            crs: UtmCrs::from_epsg(32632).unwrap(),
        }
    }

    #[test]
    fn adjacent_polygons_tile_without_gaps_or_overlap() {
        let mut r = raster(40, 40, 0.5);
        // Two triangles splitting a slanted quad along a diagonal, each adding 1.
        let (a, b, c, d) = ([1001.3, 1981.1], [1018.7, 1983.9], [1016.2, 1998.4], [1002.9, 1995.0]);
        let grid = Grid::of(&r);
        for tri in [vec![a, b, c], vec![a, c, d]] {
            grid.polygon_spans(&[tri], |row, c0, c1| {
                for v in &mut r.data[row * 40 + c0..=row * 40 + c1] {
                    *v += 1;
                }
            });
        }
        assert!(r.data.iter().all(|&v| v <= 1), "overlap on the shared edge");
        let quad = [vec![a, b, c, d]];
        for row in 0..40 {
            for col in 0..40 {
                let (e, n) = r.transform.pixel_centre(col as f64, row as f64);
                assert_eq!(r.data[row * 40 + col] == 1, point_in_rings(&quad, [e, n]), "({col}, {row})");
            }
        }
    }

    #[test]
    fn capsule_and_disc_match_distance() {
        let mut r = raster(60, 60, 0.5);
        let mut c = Canvas::new(&mut r);
        c.disc([1015.0, 1985.0], 3.3, 1);
        let (p, q) = ([1003.1, 1972.2], [1027.7, 1994.9]);
        c.polyline(&[p, q], 2.5, 2);
        for row in 0..60 {
            for col in 0..60 {
                let (e, n) = r.transform.pixel_centre(col as f64, row as f64);
                let v = r.data[row * 60 + col];
                let want = if dist_to_segment([e, n], p, q) <= 1.25 {
                    2
                } else if dist_to_segment([e, n], [1015.0, 1985.0], [1015.0, 1985.0]) <= 3.3 {
                    1
                } else {
                    0
                };
                assert_eq!(v, want, "({col}, {row})");
            }
        }
    }

    #[test]
    fn offset_keeps_distance_on_straight_and_mitred_lines() {
        let l = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]];
        let o = offset_polyline(&l, 2.0);
        assert_eq!(o[0], [0.0, 2.0]);
        assert!((o[1][0] - 8.0).abs() < 1e-9 && (o[1][1] - 2.0).abs() < 1e-9, "{o:?}");
        assert!((o[2][0] - 8.0).abs() < 1e-9 && (o[2][1] - 10.0).abs() < 1e-9);
        assert!((polyline_length(&l) - 20.0).abs() < 1e-12);
        let s = sample_polyline(&l, 1.0, 5.0);
        assert_eq!(s.len(), 4);
        assert_eq!(s[2].0, [10.0, 1.0]);
    }
}
