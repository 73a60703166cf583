//! The paper's Eq. 10 on the two branches of μ, and its least-squares fit:
//!
//! ```text
//!   k = a + b μ,   K = lg k   (μ < 0.5: a = 3.3, b = 41.0;  μ ≥ 0.5: a = 22.3, b = 3.2)
//! ```
//!
//! fitted on the individual runs' k (so a μ with more seeds weighs more), with the standard
//! errors of a and b, on either density basis.

use super::Basis;
use crate::analysis::lg;
use crate::analysis::stats::fit_line;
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
    let u: Vec<f64> = points.iter().map(|p| p.0).collect();
    let v: Vec<f64> = points.iter().map(|p| p.1).collect();
    match fit_line(&u, &v) {
        Some(line) => {
            out.a = Some(line.intercept);
            out.a_stderr = line.intercept_stderr;
            out.b = Some(line.slope);
            out.b_stderr = line.slope_stderr;
            out.r2 = line.r2;
            if line.slope_stderr.is_none() {
                out.reason = Some("standard errors need 3 or more runs".into());
            }
        }
        None => out.reason = Some("the μ values are degenerate".into()),
    }
    out
}
