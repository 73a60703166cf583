//! The `demsweep` command line.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use demsweep::analysis::{
    field_table, fit_curve, k_mu_table, Basis, FitOptions, Normalisation, RunSummary,
};
use demsweep::curve::Curve;
use demsweep::dem::bed::{grain_count, Phase};
use demsweep::dem::packing::Packing;
use demsweep::dem::vec3::Vec3;
use demsweep::dem::SOLVER_VERSION;
use demsweep::report::plots::{plot_curve_fit, plot_field, plot_k_mu, plot_lateral};
use demsweep::report::vtk::VtkSeries;
use demsweep::runner::{
    default_bed_cache, read_run_dir, run_penetration, write_atomic, write_run_dir, BedCache,
    BedSource, Control, RunOptions, RunRecord,
};
use demsweep::spec::RunSpec;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "demsweep",
    version,
    about = "Quasistatic granular penetration sweeps with an embedded DEM solver"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct CacheArgs {
    /// Folder of settled beds (default: $DEMSWEEP_BED_CACHE, else ~/.cache/demsweep/beds).
    #[arg(long, env = "DEMSWEEP_BED_CACHE")]
    bed_cache: Option<PathBuf>,
}

impl CacheArgs {
    fn cache(&self) -> BedCache {
        BedCache::new(self.bed_cache.clone().unwrap_or_else(default_bed_cache))
    }
}

#[derive(Subcommand)]
enum Command {
    /// Simulate one penetration: writes curve.csv and run.json to --out.
    Run {
        /// The run spec (TOML, README "Spec reference").
        #[arg(long)]
        spec: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Solver threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Write a checkpoint (OUT/checkpoint.bin) every this many seconds of wall time.
        #[arg(long)]
        checkpoint_every: Option<f64>,
        /// Resume from this checkpoint file.
        #[arg(long)]
        resume: Option<PathBuf>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// ParaView output: VTK files of the grains and the intruder (OUT/vtk/, series in
        /// OUT/grains.pvd and OUT/intruder.pvd) every this much intruder travel, m, and at
        /// the start and the end.
        #[arg(long, value_name = "METRES", allow_negative_numbers = true)]
        vtk_every: Option<f64>,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Time plain DEM steps on the standard bench bed (80 × 80 mm, ~11,300 grains).
    Bench {
        /// Solver threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Steps to time.
        #[arg(long, default_value_t = 5000)]
        steps: u64,
        /// Grains: a larger box of the same kind (same fill height) for about this many.
        #[arg(long)]
        grains: Option<usize>,
        /// Neighbour-list skin for the timed steps, m (default: the spec's, 0.0005; the
        /// LIGGGHTS deck uses 0.001). The same settled bed, its lists rebuilt with this skin.
        #[arg(long)]
        skin: Option<f64>,
        /// Bed preparation of the bench bed: poured (default), front or dense.
        #[arg(long)]
        preparation: Option<String>,
        /// Side boundaries of the bench bed: walls (default) or periodic.
        #[arg(long)]
        lateral: Option<String>,
        /// Prepare the bed afresh (not from the cache) and report what the preparation cost:
        /// placement and settling wall time, steps, φ, fill height.
        #[arg(long)]
        prepare: bool,
        /// Only place the advancing-front packing of the bed (no settle, no steps) and report
        /// its grains, wall time and solid fraction: affordable for a paper-size bed.
        #[arg(long)]
        place_only: bool,
        /// Bench the bed of this run spec (TOML) instead of the bench bed (e.g. jobs/paper.toml).
        #[arg(long, conflicts_with = "grains")]
        spec: Option<PathBuf>,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Fit a curve (README "Fitting curves"): JSON on stdout; exit status 3 when it cannot be fitted.
    Fit(FitArgs),
    /// The whole service on this machine: server, workers and a small friction sweep,
    /// live progress, the K(μ) table and a report (folder ./demsweep-demo).
    Demo {
        /// A four-run sweep on the tiny bed (two packings of two μ, about a minute) instead of
        /// the four-run demo on a larger bed.
        #[arg(long)]
        quick: bool,
        /// The demo folder (database, settled beds, logs, report).
        #[arg(long, default_value = "demsweep-demo")]
        dir: PathBuf,
        /// Worker processes (default: one per core).
        #[arg(long)]
        workers: Option<usize>,
        /// Server port on 127.0.0.1 (default: a free one).
        #[arg(long, default_value_t = 0)]
        port: u16,
        /// Keep the server and its dashboard up after the report, until Ctrl-C.
        #[arg(long)]
        stay: bool,
    },
    /// A sweep's figures (SVG and PNG) and one self-contained HTML page.
    Report {
        /// The sweep id.
        #[arg(long)]
        sweep: i64,
        /// Output folder.
        #[arg(long, default_value = "report")]
        out: PathBuf,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Serve the HTTP API over a SQLite database (README "The service").
    Serve(ServeArgs),
    /// Lease runs from a server and simulate them.
    Worker(WorkerArgs),
    /// Post a sweep (TOML) to a server; prints the sweep id.
    Submit {
        /// The sweep spec (TOML: name, base, grid, recompute).
        file: PathBuf,
        /// Simulate even parameter points that already have a result.
        #[arg(long)]
        recompute: bool,
        /// Submit nothing: print each run's grains, steps and particle-steps, the beds to
        /// settle, and the time at --rate.
        #[arg(long)]
        dry_run: bool,
        /// With --dry-run: particle-steps per second of one worker thread (default: the
        /// 2026-12-17 measurement of a whole penetration on one core, docs/performance.md).
        #[arg(long, default_value_t = PENETRATION_RATE_PER_CORE)]
        rate: f64,
        /// With --dry-run: cores working on the sweep at once.
        #[arg(long, default_value_t = 2)]
        cores: usize,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Runs of a sweep by state, progress and ETA.
    Status {
        /// The sweep id.
        sweep: i64,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Bearer tokens.
    Token {
        #[command(subcommand)]
        command: TokenCommand,
    },
    /// Tables over many runs.
    Table {
        #[command(subcommand)]
        command: TableCommand,
    },
    /// Write a settled bed as a packing, or a spec's experiment as LIGGGHTS decks.
    Export {
        #[command(subcommand)]
        command: ExportCommand,
    },
}

#[derive(Subcommand)]
enum ExportCommand {
    /// The settled bed of a spec (a TOML spec or a run folder; from the bed cache, else
    /// settled now) as OUT/packing.csv (x_m,y_m,z_m,radius_m) and OUT/packing.dump (LIGGGHTS
    /// `dump custom` id type x y z radius): the input of `bed.packing`.
    Bed {
        /// The run spec (TOML) or a run folder.
        spec: PathBuf,
        /// Output folder.
        out: PathBuf,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// LIGGGHTS 3.8 decks for the spec's experiment (settle, penetrate, the intruder's faces
    /// as STL meshes, run.sh, and a post-processing script that writes curve.csv): rerun any
    /// demsweep point in the other code.
    Liggghts {
        /// The run spec (TOML) or a run folder.
        spec: PathBuf,
        /// Output folder.
        out: PathBuf,
        /// Also write demsweep's settled bed of the spec (packing.data, in.settle_packing):
        /// run.sh then starts LIGGGHTS from demsweep's packing instead of pouring its own.
        #[arg(long)]
        with_bed: bool,
        /// Grains for LIGGGHTS to pour (default: as many as demsweep's settled bed of the
        /// spec has when it is in the cache, else demsweep's first estimate).
        #[arg(long)]
        grains: Option<usize>,
        #[command(flatten)]
        cache: CacheArgs,
    },
}

#[derive(Subcommand)]
enum TokenCommand {
    /// Create a token and print it on stdout (only its hash is stored; works while the
    /// server runs).
    Create {
        /// The server's database file.
        #[arg(long)]
        db: PathBuf,
        /// What the token may do.
        #[arg(long, value_enum)]
        role: RoleArg,
        /// A name to tell it apart in `token list` (who or what holds it).
        #[arg(long)]
        label: Option<String>,
        /// Valid for this long: a number and a unit, s, min, h or d (e.g. 90d, 12h). Default:
        /// until revoked.
        #[arg(long, value_parser = parse_duration)]
        expires_in: Option<std::time::Duration>,
    },
    /// Every token: id, role, label, the token's first characters, created, expires, state.
    List {
        /// The server's database file.
        #[arg(long)]
        db: PathBuf,
    },
    /// Revoke a token (by its id in `token list`): refused from its next request on.
    Revoke {
        /// The server's database file.
        #[arg(long)]
        db: PathBuf,
        /// The token's id.
        id: i64,
    },
}

/// A token's role.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum RoleArg {
    /// Create and read sweeps.
    Submit,
    /// Lease and run.
    Work,
    /// Both.
    Admin,
}

impl From<RoleArg> for demsweep::store::Role {
    fn from(r: RoleArg) -> Self {
        match r {
            RoleArg::Submit => demsweep::store::Role::Submit,
            RoleArg::Work => demsweep::store::Role::Work,
            RoleArg::Admin => demsweep::store::Role::Admin,
        }
    }
}

/// `90d`, `12h`, `30min`, `45s`: a positive number and a unit.
fn parse_duration(s: &str) -> std::result::Result<std::time::Duration, String> {
    let s = s.trim();
    let split = s
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .ok_or_else(|| format!("`{s}` has no unit: write e.g. 90d, 12h, 30min or 45s"))?;
    let (n, unit) = s.split_at(split);
    let n: f64 = n
        .parse()
        .map_err(|_| format!("`{s}`: `{n}` is not a number"))?;
    let unit_s = match unit {
        "s" => 1.0,
        "min" => 60.0,
        "h" => 3600.0,
        "d" => 86400.0,
        _ => {
            return Err(format!(
                "`{s}`: the unit must be s, min, h or d, not `{unit}`"
            ))
        }
    };
    let secs = n * unit_s;
    if !(secs > 0.0 && secs < 1e11) {
        return Err(format!("`{s}` must be positive and below 3,000 years"));
    }
    Ok(std::time::Duration::from_secs_f64(secs))
}

#[derive(Subcommand)]
enum TableCommand {
    /// The K(mu) table (README "Fitting curves") of run folders or of a sweep on a server.
    KMu {
        /// Run folders (curve.csv + run.json); not with --sweep.
        dirs: Vec<PathBuf>,
        /// A sweep id on the server.
        #[arg(long, conflicts_with = "dirs")]
        sweep: Option<i64>,
        /// md, csv or json.
        #[arg(long, default_value = "md")]
        format: String,
        /// Also draw K against μ with Eq. 10, bulk basis (.svg or .png; run folders only).
        #[arg(long, conflicts_with = "sweep")]
        plot: Option<PathBuf>,
        #[command(flatten)]
        remote: RemoteArgs,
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
        /// md, csv or json.
        #[arg(long, default_value = "md")]
        format: String,
        /// Also draw mean k ± sd against the field, one line per series (.svg or .png).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Multiply the field's values by this on the plot (e.g. 100 for W/R̃ with R̃ = 10 mm).
        #[arg(long, default_value_t = 1.0)]
        x_scale: f64,
        /// The plot's x-axis label (default: the field).
        #[arg(long)]
        x_label: Option<String>,
        #[command(flatten)]
        remote: RemoteArgs,
    },
}

/// Where the server is and who we are.
#[derive(clap::Args, Clone)]
struct RemoteArgs {
    /// Server URL.
    #[arg(long, env = "DEMSWEEP_SERVER", default_value = "http://127.0.0.1:8080")]
    server: String,
    /// Bearer token.
    #[arg(long, env = "DEMSWEEP_TOKEN", hide_env_values = true)]
    token: Option<String>,
}

#[derive(clap::Args)]
struct ServeArgs {
    /// The SQLite database file (created if missing; migrations applied at start).
    #[arg(long)]
    db: PathBuf,
    /// Address to listen on (loopback unless told otherwise).
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: std::net::SocketAddr,
    /// Lease duration, s: a worker silent this long loses its run.
    #[arg(long, default_value_t = 60.0)]
    lease_seconds: f64,
    /// Failed attempts after which a run is failed with its last error (a worker's `fail`
    /// and an expired lease, a worker lost without a word, both count).
    #[arg(long, default_value_t = 3)]
    max_attempts: i64,
    /// Largest grid accepted.
    #[arg(long, default_value_t = demsweep::sweep::DEFAULT_MAX_RUNS)]
    max_runs_per_sweep: usize,
    /// Largest JSON body, bytes.
    #[arg(long, default_value_t = 1 << 20)]
    max_body_bytes: usize,
    /// Largest checkpoint upload, bytes (at most SQLite's blob limit, 1e9).
    #[arg(long, default_value_t = 512 << 20)]
    max_checkpoint_bytes: usize,
    /// Largest bed a run may have, grains (about 1.5 kB of worker memory each); bigger
    /// specs are refused at submit.
    #[arg(long, default_value_t = 2e6)]
    max_grains_per_run: f64,
    /// Largest grains x penetration steps a run may take (a paper-size run is ~3e12).
    #[arg(long, default_value_t = 1e13)]
    max_particle_steps_per_run: f64,
    /// Largest total one sweep stores, bytes: its distinct run specs (each stored once, by
    /// hash) and about 256 bytes per run row.
    #[arg(long, default_value_t = 64 << 20)]
    max_sweep_bytes: usize,
}

#[derive(clap::Args)]
struct WorkerArgs {
    #[command(flatten)]
    remote: RemoteArgs,
    /// Solver threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Runs at a time (they share the threads).
    #[arg(long, default_value_t = 1)]
    slots: usize,
    /// Name in the server's worker list (default: host-pid).
    #[arg(long)]
    name: Option<String>,
    /// Seconds between heartbeats (keep well under the server's --lease-seconds).
    #[arg(long, default_value_t = 10.0)]
    heartbeat_every: f64,
    /// Seconds of wall time between checkpoint uploads.
    #[arg(long, default_value_t = 30.0)]
    checkpoint_every: f64,
    /// Seconds between claims while nothing is queued.
    #[arg(long, default_value_t = 2.0)]
    poll_every: f64,
    /// Longest wait between reconnection attempts, s.
    #[arg(long, default_value_t = 30.0)]
    max_backoff: f64,
    /// Solver steps between progress and stop checks.
    #[arg(long, default_value_t = 200)]
    chunk_steps: u64,
    /// Exit after this many seconds with nothing to claim (default: never).
    #[arg(long)]
    idle_exit: Option<f64>,
    #[command(flatten)]
    cache: CacheArgs,
}

/// Large buffers (the neighbour lists, rebuilt again and again while a bed settles) straight
/// from mmap and back to the system when freed. glibc raises its mmap threshold to the size of
/// each large buffer freed, after which a rebuild's new lists come from a heap that does not
/// shrink: preparing the bench bed peaked at 24.0 MB with the default, 19.2 MB with this
/// (running it from the cache: 16.5 MB).
fn large_buffers_from_mmap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; called first thing, before any thread.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
    }
}

/// Parses, runs, and turns an error into one line on stderr and exit status 1: a user's
/// mistake is not a crash, so no stack trace (whatever RUST_BACKTRACE says).
fn main() -> std::process::ExitCode {
    use std::io::IsTerminal;
    large_buffers_from_mmap();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // colour codes only for a terminal, never in a log file
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            spec,
            out,
            threads,
            checkpoint_every,
            resume,
            quiet,
            vtk_every,
            cache,
        } => with_threads(threads, |n| {
            cmd_run(
                &spec,
                &out,
                n,
                checkpoint_every,
                resume.as_deref(),
                quiet,
                vtk_every,
                &cache.cache(),
            )
        }),
        Command::Bench {
            threads,
            steps,
            grains,
            skin,
            preparation,
            lateral,
            prepare,
            place_only,
            spec,
            cache,
        } => with_threads(threads, |n| {
            let base = match spec {
                Some(file) => RunSpec::from_toml(
                    &std::fs::read_to_string(&file)
                        .with_context(|| format!("reading {}", file.display()))?,
                )?,
                None => bench_spec(grains)?,
            };
            let spec = base.with_raw(|r| {
                if let Some(p) = preparation {
                    r.bed.preparation = p;
                }
                if let Some(l) = lateral {
                    r.bed.lateral = l;
                }
            })?;
            if place_only {
                return cmd_place(&spec);
            }
            cmd_bench(spec, n, steps, skin, prepare, &cache.cache())
        }),
        Command::Fit(args) => {
            let code = cmd_fit(args)?;
            if code != 0 {
                std::process::exit(code);
            }
            Ok(())
        }
        Command::Demo {
            quick,
            dir,
            workers,
            port,
            stay,
        } => cmd_demo(demsweep::demo::DemoOptions {
            dir,
            quick,
            workers: workers
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
            port,
            stay,
        }),
        Command::Report { sweep, out, remote } => cmd_report(sweep, &out, &remote),
        Command::Serve(args) => cmd_serve(args),
        Command::Worker(args) => cmd_worker(args),
        Command::Submit {
            file,
            dry_run: true,
            rate,
            cores,
            ..
        } => cmd_plan(&file, rate, cores),
        Command::Submit {
            file,
            recompute,
            remote,
            ..
        } => cmd_submit(&file, recompute, &remote),
        Command::Status { sweep, remote } => cmd_status(sweep, &remote),
        Command::Token { command } => cmd_token(command),
        Command::Table { command } => cmd_table(command),
        Command::Export { command } => cmd_export(command),
    }
}

fn cmd_export(command: ExportCommand) -> Result<()> {
    match command {
        ExportCommand::Bed { spec, out, cache } => {
            let spec = read_spec(&spec)?;
            let (bed, _, _) = settled_bed(&spec, &cache.cache(), false)?;
            let packing = Packing::of_grains(&bed.world.grains_in_box());
            let b = &spec.bed;
            let lo = Vec3::new(-0.5 * b.width, -0.5 * b.length, 0.0);
            let top = packing
                .pos
                .iter()
                .zip(&packing.radius)
                .map(|(p, r)| p.z + r)
                .fold(b.height, f64::max);
            let hi = Vec3::new(0.5 * b.width, 0.5 * b.length, top);
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            write_atomic(&out.join("packing.csv"), packing.to_csv().as_bytes())?;
            write_atomic(
                &out.join("packing.dump"),
                packing.to_liggghts_dump(lo, hi).as_bytes(),
            )?;
            println!(
                "{} grains (phi {:.3}, fill height {:.2} mm, at rest: {}) -> {}/packing.csv, packing.dump",
                packing.len(),
                bed.report.solid_fraction,
                bed.report.fill_height_m * 1e3,
                bed.report.at_rest,
                out.display()
            );
            Ok(())
        }
        ExportCommand::Liggghts {
            spec,
            out,
            with_bed,
            grains,
            cache,
        } => {
            let spec = read_spec(&spec)?;
            let cache = cache.cache();
            let bed = if with_bed {
                Some(settled_bed(&spec, &cache, false)?.0)
            } else {
                cache.load_key(&demsweep::dem::bed::bed_key(&spec, None))
            };
            let grains = grains.or(bed.as_ref().map(|b| b.world.grains.len()));
            let packing = bed
                .as_ref()
                .filter(|_| with_bed)
                .map(|b| Packing::of_grains(&b.world.grains_in_box()));
            let files = demsweep::export::liggghts_decks(&spec, packing.as_ref(), grains);
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            for f in &files {
                write_atomic(&out.join(&f.name), f.text.as_bytes())?;
            }
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                let run = out.join("run.sh");
                std::fs::set_permissions(&run, std::fs::Permissions::from_mode(0o755))
                    .with_context(|| format!("chmod {}", run.display()))?;
            }
            let names: Vec<&str> = files.iter().map(|f| f.name.as_str()).collect();
            println!(
                "LIGGGHTS decks ({} grains{}) -> {}: {}",
                grains.unwrap_or_else(|| grain_count(&spec)),
                if packing.is_some() {
                    ", from demsweep's settled bed"
                } else {
                    ", poured by LIGGGHTS"
                },
                out.display(),
                names.join(", ")
            );
            println!(
                "run them: cd {} && ./run.sh   (RANKS=2 ./run.sh for 2 MPI ranks)",
                out.display()
            );
            Ok(())
        }
    }
}

// ----------------------------------------------------------------------------- service

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

fn seconds(name: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .with_context(|| format!("--{name} must be a number of seconds >= 0"))
}

fn cmd_serve(a: ServeArgs) -> Result<()> {
    let lease = seconds("lease-seconds", a.lease_seconds)?;
    if lease.is_zero() {
        bail!("--lease-seconds must be > 0");
    }
    if a.max_checkpoint_bytes >= demsweep::api::SQLITE_MAX_BLOB {
        bail!(
            "--max-checkpoint-bytes must be below SQLite's blob limit of {} bytes",
            demsweep::api::SQLITE_MAX_BLOB
        );
    }
    for (flag, v) in [
        ("--max-grains-per-run", a.max_grains_per_run),
        ("--max-particle-steps-per-run", a.max_particle_steps_per_run),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{flag} must be a finite number > 0");
        }
    }
    let cfg = demsweep::api::ServerConfig {
        db: a.db,
        listen: a.listen,
        lease_ms: lease.as_millis() as i64,
        max_attempts: a.max_attempts.max(1),
        max_runs_per_sweep: a.max_runs_per_sweep,
        max_body_bytes: a.max_body_bytes,
        max_checkpoint_bytes: a.max_checkpoint_bytes,
        max_grains_per_run: a.max_grains_per_run,
        max_particle_steps_per_run: a.max_particle_steps_per_run,
        max_sweep_bytes: a.max_sweep_bytes,
    };
    runtime()?.block_on(demsweep::api::serve(cfg))?;
    Ok(())
}

fn cmd_worker(a: WorkerArgs) -> Result<()> {
    let token = a
        .remote
        .token
        .clone()
        .context("a worker needs --token (or DEMSWEEP_TOKEN)")?;
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let cfg = demsweep::worker::WorkerConfig {
        server: a.remote.server.clone(),
        token,
        threads,
        slots: a.slots.max(1),
        name: a.name.unwrap_or_else(demsweep::worker::default_name),
        heartbeat_every: seconds("heartbeat-every", a.heartbeat_every)?
            .max(Duration::from_millis(50)),
        checkpoint_every: a.checkpoint_every,
        poll_every: seconds("poll-every", a.poll_every)?,
        max_backoff: seconds("max-backoff", a.max_backoff)?,
        bed_cache: a.cache.bed_cache.clone().unwrap_or_else(default_bed_cache),
        chunk_steps: a.chunk_steps.max(1),
        idle_exit: a.idle_exit.map(|s| seconds("idle-exit", s)).transpose()?,
    };
    runtime()?.block_on(demsweep::worker::run_worker(cfg))?;
    Ok(())
}

fn client(remote: &RemoteArgs) -> Result<demsweep::client::ApiClient> {
    Ok(demsweep::client::ApiClient::new(
        &remote.server,
        remote.token.clone(),
    )?)
}

/// Particle-steps per second of a whole penetration on one core: `demsweep bench --threads 1`
/// gave 7.23 M on 2026-12-17 (an idle machine), and a whole penetration runs at 0.84 of the
/// bench rate (docs/performance.md).
const PENETRATION_RATE_PER_CORE: f64 = 6.0e6;

fn cmd_plan(file: &Path, rate: f64, cores: usize) -> Result<()> {
    anyhow::ensure!(
        rate.is_finite() && rate > 0.0,
        "--rate must be a positive number"
    );
    anyhow::ensure!(cores >= 1, "--cores must be at least 1");
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let sweep = demsweep::sweep::SweepSpec::from_toml(&text)?;
    let runs = sweep.expand(demsweep::sweep::DEFAULT_MAX_RUNS)?;
    let plan = demsweep::sweep::Plan::of(&runs);
    let hours = |ps: f64| ps / rate / cores as f64 / 3600.0;
    println!("run\tgrains\tpenetration_steps\tparticle_steps\thours_one_core\tparams");
    for ((i, c), r) in plan.runs.iter().zip(&runs) {
        let params: Vec<String> = r.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
        println!(
            "{i}\t{:.0}\t{:.0}\t{:.3e}\t{:.2}\t{}",
            c.grains,
            c.penetration_steps,
            c.particle_steps,
            c.particle_steps / rate / 3600.0,
            params.join(" ")
        );
    }
    println!(
        "{} runs, {} beds: {:.2e} particle-steps ({:.2e} penetrating, {:.2e} settling), \
         about {:.1} hours on {cores} cores at {:.2e} particle-steps/s per core",
        runs.len(),
        plan.beds,
        plan.total_particle_steps(),
        plan.penetration_particle_steps,
        plan.settle_particle_steps,
        hours(plan.total_particle_steps()),
        rate
    );
    Ok(())
}

fn cmd_submit(file: &Path, recompute: bool, remote: &RemoteArgs) -> Result<()> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let c = client(remote)?;
    let id = runtime()?.block_on(demsweep::client::submit(&c, &text, recompute))?;
    println!("{id}");
    Ok(())
}

fn cmd_status(sweep: i64, remote: &RemoteArgs) -> Result<()> {
    let c = client(remote)?;
    println!(
        "{}",
        runtime()?.block_on(demsweep::client::status(&c, sweep))?
    );
    Ok(())
}

fn cmd_token(command: TokenCommand) -> Result<()> {
    use demsweep::store::{now_ms, Store};
    let rt = runtime()?;
    match command {
        TokenCommand::Create {
            db,
            role,
            label,
            expires_in,
        } => {
            let expires_at = expires_in.map(|d| now_ms() + d.as_millis() as i64);
            let (_, token) = rt.block_on(async {
                let store = Store::open(&db).await?;
                let t = store
                    .create_token(role.into(), label.as_deref(), expires_at)
                    .await;
                store.close().await;
                t
            })?;
            println!("{token}");
        }
        TokenCommand::List { db } => {
            let rows = rt.block_on(async {
                let store = Store::open(&db).await?;
                let t = store.list_tokens().await;
                store.close().await;
                t
            })?;
            let now = now_ms();
            let when = |ms: i64| {
                let d = (ms - now) as f64 / 86_400_000.0;
                if d >= 0.0 {
                    format!("in {d:.1} d")
                } else {
                    format!("{:.1} d ago", -d)
                }
            };
            println!("id\trole\tlabel\ttoken\tcreated\texpires\tstate");
            for t in rows {
                let state = match (t.revoked_at, t.expires_at) {
                    (Some(r), _) => format!("revoked {}", when(r)),
                    (None, Some(e)) if e <= now => "expired".to_string(),
                    _ => "valid".to_string(),
                };
                println!(
                    "{}\t{}\t{}\t{}\t{}\t{}\t{}",
                    t.id,
                    t.role,
                    t.label.as_deref().unwrap_or("-"),
                    t.hint.map_or("-".to_string(), |h| format!("{h}…")),
                    when(t.created_at),
                    t.expires_at.map_or("never".to_string(), when),
                    state
                );
            }
        }
        TokenCommand::Revoke { db, id } => {
            rt.block_on(async {
                let store = Store::open(&db).await?;
                let t = store.revoke_token(id).await;
                store.close().await;
                t
            })?;
            println!("token {id} revoked");
        }
    }
    Ok(())
}

fn cmd_table_k_mu_sweep(sweep: i64, format: &str, remote: &RemoteArgs) -> Result<()> {
    let c = client(remote)?;
    let table = runtime()?.block_on(demsweep::client::k_mu_table(&c, sweep, format))?;
    print!("{table}");
    if !table.ends_with('\n') {
        println!();
    }
    Ok(())
}

/// Runs `f` on a rayon pool of `threads` (default: all cores).
fn with_threads<T>(threads: Option<usize>, f: impl FnOnce(usize) -> Result<T> + Send) -> Result<T>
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

/// Reads a run spec: TOML, or JSON when the file name ends in `.json`.
/// Reads a run spec (TOML, or JSON for `.json`; a folder means its `spec.json`). A relative
/// `bed.packing` is taken relative to the spec file's folder.
fn read_spec(path: &Path) -> Result<RunSpec> {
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

fn bar(len: u64, template: &str, quiet: bool) -> ProgressBar {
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
fn settled_bed(
    spec: &RunSpec,
    cache: &BedCache,
    quiet: bool,
) -> Result<(demsweep::dem::bed::Bed, BedSource, f64)> {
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

#[allow(clippy::too_many_arguments)]
fn cmd_run(
    spec_path: &Path,
    out: &Path,
    threads: usize,
    checkpoint_every: Option<f64>,
    resume: Option<&Path>,
    quiet: bool,
    vtk_every: Option<f64>,
    cache: &BedCache,
) -> Result<()> {
    let spec = read_spec(spec_path)?;
    if vtk_every.is_some_and(|e| !(e.is_finite() && e > 0.0)) {
        bail!("--vtk-every must be a positive intruder travel in m");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let resume_bytes = match resume {
        Some(p) => Some((
            p,
            std::fs::read(p).with_context(|| format!("reading {}", p.display()))?,
        )),
        None => None,
    };
    let (bed, bed_source, bed_wall_s) = settled_bed(&spec, cache, quiet)?;
    let mut vtk = match vtk_every {
        Some(every) => {
            let mut series = VtkSeries::new(out, every, resume_bytes.is_some())?;
            if resume_bytes.is_none() {
                series.start(&spec, &bed)?;
            }
            Some(series)
        }
        None => None,
    };
    let mut vtk_error = None;
    let pb = bar(
        0,
        "{bar:40} depth {msg} [{elapsed_precise}, ETA {eta_precise}]",
        quiet,
    );
    let checkpoint_path = out.join("checkpoint.bin");
    let outcome = run_penetration(
        &spec,
        bed,
        RunOptions {
            restart_on_bad_checkpoint: false,
            checkpoint_every,
            checkpoint_path: Some(checkpoint_path.clone()),
            resume: resume_bytes,
            chunk_steps: 500,
        },
        |p, pen| {
            pb.set_length(p.steps_total);
            pb.set_position(p.steps_done);
            pb.set_message(format!(
                "{:.2} / {:.2} mm",
                p.depth_m * 1e3,
                p.target_depth_m * 1e3
            ));
            if let Some(Err(e)) = vtk.as_mut().map(|v| v.observe(pen)) {
                vtk_error = Some(e);
                return Control::Stop;
            }
            Control::Continue
        },
    );
    if let Some(e) = vtk_error {
        return Err(e).context("writing the VTK files");
    }
    let outcome = outcome?;
    if let Some(v) = &vtk {
        tracing::info!(frames = v.frames().len(), dir = %out.join("vtk").display(), "VTK frames written");
    }
    pb.finish_and_clear();
    let record = RunRecord {
        metrics: outcome.metrics,
        wall_s: outcome.wall_s,
        particle_steps_per_s: outcome.particle_steps_per_s,
        threads,
        bed_source,
        bed_wall_s,
        resumed: outcome.resumed,
    };
    let fit = write_run_dir(out, &spec, &outcome.curve, &record)?;
    let _ = std::fs::remove_file(&checkpoint_path);
    let m = &record.metrics;
    if m.inertial_warning {
        tracing::warn!(
            inertial_number = m.inertial_number,
            "inertial number above 1e-3: the penetration is not quasistatic"
        );
    }
    let last = outcome.curve.samples.last().copied().unwrap_or_default();
    let fit_text = match (fit["h0_over_r"].as_f64(), fit["k_lg"].as_f64()) {
        (Some(h0), Some(k)) => format!("h0/R {h0:.3}, K {k:.3}"),
        _ => format!("no fit ({})", fit["error"].as_str().unwrap_or("?")),
    };
    println!(
        "done: {} grains (phi {:.3}), {} steps in {:.1} s ({:.2e} particle-steps/s, {} threads), {} samples, F_bottom {:.3} N at h = {:.1} mm, {fit_text}, I = {:.1e} -> {}",
        m.grains,
        m.solid_fraction,
        m.steps,
        record.wall_s,
        record.particle_steps_per_s,
        threads,
        outcome.curve.len(),
        last.f_bottom_n,
        last.depth_m * 1e3,
        m.inertial_number,
        out.display()
    );
    Ok(())
}

/// The standard bench bed (the bed of `shared/peers/liggghts`): 80 × 80 mm box, fill 53.5 mm,
/// Table 1 material; a wider box of the same kind for `grains`.
fn bench_spec(grains: Option<usize>) -> Result<RunSpec> {
    let base = RunSpec::from_toml(include_str!("../jobs/bench.toml"))?;
    let Some(target) = grains else {
        return Ok(base);
    };
    let scale = (target as f64 / grain_count(&base) as f64).sqrt();
    Ok(base.with_raw(|r| {
        r.bed.width = 0.08 * scale;
        r.bed.length = 0.08 * scale;
    })?)
}

/// `demsweep bench --place-only`: the advancing front's placement alone (sequential).
fn cmd_place(spec: &RunSpec) -> Result<()> {
    let b = &spec.bed;
    let t0 = Instant::now();
    let g = demsweep::dem::bed::front_grains(spec, b.height);
    let wall = t0.elapsed().as_secs_f64();
    let n = g.len();
    let volume: f64 = g
        .radius
        .iter()
        .map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3))
        .sum();
    let top = (0..n)
        .map(|i| g.pos[i].z + g.radius[i])
        .fold(0.0f64, f64::max);
    println!(
        "placement: box {} x {} m, fill to {} m, {} sides: grains={n} placement_s={wall:.2} \
         grains_per_s={:.0} solid_fraction={:.4} (over the placed height {top:.4} m) \
         memory_estimate_gb={:.2}",
        b.width,
        b.length,
        b.height,
        spec.raw().bed.lateral,
        n as f64 / wall,
        volume / (b.width * b.length * top),
        n as f64 * demsweep::dem::BYTES_PER_GRAIN / 1e9
    );
    Ok(())
}

fn cmd_bench(
    spec: RunSpec,
    threads: usize,
    steps: u64,
    skin: Option<f64>,
    prepare: bool,
    cache: &BedCache,
) -> Result<()> {
    // checked by the spec's rules (positive, at most bed.d_max) before any work
    let timed = match skin {
        Some(s) => spec.with_raw(|r| r.solver.skin = s)?,
        None => spec.clone(),
    };
    let bed = if prepare {
        let t0 = Instant::now();
        let builder = demsweep::dem::bed::BedBuilder::new(&spec);
        let placement = t0.elapsed().as_secs_f64();
        let bed = builder.build();
        let total = t0.elapsed().as_secs_f64();
        let r = &bed.report;
        println!(
            "preparation={} lateral={} grains={} placement_s={placement:.2} \
             settle_s={:.2} prepare_s={total:.2} settle_steps={} \
             solid_fraction={:.4} fill_height_m={:.5} wall_weight_share={:.4} at_rest={}",
            r.preparation,
            spec.raw().bed.lateral,
            r.grains,
            total - placement,
            r.settle_steps,
            r.solid_fraction,
            r.fill_height_m,
            r.wall_weight_share,
            r.at_rest
        );
        bed
    } else {
        settled_bed(&spec, cache, false)?.0
    };
    let mut world = bed.world;
    if world.skin != timed.solver.skin {
        world.skin = timed.solver.skin;
        world.rebuild_now();
    }
    let n = world.grains.len();
    world.run(100.min(steps)); // warm-up
    let rebuilds_before = world.rebuilds;
    let t0 = Instant::now();
    world.run(steps);
    let wall = t0.elapsed().as_secs_f64();
    let rate = n as f64 * steps as f64 / wall;
    println!("solver={SOLVER_VERSION}");
    println!(
        "grains={n} steps={steps} threads={threads} dt_s={:e} skin_m={}",
        world.dt, world.skin
    );
    println!(
        "wall_s={wall:.3} listed_pairs={} closed_pairs={} list_reach={} rebuilds={} \
         state_bytes_per_grain={:.0}",
        world.listed_pairs(),
        world.closed_pair_contacts(),
        world.list_reach(),
        world.rebuilds - rebuilds_before,
        world.heap_bytes() as f64 / n as f64
    );
    let ranges: Vec<String> = world.range_sizes().iter().map(|r| r.to_string()).collect();
    println!("range_grains={}", ranges.join(","));
    println!("particle_steps_per_s={rate:.0}");
    Ok(())
}

#[derive(clap::Args)]
struct FitArgs {
    /// The curve (curve.csv of a run).
    curve: PathBuf,
    /// The run's spec (TOML or the run folder's spec.json).
    #[arg(long)]
    spec: PathBuf,
    /// linear (F* against x), semilog (lg F* against x) or loglog (lg F* against lg x).
    #[arg(long, default_value = "linear")]
    model: String,
    /// Where h = 0 is: surface (the mean free surface) or contact (first bottom force).
    #[arg(long, default_value = "surface")]
    origin: String,
    /// Fit only samples with x = h/R̃ at least this.
    #[arg(long)]
    x_min: Option<f64>,
    /// Fit only samples with x = h/R̃ at most this.
    #[arg(long)]
    x_max: Option<f64>,
    /// The bed's solid fraction φ for the bulk basis (default: run.json beside the curve).
    #[arg(long)]
    solid_fraction: Option<f64>,
    /// Also draw the normalised curve with its fit (.svg or .png).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Also draw the lateral forces with their power laws (.svg or .png).
    #[arg(long)]
    plot_lateral: Option<PathBuf>,
}

/// `demsweep fit`: prints the fit, or `{"error": …}` and returns exit status 3.
fn cmd_fit(a: FitArgs) -> Result<i32> {
    let spec = read_spec(&a.spec)?;
    let text = std::fs::read_to_string(&a.curve)
        .with_context(|| format!("reading {}", a.curve.display()))?;
    let fail = |reason: String| {
        println!("{}", serde_json::json!({ "error": reason }));
        Ok(3)
    };
    let curve = match Curve::from_csv(&text) {
        Ok(c) => c,
        Err(e) => return fail(format!("{}: {e}", a.curve.display())),
    };
    let solid_fraction = a.solid_fraction.or_else(|| {
        let run_json = a.curve.parent()?.join("run.json");
        let record: RunRecord =
            serde_json::from_str(&std::fs::read_to_string(run_json).ok()?).ok()?;
        Some(record.metrics.solid_fraction)
    });
    let options = (|| {
        Ok::<_, demsweep::analysis::AnalysisError>(FitOptions {
            model: a.model.parse()?,
            origin: a.origin.parse()?,
            x_min: a.x_min,
            x_max: a.x_max,
            ..FitOptions::default()
        })
    })();
    let fitted = options.and_then(|opts| {
        let norm = Normalisation::from_spec(&spec, solid_fraction)?;
        fit_curve(&curve, &norm, &opts).map(|f| (f, norm))
    });
    let (fit, norm) = match fitted {
        Ok(x) => x,
        Err(e) => return fail(e.to_string()),
    };
    println!("{}", serde_json::to_string_pretty(&fit)?);
    if let Some(p) = &a.plot {
        plot_curve_fit(p, &curve, &norm, &fit)
            .with_context(|| format!("plotting {}", p.display()))?;
    }
    if let Some(p) = &a.plot_lateral {
        plot_lateral(p, &curve, &fit).with_context(|| format!("plotting {}", p.display()))?;
    }
    Ok(0)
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

/// Prints a table in the format asked for.
fn print_table(
    format: &str,
    md: impl FnOnce() -> String,
    csv: impl FnOnce() -> String,
    json: impl FnOnce() -> Result<String>,
) -> Result<()> {
    match format {
        "md" => print!("{}", md()),
        "csv" => print!("{}", csv()),
        "json" => println!("{}", json()?),
        other => bail!("--format must be md, csv or json, not {other:?}"),
    }
    Ok(())
}

fn cmd_table(command: TableCommand) -> Result<()> {
    match command {
        TableCommand::KMu {
            sweep: Some(id),
            format,
            remote,
            ..
        } => cmd_table_k_mu_sweep(id, &format, &remote),
        TableCommand::KMu {
            dirs, format, plot, ..
        } => {
            let t = k_mu_table(&run_summaries(&dirs)?);
            print_table(
                &format,
                || t.to_markdown(),
                || t.to_csv(),
                || Ok(t.to_json()?),
            )?;
            if let Some(p) = plot {
                plot_k_mu(&p, &t, Basis::Bulk)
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
        } => {
            let t: demsweep::analysis::FieldTable = match sweep {
                Some(id) => {
                    let c = client(&remote)?;
                    let path = format!(
                        "/api/v1/tables/field?sweep={id}&field={}&format=json",
                        demsweep::client::query_value(&field)
                    );
                    let text = runtime()?.block_on(c.get_text(&path, "application/json"))?;
                    serde_json::from_str(&text).context("the server's field table")?
                }
                None => field_table(&run_summaries(&dirs)?, &field),
            };
            if let Some(path) = &plot {
                plot_field(path, &t, x_scale, x_label.as_deref().unwrap_or(&field))?;
            }
            print_table(
                &format,
                || t.to_markdown(),
                || t.to_csv(),
                || Ok(t.to_json()?),
            )
        }
    }
}

fn cmd_demo(opts: demsweep::demo::DemoOptions) -> Result<()> {
    let o = runtime()?.block_on(demsweep::demo::run_demo(opts))?;
    println!("\nK(μ) of sweep {} (beside the paper's Eq. 10):\n", o.sweep);
    println!("{}", o.k_mu_markdown);
    println!("report: {}", o.report.display());
    println!(
        "dashboard: {}/ (while a server runs on that database: demsweep demo --stay)",
        o.url
    );
    println!("demo finished in {:.0} s", o.wall_s);
    Ok(())
}

fn cmd_report(sweep: i64, out: &Path, remote: &RemoteArgs) -> Result<()> {
    let c = client(remote)?;
    let data = runtime()?.block_on(demsweep::client::sweep_report_data(&c, sweep))?;
    let files = demsweep::report::sweep::write_sweep_report(out, &data)?;
    println!("{}", files.html.display());
    Ok(())
}
