//! The report of a sweep (`demsweep report --sweep ID --out DIR`, and the demo's last step):
//! the paper's figures for that sweep as SVG and PNG, its K(μ) table, and one
//! self-contained HTML page (the SVGs inline) that opens without a server.
//!
//! Figures: F_bottom (N) against h (mm) per run (paper Figs. 3, 10, 11, 13, 15); the
//! normalised collapse F* = F_bottom/(ρ g S R̃) against x = h/R̃ (Eq. 8); the lateral forces
//! of the first fitted run on log–log axes (Eqs. 6–7); K against μ with Eq. 10.

use super::plots::{Axes, Figure, KMuFigure, LateralFigure, Series, SeriesFigure};
use super::ReportError;
use crate::analysis::table::render::html_escape;
use crate::analysis::table::Table as _;
use crate::analysis::{k_mu_table, Basis, CurveFit, Normalisation, RunSummary};
use crate::curve::Curve;
use crate::spec::RunSpec;
use std::path::{Path, PathBuf};

/// One finished run of the sweep.
#[derive(Clone, Debug)]
pub struct ReportRun {
    pub id: i64,
    /// The grid point, e.g. `material.friction_pp=0.3 bed.seed=1`.
    pub label: String,
    pub spec: RunSpec,
    pub curve: Curve,
    pub fit: Option<CurveFit>,
    /// The bed's solid fraction φ, for the bulk basis.
    pub solid_fraction: Option<f64>,
}

/// What a report is made of.
#[derive(Clone, Debug)]
pub struct SweepData {
    pub id: i64,
    pub name: String,
    pub runs: Vec<ReportRun>,
    /// The sweep's `[replicates]`: its rows are marked target met or not.
    pub replicates: Option<crate::sweep::Replicates>,
    /// The values its `[refine]` added, in order.
    pub refined: Vec<crate::protocol::RefinedValue>,
}

/// The files a report wrote.
#[derive(Clone, Debug)]
pub struct ReportFiles {
    pub html: PathBuf,
    pub figures: Vec<PathBuf>,
    /// The K(μ) table in markdown (also in the page and in `k_mu.md`).
    pub k_mu_markdown: String,
}

fn io(path: &Path, e: std::io::Error) -> ReportError {
    ReportError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Writes the report of `data` into `out` (created if needed).
pub fn write_sweep_report(out: &Path, data: &SweepData) -> Result<ReportFiles, ReportError> {
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    if data.runs.is_empty() {
        return Err(ReportError::NoData(format!(
            "sweep {} has no finished run",
            data.id
        )));
    }
    let force: Vec<Series> = data
        .runs
        .iter()
        .map(|r| Series {
            label: r.label.clone(),
            points: r
                .curve
                .samples
                .iter()
                .map(|s| (s.depth_m * 1e3, s.f_bottom_n))
                .collect(),
        })
        .collect();
    let mut collapse = Vec::new();
    for r in &data.runs {
        let norm = Normalisation::from_spec(&r.spec, r.solid_fraction)?;
        collapse.push(Series {
            label: r.label.clone(),
            points: r
                .curve
                .samples
                .iter()
                .filter(|s| s.depth_m > 0.0)
                .map(|s| (norm.x(s.depth_m), norm.f_star(s.f_bottom_n)))
                .collect(),
        });
    }
    let force_axes = Axes {
        title: "bottom force against depth",
        x: "h (mm)",
        y: "F_bottom (N)",
    };
    let collapse_axes = Axes {
        title: "normalised: F* = F_bottom/(ρgSR̃) against x = h/R̃",
        x: "x = h/R̃",
        y: "F*",
    };
    let mut figures = Vec::new();
    let mut sections: Vec<(String, String)> = Vec::new();
    let force_figure = SeriesFigure {
        axes: &force_axes,
        series: &force,
    };
    let collapse_figure = SeriesFigure {
        axes: &collapse_axes,
        series: &collapse,
    };
    for ext in ["svg", "png"] {
        let p = out.join(format!("bottom_force.{ext}"));
        force_figure.write(&p)?;
        figures.push(p);
        let p = out.join(format!("collapse.{ext}"));
        collapse_figure.write(&p)?;
        figures.push(p);
    }
    sections.push((force_axes.title.into(), force_figure.svg()?));
    sections.push((collapse_axes.title.into(), collapse_figure.svg()?));

    if let Some(r) = data.runs.iter().find(|r| r.fit.is_some()) {
        if let Some(fit) = &r.fit {
            let lateral = LateralFigure::new(&r.curve, fit);
            if let Ok(svg) = lateral.svg() {
                for ext in ["svg", "png"] {
                    let p = out.join(format!("lateral.{ext}"));
                    lateral.write(&p)?;
                    figures.push(p);
                }
                sections.push((format!("lateral forces of run {} ({})", r.id, r.label), svg));
            }
        }
    }

    let summaries: Vec<RunSummary> = data
        .runs
        .iter()
        .map(|r| RunSummary::from_spec(&r.spec, r.fit.clone()))
        .collect::<Result<_, _>>()?;
    let mut table = k_mu_table(&summaries);
    if let Some(r) = &data.replicates {
        table.mark_targets(|g| r.target.summary(g), &r.rule());
    }
    let k_mu_markdown = table.to_markdown();
    std::fs::write(out.join("k_mu.md"), &k_mu_markdown).map_err(|e| io(out, e))?;
    std::fs::write(out.join("k_mu.csv"), table.to_csv()?).map_err(|e| io(out, e))?;
    for basis in [Basis::Bulk, Basis::Material] {
        let figure = KMuFigure {
            table: &table,
            basis,
        };
        if let Ok(svg) = figure.svg() {
            for ext in ["svg", "png"] {
                let name = match basis {
                    Basis::Bulk => "bulk",
                    Basis::Material => "material",
                };
                let p = out.join(format!("k_mu_{name}.{ext}"));
                figure.write(&p)?;
                figures.push(p);
            }
            sections.push((format!("K against μ, {} basis", basis.label()), svg));
        }
    }

    let mut html = format!(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>demsweep sweep {id}: {name}</title>\n\
         <style>body{{font-family:sans-serif;max-width:960px;margin:2em auto}}pre{{background:#f4f4f4;padding:1em;overflow:auto}}\
         figure{{margin:2em 0}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px}}</style></head><body>\n\
         <h1>Sweep {id}: {name}</h1>\n<p>{n} finished runs. Units: SI (forces in N, depths in m unless the axis says mm).</p>\n",
        id = data.id,
        name = html_escape(&data.name),
        n = data.runs.len()
    );
    html.push_str("<h2>K(μ)</h2>\n");
    if let Some(r) = &data.replicates {
        html.push_str(&format!(
            "<p>Replicates: seeds per point until the 95% interval of the mean of {} is within \
             ±{}% of it, {}–{} seeds.</p>\n",
            r.target.name(),
            r.rel_ci * 100.0,
            r.min,
            r.max
        ));
    }
    if !data.refined.is_empty() {
        let added: Vec<String> = data
            .refined
            .iter()
            .map(|v| format!("{} ({})", v.value, v.reason.as_str()))
            .collect();
        html.push_str(&format!(
            "<p>Values added by refinement, in order: {}.</p>\n",
            html_escape(&added.join(", "))
        ));
    }
    html.push_str(&table.to_html());
    html.push_str("<h2>Runs</h2>\n<p>k: the primary slope (least squares of F* over the deep window); h0/R̃: the break in (x, lg F*) from first contact; the two-segment line's k beside it.</p>\n<table><tr><th>run</th><th>grid point</th><th>h0/R̃</th><th>k</th><th>k 95% CI</th><th>K = lg k</th><th>K (bulk)</th><th>k (two-segment)</th></tr>\n");
    for r in &data.runs {
        let cell = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{x:.3}"));
        let f = r.fit.as_ref();
        let d = f.and_then(|f| f.deep);
        html.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            r.id,
            html_escape(&r.label),
            cell(f.and_then(|f| f.h0_log).filter(|b| !b.at_bound).map(|b| b.h0_over_r)),
            cell(d.map(|d| d.k)),
            d.and_then(|d| d.k_ci)
                .map_or("–".to_string(), |[lo, hi]| format!("[{lo:.2}, {hi:.2}]")),
            cell(d.and_then(|d| d.k_lg)),
            cell(d.and_then(|d| d.k_lg_bulk)),
            cell(f.map(|f| f.slope)),
        ));
    }
    html.push_str("</table>\n");
    for (title, svg) in &sections {
        html.push_str(&format!(
            "<figure><figcaption>{}</figcaption>\n{}\n</figure>\n",
            html_escape(title),
            svg
        ));
    }
    html.push_str("</body></html>\n");
    let page = out.join("index.html");
    std::fs::write(&page, html).map_err(|e| io(&page, e))?;
    Ok(ReportFiles {
        html: page,
        figures,
        k_mu_markdown,
    })
}
