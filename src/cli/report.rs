//! `demsweep report`: a sweep's figures and one self-contained HTML page.

use super::{client, runtime, RemoteArgs};
use anyhow::Result;
use std::path::PathBuf;

/// A sweep's figures (SVG and PNG) and one self-contained HTML page.
#[derive(clap::Args)]
pub struct ReportArgs {
    /// The sweep id.
    #[arg(long)]
    pub sweep: i64,
    /// Output folder.
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// `demsweep report`.
pub fn exec_report(a: ReportArgs) -> Result<()> {
    let (sweep, out, c) = (a.sweep, &a.out, client(&a.remote)?);
    let data = runtime()?.block_on(demsweep::client::sweep_report_data(&c, sweep))?;
    let files = demsweep::report::sweep::write_sweep_report(out, &data)?;
    println!("{}", files.html.display());
    Ok(())
}
