//! Lateral power laws (paper Eqs. 6–7):
//!
//!   lg F_lat-tangential = A1 lg h + C1,   lg F_lat-normal = A2 lg h + C2,
//!
//! least squares in (lg h, lg F) with h in MILLIMETRES and F in newtons (the units the
//! paper's C values imply), over samples with h > 0 and F > 0. With A1 ≈ A2 the ratio
//! F_tangential / F_normal = 10^(C1 − C2) is constant.

use super::stats::fit_line;
use super::{lg, AnalysisError};
use crate::curve::Curve;
use serde::{Deserialize, Serialize};

/// One fitted power law lg F = A lg h_mm + C.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PowerLaw {
    /// Exponent A.
    pub a: f64,
    /// lg of the prefactor, C (F in N at h = 1 mm is 10^C).
    pub c: f64,
    pub a_stderr: Option<f64>,
    pub c_stderr: Option<f64>,
    /// R² in (lg h, lg F).
    pub r2: Option<f64>,
    /// Samples used (h > 0, F > 0).
    pub n: usize,
}

impl PowerLaw {
    /// F in N at depth h in mm.
    pub fn force_n(&self, h_mm: f64) -> f64 {
        10f64.powf(self.c) * h_mm.powf(self.a)
    }
}

/// Fits lg F = A lg h_mm + C over the pairs with finite h > 0 and F > 0.
pub fn fit_power_law(h_mm: &[f64], f_n: &[f64]) -> Result<PowerLaw, AnalysisError> {
    let mut lh = Vec::new();
    let mut lf = Vec::new();
    let mut dropped = 0;
    for (&h, &f) in h_mm.iter().zip(f_n) {
        if h.is_finite() && f.is_finite() && h > 0.0 && f > 0.0 {
            lh.push(lg(h));
            lf.push(lg(f));
        } else {
            dropped += 1;
        }
    }
    if lh.len() < 2 {
        return Err(AnalysisError::TooFewPoints {
            needed: 2,
            found: lh.len(),
            dropped,
            outside_window: 0,
        });
    }
    let line = fit_line(&lh, &lf).ok_or(AnalysisError::DegenerateDepths)?;
    Ok(PowerLaw {
        a: line.slope,
        c: line.intercept,
        a_stderr: line.slope_stderr,
        c_stderr: line.intercept_stderr,
        r2: line.r2,
        n: line.n,
    })
}

/// The lateral part of a fit. Always present in `fit.json`; a law that cannot be fitted
/// (no lateral contact yet, too few positive samples) has null fields and `reason` says why,
/// so readers can index `lateral.a1` without checking for the object.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LateralFit {
    /// Tangential exponent A1.
    pub a1: Option<f64>,
    /// Tangential lg prefactor C1 (h in mm, F in N).
    pub c1: Option<f64>,
    /// Normal exponent A2.
    pub a2: Option<f64>,
    /// Normal lg prefactor C2.
    pub c2: Option<f64>,
    /// 10^(C1 − C2): tangential over normal, when both laws are fitted.
    pub ratio: Option<f64>,
    pub r2_tangential: Option<f64>,
    pub r2_normal: Option<f64>,
    pub n_tangential: usize,
    pub n_normal: usize,
    /// Why a law is missing, `None` when both are fitted.
    pub reason: Option<String>,
}

/// Fits both lateral laws. Depth is measured from the fit's origin: h = depth_m −
/// `origin_shift_m` (0 for the surface origin), converted to mm.
pub fn fit_lateral(curve: &Curve, origin_shift_m: f64) -> LateralFit {
    let h_mm: Vec<f64> = curve
        .samples
        .iter()
        .map(|s| (s.depth_m - origin_shift_m) * 1e3)
        .collect();
    let tangential: Vec<f64> = curve.samples.iter().map(|s| s.f_lat_tangential_n).collect();
    let normal: Vec<f64> = curve.samples.iter().map(|s| s.f_lat_normal_n).collect();
    let t = fit_power_law(&h_mm, &tangential);
    let n = fit_power_law(&h_mm, &normal);
    let mut reasons = Vec::new();
    if let Err(e) = &t {
        reasons.push(format!("tangential: {e}"));
    }
    if let Err(e) = &n {
        reasons.push(format!("normal: {e}"));
    }
    let (t, n) = (t.ok(), n.ok());
    LateralFit {
        a1: t.map(|p| p.a),
        c1: t.map(|p| p.c),
        a2: n.map(|p| p.a),
        c2: n.map(|p| p.c),
        ratio: match (t, n) {
            (Some(t), Some(n)) => Some(10f64.powf(t.c - n.c)),
            _ => None,
        },
        r2_tangential: t.and_then(|p| p.r2),
        r2_normal: n.and_then(|p| p.r2),
        n_tangential: t.map_or(0, |p| p.n),
        n_normal: n.map_or(0, |p| p.n),
        reason: if reasons.is_empty() {
            None
        } else {
            Some(reasons.join("; "))
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::curve::CurveSample;
    use crate::rng::SplitMix64;

    const A1: f64 = 2.42939;
    const A2: f64 = 2.43019;
    const C1: f64 = -4.42298;
    const C2: f64 = -3.81026;

    fn paper_curve(noise: f64, seed: u64) -> Curve {
        let mut rng = SplitMix64::new(seed);
        let samples = (-4..=200)
            .map(|i| {
                let h_mm = 0.25 * i as f64;
                let (ft, fnorm) = if h_mm > 0.0 {
                    (
                        10f64.powf(A1 * h_mm.log10() + C1 + noise * rng.normal()),
                        10f64.powf(A2 * h_mm.log10() + C2 + noise * rng.normal()),
                    )
                } else {
                    (0.0, 0.0)
                };
                CurveSample {
                    depth_m: h_mm * 1e-3,
                    f_bottom_n: 1.0,
                    f_lat_normal_n: fnorm,
                    f_lat_tangential_n: ft,
                    ..Default::default()
                }
            })
            .collect();
        Curve { samples }
    }

    #[test]
    fn paper_laws_are_recovered_exactly_without_noise() {
        let f = fit_lateral(&paper_curve(0.0, 1), 0.0);
        assert!((f.a1.unwrap() - A1).abs() < 1e-9, "{f:?}");
        assert!((f.a2.unwrap() - A2).abs() < 1e-9);
        assert!((f.c1.unwrap() - C1).abs() < 1e-9);
        assert!((f.c2.unwrap() - C2).abs() < 1e-9);
        assert!((f.ratio.unwrap() - 10f64.powf(C1 - C2)).abs() < 1e-9);
        assert_eq!(f.n_tangential, 200); // h <= 0 left out
        assert!(f.reason.is_none());
    }

    #[test]
    fn paper_laws_are_recovered_with_noise() {
        // Noise 0.05 in lg F (12% in F) on 200 points over lg h ∈ (−0.6, 1.7), sd(lg h) ≈ 0.4:
        // se(A) ≈ 0.05 / (0.4 √200) ≈ 0.009, se(C) ≈ 0.01; the tolerances are about 4 se.
        let f = fit_lateral(&paper_curve(0.05, 9), 0.0);
        assert!((f.a1.unwrap() - A1).abs() < 0.04, "{f:?}");
        assert!((f.a2.unwrap() - A2).abs() < 0.04);
        assert!((f.c1.unwrap() - C1).abs() < 0.05);
        assert!((f.c2.unwrap() - C2).abs() < 0.05);
    }

    #[test]
    fn missing_lateral_contact_gives_nulls_with_a_reason() {
        let mut c = paper_curve(0.0, 1);
        for s in c.samples.iter_mut() {
            s.f_lat_tangential_n = 0.0;
        }
        let f = fit_lateral(&c, 0.0);
        assert!(f.a1.is_none() && f.ratio.is_none() && f.a2.is_some());
        assert!(f.reason.unwrap().contains("tangential"));
        let empty = fit_lateral(&Curve::default(), 0.0);
        assert!(empty.a1.is_none() && empty.a2.is_none());
        let v = serde_json::to_value(LateralFit::default()).unwrap();
        for key in ["a1", "c1", "a2", "c2", "ratio"] {
            assert!(v.get(key).is_some_and(|x| x.is_null()), "{key}");
        }
    }
}
