//! `demsweep demo`: the whole service on this machine.

use super::runtime;
use anyhow::Result;
use std::path::PathBuf;

/// The whole service on this machine: server, workers and a small friction sweep,
/// live progress, the K(μ) table and a report (folder ./demsweep-demo).
#[derive(clap::Args)]
pub struct DemoArgs {
    /// A four-run sweep on the tiny bed (two packings of two μ, about a minute) instead of
    /// the four-run demo on a larger bed.
    #[arg(long)]
    pub quick: bool,
    /// The demo folder (database, settled beds, logs, report).
    #[arg(long, default_value = "demsweep-demo")]
    pub dir: PathBuf,
    /// Worker processes (default: one per core).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Server port on 127.0.0.1 (default: a free one).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// Keep the server and its dashboard up after the report, until Ctrl-C.
    #[arg(long)]
    pub stay: bool,
}

/// `demsweep demo`.
pub fn exec_demo(a: DemoArgs) -> Result<()> {
    let opts = demsweep::demo::DemoOptions {
        dir: a.dir,
        quick: a.quick,
        workers: a
            .workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        port: a.port,
        stay: a.stay,
    };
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
