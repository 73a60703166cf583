//! The `demsweep` command line: parsing and dispatch. Each subcommand's arguments and its
//! `exec` live in `cli/`.

mod cli;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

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

#[derive(Subcommand)]
enum Command {
    /// Simulate one penetration: writes curve.csv and run.json to --out.
    Run(cli::run::RunArgs),
    /// Time plain DEM steps on the standard bench bed (80 × 80 mm, ~11,300 grains).
    Bench(cli::run::BenchArgs),
    /// Fit a curve (README "Fitting curves"): JSON on stdout; exit status 3 when it cannot be fitted.
    Fit(cli::fit::FitArgs),
    /// The whole service on this machine: server, workers and a small friction sweep,
    /// live progress, the K(μ) table and a report (folder ./demsweep-demo).
    Demo(cli::demo::DemoArgs),
    /// A sweep's figures (SVG and PNG) and one self-contained HTML page.
    Report(cli::report::ReportArgs),
    /// Serve the HTTP API over a SQLite database (README "The service").
    Serve(cli::service::ServeArgs),
    /// Lease runs from a server and simulate them.
    Worker(cli::service::WorkerArgs),
    /// Post a sweep (TOML) to a server; prints the sweep id.
    Submit(cli::service::SubmitArgs),
    /// Runs of a sweep by state, progress and ETA.
    Status(cli::service::StatusArgs),
    /// Fetch a finished run from a server as a run folder that `fit` and `table` read.
    Fetch(cli::service::FetchArgs),
    /// Bearer tokens.
    Token {
        #[command(subcommand)]
        command: cli::service::TokenCommand,
    },
    /// Tables over many runs.
    Table {
        #[command(subcommand)]
        command: cli::fit::TableCommand,
    },
    /// Write a settled bed as a packing, or a spec's experiment as LIGGGHTS decks.
    Export {
        #[command(subcommand)]
        command: cli::export::ExportCommand,
    },
}

/// Large buffers (the neighbour lists, rebuilt again and again while a bed settles) straight
/// from mmap and back to the system when freed. glibc raises its mmap threshold to the size of
/// each large buffer freed, after which a rebuild's new lists come from a heap that does not
/// shrink (docs/performance.md, "Memory": what this saves while a bed settles).
fn large_buffers_from_mmap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; called first thing, before any thread.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
    }
}

/// A command that writes to stdout stops quietly when its reader goes away (`demsweep submit
/// FILE --dry-run | head`), as Unix tools do, instead of panicking in `println!`. Not for the
/// server, the worker and the demo (which runs both), whose pipes and sockets must report a
/// closed peer as an error.
fn stop_quietly_on_closed_stdout() {
    #[cfg(unix)]
    // SAFETY: resets one signal's disposition to the default; called before any thread.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Parses, runs, and turns an error into one line on stderr and exit status 1: a user's
/// mistake is not a crash, so no stack trace (whatever RUST_BACKTRACE says).
fn main() -> ExitCode {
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
    let command = Cli::parse().command;
    if !matches!(
        command,
        Command::Serve(_) | Command::Worker(_) | Command::Demo(_)
    ) {
        stop_quietly_on_closed_stdout();
    }
    let done = match command {
        Command::Run(a) => cli::run::exec_run(a),
        Command::Bench(a) => cli::run::exec_bench(a),
        Command::Fit(a) => return cli::fit::exec_fit(a).unwrap_or_else(report),
        Command::Demo(a) => cli::demo::exec_demo(a),
        Command::Report(a) => cli::report::exec_report(a),
        Command::Serve(a) => cli::service::exec_serve(a),
        Command::Worker(a) => cli::service::exec_worker(a),
        Command::Submit(a) => cli::service::exec_submit(a),
        Command::Status(a) => cli::service::exec_status(a),
        Command::Fetch(a) => cli::service::exec_fetch(a),
        Command::Token { command } => cli::service::exec_token(command),
        Command::Table { command } => cli::fit::exec_table(command),
        Command::Export { command } => cli::export::exec_export(command),
    };
    done.map_or_else(report, |()| ExitCode::SUCCESS)
}

/// An error as one line on stderr, exit status 1.
fn report(e: anyhow::Error) -> ExitCode {
    eprintln!("error: {e:#}");
    ExitCode::FAILURE
}
