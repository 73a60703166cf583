//! The answer's estimators (docs/model.md, "Estimators"): the primary slope k and h0 as the
//! paper reads it.
//!
//! **Primary slope** (`deep`, breakpoint-free): ordinary least squares of F* against x = h/R̃
//! (surface origin) over the deep window
//!
//!   F* = f0 + k x,   x ∈ [x_lo, x_hi],   x_lo = max(0.15, d/R̃),   x_hi = L/R̃,
//!
//! k̂ = S_xF / S_xx, se(k̂) = √(RSS / (n − 2) / S_xx), K = lg k, k_bulk = k/φ. The window starts
//! below the shallow transient (the paper's h0/R̃ ≈ 0.15, and at least one grain diameter, where
//! the first contacts are still forming) and ends at h = L. With no breakpoint to place, the
//! packing's scatter no longer moves the slope's window from seed to seed. The 95% interval is
//! the percentile interval of a moving-block residual bootstrap of the line (block length from
//! the residuals' lag-1 autocorrelation, [`super::fit::block_length`]; residuals centred and
//! inflated by √(n/(n − 2))).
//!
//! **h0 as the paper reads it** (`h0_log`, the paper's Fig. 9): the break of the continuous
//! two-segment least-squares line ([`super::segmented`]) in (x, lg F*), with x measured from
//! the first contact (the shallowest sample with a non-zero bottom force) to h = L, samples with
//! F_bottom ≤ 0 left out; its second slope is Eq. 8's K read literally (lg F* linear in x,
//! `k_semilog`). Interval: the two-segment fit's block bootstrap.

use super::fit::{block_length, bootstrap_two_segments, fit_points, percentile_interval};
use super::fit::{FitModel, FitOptions, Origin};
use super::normalise::Normalisation;
use super::segmented::fit_two_segments;
use super::stats::{fit_line, seed_from_values};
use super::{lg, AnalysisError};
use crate::curve::Curve;
use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// The deep window never starts above this x = h/R̃ (the paper's h0/R̃ = 0.15).
pub const DEEP_X_MIN_FLOOR: f64 = 0.15;

/// Fewest samples in the deep window for a slope.
pub const MIN_DEEP_SAMPLES: usize = 5;

/// Which slope a table, a replicate target or a refinement reads.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Estimator {
    /// The primary slope: least squares over the deep window, h0 from (x, lg F*).
    #[default]
    Deep,
    /// The second slope of the bounded two-segment line in (x, F*) and its breakpoint.
    TwoSegment,
}

impl Estimator {
    pub fn as_str(self) -> &'static str {
        match self {
            Estimator::Deep => "deep",
            Estimator::TwoSegment => "two-segment",
        }
    }

    /// What a table row's k and h0 are, in words (table headers and captions).
    pub fn describe(self) -> &'static str {
        match self {
            Estimator::Deep => {
                "k: least-squares slope of F* over x = h/R̃ in [max(0.15, d/R̃), L/R̃]; \
                 h0: break of two lines in (x, lg F*) from first contact"
            }
            Estimator::TwoSegment => {
                "k: second slope of the two-segment line in (x, F*); h0: its breakpoint"
            }
        }
    }
}

impl std::str::FromStr for Estimator {
    type Err = AnalysisError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "deep" => Ok(Estimator::Deep),
            "two-segment" => Ok(Estimator::TwoSegment),
            other => Err(AnalysisError::UnknownOption {
                what: "estimator",
                name: other.to_string(),
                expected: "deep, two-segment",
            }),
        }
    }
}

impl std::fmt::Display for Estimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The primary slope of one curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeepSlope {
    /// Window start, x = h/R̃ (surface origin, inclusive).
    pub x_min: f64,
    /// Window end, x = h/R̃ (inclusive).
    pub x_max: f64,
    /// Samples in the window.
    pub n: usize,
    /// k = dF*/dx, material basis (dimensionless).
    pub k: f64,
    /// Least-squares standard error of k (independent errors assumed).
    pub k_stderr: Option<f64>,
    /// Bootstrap 95% interval of k, [lo, hi].
    pub k_ci: Option<[f64; 2]>,
    /// K = lg k (null when k ≤ 0).
    pub k_lg: Option<f64>,
    /// Intercept f0 of the line at x = 0, material basis.
    pub f0: f64,
    /// k_bulk = k/φ, when φ is known.
    pub k_bulk: Option<f64>,
    /// K_bulk = lg(k/φ), when φ is known and k > 0.
    pub k_lg_bulk: Option<f64>,
    pub r2: Option<f64>,
    /// Resamples that gave a slope.
    pub bootstrap_n: usize,
    /// Block length of the residual bootstrap (1: independent resampling).
    pub bootstrap_block: usize,
}

/// h0 as the paper reads it: the break of two lines in (x, lg F*), first-contact origin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogBreak {
    /// Depth of the first contact below the mean free surface, m (negative: above it).
    pub origin_shift_m: f64,
    /// h0/R̃, measured from the first contact.
    pub h0_over_r: f64,
    /// h0/d (d the mean grain diameter).
    pub h0_over_d: f64,
    /// h0, m, from the first contact.
    pub h0_m: f64,
    /// Bootstrap 95% interval of h0/R̃, [lo, hi].
    pub h0_over_r_ci: Option<[f64; 2]>,
    /// The break sits on a bound of the search (3 samples in the first segment, or half of
    /// them in the second).
    pub at_bound: bool,
    /// Slope of lg F* against x beyond the break: Eq. 8's K read literally (per unit x).
    pub k_semilog: f64,
    /// Slope of lg F* against x before the break.
    pub k_semilog_first: f64,
    pub n: usize,
    pub n_first: usize,
}

/// The deep window [x_lo, x_hi] of a curve, with `x_min`/`x_max` overriding the defaults.
pub fn deep_window(
    curve: &Curve,
    norm: &Normalisation,
    x_min: Option<f64>,
    x_max: Option<f64>,
) -> (f64, f64) {
    let lo = x_min.unwrap_or_else(|| DEEP_X_MIN_FLOOR.max(norm.d_mean_m / norm.radius_m));
    let deepest = curve
        .samples
        .iter()
        .map(|s| norm.x(s.depth_m))
        .fold(f64::NEG_INFINITY, f64::max);
    let hi = x_max.unwrap_or_else(|| norm.height_m.map_or(deepest, |l| norm.x(l)));
    (lo, hi)
}

/// The primary slope over `window` (x = h/R̃, surface origin), with `resamples` bootstrap
/// resamples for its interval (0: none). Inputs are checked by the caller (finite samples).
pub fn fit_deep(
    curve: &Curve,
    norm: &Normalisation,
    window: (f64, f64),
    resamples: usize,
) -> Result<DeepSlope, AnalysisError> {
    let (lo, hi) = window;
    let mut pts: Vec<(f64, f64)> = curve
        .samples
        .iter()
        .map(|s| (norm.x(s.depth_m), norm.f_star(s.f_bottom_n)))
        .filter(|(x, _)| *x >= lo && *x <= hi)
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (u, v): (Vec<f64>, Vec<f64>) = pts.into_iter().unzip();
    let n = u.len();
    let too_few = AnalysisError::TooFewPoints {
        needed: MIN_DEEP_SAMPLES,
        found: n,
        dropped: 0,
        outside_window: curve.len() - n,
    };
    if n < MIN_DEEP_SAMPLES {
        return Err(too_few);
    }
    let line = fit_line(&u, &v).ok_or(AnalysisError::DegenerateDepths)?;
    let (k_ci, bootstrap_n, bootstrap_block) = bootstrap_line(&u, &v, &line, resamples);
    let phi = norm.solid_fraction;
    let k = line.slope;
    let k_bulk = phi.map(|p| k / p);
    Ok(DeepSlope {
        x_min: lo,
        x_max: hi,
        n,
        k,
        k_stderr: line.slope_stderr,
        k_ci,
        k_lg: (k > 0.0).then(|| lg(k)),
        f0: line.intercept,
        k_bulk,
        k_lg_bulk: k_bulk.filter(|k| *k > 0.0).map(lg),
        r2: line.r2,
        bootstrap_n,
        bootstrap_block,
    })
}

/// Moving-block residual bootstrap of a straight line: the slope's percentile interval, the
/// resamples that gave one, the block length.
fn bootstrap_line(
    u: &[f64],
    v: &[f64],
    line: &super::stats::LineFit,
    resamples: usize,
) -> (Option<[f64; 2]>, usize, usize) {
    let n = u.len();
    if resamples == 0 || n < 3 {
        return (None, 0, 0);
    }
    let fitted: Vec<f64> = u.iter().map(|x| line.intercept + line.slope * x).collect();
    let mut residuals: Vec<f64> = v.iter().zip(&fitted).map(|(a, f)| a - f).collect();
    let mean = residuals.iter().sum::<f64>() / n as f64;
    let inflate = (n as f64 / (n as f64 - 2.0)).sqrt();
    residuals
        .iter_mut()
        .for_each(|r| *r = (*r - mean) * inflate);
    let block = block_length(&residuals);
    let mut rng = SplitMix64::new(seed_from_values(0xDEE9, u.iter().chain(v).copied()));
    let mut slopes = Vec::with_capacity(resamples);
    let mut v_star = vec![0.0; n];
    for _ in 0..resamples {
        let mut i = 0;
        while i < n {
            let start = rng.below(n - block + 1);
            for j in 0..block.min(n - i) {
                v_star[i + j] = fitted[i + j] + residuals[start + j];
            }
            i += block;
        }
        if let Some(f) = fit_line(u, &v_star) {
            slopes.push(f.slope);
        }
    }
    let n_ok = slopes.len();
    (percentile_interval(slopes), n_ok, block)
}

/// h0 as the paper reads it (module docs), with `resamples` bootstrap resamples.
pub fn fit_log_break(
    curve: &Curve,
    norm: &Normalisation,
    resamples: usize,
) -> Result<LogBreak, AnalysisError> {
    let options = FitOptions {
        model: FitModel::Semilog,
        origin: Origin::Contact,
        x_min: None,
        x_max: None,
        bootstrap_resamples: resamples,
    };
    let mut pts = fit_points(curve, norm, &options)?;
    // to h = L in the curve's own (surface) frame
    if let Some(l) = norm.height_m {
        let x_end = norm.x(l - pts.origin_shift_m);
        let keep = pts.u.iter().take_while(|x| **x <= x_end + 1e-9).count();
        pts.u.truncate(keep);
        pts.v.truncate(keep);
    }
    let two = fit_two_segments(&pts.u, &pts.v)?;
    let (breaks, _, _) = bootstrap_two_segments(&pts, &two, resamples);
    let h0_m = two.breakpoint * norm.radius_m;
    Ok(LogBreak {
        origin_shift_m: pts.origin_shift_m,
        h0_over_r: two.breakpoint,
        h0_over_d: h0_m / norm.d_mean_m,
        h0_m,
        h0_over_r_ci: percentile_interval(breaks),
        at_bound: two.at_bound,
        k_semilog: two.slope_second,
        k_semilog_first: two.slope_first,
        n: two.n,
        n_first: two.n_first,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::fit::tests::{norm_for, Synthetic};

    fn paperish(sigma: f64, seed: u64) -> Synthetic {
        Synthetic {
            x0: 0.3,
            k1: 30.0,
            k: 10.0,
            f_start: 0.0,
            sigma,
            ar1: 0.0,
            seed,
        }
    }

    #[test]
    fn the_deep_slope_of_a_straight_deep_curve_is_exact_and_its_window_is_the_default() {
        let norm = norm_for("cylinder", 0.010, 1500.0, Some(0.6)).with_height(0.025);
        let curve = paperish(0.0, 1).curve(&norm);
        let (lo, hi) = deep_window(&curve, &norm, None, None);
        assert!((lo - 0.325).abs() < 1e-12, "d/R̃ = 3.25/10 beats 0.15: {lo}");
        assert!((hi - 2.5).abs() < 1e-12, "L/R̃: {hi}");
        let d = fit_deep(&curve, &norm, (lo, hi), 200).unwrap();
        assert!((d.k - 10.0).abs() < 1e-9, "{d:?}");
        assert!((d.k_lg.unwrap() - 1.0).abs() < 1e-9);
        assert!((d.k_lg_bulk.unwrap() - (10.0f64 / 0.6).log10()).abs() < 1e-9);
        assert!(
            (87..=90).contains(&d.n),
            "x = 0.325 … 2.5 at 0.025 steps: {}",
            d.n
        );
        // a big intruder: 0.15 wins over d/R̃
        let big = norm_for("cylinder", 0.040, 1500.0, None).with_height(0.05);
        let (lo, hi) = deep_window(&curve, &big, None, None);
        assert!((lo - 0.15).abs() < 1e-12 && (hi - 1.25).abs() < 1e-12);
        // the user's window wins over both
        assert_eq!(deep_window(&curve, &norm, Some(0.5), Some(2.0)), (0.5, 2.0));
    }

    #[test]
    fn the_deep_slope_scatters_less_than_the_two_segment_slope_on_noisy_curves() {
        // 40 noisy curves with a break at 0.3: the breakpoint-free slope's spread is smaller
        // than the two-segment second slope's, and its intervals cover the truth.
        let norm = norm_for("cylinder", 0.010, 1500.0, None).with_height(0.025);
        let (mut deep, mut two, mut covered) = (Vec::new(), Vec::new(), 0);
        for seed in 0..40 {
            let curve = paperish(1.0, 500 + seed).curve(&norm);
            let fit = crate::analysis::fit_curve(&curve, &norm, &FitOptions::default()).unwrap();
            let d = fit.deep.unwrap();
            let [lo, hi] = d.k_ci.unwrap();
            covered += usize::from(lo <= 10.0 && hi >= 10.0);
            deep.push(d.k);
            two.push(fit.slope);
        }
        let sd = |v: &[f64]| {
            crate::analysis::stats::Summary::of(v.iter().copied())
                .std
                .unwrap()
        };
        assert!(sd(&deep) < sd(&two), "{} vs {}", sd(&deep), sd(&two));
        assert!(covered >= 34, "{covered} of 40");
    }

    #[test]
    fn the_log_break_finds_the_paper_s_h0_from_first_contact() {
        // F* = 30 x up to x = 0.3 (from first contact), then slope 10: in lg F* the steep
        // rise ends at the break.
        let norm = norm_for("cylinder", 0.010, 1500.0, None).with_height(0.025);
        let syn = Synthetic {
            f_start: 0.2,
            ..paperish(0.0, 1)
        };
        let b = fit_log_break(&syn.curve(&norm), &norm, 100).unwrap();
        assert!(!b.at_bound, "{b:?}");
        assert!(b.h0_over_r > 0.05 && b.h0_over_r < 0.8, "{b:?}");
        assert!(b.k_semilog_first > b.k_semilog && b.k_semilog > 0.0);
        assert!((b.h0_over_d - b.h0_over_r * 10.0 / 3.25).abs() < 1e-9);
        let [lo, hi] = b.h0_over_r_ci.unwrap();
        assert!(lo <= hi);
    }

    #[test]
    fn too_short_a_window_is_an_error_that_counts_the_samples() {
        let norm = norm_for("cylinder", 0.010, 1500.0, None).with_height(0.025);
        let curve = paperish(0.0, 1).curve(&norm);
        match fit_deep(&curve, &norm, (1.0, 1.05), 0) {
            Err(AnalysisError::TooFewPoints { needed, found, .. }) => {
                assert_eq!((needed, found), (MIN_DEEP_SAMPLES, 3));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            "two-segment".parse::<Estimator>(),
            Ok(Estimator::TwoSegment)
        );
        assert!("ols".parse::<Estimator>().is_err());
    }
}
