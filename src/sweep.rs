//! Sweeps: a base run spec plus a grid of dotted field paths, expanded as a Cartesian
//! product into validated [`RunSpec`]s (README "Spec reference").
//!
//! A sweep is checked whole before anything is queued: every grid value is tried on its own
//! against the base (so an error names `grid."material.friction_pp"[2]`), then every
//! combination is built with [`RunSpec::from_raw`] (whose rules are the solver's).
//! Unknown fields are refused by the run spec's `deny_unknown_fields`; the error names the
//! path through [`serde_path_to_error`].

pub use crate::analysis::replicates::Step;
use crate::dem::solver_version;
use crate::spec::{RawRunSpec, RunSpec, SpecError};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::collections::BTreeMap;

/// Default of `--max-runs-per-sweep`: larger grids are refused before anything is queued.
pub const DEFAULT_MAX_RUNS: usize = 10_000;

/// Longest sweep name, characters.
pub const MAX_NAME_CHARS: usize = 200;

/// A sweep as users post it (TOML file or JSON body; the same type).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// A label for people; not unique.
    pub name: String,
    /// A partial run spec (as in a run's TOML); missing fields take the run spec's defaults.
    #[serde(default = "empty_object")]
    pub base: Value,
    /// Dotted field path → the values it takes. Keys expand in sorted order, the last key
    /// varying fastest, so the run order is a function of the spec alone. A key of several
    /// paths joined by `+` (`"bed.width+bed.length"`) sets all of them to each value: one
    /// axis of the grid, not a product (a square box of varying size).
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<Value>>,
    /// Simulate again even when a run's parameter hash already has a result.
    #[serde(default)]
    pub recompute: bool,
    /// Seeds per grid point until the mean's 95% interval is narrow enough, instead of a
    /// `bed.seed` axis (README "Replicates to a target error bar").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replicates: Option<Replicates>,
    /// Values added to one numeric axis where k bends or where the break of k lies, up to a
    /// count (README "Refining an axis").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<Refine>,
    /// The deep window of the primary slope for this sweep's tables and decisions (x = h/R̃;
    /// defaults max(0.15, d/R̃) and L/R̃; docs/model.md "Estimators").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitWindow>,
}

/// `[fit]`: the window x = h/R̃ (surface origin) of a sweep's fits; a bound left out keeps
/// its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitWindow {
    /// Lowest x fitted (≥ 0).
    pub x_min: Option<f64>,
    /// Highest x fitted (> x_min).
    pub x_max: Option<f64>,
}

impl FitWindow {
    fn check(&self) -> Result<(), SweepError> {
        for (field, v) in [("fit.x_min", self.x_min), ("fit.x_max", self.x_max)] {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(SweepError::new(field, "must be a finite number >= 0"));
                }
            }
        }
        if let (Some(lo), Some(hi)) = (self.x_min, self.x_max) {
            if lo >= hi {
                return Err(SweepError::new(
                    "fit.x_max",
                    "must be greater than fit.x_min",
                ));
            }
        }
        Ok(())
    }
}

/// `[refine]`: when every run of the sweep has ended, values are added to the grid axis
/// `axis` where k bends most between neighbouring values and where the two lines of a
/// break fit of k meet (crate::analysis::refine), each for every combination of the other
/// axes, until the axis has `max_points` values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Refine {
    /// The grid key to refine; its values must be numbers.
    pub axis: String,
    /// Most values the axis may reach, its grid values included.
    pub max_points: usize,
}

/// Most values a refined axis may reach.
pub const MAX_REFINE_POINTS: usize = 64;

impl Refine {
    /// The axis' grid values as numbers, checked: finite, distinct, at least 2, and a
    /// `max_points` between their count and [`MAX_REFINE_POINTS`].
    fn check(&self, grid: &BTreeMap<String, Vec<Value>>) -> Result<Vec<f64>, SweepError> {
        let Some(values) = grid.get(&self.axis) else {
            return Err(SweepError::new(
                "refine.axis",
                format!(
                    "must be a key of [grid] (has: {})",
                    grid.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            ));
        };
        if self.axis.split('+').any(|p| p == SEED_FIELD) {
            return Err(SweepError::new(
                "refine.axis",
                "the seeds are not an axis to refine",
            ));
        }
        let mut xs = Vec::with_capacity(values.len());
        for (i, v) in values.iter().enumerate() {
            match v.as_f64() {
                Some(x) if x.is_finite() => xs.push(x),
                _ => {
                    return Err(SweepError::new(
                        format!("grid.\"{}\"[{i}]", self.axis),
                        "a refined axis takes numbers only",
                    ))
                }
            }
        }
        let mut sorted = xs.clone();
        sorted.sort_by(f64::total_cmp);
        if sorted.len() < 2 || sorted.windows(2).any(|w| w[0] == w[1]) {
            return Err(SweepError::new(
                format!("grid.\"{}\"", self.axis),
                "a refined axis needs 2 or more distinct values",
            ));
        }
        if self.max_points < xs.len() || self.max_points > MAX_REFINE_POINTS {
            return Err(SweepError::new(
                "refine.max_points",
                format!(
                    "must lie in {}..={MAX_REFINE_POINTS} (the axis has {} values)",
                    xs.len(),
                    xs.len()
                ),
            ));
        }
        Ok(xs)
    }
}

/// `[replicates]`: each grid point is run with seeds `bed.seed`, `bed.seed + 1`, … until the
/// 95% interval of the mean of `target` is at most `rel_ci` of the mean, with at least `min`
/// and at most `max` seeds (crate::analysis::replicates).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Replicates {
    /// What must be precise: `k` (the second slope), `K` (lg k) or `h0` (h0/R̃).
    pub target: ReplicateTarget,
    /// Wanted 95% CI half-width of the mean, relative to |mean| (0.05: ±5%).
    pub rel_ci: f64,
    /// Seeds queued at first (and the fewest with which the target counts as met), ≥ 2.
    #[serde(default = "default_min_replicates")]
    pub min: usize,
    /// Most seeds a point may have.
    #[serde(default = "default_max_replicates")]
    pub max: usize,
    /// Seeds given at a time to a point that misses its target: `one` (the default: the
    /// fewest runs) or `planned` (as many as its scatter asks for, at once).
    #[serde(default, skip_serializing_if = "is_one_step")]
    pub step: Step,
}

fn is_one_step(step: &Step) -> bool {
    *step == Step::One
}

/// The measure `[replicates]` makes precise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ReplicateTarget {
    /// The second slope k of F* against x.
    #[serde(rename = "k")]
    Slope,
    /// K = lg k.
    #[serde(rename = "K")]
    SlopeLg,
    /// h0/R̃.
    #[serde(rename = "h0")]
    Breakpoint,
}

impl ReplicateTarget {
    /// The target's value in a run's fit by the primary estimator (`None` without one or,
    /// for K, with k ≤ 0).
    pub fn of(self, fit: &crate::analysis::fit::CurveFit) -> Option<f64> {
        let e = fit.estimate(crate::analysis::Estimator::Deep)?;
        match self {
            ReplicateTarget::Slope => Some(e.k),
            ReplicateTarget::SlopeLg => e.k_lg,
            ReplicateTarget::Breakpoint => Some(e.h0_over_r).filter(|h| h.is_finite()),
        }
    }

    /// The target's summary in a table row.
    pub fn summary(
        self,
        stats: &crate::analysis::table::GroupStats,
    ) -> &crate::analysis::stats::Summary {
        match self {
            ReplicateTarget::Slope => &stats.k,
            ReplicateTarget::SlopeLg => &stats.k_lg,
            ReplicateTarget::Breakpoint => &stats.h0_over_r,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ReplicateTarget::Slope => "k",
            ReplicateTarget::SlopeLg => "K",
            ReplicateTarget::Breakpoint => "h0",
        }
    }
}

fn default_min_replicates() -> usize {
    3
}

fn default_max_replicates() -> usize {
    12
}

/// The seed field: replicates vary it.
const SEED_FIELD: &str = "bed.seed";

/// Most seeds a point may ask for.
pub const MAX_REPLICATES: usize = 100;

impl Replicates {
    /// The rule for the decisions of crate::analysis::replicates.
    pub fn rule(&self) -> crate::analysis::replicates::Rule {
        crate::analysis::replicates::Rule {
            rel_ci: self.rel_ci,
            min: self.min,
            max: self.max,
            step: self.step,
        }
    }

    fn check(&self, grid: &BTreeMap<String, Vec<Value>>, base_seed: u64) -> Result<(), SweepError> {
        self.check_rule()?;
        if grid.keys().any(|k| k.split('+').any(|p| p == SEED_FIELD)) {
            return Err(SweepError::new(
                format!("grid.\"{SEED_FIELD}\""),
                "with `[replicates]` the seeds are the replicates: drop the bed.seed axis",
            ));
        }
        // a whole `bed` table on an axis sets the seed too: its seeds would be replaced by
        // the replicates' and its points become the same runs
        for (key, values) in grid {
            if key.split('+').any(|p| p == "bed") && values.iter().any(|v| v.get("seed").is_some())
            {
                return Err(SweepError::new(
                    format!("grid.\"{key}\""),
                    "with `[replicates]` the seeds are the replicates: no `seed` in a bed table on an axis",
                ));
            }
        }
        // every seed `max` may need must exist
        if base_seed.checked_add(self.max as u64 - 1).is_none() {
            return Err(SweepError::new(
                "base.bed.seed",
                format!(
                    "with max = {} the replicates' seeds run to bed.seed + {}, past the largest seed",
                    self.max,
                    self.max - 1
                ),
            ));
        }
        Ok(())
    }

    /// The rules of `rel_ci`, `min` and `max` alone (also those of `demsweep table --target`).
    pub fn check_rule(&self) -> Result<(), SweepError> {
        if !(self.rel_ci.is_finite() && self.rel_ci > 0.0 && self.rel_ci < 1.0) {
            return Err(SweepError::new(
                "replicates.rel_ci",
                "must lie in (0, 1): the 95% interval's half-width relative to the mean",
            ));
        }
        if self.min < 2 {
            return Err(SweepError::new(
                "replicates.min",
                "must be at least 2: an interval needs two seeds",
            ));
        }
        if self.max < self.min || self.max > MAX_REPLICATES {
            return Err(SweepError::new(
                "replicates.max",
                format!("must lie in min..={MAX_REPLICATES} (min = {})", self.min),
            ));
        }
        Ok(())
    }
}

fn empty_object() -> Value {
    Value::Object(Map::new())
}

/// A sweep that breaks a rule: the field (a dotted path, `grid."path"[i]` for a grid value)
/// and the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {rule}")]
pub struct SweepError {
    pub field: String,
    pub rule: String,
}

impl SweepError {
    fn new(field: impl Into<String>, rule: impl Into<String>) -> Self {
        SweepError {
            field: field.into(),
            rule: rule.into(),
        }
    }
}

/// One run of an expanded sweep.
#[derive(Debug, Clone)]
pub struct SweepRun {
    /// Position in the Cartesian product (0-based).
    pub index: usize,
    /// The grid point: dotted path → value.
    pub params: BTreeMap<String, Value>,
    pub spec: RunSpec,
}

impl SweepRun {
    /// The run's identity for the result cache: the canonical spec hash and the solver.
    pub fn identity(&self) -> (String, &'static str) {
        (self.spec.hash(), solver_version(&self.spec))
    }
}

/// What a sweep will cost before it is submitted (`demsweep submit --dry-run`).
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Per run: its cost.
    pub runs: Vec<(usize, crate::dem::RunCost)>,
    /// Distinct beds (bed and material specs): each is poured and settled once, then cached.
    pub beds: usize,
    /// grains × penetration steps over all runs.
    pub penetration_particle_steps: f64,
    /// grains × settle steps over the distinct beds.
    pub settle_particle_steps: f64,
}

impl Plan {
    /// The plan of expanded runs.
    pub fn of(runs: &[SweepRun]) -> Plan {
        let mut beds = std::collections::BTreeMap::new();
        let mut costs = Vec::with_capacity(runs.len());
        for r in runs {
            let c = crate::dem::run_cost(&r.spec);
            let raw = r.spec.raw();
            let key = serde_json::to_string(&(&raw.bed, &raw.material)).unwrap_or_default();
            beds.entry(key).or_insert(c.grains * c.settle_steps);
            costs.push((r.index, c));
        }
        Plan {
            penetration_particle_steps: costs.iter().map(|(_, c)| c.particle_steps).sum(),
            settle_particle_steps: beds.values().sum(),
            beds: beds.len(),
            runs: costs,
        }
    }

    /// Penetrations and settling, particle-steps.
    pub fn total_particle_steps(&self) -> f64 {
        self.penetration_particle_steps + self.settle_particle_steps
    }
}

impl SweepSpec {
    /// Parses a TOML sweep file (`demsweep submit jobs/x.toml`).
    pub fn from_toml(text: &str) -> Result<Self, SweepError> {
        let de = toml::Deserializer::new(text);
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            SweepError::new(
                if path == "." { "sweep" } else { &path },
                e.inner().message(),
            )
        })
    }

    /// Parses a JSON body (`POST /api/v1/sweeps`).
    pub fn from_json(text: &str) -> Result<Self, SweepError> {
        let mut de = serde_json::Deserializer::from_str(text);
        let sweep = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let path = e.path().to_string();
            SweepError::new(
                if path == "." { "sweep" } else { &path },
                e.inner().to_string(),
            )
        })?;
        de.end()
            .map_err(|e| SweepError::new("sweep", format!("one JSON value only: {e}")))?;
        Ok(sweep)
    }

    /// Number of runs of the grid (product of the value counts; 1 for an empty grid).
    pub fn run_count(&self) -> usize {
        self.grid
            .values()
            .fold(1usize, |n, v| n.saturating_mul(v.len()))
    }

    /// Checks the whole sweep and expands it; nothing is returned unless every run is valid.
    pub fn expand(&self, max_runs: usize) -> Result<Vec<SweepRun>, SweepError> {
        if self.name.trim().is_empty() {
            return Err(SweepError::new("name", "must not be empty"));
        }
        if self.name.chars().count() > MAX_NAME_CHARS {
            return Err(SweepError::new(
                "name",
                format!("at most {MAX_NAME_CHARS} characters"),
            ));
        }
        if !self.base.is_object() {
            return Err(SweepError::new(
                "base",
                "must be a table of run-spec fields",
            ));
        }
        // The base alone must be a valid run spec.
        let base = raw_from_value(&self.base, |path| format!("base.{path}"))?;
        const NO_PACKING: &str = "a packing file is read only by `demsweep run`: the service and its workers cannot read files of the submitting machine";
        if base.bed.packing.is_some() {
            return Err(SweepError::new("base.bed.packing", NO_PACKING));
        }
        if self.grid.contains_key("bed.packing") {
            return Err(SweepError::new("grid.\"bed.packing\"", NO_PACKING));
        }
        for (key, values) in &self.grid {
            if key.split('+').any(|p| p.split('.').any(str::is_empty)) {
                return Err(SweepError::new(
                    format!("grid.\"{key}\""),
                    "must be a dotted field path such as material.friction_pp, or several joined by + (bed.width+bed.length)",
                ));
            }
            if values.is_empty() {
                return Err(SweepError::new(
                    format!("grid.\"{key}\""),
                    "must list at least one value",
                ));
            }
            // every byte of a key is stored in each run's parameters: a path named twice
            // would only multiply them
            let parts: Vec<&str> = key.split('+').collect();
            if let Some(dup) = parts
                .iter()
                .enumerate()
                .find(|(i, p)| parts[..*i].contains(p))
            {
                return Err(SweepError::new(
                    format!("grid.\"{key}\""),
                    format!("names `{}` twice: each field once in a key", dup.1),
                ));
            }
            if let Some((i, v)) = values
                .iter()
                .enumerate()
                .find(|(i, v)| values[..*i].contains(v))
            {
                return Err(SweepError::new(
                    format!("grid.\"{key}\""),
                    format!(
                        "value {i} repeats the value {v}: each value once on an axis (more runs \
                         of one point are seeds)"
                    ),
                ));
            }
        }
        if let Some(w) = &self.fit {
            w.check()?;
        }
        let n = self.run_count();
        if let Some(r) = &self.replicates {
            r.check(&self.grid, base.bed.seed)?;
            let worst = n.saturating_mul(r.max);
            if worst > max_runs {
                return Err(SweepError::new(
                    "replicates.max",
                    format!(
                        "{n} grid points × {} seeds is {worst} runs at worst, more than the limit of {max_runs}",
                        r.max
                    ),
                ));
            }
        }
        if let Some(r) = &self.refine {
            let axis = r.check(&self.grid)?;
            let per_point = self.replicates.map_or(1, |r| r.max);
            let worst = (n / axis.len())
                .saturating_mul(r.max_points)
                .saturating_mul(per_point);
            if worst > max_runs {
                return Err(SweepError::new(
                    "refine.max_points",
                    format!(
                        "{} lines × {} values × {per_point} seeds is {worst} runs at worst, more than the limit of {max_runs}",
                        n / axis.len(),
                        r.max_points
                    ),
                ));
            }
        }
        if n > max_runs {
            return Err(SweepError::new(
                "grid",
                format!("the grid has {n} runs, more than the limit of {max_runs}"),
            ));
        }
        // Each grid value on its own, so that its own errors name it.
        for (key, values) in &self.grid {
            for (i, v) in values.iter().enumerate() {
                let field = format!("grid.\"{key}\"[{i}]");
                let mut doc = self.base.clone();
                crate::dotted::set_paths(&mut doc, key, v)
                    .map_err(|rule| SweepError::new(&field, rule))?;
                let raw = raw_from_value(&doc, |p| format!("{field} ({p})"))?;
                if let Err(e) = RunSpec::from_raw(raw) {
                    if e.field().is_some_and(|f| key.split('+').any(|p| p == f)) {
                        return Err(SweepError::new(field, rule_of(&e)));
                    }
                }
            }
        }
        // Every combination (with `[replicates]`: its first `min` seeds).
        let mut runs = Vec::with_capacity(n);
        for point in 0..n {
            runs.extend(self.first_runs(point, &[])?);
        }
        Ok(runs)
    }

    /// The first runs of a point: its one run, or with `[replicates]` its first `min` seeds.
    /// `added` are the values a `[refine]` has added to its axis so far (points past the grid).
    pub fn first_runs(&self, point: usize, added: &[f64]) -> Result<Vec<SweepRun>, SweepError> {
        match &self.replicates {
            None => Ok(vec![self.point_run(point, point, None, added)?]),
            Some(r) => (0..r.min)
                .map(|i| self.replicate(point, i, added))
                .collect(),
        }
    }

    /// Combinations of the axes other than the refined one (the lines along it): every value
    /// added to the axis adds this many points. 1 without `[refine]`.
    pub fn lines(&self) -> usize {
        match &self.refine {
            Some(r) => self
                .grid
                .get(&r.axis)
                .map_or(1, |v| self.run_count() / v.len().max(1)),
            None => 1,
        }
    }

    /// The most runs the sweep can come to: every point at `[replicates]`' `max` seeds, and
    /// `[refine]` at `max_points` values.
    pub fn worst_case_runs(&self) -> usize {
        let seeds = self.replicates.map_or(1, |r| r.max);
        let added = self.refine.as_ref().map_or(0, |r| {
            let have = self.grid.get(&r.axis).map_or(0, Vec::len);
            self.lines() * r.max_points.saturating_sub(have)
        });
        (self.run_count() + added).saturating_mul(seeds)
    }

    /// The points of the added values `added[from..]`: for each value, one per line, after
    /// the grid's own points.
    pub fn added_points(&self, from: usize, added: &[f64]) -> std::ops::Range<usize> {
        let (n, lines) = (self.run_count(), self.lines());
        n + from * lines..n + added.len() * lines
    }

    /// The grid values of the refined axis as numbers (empty without `[refine]`).
    pub fn refine_values(&self) -> Vec<f64> {
        self.refine
            .as_ref()
            .and_then(|r| self.grid.get(&r.axis))
            .map_or_else(Vec::new, |v| v.iter().filter_map(Value::as_f64).collect())
    }

    /// Replicate `i` (0-based) of point `point` of a sweep with `[replicates]`: run index
    /// `point × max + i`, seed `base.bed.seed + i`. Deterministic in the point, so a
    /// resubmitted sweep asks for the same runs and the cache answers them. `added` as for
    /// [`SweepSpec::first_runs`].
    pub fn replicate(&self, point: usize, i: usize, added: &[f64]) -> Result<SweepRun, SweepError> {
        let r = self
            .replicates
            .as_ref()
            .ok_or_else(|| SweepError::new("replicates", "this sweep has no [replicates]"))?;
        let base = raw_from_value(&self.base, |path| format!("base.{path}"))?;
        let seed = base.bed.seed.checked_add(i as u64).ok_or_else(|| {
            SweepError::new("base.bed.seed", "too large for the seeds of its replicates")
        })?;
        self.point_run(point * r.max + i, point, Some(seed), added)
    }

    /// The grid point of a run index (with `[replicates]`, index / max).
    pub fn point_of(&self, index: usize) -> usize {
        match &self.replicates {
            Some(r) => index / r.max,
            None => index,
        }
    }

    /// The grid value of each key at point `point`: its position in the Cartesian product,
    /// or past it, a value of `added` on the refined axis with one combination of the others
    /// (index into the key's values; `None` for the added value).
    fn coordinates(&self, point: usize, added: &[f64]) -> Vec<(&String, Option<usize>, Value)> {
        let keys: Vec<&String> = self.grid.keys().collect();
        let n = self.run_count();
        let axis = self.refine.as_ref().map(|r| &r.axis);
        // past the grid: (added value, the line among the other keys' combinations)
        let refined = (point >= n && axis.is_some()).then(|| {
            let lines = self.lines().max(1);
            ((point - n) / lines, (point - n) % lines)
        });
        let mut rem = refined.map_or(point, |(_, line)| line);
        let mut out = vec![None; keys.len()];
        for (k, key) in keys.iter().enumerate().rev() {
            if let Some((j, _)) = refined.filter(|_| Some(*key) == axis) {
                let v = added.get(j).copied().map_or(Value::Null, Value::from);
                out[k] = Some((*key, None, v));
                continue;
            }
            let len = self.grid[*key].len();
            let c = rem % len;
            rem /= len;
            out[k] = Some((*key, Some(c), self.grid[*key][c].clone()));
        }
        out.into_iter().flatten().collect()
    }

    /// The run of point `point` (see [`SweepSpec::coordinates`]), stored at `index`, with
    /// `bed.seed` set to `seed` when given.
    fn point_run(
        &self,
        index: usize,
        point: usize,
        seed: Option<u64>,
        added: &[f64],
    ) -> Result<SweepRun, SweepError> {
        let coords = self.coordinates(point, added);
        let mut doc = self.base.clone();
        let mut params = BTreeMap::new();
        for (key, _, v) in &coords {
            let (key, v) = (*key, v.clone());
            crate::dotted::set_paths(&mut doc, key, &v)
                .map_err(|rule| SweepError::new(format!("grid.\"{key}\""), rule))?;
            params.insert(key.clone(), v);
        }
        if let Some(seed) = seed {
            let v = Value::from(seed);
            crate::dotted::set_path(&mut doc, SEED_FIELD, v.clone())
                .map_err(|rule| SweepError::new("base.bed", rule))?;
            params.insert(SEED_FIELD.to_string(), v);
        }
        let raw = raw_from_value(&doc, |p| format!("run {index} ({p})"))?;
        let spec = RunSpec::from_raw(raw).map_err(|e| {
            let field = e.field().unwrap_or("");
            let name = match coords.iter().find(|c| c.0.split('+').any(|p| p == field)) {
                Some((key, Some(i), _)) => format!("grid.\"{key}\"[{i}]"),
                Some((key, None, v)) => format!("refine.axis (the added value {v} of {key})"),
                None => format!("base.{field}"),
            };
            SweepError::new(
                name,
                format!("{} (in run {index}: {})", rule_of(&e), describe(&params)),
            )
        })?;
        Ok(SweepRun {
            index,
            params,
            spec,
        })
    }
}

fn rule_of(e: &SpecError) -> String {
    match e {
        SpecError::Rule { rule, .. } => rule.clone(),
        SpecError::Parse(m) => m.clone(),
    }
}

fn describe(params: &BTreeMap<String, Value>) -> String {
    params
        .iter()
        .map(|(k, v)| format!("{k} = {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Deserialises a run spec from JSON, naming the offending path on failure.
fn raw_from_value(doc: &Value, name: impl Fn(&str) -> String) -> Result<RawRunSpec, SweepError> {
    serde_path_to_error::deserialize::<_, RawRunSpec>(doc).map_err(|e| {
        let path = e.path().to_string();
        let mut rule = e.inner().to_string();
        if rule.starts_with("invalid type: null") {
            // TOML's nan/inf arrive here as null: JSON numbers cannot hold them.
            rule = "must be a finite number".into();
        }
        SweepError::new(name(&path), rule)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
name = "t"
[base]
bed = { width = 0.026, length = 0.026, height = 0.022 }
intruder = { radius = 0.0045, height = 0.008, velocity = 0.05 }
[grid]
"material.friction_pp" = [0.1, 0.2, 0.3]
"bed.seed" = [1, 2]
"#;

    const REPLICATED: &str = r#"
name = "r"
[base]
bed = { width = 0.026, length = 0.026, height = 0.022, seed = 8 }
intruder = { radius = 0.0045, height = 0.008, velocity = 0.05 }
[grid]
"material.friction_pp" = [0.2, 0.8]
[replicates]
target = "K"
rel_ci = 0.05
min = 3
max = 7
"#;

    #[test]
    fn replicates_start_with_min_seeds_per_point_at_fixed_indices() {
        let s = SweepSpec::from_toml(REPLICATED).unwrap();
        let runs = s.expand(DEFAULT_MAX_RUNS).unwrap();
        let got: Vec<(usize, f64, u64)> = runs
            .iter()
            .map(|r| {
                (
                    r.index,
                    r.spec.material.friction_pp.get(),
                    r.spec.raw().bed.seed,
                )
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (0, 0.2, 8),
                (1, 0.2, 9),
                (2, 0.2, 10),
                (7, 0.8, 8),
                (8, 0.8, 9),
                (9, 0.8, 10)
            ]
        );
        assert_eq!(runs[4].params["bed.seed"], Value::from(9u64));
        // a further seed is a function of (point, i): the same spec, the same run
        let fourth = s.replicate(1, 3, &[]).unwrap();
        assert_eq!((fourth.index, fourth.spec.raw().bed.seed), (10, 11));
        assert_eq!(
            fourth.spec.hash(),
            s.replicate(1, 3, &[]).unwrap().spec.hash()
        );
        assert_eq!((s.point_of(10), s.point_of(6)), (1, 0));
        assert_eq!(s.replicates.unwrap().target, ReplicateTarget::SlopeLg);
        assert_eq!(s.replicates.unwrap().step, Step::One, "the default step");
        let planned = REPLICATED.replace("max = 7", "max = 7\nstep = \"planned\"");
        let planned = SweepSpec::from_toml(&planned).unwrap().replicates.unwrap();
        assert_eq!(planned.rule().step, Step::Planned);
    }

    /// Each (from, to, field): `base` with `from` replaced by `to` is refused, naming `field`.
    fn assert_refused(base: &str, cases: &[(&str, &str, &str)]) {
        for (from, to, field) in cases {
            let text = base.replace(from, to);
            let err = SweepSpec::from_toml(&text)
                .and_then(|s| s.expand(DEFAULT_MAX_RUNS))
                .unwrap_err();
            assert_eq!(err.field, *field, "{to}: {err}");
        }
    }

    #[test]
    fn replicate_rules_name_their_field() {
        let cases = [
            ("rel_ci = 0.05", "rel_ci = 1.5", "replicates.rel_ci"),
            ("min = 3", "min = 1", "replicates.min"),
            ("max = 7", "max = 2", "replicates.max"),
            ("max = 7", "max = 101", "replicates.max"),
            (
                "[grid]",
                "[grid]\n\"bed.seed\" = [1, 2]",
                "grid.\"bed.seed\"",
            ),
            ("target = \"K\"", "target = \"slope\"", "replicates.target"),
            ("max = 7", "max = 7\nstep = \"two\"", "replicates.step"),
        ];
        assert_refused(REPLICATED, &cases);
        // the worst case counts against the run limit
        let err = SweepSpec::from_toml(REPLICATED)
            .unwrap()
            .expand(10)
            .unwrap_err();
        assert_eq!(err.field, "replicates.max", "{err}");
    }

    const REFINED: &str = r#"
name = "r"
[base]
bed = { width = 0.026, length = 0.026, height = 0.022, seed = 8 }
intruder = { radius = 0.0045, height = 0.008, velocity = 0.05 }
[grid]
"material.friction_pp" = [0.2, 0.8]
"material.density" = [1500.0, 3000.0]
[refine]
axis = "material.friction_pp"
max_points = 5
"#;

    #[test]
    fn added_values_are_points_past_the_grid_one_per_line() {
        let s = SweepSpec::from_toml(REFINED).unwrap();
        assert_eq!(s.expand(DEFAULT_MAX_RUNS).unwrap().len(), 4);
        assert_eq!((s.lines(), s.refine_values()), (2, vec![0.2, 0.8]));
        assert_eq!(s.worst_case_runs(), 10, "2 lines × 5 values");
        // two values added: points 4, 5 (μ 0.5 at both densities), 6, 7 (μ 0.35)
        let added = [0.5, 0.35];
        assert_eq!(s.added_points(0, &added), 4..8);
        assert_eq!(s.added_points(1, &added), 6..8);
        let got: Vec<(usize, f64, f64)> = s
            .added_points(0, &added)
            .flat_map(|p| s.first_runs(p, &added).unwrap())
            .map(|r| {
                (
                    r.index,
                    r.spec.material.friction_pp.get(),
                    r.spec.material.density,
                )
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (4, 0.5, 1500.0),
                (5, 0.5, 3000.0),
                (6, 0.35, 1500.0),
                (7, 0.35, 3000.0)
            ]
        );
        // with replicates, each added point has its seeds at point × max + i
        let rep =
            format!("{REFINED}[replicates]\ntarget = \"K\"\nrel_ci = 0.1\nmin = 2\nmax = 3\n");
        let s = SweepSpec::from_toml(&rep).unwrap();
        let runs = s.first_runs(5, &added).unwrap();
        let got: Vec<(usize, u64)> = runs
            .iter()
            .map(|r| (r.index, r.spec.raw().bed.seed))
            .collect();
        assert_eq!(got, vec![(15, 8), (16, 9)]);
        assert_eq!(runs[0].params["material.friction_pp"], Value::from(0.5));
    }

    #[test]
    fn refine_rules_name_their_field() {
        let cases = [
            (
                "axis = \"material.friction_pp\"",
                "axis = \"material.friction_pw\"",
                "refine.axis",
            ),
            ("max_points = 5", "max_points = 1", "refine.max_points"),
            ("max_points = 5", "max_points = 65", "refine.max_points"),
            (
                "[0.2, 0.8]",
                "[0.2, \"rough\"]",
                "grid.\"material.friction_pp\"[1]",
            ),
            ("[0.2, 0.8]", "[0.2, 0.2]", "grid.\"material.friction_pp\""),
            ("max_points = 5", "max_points = 5\nstep = 2", "refine.step"),
        ];
        assert_refused(REFINED, &cases);
        // the worst case (2 lines × 5 values) counts against the run limit
        let err = SweepSpec::from_toml(REFINED)
            .unwrap()
            .expand(9)
            .unwrap_err();
        assert_eq!(err.field, "refine.max_points", "{err}");
    }

    #[test]
    fn expands_in_a_fixed_order() {
        let s = SweepSpec::from_toml(BASE).unwrap();
        let runs = s.expand(100).unwrap();
        assert_eq!(runs.len(), 6);
        // keys sorted: bed.seed, material.friction_pp (fastest)
        assert_eq!(runs[1].spec.material.friction_pp.get(), 0.2);
        assert_eq!(runs[3].spec.bed.seed, 2);
        assert_eq!(runs[0].spec.bed.width, 0.026);
    }

    #[test]
    fn a_key_naming_a_field_twice_or_an_axis_repeating_a_value_is_refused() {
        let twice = r#"name = "t"
[grid]
"material.friction_pp+material.friction_pp" = [0.2, 0.3]
"#;
        let e = SweepSpec::from_toml(twice)
            .unwrap()
            .expand(100)
            .unwrap_err();
        assert_eq!(
            e.field,
            "grid.\"material.friction_pp+material.friction_pp\""
        );
        assert!(e.rule.contains("twice"), "{e}");
        let repeated = r#"name = "t"
[grid]
"solver.skin" = [0.0005, 0.0004, 0.0005]
"#;
        let e = SweepSpec::from_toml(repeated)
            .unwrap()
            .expand(100)
            .unwrap_err();
        assert_eq!(e.field, "grid.\"solver.skin\"", "{e}");
        assert!(e.rule.contains("value 2 repeats the value 0.0005"), "{e}");
    }

    #[test]
    fn replicates_refuse_seeds_set_by_a_bed_table_and_seeds_past_the_largest() {
        let table = r#"name = "t"
[grid]
bed = [{ seed = 5 }, { seed = 9 }]
[replicates]
target = "k"
rel_ci = 0.05
"#;
        let e = SweepSpec::from_toml(table)
            .unwrap()
            .expand(100)
            .unwrap_err();
        assert_eq!(e.field, "grid.\"bed\"", "{e}");
        let high = |seed: u64| {
            serde_json::json!({
                "name": "t",
                "base": { "bed": { "seed": seed } },
                "grid": { "material.friction_pp": [0.2] },
                "replicates": { "target": "k", "rel_ci": 0.05, "max": 4 },
            })
            .to_string()
        };
        let e = SweepSpec::from_json(&high(u64::MAX - 2))
            .unwrap()
            .expand(100)
            .unwrap_err();
        assert_eq!(e.field, "base.bed.seed", "{e}");
        // the largest base whose four seeds all exist is accepted
        assert!(SweepSpec::from_json(&high(u64::MAX - 3))
            .unwrap()
            .expand(100)
            .is_ok());
    }

    #[test]
    fn bad_value_names_the_grid_entry() {
        let s = SweepSpec::from_toml(&BASE.replace("0.3]", "-0.3]")).unwrap();
        let e = s.expand(100).unwrap_err();
        assert_eq!(e.field, "grid.\"material.friction_pp\"[2]");
        assert!(e.rule.contains(">= 0"), "{e}");
    }

    #[test]
    fn unknown_path_and_grid_size() {
        let s = SweepSpec::from_toml(&BASE.replace("friction_pp", "frction_pp")).unwrap();
        let e = s.expand(100).unwrap_err();
        assert!(e.to_string().contains("frction_pp"), "{e}");
        let e = SweepSpec::from_toml(BASE).unwrap().expand(5).unwrap_err();
        assert_eq!(e.field, "grid");
    }

    /// The service cannot read a submitter's files: a packing in the base or the grid is
    /// refused, naming where it is.
    #[test]
    fn packings_are_refused_by_the_service() {
        let with_base = BASE.replace(
            "height = 0.022 }",
            "height = 0.022, packing = \"bed.csv\" }",
        );
        let e = SweepSpec::from_toml(&with_base)
            .unwrap()
            .expand(100)
            .unwrap_err();
        assert_eq!(e.field, "base.bed.packing", "{e}");
        let with_grid = BASE.replace("[grid]", "[grid]\n\"bed.packing\" = [\"a.csv\"]");
        let e = SweepSpec::from_toml(&with_grid)
            .unwrap()
            .expand(100)
            .unwrap_err();
        assert_eq!(e.field, "grid.\"bed.packing\"", "{e}");
        assert!(e.to_string().contains("demsweep run"), "{e}");
    }

    /// A `+` key is one axis: both sides of the box take each width, and an error names
    /// the joined key.
    #[test]
    fn a_joined_key_sets_every_path_to_each_value() {
        let s = SweepSpec::from_toml(
            &BASE.replace("[grid]", "[grid]\n\"bed.width+bed.length\" = [0.026, 0.03]"),
        )
        .unwrap();
        let runs = s.expand(100).unwrap();
        assert_eq!(runs.len(), 12);
        for r in &runs {
            assert_eq!(r.spec.bed.width, r.spec.bed.length);
        }
        assert_eq!(runs[0].spec.bed.width, 0.026);
        // keys sorted: bed.seed, bed.width+bed.length, material.friction_pp (fastest)
        assert_eq!(runs[3].spec.bed.length, 0.03);
        assert_eq!(
            runs[3].params["bed.width+bed.length"],
            serde_json::json!(0.03)
        );
        let bad = SweepSpec::from_toml(&BASE.replace(
            "[grid]",
            "[grid]\n\"bed.width+bed.length\" = [0.026, -0.03]",
        ))
        .unwrap();
        let e = bad.expand(100).unwrap_err();
        assert_eq!(e.field, "grid.\"bed.width+bed.length\"[1]", "{e}");
        let empty =
            SweepSpec::from_toml(&BASE.replace("[grid]", "[grid]\n\"bed.width+\" = [0.03]"))
                .unwrap();
        assert!(empty.expand(100).is_err());
    }

    #[test]
    fn json_and_toml_agree() {
        let t = SweepSpec::from_toml(BASE).unwrap();
        let j = SweepSpec::from_json(&serde_json::to_string(&t).unwrap()).unwrap();
        assert_eq!(t, j);
        let e = SweepSpec::from_json(r#"{"name":"x","bogus":1}"#).unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
        let e = SweepSpec::from_json(r#"{"name":"x"} xx"#).unwrap_err();
        assert!(e.to_string().contains("one JSON value"), "{e}");
    }
}
