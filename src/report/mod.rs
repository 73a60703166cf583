//! Plots and reports of curves, fits and tables.
