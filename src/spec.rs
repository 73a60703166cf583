//! The run spec: one penetration simulation, as users write it (TOML or JSON) and as the
//! solver receives it.
//!
//! Parse, don't validate: [`RawRunSpec`] is the wire schema of README "Spec reference",
//! every field defaulted to the paper's Table 1 at paper scale and unknown fields refused.
//! [`RunSpec::from_raw`] checks every rule once and yields typed values ([`Shape`],
//! [`Friction`], [`Damping`]); the solver takes only a [`RunSpec`]. SI units throughout.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::f64::consts::PI;

/// A spec that breaks a rule: which field, and what the rule is.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// The text is not a spec at all (syntax, unknown field, wrong type).
    #[error("spec does not parse: {0}")]
    Parse(String),
    /// A field has a value outside its rule.
    #[error("field `{field}`: {rule}")]
    Rule { field: String, rule: String },
}

impl SpecError {
    pub fn rule(field: &str, rule: impl Into<String>) -> Self {
        SpecError::Rule {
            field: field.to_string(),
            rule: rule.into(),
        }
    }

    /// The dotted path of the offending field, when one is known.
    pub fn field(&self) -> Option<&str> {
        match self {
            SpecError::Rule { field, .. } => Some(field),
            SpecError::Parse(_) => None,
        }
    }
}

// ---------------------------------------------------------------------------------------
// Wire schema
// ---------------------------------------------------------------------------------------

/// The run spec exactly as written in TOML/JSON. Every field has the paper's default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RawRunSpec {
    pub bed: RawBed,
    pub material: RawMaterial,
    pub intruder: RawIntruder,
    pub solver: RawSolver,
}

/// The container and its grains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawBed {
    /// Container x extent, m (default 0.44).
    pub width: f64,
    /// Container y extent, m (default 0.44).
    pub length: f64,
    /// Fill height of the settled bed, m (default 0.20).
    pub height: f64,
    /// Smallest grain diameter, m (default 0.0025); diameters are uniform in [d_min, d_max].
    pub d_min: f64,
    /// Largest grain diameter, m (default 0.0040).
    pub d_max: f64,
    /// Packing seed (default 1).
    pub seed: u64,
    /// How the bed is prepared (default "poured"): "poured" (grains inserted at rest in a
    /// dilute random arrangement and settled under gravity with friction on from the start,
    /// as LIGGGHTS `insert/pack` and a settle), "front" (placed geometrically by the
    /// advancing front, each grain touching three placed objects, past the fill height and
    /// cut back to it, then settled with friction on and a longer time step, the bed's bounce
    /// on the floor damped in the first 45 ms of each placement) or "dense" (settled
    /// frictionless, the spec's friction switched on at rest: the densest random packing,
    /// φ ≈ 0.64).
    pub preparation: String,
    /// Friction coefficient grain–grain and grain–wall during a poured preparation,
    /// dimensionless (default: the spec's `material.friction_pp` and `material.friction_pw`);
    /// replaced by the spec's at rest. Lower values give denser beds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preparation_friction: Option<f64>,
    /// A packing file to start from instead of preparing one (CSV `x_m,y_m,z_m,radius_m` or
    /// a LIGGGHTS `dump custom` with id, x, y, z, radius; m), relative to the spec file.
    /// Read by `demsweep run` only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub packing: Option<String>,
    /// What is done with `packing` (default "settle"): "settle" (settled under the spec's
    /// laws until at rest) or "check" (relaxed briefly; refused unless it is at rest).
    pub packing_mode: String,
    /// The side boundaries (default "walls"): "walls" (four frictional walls at x = ±W/2,
    /// y = ±L/2) or "periodic" (x and y wrap with periods W and L: a bed without side walls,
    /// as a slice of an infinitely wide one). The floor is a wall either way.
    #[serde(skip_serializing_if = "is_walls")]
    pub lateral: String,
}

/// Whether a `bed.lateral` is the default (kept out of the canonical JSON, so that specs
/// written before the field existed keep their hash).
fn is_walls(lateral: &str) -> bool {
    lateral == "walls"
}

impl RawRunSpec {
    /// The spec as JSON with every field, the defaults that the canonical JSON leaves out
    /// (`bed.lateral = "walls"`) included: what tables and run filters read by dotted path.
    pub fn to_full_value(&self) -> serde_json::Result<serde_json::Value> {
        let mut v = serde_json::to_value(self)?;
        if let Some(bed) = v.get_mut("bed").and_then(serde_json::Value::as_object_mut) {
            bed.entry("lateral")
                .or_insert_with(|| serde_json::Value::String(self.bed.lateral.clone()));
        }
        Ok(v)
    }
}

impl Default for RawBed {
    fn default() -> Self {
        RawBed {
            width: 0.44,
            length: 0.44,
            height: 0.20,
            d_min: 0.0025,
            d_max: 0.0040,
            seed: 1,
            preparation: "poured".into(),
            preparation_friction: None,
            packing: None,
            packing_mode: "settle".into(),
            lateral: "walls".into(),
        }
    }
}

/// Grain material (one material for all grains).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawMaterial {
    /// Grain material density, kg/m³ (default 1500).
    pub density: f64,
    /// Young's modulus E, Pa (default 48.8e6).
    pub youngs_modulus: f64,
    /// Poisson ratio ν (default 0.3).
    pub poisson_ratio: f64,
    /// Coefficient of restitution e (default 0.5).
    pub restitution: f64,
    /// Grain–grain friction coefficient μ_pp (default 0.5).
    pub friction_pp: f64,
    /// Grain–container-wall friction coefficient μ_pw (default 0.5).
    pub friction_pw: f64,
}

impl Default for RawMaterial {
    fn default() -> Self {
        RawMaterial {
            density: 1500.0,
            youngs_modulus: 48.8e6,
            poisson_ratio: 0.3,
            restitution: 0.5,
            friction_pp: 0.5,
            friction_pw: 0.5,
        }
    }
}

/// The rigid intruder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawIntruder {
    /// "cylinder" | "triangle" | "square" | "hexagon" | "rectangle" | "polygon" (default "cylinder").
    pub shape: String,
    /// Rectangle side ratio x/y (default 1.0); only read for "rectangle".
    pub aspect: f64,
    /// Vertices [[x, y], …] of a convex polygon, any scale and orientation (only for "polygon").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vertices: Option<Vec<[f64; 2]>>,
    /// Equivalent radius R̃ = √(S/π) of the cross-section, m (default 0.020).
    pub radius: f64,
    /// Intruder height L, m (default 0.050): the run ends at depth h = L.
    pub height: f64,
    /// Penetration velocity, m/s (default 0.003), downwards.
    pub velocity: f64,
    /// Grain–intruder friction coefficient μ_pc (default 0.5).
    pub friction: f64,
}

impl Default for RawIntruder {
    fn default() -> Self {
        RawIntruder {
            shape: "cylinder".into(),
            aspect: 1.0,
            vertices: None,
            radius: 0.020,
            height: 0.050,
            velocity: 0.003,
            friction: 0.5,
        }
    }
}

/// Numerical settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawSolver {
    /// α in Δt = α t_max (paper Eqs. 4–5), dimensionless (default 0.2).
    pub time_step_factor: f64,
    /// "liggghts" (default) or "exact" (docs/model.md).
    pub damping: String,
    /// Travel of the intruder over which one curve sample is averaged, m (default 0.00025).
    pub sample_travel: f64,
    /// Verlet neighbour-list skin, m (default 0.0005).
    pub skin: f64,
}

impl Default for RawSolver {
    fn default() -> Self {
        RawSolver {
            time_step_factor: 0.2,
            damping: "liggghts".into(),
            sample_travel: 0.00025,
            skin: 0.0005,
        }
    }
}

// ---------------------------------------------------------------------------------------
// Typed spec
// ---------------------------------------------------------------------------------------

/// A friction coefficient: finite and ≥ 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Friction(f64);

impl Friction {
    pub fn new(field: &str, mu: f64) -> Result<Self, SpecError> {
        finite(field, mu)?;
        if mu < 0.0 {
            return Err(SpecError::rule(field, "friction coefficient must be >= 0"));
        }
        if mu > MAX_FRICTION {
            return Err(SpecError::rule(
                field,
                format!("friction coefficient must be at most {MAX_FRICTION}"),
            ));
        }
        Ok(Friction(mu))
    }
    /// Frictionless (used while a bed is prepared).
    pub const ZERO: Friction = Friction(0.0);
    pub fn get(self) -> f64 {
        self.0
    }
}

/// Which damping calibration to use (docs/model.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Damping {
    /// β = ln e / √(ln² e + π²), the LIGGGHTS/LAMMPS form.
    Liggghts,
    /// β calibrated so that a Hertzian binary collision rebounds with exactly e.
    Exact,
}

/// The intruder's cross-section, sized so that its area is π R̃².
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    Cylinder,
    /// A convex polygon, counter-clockwise, centroid at the origin, area π R̃² (m).
    Polygon(Vec<[f64; 2]>),
}

/// How a bed is prepared, validated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Preparation {
    /// Inserted at rest (random, solid fraction 0.32) and settled under gravity with
    /// grain–grain friction `friction_pp` and grain–wall friction `friction_pw`; the spec's
    /// friction replaces them at rest. `dense` is this with both at zero.
    Poured {
        friction_pp: Friction,
        friction_pw: Friction,
        /// Whether the grains are first placed by the advancing front (each touching three
        /// placed objects, the lowest pocket first) instead of inserted at random.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        front: bool,
    },
    /// Start from a packing file (path as written in the spec, resolved by the caller).
    Packing { path: String, mode: PackingMode },
}

/// What is done with a given packing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PackingMode {
    /// Settled under the spec's laws until at rest.
    Settle,
    /// Relaxed briefly under the spec's laws; refused unless it stays at rest.
    Check,
}

/// The side boundaries of the bed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Lateral {
    /// Four plane walls with the grain–wall friction.
    Walls,
    /// x and y wrap with periods `width` and `length` (no side walls).
    Periodic,
}

/// The container and grains, validated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BedSpec {
    pub width: f64,
    pub length: f64,
    pub height: f64,
    pub d_min: f64,
    pub d_max: f64,
    pub seed: u64,
    pub preparation: Preparation,
    pub lateral: Lateral,
}

impl BedSpec {
    /// Mean grain diameter of the uniform distribution, m.
    pub fn d_mean(&self) -> f64 {
        0.5 * (self.d_min + self.d_max)
    }
    /// Mean grain volume E[π d³/6] for d uniform in [d_min, d_max], m³.
    pub fn mean_grain_volume(&self) -> f64 {
        let (a, b) = (self.d_min, self.d_max);
        let mean_d3 = if b > a {
            (b.powi(4) - a.powi(4)) / (4.0 * (b - a))
        } else {
            a.powi(3)
        };
        PI / 6.0 * mean_d3
    }
}

/// Grain material, validated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaterialSpec {
    pub density: f64,
    pub youngs_modulus: f64,
    pub poisson_ratio: f64,
    pub restitution: f64,
    pub friction_pp: Friction,
    pub friction_pw: Friction,
}

/// The intruder, validated; `shape` already scaled to area π R̃².
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntruderSpec {
    pub shape: Shape,
    pub radius: f64,
    pub height: f64,
    pub velocity: f64,
    pub friction: Friction,
}

impl IntruderSpec {
    /// Largest |x| and |y| of the cross-section, m.
    pub fn half_extents(&self) -> (f64, f64) {
        match &self.shape {
            Shape::Cylinder => (self.radius, self.radius),
            Shape::Polygon(v) => v.iter().fold((0.0f64, 0.0f64), |(hx, hy), p| {
                (hx.max(p[0].abs()), hy.max(p[1].abs()))
            }),
        }
    }
    /// Bottom area S = π R̃², m².
    pub fn bottom_area(&self) -> f64 {
        PI * self.radius * self.radius
    }
}

/// Numerical settings, validated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverSpec {
    pub time_step_factor: f64,
    pub damping: Damping,
    pub sample_travel: f64,
    pub skin: f64,
}

/// One penetration run, every rule checked. Built only by [`RunSpec::from_raw`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    pub bed: BedSpec,
    pub material: MaterialSpec,
    pub intruder: IntruderSpec,
    pub solver: SolverSpec,
    /// The wire form it came from (all defaults filled), for hashing and echoing back.
    raw: RawRunSpec,
}

fn finite(field: &str, v: f64) -> Result<f64, SpecError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(SpecError::rule(field, "must be a finite number"))
    }
}

/// Physical bounds of the material and intruder fields: beyond them no granular material is
/// (or the run is no slow penetration), and a worker's time step or run time would be absurd.
/// Densest solid element (osmium) 22,590 kg/m³; lightest solids (aerogels) about 1 kg/m³.
pub const DENSITY_RANGE_KG_M3: (f64, f64) = (1.0, 25_000.0);
/// Soft gels about 1 kPa; diamond about 1.2 TPa.
pub const YOUNGS_MODULUS_RANGE_PA: (f64, f64) = (1e3, 1.2e12);
/// The fastest intruder, m/s: far above any quasistatic penetration (the paper's is 0.003).
pub const MAX_VELOCITY_M_S: f64 = 10.0;
/// The largest friction coefficient (measured dry friction stays below about 2).
pub const MAX_FRICTION: f64 = 10.0;

/// `v` within [lo, hi] (both inclusive), else a rule naming the bounds and their unit.
fn within(field: &str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<f64, SpecError> {
    finite(field, v)?;
    if v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(SpecError::rule(
            field,
            format!("must lie in [{lo:e}, {hi:e}] {unit} (the physical range)"),
        ))
    }
}

fn positive(field: &str, v: f64) -> Result<f64, SpecError> {
    finite(field, v)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(SpecError::rule(field, "must be > 0"))
    }
}

impl RunSpec {
    /// Parses a TOML run spec.
    pub fn from_toml(text: &str) -> Result<Self, SpecError> {
        let raw: RawRunSpec = toml::from_str(text).map_err(|e| SpecError::Parse(e.to_string()))?;
        Self::from_raw(raw)
    }

    /// Parses a JSON run spec.
    pub fn from_json(text: &str) -> Result<Self, SpecError> {
        let raw: RawRunSpec =
            serde_json::from_str(text).map_err(|e| SpecError::Parse(e.to_string()))?;
        Self::from_raw(raw)
    }

    /// Checks every rule and builds the typed spec.
    pub fn from_raw(raw: RawRunSpec) -> Result<Self, SpecError> {
        let b = &raw.bed;
        let mut bed = BedSpec {
            width: positive("bed.width", b.width)?,
            length: positive("bed.length", b.length)?,
            height: positive("bed.height", b.height)?,
            d_min: positive("bed.d_min", b.d_min)?,
            d_max: positive("bed.d_max", b.d_max)?,
            seed: b.seed,
            preparation: Preparation::Poured {
                friction_pp: Friction::ZERO,
                friction_pw: Friction::ZERO,
                front: false,
            },
            lateral: match b.lateral.as_str() {
                "walls" => Lateral::Walls,
                "periodic" => Lateral::Periodic,
                other => {
                    return Err(SpecError::rule(
                        "bed.lateral",
                        format!("must be \"walls\" or \"periodic\", not {other:?}"),
                    ))
                }
            },
        };
        if bed.d_min > bed.d_max {
            return Err(SpecError::rule(
                "bed.d_min",
                format!("must be <= bed.d_max ({} m)", bed.d_max),
            ));
        }
        for (field, extent) in [
            ("bed.width", bed.width),
            ("bed.length", bed.length),
            ("bed.height", bed.height),
        ] {
            if extent < 4.0 * bed.d_max {
                return Err(SpecError::rule(
                    field,
                    format!("must be at least 4 d_max ({} m)", 4.0 * bed.d_max),
                ));
            }
        }

        let m = &raw.material;
        let material = MaterialSpec {
            density: within("material.density", m.density, DENSITY_RANGE_KG_M3, "kg/m³")?,
            youngs_modulus: within(
                "material.youngs_modulus",
                m.youngs_modulus,
                YOUNGS_MODULUS_RANGE_PA,
                "Pa",
            )?,
            poisson_ratio: finite("material.poisson_ratio", m.poisson_ratio)?,
            restitution: finite("material.restitution", m.restitution)?,
            friction_pp: Friction::new("material.friction_pp", m.friction_pp)?,
            friction_pw: Friction::new("material.friction_pw", m.friction_pw)?,
        };
        bed.preparation = parse_preparation(b, &material)?;
        if !(material.poisson_ratio > -1.0 && material.poisson_ratio < 0.5) {
            return Err(SpecError::rule(
                "material.poisson_ratio",
                "must lie in (-1, 0.5)",
            ));
        }
        if !(material.restitution > 0.0 && material.restitution <= 1.0) {
            return Err(SpecError::rule(
                "material.restitution",
                "must lie in (0, 1]",
            ));
        }

        let i = &raw.intruder;
        let radius = positive("intruder.radius", i.radius)?;
        if radius <= bed.d_max {
            return Err(SpecError::rule(
                "intruder.radius",
                format!("must be larger than bed.d_max ({} m)", bed.d_max),
            ));
        }
        let shape = parse_shape(i, radius)?;
        let intruder = IntruderSpec {
            shape,
            radius,
            height: positive("intruder.height", i.height)?,
            velocity: {
                let v = positive("intruder.velocity", i.velocity)?;
                if v > MAX_VELOCITY_M_S {
                    return Err(SpecError::rule(
                        "intruder.velocity",
                        format!("must be at most {MAX_VELOCITY_M_S} m/s (a slow penetration)"),
                    ));
                }
                v
            },
            friction: Friction::new("intruder.friction", i.friction)?,
        };
        let (hx, hy) = intruder.half_extents();
        let clearance = 2.0 * bed.d_max;
        for (axis, half, extent, field) in [
            ("x", hx, bed.width, "bed.width"),
            ("y", hy, bed.length, "bed.length"),
        ] {
            if half + clearance > 0.5 * extent {
                let rule = match bed.lateral {
                    Lateral::Walls => format!(
                        "the intruder (half-width {half:.4} m in {axis}) must fit in {field} with 2 d_max of clearance on each side"
                    ),
                    // the intruder and its image across the seam, each with its clearance
                    Lateral::Periodic => format!(
                        "with bed.lateral = \"periodic\" the intruder (half-width {half:.4} m in {axis}) would meet its own periodic image: {field} must be at least 2 (half-width + 2 d_max) = {:.4} m",
                        2.0 * (half + clearance)
                    ),
                };
                return Err(SpecError::rule("intruder.radius", rule));
            }
        }
        if intruder.height + clearance > bed.height {
            return Err(SpecError::rule(
                "intruder.height",
                format!(
                    "must leave 2 d_max between the buried intruder and the floor: at most bed.height - 2 d_max ({} m)",
                    bed.height - clearance
                ),
            ));
        }

        let s = &raw.solver;
        let time_step_factor = positive("solver.time_step_factor", s.time_step_factor)?;
        if time_step_factor > 1.0 {
            return Err(SpecError::rule("solver.time_step_factor", "must be <= 1"));
        }
        let damping = match s.damping.as_str() {
            "liggghts" => Damping::Liggghts,
            "exact" => Damping::Exact,
            other => {
                return Err(SpecError::rule(
                    "solver.damping",
                    format!("must be \"liggghts\" or \"exact\", not {other:?}"),
                ))
            }
        };
        let sample_travel = positive("solver.sample_travel", s.sample_travel)?;
        if sample_travel > 0.25 * intruder.height {
            return Err(SpecError::rule(
                "solver.sample_travel",
                "must be at most a quarter of intruder.height",
            ));
        }
        let skin = positive("solver.skin", s.skin)?;
        if skin > bed.d_max {
            return Err(SpecError::rule("solver.skin", "must be at most bed.d_max"));
        }
        let solver = SolverSpec {
            time_step_factor,
            damping,
            sample_travel,
            skin,
        };
        Ok(RunSpec {
            bed,
            material,
            intruder,
            solver,
            raw,
        })
    }

    /// The wire form, every default filled in.
    pub fn raw(&self) -> &RawRunSpec {
        &self.raw
    }

    /// Canonical JSON of the wire form: field order fixed by the schema, floats shortest
    /// round-trip. The input of [`RunSpec::hash`].
    pub fn canonical_json(&self) -> String {
        serde_json::to_string(&self.raw).unwrap_or_default()
    }

    /// SHA-256 of the canonical JSON, hex.
    pub fn hash(&self) -> String {
        sha256_hex(self.canonical_json().as_bytes())
    }

    /// The same spec with another wire form (used by the bench and by tests).
    pub fn with_raw(&self, f: impl FnOnce(&mut RawRunSpec)) -> Result<Self, SpecError> {
        let mut raw = self.raw.clone();
        f(&mut raw);
        Self::from_raw(raw)
    }
}

fn parse_preparation(b: &RawBed, m: &MaterialSpec) -> Result<Preparation, SpecError> {
    let mode = match b.packing_mode.as_str() {
        "settle" => PackingMode::Settle,
        "check" => PackingMode::Check,
        other => {
            return Err(SpecError::rule(
                "bed.packing_mode",
                format!("must be \"settle\" or \"check\", not {other:?}"),
            ))
        }
    };
    if let Some(path) = &b.packing {
        if path.trim().is_empty() {
            return Err(SpecError::rule("bed.packing", "must name a file"));
        }
        if b.preparation_friction.is_some() {
            return Err(SpecError::rule(
                "bed.preparation_friction",
                "does not apply to a bed read from bed.packing",
            ));
        }
        return Ok(Preparation::Packing {
            path: path.clone(),
            mode,
        });
    }
    if b.packing_mode != "settle" {
        return Err(SpecError::rule(
            "bed.packing_mode",
            "only applies with bed.packing",
        ));
    }
    match b.preparation.as_str() {
        kind @ ("poured" | "front") => {
            let front = kind == "front";
            Ok(match b.preparation_friction {
                Some(mu) => {
                    let mu = Friction::new("bed.preparation_friction", mu)?;
                    Preparation::Poured {
                        friction_pp: mu,
                        friction_pw: mu,
                        front,
                    }
                }
                None => Preparation::Poured {
                    friction_pp: m.friction_pp,
                    friction_pw: m.friction_pw,
                    front,
                },
            })
        }
        "dense" => {
            if b.preparation_friction.is_some() {
                return Err(SpecError::rule(
                    "bed.preparation_friction",
                    "does not apply to preparation = \"dense\" (settled frictionless); use \"poured\"",
                ));
            }
            Ok(Preparation::Poured {
                friction_pp: Friction::ZERO,
                friction_pw: Friction::ZERO,
                front: false,
            })
        }
        other => Err(SpecError::rule(
            "bed.preparation",
            format!("must be \"poured\", \"front\" or \"dense\", not {other:?}"),
        )),
    }
}

/// Lower-case hex SHA-256 of some bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

fn parse_shape(i: &RawIntruder, radius: f64) -> Result<Shape, SpecError> {
    let area = PI * radius * radius;
    if i.vertices.is_some() && i.shape != "polygon" {
        return Err(SpecError::rule(
            "intruder.vertices",
            "is only allowed with shape = \"polygon\"",
        ));
    }
    match i.shape.as_str() {
        "cylinder" => Ok(Shape::Cylinder),
        "triangle" => Ok(Shape::Polygon(regular_polygon(3, area))),
        "square" => Ok(Shape::Polygon(regular_polygon(4, area))),
        "hexagon" => Ok(Shape::Polygon(regular_polygon(6, area))),
        "rectangle" => {
            let aspect = positive("intruder.aspect", i.aspect)?;
            let side_y = (area / aspect).sqrt();
            let (hx, hy) = (0.5 * aspect * side_y, 0.5 * side_y);
            Ok(Shape::Polygon(vec![
                [-hx, -hy],
                [hx, -hy],
                [hx, hy],
                [-hx, hy],
            ]))
        }
        "polygon" => {
            let v = i.vertices.as_ref().ok_or_else(|| {
                SpecError::rule(
                    "intruder.vertices",
                    "shape = \"polygon\" needs vertices = [[x, y], ...]",
                )
            })?;
            Ok(Shape::Polygon(normalise_polygon(v, area)?))
        }
        other => Err(SpecError::rule(
            "intruder.shape",
            format!(
                "must be one of cylinder, triangle, square, hexagon, rectangle, polygon; not {other:?}"
            ),
        )),
    }
}

/// A regular n-gon of the given area, counter-clockwise, with an edge facing +x.
fn regular_polygon(n: usize, area: f64) -> Vec<[f64; 2]> {
    let nf = n as f64;
    let circumradius = (2.0 * area / (nf * (2.0 * PI / nf).sin())).sqrt();
    (0..n)
        .map(|k| {
            let theta = PI / nf + 2.0 * PI * k as f64 / nf;
            [circumradius * theta.cos(), circumradius * theta.sin()]
        })
        .collect()
}

/// Most vertices of a user polygon: the contact test visits every side of the prism for every
/// grain near it, and each distinct run spec is stored (a 5,000-vertex polygon once made one sweep
/// write 712 MB).
pub const MAX_POLYGON_VERTICES: usize = 64;

/// Checks a user polygon (finite, 3 to [`MAX_POLYGON_VERTICES`] vertices, strictly convex), orients it
/// counter-clockwise, moves its centroid to the origin and scales it to `area`.
fn normalise_polygon(v: &[[f64; 2]], area: f64) -> Result<Vec<[f64; 2]>, SpecError> {
    const FIELD: &str = "intruder.vertices";
    if v.len() < 3 {
        return Err(SpecError::rule(
            FIELD,
            "a polygon needs at least 3 vertices",
        ));
    }
    if v.len() > MAX_POLYGON_VERTICES {
        return Err(SpecError::rule(
            FIELD,
            format!("a polygon has at most {MAX_POLYGON_VERTICES} vertices (a circle is shape = \"cylinder\")"),
        ));
    }
    if v.iter().any(|p| !p[0].is_finite() || !p[1].is_finite()) {
        return Err(SpecError::rule(FIELD, "every coordinate must be finite"));
    }
    let n = v.len();
    let mut signed_area = 0.0;
    let (mut cx, mut cy) = (0.0, 0.0);
    for k in 0..n {
        let (p, q) = (v[k], v[(k + 1) % n]);
        let c = p[0] * q[1] - q[0] * p[1];
        signed_area += 0.5 * c;
        cx += (p[0] + q[0]) * c;
        cy += (p[1] + q[1]) * c;
    }
    let scale_len = v
        .iter()
        .map(|p| p[0].abs().max(p[1].abs()))
        .fold(0.0, f64::max);
    if signed_area.abs() <= 1e-12 * scale_len * scale_len {
        return Err(SpecError::rule(FIELD, "the polygon has zero area"));
    }
    cx /= 6.0 * signed_area;
    cy /= 6.0 * signed_area;
    let orient = signed_area.signum();
    for k in 0..n {
        let (a, b, c) = (v[k], v[(k + 1) % n], v[(k + 2) % n]);
        let turn = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
        if turn * orient <= 1e-12 * scale_len * scale_len {
            return Err(SpecError::rule(
                FIELD,
                format!(
                    "the polygon must be strictly convex (vertex {} is not)",
                    (k + 1) % n
                ),
            ));
        }
    }
    // Convex and consistently turning is not enough: the boundary must wind once.
    let mut winding = 0.0;
    for k in 0..n {
        let (a, b) = (v[k], v[(k + 1) % n]);
        let (ax, ay) = (a[0] - cx, a[1] - cy);
        let (bx, by) = (b[0] - cx, b[1] - cy);
        winding += (ax * by - ay * bx).atan2(ax * bx + ay * by);
    }
    if (winding.abs() - 2.0 * PI).abs() > 1e-6 {
        return Err(SpecError::rule(
            FIELD,
            "the polygon must be simple (its boundary winds more than once)",
        ));
    }
    let s = (area / signed_area.abs()).sqrt();
    let mut out: Vec<[f64; 2]> = v
        .iter()
        .map(|p| [(p[0] - cx) * s, (p[1] - cy) * s])
        .collect();
    if orient < 0.0 {
        out.reverse();
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The README's spec reference names every field of the wire schema, so that it cannot
    /// fall behind the code.
    #[test]
    fn readme_spec_reference_lists_every_field() {
        let readme = include_str!("../README.md");
        let (_, reference) = readme
            .split_once("## Spec reference")
            .expect("README has a spec reference");
        let mut raw = RawRunSpec::default();
        raw.intruder.vertices = Some(vec![[0.0, 0.0]]);
        raw.bed.preparation_friction = Some(0.1);
        raw.bed.packing = Some("bed.csv".into());
        raw.bed.lateral = "periodic".into();
        let value = serde_json::to_value(&raw).expect("serialises");
        let sections = value.as_object().expect("an object");
        let mut n = 0;
        for (section, fields) in sections {
            for field in fields.as_object().expect("a table").keys() {
                let name = format!("`{section}.{field}`");
                assert!(
                    reference.contains(&name),
                    "README spec reference lacks {name}"
                );
                n += 1;
            }
        }
        assert_eq!(n, 28);
    }

    /// Periodic sides: parsed, kept out of the hash when left at "walls", and refused with the
    /// field and the rule when the intruder would meet its own image.
    #[test]
    fn lateral_boundaries_parse_and_their_rules_name_the_field() {
        let walls = RunSpec::from_toml("").unwrap();
        let explicit = RunSpec::from_toml("[bed]\nlateral = \"walls\"\n").unwrap();
        assert_eq!(walls.bed.lateral, Lateral::Walls);
        assert_eq!(
            walls.hash(),
            explicit.hash(),
            "the default keeps old hashes"
        );
        let periodic = RunSpec::from_toml("[bed]\nlateral = \"periodic\"\n").unwrap();
        assert_eq!(periodic.bed.lateral, Lateral::Periodic);
        assert_ne!(periodic.hash(), walls.hash());
        let bad = RunSpec::from_toml("[bed]\nlateral = \"open\"\n").unwrap_err();
        assert_eq!(bad.field(), Some("bed.lateral"));
        // R = 10 mm, d_max = 4 mm: a period below 2 (10 + 8) = 36 mm meets the image
        let tight = "[bed]\nwidth = 0.035\nlength = 0.08\nheight = 0.06\nlateral = \"periodic\"\n\
                     [intruder]\nradius = 0.01\nheight = 0.025\n";
        let e = RunSpec::from_toml(tight).unwrap_err();
        assert_eq!(e.field(), Some("intruder.radius"));
        assert!(e.to_string().contains("own periodic image"), "{e}");
        assert!(RunSpec::from_toml(&tight.replace("0.035", "0.037")).is_ok());
    }

    fn polygon_area(v: &[[f64; 2]]) -> f64 {
        let n = v.len();
        (0..n)
            .map(|k| 0.5 * (v[k][0] * v[(k + 1) % n][1] - v[(k + 1) % n][0] * v[k][1]))
            .sum()
    }

    #[test]
    fn empty_spec_is_table_1() {
        let s = RunSpec::from_toml("").unwrap();
        assert_eq!(s.material.density, 1500.0);
        assert_eq!(s.intruder.radius, 0.020);
        assert_eq!(s.material.friction_pp.get(), 0.5);
        assert_eq!(s.solver.damping, Damping::Liggghts);
        assert_eq!(s.intruder.shape, Shape::Cylinder);
    }

    #[test]
    fn equal_area_shapes_have_equal_area() {
        let target = PI * 0.02 * 0.02;
        for shape in ["triangle", "square", "hexagon", "rectangle"] {
            let s = RunSpec::from_toml(&format!("[intruder]\nshape = \"{shape}\"\naspect = 2.0\n"))
                .unwrap();
            let Shape::Polygon(v) = &s.intruder.shape else {
                panic!("{shape} is a polygon")
            };
            let a = polygon_area(v);
            assert!((a - target).abs() < 1e-12 * target.max(1.0), "{shape}: {a}");
            assert!(a > 0.0, "{shape} is counter-clockwise");
        }
        let s = RunSpec::from_toml(
            "[intruder]\nshape = \"polygon\"\nvertices = [[0,0],[0,3],[5,3],[6,1]]\n",
        )
        .unwrap();
        let Shape::Polygon(v) = &s.intruder.shape else {
            panic!()
        };
        assert!((polygon_area(v) - target).abs() < 1e-12);
    }

    fn field_of(toml: &str) -> String {
        match RunSpec::from_toml(toml) {
            Err(SpecError::Rule { field, .. }) => field,
            Err(SpecError::Parse(m)) => format!("parse: {m}"),
            Ok(_) => "ok".into(),
        }
    }

    #[test]
    fn bad_specs_name_the_field() {
        assert!(field_of("[bed]\nwidht = 0.3\n").contains("widht"));
        assert_eq!(field_of("[material]\ndensity = nan\n"), "material.density");
        assert_eq!(field_of("[bed]\nd_min = -0.001\n"), "bed.d_min");
        assert_eq!(field_of("[bed]\nd_min = 0.005\n"), "bed.d_min");
        assert_eq!(field_of("[intruder]\nradius = 0.003\n"), "intruder.radius");
        assert_eq!(field_of("[intruder]\nradius = 0.215\n"), "intruder.radius");
        assert_eq!(
            field_of("[material]\nfriction_pp = -0.1\n"),
            "material.friction_pp"
        );
        assert_eq!(
            field_of(
                "[intruder]\nshape = \"polygon\"\nvertices = [[0,0],[2,0],[1,0.2],[2,2],[0,2]]\n"
            ),
            "intruder.vertices"
        );
        let many: Vec<String> = (0..65)
            .map(|k| {
                let a = k as f64 / 65.0 * std::f64::consts::TAU;
                format!("[{}, {}]", a.cos(), a.sin())
            })
            .collect();
        let spec = format!(
            "[intruder]\nshape = \"polygon\"\nvertices = [{}]\n",
            many.join(", ")
        );
        assert_eq!(
            field_of(&spec),
            "intruder.vertices",
            "65 vertices: above the limit"
        );
        assert_eq!(field_of("[intruder]\nshape = \"star\"\n"), "intruder.shape");
        assert_eq!(field_of("[solver]\ndamping = \"none\"\n"), "solver.damping");
        assert_eq!(field_of("[intruder]\nheight = 0.199\n"), "intruder.height");
    }

    #[test]
    fn hash_is_canonical() {
        let a = RunSpec::from_toml("[bed]\nseed = 2\n").unwrap();
        let b = RunSpec::from_json(r#"{"bed": {"seed": 2, "width": 0.44}}"#).unwrap();
        assert_eq!(a.hash(), b.hash());
        let c = RunSpec::from_toml("[bed]\nseed = 3\n").unwrap();
        assert_ne!(a.hash(), c.hash());
    }
}
