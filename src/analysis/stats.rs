//! Small numeric helpers shared by the fits: ordinary least squares of a straight line,
//! sample statistics, percentile quantiles and seeds for the project's generator
//! ([`crate::rng`]).
//!
//! - Line fit: v = c + a u minimising Σ (v_i − c − a u_i)²; se(a) = √(σ̂² / S_uu),
//!   se(c) = √(σ̂² (1/n + ū²/S_uu)), σ̂² = RSS / (n − 2), R² = 1 − RSS / S_vv.
//! - Sample standard deviation with the n − 1 divisor.
//! - Quantiles: linear interpolation between order statistics (Hyndman–Fan type 7).
//! - The bootstrap seeds [`crate::rng::SplitMix64`] from the data ([`seed_from_values`]) so
//!   that the same curve always gives the same interval.

use crate::rng::mix64;
use serde::{Deserialize, Serialize};

/// `x > limit` is false: x ≤ limit or x is NaN. Guards read "reject unless clearly above".
pub fn not_above(x: f64, limit: f64) -> bool {
    !matches!(x.partial_cmp(&limit), Some(std::cmp::Ordering::Greater))
}

/// Least-squares straight line v = intercept + slope · u.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineFit {
    pub slope: f64,
    pub intercept: f64,
    /// Standard error of the slope; `None` with fewer than 3 points.
    pub slope_stderr: Option<f64>,
    /// Standard error of the intercept; `None` with fewer than 3 points.
    pub intercept_stderr: Option<f64>,
    /// Coefficient of determination; `None` when all v are equal.
    pub r2: Option<f64>,
    pub n: usize,
}

/// Fits a straight line by weighted least squares, minimising Σ w_i (v_i − c − a u_i)²;
/// `None` with fewer than 2 points, weights not all positive and finite, or all u equal.
/// Standard errors from the weighted residuals, σ̂² = Σ w r² / (m − 2) for m points:
/// se(a) = √(σ̂² / S_uu), se(c) = √(σ̂² (1/Σw + ū²/S_uu)), S_uu = Σ w (u − ū)², ū, v̄ the
/// weighted means; R² = 1 − Σ w r² / Σ w (v − v̄)². With unit weights this is [`fit_line`].
pub fn fit_line_weighted(u: &[f64], v: &[f64], w: &[f64]) -> Option<LineFit> {
    let n = u.len().min(v.len()).min(w.len());
    if n < 2 || w[..n].iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return None;
    }
    let sw: f64 = w[..n].iter().sum();
    let u_mean = (0..n).map(|i| w[i] * u[i]).sum::<f64>() / sw;
    let v_mean = (0..n).map(|i| w[i] * v[i]).sum::<f64>() / sw;
    let (mut suu, mut suv, mut svv) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (du, dv) = (u[i] - u_mean, v[i] - v_mean);
        suu += w[i] * du * du;
        suv += w[i] * du * dv;
        svv += w[i] * dv * dv;
    }
    let scale = u[..n]
        .iter()
        .fold(0.0f64, |m, x| m.max(x.abs()))
        .max(1e-300);
    if not_above(suu, 1e-24 * scale * scale * sw) {
        return None;
    }
    let slope = suv / suu;
    let intercept = v_mean - slope * u_mean;
    let rss: f64 = (0..n)
        .map(|i| w[i] * (v[i] - intercept - slope * u[i]).powi(2))
        .sum();
    let (slope_stderr, intercept_stderr) = if n > 2 {
        let s2 = rss / (n as f64 - 2.0);
        (
            Some((s2 / suu).max(0.0).sqrt()),
            Some((s2 * (1.0 / sw + u_mean * u_mean / suu)).max(0.0).sqrt()),
        )
    } else {
        (None, None)
    };
    Some(LineFit {
        slope,
        intercept,
        slope_stderr,
        intercept_stderr,
        r2: r_squared(rss, svv),
        n,
    })
}

/// Fits a straight line; `None` with fewer than 2 points or when all u are equal.
/// Inputs are assumed finite (callers filter).
pub fn fit_line(u: &[f64], v: &[f64]) -> Option<LineFit> {
    // unit weights: the same sums, term for term, as the unweighted formulas
    fit_line_weighted(u, v, &vec![1.0; u.len().min(v.len())])
}

/// R² = 1 − RSS/TSS, `None` when the total sum of squares vanishes.
pub fn r_squared(rss: f64, tss: f64) -> Option<f64> {
    if tss > 0.0 && tss.is_finite() && rss.is_finite() {
        Some(1.0 - rss / tss)
    } else {
        None
    }
}

/// Mean, sample standard deviation (n − 1) and count of a set of values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `None` for no values.
    pub mean: Option<f64>,
    /// `None` for fewer than two values.
    pub std: Option<f64>,
    pub count: usize,
    /// Half-width of the Student-t 95% interval of the mean, t(0.975, n − 1) · std / √n;
    /// `None` for fewer than two values.
    #[serde(default)]
    pub ci95: Option<f64>,
}

impl Summary {
    /// Summarises the finite values among `values` (others are ignored).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Summary {
        let v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return Summary::default();
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            let ss: f64 = v.iter().map(|x| (x - mean) * (x - mean)).sum();
            Some((ss / (n as f64 - 1.0)).sqrt())
        } else {
            None
        };
        Summary {
            mean: Some(mean),
            std,
            count: n,
            ci95: std.zip(t975(n - 1)).map(|(s, t)| t * s / (n as f64).sqrt()),
        }
    }
}

/// The q-quantile (0 ≤ q ≤ 1) of already sorted values, type 7; `None` when empty.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 || !q.is_finite() {
        return None;
    }
    let h = (n as f64 - 1.0) * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let frac = h - lo as f64;
    Some(sorted[lo] + frac * (sorted[hi] - sorted[lo]))
}

/// A seed that depends on every bit of the values (order included).
pub fn seed_from_values(tag: u64, values: impl IntoIterator<Item = f64>) -> u64 {
    let mut h = mix64(tag ^ 0x6A09_E667_F3BC_C909);
    for x in values {
        h = mix64(h ^ x.to_bits());
    }
    h
}

/// The two-sided 95% quantile of Student's t with `df` degrees of freedom, t(0.975, df);
/// `None` for df = 0. Tabulated to df = 30 (to 3 decimals), then the Cornish–Fisher
/// expansion t ≈ z + (z³ + z)/(4 df) + (5z⁵ + 16z³ + 3z)/(96 df²) (error below 0.001 there).
pub fn t975(df: usize) -> Option<f64> {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    const Z: f64 = 1.959_964;
    match df {
        0 => None,
        1..=30 => Some(TABLE[df - 1]),
        _ => {
            let (z3, d) = (Z * Z * Z, df as f64);
            Some(
                Z + (z3 + Z) / (4.0 * d)
                    + (5.0 * z3 * Z * Z + 16.0 * z3 + 3.0 * Z) / (96.0 * d * d),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_line_with_unit_weights_is_the_plain_fit_and_weights_count_as_repeats() {
        let u = [0.1, 0.2, 0.3, 0.45];
        let v = [7.4, 11.5, 15.0, 21.9];
        let plain = fit_line(&u, &v).unwrap();
        let unit = fit_line_weighted(&u, &v, &[1.0; 4]).unwrap();
        assert!((plain.slope - unit.slope).abs() < 1e-12);
        assert!((plain.intercept - unit.intercept).abs() < 1e-12);
        assert!((plain.slope_stderr.unwrap() - unit.slope_stderr.unwrap()).abs() < 1e-12);
        // a weight of 2 pulls the line as a repeated point does
        let w = fit_line_weighted(&u, &v, &[2.0, 1.0, 1.0, 1.0]).unwrap();
        let rep = fit_line(&[0.1, 0.1, 0.2, 0.3, 0.45], &[7.4, 7.4, 11.5, 15.0, 21.9]).unwrap();
        assert!((w.slope - rep.slope).abs() < 1e-12 && (w.intercept - rep.intercept).abs() < 1e-12);
        assert!(fit_line_weighted(&u, &v, &[1.0, 0.0, 1.0, 1.0]).is_none());
    }

    #[test]
    fn t_quantiles_match_the_table_and_approach_the_normal() {
        assert_eq!(t975(0), None);
        assert_eq!(t975(2), Some(4.303));
        // the tail formula against the tabulated df = 30 and the known t(0.975, 60) = 2.000
        assert!((t975(31).unwrap() - 2.040).abs() < 0.002);
        assert!((t975(60).unwrap() - 2.000).abs() < 0.002);
        assert!((t975(100_000).unwrap() - 1.960).abs() < 1e-3);
    }
    use crate::rng::SplitMix64;

    #[test]
    fn line_fit_recovers_an_exact_line_and_its_r2() {
        let u: Vec<f64> = (0..10).map(|i| i as f64 * 0.3).collect();
        let v: Vec<f64> = u.iter().map(|x| 2.5 - 1.25 * x).collect();
        let f = fit_line(&u, &v).unwrap();
        assert!((f.slope + 1.25).abs() < 1e-12);
        assert!((f.intercept - 2.5).abs() < 1e-12);
        assert!(f.slope_stderr.unwrap() < 1e-12);
        assert!((f.r2.unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn line_fit_refuses_degenerate_input() {
        assert!(fit_line(&[1.0], &[2.0]).is_none());
        assert!(fit_line(&[1.0, 1.0, 1.0], &[2.0, 3.0, 4.0]).is_none());
        assert!(fit_line(&[], &[]).is_none());
    }

    #[test]
    fn line_fit_stderr_matches_the_textbook_formula() {
        // S_uu = 5, S_uv = 5: slope 1, intercept 0, residuals 1, −1, −1, 1, RSS = 4,
        // σ̂² = 2, se(slope) = √(2/5).
        let u = [0.0, 1.0, 2.0, 3.0];
        let v = [1.0, 0.0, 1.0, 4.0];
        let f = fit_line(&u, &v).unwrap();
        assert!((f.slope - 1.0).abs() < 1e-12);
        assert!((f.slope_stderr.unwrap() - 0.4f64.sqrt()).abs() < 1e-12);
        let rss: f64 = (0..4)
            .map(|i| (v[i] - f.intercept - f.slope * u[i]).powi(2))
            .sum();
        let se = (rss / 2.0 / 5.0).sqrt();
        assert!((f.slope_stderr.unwrap() - se).abs() < 1e-12);
    }

    #[test]
    fn summary_uses_the_sample_standard_deviation() {
        let s = Summary::of([1.0, 2.0, 3.0, 4.0, f64::NAN]);
        assert_eq!(s.count, 4);
        assert!((s.mean.unwrap() - 2.5).abs() < 1e-15);
        assert!((s.std.unwrap() - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(Summary::of([]).mean, None);
        assert_eq!(Summary::of([1.0]).std, None);
    }

    #[test]
    fn quantiles_interpolate() {
        let v = [0.0, 1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_sorted(&v, 0.5), Some(2.0));
        assert_eq!(quantile_sorted(&v, 0.125), Some(0.5));
        assert_eq!(quantile_sorted(&v, 1.0), Some(4.0));
        assert_eq!(quantile_sorted(&[], 0.5), None);
    }

    #[test]
    fn splitmix_is_deterministic_and_roughly_uniform() {
        let mut a = SplitMix64::new(42);
        let mut b = SplitMix64::new(42);
        let xs: Vec<u64> = (0..5).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..5).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut r = SplitMix64::new(7);
        let mean = (0..20_000).map(|_| r.next_f64()).sum::<f64>() / 20_000.0;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        let var = (0..20_000).map(|_| r.normal().powi(2)).sum::<f64>() / 20_000.0;
        assert!((var - 1.0).abs() < 0.05, "{var}");
        assert_ne!(
            seed_from_values(0, [1.0, 2.0]),
            seed_from_values(0, [2.0, 1.0])
        );
    }
}
