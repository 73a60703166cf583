//! demsweep: parameter sweeps of quasistatic granular penetration (Liang, Liu & Ji 2021)
//! with an embedded DEM solver.
//!
//! Data flows one way: [`spec`] (what to simulate) → [`dem`] (the solver) → [`curve`]
//! (force–depth samples) → analysis → tables. [`dem`] and [`curve`] are pure; [`runner`]
//! does the file I/O around a run (bed cache, checkpoints, outputs).
//!
//! The service side (README "The service"): [`sweep`] expands sweeps into run specs, [`store`] is
//! the SQLite database, [`api`] the HTTP server, [`worker`] the daemon that runs leased
//! runs, [`client`] the HTTP client both the worker and the CLI use.

pub mod analysis;
pub mod api;
pub mod client;
pub mod curve;
pub mod dem;
pub mod demo;
pub mod dotted;
pub mod export;
pub mod protocol;
pub mod report;
pub mod rng;
pub mod runner;
pub mod spec;
pub mod store;
pub mod sweep;
pub mod worker;
