//! The service's commands: `serve`, `worker`, `submit` (and its `--dry-run` plan), `status`,
//! `fetch` and `token`.

use super::{client, runtime, seconds, CacheArgs, RemoteArgs};
use anyhow::{bail, Context, Result};
use demsweep::runner::{default_bed_cache, write_run_dir};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// The SQLite database file (created if missing; migrations applied at start).
    #[arg(long)]
    pub db: PathBuf,
    /// Address to listen on (loopback unless told otherwise).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub listen: std::net::SocketAddr,
    /// Lease duration, s: a worker silent this long loses its run.
    #[arg(long, default_value_t = 60.0)]
    pub lease_seconds: f64,
    /// Failed attempts after which a run is failed with its last error (a worker's `fail`
    /// and an expired lease, a worker lost without a word, both count).
    #[arg(long, default_value_t = 3)]
    pub max_attempts: i64,
    /// Longest one attempt of a run may take, hours: a run still leased after it is failed
    /// for good with that reason at its next heartbeat (a worker stuck on an absurd run
    /// cannot hold its slot forever).
    #[arg(long, default_value_t = 720.0)]
    pub max_run_hours: f64,
    /// Largest grid accepted.
    #[arg(long, default_value_t = demsweep::sweep::DEFAULT_MAX_RUNS)]
    pub max_runs_per_sweep: usize,
    /// Largest JSON body, bytes.
    #[arg(long, default_value_t = 1 << 20)]
    pub max_body_bytes: usize,
    /// Largest checkpoint upload, bytes (at most SQLite's blob limit, 1e9).
    #[arg(long, default_value_t = 512 << 20)]
    pub max_checkpoint_bytes: usize,
    /// Largest bed a run may have, grains (about 1.5 kB of worker memory each); bigger
    /// specs are refused at submit.
    #[arg(long, default_value_t = 2e6)]
    pub max_grains_per_run: f64,
    /// Largest grains x penetration steps a run may take (a paper-size run is ~3e12).
    #[arg(long, default_value_t = 1e13)]
    pub max_particle_steps_per_run: f64,
    /// Largest total one sweep stores, bytes: its distinct run specs (each stored once, by
    /// hash) and about 256 bytes per run row.
    #[arg(long, default_value_t = 64 << 20)]
    pub max_sweep_bytes: usize,
}

#[derive(clap::Args)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub remote: RemoteArgs,
    /// Solver threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Runs at a time (they share the threads).
    #[arg(long, default_value_t = 1)]
    pub slots: usize,
    /// Name in the server's worker list (default: host-pid).
    #[arg(long)]
    pub name: Option<String>,
    /// Seconds between heartbeats (keep well under the server's --lease-seconds).
    #[arg(long, default_value_t = 10.0)]
    pub heartbeat_every: f64,
    /// Seconds of wall time between checkpoint uploads.
    #[arg(long, default_value_t = 30.0)]
    pub checkpoint_every: f64,
    /// Seconds between claims while nothing is queued.
    #[arg(long, default_value_t = 2.0)]
    pub poll_every: f64,
    /// Longest wait between reconnection attempts, s.
    #[arg(long, default_value_t = 30.0)]
    pub max_backoff: f64,
    /// Solver steps between progress and stop checks.
    #[arg(long, default_value_t = 200)]
    pub chunk_steps: u64,
    /// Exit after this many seconds with nothing to claim (default: never).
    #[arg(long)]
    pub idle_exit: Option<f64>,
    #[command(flatten)]
    pub cache: CacheArgs,
}

/// Post a sweep (TOML) to a server; prints the sweep id.
#[derive(clap::Args)]
pub struct SubmitArgs {
    /// The sweep spec (TOML: name, base, grid, recompute).
    pub file: PathBuf,
    /// Simulate even parameter points that already have a result.
    #[arg(long)]
    pub recompute: bool,
    /// Submit nothing: print each run's grains, steps and particle-steps, the beds to
    /// settle, and the time at --rate.
    #[arg(long)]
    pub dry_run: bool,
    /// With --dry-run: particle-steps per second of one worker thread (default: the
    /// 2026-12-17 measurement of a whole penetration on one core, docs/performance.md).
    #[arg(long, default_value_t = PENETRATION_RATE_PER_CORE)]
    pub rate: f64,
    /// With --dry-run: cores working on the sweep at once.
    #[arg(long, default_value_t = 2)]
    pub cores: usize,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// Runs of a sweep by state, progress and ETA.
#[derive(clap::Args)]
pub struct StatusArgs {
    /// The sweep id.
    pub sweep: i64,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// Fetch a finished run from a server as a run folder (spec.json, curve.csv, run.json,
/// fit.json) that `demsweep fit` and `demsweep table` read.
#[derive(clap::Args)]
pub struct FetchArgs {
    /// The run id (`demsweep status`, `GET /runs?sweep=ID`).
    pub run: i64,
    /// Output folder (created; its run files are replaced).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// `demsweep fetch`: the served run written as a local run folder. The fit is computed again
/// from the served curve with the same defaults as the server's, so `fit.json` matches the
/// server's fit.
pub fn exec_fetch(a: FetchArgs) -> Result<()> {
    let c = client(&a.remote)?;
    let served = runtime()?.block_on(demsweep::client::served_run(&c, a.run))?;
    let record = served
        .run
        .metrics
        .with_context(|| format!("run {} came without its run.json", a.run))?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    write_run_dir(&a.out, &served.spec, &served.curve, &record)?;
    println!(
        "run {} ({} samples, {} grains) -> {}",
        a.run,
        served.curve.len(),
        record.metrics.grains,
        a.out.display()
    );
    Ok(())
}

#[derive(clap::Subcommand)]
pub enum TokenCommand {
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
pub enum RoleArg {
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

/// `demsweep serve`.
pub fn exec_serve(a: ServeArgs) -> Result<()> {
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
    if !(a.max_run_hours.is_finite() && a.max_run_hours > 0.0) {
        bail!("--max-run-hours must be a finite number > 0");
    }
    let cfg = demsweep::api::ServerConfig {
        max_run_ms: (a.max_run_hours * 3.6e6) as i64,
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

/// `demsweep worker`.
pub fn exec_worker(a: WorkerArgs) -> Result<()> {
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

/// Particle-steps per second of a whole penetration on one core: `demsweep bench --threads 1`
/// gave 7.23 M on 2026-12-17 (an idle machine), and a whole penetration runs at 0.84 of the
/// bench rate (docs/performance.md).
const PENETRATION_RATE_PER_CORE: f64 = 6.0e6;

fn plan(file: &Path, rate: f64, cores: usize) -> Result<()> {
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
    if let Some(r) = &sweep.replicates {
        // the worst case: every point runs to max seeds
        let worst: Vec<demsweep::sweep::SweepRun> = (0..sweep.run_count())
            .flat_map(|p| (0..r.max).map(move |i| (p, i)))
            .map(|(p, i)| sweep.replicate(p, i, &[]))
            .collect::<Result<_, _>>()?;
        let w = demsweep::sweep::Plan::of(&worst);
        println!(
            "replicates ({} within ±{}% at 95%, {}–{} seeds a point): the {} runs above first, \
             at worst {} runs, {} beds: {:.2e} particle-steps, about {:.1} hours on {cores} cores",
            r.target.name(),
            r.rel_ci * 100.0,
            r.min,
            r.max,
            runs.len(),
            worst.len(),
            w.beds,
            w.total_particle_steps(),
            hours(w.total_particle_steps()),
        );
    }
    if let Some(r) = &sweep.refine {
        // the added values lie inside the axis' range: each costs about the grid's mean run
        let seeds = sweep.replicates.map_or(1, |r| r.max);
        let worst = sweep.lines() * r.max_points * seeds;
        let per_run = plan.total_particle_steps() / runs.len().max(1) as f64;
        println!(
            "refine ({} to {} values): at worst {} runs ({} lines × {} values × {} seeds), \
             about {:.2e} particle-steps at the grid's mean run, about {:.1} hours on {cores} cores",
            r.axis,
            r.max_points,
            worst,
            sweep.lines(),
            r.max_points,
            seeds,
            per_run * worst as f64,
            hours(per_run * worst as f64),
        );
    }
    Ok(())
}

/// `demsweep submit`: posts the sweep, or with `--dry-run` prints its plan.
pub fn exec_submit(a: SubmitArgs) -> Result<()> {
    if a.dry_run {
        return plan(&a.file, a.rate, a.cores);
    }
    let (file, recompute, remote) = (&a.file, a.recompute, &a.remote);
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let c = client(remote)?;
    let id = runtime()?.block_on(demsweep::client::submit(&c, &text, recompute))?;
    println!("{id}");
    Ok(())
}

/// `demsweep status`.
pub fn exec_status(a: StatusArgs) -> Result<()> {
    let (sweep, c) = (a.sweep, client(&a.remote)?);
    println!(
        "{}",
        runtime()?.block_on(demsweep::client::status(&c, sweep))?
    );
    Ok(())
}

/// `demsweep token create|list|revoke`.
pub fn exec_token(command: TokenCommand) -> Result<()> {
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
