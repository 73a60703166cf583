//! Pure functions on curves: normalisation, the h0/K fits, lateral power laws and K(μ)
//! tables (README "Fitting curves"). No I/O, no printing, no async.
//!
//! - [`normalise`]: x = h / R̃, F* = F_bottom / (ρ g S R̃), and F*_bulk with ρ_bulk = φ ρ.
//! - [`segmented`]: the continuous two-segment least-squares line v = β0 + β1 u + β2 (u − c)₊.
//! - [`fit`]: the curve fit of README "Fitting curves" (`linear`, `semilog`, `loglog`), with bootstrap
//!   95% intervals for h0/R̃ and the slope; its output is the `fit.json` of a run.
//! - [`primary`]: the answer's estimators: the primary slope k (least squares over the deep
//!   window, no breakpoint) and h0 as the paper reads it (two lines in (x, lg F*)).
//! - [`lateral`]: lg F = A lg h + C (paper Eqs. 6–7), h in mm, F in N.
//! - [`table`]: grouping of many runs' fits, K(μ) tables and the paper's Eq. 10,
//!   K = lg(a + b μ), fitted per branch; markdown / CSV / JSON renderers.
//!
//! Every fit that cannot be made is an [`AnalysisError`] with a reason, never a number.

pub mod fit;
pub mod lateral;
pub mod normalise;
pub mod primary;
pub mod refine;
pub mod replicates;
pub mod segmented;
pub mod stats;
pub mod table;

pub use fit::{
    fit_curve, fit_points, CurveFit, EstimatedSlope, FitModel, FitOptions, FitOutcome, FitPoints,
    Origin, FIT_VERSION,
};
pub use lateral::{fit_lateral, fit_power_law, LateralFit, PowerLaw};
pub use normalise::{Normalisation, NormalisedSample};
pub use primary::{DeepSlope, Estimator, LogBreak};
pub use table::{
    field_table, field_table_by, k_mu_table, k_mu_table_by, Basis, Branch, Eq10Fit, FieldTable,
    KMuTable, RunSummary, Table,
};

/// Why an analysis could not be made. The `Display` text is the `<reason>` of the
/// `{"error": "<reason>"}` that `demsweep fit` prints.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    #[error("the curve has no samples")]
    EmptyCurve,
    #[error("sample {index}: `{column}` is not a finite number")]
    NonFinite { index: usize, column: &'static str },
    #[error("no sample has a positive bottom force")]
    NoPositiveForce,
    #[error(
        "too few samples to fit: {found} usable ({dropped} dropped for h <= 0 or F <= 0, \
         {outside_window} outside the window), {needed} needed"
    )]
    TooFewPoints {
        needed: usize,
        found: usize,
        dropped: usize,
        outside_window: usize,
    },
    #[error("all usable samples are at the same depth")]
    DegenerateDepths,
    #[error("no second segment: the usable samples lie on one straight line")]
    NoSecondSegment,
    #[error("`{name}` = {value}: {rule}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
    #[error("unknown {what} `{name}`: expected one of {expected}")]
    UnknownOption {
        what: &'static str,
        name: String,
        expected: &'static str,
    },
    #[error("cannot serialise: {0}")]
    Serialise(String),
}

impl AnalysisError {
    /// `{"error": "<reason>"}`, the CLI's and the API's form of a failed fit.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({ "error": self.to_string() })
    }
}

/// Base-10 logarithm, the paper's "lg".
pub(crate) fn lg(x: f64) -> f64 {
    x.log10()
}
