//! Per-query Gaussian mixtures (paper eqs. 4–7) and the closed-form square integral (eq. 10).

use serde::{Deserialize, Serialize};

use super::dbscan::dbscan_min1;

/// One mixture component of a query (eq. 4): weight `A_m` (eq. 5), mean (eq. 6) and per-axis
/// standard deviation (eq. 7, floored at `σ_min`). Axes are independent (zero covariance).
/// Serialised as `[a, μx, μy, σx, σy]`: a session stores about K of these per window query, so
/// the field names would be a third of its persisted state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "[f64; 5]", into = "[f64; 5]")]
pub struct Component {
    /// `A_m = N_m / Σ N_i`.
    pub a: f64,
    /// Centroid `(μx, μy)` of the members, in map coordinates.
    pub mu: [f64; 2],
    /// `(σx, σy)`: population standard deviations, each at least `σ_min`.
    pub sigma: [f64; 2],
}

impl From<[f64; 5]> for Component {
    fn from(v: [f64; 5]) -> Self {
        Self { a: v[0], mu: [v[1], v[2]], sigma: [v[3], v[4]] }
    }
}

impl From<Component> for [f64; 5] {
    fn from(c: Component) -> Self {
        [c.a, c.mu[0], c.mu[1], c.sigma[0], c.sigma[1]]
    }
}

/// How the members of a cluster add up to its component's weight `A_m`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemberWeights {
    /// Each member counts 1: `A_m = N_m / Σ N_i` (eq. 5; `stpe`).
    Count,
    /// The member of rank `i` (1-based, in the query's similarity order) counts `1/i`, and the
    /// weights are normalised to sum to 1 (`stpe-recover`, `recover_rank_weights`).
    Rank,
}

/// Clusters the candidate centres (top-K of one query) with DBSCAN (`eps`, min_samples 1) and
/// turns each cluster into a [`Component`]. `Σ N_i` is the number of points, so the weights sum
/// to 1 even when fewer than K candidates were returned.
pub fn components(points: &[[f64; 2]], eps: f64, sigma_min: f64) -> Vec<Component> {
    components_weighted(points, eps, sigma_min, MemberWeights::Count)
}

/// [`components`] with the members weighted as `weights` says; `points` in rank order (best
/// first) for [`MemberWeights::Rank`]. Means and deviations are the members' plain ones (eqs. 6
/// and 7) either way: only how much each cluster weighs changes.
pub fn components_weighted(
    points: &[[f64; 2]],
    eps: f64,
    sigma_min: f64,
    weights: MemberWeights,
) -> Vec<Component> {
    let (labels, m) = dbscan_min1(points, eps);
    let mut count = vec![0usize; m];
    let mut sum = vec![[0.0f64; 2]; m];
    for (p, &l) in points.iter().zip(&labels) {
        count[l as usize] += 1;
        sum[l as usize][0] += p[0];
        sum[l as usize][1] += p[1];
    }
    let mu: Vec<[f64; 2]> =
        sum.iter().zip(&count).map(|(s, &n)| [s[0] / n as f64, s[1] / n as f64]).collect();
    // Two passes: map coordinates are ~10^6 m, so Σx² − N·μ² would cancel catastrophically.
    let mut ss = vec![[0.0f64; 2]; m];
    for (p, &l) in points.iter().zip(&labels) {
        let c = mu[l as usize];
        ss[l as usize][0] += (p[0] - c[0]).powi(2);
        ss[l as usize][1] += (p[1] - c[1]).powi(2);
    }
    let mut weight = vec![0.0f64; m];
    for (rank, &l) in labels.iter().enumerate() {
        weight[l as usize] += match weights {
            MemberWeights::Count => 1.0,
            MemberWeights::Rank => 1.0 / (rank + 1) as f64,
        };
    }
    let total: f64 = weight.iter().sum();
    (0..m)
        .map(|i| {
            let n = count[i] as f64;
            Component {
                a: weight[i] / total,
                mu: mu[i],
                sigma: [(ss[i][0] / n).sqrt().max(sigma_min), (ss[i][1] / n).sqrt().max(sigma_min)],
            }
        })
        .collect()
}

/// An integration bound of one axis in units of `√2σ` from the mean, with `erfc(|z|)` cached so
/// that bounds shared by neighbouring grid cells are evaluated once.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bound {
    z: f64,
    erfc_abs: f64,
}

impl Bound {
    #[inline]
    pub(crate) fn new(x: f64, mu: f64, inv: f64) -> Self {
        let z = (x - mu) * inv;
        Self { z, erfc_abs: libm::erfc(z.abs()) }
    }
}

/// `erf(b.z) − erf(a.z)` for `a.z ≤ b.z`, from erfc so that far tails keep their relative accuracy
/// (a plain erf difference of two numbers near ±1 loses it).
#[inline]
pub(crate) fn erf_diff(a: Bound, b: Bound) -> f64 {
    if a.z >= 0.0 {
        a.erfc_abs - b.erfc_abs
    } else if b.z <= 0.0 {
        b.erfc_abs - a.erfc_abs
    } else {
        2.0 - a.erfc_abs - b.erfc_abs
    }
}

/// `σ√(π/2)`: the factor turning an erf difference into `∫ exp(−(x−μ)²/(2σ²)) dx`.
#[inline]
pub(crate) fn axis_factor(sigma: f64) -> f64 {
    sigma * (std::f64::consts::PI / 2.0).sqrt()
}

/// `1/(√2σ)`.
#[inline]
pub(crate) fn axis_inv(sigma: f64) -> f64 {
    1.0 / (std::f64::consts::SQRT_2 * sigma)
}

/// `∫_lo^hi exp(−(x−μ)²/(2σ²)) dx = σ√(π/2)·[erf((hi−μ)/(√2σ)) − erf((lo−μ)/(√2σ))]`: one axis of
/// the square integral (eq. 10), which is separable because the axes are independent.
pub fn gauss_integral(mu: f64, sigma: f64, lo: f64, hi: f64) -> f64 {
    let inv = axis_inv(sigma);
    axis_factor(sigma) * erf_diff(Bound::new(lo, mu, inv), Bound::new(hi, mu, inv))
}

/// The axis integrals `∫_{i·g−r}^{i·g+r}` for the grid columns (or rows) `i = i0..=i1`, appended to
/// `out` (`i0` first). When `2r` is a whole number `s` of grid steps (the default: r = 30, g = 20 gives
/// s = 3), the upper bound of column `i` is the lower bound of column `i + s`, so `n + s` erfc calls
/// serve `n` columns instead of `2n`.
pub(crate) fn grid_axis_integrals(
    mu: f64,
    sigma: f64,
    (i0, i1): (i64, i64),
    g: f64,
    r: f64,
    out: &mut Vec<f64>,
    bounds: &mut Vec<Bound>,
) {
    let n = (i1 - i0 + 1) as usize;
    let (inv, f) = (axis_inv(sigma), axis_factor(sigma));
    let s = 2.0 * r / g;
    let shift = s.round();
    if shift >= 1.0 && (s - shift).abs() < 1e-9 {
        let shift = shift as usize;
        bounds.clear();
        bounds.extend((0..n + shift).map(|k| Bound::new((i0 + k as i64) as f64 * g - r, mu, inv)));
        out.extend((0..n).map(|k| f * erf_diff(bounds[k], bounds[k + shift])));
    } else {
        out.extend((0..n).map(|k| {
            let u = (i0 + k as i64) as f64 * g;
            f * erf_diff(Bound::new(u - r, mu, inv), Bound::new(u + r, mu, inv))
        }));
    }
}

/// `(∫g, ∫z·g, ∫z²·g)` over `[lo, hi]` with `g = exp(−(x−μ)²/(2σ²))` and `z = x − c` for a
/// reference point `c`: the truncated moments behind the position estimate. Working relative to
/// `c` (the top submap's centre) keeps the numbers small in map coordinates.
pub(crate) fn axis_moments(mu: f64, sigma: f64, lo: f64, hi: f64, c: f64) -> [f64; 3] {
    let m0 = gauss_integral(mu, sigma, lo, hi);
    let s2 = sigma * sigma;
    let g = |x: f64| (-(x - mu).powi(2) / (2.0 * s2)).exp();
    let (glo, ghi) = (g(lo), g(hi));
    // About μ: ∫(x−μ)g = σ²(g(lo) − g(hi)), ∫(x−μ)²g = σ²·m0 + σ²((lo−μ)g(lo) − (hi−μ)g(hi)).
    let c1 = s2 * (glo - ghi);
    let c2 = s2 * m0 + s2 * ((lo - mu) * glo - (hi - mu) * ghi);
    let d = mu - c;
    [m0, c1 + d * m0, c2 + 2.0 * d * c1 + d * d * m0]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Composite Simpson rule.
    fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for i in 1..n {
            s += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0
    }

    #[test]
    fn square_integral_matches_numerical_integration() {
        // (μ, σ, lo, hi): centred, off-centre, one-sided, far tail on both sides, narrow and wide.
        let cases = [
            (0.0, 10.0, -30.0, 30.0),
            (12.5, 10.0, -30.0, 30.0),
            (500_010.0, 17.3, 500_000.0 - 30.0, 500_000.0 + 30.0),
            (0.0, 10.0, 40.0, 100.0),
            (0.0, 10.0, -100.0, -40.0),
            (3.0, 0.5, -30.0, 30.0),
            (-200.0, 150.0, -30.0, 30.0),
        ];
        for (mu, sigma, lo, hi) in cases {
            let exact = gauss_integral(mu, sigma, lo, hi);
            let num = simpson(|x: f64| (-(x - mu).powi(2) / (2.0 * sigma * sigma)).exp(), lo, hi, 20_000);
            assert!(
                (exact - num).abs() <= 1e-9 * num.abs().max(1e-300),
                "{mu} {sigma} {lo} {hi}: {exact} vs {num}"
            );
        }
        // The whole line gives σ√(2π); the centred ±3σ square gives erf(3/√2) of it.
        let full = gauss_integral(0.0, 10.0, -1e4, 1e4);
        assert!((full - 10.0 * (2.0 * std::f64::consts::PI).sqrt()).abs() < 1e-9);
        assert!((gauss_integral(0.0, 10.0, -30.0, 30.0) / full - 0.997_300_203_936_74).abs() < 1e-12);
        // Far tail keeps relative accuracy: ∫_{60}^{120} for σ = 5 (12σ out) ≈ 5√(π/2)·erfc(12/√2).
        let tail = gauss_integral(0.0, 5.0, 60.0, 120.0);
        let expect = 5.0 * (std::f64::consts::PI / 2.0).sqrt() * libm::erfc(12.0 / std::f64::consts::SQRT_2);
        assert!(tail > 0.0 && ((tail - expect) / expect).abs() < 1e-12);
    }

    #[test]
    fn grid_integrals_share_bounds_and_agree() {
        let (mu, sigma) = (1234.5, 13.0);
        let mut out = Vec::new();
        let mut b = Vec::new();
        for r in [30.0, 25.0] {
            out.clear();
            grid_axis_integrals(mu, sigma, (55, 70), 20.0, r, &mut out, &mut b);
            assert_eq!(out.len(), 16);
            for (k, v) in out.iter().enumerate() {
                let u = (55 + k) as f64 * 20.0;
                let direct = gauss_integral(mu, sigma, u - r, u + r);
                assert!((v - direct).abs() <= 1e-14 * direct.max(1e-300), "r={r} k={k}");
            }
        }
    }

    #[test]
    fn moments_match_numerical_integration() {
        let (mu, sigma, lo, hi, c) = (512.0, 11.0, 470.0, 530.0, 500.0);
        let m = axis_moments(mu, sigma, lo, hi, c);
        let g = |x: f64| (-(x - mu).powi(2) / (2.0 * sigma * sigma)).exp();
        for (k, mk) in m.iter().enumerate() {
            let num = simpson(|x| (x - c).powi(k as i32) * g(x), lo, hi, 20_000);
            assert!((mk - num).abs() < 1e-8 * num.abs().max(1.0), "moment {k}: {mk} vs {num}");
        }
    }

    #[test]
    fn components_follow_eqs_5_to_7_with_sigma_floor() {
        // Cluster A: 3 points on a line 20 m apart (σx = √(800/3) ≈ 16.33 > 10, σy = 0 → 10);
        // cluster B: two points 10 m apart (σx = 5 → floored to 10); C: a singleton (both floored).
        let pts = [[0.0, 0.0], [20.0, 0.0], [1000.0, 0.0], [40.0, 0.0], [1010.0, 0.0], [-5000.0, 7.0]];
        let c = components(&pts, 30.0, 10.0);
        assert_eq!(c.len(), 3);
        assert_eq!(c[0].a, 0.5);
        assert_eq!(c[0].mu, [20.0, 0.0]);
        assert!((c[0].sigma[0] - (800.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(c[0].sigma[1], 10.0);
        assert!((c[1].a - 2.0 / 6.0).abs() < 1e-15);
        assert_eq!(c[1].mu, [1005.0, 0.0]);
        assert_eq!(c[1].sigma, [10.0, 10.0]);
        assert_eq!(c[2].mu, [-5000.0, 7.0]);
        assert_eq!(c[2].sigma, [10.0, 10.0]);
        // A lower floor lets the real spread through.
        let c = components(&pts, 30.0, 1.0);
        assert_eq!(c[1].sigma, [5.0, 1.0]);
        let total: f64 = c.iter().map(|c| c.a).sum();
        assert!((total - 1.0).abs() < 1e-15);
        assert!(components(&[], 30.0, 10.0).is_empty());
        // Weighted by rank (1, ½, ⅓, … in the points' order), the clusters keep their means and
        // deviations: A = {1, 2, 4} = 1 + ½ + ¼, B = {3, 5} = ⅓ + ⅕, C = {6} = ⅙.
        let w = components_weighted(&pts, 30.0, 1.0, MemberWeights::Rank);
        let h = 1.0 + 1.0 / 2.0 + 1.0 / 3.0 + 1.0 / 4.0 + 1.0 / 5.0 + 1.0 / 6.0;
        let expected = [1.75 / h, (1.0 / 3.0 + 0.2) / h, (1.0 / 6.0) / h];
        for (wi, (ci, e)) in w.iter().zip(c.iter().zip(expected)) {
            assert!((wi.a - e).abs() < 1e-15, "{} vs {e}", wi.a);
            assert_eq!((wi.mu, wi.sigma), (ci.mu, ci.sigma));
        }
        assert!(components_weighted(&[], 30.0, 10.0, MemberWeights::Rank).is_empty());
        let j = serde_json::to_string(&c[1]).unwrap();
        assert_eq!(j, "[0.3333333333333333,1005.0,0.0,5.0,1.0]");
        assert_eq!(serde_json::from_str::<Component>(&j).unwrap(), c[1]);
    }
}
