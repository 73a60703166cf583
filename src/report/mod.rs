//! Plots and reports of curves, fits and tables (README "Results: the demo").
//!
//! - [`plots`]: F* against x with the two fitted segments and h0 (paper Eq. 8), the lateral
//!   forces on log–log axes with their power laws (Eqs. 6–7), and K against μ with the
//!   fitted and the paper's Eq. 10, K = lg(a + b μ). SVG or PNG, chosen by the file
//!   extension; text is drawn with an embedded DejaVu Sans (`fonts/`, Bitstream Vera
//!   licence), so no system font is needed.
//! - [`vtk`]: ParaView snapshots of a run (grains, intruder, `.pvd` series), VTK XML.
//!
//! This layer may write files; the numbers come from [`crate::analysis`].

pub mod plots;
pub mod sweep;
pub mod vtk;

use crate::analysis::AnalysisError;
use std::path::PathBuf;

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("cannot write {}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    #[error("drawing failed: {0}")]
    Draw(String),
    #[error("the embedded font could not be registered with plotters")]
    Font,
    #[error("unknown plot format for {}: use a .svg or .png file name", .0.display())]
    Format(PathBuf),
    #[error("nothing to plot: {0}")]
    NoData(String),
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
}
