//! The worker daemon (README "The service"): lease a run over HTTP, simulate it, heartbeat,
//! upload checkpoints, send back the curve.
//!
//! The solver runs on a rayon pool of `--threads` inside `spawn_blocking`, never on the
//! async threads. Progress and checkpoints leave the solver through a channel; a cancel
//! (from a heartbeat) or a shutdown (SIGTERM) reaches it through atomic flags read in the
//! observer, which then returns [`Control::Stop`]. On SIGTERM the observer takes a final
//! checkpoint, the daemon uploads it, gives the lease back and exits.

use crate::client::{ApiClient, ClientError};
use crate::dem::penetration::Progress;
use crate::protocol::{self, ClaimRequest, CompleteRequest, HeartbeatAction, Lease};
use crate::runner::{run_penetration, BedCache, Control, RunError, RunOptions};
use crate::spec::RunSpec;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Errors that stop the daemon.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Client(#[from] ClientError),
    #[error("thread pool: {0}")]
    Pool(String),
}

/// `demsweep worker` flags.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    pub server: String,
    pub token: String,
    /// Solver threads (one rayon pool shared by the slots).
    pub threads: usize,
    /// Runs at a time.
    pub slots: usize,
    /// Name shown in `/api/v1/workers` (default host-pid).
    pub name: String,
    pub heartbeat_every: Duration,
    /// Upload a checkpoint at most this often, s of wall time.
    pub checkpoint_every: f64,
    /// Wait between claims when nothing is queued.
    pub poll_every: Duration,
    /// Longest wait between reconnection attempts.
    pub max_backoff: Duration,
    pub bed_cache: PathBuf,
    /// Steps between two observer calls (progress, checkpoint and stop checks).
    pub chunk_steps: u64,
    /// Exit when nothing was claimable for this long (None: run forever).
    pub idle_exit: Option<Duration>,
}

/// This host's name and our pid, for the default worker name.
pub fn default_name() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "worker".into());
    format!("{host}-{}", std::process::id())
}

struct Shared {
    cfg: WorkerConfig,
    client: ApiClient,
    pool: Arc<rayon::ThreadPool>,
    cache: BedCache,
    /// Set on SIGTERM/SIGINT: finish nothing new, checkpoint, release, exit.
    stop: Arc<AtomicBool>,
}

/// Runs the daemon until SIGTERM/SIGINT (or `idle_exit`).
pub async fn run_worker(cfg: WorkerConfig) -> Result<(), WorkerError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads.max(1))
        .build()
        .map_err(|e| WorkerError::Pool(e.to_string()))?;
    let shared = Arc::new(Shared {
        client: ApiClient::new(&cfg.server, Some(cfg.token.clone()))?,
        cache: BedCache::new(cfg.bed_cache.clone()),
        pool: Arc::new(pool),
        stop: Arc::new(AtomicBool::new(false)),
        cfg,
    });
    {
        let stop = shared.stop.clone();
        tokio::spawn(async move {
            crate::api::shutdown_signal().await;
            tracing::info!("signal: checkpointing, giving leases back, exiting");
            stop.store(true, Ordering::SeqCst);
        });
    }
    tracing::info!(name = %shared.cfg.name, server = %shared.cfg.server, threads = shared.cfg.threads, slots = shared.cfg.slots, "worker started");
    warn_on_other_solver(&shared.client).await;
    let mut tasks = Vec::new();
    for slot in 0..shared.cfg.slots.max(1) {
        let s = shared.clone();
        tasks.push(tokio::spawn(async move { slot_loop(s, slot).await }));
    }
    for t in tasks {
        let _ = t.await;
    }
    tracing::info!("worker stopped");
    Ok(())
}

/// A server of another build queues its runs for its own solver version, which this worker
/// does not claim (`ClaimRequest::solver_versions`): say so at start, or the worker would
/// only look idle.
async fn warn_on_other_solver(client: &ApiClient) {
    match client.health().await {
        Ok(h) if h.solver_versions != crate::dem::solver_versions() => {
            tracing::warn!(
                server_solvers = %h.solver_versions.join(", "),
                worker_solvers = %crate::dem::solver_versions().join(", "),
                "the server's solver versions are not this worker's: only runs queued for this worker's versions will be claimed"
            );
        }
        Ok(_) => {}
        Err(e) => tracing::warn!(error = %e, "cannot read the server's /healthz"),
    }
}

/// Sleeps `d`, waking early on shutdown. Returns whether we are stopping.
async fn nap(s: &Shared, d: Duration) -> bool {
    let end = Instant::now() + d;
    while Instant::now() < end {
        if s.stop.load(Ordering::SeqCst) {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(100).min(end - Instant::now())).await;
    }
    s.stop.load(Ordering::SeqCst)
}

async fn slot_loop(s: Arc<Shared>, slot: usize) {
    let mut backoff = Duration::from_millis(250);
    let mut idle_since = Instant::now();
    let body = ClaimRequest {
        worker: s.cfg.name.clone(),
        slots: s.cfg.slots as i64,
        threads: s.cfg.threads as i64,
        solver_versions: Some(crate::dem::solver_versions()),
    };
    while !s.stop.load(Ordering::SeqCst) {
        match s.client.claim(&body).await {
            Err(e) => {
                tracing::warn!(slot, error = %e, retry_in_s = backoff.as_secs_f64(), "cannot claim");
                if nap(&s, backoff).await {
                    break;
                }
                backoff = (backoff * 2).min(s.cfg.max_backoff);
            }
            Ok(None) => {
                backoff = Duration::from_millis(250);
                if s.cfg.idle_exit.is_some_and(|d| idle_since.elapsed() >= d) {
                    tracing::info!(slot, "idle: exiting");
                    break;
                }
                if nap(&s, s.cfg.poll_every).await {
                    break;
                }
            }
            Ok(Some(lease)) => {
                backoff = Duration::from_millis(250);
                run_lease(&s, slot, lease).await;
                idle_since = Instant::now();
            }
        }
    }
}

enum Msg {
    Progress(Progress, Option<f64>),
    Checkpoint(Vec<u8>, u64),
}

/// The solver's answer, from the blocking side.
type SolverResult = Result<(crate::runner::RunOutcome, RunRecordParts), RunError>;

struct RunRecordParts {
    bed_source: crate::runner::BedSource,
    bed_wall_s: f64,
}

async fn run_lease(s: &Arc<Shared>, slot: usize, lease: Lease) {
    let run_id = lease.run_id;
    let token = lease.lease;
    let spec = match RunSpec::from_raw(lease.spec) {
        Ok(spec) => spec,
        Err(e) => {
            report_failure(s, &token, &format!("invalid spec from the server: {e}")).await;
            return;
        }
    };
    let checkpoint = if lease.has_checkpoint {
        match s.client.checkpoint(&token).await {
            Ok(b) => Some(b),
            Err(e) => {
                tracing::warn!(run = run_id, error = %e, "cannot download the checkpoint: starting over");
                None
            }
        }
    } else {
        None
    };
    tracing::info!(slot, run = run_id, resume = checkpoint.is_some(), "running");

    let cancel = Arc::new(AtomicBool::new(false));
    let (tx, mut rx) = mpsc::unbounded_channel::<Msg>();
    let handle = {
        let s = s.clone();
        let cancel = cancel.clone();
        let spec = spec.clone();
        tokio::task::spawn_blocking(move || solve(&s, &spec, checkpoint, &cancel, tx))
    };
    tokio::pin!(handle);
    let mut hb = tokio::time::interval(s.cfg.heartbeat_every);
    hb.tick().await;
    let mut latest = protocol::Progress::default();
    let mut lost = false;
    let mut rx_open = true;
    let mut final_checkpoint: Option<(Vec<u8>, u64)> = None;
    let mut stopping_since: Option<Instant> = None;
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    let result: Option<SolverResult> = loop {
        tokio::select! {
            res = &mut handle => break res.ok(),
            msg = rx.recv(), if rx_open => match msg {
                Some(Msg::Progress(p, eta)) => {
                    latest = protocol::Progress {
                        depth_m: Some(p.depth_m),
                        target_depth_m: Some(p.target_depth_m),
                        steps_done: Some(p.steps_done as i64),
                        steps_total: Some(p.steps_total as i64),
                        eta_s: eta,
                    };
                }
                Some(Msg::Checkpoint(bytes, steps)) => {
                    if s.stop.load(Ordering::SeqCst) {
                        final_checkpoint = Some((bytes, steps));
                    } else if let Err(e) = upload(s, &token, bytes, steps).await {
                        if e.status() == Some(409) {
                            lost = true;
                            cancel.store(true, Ordering::SeqCst);
                        }
                        tracing::warn!(run = run_id, error = %e, "checkpoint upload failed");
                    }
                }
                None => rx_open = false,
            },
            _ = hb.tick() => {
                match s.client.heartbeat(&token, &latest).await {
                    Ok(r) if r.action == HeartbeatAction::Cancel => {
                        tracing::info!(run = run_id, "sweep cancelled: stopping the run");
                        cancel.store(true, Ordering::SeqCst);
                        lost = true;
                    }
                    Ok(_) => {}
                    Err(e) if e.status() == Some(409) => {
                        tracing::warn!(run = run_id, "lease lost: stopping the run");
                        cancel.store(true, Ordering::SeqCst);
                        lost = true;
                    }
                    Err(e) => tracing::warn!(run = run_id, error = %e, "heartbeat failed"),
                }
            }
            _ = tick.tick() => {
                if s.stop.load(Ordering::SeqCst) {
                    let since = *stopping_since.get_or_insert_with(Instant::now);
                    // A large bed stops at its next rest check (1,000 steps, up to a minute
                    // for 100,000 grains on one thread): give up waiting after 10 s.
                    if since.elapsed() > Duration::from_secs(10) {
                        break None;
                    }
                }
            }
        }
    };
    // Messages sent just before the solver returned.
    while let Ok(msg) = rx.try_recv() {
        if let Msg::Checkpoint(bytes, steps) = msg {
            final_checkpoint = Some((bytes, steps));
        }
    }
    if lost {
        return;
    }
    match result {
        Some(Ok((outcome, parts))) => {
            let record = outcome.record(s.cfg.threads, parts.bed_source, parts.bed_wall_s);
            let body = CompleteRequest {
                curve_csv: outcome.curve.to_csv(),
                record,
            };
            send_completion(s, &token, run_id, &body).await;
        }
        Some(Err(RunError::Stopped)) | None if s.stop.load(Ordering::SeqCst) => {
            if let Some((bytes, steps)) = final_checkpoint {
                if let Err(e) = upload(s, &token, bytes, steps).await {
                    tracing::warn!(run = run_id, error = %e, "final checkpoint upload failed");
                }
            }
            match s.client.release(&token).await {
                Ok(_) => tracing::info!(run = run_id, "lease given back"),
                Err(e) => tracing::warn!(run = run_id, error = %e, "cannot give the lease back"),
            }
        }
        Some(Err(e)) => report_failure(s, &token, &e.to_string()).await,
        None => report_failure(s, &token, "the solver thread panicked").await,
    }
}

async fn upload(s: &Shared, lease: &str, bytes: Vec<u8>, steps: u64) -> Result<(), ClientError> {
    s.client.put_checkpoint(lease, bytes, steps).await
}

/// Sends the result, retrying while the server is away (a result is worth waiting for).
async fn send_completion(s: &Shared, lease: &str, run_id: i64, body: &CompleteRequest) {
    let mut backoff = Duration::from_millis(250);
    loop {
        match s.client.complete(lease, body).await {
            Ok(_) => {
                tracing::info!(run = run_id, "result sent");
                return;
            }
            Err(ClientError::Unreachable(e)) => {
                tracing::warn!(run = run_id, error = %e, "cannot send the result: retrying");
                if nap(s, backoff).await {
                    return;
                }
                backoff = (backoff * 2).min(s.cfg.max_backoff);
            }
            Err(e) if e.status().is_some_and(|c| c >= 500) => {
                tracing::warn!(run = run_id, error = %e, "server error on completion: retrying");
                if nap(s, backoff).await {
                    return;
                }
                backoff = (backoff * 2).min(s.cfg.max_backoff);
            }
            Err(e) => {
                tracing::warn!(run = run_id, error = %e, "result refused");
                return;
            }
        }
    }
}

async fn report_failure(s: &Shared, lease: &str, error: &str) {
    tracing::warn!(error, "run failed");
    if let Err(e) = s.client.fail(lease, error).await {
        tracing::warn!(error = %e, "cannot report the failure");
    }
}

/// The blocking side: bed (cached on this node), then the penetration on the rayon pool.
fn solve(
    s: &Shared,
    spec: &RunSpec,
    checkpoint: Option<Vec<u8>>,
    cancel: &AtomicBool,
    tx: mpsc::UnboundedSender<Msg>,
) -> SolverResult {
    s.pool.install(|| {
        let t0 = Instant::now();
        // a cancelled run or a stopping worker abandons a bed between two rest checks
        let (bed, bed_source) = s.cache.get_or_build(spec, |_| {
            if s.stop.load(Ordering::SeqCst) || cancel.load(Ordering::SeqCst) {
                Control::Stop
            } else {
                Control::Continue
            }
        })?;
        let bed_wall_s = match bed_source {
            crate::runner::BedSource::Built => t0.elapsed().as_secs_f64(),
            crate::runner::BedSource::Cache => 0.0,
        };
        let every = s.cfg.checkpoint_every;
        let mut last_checkpoint = Instant::now();
        let start = Instant::now();
        let mut start_steps: Option<u64> = None;
        let resume_path = PathBuf::from("server-checkpoint");
        let outcome = run_penetration(
            spec,
            bed,
            RunOptions {
                checkpoint_every: None,
                checkpoint_path: None,
                resume: checkpoint.map(|b| (resume_path.as_path(), b)),
                restart_on_bad_checkpoint: true,
                chunk_steps: s.cfg.chunk_steps,
            },
            |p, pen| {
                let first = *start_steps.get_or_insert(p.steps_done);
                let done_here = p.steps_done.saturating_sub(first);
                let eta = (done_here > 0).then(|| {
                    start.elapsed().as_secs_f64() / done_here as f64
                        * p.steps_total.saturating_sub(p.steps_done) as f64
                });
                let _ = tx.send(Msg::Progress(*p, eta));
                if s.stop.load(Ordering::SeqCst) {
                    let _ = tx.send(Msg::Checkpoint(pen.checkpoint(), p.steps_done));
                    return Control::Stop;
                }
                if cancel.load(Ordering::SeqCst) {
                    return Control::Stop;
                }
                if last_checkpoint.elapsed().as_secs_f64() >= every && !pen.is_done() {
                    let _ = tx.send(Msg::Checkpoint(pen.checkpoint(), p.steps_done));
                    last_checkpoint = Instant::now();
                }
                Control::Continue
            },
        )?;
        Ok((
            outcome,
            RunRecordParts {
                bed_source,
                bed_wall_s,
            },
        ))
    })
}
