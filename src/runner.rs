//! Running one penetration with files around it: the settled-bed cache, checkpoints and the
//! run's output folder (README "Running a penetration"). The CLI and the worker both use it.

use crate::analysis::{fit_curve, CurveFit, FitOptions, FitOutcome, Normalisation};
use crate::curve::{Curve, CurveError};
use crate::dem::bed::{bed_key, check_packing, Bed, BedBuilder, Phase};
use crate::dem::packing::Packing;
use crate::dem::penetration::{CheckpointError, Penetration, Progress, RunMetrics};
use crate::spec::{sha256_hex, Preparation, RunSpec, SpecError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of the file side of a run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {source}")]
    Checkpoint {
        path: PathBuf,
        source: CheckpointError,
    },
    #[error("the run was stopped")]
    Stopped,
    #[error("packing {path}: {message}")]
    Packing { path: PathBuf, message: String },
    #[error("the bed is not at rest (E_kin/E_pot = {ke_over_pe:.2e}, largest grain displacement {displacement}): a bed must reach E_kin/E_pot < 1e-6{rule} (a poured bed within 4e-6 is penetrated and marked), so nothing was penetrated")]
    BedNotAtRest {
        ke_over_pe: f64,
        displacement: String,
        rule: String,
    },
    #[error("{path}: {source}")]
    Spec { path: PathBuf, source: SpecError },
    #[error("{path}: {source}")]
    Curve { path: PathBuf, source: CurveError },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |source| RunError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes a file atomically (a temporary beside it, then a rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        }
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// Streams `write` into a temporary file beside `path`, then renames it into place, so
/// readers never see half a file and nothing is held twice in memory.
pub fn write_streamed(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<(), bincode::Error>,
) -> Result<(), RunError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let file = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
    let mut w = std::io::BufWriter::new(file);
    write(&mut w).map_err(|e| RunError::Io {
        path: tmp.clone(),
        source: std::io::Error::other(e.to_string()),
    })?;
    std::io::Write::flush(&mut w).map_err(io_err(&tmp))?;
    drop(w);
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// The folder of settled beds: `--bed-cache`, else `$DEMSWEEP_BED_CACHE`, else
/// `$XDG_CACHE_HOME/demsweep/beds`, else `~/.cache/demsweep/beds`.
pub fn default_bed_cache() -> PathBuf {
    if let Some(p) = std::env::var_os("DEMSWEEP_BED_CACHE") {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(p).join("demsweep").join("beds");
    }
    if let Some(p) = std::env::var_os("HOME") {
        return PathBuf::from(p)
            .join(".cache")
            .join("demsweep")
            .join("beds");
    }
    PathBuf::from(".demsweep-cache").join("beds")
}

/// Settled beds on disk, keyed by [`bed_key`].
#[derive(Clone, Debug)]
pub struct BedCache {
    pub dir: PathBuf,
}

/// Where a bed came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum BedSource {
    Cache,
    Built,
}

impl BedCache {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        BedCache { dir: dir.into() }
    }

    /// The file of the bed with this key.
    pub fn path_of(&self, key: &str) -> PathBuf {
        self.dir.join(format!("{key}.bed"))
    }

    /// The cached bed of this key, if there is a readable one.
    pub fn load_key(&self, key: &str) -> Option<Bed> {
        let file = std::fs::File::open(self.path_of(key)).ok()?;
        let bed = Bed::read_from(std::io::BufReader::new(file))?;
        (bed.key == key).then_some(bed)
    }

    /// Stores a bed under its key (a temporary file, then a rename: readers never see half a
    /// bed).
    pub fn store(&self, bed: &Bed) -> Result<(), RunError> {
        write_streamed(&self.path_of(&bed.key), |w| bed.write_to(w))
    }

    /// The cached bed of `spec`, or a new one built (calling `on_check` after every check
    /// interval of 1,000 steps; [`Control::Stop`] abandons the bed with
    /// [`RunError::Stopped`], so that a cancelled run or a stopping worker does not settle a
    /// large bed to the end) and stored. A spec with `bed.packing` reads that file (relative
    /// to the working directory) and keys the bed by its content as well.
    pub fn get_or_build(
        &self,
        spec: &RunSpec,
        mut on_check: impl FnMut(&BedBuilder) -> Control,
    ) -> Result<(Bed, BedSource), RunError> {
        let (key, mut builder) = match &spec.bed.preparation {
            Preparation::Packing { path, .. } => {
                let path = PathBuf::from(path);
                let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
                let bad = |message: String| RunError::Packing {
                    path: path.clone(),
                    message,
                };
                let packing = Packing::parse(&text).map_err(|e| bad(e.to_string()))?;
                check_packing(spec, &packing).map_err(|e| bad(e.to_string()))?;
                let digest = sha256_hex(text.as_bytes());
                let key = bed_key(spec, Some(&digest));
                if let Some(bed) = self.load_key(&key) {
                    return Ok((bed, BedSource::Cache));
                }
                (key, BedBuilder::from_packing(spec, &packing, &digest))
            }
            Preparation::Poured { .. } => {
                let key = bed_key(spec, None);
                if let Some(bed) = self.load_key(&key) {
                    return Ok((bed, BedSource::Cache));
                }
                (key, BedBuilder::new(spec))
            }
        };
        while builder.advance() != Phase::Done {
            if matches!(on_check(&builder), Control::Stop) {
                return Err(RunError::Stopped);
            }
        }
        let bed = builder.finish();
        debug_assert_eq!(bed.key, key);
        self.store(&bed)?;
        Ok((bed, BedSource::Built))
    }
}

/// How far above the rest criterion E_kin/E_pot < [`crate::dem::bed::REST`] a poured bed
/// stopped by the time cap may be and still be penetrated (marked `at_rest = false`).
pub const NEAR_REST: f64 = 4.0;

/// Refuses a bed that did not come to rest: its curve would measure the settling, not the
/// bed's resistance (see [`NEAR_REST`] for a poured bed near rest).
pub fn require_rest(bed: &Bed) -> Result<(), RunError> {
    let r = &bed.report;
    if r.at_rest {
        return Ok(());
    }
    // A poured bed that the time cap stopped within NEAR_REST of the criterion (grains
    // creeping at ~1 mm/s rms in a low-friction bed) is penetrated, and marked: run.json
    // keeps `bed.at_rest = false` with its E_kin/E_pot. A checked packing that moved too
    // far, or a bed still clearly moving, is refused.
    if r.max_displacement_m.is_none() && r.ke_over_pe < NEAR_REST * crate::dem::bed::REST {
        tracing::warn!(
            ke_over_pe = r.ke_over_pe,
            "bed near rest at the preparation's time cap: penetrated, marked at_rest = false"
        );
        return Ok(());
    }
    Err(RunError::BedNotAtRest {
        ke_over_pe: r.ke_over_pe,
        displacement: r
            .max_displacement_m
            .map_or("not measured".into(), |d| format!("{d:.3e} m")),
        rule: if r.max_displacement_m.is_some() {
            format!(
                " and a checked packing may move at most {} d_min",
                crate::dem::bed::CHECK_DISPLACEMENT
            )
        } else {
            " within the preparation's time cap".into()
        },
    })
}

/// `run.json`: the solver's metrics plus what the caller measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    #[serde(flatten)]
    pub metrics: RunMetrics,
    /// Wall-clock time of the penetration (bed preparation excluded), s.
    pub wall_s: f64,
    /// grains × steps / wall_s of the penetration.
    pub particle_steps_per_s: f64,
    pub threads: usize,
    pub bed_source: BedSource,
    /// Wall-clock time spent preparing the bed in this invocation, s (0 from the cache).
    pub bed_wall_s: f64,
    /// Whether this run was resumed from a checkpoint.
    pub resumed: bool,
}

/// What the driver tells the caller between chunks.
pub enum Control {
    Continue,
    /// Stop now (e.g. a cancelled run or a signal): the caller keeps its checkpoint.
    Stop,
}

/// Options of [`run_penetration`].
pub struct RunOptions<'a> {
    /// Write a checkpoint at most this often (s of wall time).
    pub checkpoint_every: Option<f64>,
    /// Where checkpoints go.
    pub checkpoint_path: Option<PathBuf>,
    /// Resume from these checkpoint bytes.
    pub resume: Option<(&'a Path, Vec<u8>)>,
    /// When the checkpoint cannot be resumed (corrupt, of another solver version or spec):
    /// start over from the bed instead of failing. A worker does (the server's copy may be
    /// of an older solver); `demsweep run --resume FILE` does not (the user named the file).
    pub restart_on_bad_checkpoint: bool,
    /// Steps between two calls of the observer.
    pub chunk_steps: u64,
}

/// A finished penetration.
pub struct RunOutcome {
    pub curve: Curve,
    pub metrics: RunMetrics,
    /// Wall time of this invocation's steps, s.
    pub wall_s: f64,
    /// grains × steps / wall_s over this invocation's steps.
    pub particle_steps_per_s: f64,
    pub resumed: bool,
}

impl RunOutcome {
    /// The run record (`run.json`, the worker's completion) of this outcome, run on `threads`
    /// threads on a bed from `bed_source` that took `bed_wall_s` s to prepare here.
    pub fn record(&self, threads: usize, bed_source: BedSource, bed_wall_s: f64) -> RunRecord {
        RunRecord {
            metrics: self.metrics.clone(),
            wall_s: self.wall_s,
            particle_steps_per_s: self.particle_steps_per_s,
            threads,
            bed_source,
            bed_wall_s,
            resumed: self.resumed,
        }
    }
}

/// Runs a penetration on `bed` to the end, calling `observe` between chunks.
pub fn run_penetration(
    spec: &RunSpec,
    bed: Bed,
    opts: RunOptions,
    mut observe: impl FnMut(&Progress, &Penetration) -> Control,
) -> Result<RunOutcome, RunError> {
    let resumed_pen = match opts.resume {
        Some((path, bytes)) => match Penetration::resume(spec, &bytes) {
            Ok(pen) => Some(pen),
            Err(source) if opts.restart_on_bad_checkpoint => {
                tracing::warn!(path = %path.display(), error = %source, "checkpoint unusable: starting over from the bed");
                None
            }
            Err(source) => {
                return Err(RunError::Checkpoint {
                    path: path.to_path_buf(),
                    source,
                })
            }
        },
        None => None,
    };
    let resumed = resumed_pen.is_some();
    let mut pen = match resumed_pen {
        Some(pen) => pen,
        None => {
            require_rest(&bed)?;
            Penetration::new(spec, bed)
        }
    };
    let start = Instant::now();
    let start_steps = pen.progress().steps_done;
    let mut last_checkpoint = Instant::now();
    while !pen.is_done() {
        pen.advance(opts.chunk_steps.max(1));
        if let (Some(every), Some(path)) = (opts.checkpoint_every, opts.checkpoint_path.as_ref()) {
            if last_checkpoint.elapsed().as_secs_f64() >= every && !pen.is_done() {
                write_streamed(path, |w| pen.write_checkpoint(w))?;
                last_checkpoint = Instant::now();
            }
        }
        if let Control::Stop = observe(&pen.progress(), &pen) {
            return Err(RunError::Stopped);
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let steps = pen.progress().steps_done - start_steps;
    let rate = pen.grains() as f64 * steps as f64 / wall.max(1e-9);
    let (curve, metrics) = pen.finish();
    Ok(RunOutcome {
        curve,
        metrics,
        wall_s: wall,
        particle_steps_per_s: rate,
        resumed,
    })
}

/// The default analysis of a finished run (`fit.json`): the linear model, surface origin,
/// with the bed's solid fraction for the bulk basis. A curve that cannot be fitted gives
/// `{"error": "<reason>"}`.
pub fn default_fit(spec: &RunSpec, curve: &Curve, solid_fraction: Option<f64>) -> FitOutcome {
    Normalisation::from_spec(spec, solid_fraction)
        .and_then(|norm| fit_curve(curve, &norm, &FitOptions::default()))
        .into()
}

/// File names inside a run folder.
pub const SPEC_FILE: &str = "spec.json";
pub const CURVE_FILE: &str = "curve.csv";
pub const RUN_FILE: &str = "run.json";
pub const FIT_FILE: &str = "fit.json";

/// Writes a finished run's folder: `spec.json` (the canonical spec, all defaults filled),
/// `curve.csv`, `run.json` and `fit.json`.
pub fn write_run_dir(
    dir: &Path,
    spec: &RunSpec,
    curve: &Curve,
    record: &RunRecord,
) -> Result<FitOutcome, RunError> {
    write_json(&dir.join(SPEC_FILE), spec.raw())?;
    write_atomic(&dir.join(CURVE_FILE), curve.to_csv().as_bytes())?;
    write_json(&dir.join(RUN_FILE), record)?;
    let fit = default_fit(spec, curve, Some(record.metrics.solid_fraction));
    write_json(&dir.join(FIT_FILE), &fit)?;
    Ok(fit)
}

/// Writes pretty JSON atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RunError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| RunError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic(path, text.as_bytes())
}

/// A run folder read back.
pub struct RunDir {
    pub spec: RunSpec,
    pub curve: Curve,
    /// `run.json`, when present.
    pub record: Option<RunRecord>,
    /// The fit: `fit.json` when today's estimators made it, else the curve refitted with
    /// the defaults; `None` when the curve cannot be fitted.
    pub fit: Option<CurveFit>,
}

/// Reads a run folder written by [`write_run_dir`].
pub fn read_run_dir(dir: &Path) -> Result<RunDir, RunError> {
    let read = |name: &str| -> Result<String, RunError> {
        let p = dir.join(name);
        std::fs::read_to_string(&p).map_err(io_err(&p))
    };
    let spec_path = dir.join(SPEC_FILE);
    let raw = serde_json::from_str(&read(SPEC_FILE)?).map_err(|source| RunError::Json {
        path: spec_path.clone(),
        source,
    })?;
    let spec = RunSpec::from_raw(raw).map_err(|source| RunError::Spec {
        path: spec_path,
        source,
    })?;
    let curve = Curve::from_csv_columns(&read(CURVE_FILE)?).map_err(|source| RunError::Curve {
        path: dir.join(CURVE_FILE),
        source,
    })?;
    let record: Option<RunRecord> = read(RUN_FILE)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    // fit.json when today's estimators made it; otherwise (absent, or older) the curve is
    // refitted, so that tables over folders read the same estimators as the service's
    let stored = read(FIT_FILE)
        .ok()
        .and_then(|t| serde_json::from_str::<FitOutcome>(&t).ok())
        .filter(FitOutcome::is_current);
    let fit = stored
        .unwrap_or_else(|| {
            default_fit(
                &spec,
                &curve,
                record.as_ref().map(|r| r.metrics.solid_fraction),
            )
        })
        .into_fit();
    Ok(RunDir {
        spec,
        curve,
        record,
        fit,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bed that the time cap stopped before rest is refused with its numbers, never
    /// penetrated.
    #[test]
    fn a_bed_not_at_rest_is_refused() {
        let mut bed = crate::dem::testbed::small_bed().clone();
        assert!(require_rest(&bed).is_ok());
        bed.report.at_rest = false;
        bed.report.ke_over_pe = 3.2e-4;
        let spec = crate::dem::testbed::small_spec();
        let opts = RunOptions {
            restart_on_bad_checkpoint: false,
            checkpoint_every: None,
            checkpoint_path: None,
            resume: None,
            chunk_steps: 100,
        };
        let mut observed = false;
        let e = run_penetration(&spec, bed, opts, |_, _| {
            observed = true;
            Control::Continue
        })
        .err()
        .expect("refused");
        assert!(!observed, "a step was taken");
        let text = e.to_string();
        assert!(
            text.contains("not at rest") && text.contains("3.20e-4"),
            "{text}"
        );
    }

    /// A poured bed stopped by the cap just above the criterion (a low-friction bed still
    /// creeping) is penetrated and keeps `at_rest = false`; one a little further is refused.
    #[test]
    fn a_bed_near_rest_is_penetrated_and_marked() {
        let mut bed = crate::dem::testbed::small_bed().clone();
        bed.report.at_rest = false;
        bed.report.ke_over_pe = 1.1e-6;
        assert!(require_rest(&bed).is_ok());
        bed.report.ke_over_pe = NEAR_REST * crate::dem::bed::REST * 1.01;
        assert!(require_rest(&bed).is_err());
        bed.report.ke_over_pe = 1.1e-6;
        bed.report.max_displacement_m = Some(1e-3);
        assert!(
            require_rest(&bed).is_err(),
            "a checked packing that moved is refused"
        );
    }
}
