//! The continuous two-segment least-squares line (README "Fitting curves"):
//!
//!   v = β0 + β1 u + β2 (u − c)₊,
//!
//! first segment slope β1, second slope β1 + β2, breakpoint c, minimising the residual sum
//! of squares over (β0, β1, β2, c).
//!
//! Search: for every gap [u_{k−1}, u_k] between sorted samples (k samples in the first
//! segment) the partition is fixed, and with z(c) = s∘u − c s (s the indicator of the second
//! segment) the RSS is RSS0 − g(c), with RSS0 the straight-line RSS and
//!
//!   g(c) = (p − c q)² / (A − 2 B c + C c²),
//!
//! where, writing r(·) for residuals after projection on [1, u] and e = r(v):
//! A = |r(s∘u)|², B = ⟨r(s∘u), r(s)⟩, C = |r(s)|², p = ⟨r(s∘u), e⟩, q = ⟨r(s), e⟩.
//! g has one interior maximum, at c* = (q A − p B) / (q B − p C), so the exact optimum in a
//! gap is the best of its two ends and c* (when inside). Suffix sums make each gap O(1) and
//! the whole search O(n), which keeps the bootstrap cheap.
//!
//! Bounds: at least [`MIN_FIRST`] samples in the first segment and at least half of the
//! samples (rounded up) in the second; a breakpoint on either bound is flagged.

use super::stats::{not_above, r_squared};
use super::AnalysisError;

/// Fewest samples in the first segment.
pub const MIN_FIRST: usize = 3;

/// Fewest samples a bounded two-segment fit can use: 3 in the first segment and
/// ⌈n/2⌉ ≥ 3 in the second.
pub const MIN_SAMPLES: usize = 6;

/// The fitted continuous two-segment line, in the fit's own coordinates (u, v).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwoSegmentFit {
    /// Breakpoint c.
    pub breakpoint: f64,
    pub slope_first: f64,
    /// Intercept of the first segment's line at u = 0.
    pub intercept_first: f64,
    pub slope_second: f64,
    /// Intercept of the second segment's line at u = 0 (the paper's f0).
    pub intercept_second: f64,
    /// Residual sum of squares.
    pub rss: f64,
    /// Samples fitted.
    pub n: usize,
    /// Samples with u ≤ c.
    pub n_first: usize,
    /// The breakpoint lies on the lower or upper bound of the search.
    pub at_bound: bool,
}

impl TwoSegmentFit {
    /// The fitted v at u.
    pub fn predict(&self, u: f64) -> f64 {
        if u <= self.breakpoint {
            self.intercept_first + self.slope_first * u
        } else {
            self.intercept_second + self.slope_second * u
        }
    }
}

/// Goodness of a fit: standard error of the second slope (given the breakpoint, with
/// n − 4 degrees of freedom since c is fitted too) and R² of each segment and overall.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitQuality {
    pub slope_stderr: Option<f64>,
    pub r2_first: Option<f64>,
    pub r2_second: Option<f64>,
    pub r2: Option<f64>,
}

/// Fits the bounded continuous two-segment line to samples sorted by u (ascending).
/// Inputs must be finite.
pub fn fit_two_segments(u: &[f64], v: &[f64]) -> Result<TwoSegmentFit, AnalysisError> {
    let n = u.len().min(v.len());
    if n < MIN_SAMPLES {
        return Err(AnalysisError::TooFewPoints {
            needed: MIN_SAMPLES,
            found: n,
            dropped: 0,
            outside_window: 0,
        });
    }
    let nf = n as f64;
    let u_mean = u[..n].iter().sum::<f64>() / nf;
    let v_mean = v[..n].iter().sum::<f64>() / nf;
    let uc: Vec<f64> = u[..n].iter().map(|x| x - u_mean).collect();
    let vc: Vec<f64> = v[..n].iter().map(|x| x - v_mean).collect();
    let suu: f64 = uc.iter().map(|x| x * x).sum();
    let suv: f64 = uc.iter().zip(&vc).map(|(a, b)| a * b).sum();
    let svv: f64 = vc.iter().map(|x| x * x).sum();
    let u_span = uc[n - 1] - uc[0];
    if not_above(u_span, 0.0) || not_above(suu, 0.0) {
        return Err(AnalysisError::DegenerateDepths);
    }
    // The straight line's RSS, from its residuals (the sums formula cancels badly).
    let line_slope = suv / suu;
    let rss0: f64 = uc
        .iter()
        .zip(&vc)
        .map(|(x, y)| (y - line_slope * x).powi(2))
        .sum();
    if not_above(rss0, 1e-20 * svv) {
        return Err(AnalysisError::NoSecondSegment);
    }

    // Suffix sums over i >= k of U, U², V, U·V.
    let mut s1 = vec![0.0; n + 1];
    let mut s2 = vec![0.0; n + 1];
    let mut t0 = vec![0.0; n + 1];
    let mut t1 = vec![0.0; n + 1];
    for i in (0..n).rev() {
        s1[i] = s1[i + 1] + uc[i];
        s2[i] = s2[i + 1] + uc[i] * uc[i];
        t0[i] = t0[i + 1] + vc[i];
        t1[i] = t1[i + 1] + uc[i] * vc[i];
    }

    let min_second = n.div_ceil(2);
    let k_lo = MIN_FIRST;
    let k_hi = n - min_second;
    if k_hi < k_lo {
        return Err(AnalysisError::TooFewPoints {
            needed: MIN_SAMPLES,
            found: n,
            dropped: 0,
            outside_window: 0,
        });
    }

    // The sums of partition k (second segment from sample k on), for the search and for the
    // coefficients at the chosen (k, c).
    let partition = |k: usize| {
        let m = (n - k) as f64;
        let (a1, a2, b0, b1) = (s1[k], s2[k], t0[k], t1[k]);
        Partition {
            m,
            a1,
            a2,
            big_a: a2 - a1 * a1 / nf - a2 * a2 / suu,
            big_b: a1 - a1 * m / nf - a2 * a1 / suu,
            big_c: m - m * m / nf - a1 * a1 / suu,
            p: b1 - a2 * suv / suu,
            q: b0 - a1 * suv / suu,
        }
    };

    // (reduction g, partition k, centred breakpoint c)
    let mut best: Option<(f64, usize, f64)> = None;
    for k in k_lo..=k_hi {
        let Partition {
            m,
            a1,
            a2,
            big_a,
            big_b,
            big_c,
            p,
            q,
        } = partition(k);
        let reduction = |c: f64| -> f64 {
            let d = big_a - 2.0 * big_b * c + big_c * c * c;
            let z2 = a2 - 2.0 * c * a1 + c * c * m; // |z|², scale of d
            if not_above(d, 1e-12 * z2) {
                return 0.0;
            }
            let g = (p - c * q).powi(2) / d;
            // Guards against cancellation: the reduction can never exceed RSS0.
            if g.is_finite() && g <= rss0 * (1.0 + 1e-9) {
                g
            } else {
                0.0
            }
        };
        let (lo, hi) = (uc[k - 1], uc[k]);
        let mut candidates = [Some(lo), None, Some(hi)];
        let denom = q * big_b - p * big_c;
        if denom != 0.0 {
            let c_star = (q * big_a - p * big_b) / denom;
            if c_star > lo && c_star < hi {
                candidates[1] = Some(c_star);
            }
        }
        for c in candidates.into_iter().flatten() {
            let g = reduction(c);
            if best.is_none_or(|(bg, _, _)| g > bg) {
                best = Some((g, k, c));
            }
        }
    }
    let Some((g, k, c)) = best else {
        return Err(AnalysisError::NoSecondSegment);
    };
    if not_above(g, 0.0) {
        return Err(AnalysisError::NoSecondSegment);
    }

    // Coefficients at (k, c): β2 = (p − c q)/|r(z)|², then β0, β1 from v − β2 z on [1, U].
    let pt = partition(k);
    let d = pt.big_a - 2.0 * pt.big_b * c + pt.big_c * c * c;
    let beta2 = (pt.p - c * pt.q) / d;
    let sum_z = pt.a1 - c * pt.m;
    let sum_uz = pt.a2 - c * pt.a1;
    let beta1 = (suv - beta2 * sum_uz) / suu;
    let beta0 = -beta2 * sum_z / nf;

    let breakpoint = c + u_mean;
    let slope_first = beta1;
    let intercept_first = v_mean + beta0 - beta1 * u_mean;
    let slope_second = beta1 + beta2;
    let intercept_second = intercept_first - beta2 * breakpoint;
    let mut fit = TwoSegmentFit {
        breakpoint,
        slope_first,
        intercept_first,
        slope_second,
        intercept_second,
        rss: 0.0,
        n,
        n_first: 0,
        at_bound: false,
    };
    fit.rss = (0..n).map(|i| (v[i] - fit.predict(u[i])).powi(2)).sum();
    fit.n_first = u[..n].iter().filter(|&&x| x <= breakpoint).count();
    let tol = 1e-9 * u_span;
    fit.at_bound = c <= uc[k_lo - 1] + tol || c >= uc[k_hi] - tol;
    if !(fit.rss.is_finite() && breakpoint.is_finite() && slope_second.is_finite()) {
        return Err(AnalysisError::NoSecondSegment);
    }
    Ok(fit)
}

/// The sums of one partition of the samples (the second segment from sample k on), centred:
/// m = n − k, a1 = Σ U, a2 = Σ U², over i ≥ k; |r(z)|² = A − 2 B c + C c² for the hinge
/// z = (U − c)₊ with the straight line projected out, and its products with V, p − c q.
struct Partition {
    m: f64,
    a1: f64,
    a2: f64,
    big_a: f64,
    big_b: f64,
    big_c: f64,
    p: f64,
    q: f64,
}

/// Standard error of the second slope and the R² values of a fit made by
/// [`fit_two_segments`] on the same samples.
pub fn fit_quality(u: &[f64], v: &[f64], fit: &TwoSegmentFit) -> FitQuality {
    let n = u.len().min(v.len());
    let c = fit.breakpoint;
    // Design [1, u, (u − c)₊] at the fitted c; var(β1 + β2) = σ̂² aᵀ (XᵀX)⁻¹ a, a = (0, 1, 1).
    // u is centred first for conditioning (it changes β0 only).
    let u_mean = u[..n].iter().sum::<f64>() / n as f64;
    let mut xtx = [[0.0f64; 3]; 3];
    for &ui in &u[..n] {
        let row = [1.0, ui - u_mean, (ui - c).max(0.0)];
        for (a, ra) in row.iter().enumerate() {
            for (b, rb) in row.iter().enumerate() {
                xtx[a][b] += ra * rb;
            }
        }
    }
    let slope_stderr = invert3(&xtx).and_then(|inv| {
        let var_coef = inv[1][1] + inv[2][2] + 2.0 * inv[1][2];
        let dof = n as f64 - 4.0;
        if dof > 0.0 && var_coef >= 0.0 {
            Some((fit.rss / dof * var_coef).max(0.0).sqrt())
        } else {
            None
        }
    });
    let segment_r2 = |pick: &dyn Fn(f64) -> bool| -> Option<f64> {
        let idx: Vec<usize> = (0..n).filter(|&i| pick(u[i])).collect();
        if idx.len() < 2 {
            return None;
        }
        let mean = idx.iter().map(|&i| v[i]).sum::<f64>() / idx.len() as f64;
        let tss: f64 = idx.iter().map(|&i| (v[i] - mean).powi(2)).sum();
        let rss: f64 = idx
            .iter()
            .map(|&i| (v[i] - fit.predict(u[i])).powi(2))
            .sum();
        r_squared(rss, tss)
    };
    FitQuality {
        slope_stderr,
        r2_first: segment_r2(&|x| x <= c),
        r2_second: segment_r2(&|x| x > c),
        r2: segment_r2(&|_| true),
    }
}

/// Inverse of a symmetric 3×3 matrix by cofactors; `None` when (nearly) singular.
fn invert3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let cof =
        |r0: usize, r1: usize, c0: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let c00 = cof(1, 2, 1, 2);
    let c01 = -cof(1, 2, 0, 2);
    let c02 = cof(1, 2, 0, 1);
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    let scale = m.iter().flatten().fold(0.0f64, |a, x| a.max(x.abs()));
    if not_above(det.abs(), 1e-14 * scale.powi(3)) {
        return None;
    }
    let c10 = -cof(0, 2, 1, 2);
    let c11 = cof(0, 2, 0, 2);
    let c12 = -cof(0, 2, 0, 1);
    let c20 = cof(0, 1, 1, 2);
    let c21 = -cof(0, 1, 0, 2);
    let c22 = cof(0, 1, 0, 1);
    // inverse = adjugate / det, adjugate = transpose of the cofactor matrix.
    Some([
        [c00 / det, c10 / det, c20 / det],
        [c01 / det, c11 / det, c21 / det],
        [c02 / det, c12 / det, c22 / det],
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// Direct least squares of v on [1, u, (u − c)₊] at a given c: the RSS.
    fn rss_at(u: &[f64], v: &[f64], c: f64) -> f64 {
        let mut xtx = [[0.0; 3]; 3];
        let mut xtv = [0.0; 3];
        for (ui, vi) in u.iter().zip(v) {
            let row = [1.0, *ui, (ui - c).max(0.0)];
            for a in 0..3 {
                xtv[a] += row[a] * vi;
                for b in 0..3 {
                    xtx[a][b] += row[a] * row[b];
                }
            }
        }
        let inv = invert3(&xtx).unwrap();
        let beta: Vec<f64> = (0..3)
            .map(|a| (0..3).map(|b| inv[a][b] * xtv[b]).sum())
            .collect();
        u.iter()
            .zip(v)
            .map(|(ui, vi)| (vi - beta[0] - beta[1] * ui - beta[2] * (ui - c).max(0.0)).powi(2))
            .sum()
    }

    fn two_segment(u: &[f64], c: f64, s1: f64, s2: f64, f: f64) -> Vec<f64> {
        u.iter()
            .map(|&x| {
                if x <= c {
                    f + s1 * x
                } else {
                    f + s1 * c + s2 * (x - c)
                }
            })
            .collect()
    }

    #[test]
    fn exact_two_segment_data_is_recovered_to_rounding() {
        let u: Vec<f64> = (0..40).map(|i| 0.05 * i as f64).collect();
        // Breakpoint 0.53 lies inside a gap (0.50, 0.55): the closed form must find it.
        let v = two_segment(&u, 0.53, 2.0, 18.0, 0.4);
        let fit = fit_two_segments(&u, &v).unwrap();
        assert!((fit.breakpoint - 0.53).abs() < 1e-9, "{fit:?}");
        assert!((fit.slope_first - 2.0).abs() < 1e-9);
        assert!((fit.slope_second - 18.0).abs() < 1e-9);
        assert!((fit.intercept_second - (0.4 + 2.0 * 0.53 - 18.0 * 0.53)).abs() < 1e-9);
        assert!(fit.rss < 1e-18);
        assert!(!fit.at_bound);
        assert_eq!(fit.n_first, 11);
        let q = fit_quality(&u, &v, &fit);
        assert!(q.slope_stderr.unwrap() < 1e-8);
        assert!((q.r2_second.unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn search_matches_a_brute_force_scan_on_noisy_data() {
        let mut rng = SplitMix64::new(11);
        let u: Vec<f64> = (0..60).map(|i| 0.02 * i as f64 + 0.01).collect();
        let mut v = two_segment(&u, 0.4, 1.0, 6.0, 0.0);
        for x in v.iter_mut() {
            *x += 0.3 * rng.normal();
        }
        let fit = fit_two_segments(&u, &v).unwrap();
        // Scan c finely over the allowed range [u_2, u_{n - n/2}].
        let (lo, hi) = (u[2], u[30]);
        let mut best = f64::INFINITY;
        for j in 0..=20_000 {
            let c = lo + (hi - lo) * j as f64 / 20_000.0;
            best = best.min(rss_at(&u, &v, c));
        }
        assert!(fit.rss <= best * (1.0 + 1e-9), "{} vs {}", fit.rss, best);
        assert!((rss_at(&u, &v, fit.breakpoint) - fit.rss).abs() < 1e-9 * fit.rss);
    }

    #[test]
    fn bounds_are_enforced_and_flagged() {
        // True break near the end: the search may not go past half of the samples.
        let u: Vec<f64> = (0..20).map(|i| i as f64).collect();
        let v = two_segment(&u, 16.0, 1.0, 5.0, 0.0);
        let fit = fit_two_segments(&u, &v).unwrap();
        assert!(fit.breakpoint <= u[10] + 1e-12, "{fit:?}");
        assert!(fit.at_bound);
        // True break at the very start: bounded below by the third sample.
        let v = two_segment(&u, 0.5, 10.0, 1.0, 0.0);
        let fit = fit_two_segments(&u, &v).unwrap();
        assert!(fit.breakpoint >= u[2] - 1e-12 && fit.at_bound, "{fit:?}");
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let u: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let line: Vec<f64> = u.iter().map(|x| 3.0 * x + 1.0).collect();
        assert_eq!(
            fit_two_segments(&u, &line),
            Err(AnalysisError::NoSecondSegment)
        );
        assert_eq!(
            fit_two_segments(&[1.0; 8], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 9.0]),
            Err(AnalysisError::DegenerateDepths)
        );
        assert!(matches!(
            fit_two_segments(&u[..5], &line[..5]),
            Err(AnalysisError::TooFewPoints { found: 5, .. })
        ));
        assert_eq!(
            fit_two_segments(&u, &[2.0; 10]),
            Err(AnalysisError::NoSecondSegment)
        );
    }
}
