//! The paper's Eq. 10 on the two branches of μ, and its least-squares fit:
//!
//! ```text
//!   k = a + b μ,   K = lg k   (μ < 0.5: a = 3.3, b = 41.0;  μ ≥ 0.5: a = 22.3, b = 3.2)
//! ```
//!
//! fitted by weighted least squares on the replicate means of k per μ (weights: the runs of
//! each mean), with the standard errors of a and b from the residuals, on either density
//! basis. With fewer than 3 μ values on a branch the line passes through every mean: R² and
//! the errors are withheld, with the reason.

use super::Basis;
use crate::analysis::lg;
use crate::analysis::stats::fit_line_weighted;
use serde::{Deserialize, Serialize};

/// Eq. 10 branch boundary in μ.
pub const BRANCH_MU: f64 = 0.5;
/// The paper's Eq. 10 (a, b) for μ < 0.5.
pub const PAPER_EQ10_LOW: (f64, f64) = (3.3, 41.0);
/// The paper's Eq. 10 (a, b) for μ ≥ 0.5.
pub const PAPER_EQ10_HIGH: (f64, f64) = (22.3, 3.2);

/// The two branches of Eq. 10.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Branch {
    /// μ < 0.5.
    Low,
    /// μ ≥ 0.5.
    High,
}

impl Branch {
    pub fn of(mu: f64) -> Branch {
        if mu < BRANCH_MU {
            Branch::Low
        } else {
            Branch::High
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Branch::Low => "μ < 0.5",
            Branch::High => "μ ≥ 0.5",
        }
    }

    /// The paper's (a, b) on this branch.
    pub fn paper(self) -> (f64, f64) {
        match self {
            Branch::Low => PAPER_EQ10_LOW,
            Branch::High => PAPER_EQ10_HIGH,
        }
    }
}

/// The paper's k(μ) = a + b μ (Eq. 10, branch by μ).
pub fn paper_k(mu: f64) -> f64 {
    let (a, b) = Branch::of(mu).paper();
    a + b * mu
}

/// The paper's K(μ) = lg(a + b μ).
pub fn paper_k_lg(mu: f64) -> f64 {
    lg(paper_k(mu))
}

/// One branch of Eq. 10 fitted on one basis: k = a + b μ.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Eq10Fit {
    pub basis: Basis,
    pub branch: Branch,
    /// "μ < 0.5" or "μ ≥ 0.5".
    pub range: String,
    /// Fitted runs on the branch (points of the least squares).
    pub n_runs: usize,
    /// Distinct μ among them.
    pub n_mu: usize,
    pub a: Option<f64>,
    pub a_stderr: Option<f64>,
    pub b: Option<f64>,
    pub b_stderr: Option<f64>,
    /// R² of k on μ.
    pub r2: Option<f64>,
    pub paper_a: f64,
    pub paper_b: f64,
    /// Why a, b are missing.
    pub reason: Option<String>,
}

impl Eq10Fit {
    /// Fitted k at μ, when fitted.
    pub fn k(&self, mu: f64) -> Option<f64> {
        Some(self.a? + self.b? * mu)
    }

    /// Fitted K = lg k at μ, when fitted and k > 0.
    pub fn k_lg(&self, mu: f64) -> Option<f64> {
        self.k(mu).filter(|k| *k > 0.0).map(lg)
    }
}

/// Least squares of k = a + b μ over the (μ, k) points of one branch.
pub(super) fn fit_eq10(basis: Basis, branch: Branch, points: &[(f64, f64)]) -> Eq10Fit {
    let (paper_a, paper_b) = branch.paper();
    let mut mus: Vec<f64> = points.iter().map(|p| p.0).collect();
    mus.sort_by(f64::total_cmp);
    mus.dedup();
    let mut out = Eq10Fit {
        basis,
        branch,
        range: branch.label().to_string(),
        n_runs: points.len(),
        n_mu: mus.len(),
        a: None,
        a_stderr: None,
        b: None,
        b_stderr: None,
        r2: None,
        paper_a,
        paper_b,
        reason: None,
    };
    if mus.len() < 2 {
        out.reason = Some(format!(
            "needs fitted runs at 2 or more values of μ on the branch, has {}",
            mus.len()
        ));
        return out;
    }
    // the replicate means per μ, weighted by their run counts (the variance of a mean of n
    // replicates is σ²/n when the scatter is the same at every μ)
    let means: Vec<(f64, f64, f64)> = mus
        .iter()
        .map(|&mu| {
            let ks: Vec<f64> = points.iter().filter(|p| p.0 == mu).map(|p| p.1).collect();
            (
                mu,
                ks.iter().sum::<f64>() / ks.len() as f64,
                ks.len() as f64,
            )
        })
        .collect();
    let u: Vec<f64> = means.iter().map(|m| m.0).collect();
    let v: Vec<f64> = means.iter().map(|m| m.1).collect();
    let w: Vec<f64> = means.iter().map(|m| m.2).collect();
    match fit_line_weighted(&u, &v, &w) {
        Some(line) => {
            out.a = Some(line.intercept);
            out.b = Some(line.slope);
            if mus.len() < 3 {
                out.reason = Some(format!(
                    "{} μ values: a line through 2 points fits them exactly, so R² and the \
                     standard errors of a and b are withheld",
                    mus.len()
                ));
            } else {
                out.a_stderr = line.intercept_stderr;
                out.b_stderr = line.slope_stderr;
                out.r2 = line.r2;
            }
        }
        None => out.reason = Some("the μ values are degenerate".into()),
    }
    out
}
