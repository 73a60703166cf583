//! The tables' renderers: markdown (mean ± sample standard deviation), CSV (one line per
//! row, units in the headers, written by the `csv` crate) and JSON. One renderer per format,
//! for the CLI, the API and the report alike.

use super::{cell, BreakRow, FieldTable, GroupStats, KMuTable};
use crate::analysis::primary::Estimator;
use crate::analysis::stats::Summary;
use crate::analysis::AnalysisError;
use serde::Serialize;
use std::fmt::Write as _;

/// A table's format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Markdown, for reading.
    Md,
    /// CSV with units in the headers, for spreadsheets and scripts.
    Csv,
    /// JSON: the table's structure, every number at full precision.
    Json,
}

/// Unit of a run-spec field, for CSV headers ("1" for dimensionless, "" for text/ids).
pub fn field_unit(field: &str) -> &'static str {
    // a joined key (`bed.width+bed.length`) has the unit of its first path
    match field.split('+').next().unwrap_or(field) {
        "bed.width" | "bed.length" | "bed.height" | "bed.d_min" | "bed.d_max" => "m",
        "intruder.radius" | "intruder.height" | "solver.sample_travel" | "solver.skin" => "m",
        "intruder.velocity" => "m/s",
        "material.density" => "kg/m^3",
        "material.youngs_modulus" => "Pa",
        "material.poisson_ratio"
        | "material.restitution"
        | "material.friction_pp"
        | "material.friction_pw"
        | "intruder.friction"
        | "intruder.aspect"
        | "solver.time_step_factor" => "1",
        _ => "",
    }
}

fn header_with_unit(name: &str, unit: &str) -> String {
    if unit.is_empty() {
        name.to_string()
    } else {
        format!("{name} [{unit}]")
    }
}

fn num(x: Option<f64>) -> String {
    x.map_or_else(String::new, |v| format!("{v}"))
}

fn pm(s: &Summary, digits: usize) -> String {
    match (s.mean, s.std) {
        (Some(m), Some(sd)) => format!("{m:.digits$} ± {sd:.digits$}"),
        (Some(m), None) => format!("{m:.digits$}"),
        _ => "—".to_string(),
    }
}

fn pm_opt(x: Option<f64>, se: Option<f64>, digits: usize) -> String {
    match (x, se) {
        (Some(v), Some(e)) => format!("{v:.digits$} ± {e:.digits$}"),
        (Some(v), None) => format!("{v:.digits$}"),
        _ => "—".to_string(),
    }
}

/// Text for HTML: `& < > "` escaped.
pub fn html_escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A CSV text built row by row through the `csv` crate (quotes where a field needs them,
/// `\n` line ends).
struct CsvText(csv::Writer<Vec<u8>>);

impl CsvText {
    fn new() -> Self {
        CsvText(
            csv::WriterBuilder::new()
                .terminator(csv::Terminator::Any(b'\n'))
                .from_writer(Vec::new()),
        )
    }

    fn row(&mut self, fields: &[String]) -> Result<(), AnalysisError> {
        self.0
            .write_record(fields)
            .map_err(|e| AnalysisError::Serialise(e.to_string()))
    }

    fn finish(self) -> Result<String, AnalysisError> {
        let bytes = self
            .0
            .into_inner()
            .map_err(|e| AnalysisError::Serialise(e.to_string()))?;
        String::from_utf8(bytes).map_err(|e| AnalysisError::Serialise(e.to_string()))
    }
}

const STATS_CSV_HEADERS: [&str; 21] = [
    "k_mean [1]",
    "k_std [1]",
    "k_ci95 [1]",
    "k_bulk_mean [1]",
    "k_bulk_std [1]",
    "k_bulk_ci95 [1]",
    "K_mean [1]",
    "K_std [1]",
    "K_ci95 [1]",
    "K_bulk_mean [1]",
    "K_bulk_std [1]",
    "K_bulk_ci95 [1]",
    "h0_over_r_mean [1]",
    "h0_over_r_std [1]",
    "h0_over_r_ci95 [1]",
    "h0_over_d_mean [1]",
    "h0_over_d_std [1]",
    "h0_over_d_ci95 [1]",
    "n_runs",
    "n_fitted",
    "n_h0_at_bound",
];

fn stats_csv(s: &GroupStats) -> Vec<String> {
    let mut v = Vec::new();
    for summary in [
        &s.k,
        &s.k_bulk,
        &s.k_lg,
        &s.k_lg_bulk,
        &s.h0_over_r,
        &s.h0_over_d,
    ] {
        v.push(num(summary.mean));
        v.push(num(summary.std));
        v.push(num(summary.ci95));
    }
    v.push(s.n_runs.to_string());
    v.push(s.n_fitted.to_string());
    v.push(s.n_h0_at_bound.to_string());
    v
}

const STATS_MD_HEADER: &str = "| runs | fitted | h0 at bound | k | k 95% CI | k_bulk | K = lg k | K 95% CI | K_bulk | h0/R̃ | h0/d |";

/// What a row says beside its numbers: the runs it leaves out of a mean, each with its
/// reason, and whether its target was met.
fn row_notes(row: &str, stats: &GroupStats) -> Vec<String> {
    let mut out: Vec<String> = stats
        .left_out
        .iter()
        .map(|reason| format!("{row}: left out: {reason}"))
        .collect();
    match stats.target_met {
        Some(true) => out.push(format!("{row}: target met with {} seeds", stats.n_runs)),
        Some(false) => out.push(match stats.seeds_wanted {
            Some(n) => format!(
                "{row}: target not met with {} seeds (its present scatter asks for {}{n})",
                stats.n_runs,
                if n >= crate::analysis::replicates::SEEDS_WANTED_CAP {
                    "≥ "
                } else {
                    ""
                }
            ),
            None => format!("{row}: target not met with {} seeds", stats.n_runs),
        }),
        None => {}
    }
    out
}

/// [`row_notes`] as markdown list items.
fn left_out_md(s: &mut String, row: &str, stats: &GroupStats) {
    for note in row_notes(row, stats) {
        let _ = writeln!(s, "- {note}");
    }
}

/// The half-width of a summary's 95% interval of the mean, as `± h`.
fn ci(s: &Summary, digits: usize) -> String {
    s.ci95
        .map_or("—".to_string(), |h| format!("± {h:.digits$}"))
}

fn stats_md(s: &GroupStats) -> String {
    format!(
        "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
        s.n_runs,
        s.n_fitted,
        s.n_h0_at_bound,
        pm(&s.k, 2),
        ci(&s.k, 2),
        pm(&s.k_bulk, 2),
        pm(&s.k_lg, 3),
        ci(&s.k_lg, 3),
        pm(&s.k_lg_bulk, 3),
        pm(&s.h0_over_r, 3),
        pm(&s.h0_over_d, 2),
    )
}

/// A table in every format: each table writes its markdown and its CSV, JSON comes from its
/// structure, and [`Table::render`] picks by [`Format`] for the CLI, the API and the report.
pub trait Table: Serialize {
    /// A markdown report (mean ± sample standard deviation).
    fn to_markdown(&self) -> String;

    /// CSV, one line per row, units in the headers.
    fn to_csv(&self) -> Result<String, AnalysisError>;

    /// Pretty JSON of the whole table, every number at full precision.
    fn to_json(&self) -> Result<String, AnalysisError> {
        serde_json::to_string_pretty(self).map_err(|e| AnalysisError::Serialise(e.to_string()))
    }

    /// The table in `format`.
    fn render(&self, format: Format) -> Result<String, AnalysisError> {
        match format {
            Format::Md => Ok(self.to_markdown()),
            Format::Csv => self.to_csv(),
            Format::Json => self.to_json(),
        }
    }
}

impl Table for FieldTable {
    /// A markdown report: one table per series, mean ± sample std.
    fn to_markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# K and h0 against `{}`\n", self.field);
        let _ = writeln!(
            s,
            "{} runs, {} skipped. Values are mean ± sample standard deviation over seeds; \
             k, K on the material basis (ρ), k_bulk, K_bulk on the bulk basis (φρ).\n",
            self.n_runs, self.n_skipped
        );
        let _ = writeln!(s, "{}\n", estimator_line(self.estimator));
        for series in &self.series {
            let _ = writeln!(s, "## Series: {}\n", series.label);
            let _ = writeln!(s, "| {} {STATS_MD_HEADER}", self.field);
            let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|");
            for row in &series.rows {
                let _ = writeln!(s, "| {} {}", cell(&row.value), stats_md(&row.stats));
            }
            for row in &series.rows {
                left_out_md(&mut s, &cell(&row.value), &row.stats);
            }
            s.push('\n');
        }
        for reason in &self.skipped {
            let _ = writeln!(s, "- skipped: {reason}");
        }
        s
    }

    /// CSV, one line per (series, value); units in the headers.
    fn to_csv(&self) -> Result<String, AnalysisError> {
        let mut header = vec![
            "series".to_string(),
            header_with_unit(&self.field, field_unit(&self.field)),
        ];
        header.extend(STATS_CSV_HEADERS.iter().map(|h| h.to_string()));
        header.push("estimator".to_string());
        let mut out = CsvText::new();
        out.row(&header)?;
        for series in &self.series {
            for row in &series.rows {
                let mut fields = vec![series.label.clone(), cell(&row.value)];
                fields.extend(stats_csv(&row.stats));
                fields.push(self.estimator.to_string());
                out.row(&fields)?;
            }
        }
        out.finish()
    }
}

/// The line a table opens with: which estimator its k and h0 are, and the reading of K.
pub fn estimator_line(estimator: Estimator) -> String {
    format!(
        "Estimator `{estimator}`: {}. K = lg k (this project's reading of Eq. 8; Eq. 8 read \
         literally, lg F* linear in x, gives the fit's `h0_log.k_semilog`).",
        estimator.describe()
    )
}

/// What the break lines of a K(μ) table say.
const BREAK_INTRO: &str = "Break of k(μ): two lines of k against μ meeting at μ_c, fitted \
    over every run, with the profile-likelihood 95% interval of μ_c (the paper fixes it at \
    0.5; its two branches meet at 0.503):";

/// One basis' break: "μ_c = 0.503 [0.46, 0.55]; dk/dμ 41.0 below, 3.2 above; 18 runs at 6 μ",
/// an open end of the interval shown as "≤ 0.2" or "≥ 0.8".
fn break_text(b: &BreakRow) -> String {
    let Some(f) = &b.fit else {
        return format!("not fitted: {}", b.reason.as_deref().unwrap_or("no runs"));
    };
    let interval = match (f.lo, f.hi) {
        (Some(lo), Some(hi)) => format!(
            " [{}{lo:.3}, {}{hi:.3}]",
            if f.lo_open { "≤ " } else { "" },
            if f.hi_open { "≥ " } else { "" }
        ),
        _ => " (no interval: the two lines fit the runs exactly)".to_string(),
    };
    format!(
        "μ_c = {:.3}{interval}; dk/dμ {:.1} below, {:.1} above; {} runs at {} μ",
        f.at, f.slope_below, f.slope_above, f.n_runs, f.n_values
    )
}

impl Table for KMuTable {
    /// A markdown report: per series the K(μ) rows and the Eq. 10 fits beside the paper's.
    fn to_markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# K(μ) table\n");
        let _ = writeln!(
            s,
            "{} runs, {} skipped. Values are mean ± sample standard deviation over seeds; \
             k, K on the material basis (ρ), k_bulk, K_bulk on the bulk basis (ρ_bulk = φρ). \
             Paper: Eq. 10, K = lg(a + b μ).\n",
            self.n_runs, self.n_skipped
        );
        let _ = writeln!(s, "{}\n", estimator_line(self.estimator));
        for series in &self.series {
            let _ = writeln!(s, "## Series: {}\n", series.label);
            let _ = writeln!(
                s,
                "| μ_pp {STATS_MD_HEADER} K paper | K fit (material) | K fit (bulk) |"
            );
            let _ = writeln!(
                s,
                "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
            );
            for row in &series.rows {
                let _ = writeln!(
                    s,
                    "| {} {} {:.3} | {} | {} |",
                    row.mu,
                    stats_md(&row.stats),
                    row.k_lg_paper,
                    row.k_lg_fit.map_or("—".into(), |v| format!("{v:.3}")),
                    row.k_lg_bulk_fit.map_or("—".into(), |v| format!("{v:.3}")),
                );
            }
            for row in &series.rows {
                left_out_md(&mut s, &format!("μ = {}", row.mu), &row.stats);
            }
            let _ = writeln!(
                s,
                "\nEq. 10, k = a + b μ by least squares on k (± standard error):\n"
            );
            let _ = writeln!(
                s,
                "| basis | branch | runs | μ values | a | b | R² | paper a | paper b |"
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
            for f in &series.eq10 {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    f.basis.label(),
                    f.range,
                    f.n_runs,
                    f.n_mu,
                    pm_opt(f.a, f.a_stderr, 2),
                    pm_opt(f.b, f.b_stderr, 2),
                    f.r2.map_or("—".into(), |v| format!("{v:.3}")),
                    f.paper_a,
                    f.paper_b,
                );
            }
            for f in series.eq10.iter().filter(|f| f.reason.is_some()) {
                let reason = f.reason.as_deref().unwrap_or_default();
                let _ = writeln!(s, "- {}, {}: {reason}", f.basis.label(), f.range);
            }
            let _ = writeln!(s, "\n{BREAK_INTRO}\n");
            for b in &series.breaks {
                let _ = writeln!(s, "- {}: {}", b.basis.label(), break_text(b));
            }
            s.push('\n');
        }
        for reason in &self.skipped {
            let _ = writeln!(s, "- skipped: {reason}");
        }
        s
    }

    /// CSV of the rows, one line per (series, μ); units in the headers.
    fn to_csv(&self) -> Result<String, AnalysisError> {
        let mut header = vec!["series".to_string(), "mu_pp [1]".to_string()];
        header.extend(STATS_CSV_HEADERS.iter().map(|h| h.to_string()));
        header.extend(
            [
                "K_paper [1]",
                "K_fit_material [1]",
                "K_fit_bulk [1]",
                "estimator",
            ]
            .iter()
            .map(|h| h.to_string()),
        );
        let mut out = CsvText::new();
        out.row(&header)?;
        for series in &self.series {
            for row in &series.rows {
                let mut fields = vec![series.label.clone(), format!("{}", row.mu)];
                fields.extend(stats_csv(&row.stats));
                fields.push(format!("{}", row.k_lg_paper));
                fields.push(num(row.k_lg_fit));
                fields.push(num(row.k_lg_bulk_fit));
                fields.push(self.estimator.to_string());
                out.row(&fields)?;
            }
        }
        out.finish()
    }
}

impl KMuTable {
    /// HTML tables (for the sweep report): per series the K(μ) rows and the Eq. 10 fits
    /// beside the paper's, the same cells as [`KMuTable::to_markdown`].
    pub fn to_html(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "<p>{} runs, {} skipped. Values are mean ± sample standard deviation over seeds; \
             k, K on the material basis (ρ), k_bulk, K_bulk on the bulk basis (ρ_bulk = φρ). \
             Paper: Eq. 10, K = lg(a + b μ).</p>",
            self.n_runs, self.n_skipped
        );
        let _ = writeln!(s, "<p>{}</p>", html_escape(&estimator_line(self.estimator)));
        let head = |cells: &[&str]| {
            let th: String = cells
                .iter()
                .map(|c| format!("<th>{}</th>", html_escape(c)))
                .collect();
            format!("<tr>{th}</tr>")
        };
        let row = |cells: &[String]| {
            let td: String = cells
                .iter()
                .map(|c| format!("<td>{}</td>", html_escape(c)))
                .collect();
            format!("<tr>{td}</tr>")
        };
        for series in &self.series {
            let _ = writeln!(
                s,
                "<h3>Series: {}</h3>\n<table>",
                html_escape(&series.label)
            );
            let _ = writeln!(
                s,
                "{}",
                head(&[
                    "μ_pp",
                    "runs",
                    "fitted",
                    "h0 at bound",
                    "k",
                    "k 95% CI",
                    "k_bulk",
                    "K = lg k",
                    "K 95% CI",
                    "K_bulk",
                    "h0/R̃",
                    "h0/d",
                    "K paper",
                    "K fit (material)",
                    "K fit (bulk)",
                ])
            );
            for r in &series.rows {
                let st = &r.stats;
                let _ = writeln!(
                    s,
                    "{}",
                    row(&[
                        format!("{}", r.mu),
                        st.n_runs.to_string(),
                        st.n_fitted.to_string(),
                        st.n_h0_at_bound.to_string(),
                        pm(&st.k, 2),
                        ci(&st.k, 2),
                        pm(&st.k_bulk, 2),
                        pm(&st.k_lg, 3),
                        ci(&st.k_lg, 3),
                        pm(&st.k_lg_bulk, 3),
                        pm(&st.h0_over_r, 3),
                        pm(&st.h0_over_d, 2),
                        format!("{:.3}", r.k_lg_paper),
                        r.k_lg_fit.map_or("—".into(), |v| format!("{v:.3}")),
                        r.k_lg_bulk_fit.map_or("—".into(), |v| format!("{v:.3}")),
                    ])
                );
            }
            let notes: Vec<String> = series
                .rows
                .iter()
                .flat_map(|r| row_notes(&format!("μ = {}", r.mu), &r.stats))
                .collect();
            s.push_str("</table>\n");
            if !notes.is_empty() {
                s.push_str("<ul>\n");
                for note in notes {
                    let _ = writeln!(s, "<li>{}</li>", html_escape(&note));
                }
                s.push_str("</ul>\n");
            }
            let _ =
                writeln!(
                s,
                "<p>Eq. 10, k = a + b μ by least squares on k (± standard error):</p>\n<table>\n{}",
                head(&["basis", "branch", "runs", "μ values", "a", "b", "R²", "paper a", "paper b"])
            );
            for f in &series.eq10 {
                let _ = writeln!(
                    s,
                    "{}",
                    row(&[
                        f.basis.label().to_string(),
                        f.range.clone(),
                        f.n_runs.to_string(),
                        f.n_mu.to_string(),
                        pm_opt(f.a, f.a_stderr, 2),
                        pm_opt(f.b, f.b_stderr, 2),
                        f.r2.map_or("—".into(), |v| format!("{v:.3}")),
                        format!("{}", f.paper_a),
                        format!("{}", f.paper_b),
                    ])
                );
            }
            let _ = writeln!(s, "</table>\n<p>{}</p>\n<ul>", html_escape(BREAK_INTRO));
            for b in &series.breaks {
                let _ = writeln!(
                    s,
                    "<li>{}: {}</li>",
                    html_escape(b.basis.label()),
                    html_escape(&break_text(b))
                );
            }
            s.push_str("</ul>\n");
        }
        if !self.skipped.is_empty() {
            s.push_str("<ul>\n");
            for reason in &self.skipped {
                let _ = writeln!(s, "<li>skipped: {}</li>", html_escape(reason));
            }
            s.push_str("</ul>\n");
        }
        s
    }

    /// CSV of the Eq. 10 fits, one line per (series, basis, branch).
    pub fn eq10_csv(&self) -> Result<String, AnalysisError> {
        let header: Vec<String> = [
            "series",
            "basis",
            "branch",
            "n_runs",
            "n_mu",
            "a [1]",
            "a_stderr [1]",
            "b [1]",
            "b_stderr [1]",
            "r2 [1]",
            "paper_a [1]",
            "paper_b [1]",
        ]
        .iter()
        .map(|h| h.to_string())
        .collect();
        let mut out = CsvText::new();
        out.row(&header)?;
        for series in &self.series {
            for f in &series.eq10 {
                let fields = vec![
                    series.label.clone(),
                    f.basis.label().to_string(),
                    f.range.clone(),
                    f.n_runs.to_string(),
                    f.n_mu.to_string(),
                    num(f.a),
                    num(f.a_stderr),
                    num(f.b),
                    num(f.b_stderr),
                    num(f.r2),
                    format!("{}", f.paper_a),
                    format!("{}", f.paper_b),
                ];
                out.row(&fields)?;
            }
        }
        out.finish()
    }
}
