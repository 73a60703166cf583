//! Normalised coordinates of a penetration curve (README "Fitting curves", paper Eq. 8):
//!
//! - x = h / R̃ (depth over the equivalent radius R̃ = √(S/π)),
//! - F* = F_bottom / (ρ g S R̃) with ρ the grains' material density (kg/m³),
//! - F*_bulk = F_bottom / (ρ_bulk g S R̃) = F* / φ with ρ_bulk = φ ρ, φ the bed's solid
//!   fraction. The two bases differ by lg(1/φ) ≈ 0.24 in K at φ ≈ 0.58, so both are kept.
//!
//! g = 9.81 m/s² ([`crate::dem::GRAVITY`]).

use super::AnalysisError;
use crate::curve::Curve;
use crate::dem::GRAVITY;
use crate::spec::RunSpec;
use serde::{Deserialize, Serialize};

/// What the normalisation needs from a run: sizes in m, density in kg/m³.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Equivalent radius R̃, m.
    pub radius_m: f64,
    /// Bottom area S, m² (π R̃² for every shape of a valid spec).
    pub bottom_area_m2: f64,
    /// Grain material density ρ, kg/m³.
    pub density_kg_m3: f64,
    /// Mean grain diameter d, m (for h0/d).
    pub d_mean_m: f64,
    /// Bed solid fraction φ in (0, 1], when measured (run.json `solid_fraction`).
    pub solid_fraction: Option<f64>,
    /// Intruder height L, m, when known: the deep window of the primary slope ends at
    /// x = L/R̃ (else at the deepest sample).
    #[serde(default)]
    pub height_m: Option<f64>,
}

/// One sample in normalised coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormalisedSample {
    /// h / R̃.
    pub x: f64,
    /// F_bottom / (ρ g S R̃).
    pub f_star: f64,
    /// F_bottom / (φ ρ g S R̃), when φ is known.
    pub f_star_bulk: Option<f64>,
}

fn positive(name: &'static str, value: f64) -> Result<f64, AnalysisError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(AnalysisError::InvalidParameter {
            name,
            value,
            rule: "must be a finite number > 0",
        })
    }
}

impl Normalisation {
    /// Checks every value: sizes and density finite and > 0, φ in (0, 1].
    pub fn new(
        radius_m: f64,
        bottom_area_m2: f64,
        density_kg_m3: f64,
        d_mean_m: f64,
        solid_fraction: Option<f64>,
    ) -> Result<Self, AnalysisError> {
        if let Some(phi) = solid_fraction {
            if !(phi.is_finite() && phi > 0.0 && phi <= 1.0) {
                return Err(AnalysisError::InvalidParameter {
                    name: "solid_fraction",
                    value: phi,
                    rule: "must lie in (0, 1]",
                });
            }
        }
        Ok(Normalisation {
            radius_m: positive("intruder.radius", radius_m)?,
            bottom_area_m2: positive("bottom_area", bottom_area_m2)?,
            density_kg_m3: positive("material.density", density_kg_m3)?,
            d_mean_m: positive("d_mean", d_mean_m)?,
            solid_fraction,
            height_m: None,
        })
    }

    /// R̃, S, ρ and d from a validated spec; φ from the run's measurement if known.
    pub fn from_spec(spec: &RunSpec, solid_fraction: Option<f64>) -> Result<Self, AnalysisError> {
        Ok(Self::new(
            spec.intruder.radius,
            spec.intruder.bottom_area(),
            spec.material.density,
            spec.bed.d_mean(),
            solid_fraction,
        )?
        .with_height(spec.intruder.height))
    }

    /// The same with the intruder height L, m (ignored unless finite and > 0).
    pub fn with_height(mut self, height_m: f64) -> Self {
        self.height_m = (height_m.is_finite() && height_m > 0.0).then_some(height_m);
        self
    }

    /// ρ g S R̃, N: the force unit of F*.
    pub fn force_scale_n(&self) -> f64 {
        self.density_kg_m3 * GRAVITY * self.bottom_area_m2 * self.radius_m
    }

    /// x = h / R̃ for a depth in m.
    pub fn x(&self, depth_m: f64) -> f64 {
        depth_m / self.radius_m
    }

    /// F* on the material-density basis.
    pub fn f_star(&self, force_n: f64) -> f64 {
        force_n / self.force_scale_n()
    }

    /// F* on the bulk basis (F* / φ), when φ is known.
    pub fn f_star_bulk(&self, force_n: f64) -> Option<f64> {
        self.solid_fraction.map(|phi| self.f_star(force_n) / phi)
    }

    /// Every sample of a curve in normalised coordinates (depth as given: surface origin).
    pub fn normalise(&self, curve: &Curve) -> Vec<NormalisedSample> {
        curve
            .samples
            .iter()
            .map(|s| NormalisedSample {
                x: self.x(s.depth_m),
                f_star: self.f_star(s.f_bottom_n),
                f_star_bulk: self.f_star_bulk(s.f_bottom_n),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::curve::CurveSample;
    use std::f64::consts::PI;

    #[test]
    fn spec_gives_pi_r_squared_for_every_shape() {
        for shape in ["cylinder", "square", "hexagon", "triangle"] {
            let spec = RunSpec::from_toml(&format!(
                "[intruder]\nshape = \"{shape}\"\nradius = 0.015\n[material]\ndensity = 2500.0\n"
            ))
            .unwrap();
            let n = Normalisation::from_spec(&spec, Some(0.6)).unwrap();
            assert!((n.bottom_area_m2 - PI * 0.015 * 0.015).abs() < 1e-15);
            assert_eq!(n.density_kg_m3, 2500.0);
            assert!((n.d_mean_m - 0.00325).abs() < 1e-15);
        }
    }

    #[test]
    fn f_star_is_force_over_rho_g_s_r() {
        let n = Normalisation::new(0.02, PI * 4e-4, 1500.0, 0.00325, Some(0.5)).unwrap();
        let scale = 1500.0 * 9.81 * PI * 4e-4 * 0.02;
        assert!((n.force_scale_n() - scale).abs() < 1e-12);
        assert!((n.f_star(scale * 3.0) - 3.0).abs() < 1e-12);
        assert!((n.f_star_bulk(scale * 3.0).unwrap() - 6.0).abs() < 1e-12);
        assert!((n.x(0.01) - 0.5).abs() < 1e-15);
        let c = Curve {
            samples: vec![CurveSample {
                depth_m: 0.02,
                f_bottom_n: scale,
                ..Default::default()
            }],
        };
        let s = n.normalise(&c);
        assert!((s[0].x - 1.0).abs() < 1e-15 && (s[0].f_star - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_parameters_are_refused() {
        assert!(Normalisation::new(0.0, 1.0, 1.0, 1.0, None).is_err());
        assert!(Normalisation::new(0.02, 1.0, f64::NAN, 1.0, None).is_err());
        assert!(Normalisation::new(0.02, 1.0, 1.0, 1.0, Some(1.5)).is_err());
        assert!(Normalisation::new(0.02, 1.0, 1.0, 1.0, Some(0.0)).is_err());
        assert!(Normalisation::new(0.02, 1.0, 1.0, 1.0, Some(1.0)).is_ok());
    }
}
