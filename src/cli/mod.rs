//! The command line, one file per group of subcommands: each holds its clap `Args` and an
//! `exec` that reads the arguments and calls the layer that does the work ([`run`]: run and
//! bench, [`fit`]: fit and table, [`service`]: serve, worker, submit, status, fetch and
//! token, [`demo`], [`report`], [`export`]). What they share is here: the bed cache and server
//! arguments, the async runtime, the thread pool, spec files and the settling progress bar.

pub mod demo;
pub mod export;
pub mod fit;
pub mod report;
pub mod run;
pub mod service;

use anyhow::{bail, Context, Result};
use demsweep::dem::bed::{grain_count, Bed, Phase};
use demsweep::runner::{default_bed_cache, BedCache, BedSource, Control};
use demsweep::spec::RunSpec;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(clap::Args, Clone)]
pub struct CacheArgs {
    /// Folder of settled beds (default: $DEMSWEEP_BED_CACHE, else ~/.cache/demsweep/beds).
    #[arg(long, env = "DEMSWEEP_BED_CACHE")]
    pub bed_cache: Option<PathBuf>,
}

impl CacheArgs {
    pub fn cache(&self) -> BedCache {
        BedCache::new(self.bed_cache.clone().unwrap_or_else(default_bed_cache))
    }
}

/// Where the server is and who we are.
#[derive(clap::Args, Clone)]
pub struct RemoteArgs {
    /// Server URL.
    #[arg(long, env = "DEMSWEEP_SERVER", default_value = "http://127.0.0.1:8080")]
    pub server: String,
    /// Bearer token.
    #[arg(long, env = "DEMSWEEP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

pub fn seconds(name: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .with_context(|| format!("--{name} must be a number of seconds >= 0"))
}

pub fn client(remote: &RemoteArgs) -> Result<demsweep::client::ApiClient> {
    Ok(demsweep::client::ApiClient::new(
        &remote.server,
        remote.token.clone(),
    )?)
}

/// Runs `f` on a rayon pool of `threads` (default: all cores).
pub fn with_threads<T>(
    threads: Option<usize>,
    f: impl FnOnce(usize) -> Result<T> + Send,
) -> Result<T>
where
    T: Send,
{
    let n = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if n == 0 {
        bail!("--threads must be at least 1");
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .context("building the thread pool")?;
    pool.install(|| f(n))
}

/// Reads a run spec (TOML, or JSON for `.json`; a folder means its `spec.json`). A relative
/// `bed.packing` is taken relative to the spec file's folder.
pub fn read_spec(path: &Path) -> Result<RunSpec> {
    let path = if path.is_dir() {
        path.join(demsweep::runner::SPEC_FILE)
    } else {
        path.to_path_buf()
    };
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let spec = if path.extension().is_some_and(|e| e == "json") {
        RunSpec::from_json(&text)
    } else {
        RunSpec::from_toml(&text)
    };
    let spec = spec.with_context(|| format!("invalid spec {}", path.display()))?;
    let dir = path.parent().unwrap_or(Path::new(""));
    match spec.raw().bed.packing.clone() {
        Some(p) if Path::new(&p).is_relative() && !dir.as_os_str().is_empty() => {
            let resolved = dir.join(&p).to_string_lossy().into_owned();
            Ok(spec.with_raw(|r| r.bed.packing = Some(resolved))?)
        }
        _ => Ok(spec),
    }
}

pub fn bar(len: u64, template: &str, quiet: bool) -> ProgressBar {
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    if let Ok(style) = ProgressStyle::with_template(template) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

/// Loads or builds the spec's bed with a progress display.
pub fn settled_bed(spec: &RunSpec, cache: &BedCache, quiet: bool) -> Result<(Bed, BedSource, f64)> {
    let t0 = Instant::now();
    let pb = bar(
        0,
        "{spinner} settling the bed: {msg} [{elapsed_precise}]",
        quiet,
    );
    let n = grain_count(spec);
    let (bed, source) = cache.get_or_build(spec, |b| {
        let phase = match b.phase() {
            Phase::Preparation => "settling",
            Phase::Final => "with the spec's friction",
            Phase::Done => "done",
        };
        pb.set_message(format!(
            "{n} grains, {phase}, step {}, KE/PE {:.1e}",
            b.steps(),
            b.ke_over_pe()
        ));
        pb.tick();
        Control::Continue
    })?;
    pb.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    match source {
        BedSource::Cache => {
            tracing::info!(key = %bed.key, "bed from the cache")
        }
        BedSource::Built => tracing::info!(
            grains = bed.report.grains,
            steps = bed.report.settle_steps,
            solid_fraction = bed.report.solid_fraction,
            fill_height_m = bed.report.fill_height_m,
            wall_weight_share = bed.report.wall_weight_share,
            at_rest = bed.report.at_rest,
            wall_s = wall,
            "bed settled and cached"
        ),
    }
    Ok((
        bed,
        source,
        if source == BedSource::Built {
            wall
        } else {
            0.0
        },
    ))
}
