//! Pure functions on curves: normalisation, the h0/K fits, lateral power laws and K(μ)
//! tables (DESIGN.md §3). No I/O.
