//! The bench driver of `demsweep bench`: plain DEM steps on a settled bed, timed, with the
//! figures that explain the rate (pairs listed and closed, rebuilds, memory per grain).
//! Timing is not I/O: the driver stays synchronous and pure like the rest of `dem/`.

use super::world::World;
use std::time::Instant;

/// Warm-up steps before the timed ones (first touches of the lists and the lanes).
const WARM_UP_STEPS: u64 = 100;

/// What `time_steps` measured.
#[derive(Clone, Debug, PartialEq)]
pub struct StepTiming {
    pub grains: usize,
    pub steps: u64,
    /// Time step, s.
    pub dt_s: f64,
    /// Verlet skin of the timed steps, m.
    pub skin_m: f64,
    /// Wall time of the timed steps, s.
    pub wall_s: f64,
    pub listed_pairs: usize,
    pub closed_pairs: usize,
    pub list_reach: usize,
    /// Neighbour-list rebuilds during the timed steps.
    pub rebuilds: u64,
    /// Heap bytes of the world per grain, B.
    pub state_bytes_per_grain: f64,
    /// Grains per thread range of the force pass.
    pub range_grains: Vec<usize>,
    /// grains × steps / wall time, 1/s.
    pub particle_steps_per_s: f64,
}

/// Times `steps` steps of `world` (after a short warm-up) with its lists rebuilt for `skin`
/// (m), on the current rayon pool.
pub fn time_steps(mut world: World, steps: u64, skin: f64) -> StepTiming {
    world.set_skin(skin);
    let grains = world.grains.len();
    world.run(WARM_UP_STEPS.min(steps));
    let rebuilds_before = world.rebuilds;
    let t0 = Instant::now();
    world.run(steps);
    let wall_s = t0.elapsed().as_secs_f64();
    StepTiming {
        grains,
        steps,
        dt_s: world.dt,
        skin_m: world.skin,
        wall_s,
        listed_pairs: world.listed_pairs(),
        closed_pairs: world.closed_pair_contacts(),
        list_reach: world.list_reach(),
        rebuilds: world.rebuilds - rebuilds_before,
        state_bytes_per_grain: world.heap_bytes() as f64 / grains.max(1) as f64,
        range_grains: world.range_sizes(),
        particle_steps_per_s: grains as f64 * steps as f64 / wall_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::testbed::small_bed;

    #[test]
    fn a_new_skin_rebuilds_the_lists_and_the_timing_counts_its_steps() {
        let world = small_bed().world.clone();
        let skin = world.skin * 2.0;
        let t = time_steps(world, 50, skin);
        assert_eq!((t.steps, t.skin_m), (50, skin));
        assert!(t.grains > 0 && t.listed_pairs > 0, "{t:?}");
        assert!(t.particle_steps_per_s.is_finite() && t.particle_steps_per_s > 0.0);
        assert_eq!(t.range_grains.iter().sum::<usize>(), t.grains, "{t:?}");
    }
}
