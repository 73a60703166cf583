//! Tables over many runs (README "Fitting curves" "K(μ) table"):
//!
//! - Runs are grouped into series that differ only in the swept field and `bed.seed`
//!   (replicate packings); per value of the field each series reports mean, sample standard
//!   deviation and count of k, k_bulk, K = lg k, K_bulk = lg k_bulk, h0/R̃ and h0/d.
//! - K(μ): the field is `material.friction_pp`, and on each branch of the paper's Eq. 10,
//!
//!     K = lg(a + b μ)   (μ < 0.5: a = 3.3, b = 41.0;  μ ≥ 0.5: a = 22.3, b = 3.2),
//!
//!   k = a + b μ is fitted by least squares on the individual runs' k (so a μ with more
//!   seeds weighs more), with the standard errors of a and b, on the material basis (ρ) and
//!   on the bulk basis (ρ_bulk = φ ρ, the paper's likely convention), each labelled.
//!
//! Each table reads one [`Estimator`] and says which: by default the primary slope (least
//! squares over the deep window) with the paper's h0, or the two-segment line's slope and
//! breakpoint (`two-segment`). Tables take linear-model fits only: runs fitted with another
//! model are skipped and counted.
//!
//! Three rooms: this file groups runs into series and rows ([`field_table`], [`k_mu_table`]);
//! [`eq10`] fits and evaluates the paper's Eq. 10; [`render`] writes a table as markdown,
//! CSV (units in the headers, through the `csv` crate) or JSON, one renderer per format for
//! the CLI, the API and the report alike ([`FieldTable::render`], [`KMuTable::render`]).

use super::fit::{CurveFit, EstimatedSlope, FitModel};
use super::primary::Estimator;
use super::stats::Summary;
use super::AnalysisError;
use crate::spec::RunSpec;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;

pub mod eq10;
pub mod render;

use eq10::fit_eq10;
pub use eq10::{paper_k, paper_k_lg, Branch, Eq10Fit, BRANCH_MU, PAPER_EQ10_HIGH, PAPER_EQ10_LOW};
pub use render::{field_unit, Format, Table};

/// The grain–grain friction field of the run spec.
pub const FRICTION_FIELD: &str = "material.friction_pp";
/// The packing seed: replicates, never a grouping key.
pub const SEED_FIELD: &str = "bed.seed";

/// One run as the tables see it: its parameters as a flat map of dotted field → value
/// (e.g. `"material.friction_pp": 0.3`) and its fit (`None` when the fit failed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub params: BTreeMap<String, Value>,
    pub fit: Option<CurveFit>,
}

impl RunSummary {
    pub fn new(params: BTreeMap<String, Value>, fit: Option<CurveFit>) -> Self {
        RunSummary { params, fit }
    }

    /// What `estimator` reads from this run's fit (`None` without one).
    pub fn estimate(&self, estimator: Estimator) -> Option<EstimatedSlope> {
        self.fit.as_ref().and_then(|f| f.estimate(estimator))
    }

    /// The spec's wire form (every default filled) flattened to dotted fields.
    pub fn from_spec(spec: &RunSpec, fit: Option<CurveFit>) -> Result<Self, AnalysisError> {
        let v = spec
            .raw()
            .to_full_value()
            .map_err(|e| AnalysisError::Serialise(e.to_string()))?;
        Ok(RunSummary::new(crate::dotted::flatten(&v), fit))
    }

    /// μ_pp of the run, when present and numeric.
    pub fn friction_pp(&self) -> Option<f64> {
        self.params.get(FRICTION_FIELD).and_then(Value::as_f64)
    }

    /// The packing seed, when present.
    pub fn seed(&self) -> Option<u64> {
        self.params.get(SEED_FIELD).and_then(Value::as_u64)
    }
}

/// Statistics of one group of runs (same series, same field value). Dimensionless.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GroupStats {
    pub n_runs: usize,
    /// Runs with a (linear) fit.
    pub n_fitted: usize,
    /// Fitted runs whose breakpoint lies on a bound of the search (h0 not resolved: the
    /// curve is too short or too noisy to place it).
    pub n_h0_at_bound: usize,
    /// Seeds of the group's runs, ascending.
    pub seeds: Vec<u64>,
    /// Second slope k, material basis.
    pub k: Summary,
    /// k_bulk = k/φ.
    pub k_bulk: Summary,
    /// K = lg k.
    pub k_lg: Summary,
    /// K_bulk = lg k_bulk.
    pub k_lg_bulk: Summary,
    pub h0_over_r: Summary,
    pub h0_over_d: Summary,
    /// Runs left out of some mean, each with its reason (no fit; k ≤ 0, so no K = lg k).
    #[serde(default)]
    pub left_out: Vec<String>,
    /// For a sweep with `[replicates]`: whether this row's target met its interval
    /// ([`crate::analysis::replicates::target_met`]); set by whoever knows the rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_met: Option<bool>,
    /// For a row that misses its target: the seeds its present scatter says the target needs
    /// ([`crate::analysis::replicates::seeds_wanted`]; may exceed the sweep's `max`), so that
    /// a user sees how far off a point is, not only that it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds_wanted: Option<usize>,
}

impl FieldTable {
    /// Marks every row with whether `summary_of(row)` meets `rule` (a sweep's `[replicates]`).
    pub fn mark_targets(
        &mut self,
        summary_of: impl Fn(&GroupStats) -> &Summary,
        rule: &crate::analysis::replicates::Rule,
    ) {
        let rows = self.series.iter_mut().flat_map(|s| s.rows.iter_mut());
        mark_targets(rows.map(|r| &mut r.stats), summary_of, rule);
    }
}

impl KMuTable {
    /// Marks every row with whether `summary_of(row)` meets `rule` (a sweep's `[replicates]`).
    pub fn mark_targets(
        &mut self,
        summary_of: impl Fn(&GroupStats) -> &Summary,
        rule: &crate::analysis::replicates::Rule,
    ) {
        let rows = self.series.iter_mut().flat_map(|s| s.rows.iter_mut());
        mark_targets(rows.map(|r| &mut r.stats), summary_of, rule);
    }
}

fn mark_targets<'a>(
    rows: impl Iterator<Item = &'a mut GroupStats>,
    summary_of: impl Fn(&GroupStats) -> &Summary,
    rule: &crate::analysis::replicates::Rule,
) {
    use crate::analysis::replicates::{seeds_wanted, target_met};
    for stats in rows {
        let summary = summary_of(stats);
        let met = target_met(summary, rule);
        stats.seeds_wanted = if met {
            None
        } else {
            seeds_wanted(summary, rule)
        };
        stats.target_met = Some(met);
    }
}

impl GroupStats {
    fn of(runs: &[&RunSummary], estimator: Estimator) -> Self {
        let fits: Vec<EstimatedSlope> = runs.iter().filter_map(|r| r.estimate(estimator)).collect();
        let mut seeds: Vec<u64> = runs.iter().filter_map(|r| r.seed()).collect();
        seeds.sort_unstable();
        GroupStats {
            n_runs: runs.len(),
            n_fitted: fits.len(),
            n_h0_at_bound: fits.iter().filter(|f| f.h0_at_bound).count(),
            seeds,
            k: Summary::of(fits.iter().map(|f| f.k)),
            k_bulk: Summary::of(fits.iter().filter_map(|f| f.k_bulk)),
            k_lg: Summary::of(fits.iter().filter_map(|f| f.k_lg)),
            k_lg_bulk: Summary::of(fits.iter().filter_map(|f| f.k_lg_bulk)),
            h0_over_r: Summary::of(fits.iter().map(|f| f.h0_over_r)),
            h0_over_d: Summary::of(fits.iter().map(|f| f.h0_over_d)),
            left_out: runs
                .iter()
                .filter_map(|r| {
                    let who = r
                        .seed()
                        .map_or("a run".to_string(), |s| format!("seed {s}"));
                    match r.estimate(estimator) {
                        None => Some(format!("{who}: no {estimator} fit, out of every mean")),
                        Some(f) if f.k_lg.is_none() => Some(format!(
                            "{who}: k = {:.3} ≤ 0 has no K = lg k, out of the K means",
                            f.k
                        )),
                        Some(_) => None,
                    }
                })
                .collect(),
            target_met: None,
            seeds_wanted: None,
        }
    }
}

/// One value of the swept field within a series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldRow {
    pub value: Value,
    #[serde(flatten)]
    pub stats: GroupStats,
}

/// Runs that share every parameter except the swept field and the seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldSeries {
    /// The parameters that tell this series from the others ("all" for a single series).
    pub label: String,
    /// Every shared parameter.
    pub params: BTreeMap<String, Value>,
    pub rows: Vec<FieldRow>,
}

/// K and h0 against one swept field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldTable {
    pub field: String,
    /// The slope and h0 every row reads.
    #[serde(default)]
    pub estimator: Estimator,
    pub series: Vec<FieldSeries>,
    pub n_runs: usize,
    pub n_skipped: usize,
    /// Why runs were skipped ("run 3: …").
    pub skipped: Vec<String>,
}

/// Which density the normalisation used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Basis {
    /// ρ, the grains' material density.
    Material,
    /// ρ_bulk = φ ρ.
    Bulk,
}

impl Basis {
    pub fn label(self) -> &'static str {
        match self {
            Basis::Material => "material (ρ)",
            Basis::Bulk => "bulk (ρ_bulk = φρ)",
        }
    }
}

/// One μ of a K(μ) series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KMuRow {
    pub mu: f64,
    #[serde(flatten)]
    pub stats: GroupStats,
    /// The paper's Eq. 10 K at this μ.
    pub k_lg_paper: f64,
    /// This series' Eq. 10 fit at this μ, material basis.
    pub k_lg_fit: Option<f64>,
    /// This series' Eq. 10 fit at this μ, bulk basis.
    pub k_lg_bulk_fit: Option<f64>,
}

/// K(μ) of one series, with its Eq. 10 fits (material low, material high, bulk low,
/// bulk high).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KMuSeries {
    pub label: String,
    pub params: BTreeMap<String, Value>,
    pub rows: Vec<KMuRow>,
    pub eq10: Vec<Eq10Fit>,
    /// The break of k(μ) on each basis (material, bulk): two lines meeting at μ_c, fitted
    /// over every run, with μ_c's 95% interval (crate::analysis::refine::fit_break).
    #[serde(default)]
    pub breaks: Vec<BreakRow>,
}

/// The break of one series' k(μ) on one basis, or why there is none.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BreakRow {
    pub basis: Basis,
    pub fit: Option<crate::analysis::refine::BreakFit>,
    pub reason: Option<String>,
}

impl KMuSeries {
    /// The Eq. 10 fit of one basis and branch.
    pub fn eq10_fit(&self, basis: Basis, branch: Branch) -> Option<&Eq10Fit> {
        self.eq10
            .iter()
            .find(|f| f.basis == basis && f.branch == branch)
    }
}

/// The K(μ) table of README "Fitting curves".
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KMuTable {
    /// The slope and h0 every row reads.
    #[serde(default)]
    pub estimator: Estimator,
    pub series: Vec<KMuSeries>,
    pub n_runs: usize,
    pub n_skipped: usize,
    pub skipped: Vec<String>,
}

/// Ordering of field values: numbers numerically, then everything else by its JSON text.
fn value_order(a: &Value, b: &Value) -> std::cmp::Ordering {
    match (a.as_f64(), b.as_f64()) {
        (Some(x), Some(y)) => x.total_cmp(&y),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => a.to_string().cmp(&b.to_string()),
    }
}

/// A value as a table cell: strings without quotes.
fn cell(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A series' shared parameters and its runs by field value (grouping in progress).
type SeriesRuns<'a> = (BTreeMap<String, Value>, Vec<(Value, Vec<&'a RunSummary>)>);

struct Group<'a> {
    params: BTreeMap<String, Value>,
    /// (field value, runs), sorted by value.
    rows: Vec<(Value, Vec<&'a RunSummary>)>,
    label: String,
}

/// Groups runs into series (all params but `field` and the seed) and rows (`field` value).
fn group<'a>(runs: &'a [RunSummary], field: &str) -> (Vec<Group<'a>>, Vec<String>) {
    let mut skipped = Vec::new();
    let mut series: BTreeMap<String, SeriesRuns> = BTreeMap::new();
    // `a+b` (a joined grid key): the runs where a and b are equal, by that value
    let parts: Vec<&str> = field.split('+').collect();
    for (i, run) in runs.iter().enumerate() {
        let Some(value) = run.params.get(parts[0]) else {
            skipped.push(format!("run {i}: no field `{}`", parts[0]));
            continue;
        };
        if let Some(other) = parts[1..]
            .iter()
            .find(|p| run.params.get(**p) != Some(value))
        {
            skipped.push(format!("run {i}: `{other}` differs from `{}`", parts[0]));
            continue;
        }
        if let Some(fit) = &run.fit {
            if fit.model != FitModel::Linear {
                skipped.push(format!(
                    "run {i}: fitted with the {} model (tables use linear fits)",
                    fit.model
                ));
                continue;
            }
        }
        let params: BTreeMap<String, Value> = run
            .params
            .iter()
            .filter(|(k, _)| !parts.contains(&k.as_str()) && k.as_str() != SEED_FIELD)
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let key = serde_json::to_string(&params).unwrap_or_default();
        let entry = series.entry(key).or_insert_with(|| (params, Vec::new()));
        match entry.1.iter_mut().find(|(v, _)| v == value) {
            Some((_, list)) => list.push(run),
            None => entry.1.push((value.clone(), vec![run])),
        }
    }
    let mut groups: Vec<Group> = series
        .into_values()
        .map(|(params, mut rows)| {
            rows.sort_by(|a, b| value_order(&a.0, &b.0));
            Group {
                params,
                rows,
                label: String::new(),
            }
        })
        .collect();
    // Label each series by the parameters that vary between series.
    let keys: std::collections::BTreeSet<&String> =
        groups.iter().flat_map(|g| g.params.keys()).collect();
    let varying: Vec<String> = keys
        .into_iter()
        .filter(|k| {
            let first = groups.first().and_then(|g| g.params.get(*k));
            groups.iter().any(|g| g.params.get(*k) != first)
        })
        .cloned()
        .collect();
    for g in groups.iter_mut() {
        g.label = if varying.is_empty() {
            "all".to_string()
        } else {
            varying
                .iter()
                .map(|k| format!("{k}={}", g.params.get(k).map_or("-".into(), cell)))
                .collect::<Vec<_>>()
                .join(", ")
        };
    }
    (groups, skipped)
}

/// K and h0 against any swept field (R̃, ρ, shape, …), per series, by the primary estimator.
pub fn field_table(runs: &[RunSummary], field: &str) -> FieldTable {
    field_table_by(runs, field, Estimator::Deep)
}

/// [`field_table`] by the given estimator.
pub fn field_table_by(runs: &[RunSummary], field: &str, estimator: Estimator) -> FieldTable {
    let (groups, skipped) = group(runs, field);
    FieldTable {
        field: field.to_string(),
        estimator,
        series: groups
            .into_iter()
            .map(|g| FieldSeries {
                label: g.label,
                params: g.params,
                rows: g
                    .rows
                    .into_iter()
                    .map(|(value, runs)| FieldRow {
                        value,
                        stats: GroupStats::of(&runs, estimator),
                    })
                    .collect(),
            })
            .collect(),
        n_runs: runs.len(),
        n_skipped: skipped.len(),
        skipped,
    }
}

/// The K(μ) table: `field_table` over `material.friction_pp` plus Eq. 10 per branch and
/// basis, by the primary estimator. Rows whose μ is not a number are skipped.
pub fn k_mu_table(runs: &[RunSummary]) -> KMuTable {
    k_mu_table_by(runs, Estimator::Deep)
}

/// [`k_mu_table`] by the given estimator.
pub fn k_mu_table_by(runs: &[RunSummary], estimator: Estimator) -> KMuTable {
    let (groups, mut skipped) = group(runs, FRICTION_FIELD);
    let mut series = Vec::new();
    for g in groups {
        let mut points: BTreeMap<(u8, u8), Vec<(f64, f64)>> = BTreeMap::new();
        let mut rows = Vec::new();
        for (value, group_runs) in &g.rows {
            let Some(mu) = value.as_f64() else {
                skipped.push(format!(
                    "{} runs: `{FRICTION_FIELD}` = {value} is not a number",
                    group_runs.len()
                ));
                continue;
            };
            let branch = Branch::of(mu) as u8;
            for fit in group_runs.iter().filter_map(|r| r.estimate(estimator)) {
                points
                    .entry((Basis::Material as u8, branch))
                    .or_default()
                    .push((mu, fit.k));
                if let Some(kb) = fit.k_bulk {
                    points
                        .entry((Basis::Bulk as u8, branch))
                        .or_default()
                        .push((mu, kb));
                }
            }
            rows.push((mu, GroupStats::of(group_runs, estimator)));
        }
        let mut eq10 = Vec::new();
        let mut breaks = Vec::new();
        for basis in [Basis::Material, Basis::Bulk] {
            for branch in [Branch::Low, Branch::High] {
                let pts = points
                    .get(&(basis as u8, branch as u8))
                    .map_or(&[][..], Vec::as_slice);
                eq10.push(fit_eq10(basis, branch, pts));
            }
            // both branches' runs: the break is where they meet
            let all: Vec<(f64, f64)> = [Branch::Low, Branch::High]
                .iter()
                .filter_map(|b| points.get(&(basis as u8, *b as u8)))
                .flatten()
                .copied()
                .collect();
            let fit = crate::analysis::refine::fit_break(&all);
            breaks.push(BreakRow {
                basis,
                reason: fit.as_ref().err().map(|e| e.to_string()),
                fit: fit.ok(),
            });
        }
        let fit_at = |basis: Basis, mu: f64| {
            eq10.iter()
                .find(|f| f.basis == basis && f.branch == Branch::of(mu))
                .and_then(|f| f.k_lg(mu))
        };
        let rows = rows
            .into_iter()
            .map(|(mu, stats)| KMuRow {
                mu,
                stats,
                k_lg_paper: paper_k_lg(mu),
                k_lg_fit: fit_at(Basis::Material, mu),
                k_lg_bulk_fit: fit_at(Basis::Bulk, mu),
            })
            .collect();
        series.push(KMuSeries {
            label: g.label,
            params: g.params,
            rows,
            eq10,
            breaks,
        });
    }
    KMuTable {
        estimator,
        series,
        n_runs: runs.len(),
        n_skipped: skipped.len(),
        skipped,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::fit::tests::Synthetic;
    use crate::analysis::fit::{fit_curve, FitOptions};
    use crate::analysis::normalise::Normalisation;

    const PHI: f64 = 0.6;

    /// A run of the friction sweep whose bulk-basis slope follows the paper's Eq. 10 exactly
    /// (k_bulk = a + b μ, so the material k = φ (a + b μ)), fitted from a synthetic curve.
    fn eq10_run(mu: f64, seed: u64, sigma: f64, radius: f64) -> RunSummary {
        let spec = RunSpec::from_toml(&format!(
            "[bed]\nseed = {seed}\n[material]\nfriction_pp = {mu}\n[intruder]\nradius = {radius}\n"
        ))
        .unwrap();
        let norm = Normalisation::from_spec(&spec, Some(PHI)).unwrap();
        // the break above the deep window (x ≥ max(0.15, d/R̃)): both estimators see k
        let syn = Synthetic {
            x0: 0.1,
            k1: 2.0,
            k: PHI * paper_k(mu),
            f_start: 0.3,
            sigma,
            ar1: 0.0,
            seed: seed * 1000 + (mu * 100.0) as u64,
        };
        let fit = fit_curve(&syn.curve(&norm), &norm, &FitOptions::default()).unwrap();
        RunSummary::from_spec(&spec, Some(fit)).unwrap()
    }

    const MUS: [f64; 9] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];

    #[test]
    fn eq10_is_fitted_on_replicate_means_and_withholds_r2_with_two_mu_values() {
        // μ 0.1 and 0.2 with three noisy seeds each: two means, one line through both
        let runs: Vec<RunSummary> = [0.1, 0.2]
            .iter()
            .flat_map(|&mu| (1..=3).map(move |seed| eq10_run(mu, seed, 0.02, 0.02)))
            .collect();
        let t = k_mu_table(&runs);
        let low = &t.series[0].eq10[0];
        assert_eq!((low.n_runs, low.n_mu), (6, 2), "{low:?}");
        let (a, b) = (low.a.unwrap(), low.b.unwrap());
        // the line passes through both replicate means
        for row in &t.series[0].rows {
            let mean = row.stats.k.mean.unwrap();
            assert!((a + b * row.mu - mean).abs() < 1e-9 * mean.abs(), "{row:?}");
            assert_eq!(row.stats.k.count, 3);
            assert!(row.stats.k.ci95.is_some(), "three seeds give an interval");
        }
        assert_eq!((low.r2, low.a_stderr, low.b_stderr), (None, None, None));
        assert!(
            low.reason.as_deref().unwrap().contains("withheld"),
            "{low:?}"
        );
        assert!(
            t.to_markdown().contains("withheld"),
            "the reason is in the table"
        );
    }

    #[test]
    fn paper_eq10_is_recovered_on_the_bulk_basis() {
        let runs: Vec<RunSummary> = MUS
            .iter()
            .flat_map(|&mu| [1, 2].map(|seed| eq10_run(mu, seed, 0.0, 0.02)))
            .collect();
        let table = k_mu_table(&runs);
        assert_eq!(table.series.len(), 1, "seed and μ must not split series");
        assert_eq!(table.n_skipped, 0);
        let s = &table.series[0];
        assert_eq!(s.label, "all");
        assert_eq!(s.rows.len(), 9);
        for branch in [Branch::Low, Branch::High] {
            let (a, b) = branch.paper();
            let bulk = s.eq10_fit(Basis::Bulk, branch).unwrap();
            assert!((bulk.a.unwrap() - a).abs() < 1e-5, "{bulk:?}");
            assert!((bulk.b.unwrap() - b).abs() < 1e-5, "{bulk:?}");
            assert!(bulk.a_stderr.unwrap() < 1e-5);
            let material = s.eq10_fit(Basis::Material, branch).unwrap();
            assert!((material.a.unwrap() - PHI * a).abs() < 1e-5);
            assert!((material.b.unwrap() - PHI * b).abs() < 1e-5);
        }
        let row = &s.rows[2];
        assert!((row.mu - 0.3).abs() < 1e-15);
        assert_eq!(row.stats.n_fitted, 2);
        assert_eq!(row.stats.seeds, vec![1, 2]);
        assert!((row.stats.k_lg_bulk.mean.unwrap() - paper_k_lg(0.3)).abs() < 1e-6);
        assert!((row.k_lg_bulk_fit.unwrap() - paper_k_lg(0.3)).abs() < 1e-6);
        assert!((row.stats.k_lg.mean.unwrap() - (paper_k_lg(0.3) + PHI.log10())).abs() < 1e-6);
        // the break, from the runs alone: the paper's branches would meet at 19 / 37.8 =
        // 0.5026, but its k jumps by 0.1 at μ = 0.5 (the point at 0.5 is on the upper line), so
        // the continuous two-line fit puts it at 0.501, inside a narrow interval
        let bulk = s.breaks.iter().find(|b| b.basis == Basis::Bulk).unwrap();
        let fit = bulk.fit.unwrap();
        assert!((fit.at - 0.5013).abs() < 1e-3, "{bulk:?}");
        assert!(
            fit.lo.unwrap() >= 0.499 && fit.hi.unwrap() <= 0.504,
            "{bulk:?}"
        );
        assert_eq!((fit.n_runs, fit.n_values), (18, 9));
        let md = table.to_markdown();
        assert!(md.contains("μ_c = 0.501 [0.500, 0.502]"), "{md}");
        assert!(table.to_html().contains("μ_c = 0.501"));
        // The paper's own check value: K(μ = 0.23) = 1.139 (Eq. 10 gives lg 12.73 = 1.105;
        // the paper's 1.139 is its measured point, 0.034 off its own fit).
        assert!((paper_k_lg(0.23) - 1.105).abs() < 0.001);
    }

    #[test]
    fn noisy_seeds_give_a_spread_and_eq10_within_its_errors() {
        // σ = 0.3 in F*: per-run se(k) ≈ 0.06 against k_bulk ≈ 7–25, so a and b come back
        // to within a few tenths; the check is 4 standard errors of the fit.
        let runs: Vec<RunSummary> = MUS
            .iter()
            .flat_map(|&mu| [1, 2, 3].map(|seed| eq10_run(mu, seed, 0.3, 0.02)))
            .collect();
        let table = k_mu_table(&runs);
        let s = &table.series[0];
        for branch in [Branch::Low, Branch::High] {
            let (a, b) = branch.paper();
            let f = s.eq10_fit(Basis::Bulk, branch).unwrap();
            assert!(
                (f.a.unwrap() - a).abs() < 4.0 * f.a_stderr.unwrap() + 1e-3,
                "{f:?}"
            );
            assert!(
                (f.b.unwrap() - b).abs() < 4.0 * f.b_stderr.unwrap() + 1e-3,
                "{f:?}"
            );
        }
        let row = &s.rows[0];
        assert_eq!(row.stats.k.count, 3);
        assert!(row.stats.k.std.unwrap() > 0.0);
    }

    /// A square box of varying size (`bed.width+bed.length`, a joined grid key): one series,
    /// one row per size; a run whose sides differ is skipped with the reason.
    #[test]
    fn walled_beds_are_named_walls_in_tables() {
        let spec = RunSpec::from_toml(include_str!("../../../jobs/tiny.toml")).unwrap();
        let s = RunSummary::from_spec(&spec, None).unwrap();
        assert_eq!(s.params["bed.lateral"], Value::String("walls".into()));
    }

    #[test]
    fn a_joined_field_groups_square_boxes_by_their_side() {
        let run = |side: f64, length: f64, seed: u64| {
            let mut r = eq10_run(0.3, seed, 0.0, 0.01);
            r.params.insert("bed.width".into(), serde_json::json!(side));
            r.params
                .insert("bed.length".into(), serde_json::json!(length));
            r
        };
        let runs = vec![
            run(0.06, 0.06, 1),
            run(0.06, 0.06, 2),
            run(0.08, 0.08, 1),
            run(0.08, 0.1, 1),
        ];
        let t = field_table(&runs, "bed.width+bed.length");
        assert_eq!(t.series.len(), 1, "{t:?}");
        let rows = &t.series[0].rows;
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].value, serde_json::json!(0.06));
        assert_eq!(rows[0].stats.n_runs, 2);
        assert_eq!(t.n_skipped, 1);
        assert!(
            t.skipped[0].contains("`bed.length` differs"),
            "{:?}",
            t.skipped
        );
        assert!(t
            .to_csv()
            .unwrap()
            .starts_with("series,bed.width+bed.length [m]"));
    }

    #[test]
    fn other_fields_split_series_and_field_tables_group_by_value() {
        let mut runs = Vec::new();
        for radius in [0.01, 0.02] {
            for mu in [0.2, 0.3, 0.6, 0.7] {
                runs.push(eq10_run(mu, 1, 0.0, radius));
            }
        }
        let table = k_mu_table(&runs);
        assert_eq!(table.series.len(), 2);
        assert_eq!(table.series[0].label, "intruder.radius=0.01");
        // K does not depend on R̃: each series recovers the same Eq. 10.
        for s in &table.series {
            let f = s.eq10_fit(Basis::Bulk, Branch::Low).unwrap();
            assert!((f.b.unwrap() - 41.0).abs() < 1e-5);
            assert!(
                f.reason.is_some(),
                "2 runs: no standard errors, and it says so"
            );
        }
        // The generic form: K against R̃ at fixed μ.
        let by_radius = field_table(&runs, "intruder.radius");
        assert_eq!(by_radius.series.len(), 4, "one series per μ");
        let s = by_radius
            .series
            .iter()
            .find(|s| s.label == "material.friction_pp=0.3")
            .unwrap();
        assert_eq!(s.rows.len(), 2);
        assert_eq!(s.rows[0].value, serde_json::json!(0.01));
        for row in &s.rows {
            assert!((row.stats.k_lg_bulk.mean.unwrap() - paper_k_lg(0.3)).abs() < 1e-6);
        }
        let csv = by_radius.to_csv().unwrap();
        assert!(
            csv.starts_with("series,intruder.radius [m],k_mean [1]"),
            "{csv}"
        );
        assert_eq!(csv.lines().count(), 1 + 8);
        let md = by_radius.to_markdown();
        assert!(md.contains("## Series: material.friction_pp=0.3"));
        let json: Value = serde_json::from_str(&by_radius.to_json().unwrap()).unwrap();
        assert_eq!(json["field"], "intruder.radius");
    }

    #[test]
    fn rows_short_of_their_target_say_how_many_seeds_their_scatter_asks_for() {
        use crate::analysis::replicates::{seeds_wanted, Rule, Step};
        // three noisy seeds at two μ (K scatters by 0.06%): K within ±0.02% is missed, within
        // ±50% met
        let runs: Vec<RunSummary> = [0.2, 0.8]
            .iter()
            .flat_map(|&mu| (1..=3).map(move |seed| eq10_run(mu, seed, 0.05, 0.02)))
            .collect();
        let rule = |rel_ci| Rule {
            rel_ci,
            min: 3,
            max: 12,
            step: Step::One,
        };
        let mut t = k_mu_table(&runs);
        t.mark_targets(|g| &g.k_lg, &rule(0.0002));
        for row in &t.series[0].rows {
            assert_eq!(row.stats.target_met, Some(false), "{row:?}");
            let wanted = row.stats.seeds_wanted.expect("a scatter of three");
            assert_eq!(Some(wanted), seeds_wanted(&row.stats.k_lg, &rule(0.0002)));
            assert!(wanted > 3, "{row:?}");
        }
        let md = t.to_markdown();
        let wanted = t.series[0].rows[0].stats.seeds_wanted.unwrap();
        assert!(
            md.contains(&format!(
                "target not met with 3 seeds (its present scatter asks for {wanted})"
            )),
            "{md}"
        );
        let json: Value = serde_json::from_str(&t.to_json().unwrap()).unwrap();
        assert_eq!(json["series"][0]["rows"][0]["seeds_wanted"], wanted);
        // met: nothing wanted
        t.mark_targets(|g| &g.k_lg, &rule(0.5));
        let row = &t.series[0].rows[0].stats;
        assert_eq!((row.target_met, row.seeds_wanted), (Some(true), None));
    }

    #[test]
    fn renderers_label_bases_and_units() {
        let runs: Vec<RunSummary> = MUS.iter().map(|&mu| eq10_run(mu, 1, 0.0, 0.02)).collect();
        let table = k_mu_table(&runs);
        let md = table.to_markdown();
        assert!(md.contains("bulk (ρ_bulk = φρ)") && md.contains("material (ρ)"));
        assert!(md.contains("| 41 |") && md.contains("| 22.3 |"));
        let csv = table.to_csv().unwrap();
        let header = csv.lines().next().unwrap();
        assert!(header.starts_with("series,mu_pp [1],k_mean [1]"));
        assert!(header.ends_with("K_paper [1],K_fit_material [1],K_fit_bulk [1],estimator"));
        assert_eq!(csv.lines().count(), 10);
        let eq = table.eq10_csv().unwrap();
        assert_eq!(eq.lines().count(), 5);
        assert!(eq.contains("bulk (ρ_bulk = φρ),μ < 0.5"));
        let json: Value = serde_json::from_str(&table.to_json().unwrap()).unwrap();
        assert_eq!(json["series"][0]["eq10"][2]["basis"], "bulk");
        assert_eq!(json["series"][0]["rows"][0]["k_lg"]["count"], 1);
        let back: KMuTable = serde_json::from_value(json).unwrap();
        assert_eq!(back.series[0].rows.len(), table.series[0].rows.len());
    }

    #[test]
    fn every_format_renders_through_one_renderer_and_csv_quotes_what_needs_it() {
        let mut runs: Vec<RunSummary> = MUS.iter().map(|&mu| eq10_run(mu, 1, 0.0, 0.02)).collect();
        // two series, one named by a value with a comma and quotes
        for (i, r) in runs.iter_mut().enumerate() {
            let shape = if i % 2 == 0 { "a, \"b\"" } else { "c" };
            r.params
                .insert("intruder.shape".into(), Value::String(shape.into()));
        }
        let table = k_mu_table(&runs);
        assert_eq!(table.render(Format::Md).unwrap(), table.to_markdown());
        assert_eq!(table.render(Format::Csv).unwrap(), table.to_csv().unwrap());
        assert_eq!(
            table.render(Format::Json).unwrap(),
            table.to_json().unwrap()
        );
        let csv = table.to_csv().unwrap();
        // the series label holds a comma and quotes: one quoted field, quotes doubled
        assert!(
            csv.lines()
                .any(|l| l.starts_with("\"intruder.shape=a, \"\"b\"\"\",")),
            "{csv}"
        );
        let html = table.to_html();
        assert_eq!(html.matches("<table>").count(), 4, "two per series: {html}");
        assert!(html.contains("a, &quot;b&quot;"), "{html}");
        assert!(!html.contains("| "), "markdown left in the HTML: {html}");
    }

    #[test]
    fn failed_fits_missing_fields_and_other_models_are_counted_not_fatal() {
        let mut runs: Vec<RunSummary> = [0.1, 0.2]
            .iter()
            .map(|&mu| eq10_run(mu, 1, 0.0, 0.02))
            .collect();
        let mut failed = runs[0].clone();
        failed.fit = None;
        failed
            .params
            .insert(SEED_FIELD.into(), serde_json::json!(9));
        runs.push(failed);
        let mut semilog = runs[1].clone();
        if let Some(f) = semilog.fit.as_mut() {
            f.model = FitModel::Semilog;
        }
        runs.push(semilog);
        let mut no_mu = runs[1].clone();
        no_mu.params.remove(FRICTION_FIELD);
        runs.push(no_mu);
        let table = k_mu_table(&runs);
        assert_eq!(table.n_runs, 5);
        assert_eq!(table.n_skipped, 2, "{:?}", table.skipped);
        let row = &table.series[0].rows[0];
        assert_eq!((row.stats.n_runs, row.stats.n_fitted), (2, 1));
        // Nothing at all: an empty table, no panic.
        let empty = k_mu_table(&[]);
        assert!(empty.series.is_empty());
        assert!(empty.to_markdown().contains("0 runs"));
        // One μ only: Eq. 10 says why it has no numbers.
        let one = k_mu_table(&runs[..1]);
        let f = one.series[0]
            .eq10_fit(Basis::Material, Branch::Low)
            .unwrap();
        assert!(f.a.is_none() && f.reason.is_some());
    }

    #[test]
    fn params_flatten_to_dotted_fields() {
        let spec = RunSpec::from_toml("[material]\nfriction_pp = 0.3\n").unwrap();
        let r = RunSummary::from_spec(&spec, None).unwrap();
        assert_eq!(r.friction_pp(), Some(0.3));
        assert_eq!(r.seed(), Some(1));
        assert_eq!(r.params["intruder.shape"], "cylinder");
        assert!(r.params.contains_key("solver.sample_travel"));
    }
}
