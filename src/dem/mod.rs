//! The DEM solver: synchronous and pure (no I/O, no async, no database).
//!
//! Spheres with Hertz–Mindlin contacts ([`contact`]), a box container and a rigid intruder
//! ([`intruder`]), a deterministic parallel step ([`world`]), bed preparation ([`bed`]) and
//! the penetration protocol ([`penetration`]). Input is a validated [`crate::spec::RunSpec`];
//! output a [`crate::curve::Curve`] and run metrics. Callers do the I/O (files, HTTP).
//!
//! Time step (paper Eqs. 4–5):
//!
//! ```text
//!   t_max = π R_min / (0.163 ν + 0.8766) · √(ρ / G),   G = E / (2 (1 + ν)),   Δt = α t_max
//! ```

pub mod bed;
pub mod bench;
pub mod contact;
pub(crate) mod force_pass;
pub mod front;
pub mod grains;
pub mod intruder;
pub mod lanes;
pub mod neighbors;
pub mod packing;
pub mod penetration;
#[cfg(test)]
pub mod testbed;
pub mod vec3;
pub mod world;

use crate::spec::{Damping, RunSpec};
use contact::Laws;
use contact::{beta_exact, beta_liggghts, restitution_of_beta, ContactLaw};

/// Version of the solver's physics and protocol. Results and cached beds carry it (through
/// [`solver_version`]); bump it whenever a change can alter every curve.
pub const SOLVER_VERSION: &str = "demsweep-dem-6";

/// [`SOLVER_VERSION`] with the revision of the advancing-front preparation: a change that
/// alters only front beds bumps this one, so that the cached results of poured beds stay
/// valid. Revision 2 (2026-12-18): the placement is cut back to the fill height instead of
/// being placed a second time. Revision 3 (2026-12-18): the settle's first steps damp the
/// bed's bounce on the floor (`bed::damp_slab_bounce`). Revision 4 (2026-12-18): the settle
/// steps with 0.6 Rayleigh times, shortened for deep and soft beds (`bed::front_settle_step`).
/// Revision 5 (2026-12-21): rest is checked every 100 steps instead of 1,000, and the bounce
/// damping applied every 50 steps instead of 10 (its window 1,400 steps instead of 2,000).
pub const FRONT_SOLVER_VERSION: &str = "demsweep-dem-6+front-5";

/// The revision of the periodic sides, appended to the version of a periodic spec's curve:
/// a change that alters only periodic beds bumps this one, so that the cached results of
/// walled beds stay valid. Revision 2 (2026-12-20): the cell grid numbers its wrapped axes
/// folded and orders its axes as without periods (`neighbors::Grid`), which changes the
/// grains' order in memory and with it the order of every force sum (revision 1 had the
/// vertical axis slowest); and a pour measures its fill height with every grain in the box
/// (`bed::fill_height`), as the settled bed's report did already.
pub const PERIODIC_REVISION: &str = "+periodic-2";

/// [`SOLVER_VERSION`] for beds with periodic sides: [`PERIODIC_REVISION`] appended (written
/// out, and tested to be that).
pub const PERIODIC_SOLVER_VERSION: &str = "demsweep-dem-6+periodic-2";

/// [`FRONT_SOLVER_VERSION`] for front beds with periodic sides: [`PERIODIC_REVISION`]
/// appended (written out, and tested to be that).
pub const FRONT_PERIODIC_SOLVER_VERSION: &str = "demsweep-dem-6+front-5+periodic-2";

/// Every solver version this build runs (what a worker names when it claims), owned.
pub fn solver_versions() -> Vec<String> {
    [
        SOLVER_VERSION,
        FRONT_SOLVER_VERSION,
        PERIODIC_SOLVER_VERSION,
        FRONT_PERIODIC_SOLVER_VERSION,
    ]
    .map(String::from)
    .to_vec()
}

/// The version of the code a spec's curve depends on: [`SOLVER_VERSION`], with the front's
/// revision for beds of the advancing front and the periodic sides' revision for periodic
/// beds. It names cached results and beds, and checkpoints are resumed only by the same one.
pub fn solver_version(spec: &RunSpec) -> &'static str {
    let front = matches!(
        spec.bed.preparation,
        crate::spec::Preparation::Poured { front: true, .. }
    );
    match (front, spec.bed.lateral) {
        (false, crate::spec::Lateral::Walls) => SOLVER_VERSION,
        (true, crate::spec::Lateral::Walls) => FRONT_SOLVER_VERSION,
        (false, crate::spec::Lateral::Periodic) => PERIODIC_SOLVER_VERSION,
        (true, crate::spec::Lateral::Periodic) => FRONT_PERIODIC_SOLVER_VERSION,
    }
}

/// Gravitational acceleration magnitude, m/s² (acting in −z).
pub const GRAVITY: f64 = 9.81;

/// Rayleigh-type critical time step t_max of the paper's Eq. 4, s.
pub fn critical_time_step(spec: &RunSpec) -> f64 {
    let m = &spec.material;
    let shear_modulus = m.youngs_modulus / (2.0 * (1.0 + m.poisson_ratio));
    let r_min = 0.5 * spec.bed.d_min;
    std::f64::consts::PI * r_min / (0.163 * m.poisson_ratio + 0.8766)
        * (m.density / shear_modulus).sqrt()
}

/// Δt = α t_max (paper Eq. 5), s.
pub fn time_step(spec: &RunSpec) -> f64 {
    spec.solver.time_step_factor * critical_time_step(spec)
}

/// Memory of one grain in a running penetration, bytes, for estimates only: a settled bed
/// in `demsweep bench` takes 664 B/grain (docs/performance.md, maximum resident set); a
/// penetration adds the intruder's contacts, checkpoints and the curve, hence the margin.
pub const BYTES_PER_GRAIN: f64 = 1500.0;

/// What a run will cost before it starts: for refusing specs beyond a budget and for
/// planning. Step counts are f64 so that absurd specs (v = 1e-300 m/s) stay representable.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunCost {
    /// Grains of the bed (the spec's fill height at its preparation's solid fraction).
    pub grains: f64,
    /// Time step, s.
    pub dt_s: f64,
    /// Penetration steps, (L + d_max) / (v Δt).
    pub penetration_steps: f64,
    /// grains × penetration steps (settling not included: it is cached per bed).
    pub particle_steps: f64,
    /// Estimated peak memory, bytes.
    pub memory_bytes: f64,
    /// Estimated steps to pour and settle the bed (paid once per bed: beds are cached).
    pub settle_steps: f64,
}

/// Simulated time a poured bed takes to come to rest, s, at the bench bed's fill height of
/// 60 mm: 53,000 steps of 7.59 µs (the bench pour, docs/performance.md 2026-12-17). Taller
/// beds take longer, as the fall: × sqrt(H / 60 mm). An estimate for plans, not a bound.
pub const SETTLE_TIME_AT_60_MM_S: f64 = 0.402;

/// Simulated time a bed placed by the advancing front takes to come to rest, s, at 60 mm:
/// 6,000 steps of its settle step, 3 × 7.59 µs (the bench box with walls, revision 4;
/// periodic sides took 4,000). Scaled with the height as [`SETTLE_TIME_AT_60_MM_S`].
pub const FRONT_SETTLE_TIME_AT_60_MM_S: f64 = 0.1366;

/// The cost of a spec's run ([`RunCost`]).
pub fn run_cost(spec: &RunSpec) -> RunCost {
    let b = &spec.bed;
    // bed::grain_count in f64 (a 100 m box must not wrap around usize)
    let mu = match &b.preparation {
        crate::spec::Preparation::Poured { friction_pp, .. } => friction_pp.get(),
        crate::spec::Preparation::Packing { .. } => spec.material.friction_pp.get(),
    };
    let grains = bed::fill_fraction(mu) * b.width * b.length * b.height / b.mean_grain_volume();
    let dt = time_step(spec);
    let settle_time = match b.preparation {
        crate::spec::Preparation::Poured { front: true, .. } => FRONT_SETTLE_TIME_AT_60_MM_S,
        _ => SETTLE_TIME_AT_60_MM_S,
    };
    let steps = (spec.intruder.height + b.d_max) / (spec.intruder.velocity * dt);
    let steps = if steps.is_finite() {
        steps
    } else {
        f64::INFINITY
    };
    RunCost {
        grains,
        dt_s: dt,
        penetration_steps: steps,
        particle_steps: grains * steps,
        memory_bytes: grains * BYTES_PER_GRAIN,
        settle_steps: settle_time * (b.height / 0.060).sqrt() / bed::settle_step(spec),
    }
}

/// β of the spec's damping form (≤ 0).
pub fn damping_beta(spec: &RunSpec) -> f64 {
    match spec.solver.damping {
        Damping::Liggghts => beta_liggghts(spec.material.restitution),
        Damping::Exact => beta_exact(spec.material.restitution),
    }
}

/// The restitution a binary Hertz collision really has with the spec's damping. The design first
/// expected the "liggghts" form to miss e by a few percent; integrating the collision
/// shows it within about 1e-6 of e (see `contact::tests::liggghts_beta_is_exact_under_hertz`),
/// so both forms report e here, and run.json carries the figure.
pub fn effective_restitution(spec: &RunSpec) -> f64 {
    restitution_of_beta(damping_beta(spec))
}

/// Contact laws of a spec: grain–grain, grain–wall and grain–intruder share the moduli and
/// damping, each with its own friction coefficient.
pub fn laws(spec: &RunSpec) -> Laws {
    let m = &spec.material;
    let base = ContactLaw::new(
        m.youngs_modulus,
        m.poisson_ratio,
        damping_beta(spec),
        m.friction_pp.get(),
    );
    Laws {
        grain: base,
        wall: base.with_friction(m.friction_pw.get()),
        intruder: base.with_friction(spec.intruder.friction.get()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plans count a front bed's settle at its own step: 6,000 steps at 60 mm against a
    /// pour's 53,000.
    #[test]
    fn a_front_bed_is_planned_at_its_own_settle() {
        let bench = "[bed]\nwidth = 0.08\nlength = 0.08\nheight = 0.06\n[intruder]\nradius = 0.01\nheight = 0.025\n";
        let front = bench.replace(
            "height = 0.06\n",
            "height = 0.06\npreparation = \"front\"\n",
        );
        let poured = run_cost(&RunSpec::from_toml(bench).unwrap()).settle_steps;
        let front = run_cost(&RunSpec::from_toml(&front).unwrap()).settle_steps;
        assert!((poured - 53_000.0).abs() < 100.0, "{poured}");
        assert!((front - 6_000.0).abs() < 10.0, "{front}");
    }

    #[test]
    fn paper_time_step_is_7_6_microseconds() {
        let spec = RunSpec::from_toml("").unwrap();
        let dt = time_step(&spec);
        assert!((dt - 7.5864e-6).abs() < 0.001e-6, "{dt}");
    }
}
