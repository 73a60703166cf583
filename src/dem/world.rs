//! The time step: velocity Verlet for spheres (LIGGGHTS' `nve/sphere`), in parallel and
//! bitwise deterministic.
//!
//! ```text
//!   v ← v + (Δt/2) F/m,   ω ← ω + (Δt/2) T/I,   x ← x + Δt v      (kick, drift)
//!   rebuild the neighbour lists if a grain (or the intruder) moved more than skin/2
//!   F, T ← contacts(x, v, ω) + m g                                    (force pass)
//!   v ← v + (Δt/2) F/m,   ω ← ω + (Δt/2) T/I                         (kick)
//! ```
//!
//! The force pass, its gathers and the kicks run as one sweep over the grains
//! (`force_pass.rs`). Determinism: each contact's force is computed once; each grain sums
//! its contacts in a fixed order (gravity, partners ascending, bodies). No sum depends on
//! the thread count or on scheduling, so the trajectory is the same to the bit on 1 or 16
//! threads.

pub use super::contact::Laws;
use super::force_pass::{
    half_kick, ring_entries, run_force_pass, PairOutSlots, PassCtx, PassSlots, SharedState, Split,
};
use super::grains::Grains;
use super::intruder::{Face, Intruder};
use super::neighbors::{
    rebuild, BodyList, BodyOut, GrainSums, PairList, Period, RowSums, Wall, INTRUDER,
};
use super::vec3::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Grains per parallel task in the per-grain passes.
const GRAIN_CHUNK: usize = 1024;

/// The forces the grains exert on the intruder in one step (docs/model.md, "Faces of the intruder"), N.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IntruderLoad {
    /// Vertical force on the bottom face, positive up (resisting the motion).
    pub f_bottom: f64,
    /// Σ |F · n| over lateral contacts, n the contact normal (the face normal on the side
    /// itself, tilted at the bottom rim).
    pub f_lat_normal: f64,
    /// Σ |F − (F · n) n| over lateral contacts: the friction.
    pub f_lat_tangential: f64,
    /// Vertical resultant on the side faces.
    pub f_lateral_z: f64,
    /// Vertical resultant on the whole intruder.
    pub f_total_z: f64,
    /// Vertical resultant of the bottom-rim contacts (counted in `f_bottom` or
    /// `f_lateral_z` by the nearer-normal rule).
    pub f_rim_z: f64,
    /// Number of closed contacts.
    pub contacts: u32,
}

/// A DEM system: grains, fixed walls, an optional intruder, and the contact lists.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub(crate) grains: Grains,
    pub walls: Vec<Wall>,
    /// Periodic side boundaries (x and y wrap), if any.
    pub period: Option<Period>,
    pub intruder: Option<Intruder>,
    /// Gravitational acceleration, m/s².
    pub gravity: Vec3,
    /// Time step, s.
    pub(crate) dt: f64,
    pub(crate) laws: Laws,
    /// Verlet skin, m.
    pub(crate) skin: f64,
    /// Steps taken.
    pub steps: u64,
    /// Neighbour-list rebuilds so far.
    pub rebuilds: u64,
    pairs: PairList,
    bodies: BodyList,
    /// Positions at the last rebuild, m.
    ref_pos: Vec<Vec3>,
    /// Intruder bottom height at the last rebuild, m.
    ref_intruder_z: f64,
    /// The intruder load of the last force pass.
    pub load: IntruderLoad,
    /// Where the parallel force pass splits the grains (learned from the threads' speeds).
    #[serde(skip)]
    split: Split,
}

impl World {
    /// A world at its first force evaluation.
    pub fn new(
        grains: Grains,
        walls: Vec<Wall>,
        gravity: Vec3,
        dt: f64,
        laws: Laws,
        skin: f64,
    ) -> Self {
        Self::with_period(grains, walls, None, gravity, dt, laws, skin)
    }

    /// A world at its first force evaluation, with x and y periodic when `period` is given
    /// (the grains are wrapped into the box).
    ///
    /// Panics if a period is shorter than three contact cells (3 (2 R_max + skin)): the
    /// grid would miss pairs. Specs cannot ask for one (the intruder's image rule is
    /// stricter).
    pub fn with_period(
        grains: Grains,
        walls: Vec<Wall>,
        period: Option<Period>,
        gravity: Vec3,
        dt: f64,
        laws: Laws,
        skin: f64,
    ) -> Self {
        if let Some(p) = &period {
            let r_max = grains.radius.iter().cloned().fold(0.0, f64::max);
            let least = 3.0 * (2.0 * r_max + skin);
            assert!(
                p.len[0] >= least && p.len[1] >= least,
                "periods {:?} m shorter than three contact cells ({least} m)",
                p.len
            );
        }
        let mut w = World {
            grains,
            walls,
            period,
            intruder: None,
            gravity,
            dt,
            laws,
            skin,
            steps: 0,
            rebuilds: 0,
            pairs: PairList::default(),
            bodies: BodyList::default(),
            ref_pos: Vec::new(),
            ref_intruder_z: 0.0,
            load: IntruderLoad::default(),
            split: Split::default(),
        };
        w.rebuild_lists();
        w.force_pass(None, None);
        w
    }

    /// Grain positions with x and y wrapped into the periodic box (as they are, without
    /// periodic sides), m: between rebuilds a grain may have drifted across a seam.
    pub fn positions_in_box(&self) -> Vec<Vec3> {
        match &self.period {
            Some(p) => self.grains.pos.iter().map(|&x| p.wrap(x)).collect(),
            None => self.grains.pos.clone(),
        }
    }

    /// A copy of the grains with their positions as [`World::positions_in_box`] gives them.
    pub fn grains_in_box(&self) -> Grains {
        let mut g = self.grains.clone();
        g.pos = self.positions_in_box();
        g
    }

    /// Puts an intruder in (or takes it out). The lists are rebuilt; forces are next
    /// evaluated by the next step (a force pass also advances the contact history, so it is
    /// never run twice on one state).
    pub fn set_intruder(&mut self, intruder: Option<Intruder>) {
        self.intruder = intruder;
        self.rebuild_lists();
    }

    /// Replaces the contact laws (e.g. switching friction on after a frictionless
    /// preparation); they act from the next step on.
    pub fn set_laws(&mut self, laws: Laws) {
        self.laws = laws;
    }

    /// Replaces the time step (s) from the next step on. The contact springs hold
    /// displacements, not rates, so a world at rest stays at rest; a moving one changes its
    /// trajectory, so this is for handing over a settled bed.
    pub fn set_time_step(&mut self, dt: f64) {
        self.dt = dt;
    }

    /// Re-creates the scratch buffers after deserialisation.
    pub fn restore_scratch(&mut self) {
        self.pairs
            .derive_scratch(&self.grains.radius, &self.grains.mass);
        self.bodies.out = vec![BodyOut::default(); self.bodies.body.len()];
    }

    /// Number of listed grain pairs (open or closed).
    pub fn listed_pairs(&self) -> usize {
        self.pairs.len()
    }

    /// The largest j − i of a listed pair (i, j): how far ahead in memory a grain's
    /// partners lie, the window the force sweep keeps in cache (grains).
    pub fn list_reach(&self) -> usize {
        self.pairs.reach
    }

    /// Grains per parallel range in the last force pass (one entry on one thread; the split
    /// follows the threads' measured speeds).
    pub fn range_sizes(&self) -> Vec<usize> {
        let b = self.split.bounds();
        b.windows(2).map(|w| w[1] - w[0]).collect()
    }

    /// Number of closed grain–grain contacts in the last force pass.
    pub fn closed_pair_contacts(&self) -> usize {
        self.pairs.touched.iter().filter(|&&t| t).count()
    }

    /// Total force the grains exert on wall `w` in the last force pass, N (a bed pushes
    /// the floor down: negative z).
    pub fn wall_force(&self, w: usize) -> Vec3 {
        let mut f = Vec3::ZERO;
        for (k, &b) in self.bodies.body.iter().enumerate() {
            if b as usize == w {
                f -= self.bodies.out[k].force;
            }
        }
        f
    }

    /// Approximate bytes held by the state and lists (for memory reports).
    pub fn heap_bytes(&self) -> usize {
        let n = self.grains.len();
        // pos, vel, omega, force, torque, ref_pos, row sums (8 × 24); radius, masses,
        // inverses (4 × 8); id (4)
        let grain = n * (8 * 24 + 4 * 8 + 4);
        // partner, history, out, touched, reverse slot, equivalents; both row offsets; the
        // rings of sums
        let pair = self.pairs.len() * (4 + 24 + 48 + 1 + 4 + 16)
            + 2 * 4 * (n + 1)
            + self.pairs.ring.len() * std::mem::size_of::<GrainSums>()
            + self.pairs.row_ring.len() * std::mem::size_of::<RowSums>();
        let body =
            self.bodies.body.len() * (1 + 4 + 24 + std::mem::size_of::<BodyOut>()) + 4 * (n + 1);
        grain + pair + body
    }

    /// The tangential springs of all listed pairs, keyed by the grains' stable ids
    /// (lower id first; the spring is the lower id's against the other), m.
    pub fn springs_by_id(&self) -> std::collections::BTreeMap<(u32, u32), Vec3> {
        let mut out = std::collections::BTreeMap::new();
        let id = &self.grains.id;
        for i in 0..self.grains.len() {
            for p in self.pairs.offsets[i] as usize..self.pairs.offsets[i + 1] as usize {
                let j = self.pairs.partner[p] as usize;
                let h = self.pairs.history[p];
                if h == Vec3::ZERO {
                    continue;
                }
                if id[i] < id[j] {
                    out.insert((id[i], id[j]), h);
                } else {
                    out.insert((id[j], id[i]), -h);
                }
            }
        }
        out
    }

    /// The grains (positions, velocities, radii… as flat arrays).
    pub fn grains(&self) -> &Grains {
        &self.grains
    }

    /// Time step, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The contact laws of the three kinds of contact.
    pub fn laws(&self) -> &Laws {
        &self.laws
    }

    /// Verlet skin, m (change it with [`World::set_skin`], which rebuilds the lists).
    pub fn skin(&self) -> f64 {
        self.skin
    }

    /// Sets the Verlet skin, m, and rebuilds the neighbour lists with it (lists built with
    /// another skin would miss pairs or carry too many).
    pub fn set_skin(&mut self, skin: f64) {
        if self.skin != skin {
            self.skin = skin;
            self.rebuild_lists();
        }
    }

    /// Rebuilds the neighbour lists now (they are otherwise rebuilt when a grain has moved
    /// half the skin); grains are re-sorted and the contact history carried over.
    pub fn rebuild_now(&mut self) {
        self.rebuild_lists();
    }

    fn rebuild_lists(&mut self) {
        rebuild(
            &mut self.grains,
            &mut self.pairs,
            &mut self.bodies,
            &self.walls,
            self.intruder.as_ref(),
            self.skin,
            self.period.as_ref(),
        );
        self.ref_pos.clone_from(&self.grains.pos);
        self.ref_intruder_z = self.intruder.as_ref().map_or(0.0, |i| i.bottom_z);
        self.rebuilds += 1;
    }

    /// One time step. Infallible.
    pub fn step(&mut self) {
        self.run(1);
    }

    /// Evaluates every contact force once, without moving anything (benchmarks: the
    /// tangential springs advance as in a step, so this is not for use mid-run).
    pub fn evaluate_forces(&mut self) {
        self.force_pass(None, None);
    }

    /// Advances `n` steps.
    pub fn run(&mut self, n: u64) {
        self.run_observed(n, |_, _| {});
    }

    /// Advances `n` steps, calling `after_step` after each with that step's intruder load
    /// and the intruder. Infallible.
    ///
    /// Between two steps of one call the closing half kick of the first, the opening half
    /// kick and the drift of the next run in one pass over the grains (the same operations in
    /// the same order as separate passes, so the same bits); the world is whole again when
    /// the call returns.
    pub fn run_observed(
        &mut self,
        n: u64,
        mut after_step: impl FnMut(&IntruderLoad, Option<&Intruder>),
    ) {
        if n == 0 {
            return;
        }
        let half = 0.5 * self.dt;
        let mut max_disp2 = self.kick_drift(half);
        for s in 0..n {
            let mut intruder_moved = 0.0;
            if let Some(intr) = self.intruder.as_mut() {
                intr.advance(self.dt);
                intruder_moved = (intr.bottom_z - self.ref_intruder_z).abs();
            }
            let limit = 0.5 * self.skin;
            if max_disp2 > limit * limit || intruder_moved > limit {
                self.rebuild_lists();
            }
            let next = (s + 1 < n).then_some(half);
            max_disp2 = self.force_pass(Some(half), next);
            self.steps += 1;
            after_step(&self.load, self.intruder.as_ref());
        }
    }

    /// The opening half kick and the drift of a step; returns the largest squared
    /// displacement since the last rebuild, m².
    fn kick_drift(&mut self, half: f64) -> f64 {
        let dt = self.dt;
        let g = &mut self.grains;
        let ref_pos = &self.ref_pos;
        let (force, torque, inv_mass, inv_inertia) =
            (&g.force, &g.torque, &g.inv_mass, &g.inv_inertia);
        g.pos
            .par_chunks_mut(GRAIN_CHUNK)
            .zip(g.vel.par_chunks_mut(GRAIN_CHUNK))
            .zip(g.omega.par_chunks_mut(GRAIN_CHUNK))
            .enumerate()
            .map(|(c, ((pos, vel), omega))| {
                let base = c * GRAIN_CHUNK;
                let mut m = 0.0f64;
                for k in 0..pos.len() {
                    let i = base + k;
                    let (inv_m, inv_i) = (inv_mass[i], inv_inertia[i]);
                    half_kick(
                        &mut vel[k],
                        &mut omega[k],
                        force[i],
                        torque[i],
                        half,
                        inv_m,
                        inv_i,
                    );
                    pos[k] += vel[k] * dt;
                    m = m.max((pos[k] - ref_pos[i]).norm2());
                }
                m
            })
            .reduce(|| 0.0, f64::max)
    }

    /// Computes every contact force, gathers them per grain (plus gravity), with
    /// `Some(half_dt)` applies the closing half kick, and with `next = Some(half_dt)` the
    /// next step's opening half kick and drift. Returns the largest squared displacement
    /// since the last rebuild after that drift (0 without it), m².
    fn force_pass(&mut self, kick: Option<f64>, next: Option<f64>) -> f64 {
        let g = &mut self.grains;
        let n = g.len();
        let pairs = &mut self.pairs;
        // one ring of sums per parallel range (grown, never shrunk: no allocation per step)
        let (ring, row_ring) = ring_entries(n, pairs.reach);
        if pairs.ring.len() < ring {
            pairs.ring.resize(ring, GrainSums::default());
        }
        if pairs.row_ring.len() < row_ring {
            pairs.row_ring.resize(row_ring, RowSums::default());
        }
        let ctx = PassCtx {
            offsets: &pairs.offsets,
            partner: &pairs.partner,
            image: &pairs.image,
            shifts: self.period.map_or([Vec3::ZERO; 9], |p| p.shifts()),
            rev_offsets: &pairs.rev_offsets,
            rev_slot: &pairs.rev_slot,
            reach: pairs.reach,
            equivalents: &pairs.equivalents,
            out: PairOutSlots::new(&mut pairs.out),
            state: SharedState::new(&mut g.pos, &mut g.vel, &mut g.omega),
            radius: &g.radius,
            mass: &g.mass,
            inv_mass: &g.inv_mass,
            inv_inertia: &g.inv_inertia,
            ref_pos: &self.ref_pos,
            body_offsets: &self.bodies.offsets,
            body: &self.bodies.body,
            walls: &self.walls,
            intruder: self.intruder.as_ref(),
            laws: &self.laws,
            gravity: self.gravity,
            dt: self.dt,
            kick,
            next,
        };
        let slots = PassSlots {
            history: &mut pairs.history,
            touched: &mut pairs.touched,
            row_force: &mut pairs.row_force,
            row_cross: &mut pairs.row_cross,
            ring: &mut pairs.ring[..ring],
            row_ring: &mut pairs.row_ring[..row_ring],
            force: &mut g.force,
            torque: &mut g.torque,
            body_out: &mut self.bodies.out,
            body_history: &mut self.bodies.history,
        };
        // SAFETY: the lists are as `rebuild` or `restore_scratch` derived them.
        let max_disp2 = unsafe { run_force_pass(&ctx, n, slots, &mut self.split) };
        self.load = intruder_load(&self.bodies);
        max_disp2
    }
}

/// The intruder's load from the body contacts, summed in list order.
fn intruder_load(bodies: &BodyList) -> IntruderLoad {
    let mut load = IntruderLoad::default();
    for (k, &b) in bodies.body.iter().enumerate() {
        if b != INTRUDER {
            continue;
        }
        let o = &bodies.out[k];
        if !o.touching {
            continue;
        }
        let f = -o.force; // on the intruder
        load.contacts += 1;
        load.f_total_z += f.z;
        if o.rim {
            load.f_rim_z += f.z;
        }
        match o.face {
            Some(Face::Bottom) => load.f_bottom += f.z,
            Some(Face::Lateral) => {
                // about the contact normal: the normal force and the friction (a rim
                // contact on the lateral face has a tilted normal)
                let fn_ = f.dot(o.normal);
                load.f_lat_normal += fn_.abs();
                load.f_lat_tangential += (f - o.normal * fn_).norm();
                load.f_lateral_z += f.z;
            }
            _ => {}
        }
    }
    load
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::testbed::small_bed;

    /// A settled bed long in x (90 × 25 × 16 mm, about 1,000 grains): many rows, and up to
    /// 7 parallel ranges.
    fn long_bed() -> &'static crate::dem::bed::Bed {
        static BED: std::sync::OnceLock<crate::dem::bed::Bed> = std::sync::OnceLock::new();
        BED.get_or_init(|| {
            let spec = crate::spec::RunSpec::from_toml(
                "[bed]\nwidth = 0.090\nlength = 0.025\nheight = 0.016\nseed = 5\n\
                 [intruder]\nradius = 0.0045\nheight = 0.006\nvelocity = 0.1\n",
            )
            .expect("the test spec is valid");
            crate::dem::bed::BedBuilder::new(&spec).build()
        })
    }

    /// A quarter turn about z, exact in floating point.
    fn quarter_turn(v: Vec3) -> Vec3 {
        Vec3::new(-v.y, v.x, v.z)
    }

    /// `run(n)` fuses the closing kick of a step with the drift of the next; the result is
    /// that of n separate steps to the bit.
    #[test]
    fn fused_steps_equal_single_steps_bit_for_bit() {
        let mut fused = small_bed().world.clone();
        let mut single = fused.clone();
        // stir the bed so that contacts open, close and slide
        for v in fused.grains.vel.iter_mut() {
            *v = Vec3::new(0.15, -0.1, 0.3);
        }
        let rebuilds = fused.rebuilds;
        single.grains.vel.clone_from(&fused.grains.vel);
        fused.run(200);
        for _ in 0..200 {
            single.step();
        }
        assert!(
            fused.rebuilds > rebuilds,
            "the stirred bed rebuilds its lists"
        );
        assert_eq!(fused.grains, single.grains);
        assert_eq!(fused.springs_by_id(), single.springs_by_id());
    }

    /// A loose bed, whose rows close so few contacts that a batch of the lane law would span
    /// more than `FLUSH_ROWS` rows (the sweep then flushes it early, so that the ring of
    /// sums never wraps onto a grain not yet gathered), still sums every contact once: each
    /// grain's force is gravity plus the Hertz force of every grain it overlaps, found by
    /// brute force. At rest with no springs the law is its elastic normal force alone.
    #[test]
    fn a_loose_bed_sums_every_contact_once() {
        use crate::dem::contact::{contact_physics, equivalent_mass, equivalent_radius};
        use crate::dem::contact::{hertz_mindlin, sphere_sphere};
        use crate::dem::force_pass::{ring_len, FLUSH_ROWS};
        use crate::dem::lanes::LANES;
        // a bed whose rows outnumber a ring: three quarters of them without a contact wrap it
        let mut w = long_bed().world.clone();
        // every grain 1% smaller, then (in the new grain order) every 8th of the first quarter
        // 4% larger (well within the skin, so the lists still hold every pair that can touch):
        // only those touch anything, and the other rows close no contact at all
        for r in w.grains.radius.iter_mut() {
            *r *= 0.99;
        }
        w.grains.vel.fill(Vec3::ZERO);
        w.grains.omega.fill(Vec3::ZERO);
        w.pairs.history.fill(Vec3::ZERO);
        w.rebuild_now();
        let n = w.grains.len();
        assert!(
            n - n / 4 > ring_len(w.pairs.reach),
            "{n} grains: too few to wrap a ring"
        );
        for k in (0..n / 4).step_by(8) {
            w.grains.radius[k] *= 1.04 / 0.99;
        }
        w.pairs.derive_scratch(&w.grains.radius, &w.grains.mass);
        // one thread: one range, whose ring the contactless rows would wrap
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("a pool")
            .install(|| w.evaluate_forces());
        let g = &w.grains;
        let closed_in_row = |i: usize| {
            (w.pairs.offsets[i] as usize..w.pairs.offsets[i + 1] as usize)
                .filter(|&p| {
                    let j = w.pairs.partner[p] as usize;
                    sphere_sphere(g.pos[i], g.pos[j], g.radius[i], g.radius[j]).is_some()
                })
                .count()
        };
        let closed: Vec<usize> = (0..n).map(closed_in_row).collect();
        assert!(
            closed
                .windows(FLUSH_ROWS + 1)
                .any(|rows| rows.iter().sum::<usize>() < LANES),
            "no {} rows with fewer than {LANES} contacts: the early flush is not reached",
            FLUSH_ROWS + 1
        );
        let r_max = g.radius.iter().fold(0.0f64, |a, &b| a.max(b));
        let mut compared = 0;
        for i in 0..n {
            // grains that may touch the floor or a wall have body forces besides
            let near_body = w
                .walls
                .iter()
                .any(|wall| (g.pos[i] - wall.point).dot(wall.normal) < 2.0 * r_max);
            if near_body {
                continue;
            }
            let mut expected = w.gravity * g.mass[i];
            for j in (0..n).filter(|&j| j != i) {
                if let Some(touch) = sphere_sphere(g.pos[i], g.pos[j], g.radius[i], g.radius[j]) {
                    let phys = contact_physics(
                        &w.laws.grain,
                        equivalent_radius(g.radius[i], g.radius[j]),
                        equivalent_mass(g.mass[i], g.mass[j]),
                        touch.overlap,
                    );
                    let mut spring = Vec3::ZERO;
                    let f = hertz_mindlin(
                        &w.laws.grain,
                        &phys,
                        touch.normal,
                        Vec3::ZERO,
                        &mut spring,
                        w.dt,
                    );
                    expected += f.force;
                }
            }
            let got = g.force[i];
            assert!(
                (got - expected).norm() <= 1e-12 * (1.0 + expected.norm()),
                "grain {i}: {got:?} against {expected:?}"
            );
            compared += 1;
        }
        assert!(compared > n / 3, "only {compared} of {n} grains compared");
        assert!(
            closed.iter().sum::<usize>() > 20,
            "too few contacts to test: {}",
            closed.iter().sum::<usize>()
        );
    }

    /// The parallel sweep splits the grains into ranges, one per thread; a long bed on 1 to 7
    /// threads (up to 6 ranges, the inner ones with both edges) gives the same bits, with
    /// contacts opening, closing and sliding and lists rebuilt.
    #[test]
    fn any_number_of_ranges_gives_the_same_bits() {
        use crate::dem::force_pass::parallel_ranges;
        let mut start = long_bed().world.clone();
        for (k, v) in start.grains.vel.iter_mut().enumerate() {
            *v = Vec3::new(0.15, -0.1, 0.3 * (k % 3) as f64 - 0.2);
        }
        let n = start.grains.len();
        assert!(
            parallel_ranges(n, start.pairs.reach, 7) >= 4,
            "{n} grains, reach {}: too few ranges to test",
            start.pairs.reach
        );
        let run = |threads: usize, shares: Option<Vec<f64>>| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool");
            let mut w = start.clone();
            if let Some(shares) = shares {
                w.split = Split::pinned(shares);
            }
            pool.install(|| w.run(300));
            w
        };
        let one = run(1, None);
        assert!(one.rebuilds > start.rebuilds, "the stirred bed rebuilds");
        for threads in [2, 3, 4, 7] {
            let other = run(threads, None);
            assert_eq!(other.grains, one.grains, "{threads} threads");
            assert_eq!(
                other.springs_by_id(),
                one.springs_by_id(),
                "{threads} threads"
            );
        }
        // boundaries far from the even split (as slow threads get them)
        for shares in [vec![1.0, 4.0], vec![5.0, 1.0], vec![1.0, 3.0, 0.5]] {
            let threads = shares.len();
            assert_eq!(parallel_ranges(n, start.pairs.reach, threads), threads);
            let other = run(threads, Some(shares.clone()));
            let first = other.split.bounds()[1] as f64;
            let even = n as f64 / threads as f64;
            assert!(
                (first - even).abs() > 0.2 * even,
                "shares {shares:?}: first boundary {first} near the even {even}"
            );
            assert_eq!(other.grains, one.grains, "shares {shares:?}");
            assert_eq!(
                other.springs_by_id(),
                one.springs_by_id(),
                "shares {shares:?}"
            );
        }
    }

    /// A rebuild re-sorts the grains (new indices) and must carry every loaded tangential
    /// spring over to the same pair of grains. Turning the bed a quarter turn about z (exact
    /// in floating point) makes the rebuild's cell order differ from the old one.
    #[test]
    fn contact_history_survives_rebuilds_and_reordering() {
        let mut w = small_bed().world.clone();
        let before = w.springs_by_id();
        assert!(
            before.len() > 100,
            "a settled frictional bed has loaded springs"
        );
        let g = &mut w.grains;
        for v in g
            .pos
            .iter_mut()
            .chain(g.vel.iter_mut())
            .chain(g.omega.iter_mut())
        {
            *v = quarter_turn(*v);
        }
        for h in w.pairs.history.iter_mut() {
            *h = quarter_turn(*h);
        }
        let ids_before = w.grains.id.clone();
        w.rebuild_now();
        let moved = ids_before
            .iter()
            .zip(&w.grains.id)
            .filter(|(a, b)| a != b)
            .count();
        assert!(
            moved > ids_before.len() / 2,
            "the rebuild reordered only {moved} grains"
        );
        let expected: std::collections::BTreeMap<_, _> = before
            .into_iter()
            .map(|(k, h)| (k, quarter_turn(h)))
            .collect();
        assert_eq!(w.springs_by_id(), expected);
    }
}
