//! `demsweep fit` and `demsweep table`: a curve's fit, and tables over many runs (run folders
//! or a sweep on a server).

use super::{client, read_spec, runtime, RemoteArgs};
use anyhow::{bail, Context, Result};
use demsweep::analysis::table::Table as _;
use demsweep::analysis::{
    field_table_by, fit_curve, k_mu_table_by, Basis, Estimator, FitModel, FitOptions,
    Normalisation, Origin, RunSummary,
};
use demsweep::curve::Curve;
use demsweep::report::plots::{CurveFitFigure, FieldFigure, Figure, KMuFigure, LateralFigure};
use demsweep::runner::{read_run_dir, RunRecord};
use demsweep::sweep::{ReplicateTarget, Replicates};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct FitArgs {
    /// The curve: a run's curve.csv, or any CSV with columns `depth_m` (m) and `f_bottom_n`
    /// (N), the other force columns optional, in any order.
    pub curve: PathBuf,
    /// The run's spec (TOML or the run folder's spec.json).
    #[arg(long)]
    pub spec: PathBuf,
    /// What is fitted against what.
    #[arg(long, value_enum, default_value_t = Model::Linear)]
    pub model: Model,
    /// Where h = 0 is.
    #[arg(long, value_enum, default_value_t = OriginArg::Surface)]
    pub origin: OriginArg,
    /// Fit only samples with x = h/R̃ at least this (the two-segment line and the primary
    /// slope's deep window, whose default start is max(0.15, d/R̃)).
    #[arg(long)]
    pub x_min: Option<f64>,
    /// Fit only samples with x = h/R̃ at most this (default end of the deep window: L/R̃).
    #[arg(long)]
    pub x_max: Option<f64>,
    /// The bed's solid fraction φ for the bulk basis (default: run.json beside the curve).
    #[arg(long)]
    pub solid_fraction: Option<f64>,
    /// Also draw the normalised curve with its fit (.svg or .png).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Also draw the lateral forces with their power laws (.svg or .png).
    #[arg(long)]
    pub plot_lateral: Option<PathBuf>,
}

/// Exit status of `demsweep fit` when the curve cannot be fitted.
const NO_FIT: u8 = 3;

/// `demsweep fit`: prints the fit, or `{"error": …}` and returns exit status 3.
pub fn exec_fit(a: FitArgs) -> Result<ExitCode> {
    let spec = read_spec(&a.spec)?;
    let text = std::fs::read_to_string(&a.curve)
        .with_context(|| format!("reading {}", a.curve.display()))?;
    let fail = |reason: String| {
        println!("{}", serde_json::json!({ "error": reason }));
        Ok(ExitCode::from(NO_FIT))
    };
    let curve = match Curve::from_csv_columns(&text) {
        Ok(c) => c,
        Err(e) => return fail(format!("{}: {e}", a.curve.display())),
    };
    let solid_fraction = a.solid_fraction.or_else(|| {
        let run_json = a.curve.parent()?.join("run.json");
        let record: RunRecord =
            serde_json::from_str(&std::fs::read_to_string(run_json).ok()?).ok()?;
        Some(record.metrics.solid_fraction)
    });
    let options = FitOptions {
        model: a.model.into(),
        origin: a.origin.into(),
        x_min: a.x_min,
        x_max: a.x_max,
        ..FitOptions::default()
    };
    let fitted = Normalisation::from_spec(&spec, solid_fraction)
        .and_then(|norm| fit_curve(&curve, &norm, &options).map(|f| (f, norm)));
    let (fit, norm) = match fitted {
        Ok(x) => x,
        Err(e) => return fail(e.to_string()),
    };
    println!("{}", serde_json::to_string_pretty(&fit)?);
    if let Some(p) = &a.plot {
        CurveFitFigure::new(&curve, &norm, &fit)
            .and_then(|f| f.write(p))
            .with_context(|| format!("plotting {}", p.display()))?;
    }
    if let Some(p) = &a.plot_lateral {
        LateralFigure::new(&curve, &fit)
            .write(p)
            .with_context(|| format!("plotting {}", p.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Reads run folders into table rows; a folder that cannot be read is an error.
fn run_summaries(dirs: &[PathBuf]) -> Result<Vec<RunSummary>> {
    if dirs.is_empty() {
        bail!("give at least one run folder");
    }
    dirs.iter()
        .map(|d| {
            let run = read_run_dir(d)?;
            Ok(RunSummary::from_spec(&run.spec, run.fit)?)
        })
        .collect()
}

/// `demsweep table k-mu|field`.
pub fn exec_table(command: TableCommand) -> Result<()> {
    match command {
        TableCommand::KMu {
            sweep: Some(id),
            format,
            remote,
            estimator,
            ..
        } => k_mu_of_sweep(id, format, estimator.into(), &remote),
        TableCommand::KMu {
            dirs,
            format,
            plot,
            target,
            estimator,
            ..
        } => {
            let mut t = k_mu_table_by(&run_summaries(&dirs)?, estimator.into());
            if let Some((measure, rule)) = target.rule()? {
                t.mark_targets(|g| measure.summary(g), &rule);
            }
            print_text(&t.render(format.into())?);
            if let Some(p) = plot {
                KMuFigure {
                    table: &t,
                    basis: Basis::Bulk,
                }
                .write(&p)
                .with_context(|| format!("plotting {}", p.display()))?;
            }
            Ok(())
        }
        TableCommand::Field {
            field,
            dirs,
            sweep,
            format,
            plot,
            x_scale,
            x_label,
            remote,
            target,
            estimator,
        } => {
            let estimator: Estimator = estimator.into();
            let mut t: demsweep::analysis::FieldTable = match sweep {
                Some(id) => {
                    let c = client(&remote)?;
                    let path = format!(
                        "/api/v1/tables/field?sweep={id}&field={}&format=json&estimator={estimator}",
                        demsweep::client::query_value(&field)
                    );
                    let text = runtime()?.block_on(c.get_text(&path, "application/json"))?;
                    serde_json::from_str(&text).context("the server's field table")?
                }
                None => field_table_by(&run_summaries(&dirs)?, &field, estimator),
            };
            if let Some((measure, rule)) = target.rule()? {
                t.mark_targets(|g| measure.summary(g), &rule);
            }
            if let Some(path) = &plot {
                FieldFigure {
                    table: &t,
                    x_scale,
                    x_label: x_label.as_deref().unwrap_or(&field),
                }
                .write(path)?;
            }
            print_text(&t.render(format.into())?);
            Ok(())
        }
    }
}

#[derive(clap::Subcommand)]
pub enum TableCommand {
    /// The K(mu) table (README "Fitting curves") of run folders or of a sweep on a server.
    KMu {
        /// Run folders (curve.csv + run.json); not with --sweep.
        dirs: Vec<PathBuf>,
        /// A sweep id on the server.
        #[arg(long, conflicts_with = "dirs")]
        sweep: Option<i64>,
        /// The table's format.
        #[arg(long, value_enum, default_value_t = Format::Md)]
        format: Format,
        /// Also draw K against μ with Eq. 10, bulk basis (.svg or .png; run folders only).
        #[arg(long, conflicts_with = "sweep")]
        plot: Option<PathBuf>,
        /// Which slope and h0 the rows read: the primary slope (least squares over the deep
        /// window, h0 from lg F*) or the two-segment line's.
        #[arg(long, value_enum, default_value_t = EstimatorArg::Deep)]
        estimator: EstimatorArg,
        #[command(flatten)]
        remote: RemoteArgs,
        #[command(flatten)]
        target: TargetArgs,
    },
    /// K against any swept field (e.g. intruder.radius, material.density, intruder.shape).
    Field {
        /// The dotted field, e.g. intruder.radius.
        field: String,
        /// Run folders; not with --sweep.
        dirs: Vec<PathBuf>,
        /// A sweep id on the server.
        #[arg(long, conflicts_with = "dirs")]
        sweep: Option<i64>,
        /// The table's format.
        #[arg(long, value_enum, default_value_t = Format::Md)]
        format: Format,
        /// Also draw mean k ± sd against the field, one line per series (.svg or .png).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Multiply the field's values by this on the plot (e.g. 100 for W/R̃ with R̃ = 10 mm).
        #[arg(long, default_value_t = 1.0)]
        x_scale: f64,
        /// The plot's x-axis label (default: the field).
        #[arg(long)]
        x_label: Option<String>,
        /// Which slope and h0 the rows read: the primary slope (least squares over the deep
        /// window, h0 from lg F*) or the two-segment line's.
        #[arg(long, value_enum, default_value_t = EstimatorArg::Deep)]
        estimator: EstimatorArg,
        #[command(flatten)]
        remote: RemoteArgs,
        #[command(flatten)]
        target: TargetArgs,
    },
}

/// `--target`/`--rel-ci`/`--min-seeds`: mark which rows of run folders meet a precision, as
/// a sweep's `[replicates]` marks its tables on the server.
#[derive(clap::Args)]
pub struct TargetArgs {
    /// Mark each row whose mean of this measure has a 95% interval within --rel-ci of it
    /// (run folders; a sweep's tables are marked by its own [replicates]).
    #[arg(long, value_enum, requires = "rel_ci", conflicts_with = "sweep")]
    target: Option<TargetArg>,
    /// The wanted half-width of the 95% interval relative to |mean|, in (0, 1).
    #[arg(long, requires = "target")]
    rel_ci: Option<f64>,
    /// Fewest seeds with which a row counts as met (at least 2).
    #[arg(long, default_value_t = 3, requires = "target")]
    min_seeds: usize,
}

/// `--estimator`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EstimatorArg {
    /// The primary slope: least squares of F* over the deep window; h0 from lg F*.
    Deep,
    /// The two-segment line's second slope and breakpoint.
    TwoSegment,
}

impl From<EstimatorArg> for Estimator {
    fn from(e: EstimatorArg) -> Self {
        match e {
            EstimatorArg::Deep => Estimator::Deep,
            EstimatorArg::TwoSegment => Estimator::TwoSegment,
        }
    }
}

/// The measures of `--target`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum TargetArg {
    /// The second slope k.
    #[value(name = "k")]
    Slope,
    /// K = lg k.
    #[value(name = "K")]
    SlopeLg,
    /// h0/R̃.
    #[value(name = "h0")]
    Breakpoint,
}

impl TargetArgs {
    /// The measure and rule, checked (the rules of `[replicates]`), when asked for.
    fn rule(&self) -> Result<Option<(ReplicateTarget, demsweep::analysis::replicates::Rule)>> {
        let (Some(target), Some(rel_ci)) = (self.target, self.rel_ci) else {
            return Ok(None);
        };
        let measure = match target {
            TargetArg::Slope => ReplicateTarget::Slope,
            TargetArg::SlopeLg => ReplicateTarget::SlopeLg,
            TargetArg::Breakpoint => ReplicateTarget::Breakpoint,
        };
        // the rules of a sweep's [replicates], reported with this command's flags
        let replicates = Replicates {
            target: measure,
            rel_ci,
            min: self.min_seeds,
            max: self.min_seeds,
            step: Default::default(),
        };
        replicates.check_rule().map_err(|e| {
            let flag = match e.field.as_str() {
                "replicates.rel_ci" => "--rel-ci",
                _ => "--min-seeds",
            };
            anyhow::anyhow!("{flag}: {}", e.rule)
        })?;
        let rule = replicates.rule();
        Ok(Some((measure, rule)))
    }
}

fn k_mu_of_sweep(
    sweep: i64,
    format: Format,
    estimator: Estimator,
    remote: &RemoteArgs,
) -> Result<()> {
    let c = client(remote)?;
    let table = runtime()?.block_on(demsweep::client::k_mu_table(
        &c,
        sweep,
        format.name(),
        estimator,
    ))?;
    print_text(&table);
    Ok(())
}

/// A table's format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Markdown.
    Md,
    /// CSV with units in the header.
    Csv,
    /// JSON.
    Json,
}

/// Prints a table's text, ending in one newline.
fn print_text(text: &str) {
    print!("{text}");
    if !text.ends_with('\n') {
        println!();
    }
}

impl From<Format> for demsweep::analysis::table::Format {
    fn from(f: Format) -> Self {
        use demsweep::analysis::table::Format as F;
        match f {
            Format::Md => F::Md,
            Format::Csv => F::Csv,
            Format::Json => F::Json,
        }
    }
}

impl Format {
    fn name(self) -> &'static str {
        match self {
            Format::Md => "md",
            Format::Csv => "csv",
            Format::Json => "json",
        }
    }
}

/// `demsweep fit --model`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Model {
    /// F* against x = h/R̃.
    Linear,
    /// lg F* against x.
    Semilog,
    /// lg F* against lg x.
    Loglog,
}

impl From<Model> for FitModel {
    fn from(m: Model) -> Self {
        match m {
            Model::Linear => FitModel::Linear,
            Model::Semilog => FitModel::Semilog,
            Model::Loglog => FitModel::Loglog,
        }
    }
}

/// `demsweep fit --origin`: where h = 0 is.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum OriginArg {
    /// The mean free surface of the settled bed.
    Surface,
    /// The first bottom force.
    Contact,
}

impl From<OriginArg> for Origin {
    fn from(o: OriginArg) -> Self {
        match o {
            OriginArg::Surface => Origin::Surface,
            OriginArg::Contact => Origin::Contact,
        }
    }
}
