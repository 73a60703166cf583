//! `demsweep demo`: the whole service on one machine in one command.
//!
//! Starts `demsweep serve` on an SQLite file in the demo folder, starts worker processes
//! (one per core, one solver thread each), submits `jobs/demo.toml` (or `jobs/demo-quick.toml`
//! with `--quick`), shows live progress, prints the K(μ) table beside the paper's Eq. 10,
//! writes the sweep's report and says where the dashboard and the report are. Ctrl-C stops
//! everything: the server and the workers get the signal too, the workers checkpoint and give
//! their leases back, and the next `demsweep demo` resumes; finished points come from the
//! result cache, settled beds from the folder's bed cache.

use crate::client::{self, ApiClient, ClientError};
use crate::protocol::RunState;
use crate::report::sweep::write_sweep_report;
use crate::report::ReportError;
use crate::store::{Role, Store, StoreError};
use indicatif::{ProgressBar, ProgressStyle};

/// How often the demo prints a plain progress line when stdout is not a terminal.
const PLAIN_PROGRESS_EVERY: Duration = Duration::from_secs(5);
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};
use tokio::process::{Child, Command};

/// The demo sweeps, embedded so the demo runs from any folder.
pub const DEMO_SWEEP: &str = include_str!("../jobs/demo.toml");
pub const QUICK_SWEEP: &str = include_str!("../jobs/demo-quick.toml");

/// What can stop the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Client(#[from] ClientError),
    #[error(transparent)]
    Report(#[from] ReportError),
    #[error("the server did not come up on {0} within 30 s")]
    NoServer(String),
    #[error("interrupted: the runs keep their checkpoints; run the demo again to resume")]
    Interrupted,
    #[error("{0}")]
    Failed(String),
}

/// Options of the demo.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// The demo folder (database, beds, logs, report).
    pub dir: PathBuf,
    pub quick: bool,
    /// Worker processes (default: one per core).
    pub workers: usize,
    /// Loopback port of the server (0: a free one).
    pub port: u16,
    /// Keep the server (and its dashboard) up after the report, until Ctrl-C.
    pub stay: bool,
}

/// What the demo produced.
#[derive(Clone, Debug)]
pub struct DemoOutcome {
    pub sweep: i64,
    pub url: String,
    pub report: PathBuf,
    pub k_mu_markdown: String,
    pub wall_s: f64,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DemoError + '_ {
    move |source| DemoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The processes the demo started; they are asked to stop (SIGTERM) when it ends.
struct Children(Vec<Child>);

impl Children {
    async fn stop(&mut self) {
        for c in &self.0 {
            if let Some(pid) = c.id() {
                // SAFETY: kill(2) with a pid of our own child and a valid signal number.
                unsafe {
                    libc::kill(pid as libc::pid_t, libc::SIGTERM);
                }
            }
        }
        for c in &mut self.0 {
            if tokio::time::timeout(Duration::from_secs(20), c.wait())
                .await
                .is_err()
            {
                let _ = c.kill().await;
            }
        }
        self.0.clear();
    }
}

fn free_port() -> Result<u16, DemoError> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").map_err(io(Path::new("127.0.0.1:0")))?;
    Ok(l.local_addr().map_err(io(Path::new("127.0.0.1:0")))?.port())
}

fn spawn(exe: &Path, args: &[&str], log: &Path, bed_cache: &Path) -> Result<Child, DemoError> {
    let out = std::fs::File::create(log).map_err(io(log))?;
    let err = out.try_clone().map_err(io(log))?;
    Command::new(exe)
        .args(args)
        .env("DEMSWEEP_BED_CACHE", bed_cache)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .kill_on_drop(true)
        .spawn()
        .map_err(io(exe))
}

/// Runs the demo to its end (or to Ctrl-C).
pub async fn run_demo(opts: DemoOptions) -> Result<DemoOutcome, DemoError> {
    let t0 = Instant::now();
    let dir = &opts.dir;
    std::fs::create_dir_all(dir.join("logs")).map_err(io(dir))?;
    let db = dir.join("demsweep.db");
    let beds = dir.join("beds");
    let (submit_token, work_token) = {
        let store = Store::open(&db).await?;
        let t = (
            store
                .create_token(Role::Submit, Some("demo"), None)
                .await?
                .1,
            store.create_token(Role::Work, Some("demo"), None).await?.1,
        );
        store.close().await;
        t
    };
    let exe = std::env::current_exe().map_err(io(Path::new("demsweep")))?;
    let port = if opts.port == 0 {
        free_port()?
    } else {
        opts.port
    };
    let listen = format!("127.0.0.1:{port}");
    let url = format!("http://{listen}");
    let mut children = Children(Vec::new());
    let db_arg = db.to_string_lossy().to_string();
    children.0.push(spawn(
        &exe,
        &["serve", "--db", &db_arg, "--listen", &listen],
        &dir.join("logs/server.log"),
        &beds,
    )?);
    let outcome = drive(
        &opts,
        &exe,
        &url,
        &submit_token,
        &work_token,
        &beds,
        &mut children,
        t0,
    )
    .await;
    if outcome.is_ok() && opts.stay {
        println!("the server stays up at {url} (dashboard at {url}/); Ctrl-C to stop");
        let _ = tokio::signal::ctrl_c().await;
    }
    children.stop().await;
    outcome
}

#[allow(clippy::too_many_arguments)]
async fn drive(
    opts: &DemoOptions,
    exe: &Path,
    url: &str,
    submit_token: &str,
    work_token: &str,
    beds: &Path,
    children: &mut Children,
    t0: Instant,
) -> Result<DemoOutcome, DemoError> {
    let api = ApiClient::new(url, Some(submit_token.to_string()))?;
    let up = Instant::now();
    loop {
        if api.health().await.is_ok() {
            break;
        }
        if up.elapsed() > Duration::from_secs(30) {
            return Err(DemoError::NoServer(url.to_string()));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    println!(
        "server: {url}  (dashboard {url}/, logs in {})",
        opts.dir.join("logs").display()
    );
    for k in 0..opts.workers.max(1) {
        let log = opts.dir.join(format!("logs/worker-{k}.log"));
        let name = format!("demo-worker-{k}");
        children.0.push(spawn(
            exe,
            &[
                "worker",
                "--server",
                url,
                "--token",
                work_token,
                "--threads",
                "1",
                "--name",
                &name,
                "--poll-every",
                "0.5",
                "--heartbeat-every",
                "2",
            ],
            &log,
            beds,
        )?);
    }
    let sweep_text = if opts.quick { QUICK_SWEEP } else { DEMO_SWEEP };
    let sweep = client::submit(&api, sweep_text, false).await?;
    println!(
        "sweep {sweep} submitted ({} workers, one solver thread each)",
        opts.workers.max(1)
    );

    let bar = ProgressBar::new(0);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:30} {pos}/{len} runs done [{elapsed_precise}] {msg}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    let interrupted = tokio::signal::ctrl_c();
    tokio::pin!(interrupted);
    // where stdout is a log file or a pipe, a plain line every few seconds says the same
    let plain = !std::io::IsTerminal::is_terminal(&std::io::stdout());
    let mut last_line: Option<Instant> = None;
    loop {
        tokio::select! {
            _ = &mut interrupted => {
                bar.abandon_with_message("interrupted");
                return Err(DemoError::Interrupted);
            }
            _ = tokio::time::sleep(Duration::from_millis(1000)) => {}
        }
        let s = api.sweep(sweep).await?;
        let c = s.counts;
        bar.set_length(s.runs.max(0) as u64);
        bar.set_position(c.done.max(0) as u64);
        let leased = api.runs(sweep, Some(RunState::Leased), 100, 0).await?;
        let active: Vec<String> = leased
            .items
            .iter()
            .map(|r| {
                let p = &r.progress;
                match (p.depth_m, p.target_depth_m) {
                    (Some(d), Some(t)) => format!(
                        "run {}: {:.1}/{:.1} mm, ETA {:.0} s",
                        r.id,
                        d * 1e3,
                        t * 1e3,
                        p.eta_s.unwrap_or(f64::NAN)
                    ),
                    _ => format!("run {}: settling its bed", r.id),
                }
            })
            .collect();
        let eta = s
            .eta_s
            .map_or(String::new(), |e| format!("sweep ETA {e:.0} s; "));
        bar.set_message(format!("{eta}{}", active.join("; ")));
        if plain && last_line.is_none_or(|t| t.elapsed() >= PLAIN_PROGRESS_EVERY) {
            last_line = Some(Instant::now());
            println!(
                "progress: {}/{} runs done after {:.0} s; {eta}{}",
                c.done,
                s.runs,
                t0.elapsed().as_secs_f64(),
                active.join("; ")
            );
        }
        if s.finished && s.runs > 0 {
            bar.finish_with_message("all runs finished");
            if c.failed + c.cancelled > 0 {
                return Err(DemoError::Failed(format!(
                    "{} runs failed and {} were cancelled: see the worker logs in {}",
                    c.failed,
                    c.cancelled,
                    opts.dir.join("logs").display()
                )));
            }
            break;
        }
    }

    let data = client::sweep_report_data(&api, sweep).await?;
    let report_dir = opts.dir.join("report");
    let files = write_sweep_report(&report_dir, &data)?;
    Ok(DemoOutcome {
        sweep,
        url: url.to_string(),
        report: files.html,
        k_mu_markdown: files.k_mu_markdown,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}
