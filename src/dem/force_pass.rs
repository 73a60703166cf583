//! The force pass of a step as one sweep over the grains: each grain's row of the half
//! list (its contacts with higher-numbered partners), then, as soon as nothing can still add
//! to it, the grain's gather (its force and torque, its wall and intruder contacts, the
//! closing half kick and the next step's opening kick and drift).
//!
//! ```text
//!   for i = 0, 1, … (grains in cell order):
//!     row i:    every listed pair (i, j), j > i: detect, law (in lanes, 32 at a time),
//!               F_ij onto i's row sum and −F_ij onto j's running sum
//!     gather k: once the rows up to k are done (no later row lists k):
//!               F_k = running sum + row sum + body contacts, then kick (and drift) k
//! ```
//!
//! Rows only list higher partners, so grain k is final once row k is done: the sweep reads
//! and writes each grain within a short window (`reach` = the largest j − i listed, about one
//! slab of cells across the bed's two shorter extents), and the state stays in cache between
//! a grain's use as a partner and its own gather, where two passes over the whole bed would
//! stream it twice (at 200,000 grains the bed no longer fits in cache).
//!
//! Prefetch: the sweep's first reads of a grain's state are as the partner of a row `reach`
//! rows before its own, and the list's per-pair arrays are read row by row; both are
//! streams, but too many at once (a dozen arrays, three places in the grain order) for the
//! hardware prefetcher to follow. Each row asks the cache for the state of the grain
//! entering the window ([`GRAIN_AHEAD`] past `i + reach`) and for the per-pair data of the row
//! [`ROWS_AHEAD`] on, the loads that `perf annotate` found waiting at 200,000 grains. A
//! prefetch changes no value.
//!
//! Parallel: the grains are split into contiguous ranges, one per thread, each at least two
//! reaches long, with shares of the work that follow the threads' measured speeds
//! ([`Split`]: a slow core gets fewer grains). A range's last `reach` rows (its tail) list
//! grains of the next range (its head), so each range first does its tail rows and raises a
//! flag, then its other rows in one pass; its head and tail grains are summed from per-pair
//! slots (`PairList::out`), the head once the previous range's flag is up. The threads wait
//! for each other by spinning on flags (a few microseconds), not in a join that would put
//! them to sleep. Every sum runs in the same order whatever the split (gravity, partners
//! ascending, the own row, bodies), so the trajectory is the same to the bit on any number of
//! threads and wherever the boundaries fall.

use super::contact::{contact_physics, hertz_mindlin, relative_velocity_body, sphere_plane, Laws};
use super::intruder::Intruder;
use super::lanes::{pair_law, Batch, LANES};
use super::neighbors::{BodyOut, GrainSums, PairEquivalents, PairOut, RowSums, Wall, INTRUDER};
use super::vec3::Vec3;
use std::marker::PhantomData;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Parallel ranges per pool thread (more would balance a disturbed machine better, but each
/// range sums its first and last `reach` grains from per-pair slots, out of the one-pass
/// order; one per thread measured fastest).
const RANGES_PER_THREAD: usize = 1;

/// How far past the window's leading edge (`i + reach`) row `i` prefetches a grain's state,
/// grains: enough to cover a memory latency at about 100 ns a row (8 to 160 measured alike).
const GRAIN_AHEAD: usize = 24;
/// How many rows ahead row `i` prefetches the per-pair data.
const ROWS_AHEAD: usize = 8;

/// The longest a row's batched contacts wait for the lane law, rows: the sweep flushes the
/// batch early rather than let a grain's sums live longer (beds so loose that 32 contacts
/// take more rows).
pub(crate) const FLUSH_ROWS: usize = 256;

/// Entries of a range's ring of [`GrainSums`] for a list of reach `reach`: a power of two
/// (indexed by grain & (len − 1)) that holds every grain from the oldest not yet gathered
/// (at most [`FLUSH_ROWS`] rows back) to the furthest partner of the current row.
pub(crate) fn ring_len(reach: usize) -> usize {
    (reach + FLUSH_ROWS + 1).next_power_of_two()
}

/// Entries of a range's ring of [`RowSums`]: a power of two that holds every row from the
/// oldest not yet gathered (at most [`FLUSH_ROWS`] rows back) to the current one.
pub(crate) const ROW_RING: usize = (FLUSH_ROWS + 1).next_power_of_two();

/// Grain i's entry in its range's ring of [`RowSums`].
#[inline(always)]
fn row_entry(i: usize) -> usize {
    i & (ROW_RING - 1)
}

/// Entries of all the rings a pass over `n` grains with a list of reach `reach` uses on the
/// current rayon pool, one of each per parallel range: of running sums ([`ring_len`]) and of
/// row sums ([`ROW_RING`]).
pub(crate) fn ring_entries(n: usize, reach: usize) -> (usize, usize) {
    let ranges = parallel_ranges(n, reach, rayon::current_num_threads());
    (ranges * ring_len(reach), ranges * ROW_RING)
}

/// Asks the cache for the line at `p` (a hint: a prefetch never faults and reads nothing,
/// so `p` may lie past an allocation's end, computed with `wrapping_add`).
#[inline(always)]
fn prefetch_line<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        // SAFETY: as above: no access is made.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(p.cast::<i8>()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Asks the cache for the line holding `slice[k]` (a `k` past the end is harmless).
#[inline(always)]
fn prefetch<T>(slice: &[T], k: usize) {
    prefetch_line(slice.as_ptr().wrapping_add(k));
}

/// Everything the sweep reads, and the shared state it updates.
pub(crate) struct PassCtx<'a> {
    /// The half list: row starts, upper partners, reverse index (see `PairList`).
    pub offsets: &'a [u32],
    pub partner: &'a [u32],
    pub rev_offsets: &'a [u32],
    pub rev_slot: &'a [u32],
    /// With periodic sides, each pair's image code and the shift of each code (m), added to
    /// x_i − x_j; empty without.
    pub image: &'a [u8],
    pub shifts: [Vec3; 9],
    /// The largest j − i of a listed pair (i, j).
    pub reach: usize,
    /// Each listed pair's equivalent radius and mass.
    pub equivalents: &'a [PairEquivalents],
    /// The per-pair results, in reverse order, of contacts whose upper grain is among a
    /// range's first or last `reach` grains (summed out of the one-pass order).
    pub out: PairOutSlots<'a>,
    /// Positions, velocities and spins.
    pub state: SharedState<'a>,
    /// Radius (m), mass (kg), 1/m (1/kg), 1/I (1/(kg·m²)) per grain.
    pub radius: &'a [f64],
    pub mass: &'a [f64],
    pub inv_mass: &'a [f64],
    pub inv_inertia: &'a [f64],
    /// Positions at the last rebuild, m.
    pub ref_pos: &'a [Vec3],
    /// Body contacts: row starts per grain, body of each contact.
    pub body_offsets: &'a [u32],
    pub body: &'a [u8],
    pub walls: &'a [Wall],
    pub intruder: Option<&'a Intruder>,
    pub laws: &'a Laws,
    /// Gravitational acceleration, m/s².
    pub gravity: Vec3,
    /// Time step, s.
    pub dt: f64,
    /// The closing half kick's half step, s, if any.
    pub kick: Option<f64>,
    /// The next step's half step, s, if its opening kick and drift are fused in.
    pub next: Option<f64>,
}

/// What the sweep writes, split by range: per listed pair of the range's rows, per grain of
/// the range, per body contact of the range's grains.
pub(crate) struct PassSlots<'a> {
    /// Tangential spring ξ per pair, m.
    pub history: &'a mut [Vec3],
    /// Whether each pair touched in this pass.
    pub touched: &'a mut [bool],
    /// Per grain: the force (N) and n × F_t (N) of its own row, for the grains summed from
    /// the pair slots (a range's first and last `reach`).
    pub row_force: &'a mut [Vec3],
    pub row_cross: &'a mut [Vec3],
    /// The sums of the grains gathered from running sums, in a ring per range
    /// ([`ring_len`] entries, grain i at i & (len − 1)): the live ones are a few thousand
    /// grains, which stay in cache where a whole array's fresh lines would come from memory.
    pub ring: &'a mut [GrainSums],
    /// The row sums of the grains gathered from running sums, in a ring per range
    /// ([`ROW_RING`] entries, grain i at i & (len − 1)).
    pub row_ring: &'a mut [RowSums],
    /// Per grain: the total force (N) and torque (N·m), written when the run ends.
    pub force: &'a mut [Vec3],
    pub torque: &'a mut [Vec3],
    /// Per body contact: its result and its spring (m).
    pub body_out: &'a mut [BodyOut],
    pub body_history: &'a mut [Vec3],
}

impl PassSlots<'_> {
    /// Splits at grain `rows_at`, listed pair `pairs_at` and body contact `bodies_at` (all
    /// relative to the start).
    fn split_at(
        &mut self,
        rows_at: usize,
        pairs_at: usize,
        bodies_at: usize,
        ring_at: usize,
        row_ring_at: usize,
    ) -> (PassSlots<'_>, PassSlots<'_>) {
        let (h1, h2) = self.history.split_at_mut(pairs_at);
        let (t1, t2) = self.touched.split_at_mut(pairs_at);
        let (rf1, rf2) = self.row_force.split_at_mut(rows_at);
        let (rc1, rc2) = self.row_cross.split_at_mut(rows_at);
        let (s1, s2) = self.ring.split_at_mut(ring_at);
        let (w1, w2) = self.row_ring.split_at_mut(row_ring_at);
        let (f1, f2) = self.force.split_at_mut(rows_at);
        let (q1, q2) = self.torque.split_at_mut(rows_at);
        let (o1, o2) = self.body_out.split_at_mut(bodies_at);
        let (b1, b2) = self.body_history.split_at_mut(bodies_at);
        (
            PassSlots {
                history: h1,
                touched: t1,
                row_force: rf1,
                row_cross: rc1,
                ring: s1,
                row_ring: w1,
                force: f1,
                torque: q1,
                body_out: o1,
                body_history: b1,
            },
            PassSlots {
                history: h2,
                touched: t2,
                row_force: rf2,
                row_cross: rc2,
                ring: s2,
                row_ring: w2,
                force: f2,
                torque: q2,
                body_out: o2,
                body_history: b2,
            },
        )
    }
}

/// The grains' positions (m), velocities (m/s) and spins (rad/s), shared by the tasks of
/// the sweep: a grain is read as a partner by the rows of lower grains and written by its
/// own gather.
///
/// The sweep orders the two: a grain is gathered only when every row that lists it is done
/// (in its own range, or, for a range's first grains, in the previous range's tail, whose
/// flag it waits for), and a range never gathers the grains that rows of another running
/// range can read. So no element is
/// written while another task reads it.
#[derive(Clone, Copy)]
pub(crate) struct SharedState<'a> {
    pos: *mut Vec3,
    vel: *mut Vec3,
    omega: *mut Vec3,
    len: usize,
    _state: PhantomData<&'a mut [Vec3]>,
}

// SAFETY: see the type: the sweep never writes an element that another task may read or
// write at the same time.
unsafe impl Send for SharedState<'_> {}
unsafe impl Sync for SharedState<'_> {}

impl<'a> SharedState<'a> {
    pub fn new(pos: &'a mut [Vec3], vel: &'a mut [Vec3], omega: &'a mut [Vec3]) -> Self {
        assert!(pos.len() == vel.len() && pos.len() == omega.len());
        SharedState {
            pos: pos.as_mut_ptr(),
            vel: vel.as_mut_ptr(),
            omega: omega.as_mut_ptr(),
            len: pos.len(),
            _state: PhantomData,
        }
    }

    /// Position of grain `i`, m.
    ///
    /// # Safety
    /// `i` is a grain (< n; not checked here: these reads are the sweep's innermost loop)
    /// and no other task writes grain `i` now (see the type).
    #[inline(always)]
    unsafe fn pos(self, i: usize) -> Vec3 {
        debug_assert!(i < self.len, "grain {i} out of {}", self.len);
        unsafe { self.pos.add(i).read() }
    }

    /// Velocity (m/s) and spin (rad/s) of grain `i`.
    ///
    /// # Safety
    /// As [`Self::pos`].
    #[inline(always)]
    unsafe fn motion(self, i: usize) -> (Vec3, Vec3) {
        debug_assert!(i < self.len, "grain {i} out of {}", self.len);
        unsafe { (self.vel.add(i).read(), self.omega.add(i).read()) }
    }

    /// Position (m), velocity (m/s) and spin (rad/s) of grain `i`.
    ///
    /// # Safety
    /// As [`Self::pos`].
    #[inline(always)]
    unsafe fn get(self, i: usize) -> (Vec3, Vec3, Vec3) {
        debug_assert!(i < self.len, "grain {i} out of {}", self.len);
        unsafe {
            (
                self.pos.add(i).read(),
                self.vel.add(i).read(),
                self.omega.add(i).read(),
            )
        }
    }

    /// Asks the cache for grain `i`'s position, velocity and spin (a hint, see
    /// [`prefetch`]; an `i` past the grains is harmless).
    #[inline(always)]
    fn prefetch(self, i: usize) {
        for p in [self.pos, self.vel, self.omega] {
            prefetch_line(p.wrapping_add(i).cast_const());
        }
    }

    /// Sets grain `i`'s state.
    ///
    /// # Safety
    /// `i` is a grain (< n) and no other task reads or writes grain `i` now (see the type).
    #[inline(always)]
    unsafe fn set(self, i: usize, pos: Vec3, vel: Vec3, omega: Vec3) {
        debug_assert!(i < self.len, "grain {i} out of {}", self.len);
        unsafe {
            self.pos.add(i).write(pos);
            self.vel.add(i).write(vel);
            self.omega.add(i).write(omega);
        }
    }
}

/// The per-pair result slots in reverse order, shared by the tasks of the sweep. Every
/// listed pair owns exactly one slot (`rev_slot` is a permutation) and only the task of its
/// row writes it; a slot is read only by the gather of the pair's upper grain, after that
/// row is done.
#[derive(Clone, Copy)]
pub(crate) struct PairOutSlots<'a> {
    ptr: *mut PairOut,
    len: usize,
    _slots: PhantomData<&'a mut [PairOut]>,
}

// SAFETY: tasks write disjoint slots (one per pair, a permutation), and a slot is read only
// after its writer has joined (see the type).
unsafe impl Send for PairOutSlots<'_> {}
unsafe impl Sync for PairOutSlots<'_> {}

impl<'a> PairOutSlots<'a> {
    pub fn new(out: &'a mut [PairOut]) -> Self {
        PairOutSlots {
            ptr: out.as_mut_ptr(),
            len: out.len(),
            _slots: PhantomData,
        }
    }

    /// Writes slot `k`.
    ///
    /// # Safety
    /// `k` is a slot (< the number of pairs; not checked here) of the calling task's pair.
    #[inline(always)]
    unsafe fn write(self, k: usize, value: PairOut) {
        debug_assert!(k < self.len, "pair slot {k} out of {}", self.len);
        // SAFETY: in bounds, and slot k is this pair's alone (the caller's contract).
        unsafe { self.ptr.add(k).write(value) }
    }

    /// Reads slot `k`.
    ///
    /// # Safety
    /// `k` is a slot, and the task that writes it has joined the caller (see the type).
    #[inline(always)]
    unsafe fn read(self, k: usize) -> PairOut {
        debug_assert!(k < self.len, "pair slot {k} out of {}", self.len);
        unsafe { self.ptr.add(k).read() }
    }
}

/// Runs the force pass over all `n` grains, split as `split` plans it (and measuring the
/// ranges for the next plan); returns the largest squared displacement since the last
/// rebuild after the fused drift (0 without one), m².
///
/// # Safety
/// The lists are whole, as [`PairList::derive_scratch`](super::neighbors::PairList::derive_scratch)
/// leaves them: every partner is a grain (< n), `rev_slot` is a permutation of the pairs and
/// `rev_offsets` its runs per grain. The sweep indexes the state and the result slots by them
/// without a bounds check (the lengths are checked here).
pub(crate) unsafe fn run_force_pass(
    ctx: &PassCtx,
    n: usize,
    mut slots: PassSlots,
    split: &mut Split,
) -> f64 {
    let pairs = ctx.partner.len();
    assert!(
        ctx.state.len == n
            && ctx.offsets.len() == n + 1
            && ctx.rev_offsets.len() == n + 1
            && ctx.rev_slot.len() == pairs
            && ctx.out.len == pairs,
        "the sweep's lists do not match {n} grains and {pairs} pairs"
    );
    let ranges = parallel_ranges(n, ctx.reach, rayon::current_num_threads());
    assert_eq!(
        (slots.ring.len(), slots.row_ring.len()),
        ring_entries(n, ctx.reach),
        "the sweep's rings do not match {ranges} ranges"
    );
    split.plan(ctx, n, ranges);
    let edges = Edges {
        left: None,
        right: None,
    };
    let max_disp2 = sweep(ctx, split, 0..ranges, edges, &mut slots).max_disp2;
    split.learn(ctx);
    max_disp2
}

/// Where the parallel sweep splits the grains. Each range's share of the work (listed pairs
/// plus grains) follows the measured speed of the thread that ran it in the last steps, so a
/// core that runs slower (shared with another guest, a different clock) gets fewer grains
/// and the other does not wait for it. The split changes no result: every sum runs in the
/// same order wherever the boundaries are, only who waits for whom changes.
#[derive(Debug, Default)]
pub(crate) struct Split {
    /// Per range: smoothed speed, work units per nanosecond (0: not measured yet).
    speed: Vec<f64>,
    /// Per range: its busy time in the last sweep, waits excluded, ns.
    busy_ns: Vec<AtomicU64>,
    /// The range boundaries, rows: one more than the ranges, from 0 to n.
    bounds: Vec<usize>,
    /// Fixed shares (tests): the speeds are not learned.
    pinned: bool,
}

/// How fast a range's speed estimate follows its measurements (the weight of the last
/// step): a few tens of steps smooth out single slow steps (a preemption, an interrupt)
/// and still follow a core that slows for a second.
const SPEED_SMOOTHING: f64 = 0.1;

impl Split {
    /// A split with fixed work shares per range (relative weights, at least one range):
    /// to test that the results do not depend on where the boundaries are.
    pub fn pinned(shares: Vec<f64>) -> Self {
        Split {
            busy_ns: shares.iter().map(|_| AtomicU64::new(0)).collect(),
            bounds: vec![0; shares.len() + 1],
            speed: shares,
            pinned: true,
        }
    }

    /// The range boundaries of the last sweep, rows (empty before the first).
    pub fn bounds(&self) -> &[usize] {
        &self.bounds
    }

    /// The boundaries of `ranges` ranges over `n` grains: work shares in proportion to the
    /// speeds, every range at least two reaches long (see [`parallel_ranges`]).
    fn plan(&mut self, ctx: &PassCtx, n: usize, ranges: usize) {
        if self.speed.len() != ranges {
            // (fixed shares for another number of ranges than the sweep can use here are
            // dropped too)
            self.pinned = false;
            self.speed = vec![0.0; ranges];
            self.busy_ns = (0..ranges).map(|_| AtomicU64::new(0)).collect();
            self.bounds = vec![0; ranges + 1];
        }
        let measured = self.speed.iter().all(|&s| s > 0.0);
        let weights: &[f64] = if measured { &self.speed } else { &[] };
        let work = |i: usize| work_before(ctx.offsets, i);
        plan_bounds(work, n, 2 * ctx.reach + 1, weights, &mut self.bounds);
    }

    /// Updates the speeds from the last sweep's busy times.
    fn learn(&mut self, ctx: &PassCtx) {
        if self.pinned || self.speed.len() < 2 {
            return;
        }
        let work = |i: usize| work_before(ctx.offsets, i);
        for r in 0..self.speed.len() {
            let busy = self.busy_ns[r].load(Ordering::Relaxed);
            if busy == 0 {
                continue;
            }
            let measured = (work(self.bounds[r + 1]) - work(self.bounds[r])) as f64 / busy as f64;
            let s = &mut self.speed[r];
            *s = if *s > 0.0 {
                *s + SPEED_SMOOTHING * (measured - *s)
            } else {
                measured
            };
        }
    }
}

/// The work units before row `i` (listed pairs plus grains: a pair's contact and a grain's
/// gather cost about the same), from the list's row starts `offsets`.
fn work_before(offsets: &[u32], i: usize) -> usize {
    offsets[i] as usize + i
}

/// The split is scheduling, not state: two worlds that differ only in it are equal.
impl PartialEq for Split {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// A copy starts measuring afresh (it may run on other threads).
impl Clone for Split {
    fn clone(&self) -> Self {
        if self.pinned {
            Split::pinned(self.speed.clone())
        } else {
            Split::default()
        }
    }
}

/// Fills `bounds` (ranges + 1 rows, from 0 to `n`) so that range r gets a share of the
/// `work` (cumulative work before a row, non-decreasing) in proportion to `weights[r]`
/// (equal shares if `weights` is empty), every range at least `min_len` rows where
/// `n` allows.
fn plan_bounds(
    work: impl Fn(usize) -> usize,
    n: usize,
    min_len: usize,
    weights: &[f64],
    bounds: &mut [usize],
) {
    let ranges = bounds.len() - 1;
    let weight = |r: usize| weights.get(r).copied().unwrap_or(1.0);
    let total_weight: f64 = (0..ranges).map(weight).sum();
    let (first_work, total_work) = (work(0), (work(n) - work(0)) as f64);
    bounds[0] = 0;
    bounds[ranges] = n;
    let mut cumulative = 0.0;
    for r in 1..ranges {
        cumulative += weight(r - 1);
        let target = first_work + (total_work * cumulative / total_weight) as usize;
        let row = first_row_reaching(&work, target, n);
        let earliest = bounds[r - 1] + min_len;
        let latest = n.saturating_sub(min_len * (ranges - r));
        bounds[r] = row.clamp(earliest.min(latest), latest.max(earliest));
    }
}

/// The first row in `0..=n` whose `work` reaches `target` (`work` non-decreasing).
fn first_row_reaching(work: &impl Fn(usize) -> usize, target: usize, n: usize) -> usize {
    let (mut lo, mut hi) = (0, n);
    while lo < hi {
        let m = lo + (hi - lo) / 2;
        if work(m) < target {
            lo = m + 1;
        } else {
            hi = m;
        }
    }
    lo
}

/// The number of ranges the sweep of `n` grains splits into on `threads` threads: one per
/// thread, every range at least two reaches long (so that its head and tail do not overlap
/// and its rows reach no further than the next range).
pub(crate) fn parallel_ranges(n: usize, reach: usize, threads: usize) -> usize {
    if threads > 1 {
        (threads * RANGES_PER_THREAD)
            .min(n / (2 * reach + 1))
            .max(1)
    } else {
        1
    }
}

/// A range's neighbours in the parallel split, by the flags of their shared edges: `left`
/// is set when the previous range's last `reach` rows (its tail) are done, `right` is set by
/// this range when its tail is done. `None`: no neighbour on that side.
#[derive(Clone, Copy)]
struct Edges<'f> {
    left: Option<&'f AtomicBool>,
    right: Option<&'f AtomicBool>,
}

/// What a range's sweep did.
struct Swept {
    /// The largest squared displacement of its gathered grains, m².
    max_disp2: f64,
    /// Whether it gathered its head (its first `reach` grains, partners of the previous
    /// range's tail); if not, the caller does after the join.
    head_done: bool,
    /// A single range's time at work, waits excluded, ns.
    busy_ns: u64,
}

/// The sweep over the parallel `ranges` of `split` (slots from their first row).
fn sweep(
    ctx: &PassCtx,
    split: &Split,
    ranges: Range<usize>,
    edges: Edges,
    slots: &mut PassSlots,
) -> Swept {
    let rows = split.bounds[ranges.start]..split.bounds[ranges.end];
    if ranges.len() < 2 {
        let swept = sweep_leaf(ctx, rows, edges, slots);
        if let Some(busy) = split.busy_ns.get(ranges.start) {
            busy.store(swept.busy_ns, Ordering::Relaxed);
        }
        return swept;
    }
    let mid_range = ranges.start + ranges.len() / 2;
    let mid = split.bounds[mid_range];
    let pairs_at = (ctx.offsets[mid] - ctx.offsets[rows.start]) as usize;
    let bodies_at = (ctx.body_offsets[mid] - ctx.body_offsets[rows.start]) as usize;
    let edge = AtomicBool::new(false);
    let (right_started, right_finished) = (AtomicBool::new(false), AtomicBool::new(false));
    let (left, right) = {
        let ring_at = (mid_range - ranges.start) * ring_len(ctx.reach);
        let row_ring_at = (mid_range - ranges.start) * ROW_RING;
        let (mut s1, mut s2) =
            slots.split_at(mid - rows.start, pairs_at, bodies_at, ring_at, row_ring_at);
        let left_edges = Edges {
            left: edges.left,
            right: Some(&edge),
        };
        let right_edges = Edges {
            left: Some(&edge),
            right: edges.right,
        };
        rayon::join(
            || {
                let swept = sweep(ctx, split, ranges.start..mid_range, left_edges, &mut s1);
                // Wait for the right half here, spinning, rather than in the join, which
                // would put this thread to sleep and cost a wake-up at every step.
                wait_for_other(&right_started, &right_finished);
                swept
            },
            || {
                right_started.store(true, Ordering::Relaxed);
                let swept = sweep(ctx, split, mid_range..ranges.end, right_edges, &mut s2);
                right_finished.store(true, Ordering::Release);
                swept
            },
        )
    };
    let mut max_disp2 = left.max_disp2.max(right.max_disp2);
    if !right.head_done {
        let head = mid..(mid + ctx.reach).min(rows.end);
        max_disp2 = max_disp2.max(gather_slots(ctx, head, rows.start, slots));
    }
    Swept {
        max_disp2,
        head_done: left.head_done,
        busy_ns: 0,
    }
}

/// One range `rows` of the parallel split (slots from `rows.start`), in four parts:
///
/// 1. its tail rows (the last `reach`, which list grains of the next range), contributions
///    to per-pair slots; then the `right` edge is set;
/// 2. the other rows, gathering its middle grains (neither head nor tail) as soon as their
///    rows are done, from running sums;
/// 3. its tail grains, from the slots (all their rows are done);
/// 4. its head grains once the previous range's tail is done (the `left` edge), from the
///    slots.
///
/// A single range (no edges) is part 2 alone: the whole sweep in one pass.
fn sweep_leaf(ctx: &PassCtx, rows: Range<usize>, edges: Edges, slots: &mut PassSlots) -> Swept {
    let (start, end) = (rows.start, rows.end);
    let head_end = match edges.left {
        Some(_) => (start + ctx.reach).min(end),
        None => start,
    };
    // (a range shorter than two reaches sends all its rows' contributions to the slots)
    let tail_start = match edges.right {
        Some(_) if end.saturating_sub(ctx.reach) >= head_end => end - ctx.reach,
        Some(_) => start,
        None => end,
    };
    let mut max_disp2 = 0.0f64;
    let started = std::time::Instant::now();
    if let Some(edge) = edges.right {
        let nothing = tail_start..tail_start;
        max_disp2 = sweep_rows(ctx, tail_start..end, start, nothing, slots);
        edge.store(true, Ordering::Release);
    }
    let middle = head_end..tail_start;
    max_disp2 = max_disp2.max(sweep_rows(ctx, start..tail_start, start, middle, slots));
    let tail = tail_start.max(head_end)..end;
    max_disp2 = max_disp2.max(gather_slots(ctx, tail, start, slots));
    let mut busy = started.elapsed();
    let head_done = edges.left.is_none_or(wait_for);
    if edges.left.is_some() && head_done {
        let head_started = std::time::Instant::now();
        max_disp2 = max_disp2.max(gather_slots(ctx, start..head_end, start, slots));
        busy += head_started.elapsed();
    }
    Swept {
        max_disp2,
        head_done,
        busy_ns: busy.as_nanos() as u64,
    }
}

/// How long a range waits for the previous range's tail before leaving its head to the
/// caller (the tail is the first thing a range does, so the wait is normally short).
const WAIT_LIMIT: std::time::Duration = std::time::Duration::from_millis(2);

/// Spins until `flag` is set (true) or [`WAIT_LIMIT`] has passed (false): a spin, where a
/// join would put the thread to sleep and cost a wake-up.
fn wait_for(flag: &AtomicBool) -> bool {
    spin_until(
        || flag.load(Ordering::Acquire),
        |waited| waited > WAIT_LIMIT,
    )
}

/// Spins until `done` (true) or `give_up(time waited)` (false).
fn spin_until(done: impl Fn() -> bool, give_up: impl Fn(std::time::Duration) -> bool) -> bool {
    let start = std::time::Instant::now();
    let mut spins = 0u32;
    while !done() {
        std::hint::spin_loop();
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(64) && give_up(start.elapsed()) {
            return done();
        }
    }
    true
}

/// Spins until the other half of a join has `finished`, if it has `started` on another
/// thread (if it has not started soon, it waits in this thread's queue and the join runs it
/// here), at most [`WAIT_LIMIT`].
fn wait_for_other(started: &AtomicBool, finished: &AtomicBool) {
    spin_until(
        || finished.load(Ordering::Acquire),
        |waited| waited > WAIT_LIMIT || (!started.load(Ordering::Relaxed) && waited > START_LIMIT),
    );
}

/// How long the left half of a join waits for the right half to start on another thread.
const START_LIMIT: std::time::Duration = std::time::Duration::from_micros(50);

/// Gathers `grains` from their pair slots (slots from grain `row_base`); returns their
/// largest squared displacement, m².
fn gather_slots(
    ctx: &PassCtx,
    grains: Range<usize>,
    row_base: usize,
    slots: &mut PassSlots,
) -> f64 {
    let body_base = ctx.body_offsets[row_base] as usize;
    let mut max_disp2 = 0.0f64;
    for i in grains {
        let d2 = gather_grain(ctx, i, row_base, body_base, slots, Sums::Slots);
        max_disp2 = max_disp2.max(d2);
    }
    max_disp2
}

/// Where a grain's contacts with lower grains are summed.
#[derive(Clone, Copy, PartialEq)]
enum Sums {
    /// In its running sums (its gather is in the range of those rows).
    Running,
    /// In the pairs' result slots (it is among a range's first or last `reach` grains).
    Slots,
}

/// The closed contacts waiting for the lane law: their slots (relative to the range's first
/// pair), rows (relative to its first row), and the batch.
struct Closed {
    slot: [u32; LANES],
    row: [u32; LANES],
    batch: Batch,
}

/// Rows `rows` in order (slots from grain `row_base`), gathering each grain of `zone` as soon
/// as the rows up to it are done; contributions to `zone` go to its running sums, all others
/// to the pair slots. The detection has no branch on the open/closed state of a pair
/// (unpredictable: about 40% of the listed pairs are open); closed contacts are gathered
/// [`LANES`] at a time into a structure of arrays for the lane law ([`pair_law`]).
fn sweep_rows(
    ctx: &PassCtx,
    rows: Range<usize>,
    row_base: usize,
    zone: Range<usize>,
    slots: &mut PassSlots,
) -> f64 {
    if rows.is_empty() {
        return 0.0;
    }
    let pair_base = ctx.offsets[row_base] as usize;
    // A running sum starts (from gravity) before the first row that can reach its grain.
    let mask = slots.ring.len() - 1;
    debug_assert!(slots.ring.len().is_power_of_two());
    let start_sum = |slots: &mut PassSlots, j: usize| {
        let sums = &mut slots.ring[j & mask];
        sums.run_force = ctx.gravity * ctx.mass[j];
        sums.run_cross = Vec3::ZERO;
    };
    for j in zone.start..zone.end.min(rows.start + ctx.reach + 1) {
        start_sum(slots, j);
    }
    let mut closed = Closed {
        slot: [0; LANES],
        row: [0; LANES],
        batch: Batch::default(),
    };
    // Kept out of `closed` so that it stays in a register.
    let mut n_closed = 0;
    let mut gathered = zone.start;
    let mut max_disp2 = 0.0f64;
    for i in rows.clone() {
        let reached = i + ctx.reach;
        if i > rows.start && zone.contains(&reached) {
            start_sum(slots, reached);
        }
        let entering = i + ctx.reach + GRAIN_AHEAD;
        ctx.state.prefetch(entering);
        prefetch(ctx.radius, entering);
        // its mass starts its running sum `reach` rows before its gather
        prefetch(ctx.mass, entering);
        // what the gather reads of grain i + ROWS_AHEAD alone
        let gathered_ahead = i + ROWS_AHEAD;
        prefetch(ctx.inv_mass, gathered_ahead);
        prefetch(ctx.inv_inertia, gathered_ahead);
        prefetch(ctx.ref_pos, gathered_ahead);
        let ahead = ctx.offsets[(i + ROWS_AHEAD).min(ctx.offsets.len() - 1)] as usize;
        prefetch(ctx.partner, ahead);
        prefetch(ctx.equivalents, ahead);
        // (slots count from the range's first pair, and `ahead` is not before it)
        let ahead_slot = ahead - pair_base;
        prefetch(slots.touched, ahead_slot);
        // a row's springs (about 4 × 24 bytes) span two lines or three
        prefetch(slots.history, ahead_slot);
        prefetch(slots.history, ahead_slot + 3);
        // SAFETY: i is a row of this range and its partners are grains (`run_force_pass`'s
        // contract); none of them is gathered yet: no task writes them now.
        let xi = unsafe { ctx.state.pos(i) };
        let ri = ctx.radius[i];
        // the row's sums start here, before any batch holding its contacts is flushed
        if zone.contains(&i) {
            // the ring holds grains up to FLUSH_ROWS rows back: flush a batch that would
            // keep one longer (a loose bed's rows close few contacts; the same sums result)
            if i >= gathered + FLUSH_ROWS {
                flush_before(
                    ctx,
                    i,
                    row_base,
                    &zone,
                    &mut closed,
                    &mut n_closed,
                    slots,
                    &mut gathered,
                    &mut max_disp2,
                );
            }
            slots.row_ring[row_entry(i)] = RowSums::default();
        } else {
            slots.row_force[i - row_base] = Vec3::ZERO;
            slots.row_cross[i - row_base] = Vec3::ZERO;
        }
        for p in ctx.offsets[i] as usize..ctx.offsets[i + 1] as usize {
            let j = ctx.partner[p] as usize;
            let slot = p - pair_base;
            let rj = ctx.radius[j];
            let rsum = ri + rj;
            // SAFETY: as for grain i.
            let mut d = xi - unsafe { ctx.state.pos(j) };
            if !ctx.image.is_empty() {
                d += ctx.shifts[ctx.image[p] as usize];
            }
            let r2 = d.norm2();
            let touching = r2 < rsum * rsum && r2 != 0.0;
            // A contact that has just opened: clear its slot and spring (rare, so the
            // branch is predictable).
            let just_opened = slots.touched[slot] as u8 > touching as u8;
            if just_opened {
                slots.history[slot] = Vec3::ZERO;
                // SAFETY: rev_slot[p] is pair p's slot, and p is in this task's rows.
                unsafe { ctx.out.write(ctx.rev_slot[p] as usize, PairOut::OPEN) };
            }
            slots.touched[slot] = touching;
            // written for every pair, kept for the closed ones (n_closed < LANES here)
            let k = n_closed % LANES;
            closed.slot[k] = slot as u32;
            closed.row[k] = (i - row_base) as u32;
            let b = &mut closed.batch;
            (b.dx[k], b.dy[k], b.dz[k]) = (d.x, d.y, d.z);
            (b.ri[k], b.rj[k]) = (ri, rj);
            n_closed += touching as usize;
            if n_closed == LANES {
                flush_before(
                    ctx,
                    i,
                    row_base,
                    &zone,
                    &mut closed,
                    &mut n_closed,
                    slots,
                    &mut gathered,
                    &mut max_disp2,
                );
            }
        }
    }
    let ready = gathered..zone.end.max(gathered);
    let d2 = flush(ctx, row_base, &zone, &mut closed, n_closed, slots, ready);
    max_disp2.max(d2)
}

/// Runs the law on the buffered contacts and gathers the grains of `zone` from `gathered`
/// up to row `i` (every row before `i` is done), then empties the batch; `max_disp2` takes
/// their largest squared displacement, m².
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn flush_before(
    ctx: &PassCtx,
    i: usize,
    row_base: usize,
    zone: &Range<usize>,
    closed: &mut Closed,
    n_closed: &mut usize,
    slots: &mut PassSlots,
    gathered: &mut usize,
    max_disp2: &mut f64,
) {
    let ready = *gathered..i.min(zone.end).max(*gathered);
    *gathered = ready.end;
    let d2 = flush(ctx, row_base, zone, closed, *n_closed, slots, ready);
    *max_disp2 = max_disp2.max(d2);
    *n_closed = 0;
}

/// Runs the law on the `n` buffered contacts, then gathers `grains` (whose rows are now
/// done) from their running sums; returns their largest squared displacement, m². Kept out
/// of line so that the detection loop keeps its state in registers.
#[inline(never)]
fn flush(
    ctx: &PassCtx,
    row_base: usize,
    zone: &Range<usize>,
    closed: &mut Closed,
    n: usize,
    slots: &mut PassSlots,
    grains: Range<usize>,
) -> f64 {
    let pair_base = ctx.offsets[row_base] as usize;
    let body_base = ctx.body_offsets[row_base] as usize;
    pair_batch(ctx, row_base, pair_base, zone, closed, n, slots);
    let mut max_disp2 = 0.0f64;
    for k in grains {
        let d2 = gather_grain(ctx, k, row_base, body_base, slots, Sums::Running);
        max_disp2 = max_disp2.max(d2);
    }
    max_disp2
}

/// Gathers the `n` buffered closed contacts into the batch, applies the lane law, scatters
/// the results back in list order: springs, the row sums, and the upper grain's running sums
/// (if `zone`, the range's gathered grains, holds it) or its pair slot.
fn pair_batch(
    ctx: &PassCtx,
    row_base: usize,
    pair_base: usize,
    zone: &Range<usize>,
    closed: &mut Closed,
    n: usize,
    slots: &mut PassSlots,
) {
    // d = x_i − x_j and the radii are in the batch already (from the detection)
    let b = &mut closed.batch;
    let mask = slots.ring.len() - 1;
    for k in 0..n {
        let slot = closed.slot[k] as usize;
        let i = row_base + closed.row[k] as usize;
        let j = ctx.partner[pair_base + slot] as usize;
        let (ri, rj) = (b.ri[k], b.rj[k]);
        // SAFETY: both are grains (a row of this range, a listed partner); neither is
        // gathered before this batch is done (their rows are not).
        let ((vi, wi), (vj, wj)) = unsafe { (ctx.state.motion(i), ctx.state.motion(j)) };
        let dv = vi - vj;
        let w = wi * ri + wj * rj;
        let h = slots.history[slot];
        let eq = ctx.equivalents[pair_base + slot];
        (b.r_eff[k], b.m_eff[k]) = (eq.radius, eq.mass);
        (b.vx[k], b.vy[k], b.vz[k]) = (dv.x, dv.y, dv.z);
        (b.wx[k], b.wy[k], b.wz[k]) = (w.x, w.y, w.z);
        (b.hx[k], b.hy[k], b.hz[k]) = (h.x, h.y, h.z);
    }
    pair_law(&ctx.laws.grain, ctx.dt, b, n);
    for k in 0..n {
        let slot = closed.slot[k] as usize;
        let row = closed.row[k] as usize;
        let p = pair_base + slot;
        let j = ctx.partner[p] as usize;
        let force = Vec3::new(b.fx[k], b.fy[k], b.fz[k]);
        let cross = Vec3::new(b.cx[k], b.cy[k], b.cz[k]);
        slots.history[slot] = Vec3::new(b.hx[k], b.hy[k], b.hz[k]);
        if zone.contains(&j) {
            let sums = &mut slots.ring[j & mask];
            sums.run_force -= force;
            sums.run_cross += cross;
        } else {
            // SAFETY: rev_slot[p] is pair p's slot, and p is in this task's rows.
            unsafe {
                ctx.out
                    .write(ctx.rev_slot[p] as usize, PairOut { force, cross })
            };
        }
        if zone.contains(&(row_base + row)) {
            let sums = &mut slots.row_ring[row_entry(row_base + row)];
            sums.row_force += force;
            sums.row_cross += cross;
        } else {
            slots.row_force[row] += force;
            slots.row_cross[row] += cross;
        }
    }
}

/// Gathers grain `i` (slots relative to grain `row_base` and body contact `body_base`):
/// its force and torque summed in a fixed order (gravity, the pairs where it is the upper
/// partner ascending, its own row, its bodies), then the kicks and the drift. Returns the
/// squared displacement since the last rebuild after the drift, m².
#[inline(always)]
fn gather_grain(
    ctx: &PassCtx,
    i: usize,
    row_base: usize,
    body_base: usize,
    slots: &mut PassSlots,
    sums: Sums,
) -> f64 {
    let k = i - row_base;
    let (r, m) = (ctx.radius[i], ctx.mass[i]);
    let (mut f, mut cross) = match sums {
        Sums::Running => {
            let s = slots.ring[i & (slots.ring.len() - 1)];
            let row = slots.row_ring[row_entry(i)];
            (s.run_force + row.row_force, s.run_cross + row.row_cross)
        }
        Sums::Slots => {
            let mut f = ctx.gravity * m;
            let mut cross = Vec3::ZERO;
            for s in ctx.rev_offsets[i] as usize..ctx.rev_offsets[i + 1] as usize {
                // SAFETY: the rows listing grain i are done and joined (see `sweep`).
                let o = unsafe { ctx.out.read(s) };
                f -= o.force;
                cross += o.cross;
            }
            (f + slots.row_force[k], cross + slots.row_cross[k])
        }
    };
    // SAFETY: every row that reads grain i is done; no other task touches it now.
    let (mut pos, mut vel, mut omega) = unsafe { ctx.state.get(i) };
    for q in ctx.body_offsets[i] as usize..ctx.body_offsets[i + 1] as usize {
        let slot = q - body_base;
        let o = body_contact(
            ctx,
            pos,
            r,
            m,
            vel,
            omega,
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
        half_kick(&mut vel, &mut omega, f, t, h, inv_m, inv_i);
    }
    let mut disp2 = 0.0;
    if let Some(h) = ctx.next {
        half_kick(&mut vel, &mut omega, f, t, h, inv_m, inv_i);
        pos += vel * ctx.dt;
        disp2 = (pos - ctx.ref_pos[i]).norm2();
    }
    // SAFETY: as above.
    unsafe { ctx.state.set(i, pos, vel, omega) };
    disp2
}

/// A half kick over `h` (s) of a grain's velocity (m/s) and spin (rad/s) by its force `f`
/// (N) and torque `t` (N·m), with 1/m (1/kg) and 1/I (1/(kg·m²)).
#[inline(always)]
pub(crate) fn half_kick(
    vel: &mut Vec3,
    omega: &mut Vec3,
    f: Vec3,
    t: Vec3,
    h: f64,
    inv_m: f64,
    inv_i: f64,
) {
    *vel += f * (h * inv_m);
    *omega += t * (h * inv_i);
}

/// One grain–body contact: geometry by body kind, then the shared physics and law. The
/// grain: centre `c` (m), radius `r` (m), mass `m` (kg), velocity `v` (m/s), spin `w`
/// (rad/s); `xi` its spring against the body (m).
#[allow(clippy::too_many_arguments)]
#[inline]
fn body_contact(
    ctx: &PassCtx,
    c: Vec3,
    r: f64,
    m: f64,
    v: Vec3,
    w: Vec3,
    body: u8,
    xi: &mut Vec3,
) -> BodyOut {
    let laws = ctx.laws;
    let (touch, law, v_body, face, rim) = if body == INTRUDER {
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
                t.rim,
            ),
            None => {
                *xi = Vec3::ZERO;
                return BodyOut::default();
            }
        }
    } else {
        let wall = ctx.walls[body as usize];
        match sphere_plane(c, r, wall.point, wall.normal) {
            Some(t) => (t, &laws.wall, Vec3::ZERO, None, false),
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
        normal: touch.normal,
        touching: true,
        face,
        rim,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds(work: impl Fn(usize) -> usize, n: usize, min_len: usize, w: &[f64]) -> Vec<usize> {
        let mut b = vec![0; w.len().max(1) + 1];
        plan_bounds(work, n, min_len, w, &mut b);
        b
    }

    /// Shares follow the weights: with one unit of work per row, weights 1 : 3 put the
    /// boundary a quarter of the way; equal (empty) weights halve.
    #[test]
    fn boundaries_share_the_work_by_weight() {
        assert_eq!(bounds(|i| i, 1000, 10, &[1.0, 3.0]), [0, 250, 1000]);
        let mut even = vec![0; 3];
        plan_bounds(|i| i, 1000, 10, &[], &mut even);
        assert_eq!(even, [0, 500, 1000]);
        // work concentrated in the first rows (10 units each up to 100, then 1)
        let work = |i: usize| if i < 100 { 10 * i } else { 900 + i };
        assert_eq!(bounds(work, 1000, 10, &[1.0, 1.0]), [0, 95, 1000]);
        assert_eq!(
            bounds(|i| 5 + i, 1000, 10, &[2.0, 1.0, 1.0]),
            [0, 500, 750, 1000]
        );
    }

    /// However skewed the speeds, every range keeps its minimum length.
    #[test]
    fn boundaries_keep_every_range_long_enough() {
        assert_eq!(bounds(|i| i, 1000, 300, &[1.0, 1e6]), [0, 300, 1000]);
        assert_eq!(bounds(|i| i, 1000, 300, &[1e6, 1.0]), [0, 700, 1000]);
        assert_eq!(
            bounds(|i| i, 1000, 300, &[1e6, 1.0, 1.0]),
            [0, 400, 700, 1000]
        );
        assert_eq!(
            bounds(|i| i, 1000, 300, &[1.0, 1.0, 1e6]),
            [0, 300, 600, 1000]
        );
    }
}
