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
//! Determinism: each contact's force is computed once into its own slot (a pair pass over
//! the half list, a body pass over grain–wall and grain–intruder contacts); each grain then
//! gathers its slots in a fixed order (partners ascending, then bodies). No sum depends on
//! the thread count or on scheduling, so the trajectory is the same to the bit on 1 or 16
//! threads.

use super::contact::{
    contact_physics, hertz_mindlin, relative_velocity_body, sphere_plane, ContactLaw,
};
use super::grains::Grains;
use super::intruder::{Face, Intruder};
use super::lanes::{pair_law, Batch, LANES};
use super::neighbors::{rebuild, BodyList, BodyOut, PairList, PairOut, Wall, INTRUDER};
use super::vec3::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// Grains per parallel task in the per-grain passes.
const GRAIN_CHUNK: usize = 1024;
/// Rows of the half list per parallel task in the pair pass.
const PAIR_ROWS: usize = 512;

/// The three kinds of contact and their laws.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Laws {
    pub grain: ContactLaw,
    pub wall: ContactLaw,
    pub intruder: ContactLaw,
}

/// The forces the grains exert on the intruder in one step (DESIGN.md protocol, step 4), N.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IntruderLoad {
    /// Vertical force on the bottom face, positive up (resisting the motion).
    pub f_bottom: f64,
    /// Σ |F · n_face| over lateral contacts.
    pub f_lat_normal: f64,
    /// Σ |F − (F · n_face) n_face| over lateral contacts.
    pub f_lat_tangential: f64,
    /// Vertical resultant on the side faces.
    pub f_lateral_z: f64,
    /// Vertical resultant on the whole intruder.
    pub f_total_z: f64,
    /// Number of closed contacts.
    pub contacts: u32,
}

/// A DEM system: grains, fixed walls, an optional intruder, and the contact lists.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub grains: Grains,
    pub walls: Vec<Wall>,
    pub intruder: Option<Intruder>,
    /// Gravitational acceleration, m/s².
    pub gravity: Vec3,
    /// Time step, s.
    pub dt: f64,
    pub laws: Laws,
    /// Verlet skin, m.
    pub skin: f64,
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
        let mut w = World {
            grains,
            walls,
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
        };
        w.rebuild_lists();
        w.force_pass(None, None);
        w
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

    /// Re-creates the scratch buffers after deserialisation.
    pub fn restore_scratch(&mut self) {
        self.pairs.derive_scratch(self.grains.len());
        self.bodies.out = vec![BodyOut::default(); self.bodies.body.len()];
    }

    /// Number of listed grain pairs (open or closed).
    pub fn listed_pairs(&self) -> usize {
        self.pairs.len()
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
        // partner, history, out, touched, reverse slot; both row offsets
        let pair = self.pairs.len() * (4 + 24 + 48 + 1 + 4) + 2 * 4 * (n + 1);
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
        let g = &self.grains;
        let ctx = PairCtx {
            offsets: &self.pairs.offsets,
            partner: &self.pairs.partner,
            rev_slot: &self.pairs.rev_slot,
            pos: &g.pos,
            vel: &g.vel,
            omega: &g.omega,
            radius: &g.radius,
            mass: &g.mass,
            law: &self.laws.grain,
            dt: self.dt,
        };
        let n = g.len();
        let slots = PairSlots {
            history: &mut self.pairs.history,
            out: PairOutSlots::new(&mut self.pairs.out),
            touched: &mut self.pairs.touched,
            row_force: &mut self.pairs.row_force,
            row_cross: &mut self.pairs.row_cross,
        };
        pair_rows(&ctx, 0..n, slots);

        let g = &mut self.grains;
        let ctx = GatherCtx {
            pairs: &self.pairs,
            body_offsets: &self.bodies.offsets,
            body: &self.bodies.body,
            walls: &self.walls,
            intruder: self.intruder.as_ref(),
            laws: &self.laws,
            gravity: self.gravity,
            dt: self.dt,
            kick,
            next,
            radius: &g.radius,
            mass: &g.mass,
            inv_mass: &g.inv_mass,
            inv_inertia: &g.inv_inertia,
            ref_pos: &self.ref_pos,
        };
        let slots = GatherSlots {
            pos: &mut g.pos,
            vel: &mut g.vel,
            omega: &mut g.omega,
            force: &mut g.force,
            torque: &mut g.torque,
            body_out: &mut self.bodies.out,
            body_history: &mut self.bodies.history,
        };
        let max_disp2 = gather_rows(&ctx, 0..n, slots);
        self.load = intruder_load(&self.bodies);
        max_disp2
    }
}

/// A half kick over `h` (s) of a grain's velocity (m/s) and spin (rad/s) by its force `f`
/// (N) and torque `t` (N·m), with 1/m (1/kg) and 1/I (1/(kg·m²)).
#[inline(always)]
fn half_kick(vel: &mut Vec3, omega: &mut Vec3, f: Vec3, t: Vec3, h: f64, inv_m: f64, inv_i: f64) {
    *vel += f * (h * inv_m);
    *omega += t * (h * inv_i);
}

/// Grains per task in the gather pass.
const GATHER_ROWS: usize = 256;

/// Everything the gather pass reads.
struct GatherCtx<'a> {
    pairs: &'a PairList,
    body_offsets: &'a [u32],
    body: &'a [u8],
    walls: &'a [Wall],
    intruder: Option<&'a Intruder>,
    laws: &'a Laws,
    gravity: Vec3,
    dt: f64,
    kick: Option<f64>,
    next: Option<f64>,
    radius: &'a [f64],
    mass: &'a [f64],
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    ref_pos: &'a [Vec3],
}

/// What the gather pass writes for a range of grains (and their body contacts).
struct GatherSlots<'a> {
    pos: &'a mut [Vec3],
    vel: &'a mut [Vec3],
    omega: &'a mut [Vec3],
    force: &'a mut [Vec3],
    torque: &'a mut [Vec3],
    body_out: &'a mut [BodyOut],
    body_history: &'a mut [Vec3],
}

impl GatherSlots<'_> {
    /// Splits at grain `rows_at` and body contact `bodies_at` (both relative).
    fn split_at(&mut self, rows_at: usize, bodies_at: usize) -> (GatherSlots<'_>, GatherSlots<'_>) {
        let (p1, p2) = self.pos.split_at_mut(rows_at);
        let (v1, v2) = self.vel.split_at_mut(rows_at);
        let (w1, w2) = self.omega.split_at_mut(rows_at);
        let (f1, f2) = self.force.split_at_mut(rows_at);
        let (t1, t2) = self.torque.split_at_mut(rows_at);
        let (o1, o2) = self.body_out.split_at_mut(bodies_at);
        let (h1, h2) = self.body_history.split_at_mut(bodies_at);
        (
            GatherSlots {
                pos: p1,
                vel: v1,
                omega: w1,
                force: f1,
                torque: t1,
                body_out: o1,
                body_history: h1,
            },
            GatherSlots {
                pos: p2,
                vel: v2,
                omega: w2,
                force: f2,
                torque: t2,
                body_out: o2,
                body_history: h2,
            },
        )
    }
}

/// The gather pass over grains `rows`: each grain's body contacts (walls, intruder), then
/// its force and torque summed in a fixed order (gravity, the pairs where it is the upper
/// partner ascending, its own row, its bodies), the kicks and the drift. Returns the largest
/// squared displacement since the last rebuild after the drift, m².
fn gather_rows(ctx: &GatherCtx, rows: Range<usize>, mut slots: GatherSlots) -> f64 {
    if rows.len() > GATHER_ROWS {
        let mid = rows.start + rows.len() / 2;
        let split = (ctx.body_offsets[mid] - ctx.body_offsets[rows.start]) as usize;
        let (s1, s2) = slots.split_at(mid - rows.start, split);
        let (a, b) = rayon::join(
            || gather_rows(ctx, rows.start..mid, s1),
            || gather_rows(ctx, mid..rows.end, s2),
        );
        return a.max(b);
    }
    let row_base = rows.start;
    let body_base = ctx.body_offsets.get(rows.start).map_or(0, |&o| o as usize);
    let pairs = ctx.pairs;
    let mut max_disp2 = 0.0f64;
    for i in rows {
        let k = i - row_base;
        let (r, m) = (ctx.radius[i], ctx.mass[i]);
        let mut f = ctx.gravity * m;
        let mut cross = Vec3::ZERO;
        for o in &pairs.out[pairs.rev_offsets[i] as usize..pairs.rev_offsets[i + 1] as usize] {
            f -= o.force;
            cross += o.cross;
        }
        f += pairs.row_force[i];
        cross += pairs.row_cross[i];
        for q in ctx.body_offsets[i] as usize..ctx.body_offsets[i + 1] as usize {
            let slot = q - body_base;
            let o = body_contact(
                ctx,
                slots.pos[k],
                r,
                m,
                slots.vel[k],
                slots.omega[k],
                ctx.body[q],
                &mut slots.body_history[slot],
            );
            slots.body_out[slot] = o;
            f += o.force;
            cross += o.cross;
        }
        let t = cross * (-r);
        if ctx.next.is_none() {
            // Within a run the next drift uses f and t directly; the arrays are only read
            // between runs (the first kick of the next run, output).
            slots.force[k] = f;
            slots.torque[k] = t;
        }
        let (inv_m, inv_i) = (ctx.inv_mass[i], ctx.inv_inertia[i]);
        if let Some(h) = ctx.kick {
            half_kick(
                &mut slots.vel[k],
                &mut slots.omega[k],
                f,
                t,
                h,
                inv_m,
                inv_i,
            );
        }
        if let Some(h) = ctx.next {
            half_kick(
                &mut slots.vel[k],
                &mut slots.omega[k],
                f,
                t,
                h,
                inv_m,
                inv_i,
            );
            slots.pos[k] += slots.vel[k] * ctx.dt;
            max_disp2 = max_disp2.max((slots.pos[k] - ctx.ref_pos[i]).norm2());
        }
    }
    max_disp2
}

/// Everything the pair pass reads.
struct PairCtx<'a> {
    offsets: &'a [u32],
    partner: &'a [u32],
    rev_slot: &'a [u32],
    pos: &'a [Vec3],
    vel: &'a [Vec3],
    omega: &'a [Vec3],
    radius: &'a [f64],
    mass: &'a [f64],
    law: &'a ContactLaw,
    dt: f64,
}

/// What the pair pass writes for a range of rows: each listed pair's slots and each row's
/// sums (the force and n × F_t of the row's contacts on its grain, partners ascending).
struct PairSlots<'a> {
    history: &'a mut [Vec3],
    out: PairOutSlots<'a>,
    touched: &'a mut [bool],
    row_force: &'a mut [Vec3],
    row_cross: &'a mut [Vec3],
}

impl PairSlots<'_> {
    /// Splits at row `rows_at` and listed pair `pairs_at` (both relative to the start).
    fn split_at(&mut self, rows_at: usize, pairs_at: usize) -> (PairSlots<'_>, PairSlots<'_>) {
        let (h1, h2) = self.history.split_at_mut(pairs_at);
        let (t1, t2) = self.touched.split_at_mut(pairs_at);
        let (f1, f2) = self.row_force.split_at_mut(rows_at);
        let (c1, c2) = self.row_cross.split_at_mut(rows_at);
        (
            PairSlots {
                history: h1,
                out: self.out,
                touched: t1,
                row_force: f1,
                row_cross: c1,
            },
            PairSlots {
                history: h2,
                out: self.out,
                touched: t2,
                row_force: f2,
                row_cross: c2,
            },
        )
    }
}

/// The pair results in reverse order, shared by the tasks of the pair pass. Every listed
/// pair owns exactly one slot (`rev_slot` is a permutation, see
/// [`reverse_index`]), and only that pair's task writes it; nothing reads the slots until
/// the pass has joined.
#[derive(Clone, Copy)]
struct PairOutSlots<'a> {
    ptr: *mut PairOut,
    len: usize,
    _slots: std::marker::PhantomData<&'a mut [PairOut]>,
}

// SAFETY: tasks write disjoint slots (one per pair, a permutation) and none reads them during
// the pass, so sharing the pointer between threads is race-free.
unsafe impl Send for PairOutSlots<'_> {}
unsafe impl Sync for PairOutSlots<'_> {}

impl<'a> PairOutSlots<'a> {
    fn new(out: &'a mut [PairOut]) -> Self {
        PairOutSlots {
            ptr: out.as_mut_ptr(),
            len: out.len(),
            _slots: std::marker::PhantomData,
        }
    }

    /// Writes slot `k`, which belongs to the calling task's pair.
    #[inline(always)]
    fn write(self, k: usize, value: PairOut) {
        assert!(k < self.len, "pair slot {k} out of {}", self.len);
        // SAFETY: in bounds (checked), and slot k is this pair's alone (see the type).
        unsafe { self.ptr.add(k).write(value) }
    }
}

/// The closed contacts of a leaf of the pair pass, waiting for the lane law: their slots
/// (relative to the leaf's first pair), rows (relative to its first row), and the batch.
struct Closed {
    slot: [u32; LANES],
    row: [u32; LANES],
    batch: Batch,
}

/// The pair pass over `rows` of the half list. Splits the rows in halves on the rayon pool
/// down to [`PAIR_ROWS`].
///
/// A leaf sweeps its pairs once to find the closed contacts (no branch per pair: which half
/// of the listed pairs is open is unpredictable), clearing the springs of open pairs; closed
/// contacts are gathered [`LANES`] at a time into a structure of arrays for the lane law
/// ([`pair_law`]), and the results scattered back to the pair slots and the row sums in
/// list order.
fn pair_rows(ctx: &PairCtx, rows: Range<usize>, mut slots: PairSlots) {
    if rows.len() > PAIR_ROWS {
        let mid = rows.start + rows.len() / 2;
        let split = (ctx.offsets[mid] - ctx.offsets[rows.start]) as usize;
        let (s1, s2) = slots.split_at(mid - rows.start, split);
        rayon::join(
            || pair_rows(ctx, rows.start..mid, s1),
            || pair_rows(ctx, mid..rows.end, s2),
        );
        return;
    }
    if rows.is_empty() {
        return;
    }
    let row_base = rows.start;
    let base = ctx.offsets[rows.start] as usize;
    let mut closed = Closed {
        slot: [0; LANES],
        row: [0; LANES],
        batch: Batch::default(),
    };
    // Kept out of `closed` so that it stays in a register.
    let mut n_closed = 0;
    for i in rows {
        let (xi, ri) = (ctx.pos[i], ctx.radius[i]);
        // the row's sums start here, before any batch holding its contacts is flushed
        slots.row_force[i - row_base] = Vec3::ZERO;
        slots.row_cross[i - row_base] = Vec3::ZERO;
        for p in ctx.offsets[i] as usize..ctx.offsets[i + 1] as usize {
            let j = ctx.partner[p] as usize;
            let slot = p - base;
            let rsum = ri + ctx.radius[j];
            let r2 = (xi - ctx.pos[j]).norm2();
            let touching = r2 < rsum * rsum && r2 != 0.0;
            // A contact that has just opened: clear its slot and spring (rare, so the
            // branch is predictable).
            let just_opened = slots.touched[slot] as u8 > touching as u8;
            if just_opened {
                slots.history[slot] = Vec3::ZERO;
                slots
                    .out
                    .write(ctx.rev_slot[p] as usize, PairOut::default());
            }
            slots.touched[slot] = touching;
            closed.slot[n_closed] = slot as u32;
            closed.row[n_closed] = (i - row_base) as u32;
            n_closed += touching as usize;
            if n_closed == LANES {
                pair_batch(ctx, row_base, base, &mut closed, n_closed, &mut slots);
                n_closed = 0;
            }
        }
    }
    pair_batch(ctx, row_base, base, &mut closed, n_closed, &mut slots);
}

/// Gathers the `n` buffered closed contacts into the batch, applies the lane law, scatters
/// the forces back (pair slots, row sums in list order).
fn pair_batch(
    ctx: &PairCtx,
    row_base: usize,
    base: usize,
    closed: &mut Closed,
    n: usize,
    slots: &mut PairSlots,
) {
    let b = &mut closed.batch;
    for k in 0..n {
        let slot = closed.slot[k] as usize;
        let i = row_base + closed.row[k] as usize;
        let j = ctx.partner[base + slot] as usize;
        let (ri, rj) = (ctx.radius[i], ctx.radius[j]);
        let d = ctx.pos[i] - ctx.pos[j];
        let dv = ctx.vel[i] - ctx.vel[j];
        let w = ctx.omega[i] * ri + ctx.omega[j] * rj;
        let h = slots.history[slot];
        (b.dx[k], b.dy[k], b.dz[k]) = (d.x, d.y, d.z);
        (b.ri[k], b.rj[k]) = (ri, rj);
        (b.mi[k], b.mj[k]) = (ctx.mass[i], ctx.mass[j]);
        (b.vx[k], b.vy[k], b.vz[k]) = (dv.x, dv.y, dv.z);
        (b.wx[k], b.wy[k], b.wz[k]) = (w.x, w.y, w.z);
        (b.hx[k], b.hy[k], b.hz[k]) = (h.x, h.y, h.z);
    }
    pair_law(ctx.law, ctx.dt, b, n);
    for k in 0..n {
        let slot = closed.slot[k] as usize;
        let row = closed.row[k] as usize;
        let force = Vec3::new(b.fx[k], b.fy[k], b.fz[k]);
        let cross = Vec3::new(b.cx[k], b.cy[k], b.cz[k]);
        slots.history[slot] = Vec3::new(b.hx[k], b.hy[k], b.hz[k]);
        slots
            .out
            .write(ctx.rev_slot[base + slot] as usize, PairOut { force, cross });
        slots.row_force[row] += force;
        slots.row_cross[row] += cross;
    }
}

/// One grain–body contact: geometry by body kind, then the shared physics and law. The
/// grain: centre `c` (m), radius `r` (m), mass `m` (kg), velocity `v` (m/s), spin `w`
/// (rad/s); `xi` its spring against the body (m).
#[allow(clippy::too_many_arguments)]
#[inline]
fn body_contact(
    ctx: &GatherCtx,
    c: Vec3,
    r: f64,
    m: f64,
    v: Vec3,
    w: Vec3,
    body: u8,
    xi: &mut Vec3,
) -> BodyOut {
    let laws = ctx.laws;
    let (touch, law, v_body, face, face_normal) = if body == INTRUDER {
        let Some(intr) = ctx.intruder else {
            *xi = Vec3::ZERO;
            return BodyOut::default();
        };
        match intr.touch(c, r) {
            Some(t) => (
                t.touch,
                &laws.intruder,
                intr.velocity(),
                Some(t.face),
                t.face_normal,
            ),
            None => {
                *xi = Vec3::ZERO;
                return BodyOut::default();
            }
        }
    } else {
        let wall = ctx.walls[body as usize];
        match sphere_plane(c, r, wall.point, wall.normal) {
            Some(t) => (t, &laws.wall, Vec3::ZERO, None, Vec3::ZERO),
            None => {
                *xi = Vec3::ZERO;
                return BodyOut::default();
            }
        }
    };
    let phys = contact_physics(law, r, m, touch.overlap);
    let v_rel = relative_velocity_body(v, w, r, touch.normal, v_body);
    let f = hertz_mindlin(law, &phys, touch.normal, v_rel, xi, ctx.dt);
    BodyOut {
        force: f.force,
        cross: touch.normal.cross(f.tangential),
        face_normal,
        touching: true,
        face,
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
        match o.face {
            Some(Face::Bottom) => load.f_bottom += f.z,
            Some(Face::Lateral) => {
                let fn_ = f.dot(o.face_normal);
                load.f_lat_normal += fn_.abs();
                load.f_lat_tangential += (f - o.face_normal * fn_).norm();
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
