//! The penetration protocol (docs/model.md).
//!
//! 1. Start from the settled bed of the spec.
//! 2. Free surface z_s: mean height of the tops of the highest grains in the column of
//!    radius 2R̃ around the intruder axis (columns of side d_max); depth h = z_s − z_bottom.
//! 3. The intruder starts with its bottom one d_max above z_s and moves down at constant v
//!    (velocity control) until h = L: N = ⌈(L + d_max) / (v Δt)⌉ steps.
//! 4. The grains' forces on the intruder are split per contact into bottom and lateral
//!    ([`super::world::IntruderLoad`]).
//! 5. Samples are averaged over windows of `solver.sample_travel` of travel, the depth of a
//!    sample being the mean depth over its window.
//! 6. Quasistatic check: I = (v/R̃) d_mean / √(P/ρ) with P = φ ρ g L, i.e.
//!    I = (v/R̃) d_mean / √(φ g L); above 1e-3 the run is flagged.

use super::bed::{surface_height, Bed, BedReport};
use super::intruder::{Intruder, Section};
use super::world::{IntruderLoad, World};
use super::{
    effective_restitution, laws, solver_version, time_step, FRONT_PERIODIC_SOLVER_VERSION,
    FRONT_SOLVER_VERSION, GRAVITY, PERIODIC_SOLVER_VERSION, SOLVER_VERSION,
};
use crate::curve::{Curve, CurveSample};
use crate::spec::RunSpec;
use serde::{Deserialize, Serialize};

/// Above this inertial number a run is not quasistatic.
pub const QUASISTATIC_LIMIT: f64 = 1e-3;

/// Sums of one sampling window.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Window {
    steps: u64,
    depth: f64,
    load: [f64; 6],
}

impl Window {
    fn add(&mut self, depth: f64, l: &IntruderLoad) {
        self.steps += 1;
        self.depth += depth;
        let v = [
            l.f_bottom,
            l.f_lat_normal,
            l.f_lat_tangential,
            l.f_lateral_z,
            l.f_total_z,
            l.f_rim_z,
        ];
        for (a, b) in self.load.iter_mut().zip(v) {
            *a += b;
        }
    }

    fn sample(&self) -> CurveSample {
        let k = 1.0 / self.steps as f64;
        CurveSample {
            depth_m: self.depth * k,
            f_bottom_n: self.load[0] * k,
            f_lat_normal_n: self.load[1] * k,
            f_lat_tangential_n: self.load[2] * k,
            f_lateral_z_n: self.load[3] * k,
            f_total_z_n: self.load[4] * k,
            f_rim_z_n: self.load[5] * k,
        }
    }
}

/// Progress of a run, for progress bars and heartbeats.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Depth of the bottom face below the surface, m.
    pub depth_m: f64,
    /// Final depth L, m.
    pub target_depth_m: f64,
    pub steps_done: u64,
    pub steps_total: u64,
}

/// Metrics of a finished run that the solver knows (the caller adds wall time).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    pub grains: usize,
    /// Penetration steps.
    pub steps: u64,
    pub dt_s: f64,
    /// Interior solid fraction of the bed.
    pub solid_fraction: f64,
    /// Free surface z_s over the intruder's column, m.
    pub surface_z_m: f64,
    pub inertial_number: f64,
    /// Whether I exceeds [`QUASISTATIC_LIMIT`].
    pub inertial_warning: bool,
    pub solver_version: String,
    pub spec_hash: String,
    pub neighbor_rebuilds: u64,
    /// Restitution a binary collision really has with this damping.
    pub effective_restitution: f64,
    pub bed: BedReport,
}

/// A penetration in progress: the whole state, serialisable as a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Penetration {
    world: World,
    spec_hash: String,
    surface_z: f64,
    target_depth: f64,
    steps_total: u64,
    steps_done: u64,
    window_steps: u64,
    window: Window,
    curve: Curve,
    rebuilds_at_start: u64,
    metrics: RunMetrics,
}

/// A checkpoint that cannot be resumed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a demsweep checkpoint of this spec's solver version ({SOLVER_VERSION}, with +front-N for front beds and +periodic-N for periodic sides: {FRONT_SOLVER_VERSION}, {PERIODIC_SOLVER_VERSION}, {FRONT_PERIODIC_SOLVER_VERSION})")]
    Format,
    #[error("the checkpoint is of spec {found}, not of this spec ({expected})")]
    OtherSpec { expected: String, found: String },
}

const CHECKPOINT_MAGIC: &[u8; 8] = b"DSCKPT\x02\x00";

impl Penetration {
    /// Sets the intruder over the settled bed of `spec`.
    pub fn new(spec: &RunSpec, bed: Bed) -> Self {
        let mut world = bed.world;
        let dt = time_step(spec);
        let r = spec.intruder.radius;
        let d_max = spec.bed.d_max;
        let surface_z = surface_height(&world.grains, (0.0, 0.0), Some(2.0 * r), d_max);
        let intruder = Intruder {
            section: Section::from_shape(&spec.intruder.shape, r),
            height: spec.intruder.height,
            start_bottom_z: surface_z + d_max,
            speed: spec.intruder.velocity,
            steps_moved: 0,
            bottom_z: surface_z + d_max,
        };
        world.set_laws(laws(spec));
        world.set_intruder(Some(intruder));
        let travel_per_step = spec.intruder.velocity * dt;
        let steps_total = ((spec.intruder.height + d_max) / travel_per_step).ceil() as u64;
        let window_steps = ((spec.solver.sample_travel / travel_per_step).round() as u64).max(1);
        let phi = bed.report.solid_fraction;
        let inertial_number = (spec.intruder.velocity / r) * spec.bed.d_mean()
            / (phi.max(1e-6) * GRAVITY * spec.intruder.height).sqrt();
        let metrics = RunMetrics {
            grains: world.grains.len(),
            steps: steps_total,
            dt_s: dt,
            solid_fraction: phi,
            surface_z_m: surface_z,
            inertial_number,
            inertial_warning: inertial_number > QUASISTATIC_LIMIT,
            solver_version: solver_version(spec).to_string(),
            spec_hash: spec.hash(),
            neighbor_rebuilds: 0,
            effective_restitution: effective_restitution(spec),
            bed: bed.report,
        };
        Penetration {
            rebuilds_at_start: world.rebuilds,
            world,
            spec_hash: spec.hash(),
            surface_z,
            target_depth: spec.intruder.height,
            steps_total,
            steps_done: 0,
            window_steps,
            window: Window::default(),
            curve: Curve::default(),
            metrics,
        }
    }

    /// Runs up to `max_steps` more steps (fewer at the end). Infallible.
    pub fn advance(&mut self, max_steps: u64) {
        let end = (self.steps_done + max_steps).min(self.steps_total);
        let Penetration {
            world,
            surface_z,
            steps_total,
            steps_done,
            window_steps,
            window,
            curve,
            ..
        } = self;
        world.run_observed(end - *steps_done, |load, intruder| {
            *steps_done += 1;
            let depth = intruder.map_or(0.0, |i| *surface_z - i.bottom_z);
            window.add(depth, load);
            if window.steps == *window_steps || *steps_done == *steps_total {
                curve.samples.push(window.sample());
                *window = Window::default();
            }
        });
    }

    fn depth(&self) -> f64 {
        self.world
            .intruder
            .as_ref()
            .map_or(0.0, |i| self.surface_z - i.bottom_z)
    }

    pub fn is_done(&self) -> bool {
        self.steps_done >= self.steps_total
    }

    pub fn progress(&self) -> Progress {
        Progress {
            depth_m: self.depth(),
            target_depth_m: self.target_depth,
            steps_done: self.steps_done,
            steps_total: self.steps_total,
        }
    }

    /// The curve sampled so far.
    pub fn curve(&self) -> &Curve {
        &self.curve
    }

    pub fn grains(&self) -> usize {
        self.world.grains.len()
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// The metrics known now (complete once [`Penetration::is_done`]).
    pub fn metrics(&self) -> RunMetrics {
        let mut m = self.metrics.clone();
        m.neighbor_rebuilds = self.world.rebuilds - self.rebuilds_at_start;
        m
    }

    /// The curve and metrics of the finished run.
    pub fn finish(self) -> (Curve, RunMetrics) {
        let m = self.metrics();
        (self.curve, m)
    }

    /// The whole state (grains, contact history, lists, sampler, curve so far) as bytes.
    pub fn checkpoint(&self) -> Vec<u8> {
        let mut out = Vec::new();
        // Writing into a Vec cannot fail.
        let _ = self.write_checkpoint(&mut out);
        out
    }

    /// [`Penetration::checkpoint`] streamed into a writer, so a large run is never held
    /// twice in memory.
    pub fn write_checkpoint(&self, mut w: impl std::io::Write) -> Result<(), bincode::Error> {
        w.write_all(CHECKPOINT_MAGIC)?;
        bincode::serialize_into(w, self)
    }

    /// Resumes from [`Penetration::checkpoint`] bytes of the same spec.
    pub fn resume(spec: &RunSpec, bytes: &[u8]) -> Result<Self, CheckpointError> {
        let body = bytes
            .strip_prefix(CHECKPOINT_MAGIC.as_slice())
            .ok_or(CheckpointError::Format)?;
        let mut p: Penetration = bincode::deserialize(body).map_err(|_| CheckpointError::Format)?;
        if p.metrics.solver_version != solver_version(spec) {
            return Err(CheckpointError::Format);
        }
        if p.spec_hash != spec.hash() {
            return Err(CheckpointError::OtherSpec {
                expected: spec.hash(),
                found: p.spec_hash,
            });
        }
        p.world.restore_scratch();
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::bed::Bed;
    use crate::dem::testbed::{small_bed, small_periodic_bed, small_periodic_spec, small_spec};

    fn run_with_threads(spec: &RunSpec, bed: &Bed, threads: usize) -> (String, Vec<u64>) {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut p = Penetration::new(spec, bed.clone());
            while !p.is_done() {
                p.advance(1000);
            }
            let bits = p.world.grains.pos.iter().map(|v| v.x.to_bits()).collect();
            (p.curve.to_csv(), bits)
        })
    }

    fn same_curve_at_any_thread_count(spec: &RunSpec, bed: &Bed) {
        let (one, pos1) = run_with_threads(spec, bed, 1);
        let (two, pos2) = run_with_threads(spec, bed, 2);
        let (five, pos5) = run_with_threads(spec, bed, 5);
        assert_eq!(one, two);
        assert_eq!(one, five);
        assert_eq!(pos1, pos2);
        assert_eq!(pos1, pos5);
        // the curve is a real one: the intruder met the bed
        let c = Curve::from_csv(&one).unwrap();
        assert!(c.samples.iter().any(|s| s.f_bottom_n > 0.0));
    }

    #[test]
    fn same_curve_to_the_bit_at_any_thread_count() {
        same_curve_at_any_thread_count(&small_spec(), small_bed());
    }

    #[test]
    fn periodic_bed_gives_the_same_curve_to_the_bit_at_any_thread_count() {
        same_curve_at_any_thread_count(&small_periodic_spec(), small_periodic_bed());
    }

    fn resumed_run_ends_as_the_straight_one(spec: &RunSpec, bed: &Bed) {
        let mut straight = Penetration::new(spec, bed.clone());
        let mut half = straight.clone();
        while !straight.is_done() {
            straight.advance(777);
        }
        half.advance(straight.steps_total / 2 + 13);
        let bytes = half.checkpoint();
        drop(half);
        let mut resumed = Penetration::resume(spec, &bytes).unwrap();
        while !resumed.is_done() {
            resumed.advance(1000);
        }
        assert_eq!(resumed.curve.to_csv(), straight.curve.to_csv());
        assert_eq!(resumed.world.grains, straight.world.grains);
    }

    #[test]
    fn resumed_run_ends_with_the_same_curve() {
        resumed_run_ends_as_the_straight_one(&small_spec(), small_bed());
    }

    #[test]
    fn resumed_periodic_run_ends_with_the_same_curve() {
        resumed_run_ends_as_the_straight_one(&small_periodic_spec(), small_periodic_bed());
    }

    #[test]
    fn checkpoint_of_another_spec_is_refused() {
        let p = Penetration::new(&small_spec(), small_bed().clone());
        let other = small_spec()
            .with_raw(|r| r.intruder.velocity = 0.2)
            .unwrap();
        assert!(matches!(
            Penetration::resume(&other, &p.checkpoint()),
            Err(CheckpointError::OtherSpec { .. })
        ));
        assert_eq!(
            Penetration::resume(&small_spec(), b"garbage"),
            Err(CheckpointError::Format)
        );
    }

    #[test]
    fn protocol_starts_above_the_surface_and_ends_at_depth_l() {
        let spec = small_spec();
        let mut p = Penetration::new(&spec, small_bed().clone());
        let first = p.progress();
        assert!((first.depth_m + spec.bed.d_max).abs() < 1e-12);
        while !p.is_done() {
            p.advance(5000);
        }
        let last = p.progress();
        assert!(
            (last.depth_m - spec.intruder.height).abs()
                < spec.intruder.velocity * p.world.dt * 1.01
        );
        let c = p.curve();
        // windows of sample_travel (a whole number of steps: within one step of 0.25 mm)
        let d = c.samples[1].depth_m - c.samples[0].depth_m;
        let step = spec.intruder.velocity * p.world.dt;
        assert!((d - spec.solver.sample_travel).abs() <= step, "{d}");
        // the bed resists: on average the bottom is pushed up once buried
        let buried: Vec<_> = c.samples.iter().filter(|s| s.depth_m > 0.002).collect();
        let mean = buried.iter().map(|s| s.f_bottom_n).sum::<f64>() / buried.len() as f64;
        assert!(mean > 0.0, "{mean}");
        // the split is complete: total = bottom + lateral while the top face is clear
        for s in c
            .samples
            .iter()
            .filter(|s| s.depth_m < 0.5 * spec.intruder.height)
        {
            let parts = s.f_bottom_n + s.f_lateral_z_n;
            assert!(
                (s.f_total_z_n - parts).abs() <= 1e-9 * s.f_total_z_n.abs().max(1e-9),
                "{s:?}"
            );
        }
        let m = p.metrics();
        assert!(m.inertial_warning, "v = 0.1 m/s is not quasistatic");
    }

    /// Newton for the whole bed during a slow penetration: the floor and the side walls
    /// hold up the grains' weight plus the intruder's push, F_walls = W + F_intruder,z, to
    /// the bed's inertia (averaged over 2 mm of travel, 1%).
    #[test]
    fn walls_and_floor_carry_the_weight_plus_the_intruder_load() {
        let spec = small_spec()
            .with_raw(|r| r.intruder.velocity = 0.02)
            .unwrap();
        let mut p = Penetration::new(&spec, small_bed().clone());
        let weight: f64 = p.world.grains.mass.iter().sum::<f64>() * GRAVITY;
        // start once the bottom is 2 mm deep
        while p.depth() < 0.002 {
            p.advance(200);
        }
        let (mut support, mut pushed, mut n) = (0.0, 0.0, 0.0);
        let steps = (0.002 / (spec.intruder.velocity * p.world.dt)) as u64;
        for _ in 0..steps {
            p.advance(1);
            let w = p.world();
            support += (0..w.walls.len()).map(|k| -w.wall_force(k).z).sum::<f64>();
            pushed += w.load.f_total_z;
            n += 1.0;
        }
        let (support, pushed) = (support / n, pushed / n);
        assert!(pushed > 0.1 * weight, "the intruder pushes: {pushed} N");
        let expected = weight + pushed;
        assert!(
            (support - expected).abs() < 0.01 * expected,
            "walls {support} N vs weight {weight} N + intruder {pushed} N"
        );
    }

    /// Mean lateral normal and tangential loads over the buried part of a run, N.
    fn lateral_loads(intruder_friction: f64) -> (f64, f64) {
        let spec = small_spec()
            .with_raw(|r| r.intruder.friction = intruder_friction)
            .unwrap();
        let mut p = Penetration::new(&spec, small_bed().clone());
        while !p.is_done() {
            p.advance(5000);
        }
        let deep: Vec<_> = p
            .curve()
            .samples
            .iter()
            .filter(|s| s.depth_m > 0.004)
            .collect();
        let n = deep.len() as f64;
        (
            deep.iter().map(|s| s.f_lat_normal_n).sum::<f64>() / n,
            deep.iter().map(|s| s.f_lat_tangential_n).sum::<f64>() / n,
        )
    }

    /// A frictionless intruder feels no tangential force on its sides; with μ_pc = 0.5 the
    /// tangential load rises, bounded by Coulomb (Σ|F_t| ≤ μ Σ|F_n|, to the damping).
    #[test]
    fn lateral_tangential_force_vanishes_without_intruder_friction() {
        let (normal0, tangential0) = lateral_loads(0.0);
        assert!(normal0 > 0.0);
        eprintln!("mu_pc 0: normal {normal0} N, tangential {tangential0} N");
        assert!(
            tangential0 <= 0.02 * normal0,
            "{tangential0} N with μ_pc = 0"
        );
        let (normal, tangential) = lateral_loads(0.5);
        let ratio = tangential / normal;
        eprintln!("mu_pc 0.5: normal {normal} N, tangential {tangential} N");
        assert!(ratio > 0.1 && ratio <= 0.5 * 1.05, "F_t/F_n = {ratio}");
    }
}
