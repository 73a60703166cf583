//! The h0/K fit of one curve (README "Fitting curves", paper Eq. 8), the content of `fit.json`.
//!
//! Coordinates (x = h / R̃, F* = F_bottom / (ρ g S R̃), lg = log10):
//! - `linear` (default): v = F* against u = x. Beyond the break F* = f0 + k x; h0/R̃ is the
//!   breakpoint, k the second slope and K = lg k the paper's scale (`k_lg`). On the bulk
//!   basis F*_bulk = F*/φ, so k_bulk = k/φ and K_bulk = K − lg φ (`k_lg_bulk`).
//! - `semilog`: v = lg F* against u = x (Eq. 8 as printed, lg F* = f0 + K x); slope = K.
//! - `loglog`: v = lg F* against u = lg x; the breakpoint is lg(h0/R̃).
//!
//! Each is the bounded continuous two-segment least-squares line of [`super::segmented`].
//! Samples with h ≤ 0 are dropped and counted; the log models also drop F_bottom ≤ 0.
//! Depth origin: `surface` (h as in the curve) or `contact` (h measured from the shallowest
//! sample with a non-zero bottom force). Window: x_min ≤ x ≤ x_max (in the chosen origin).
//!
//! Uncertainty: `slope_stderr` is the least-squares standard error given the breakpoint
//! (n − 4 degrees of freedom). The 95% intervals are percentile intervals of a
//! moving-block residual bootstrap, refitting the breakpoint each time: residuals are
//! centred and inflated by √(n/(n − 4)); the block length comes from their lag-1
//! autocorrelation ρ (1 when ρ is insignificant, else 2(1 + ρ)/(1 − ρ)), so that the serially
//! correlated noise of DEM curves (force chains live over several sampling windows) is not
//! resampled as if independent. Checked on synthetic curves: ≈ 94–95% coverage with
//! independent noise; with AR(1) noise of ρ = 0.7 ≈ 80–85% (the textbook ±1.96 se gives
//! ≈ 52% there), so intervals on strongly correlated curves are still somewhat narrow.
//! The generator is seeded by a hash of the fitted data: the same curve gives the same
//! interval.

use super::lateral::{fit_lateral, LateralFit};
use super::normalise::Normalisation;
use super::primary::{deep_window, fit_deep, fit_log_break, DeepSlope, Estimator, LogBreak};
use super::segmented::{fit_quality, fit_two_segments, TwoSegmentFit, MIN_SAMPLES};
use super::stats::{not_above, quantile_sorted, seed_from_values};
use super::{lg, AnalysisError};
use crate::curve::Curve;
use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// Which coordinates the two-segment line is fitted in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FitModel {
    /// F* against x.
    #[default]
    Linear,
    /// lg F* against x.
    Semilog,
    /// lg F* against lg x.
    Loglog,
}

impl FitModel {
    pub fn as_str(self) -> &'static str {
        match self {
            FitModel::Linear => "linear",
            FitModel::Semilog => "semilog",
            FitModel::Loglog => "loglog",
        }
    }

    /// Axis names of the fit's coordinates (u, v), for plots.
    pub fn axis_names(self) -> (&'static str, &'static str) {
        match self {
            FitModel::Linear => ("x = h/R", "F* = F_bottom/(ρgSR)"),
            FitModel::Semilog => ("x = h/R", "lg F*"),
            FitModel::Loglog => ("lg x", "lg F*"),
        }
    }
}

impl FromStr for FitModel {
    type Err = AnalysisError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "linear" => Ok(FitModel::Linear),
            "semilog" => Ok(FitModel::Semilog),
            "loglog" => Ok(FitModel::Loglog),
            other => Err(AnalysisError::UnknownOption {
                what: "model",
                name: other.to_string(),
                expected: "linear, semilog, loglog",
            }),
        }
    }
}

impl std::fmt::Display for FitModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Where h = 0 lies.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Origin {
    /// The mean free surface z_s: h as recorded in the curve.
    #[default]
    Surface,
    /// The shallowest sample with a non-zero bottom force.
    Contact,
}

impl Origin {
    pub fn as_str(self) -> &'static str {
        match self {
            Origin::Surface => "surface",
            Origin::Contact => "contact",
        }
    }
}

impl FromStr for Origin {
    type Err = AnalysisError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "surface" => Ok(Origin::Surface),
            "contact" => Ok(Origin::Contact),
            other => Err(AnalysisError::UnknownOption {
                what: "origin",
                name: other.to_string(),
                expected: "surface, contact",
            }),
        }
    }
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The fewest samples a fit can use (3 in the first segment, half in the second).
pub const MIN_FIT_SAMPLES: usize = MIN_SAMPLES;

/// Default number of bootstrap resamples.
pub const DEFAULT_BOOTSTRAP_RESAMPLES: usize = 500;

/// Fewest successful resamples for an interval to be reported.
const MIN_BOOTSTRAP_SUCCESSES: usize = 20;

/// How to fit a curve. `Default` is the CLI's default: linear, surface origin, no window.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitOptions {
    pub model: FitModel,
    pub origin: Origin,
    /// Lowest x = h/R̃ fitted (inclusive), in the chosen origin.
    pub x_min: Option<f64>,
    /// Highest x = h/R̃ fitted (inclusive).
    pub x_max: Option<f64>,
    /// Bootstrap resamples for the 95% intervals (0: no intervals).
    pub bootstrap_resamples: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            model: FitModel::Linear,
            origin: Origin::Surface,
            x_min: None,
            x_max: None,
            bootstrap_resamples: DEFAULT_BOOTSTRAP_RESAMPLES,
        }
    }
}

/// The samples a fit uses, in its own coordinates (u, v), sorted by u; plus the samples
/// left out by the window (for plots) and the counts.
#[derive(Clone, Debug, PartialEq)]
pub struct FitPoints {
    pub model: FitModel,
    pub u: Vec<f64>,
    pub v: Vec<f64>,
    /// Samples with h > 0 (and F > 0 for the log models) outside the window, as (u, v).
    pub outside: Vec<(f64, f64)>,
    /// Depth of the origin in the curve's (surface) frame, m: 0 for `surface`.
    pub origin_shift_m: f64,
    pub n_samples: usize,
    /// Dropped for h ≤ 0, or F ≤ 0 in a log model.
    pub n_dropped: usize,
    pub n_outside_window: usize,
}

/// The analysis of one curve: `fit.json` and the output of `demsweep fit`.
/// Optional fields serialise as `null`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurveFit {
    pub model: FitModel,
    pub origin: Origin,
    /// Depth of the origin below the mean free surface, m (0 for `surface`; negative when
    /// the first contact is above the mean surface).
    pub origin_shift_m: f64,
    pub x_min: Option<f64>,
    pub x_max: Option<f64>,
    /// Breakpoint depth over the equivalent radius, h0/R̃.
    pub h0_over_r: f64,
    /// Breakpoint depth over the mean grain diameter, h0/d.
    pub h0_over_d: f64,
    /// Breakpoint depth, m.
    pub h0_m: f64,
    /// The breakpoint sits on a search bound (3 samples in the first segment, or half of
    /// the samples in the second): the data may want it elsewhere.
    pub breakpoint_at_bound: bool,
    /// Second slope: k (`linear`) or K (`semilog`, `loglog`), material basis.
    pub slope: f64,
    pub slope_stderr: Option<f64>,
    /// K = lg k for `linear` (null for the log models, whose `slope` is already K, and when
    /// k ≤ 0).
    pub k_lg: Option<f64>,
    /// Intercept at u = 0 of the second segment's line, material basis.
    pub f0: f64,
    /// Bed solid fraction φ used for the bulk basis.
    pub solid_fraction: Option<f64>,
    /// Second slope on the bulk basis (k/φ for `linear`; equal to `slope` for log models).
    pub slope_bulk: Option<f64>,
    /// K_bulk = lg(k/φ) for `linear` with φ known, else null.
    pub k_lg_bulk: Option<f64>,
    /// f0 on the bulk basis (f0/φ for `linear`, f0 − lg φ for log models).
    pub f0_bulk: Option<f64>,
    /// First segment's slope and intercept at u = 0, fit coordinates.
    pub slope_first: f64,
    pub f0_first: f64,
    /// Breakpoint in the fit's u coordinate (x, or lg x for `loglog`).
    pub breakpoint: f64,
    pub r2_first: Option<f64>,
    pub r2_second: Option<f64>,
    pub r2: Option<f64>,
    /// Residual sum of squares in fit coordinates.
    pub rss: f64,
    pub n_samples: usize,
    pub n_used: usize,
    /// Left out for h ≤ 0 (and F ≤ 0 in the log models).
    pub n_dropped: usize,
    pub n_outside_window: usize,
    pub n_first: usize,
    pub n_second: usize,
    /// Bootstrap 95% interval of h0/R̃, [lo, hi].
    pub h0_over_r_ci: Option<[f64; 2]>,
    /// Bootstrap 95% interval of `slope`, [lo, hi].
    pub slope_ci: Option<[f64; 2]>,
    /// Resamples that gave a fit (of `bootstrap_resamples` requested).
    pub bootstrap_n: usize,
    /// Block length of the residual bootstrap (1: independent resampling).
    pub bootstrap_block: usize,
    /// Lateral power laws (paper Eqs. 6–7), same origin, whole curve (no window).
    pub lateral: LateralFit,
    /// Version of the estimators that made this fit ([`FIT_VERSION`]); a stored fit of an
    /// older version is refitted from its curve (0: before the primary slope existed).
    #[serde(default)]
    pub fit_version: u32,
    /// The primary slope ([`super::primary`]): least squares over the deep window, in the
    /// window `x_min`/`x_max` when given. `None` when it cannot be made (`deep_error` says why).
    #[serde(default)]
    pub deep: Option<DeepSlope>,
    #[serde(default)]
    pub deep_error: Option<String>,
    /// h0 as the paper reads it: the break of two lines in (x, lg F*), from first contact.
    #[serde(default)]
    pub h0_log: Option<LogBreak>,
    #[serde(default)]
    pub h0_log_error: Option<String>,
}

/// A run's fit as stored and served: `fit.json`, or why the curve could not be fitted
/// (`{"error": "<reason>"}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FitOutcome {
    Fit(Box<CurveFit>),
    Error {
        /// Why the fit failed.
        error: String,
    },
}

impl FitOutcome {
    /// The fit, when there is one.
    pub fn fit(&self) -> Option<&CurveFit> {
        match self {
            FitOutcome::Fit(f) => Some(f),
            FitOutcome::Error { .. } => None,
        }
    }

    /// The fit, when there is one, by value.
    pub fn into_fit(self) -> Option<CurveFit> {
        match self {
            FitOutcome::Fit(f) => Some(*f),
            FitOutcome::Error { .. } => None,
        }
    }

    /// Whether this outcome was made by today's estimators ([`FIT_VERSION`]); a failed fit
    /// is current (a refit fails the same way).
    pub fn is_current(&self) -> bool {
        self.fit().is_none_or(|f| f.fit_version == FIT_VERSION)
    }
}

impl From<Result<CurveFit, AnalysisError>> for FitOutcome {
    fn from(r: Result<CurveFit, AnalysisError>) -> Self {
        match r {
            Ok(f) => FitOutcome::Fit(Box::new(f)),
            Err(e) => FitOutcome::Error {
                error: e.to_string(),
            },
        }
    }
}

/// Version of the estimators in [`CurveFit`]: 2 added the primary slope and the paper's h0.
pub const FIT_VERSION: u32 = 2;

/// What one estimator says of one run: the values tables, replicate targets and refinement
/// read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatedSlope {
    /// k, material basis.
    pub k: f64,
    pub k_bulk: Option<f64>,
    /// K = lg k (None when k ≤ 0).
    pub k_lg: Option<f64>,
    pub k_lg_bulk: Option<f64>,
    /// h0/R̃ and h0/d of the estimator's h0 definition.
    pub h0_over_r: f64,
    pub h0_over_d: f64,
    /// h0 sits on a bound of its search.
    pub h0_at_bound: bool,
}

impl CurveFit {
    /// The values `estimator` reads from this fit; `None` when it could not be made (the
    /// primary slope of a too-short curve, or a stored fit older than the estimator). The
    /// primary estimator takes h0 from the paper's definition (NaN when that fit could not
    /// be made: tables skip non-finite values).
    pub fn estimate(&self, estimator: Estimator) -> Option<EstimatedSlope> {
        match estimator {
            Estimator::TwoSegment => (self.model == FitModel::Linear).then_some(EstimatedSlope {
                k: self.slope,
                k_bulk: self.slope_bulk,
                k_lg: self.k_lg,
                k_lg_bulk: self.k_lg_bulk,
                h0_over_r: self.h0_over_r,
                h0_over_d: self.h0_over_d,
                h0_at_bound: self.breakpoint_at_bound,
            }),
            Estimator::Deep => {
                let d = self.deep?;
                let h0 = self.h0_log;
                Some(EstimatedSlope {
                    k: d.k,
                    k_bulk: d.k_bulk,
                    k_lg: d.k_lg,
                    k_lg_bulk: d.k_lg_bulk,
                    h0_over_r: h0.map_or(f64::NAN, |b| b.h0_over_r),
                    h0_over_d: h0.map_or(f64::NAN, |b| b.h0_over_d),
                    h0_at_bound: h0.is_none_or(|b| b.at_bound),
                })
            }
        }
    }

    /// The fitted line at u (fit coordinates).
    pub fn predict(&self, u: f64) -> f64 {
        if u <= self.breakpoint {
            self.f0_first + self.slope_first * u
        } else {
            self.f0 + self.slope * u
        }
    }
}

fn check_finite(curve: &Curve) -> Result<(), AnalysisError> {
    for (index, s) in curve.samples.iter().enumerate() {
        let columns = [
            ("depth_m", s.depth_m),
            ("f_bottom_n", s.f_bottom_n),
            ("f_lat_normal_n", s.f_lat_normal_n),
            ("f_lat_tangential_n", s.f_lat_tangential_n),
            ("f_lateral_z_n", s.f_lateral_z_n),
            ("f_total_z_n", s.f_total_z_n),
            ("f_rim_z_n", s.f_rim_z_n),
        ];
        if let Some((column, _)) = columns.iter().find(|(_, v)| !v.is_finite()) {
            return Err(AnalysisError::NonFinite { index, column });
        }
    }
    Ok(())
}

fn check_window(options: &FitOptions) -> Result<(), AnalysisError> {
    for (name, v) in [("x_min", options.x_min), ("x_max", options.x_max)] {
        if let Some(v) = v {
            if !v.is_finite() {
                return Err(AnalysisError::InvalidParameter {
                    name,
                    value: v,
                    rule: "must be a finite number",
                });
            }
        }
    }
    if let (Some(lo), Some(hi)) = (options.x_min, options.x_max) {
        if lo >= hi {
            return Err(AnalysisError::InvalidParameter {
                name: "x_max",
                value: hi,
                rule: "must be greater than x_min",
            });
        }
    }
    Ok(())
}

/// The samples a fit of `curve` with `options` uses, in fit coordinates.
pub fn fit_points(
    curve: &Curve,
    norm: &Normalisation,
    options: &FitOptions,
) -> Result<FitPoints, AnalysisError> {
    if curve.is_empty() {
        return Err(AnalysisError::EmptyCurve);
    }
    check_finite(curve)?;
    check_window(options)?;
    if !curve.samples.iter().any(|s| s.f_bottom_n > 0.0) {
        return Err(AnalysisError::NoPositiveForce);
    }
    let origin_shift_m = match options.origin {
        Origin::Surface => 0.0,
        Origin::Contact => curve
            .samples
            .iter()
            .filter(|s| s.f_bottom_n != 0.0)
            .map(|s| s.depth_m)
            .fold(f64::INFINITY, f64::min),
    };
    let model = options.model;
    let mut used = Vec::with_capacity(curve.len());
    let mut outside = Vec::new();
    let (mut n_dropped, mut n_outside_window) = (0, 0);
    for s in &curve.samples {
        let h = s.depth_m - origin_shift_m;
        if not_above(h, 0.0) {
            n_dropped += 1;
            continue;
        }
        let x = norm.x(h);
        let in_window =
            options.x_min.is_none_or(|lo| x >= lo) && options.x_max.is_none_or(|hi| x <= hi);
        let f_star = norm.f_star(s.f_bottom_n);
        let point = match model {
            FitModel::Linear => Some((x, f_star)),
            FitModel::Semilog => (f_star > 0.0).then(|| (x, lg(f_star))),
            FitModel::Loglog => (f_star > 0.0).then(|| (lg(x), lg(f_star))),
        };
        match (in_window, point) {
            (false, p) => {
                n_outside_window += 1;
                outside.extend(p);
            }
            (true, None) => n_dropped += 1,
            (true, Some(p)) => used.push(p),
        }
    }
    used.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (u, v) = used.into_iter().unzip();
    Ok(FitPoints {
        model,
        u,
        v,
        outside,
        origin_shift_m,
        n_samples: curve.len(),
        n_dropped,
        n_outside_window,
    })
}

/// Fits `curve` (README "Fitting curves"). Never panics; a fit that cannot be made is an error.
pub fn fit_curve(
    curve: &Curve,
    norm: &Normalisation,
    options: &FitOptions,
) -> Result<CurveFit, AnalysisError> {
    let pts = fit_points(curve, norm, options)?;
    let with_counts = |e: AnalysisError| match e {
        AnalysisError::TooFewPoints { needed, found, .. } => AnalysisError::TooFewPoints {
            needed,
            found,
            dropped: pts.n_dropped,
            outside_window: pts.n_outside_window,
        },
        other => other,
    };
    let two = fit_two_segments(&pts.u, &pts.v).map_err(with_counts)?;
    let quality = fit_quality(&pts.u, &pts.v, &two);
    let model = options.model;
    let to_h0_over_r = |c: f64| match model {
        FitModel::Loglog => 10f64.powf(c),
        FitModel::Linear | FitModel::Semilog => c,
    };
    let h0_over_r = to_h0_over_r(two.breakpoint);
    let h0_m = h0_over_r * norm.radius_m;

    let (h0_samples, slope_samples, bootstrap_block) =
        bootstrap_two_segments(&pts, &two, options.bootstrap_resamples);
    let bootstrap_n = slope_samples.len();
    let h0_over_r_ci = percentile_interval(h0_samples.into_iter().map(to_h0_over_r).collect());
    let slope_ci = percentile_interval(slope_samples);

    let window = deep_window(curve, norm, options.x_min, options.x_max);
    let deep = fit_deep(curve, norm, window, options.bootstrap_resamples);
    let h0_log = fit_log_break(curve, norm, options.bootstrap_resamples);

    let phi = norm.solid_fraction;
    let slope = two.slope_second;
    let f0 = two.intercept_second;
    let (k_lg, slope_bulk, k_lg_bulk, f0_bulk) = match model {
        FitModel::Linear => {
            let slope_bulk = phi.map(|p| slope / p);
            (
                (slope > 0.0).then(|| lg(slope)),
                slope_bulk,
                slope_bulk.filter(|k| *k > 0.0).map(lg),
                phi.map(|p| f0 / p),
            )
        }
        FitModel::Semilog | FitModel::Loglog => {
            (None, phi.map(|_| slope), None, phi.map(|p| f0 - lg(p)))
        }
    };

    Ok(CurveFit {
        model,
        origin: options.origin,
        origin_shift_m: pts.origin_shift_m,
        x_min: options.x_min,
        x_max: options.x_max,
        h0_over_r,
        h0_over_d: h0_m / norm.d_mean_m,
        h0_m,
        breakpoint_at_bound: two.at_bound,
        slope,
        slope_stderr: quality.slope_stderr,
        k_lg,
        f0,
        solid_fraction: phi,
        slope_bulk,
        k_lg_bulk,
        f0_bulk,
        slope_first: two.slope_first,
        f0_first: two.intercept_first,
        breakpoint: two.breakpoint,
        r2_first: quality.r2_first,
        r2_second: quality.r2_second,
        r2: quality.r2,
        rss: two.rss,
        n_samples: pts.n_samples,
        n_used: two.n,
        n_dropped: pts.n_dropped,
        n_outside_window: pts.n_outside_window,
        n_first: two.n_first,
        n_second: two.n - two.n_first,
        h0_over_r_ci,
        slope_ci,
        bootstrap_n,
        bootstrap_block,
        lateral: fit_lateral(curve, pts.origin_shift_m),
        fit_version: FIT_VERSION,
        deep_error: deep.as_ref().err().map(|e| e.to_string()),
        deep: deep.ok(),
        h0_log_error: h0_log.as_ref().err().map(|e| e.to_string()),
        h0_log: h0_log.ok(),
    })
}

/// Moving-block residual bootstrap: breakpoints (u coordinate) and second slopes of the
/// resamples that could be fitted, and the block length used.
pub(crate) fn bootstrap_two_segments(
    pts: &FitPoints,
    fit: &TwoSegmentFit,
    resamples: usize,
) -> (Vec<f64>, Vec<f64>, usize) {
    let n = pts.u.len();
    if resamples == 0 || n == 0 {
        return (Vec::new(), Vec::new(), 0);
    }
    let fitted: Vec<f64> = pts.u.iter().map(|&u| fit.predict(u)).collect();
    let mut residuals: Vec<f64> = pts.v.iter().zip(&fitted).map(|(v, f)| v - f).collect();
    // Centred, and inflated by √(n/(n − 4)) for the four fitted parameters (β0, β1, β2, c)
    // (Davison & Hinkley 1997, §6.2.3): raw residuals are smaller than the errors.
    let mean = residuals.iter().sum::<f64>() / n as f64;
    let inflate = if n > 4 {
        (n as f64 / (n as f64 - 4.0)).sqrt()
    } else {
        1.0
    };
    residuals
        .iter_mut()
        .for_each(|r| *r = (*r - mean) * inflate);
    let block = block_length(&residuals);
    let tag = pts.model as u64;
    let seed = seed_from_values(tag, pts.u.iter().chain(&pts.v).copied());
    let mut rng = SplitMix64::new(seed);
    let mut breakpoints = Vec::with_capacity(resamples);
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
        if let Ok(f) = fit_two_segments(&pts.u, &v_star) {
            breakpoints.push(f.breakpoint);
            slopes.push(f.slope_second);
        }
    }
    (breakpoints, slopes, block)
}

/// Bootstrap block length from the residuals' lag-1 autocorrelation ρ: 1 (independent
/// resampling) when ρ is not significant (ρ < 2/√n), else 2 (1 + ρ)/(1 − ρ) — twice the
/// variance-inflation factor of AR(1) noise, since short blocks under-estimate it — at
/// least 2 and at most n/5.
pub fn block_length(residuals: &[f64]) -> usize {
    let n = residuals.len();
    let ss: f64 = residuals.iter().map(|r| r * r).sum();
    if n < 10 || not_above(ss, 0.0) {
        return 1;
    }
    let lag1: f64 = residuals.windows(2).map(|w| w[0] * w[1]).sum();
    let rho = (lag1 / ss).min(0.99);
    if rho.is_nan() || rho < 2.0 / (n as f64).sqrt() {
        return 1;
    }
    let b = (2.0 * (1.0 + rho) / (1.0 - rho)).ceil() as usize;
    b.clamp(2, (n / 5).max(2))
}

/// 2.5% and 97.5% percentiles, when enough resamples succeeded.
pub(crate) fn percentile_interval(mut values: Vec<f64>) -> Option<[f64; 2]> {
    values.retain(|x| x.is_finite());
    if values.len() < MIN_BOOTSTRAP_SUCCESSES {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some([
        quantile_sorted(&values, 0.025)?,
        quantile_sorted(&values, 0.975)?,
    ])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::curve::CurveSample;
    use crate::spec::RunSpec;

    /// A synthetic penetration: F* continuous two-segment in x with the break at `x0`
    /// (first slope `k1`, second `k`, F*(0) = `f_start`), sampled every 0.25 mm from
    /// h = −2 mm to 2.5 R̃, with additive Gaussian noise of `sigma` (F* units, seeded).
    /// Above the surface the force is a small positive value (grains standing proud).
    /// Lateral forces follow the paper's Eqs. 7.
    pub(crate) struct Synthetic {
        pub x0: f64,
        pub k1: f64,
        pub k: f64,
        pub f_start: f64,
        pub sigma: f64,
        /// Lag-1 autocorrelation of the noise (AR(1)); 0 for independent noise.
        pub ar1: f64,
        pub seed: u64,
    }

    impl Synthetic {
        pub(crate) fn f_star(&self, x: f64) -> f64 {
            if x <= self.x0 {
                self.f_start + self.k1 * x
            } else {
                self.f_start + self.k1 * self.x0 + self.k * (x - self.x0)
            }
        }

        pub(crate) fn curve(&self, norm: &Normalisation) -> Curve {
            let mut rng = SplitMix64::new(self.seed);
            let mut noise = 0.0;
            let innovation = (1.0 - self.ar1 * self.ar1).sqrt();
            let step = 0.25e-3;
            let n_below = (2.5 * norm.radius_m / step).round() as i64;
            let samples = (-8..=n_below)
                .map(|i| {
                    let h = step * i as f64;
                    let x = norm.x(h);
                    noise = self.ar1 * noise + innovation * rng.normal();
                    let f_star = if h > 0.0 {
                        self.f_star(x) + self.sigma * noise
                    } else {
                        0.05
                    };
                    let h_mm = h * 1e3;
                    let (ft, fnorm) = if h > 0.0 {
                        (
                            10f64.powf(2.42939 * h_mm.log10() - 4.42298),
                            10f64.powf(2.43019 * h_mm.log10() - 3.81026),
                        )
                    } else {
                        (0.0, 0.0)
                    };
                    CurveSample {
                        depth_m: h,
                        f_bottom_n: f_star * norm.force_scale_n(),
                        f_lat_normal_n: fnorm,
                        f_lat_tangential_n: ft,
                        f_lateral_z_n: ft,
                        f_total_z_n: f_star * norm.force_scale_n() + ft,
                        f_rim_z_n: 0.0,
                    }
                })
                .collect();
            Curve { samples }
        }
    }

    pub(crate) fn norm_for(
        shape: &str,
        radius: f64,
        density: f64,
        phi: Option<f64>,
    ) -> Normalisation {
        let spec = RunSpec::from_toml(&format!(
            "[intruder]\nshape = \"{shape}\"\nradius = {radius}\n[material]\ndensity = {density}\n"
        ))
        .unwrap();
        Normalisation::from_spec(&spec, phi).unwrap()
    }

    fn cases() -> Vec<Normalisation> {
        let mut v = Vec::new();
        for (shape, radius) in [("cylinder", 0.010), ("square", 0.020), ("hexagon", 0.040)] {
            for density in [1500.0, 2600.0] {
                v.push(norm_for(shape, radius, density, Some(0.6)));
            }
        }
        v
    }

    const PAPERISH: Synthetic = Synthetic {
        x0: 0.6,
        k1: 4.0,
        k: 20.0,
        f_start: 0.5,
        sigma: 0.0,
        ar1: 0.0,
        seed: 1,
    };

    #[test]
    fn noiseless_curves_give_the_breakpoint_and_slope_exactly() {
        for norm in cases() {
            let fit = fit_curve(&PAPERISH.curve(&norm), &norm, &FitOptions::default()).unwrap();
            assert!((fit.h0_over_r - 0.6).abs() < 1e-6, "{norm:?}: {fit:?}");
            assert!((fit.slope - 20.0).abs() < 1e-6);
            assert!((fit.k_lg.unwrap() - 20f64.log10()).abs() < 1e-8);
            assert!((fit.k_lg_bulk.unwrap() - (20.0f64 / 0.6).log10()).abs() < 1e-8);
            assert!((fit.f0 - (0.5 + 4.0 * 0.6 - 20.0 * 0.6)).abs() < 1e-6);
            assert!((fit.h0_over_d - 0.6 * norm.radius_m / 0.00325).abs() < 1e-5);
            assert!(!fit.breakpoint_at_bound);
            assert_eq!(fit.n_dropped, 9, "h = -2 mm … 0 mm are left out");
            assert_eq!(fit.n_used + fit.n_dropped, fit.n_samples);
            assert!(fit.r2_second.unwrap() > 0.999_999);
            let [lo, hi] = fit.h0_over_r_ci.unwrap();
            assert!(lo <= 0.6 + 1e-6 && hi >= 0.6 - 1e-6);
        }
    }

    #[test]
    fn noisy_curves_give_the_breakpoint_and_slope_within_tolerance() {
        // σ = 0.3 in F* (15% of F* near the surface, 1% at the end). Rough precision for
        // the smallest case (R̃ = 10 mm: 100 samples, ≈ 76 in the second segment, which is
        // 1.9 long, sd(x) ≈ 0.55): se(k) ≈ σ/(sd(x)√76) ≈ 0.063, i.e. se(K) ≈ 0.0014;
        // se(h0/R̃) ≈ (σ/Δk)·√(1/n1 + 1/n2)·2 ≈ (0.3/16)·0.23·2 ≈ 0.009. Tolerances are
        // ≈ 5–7 standard errors: |ΔK| < 0.01, |Δh0/R̃| < 0.05. Larger radii have more
        // samples and fit tighter.
        for (i, norm) in cases().into_iter().enumerate() {
            let syn = Synthetic {
                sigma: 0.3,
                seed: 100 + i as u64,
                ..PAPERISH
            };
            let fit = fit_curve(&syn.curve(&norm), &norm, &FitOptions::default()).unwrap();
            assert!((fit.h0_over_r - 0.6).abs() < 0.05, "{norm:?}: {fit:?}");
            assert!((fit.k_lg.unwrap() - 20f64.log10()).abs() < 0.01, "{fit:?}");
            let se = fit.slope_stderr.unwrap();
            assert!(se > 0.0 && se < 0.2, "{se}");
            assert!(fit.bootstrap_n > 350);
        }
    }

    #[test]
    fn bootstrap_intervals_cover_the_truth_about_95_percent_of_the_time() {
        // 60 independent noisy curves (R̃ = 10 mm). A correctly calibrated 95% interval
        // misses about 3 of them (binomial sd ≈ 1.7); ≥ 51 covered (85%) fails only if
        // the intervals are clearly too narrow. They must also not be absurdly wide.
        let norm = norm_for("cylinder", 0.010, 1500.0, None);
        let (mut cover_h0, mut cover_k, mut width_h0) = (0, 0, 0.0);
        for seed in 0..60 {
            let syn = Synthetic {
                sigma: 0.3,
                seed: 1000 + seed,
                ..PAPERISH
            };
            let fit = fit_curve(&syn.curve(&norm), &norm, &FitOptions::default()).unwrap();
            let [lo, hi] = fit.h0_over_r_ci.unwrap();
            cover_h0 += usize::from(lo <= 0.6 && 0.6 <= hi);
            width_h0 += hi - lo;
            let [lo, hi] = fit.slope_ci.unwrap();
            cover_k += usize::from(lo <= 20.0 && 20.0 <= hi);
            assert!(hi - lo < 1.5, "slope interval {lo}..{hi}");
        }
        assert!(cover_h0 >= 51, "h0 covered {cover_h0}/60");
        assert!(cover_k >= 51, "slope covered {cover_k}/60");
        assert!(
            width_h0 / 60.0 < 0.2,
            "mean h0 interval width {}",
            width_h0 / 60.0
        );
    }

    #[test]
    fn correlated_noise_gets_block_resampling_and_wider_intervals() {
        // AR(1) noise, ρ = 0.7: the effective sample size is ≈ 5.7 times smaller. Measured
        // on 400 curves the block bootstrap covers ≈ 80–85% and ±1.96 se only ≈ 52%; an
        // independent-residual bootstrap behaves like the latter. ≥ 42/60 (70%) passes the
        // block bootstrap (≈ 2.4 sd below its rate) and fails the independent one.
        let norm = norm_for("cylinder", 0.010, 1500.0, None);
        let mut covered = 0;
        for seed in 0..60 {
            let syn = Synthetic {
                sigma: 0.3,
                ar1: 0.7,
                seed: 3000 + seed,
                ..PAPERISH
            };
            let fit = fit_curve(&syn.curve(&norm), &norm, &FitOptions::default()).unwrap();
            assert!(fit.bootstrap_block >= 2, "{}", fit.bootstrap_block);
            let [lo, hi] = fit.slope_ci.unwrap();
            covered += usize::from(lo <= 20.0 && 20.0 <= hi);
        }
        assert!(covered >= 42, "slope covered {covered}/60");
        assert_eq!(block_length(&[1.0; 3]), 1);
        let alternating: Vec<f64> = (0..100)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        assert_eq!(block_length(&alternating), 1);
    }

    #[test]
    fn the_same_curve_gives_identical_intervals() {
        let norm = norm_for("cylinder", 0.020, 1500.0, Some(0.58));
        let syn = Synthetic {
            sigma: 0.4,
            seed: 5,
            ..PAPERISH
        };
        let a = fit_curve(&syn.curve(&norm), &norm, &FitOptions::default()).unwrap();
        let b = fit_curve(&syn.curve(&norm), &norm, &FitOptions::default()).unwrap();
        assert_eq!(a, b);
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
        let other = Synthetic { seed: 6, ..syn };
        let c = fit_curve(&other.curve(&norm), &norm, &FitOptions::default()).unwrap();
        assert_ne!(a.h0_over_r_ci, c.h0_over_r_ci);
    }

    #[test]
    fn json_has_the_documented_fields() {
        let norm = norm_for("cylinder", 0.020, 1500.0, None);
        let fit = fit_curve(&PAPERISH.curve(&norm), &norm, &FitOptions::default()).unwrap();
        let v = serde_json::to_value(&fit).unwrap();
        for key in [
            "model",
            "h0_over_r",
            "h0_over_d",
            "origin",
            "breakpoint_at_bound",
            "slope",
            "k_lg",
            "k_lg_bulk",
            "f0",
            "slope_stderr",
            "r2_first",
            "r2_second",
            "n_used",
            "n_dropped",
            "h0_over_r_ci",
            "slope_ci",
            "lateral",
        ] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        assert_eq!(v["model"], "linear");
        assert_eq!(v["origin"], "surface");
        assert!(v["k_lg_bulk"].is_null(), "no φ, no bulk K");
        assert_eq!(v["h0_over_r_ci"].as_array().map(Vec::len), Some(2));
        for key in ["a1", "c1", "a2", "c2", "ratio"] {
            assert!(v["lateral"][key].is_number(), "lateral.{key}");
        }
        // serde_json's default float parsing may differ in the last bit: compare loosely.
        let back: CurveFit = serde_json::from_value(v).unwrap();
        assert_eq!(back.n_used, fit.n_used);
        assert!((back.h0_over_r - fit.h0_over_r).abs() < 1e-12);
    }

    #[test]
    fn semilog_fit_recovers_an_exponential_law() {
        // lg F* two-segment in x: slope 0.3 then K = 1.2, break at x = 0.4.
        let norm = norm_for("cylinder", 0.020, 1500.0, Some(0.5));
        let lg_syn = Synthetic {
            x0: 0.4,
            k1: 0.3,
            k: 1.2,
            f_start: -0.5,
            sigma: 0.0,
            ar1: 0.0,
            seed: 0,
        };
        let mut curve = lg_syn.curve(&norm);
        for s in curve.samples.iter_mut().filter(|s| s.depth_m > 0.0) {
            let x = norm.x(s.depth_m);
            s.f_bottom_n = 10f64.powf(lg_syn.f_star(x)) * norm.force_scale_n();
        }
        let options = FitOptions {
            model: FitModel::Semilog,
            ..FitOptions::default()
        };
        let fit = fit_curve(&curve, &norm, &options).unwrap();
        assert!((fit.h0_over_r - 0.4).abs() < 1e-6, "{fit:?}");
        assert!((fit.slope - 1.2).abs() < 1e-6);
        assert!(fit.k_lg.is_none());
        assert_eq!(fit.slope_bulk, Some(fit.slope));
        assert!((fit.f0_bulk.unwrap() - (fit.f0 - 0.5f64.log10())).abs() < 1e-12);
    }

    #[test]
    fn loglog_fit_recovers_a_broken_power_law() {
        // lg F* = 0.2 + 0.5 lg x below x = 0.5, exponent 1.5 above.
        let norm = norm_for("cylinder", 0.020, 1500.0, None);
        let mut curve = PAPERISH.curve(&norm);
        let (lc, a1, a2) = (0.5f64.log10(), 0.5, 1.5);
        for s in curve.samples.iter_mut().filter(|s| s.depth_m > 0.0) {
            let lx = norm.x(s.depth_m).log10();
            let lf = if lx <= lc {
                0.2 + a1 * lx
            } else {
                0.2 + a1 * lc + a2 * (lx - lc)
            };
            s.f_bottom_n = 10f64.powf(lf) * norm.force_scale_n();
        }
        let options = FitOptions {
            model: FitModel::Loglog,
            ..FitOptions::default()
        };
        let fit = fit_curve(&curve, &norm, &options).unwrap();
        assert!((fit.h0_over_r - 0.5).abs() < 1e-6, "{fit:?}");
        assert!((fit.breakpoint - lc).abs() < 1e-6);
        assert!((fit.slope - 1.5).abs() < 1e-6);
    }

    #[test]
    fn log_models_drop_nonpositive_forces_and_count_them() {
        let norm = norm_for("cylinder", 0.020, 1500.0, None);
        let mut curve = PAPERISH.curve(&norm);
        // Zero out three samples below the surface.
        for s in curve.samples.iter_mut().skip(20).take(3) {
            s.f_bottom_n = 0.0;
        }
        let lin = fit_curve(&curve, &norm, &FitOptions::default()).unwrap();
        let semi = fit_curve(
            &curve,
            &norm,
            &FitOptions {
                model: FitModel::Semilog,
                ..FitOptions::default()
            },
        )
        .unwrap();
        assert_eq!(lin.n_dropped, 9);
        assert_eq!(semi.n_dropped, 12);
        assert_eq!(semi.n_used + 3, lin.n_used);
    }

    #[test]
    fn contact_origin_measures_depth_from_the_first_touch() {
        // The bottom force is zero until h = +1.5 mm, then follows the synthetic law in
        // h − 1.5 mm: with the contact origin the break is at x0 exactly, with the surface
        // origin it is 1.5 mm deeper.
        let norm = norm_for("cylinder", 0.020, 1500.0, None);
        let shift = 1.5e-3;
        let mut curve = PAPERISH.curve(&norm);
        for s in curve.samples.iter_mut() {
            let h = s.depth_m - shift;
            s.f_bottom_n = if h < -1e-12 {
                0.0
            } else {
                PAPERISH.f_star(norm.x(h)) * norm.force_scale_n()
            };
        }
        let contact = FitOptions {
            origin: Origin::Contact,
            ..FitOptions::default()
        };
        let c = fit_curve(&curve, &norm, &contact).unwrap();
        // In the surface frame the zero-force stretch 0 < h < 1.5 mm is a third regime:
        // keep it out with the window.
        let surface = FitOptions {
            x_min: Some(2e-3 / 0.020),
            ..FitOptions::default()
        };
        let s = fit_curve(&curve, &norm, &surface).unwrap();
        assert!((c.origin_shift_m - shift).abs() < 1e-12, "{c:?}");
        assert!((c.h0_over_r - 0.6).abs() < 1e-6, "{c:?}");
        assert!((s.h0_over_r - (0.6 + shift / 0.020)).abs() < 1e-6, "{s:?}");
        assert!((c.slope - s.slope).abs() < 1e-6);
        assert_eq!(serde_json::to_value(&c).unwrap()["origin"], "contact");
    }

    #[test]
    fn a_window_fits_the_early_break_on_its_own() {
        // Three regimes: flat to x = 0.15, slope 8 to x = 0.7, slope 20 beyond. Unwindowed,
        // the strong second break wins; with x_max = 0.6 the fit finds the first one.
        let norm = norm_for("cylinder", 0.020, 1500.0, None);
        let f = |x: f64| {
            if x <= 0.15 {
                1.0
            } else if x <= 0.7 {
                1.0 + 8.0 * (x - 0.15)
            } else {
                1.0 + 8.0 * 0.55 + 20.0 * (x - 0.7)
            }
        };
        let mut curve = PAPERISH.curve(&norm);
        for s in curve.samples.iter_mut().filter(|s| s.depth_m > 0.0) {
            s.f_bottom_n = f(norm.x(s.depth_m)) * norm.force_scale_n();
        }
        let whole = fit_curve(&curve, &norm, &FitOptions::default()).unwrap();
        assert!((whole.h0_over_r - 0.7).abs() < 0.05, "{whole:?}");
        let early = FitOptions {
            x_max: Some(0.6),
            ..FitOptions::default()
        };
        let fit = fit_curve(&curve, &norm, &early).unwrap();
        assert!((fit.h0_over_r - 0.15).abs() < 1e-6, "{fit:?}");
        assert!((fit.slope - 8.0).abs() < 1e-6);
        assert!(fit.n_outside_window > 0);
        assert_eq!(
            fit.n_used + fit.n_dropped + fit.n_outside_window,
            fit.n_samples
        );
        let pts = fit_points(&curve, &norm, &early).unwrap();
        assert_eq!(pts.outside.len(), fit.n_outside_window);
    }

    #[test]
    fn degenerate_curves_are_errors_not_numbers() {
        let norm = norm_for("cylinder", 0.020, 1500.0, None);
        let all = [FitModel::Linear, FitModel::Semilog, FitModel::Loglog];
        for model in all {
            let o = FitOptions {
                model,
                ..FitOptions::default()
            };
            assert_eq!(
                fit_curve(&Curve::default(), &norm, &o),
                Err(AnalysisError::EmptyCurve)
            );
            let mut c = PAPERISH.curve(&norm);
            c.samples
                .iter_mut()
                .for_each(|s| s.f_bottom_n = -s.f_bottom_n.abs());
            assert_eq!(
                fit_curve(&c, &norm, &o),
                Err(AnalysisError::NoPositiveForce)
            );
            c.samples.iter_mut().for_each(|s| s.f_bottom_n = 0.0);
            assert_eq!(
                fit_curve(&c, &norm, &o),
                Err(AnalysisError::NoPositiveForce)
            );

            let two = Curve {
                samples: PAPERISH.curve(&norm).samples[20..22].to_vec(),
            };
            assert!(matches!(
                fit_curve(&two, &norm, &o),
                Err(AnalysisError::TooFewPoints { found: 2, .. })
            ));

            let mut nan = PAPERISH.curve(&norm);
            nan.samples[30].f_bottom_n = f64::NAN;
            assert_eq!(
                fit_curve(&nan, &norm, &o),
                Err(AnalysisError::NonFinite {
                    index: 30,
                    column: "f_bottom_n"
                })
            );
            nan.samples[30].f_bottom_n = 1.0;
            nan.samples[31].depth_m = f64::INFINITY;
            assert!(matches!(
                fit_curve(&nan, &norm, &o),
                Err(AnalysisError::NonFinite { index: 31, .. })
            ));

            let mut above = PAPERISH.curve(&norm);
            above
                .samples
                .iter_mut()
                .for_each(|s| s.depth_m = -s.depth_m.abs());
            assert!(matches!(
                fit_curve(&above, &norm, &o),
                Err(AnalysisError::TooFewPoints { found: 0, .. })
            ));
        }
        // One straight line: no second segment.
        let mut line = PAPERISH.curve(&norm);
        for s in line.samples.iter_mut() {
            s.f_bottom_n = (1.0 + 7.0 * norm.x(s.depth_m)) * norm.force_scale_n();
        }
        assert_eq!(
            fit_curve(&line, &norm, &FitOptions::default()),
            Err(AnalysisError::NoSecondSegment)
        );
        // A window that is empty or inverted.
        let c = PAPERISH.curve(&norm);
        let inverted = FitOptions {
            x_min: Some(1.0),
            x_max: Some(0.5),
            ..FitOptions::default()
        };
        assert!(matches!(
            fit_curve(&c, &norm, &inverted),
            Err(AnalysisError::InvalidParameter { .. })
        ));
        let far = FitOptions {
            x_min: Some(10.0),
            ..FitOptions::default()
        };
        let e = fit_curve(&c, &norm, &far).unwrap_err();
        assert!(
            matches!(e, AnalysisError::TooFewPoints { found: 0, .. }),
            "{e}"
        );
        assert!(e.to_json()["error"]
            .as_str()
            .unwrap()
            .contains("outside the window"));
    }

    #[test]
    fn random_garbage_never_panics() {
        let norm = norm_for("cylinder", 0.020, 1500.0, Some(0.6));
        let mut rng = SplitMix64::new(77);
        let pick = |rng: &mut SplitMix64| match rng.below(8) {
            0 => 0.0,
            1 => -rng.next_f64(),
            2 => 1e300 * rng.next_f64(),
            3 => 1e-300 * rng.next_f64(),
            4 => (rng.below(3) as f64) * 0.001,
            _ => rng.next_f64() * 0.05,
        };
        for _ in 0..400 {
            let len = rng.below(40);
            let samples = (0..len)
                .map(|_| CurveSample {
                    depth_m: pick(&mut rng),
                    f_bottom_n: pick(&mut rng),
                    f_lat_normal_n: pick(&mut rng),
                    f_lat_tangential_n: pick(&mut rng),
                    f_lateral_z_n: 0.0,
                    f_total_z_n: 0.0,
                    f_rim_z_n: 0.0,
                })
                .collect();
            let curve = Curve { samples };
            for model in [FitModel::Linear, FitModel::Semilog, FitModel::Loglog] {
                let o = FitOptions {
                    model,
                    bootstrap_resamples: 30,
                    ..FitOptions::default()
                };
                if let Ok(fit) = fit_curve(&curve, &norm, &o) {
                    assert!(fit.h0_over_r.is_finite() && fit.slope.is_finite());
                    assert!(serde_json::to_string(&fit).is_ok());
                }
            }
        }
    }

    #[test]
    fn model_and_origin_parse_from_their_names() {
        assert_eq!("semilog".parse::<FitModel>(), Ok(FitModel::Semilog));
        assert_eq!("contact".parse::<Origin>(), Ok(Origin::Contact));
        assert!("cubic".parse::<FitModel>().is_err());
        assert_eq!(FitModel::Loglog.to_string(), "loglog");
    }
}
