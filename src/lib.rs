//! demsweep: parameter sweeps of quasistatic granular penetration (Liang, Liu & Ji 2021)
//! with an embedded DEM solver.
//!
//! Data flows one way: [`spec`] (what to simulate) → [`dem`] (the solver) → [`curve`]
//! (force–depth samples) → analysis → tables. [`dem`] and [`curve`] are pure; [`runner`]
//! does the file I/O around a run (bed cache, checkpoints, outputs).

pub mod analysis;
pub mod curve;
pub mod dem;
pub mod report;
pub mod runner;
pub mod spec;
