//! Contact detection: a cell grid, Verlet neighbour lists with a skin, spatial reordering,
//! and the tangential history carried across rebuilds.
//!
//! A pair (i, j), i < j, is listed when |x_i − x_j| < R_i + R_j + skin; a grain is listed
//! against a rigid body (wall, intruder) when their gap is below the skin. The lists stay
//! valid while no grain has moved more than skin/2 since the rebuild (and the intruder not
//! more than skin/2), so rebuilds are rare in a quasistatic bed.
//!
//! At every rebuild grains are sorted by cell, row-major with the axis of most cells
//! slowest (x or y in a wide bed, z fastest), which keeps neighbours close in memory: a
//! grain's upper partners lie within the next slab of cells across the bed's shortest
//! extents (the force pass keeps that slab in cache, see `force_pass.rs`). The half list is
//! stored in CSR form by the lower index, partners in ascending order; a reverse index lists,
//! for each grain, the pairs where it is the upper partner, so forces can be gathered per
//! grain in a fixed order without atomics.
//!
//! The history ξ of pair (i, j) is i's spring against j; seen from j it is −ξ. A contact's
//! history survives a rebuild when the pair is listed again, whatever the new indices.
//!
//! Periodic sides ([`Period`]): x and y wrap with periods L_x, L_y. At each rebuild every
//! grain is wrapped into the box, the grid tiles each period exactly (whole cells, at least
//! three) and a cell's neighbourhood wraps; each listed pair keeps its image shift s, fixed
//! until the next rebuild, so that its separation is the minimum image
//!
//! ```text
//!   d = x_i − x_j + s,   s_x = −L_x round((x_i − x_j) / L_x)   (the same in y)
//! ```
//!
//! Along an axis that wraps, the cells are numbered folded, 0, n−1, 1, n−2, … become
//! 0, 1, 2, 3, … (`folded`), so that two neighbouring cells, the pair across the seam
//! included, are at most two places apart. The axes are then ordered as without periods
//! (most cells slowest), and a grain's upper partners lie within the next two slabs of cells
//! across the bed's shortest extents: a pair across a seam is as close in memory as any other.
//! (Until `demsweep-dem-6+periodic-2` the vertical axis was the slowest instead, which put a
//! whole horizontal layer of cells, a sixth of a 200,000-grain bed, between a grain and its
//! upper partners.)

use super::contact::{equivalent_mass, equivalent_radius};
use super::grains::Grains;
use super::intruder::{Face, Intruder};
use super::vec3::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// A fixed plane wall: grains live on the side `normal` points to.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// A point of the plane, m.
    pub point: Vec3,
    /// Unit normal into the container.
    pub normal: Vec3,
}

/// Periodic side boundaries: x in [lo_x, lo_x + L_x) and y in [lo_y, lo_y + L_y) wrap.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Period {
    /// The box's low corner in x and y, m.
    pub lo: [f64; 2],
    /// The periods L_x, L_y, m.
    pub len: [f64; 2],
}

/// Image code of a pair without a shift (`Period::shifts()[NO_SHIFT]` is zero).
pub const NO_SHIFT: u8 = 4;

impl Period {
    /// `p` with x and y brought into the box (z unchanged), m.
    pub fn wrap(&self, p: Vec3) -> Vec3 {
        let w = |v: f64, lo: f64, len: f64| {
            let u = lo + (v - lo).rem_euclid(len);
            // rem_euclid can round up to len itself
            if u >= lo + len {
                lo
            } else {
                u
            }
        };
        Vec3::new(
            w(p.x, self.lo[0], self.len[0]),
            w(p.y, self.lo[1], self.len[1]),
            p.z,
        )
    }

    /// The image code of a separation `d` = x_i − x_j of two wrapped positions:
    /// 3 (k_x + 1) + (k_y + 1) with k = round(d / L) ∈ {−1, 0, 1}.
    pub fn image_code(&self, d: Vec3) -> u8 {
        let k = |v: f64, len: f64| {
            if v > 0.5 * len {
                2u8
            } else if v < -0.5 * len {
                0
            } else {
                1
            }
        };
        3 * k(d.x, self.len[0]) + k(d.y, self.len[1])
    }

    /// The shift s added to x_i − x_j for each image code, m.
    pub fn shifts(&self) -> [Vec3; 9] {
        let mut s = [Vec3::ZERO; 9];
        for (c, v) in s.iter_mut().enumerate() {
            let (kx, ky) = ((c / 3) as f64 - 1.0, (c % 3) as f64 - 1.0);
            *v = Vec3::new(-kx * self.len[0], -ky * self.len[1], 0.0);
        }
        s
    }

    /// The minimum-image separation x_i − x_j of two positions anywhere, m.
    pub fn separation(&self, xi: Vec3, xj: Vec3) -> Vec3 {
        let d = self.wrap(xi) - self.wrap(xj);
        d + self.shifts()[self.image_code(d) as usize]
    }
}

/// Body index of the intruder in [`BodyList::body`]; walls are 0, 1, 2, …
pub const INTRUDER: u8 = u8::MAX;

/// A listed pair's constants (derived from the two grains at each rebuild, so that the force
/// pass has no division for them).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairEquivalents {
    /// R* = R_i R_j / (R_i + R_j), m.
    pub radius: f64,
    /// m* = m_i m_j / (m_i + m_j), kg.
    pub mass: f64,
}

/// What one grain–grain contact gave in the last force pass (force on the lower index).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairOut {
    /// Force on grain i (the lower index), N; grain j gets −force.
    pub force: Vec3,
    /// n × F_t, N: the torque on each partner is −R n × F_t.
    pub cross: Vec3,
}

impl PairOut {
    /// The slot of an open pair: adding it to a sum changes no bit (x − (+0) = x and
    /// x + (−0) = x for every x, signed zeros included), so a gather over slots equals a sum
    /// over the closed contacts alone.
    pub const OPEN: PairOut = PairOut {
        force: Vec3::ZERO,
        cross: Vec3 {
            x: -0.0,
            y: -0.0,
            z: -0.0,
        },
    };
}

/// What one grain–body contact gave in the last force pass.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BodyOut {
    /// Force on the grain, N (the body gets −force).
    pub force: Vec3,
    /// n × F_t, N.
    pub cross: Vec3,
    /// Unit contact normal, from the body to the grain, m/m.
    pub normal: Vec3,
    /// Whether the contact is closed.
    pub touching: bool,
    /// The intruder face touched (intruder contacts only).
    pub face: Option<Face>,
    /// Whether the contact is on the intruder's bottom rim.
    pub rim: bool,
}

/// The running sums a grain's gather adds up, kept from the first row that lists it to its
/// gather (force-pass scratch): those of the pairs where it is the upper partner.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GrainSums {
    /// Gravity minus the forces of the pairs where the grain is the upper partner, N.
    pub run_force: Vec3,
    /// Those pairs' summed n × F_t, N.
    pub run_cross: Vec3,
}

/// The sums of a grain's own row (its pairs with higher partners), kept from the row's start
/// to the grain's gather, at most `force_pass::FLUSH_ROWS` rows later
/// (force-pass scratch).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RowSums {
    /// The forces of the row's pairs, N.
    pub row_force: Vec3,
    /// Their summed n × F_t, N.
    pub row_cross: Vec3,
}

/// Half neighbour list of grain pairs, in CSR form by the lower index.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PairList {
    /// Row starts, one per grain plus one.
    pub(crate) offsets: Vec<u32>,
    /// Upper partner of each pair, ascending within a row.
    pub(crate) partner: Vec<u32>,
    /// Tangential spring ξ of each pair (i's against j), m; zero when open.
    pub(crate) history: Vec<Vec3>,
    /// With periodic sides, each pair's image code (see [`Period::image_code`]); empty
    /// without.
    pub(crate) image: Vec<u8>,
    /// Reverse index (derived from `partner`, rebuilt on load): for grain j, its slots
    /// `rev_offsets[j]..rev_offsets[j + 1]` of `out` are the pairs where it is the upper
    /// partner, ascending.
    #[serde(skip)]
    pub(crate) rev_offsets: Vec<u32>,
    /// Reverse index: the slot of each pair in `out` (a permutation of 0..len).
    #[serde(skip)]
    pub(crate) rev_slot: Vec<u32>,
    /// Scratch of the force pass (not part of the state), in reverse order: pair p's result
    /// is `out[rev_slot[p]]`, so that each grain gathers its upper-partner pairs from one
    /// contiguous run.
    #[serde(skip)]
    pub(crate) out: Vec<PairOut>,
    /// Scratch of the force pass: whether each pair may hold a force or a spring (it touched
    /// in the last pass, or has a spring); `false` promises a zero `out` and `history` slot.
    #[serde(skip)]
    pub(crate) touched: Vec<bool>,
    /// Scratch of the force pass: per grain, the summed force of its own row's contacts, N.
    #[serde(skip)]
    pub(crate) row_force: Vec<Vec3>,
    /// Scratch of the force pass: per grain, the summed n × F_t of its own row, N.
    #[serde(skip)]
    pub(crate) row_cross: Vec<Vec3>,
    /// Scratch of the force pass: per parallel range, a ring of the sums of the grains it
    /// gathers from running sums (see `GrainSums`; sized by `force_pass::ring_entries`).
    #[serde(skip)]
    pub(crate) ring: Vec<GrainSums>,
    /// Scratch of the force pass: per parallel range, a ring of its rows' sums (see
    /// `RowSums`; `force_pass::ROW_RING` entries a range).
    #[serde(skip)]
    pub(crate) row_ring: Vec<RowSums>,
    /// The largest j − i of a listed pair (i, j) (derived).
    #[serde(skip)]
    pub(crate) reach: usize,
    /// Each pair's equivalent radius and mass (derived).
    #[serde(skip)]
    pub(crate) equivalents: Vec<PairEquivalents>,
}

impl PairList {
    /// Derives everything not stored with the state (the reverse index, the pairs'
    /// equivalent radii and masses, the force-pass scratch) from the list, its springs and
    /// the grains' radii (m) and masses (kg): after a rebuild and after a load.
    ///
    /// Panics if a partner is not one of the `n` grains (the force pass indexes the grains
    /// by the partners unchecked).
    pub fn derive_scratch(&mut self, radius: &[f64], mass: &[f64]) {
        let n = radius.len();
        assert!(
            self.partner.iter().all(|&j| (j as usize) < n),
            "a listed partner is not one of the {n} grains"
        );
        let (rev_offsets, rev_slot) = reverse_index(&self.partner, n);
        self.rev_offsets = rev_offsets;
        self.rev_slot = rev_slot;
        self.out = vec![PairOut::OPEN; self.partner.len()];
        self.touched = self.history.iter().map(|h| *h != Vec3::ZERO).collect();
        self.row_force = vec![Vec3::ZERO; n];
        self.row_cross = vec![Vec3::ZERO; n];
        self.reach = (0..n.min(self.offsets.len().saturating_sub(1)))
            .filter_map(|i| {
                let end = self.offsets[i + 1] as usize;
                (end > self.offsets[i] as usize).then(|| self.partner[end - 1] as usize - i)
            })
            .max()
            .unwrap_or(0);
        self.equivalents = Vec::with_capacity(self.partner.len());
        for i in 0..n.min(self.offsets.len().saturating_sub(1)) {
            let row = self.offsets[i] as usize..self.offsets[i + 1] as usize;
            for &j in &self.partner[row] {
                let j = j as usize;
                self.equivalents.push(PairEquivalents {
                    radius: equivalent_radius(radius[i], radius[j]),
                    mass: equivalent_mass(mass[i], mass[j]),
                });
            }
        }
    }

    /// History of pair (a, b), a < b, if listed.
    fn find(&self, a: u32, b: u32) -> Option<Vec3> {
        let (s, e) = (
            self.offsets[a as usize] as usize,
            self.offsets[a as usize + 1] as usize,
        );
        self.partner[s..e]
            .binary_search(&b)
            .ok()
            .map(|k| self.history[s + k])
    }

    pub fn len(&self) -> usize {
        self.partner.len()
    }

    pub fn is_empty(&self) -> bool {
        self.partner.is_empty()
    }
}

/// Grain–body candidate contacts, in CSR form by grain.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BodyList {
    /// Row starts, one per grain plus one.
    pub offsets: Vec<u32>,
    /// The body of each contact: a wall index or [`INTRUDER`].
    pub body: Vec<u8>,
    /// The grain of each contact.
    pub grain: Vec<u32>,
    /// Tangential spring ξ of each contact, m.
    pub history: Vec<Vec3>,
    /// Scratch of the force pass (not part of the state).
    #[serde(skip)]
    pub out: Vec<BodyOut>,
}

impl BodyList {
    fn find(&self, grain: u32, body: u8) -> Option<Vec3> {
        let (s, e) = (
            self.offsets[grain as usize] as usize,
            self.offsets[grain as usize + 1] as usize,
        );
        (s..e)
            .find(|&k| self.body[k] == body)
            .map(|k| self.history[k])
    }
}

/// Rows built per parallel task at a rebuild.
const BUILD_CHUNK: usize = 1024;

struct Grid {
    origin: Vec3,
    /// 1 / cell side per axis, 1/m.
    inv_cell: [f64; 3],
    dims: [usize; 3],
    /// Whether each axis wraps (x and y with periodic sides).
    wraps: [bool; 3],
    /// The axes from the slowest-varying cell index to the fastest: the axis with the most
    /// cells first, so that a grain's upper partners (the next cells along the fastest axes)
    /// lie within the smallest slab of cells.
    axes: [usize; 3],
}

/// Cell `c` of `n` along an axis that wraps, numbered so that neighbours around the ring
/// (`c` and `c + 1 mod n`) are at most two apart: 0, n−1, 1, n−2, … take 0, 1, 2, 3, ….
/// A bijection of 0..n.
fn folded(c: usize, n: usize) -> usize {
    if 2 * c < n {
        2 * c
    } else {
        2 * (n - 1 - c) + 1
    }
}

impl Grid {
    fn new(origin: Vec3, cell: [f64; 3], dims: [usize; 3], wraps: [bool; 3]) -> Self {
        let mut axes = [0, 1, 2];
        // most cells first (an axis that wraps is folded, so its seam is no farther in
        // memory than any other neighbour); ties keep x, y, z order (a stable sort)
        axes.sort_by_key(|&a| std::cmp::Reverse(dims[a]));
        Grid {
            origin,
            inv_cell: cell.map(|c| 1.0 / c),
            dims,
            wraps,
            axes,
        }
    }

    fn coords(&self, p: Vec3) -> [usize; 3] {
        let c = |v: f64, o: f64, a: usize| {
            (((v - o) * self.inv_cell[a]) as usize).min(self.dims[a] - 1)
        };
        [
            c(p.x, self.origin.x, 0),
            c(p.y, self.origin.y, 1),
            c(p.z, self.origin.z, 2),
        ]
    }

    fn index(&self, c: [usize; 3]) -> usize {
        let along = |a: usize| {
            if self.wraps[a] {
                folded(c[a], self.dims[a])
            } else {
                c[a]
            }
        };
        let [a0, a1, a2] = self.axes;
        (along(a0) * self.dims[a1] + along(a1)) * self.dims[a2] + along(a2)
    }

    /// The cells of the 3 × 3 × 3 block around cell `c` inside the grid (across the seams
    /// of the axes that wrap), in ascending index, each once.
    fn neighbourhood(&self, c: [usize; 3]) -> impl Iterator<Item = usize> {
        let span = |axis: usize| -> ([usize; 3], usize) {
            let n = self.dims[axis];
            if self.wraps[axis] {
                // n >= 3 (see `rebuild`): three distinct cells
                ([(c[axis] + n - 1) % n, c[axis], (c[axis] + 1) % n], 3)
            } else {
                let lo = c[axis].saturating_sub(1);
                let hi = (c[axis] + 1).min(n - 1);
                ([lo, lo + 1, lo + 2], hi + 1 - lo)
            }
        };
        let spans = [span(0), span(1), span(2)];
        let mut cells = [0usize; 27];
        let mut len = 0;
        for &x in &spans[0].0[..spans[0].1] {
            for &y in &spans[1].0[..spans[1].1] {
                for &z in &spans[2].0[..spans[2].1] {
                    cells[len] = self.index([x, y, z]);
                    len += 1;
                }
            }
        }
        cells[..len].sort_unstable();
        cells.into_iter().take(len)
    }
}

/// The reverse index of a half list of `n` grains: per grain j the start of its run of
/// slots (pairs where j is the upper partner, ascending), and each pair's slot. The slots
/// are a permutation of 0..partner.len() by construction (a counting sort).
pub fn reverse_index(partner: &[u32], n: usize) -> (Vec<u32>, Vec<u32>) {
    let mut rev_offsets = vec![0u32; n + 1];
    for &j in partner {
        rev_offsets[j as usize + 1] += 1;
    }
    for k in 0..n {
        rev_offsets[k + 1] += rev_offsets[k];
    }
    let mut fill = rev_offsets.clone();
    let mut rev_slot = vec![0u32; partner.len()];
    for (p, &j) in partner.iter().enumerate() {
        rev_slot[p] = fill[j as usize];
        fill[j as usize] += 1;
    }
    (rev_offsets, rev_slot)
}

/// Sorts grains by cell, rebuilds both lists and carries the contact history over. With a
/// `period`, grains are first wrapped into the box and pairs are found across the seams.
pub fn rebuild(
    grains: &mut Grains,
    pairs: &mut PairList,
    bodies: &mut BodyList,
    walls: &[Wall],
    intruder: Option<&Intruder>,
    skin: f64,
    period: Option<&Period>,
) {
    let n = grains.len();
    if n == 0 {
        *pairs = PairList {
            offsets: vec![0],
            rev_offsets: vec![0],
            ..Default::default()
        };
        *bodies = BodyList {
            offsets: vec![0],
            ..Default::default()
        };
        return;
    }
    if let Some(per) = period {
        grains.pos.par_iter_mut().for_each(|p| *p = per.wrap(*p));
    }
    let (lo, hi) = grains
        .pos
        .par_iter()
        .fold(
            || {
                (
                    Vec3::new(f64::MAX, f64::MAX, f64::MAX),
                    Vec3::new(f64::MIN, f64::MIN, f64::MIN),
                )
            },
            |(lo, hi), p| {
                (
                    Vec3::new(lo.x.min(p.x), lo.y.min(p.y), lo.z.min(p.z)),
                    Vec3::new(hi.x.max(p.x), hi.y.max(p.y), hi.z.max(p.z)),
                )
            },
        )
        .reduce(
            || {
                (
                    Vec3::new(f64::MAX, f64::MAX, f64::MAX),
                    Vec3::new(f64::MIN, f64::MIN, f64::MIN),
                )
            },
            |a, b| {
                (
                    Vec3::new(a.0.x.min(b.0.x), a.0.y.min(b.0.y), a.0.z.min(b.0.z)),
                    Vec3::new(a.1.x.max(b.1.x), a.1.y.max(b.1.y), a.1.z.max(b.1.z)),
                )
            },
        );
    let r_max = grains.radius.iter().cloned().fold(0.0, f64::max);
    let mut cell = 2.0 * r_max + skin;
    let extent = hi - lo;
    let dims_for = |cell: f64| {
        [
            (extent.x / cell) as usize + 1,
            (extent.y / cell) as usize + 1,
            (extent.z / cell) as usize + 1,
        ]
    };
    let mut dims = dims_for(cell);
    // Far-flung grains must not make the grid huge: coarsen it instead.
    while dims[0] * dims[1] * dims[2] > 8 * n + 1024 {
        cell *= 1.5;
        dims = dims_for(cell);
    }
    let mut cells = [cell; 3];
    let mut origin = lo;
    let mut wraps = [false; 3];
    if let Some(per) = period {
        // whole cells of at least `cell` across each period, at least three of them
        for a in 0..2 {
            let k = ((per.len[a] / cell) as usize).max(3);
            dims[a] = k;
            cells[a] = per.len[a] / k as f64;
            wraps[a] = true;
        }
        (origin.x, origin.y) = (per.lo[0], per.lo[1]);
    }
    let grid = Grid::new(origin, cells, dims, wraps);
    let n_cells = dims[0] * dims[1] * dims[2];

    // Counting sort by cell: order[new] = old.
    let cell_of_old: Vec<u32> = grains
        .pos
        .par_iter()
        .map(|&p| grid.index(grid.coords(p)) as u32)
        .collect();
    let mut cell_start = vec![0u32; n_cells + 1];
    for &c in &cell_of_old {
        cell_start[c as usize + 1] += 1;
    }
    for c in 0..n_cells {
        cell_start[c + 1] += cell_start[c];
    }
    let mut fill = cell_start.clone();
    let mut order = vec![0u32; n];
    for (old, &c) in cell_of_old.iter().enumerate() {
        order[fill[c as usize] as usize] = old as u32;
        fill[c as usize] += 1;
    }
    drop(fill);
    grains.permute(&order);
    let cell_of: Vec<u32> = order.iter().map(|&o| cell_of_old[o as usize]).collect();
    drop(cell_of_old);

    // The force-pass scratch goes first: the peak memory of a rebuild is the old lists'
    // ids and histories plus the new ones, never two full sets.
    let mut old_pairs = std::mem::take(pairs);
    let mut old_bodies = std::mem::take(bodies);
    old_pairs.out = Vec::new();
    old_pairs.row_force = Vec::new();
    old_pairs.touched = Vec::new();
    old_pairs.row_cross = Vec::new();
    old_pairs.ring = Vec::new();
    old_pairs.row_ring = Vec::new();
    old_bodies.out = Vec::new();
    let grains_ref = &*grains;
    let shifts = period.map_or([Vec3::ZERO; 9], |p| p.shifts());

    struct Chunk {
        pair_counts: Vec<u32>,
        partner: Vec<u32>,
        history: Vec<Vec3>,
        image: Vec<u8>,
        body_counts: Vec<u32>,
        body: Vec<u8>,
        body_history: Vec<Vec3>,
    }
    let chunks: Vec<Chunk> = (0..n.div_ceil(BUILD_CHUNK))
        .into_par_iter()
        .map(|chunk| {
            let rows = chunk * BUILD_CHUNK..((chunk + 1) * BUILD_CHUNK).min(n);
            let mut out = Chunk {
                pair_counts: Vec::with_capacity(rows.len()),
                // ~4.5 listed pairs per grain in a dense bed; the vectors grow if needed
                partner: Vec::with_capacity(rows.len() * 5),
                history: Vec::with_capacity(rows.len() * 5),
                image: Vec::new(),
                body_counts: Vec::with_capacity(rows.len()),
                body: Vec::new(),
                body_history: Vec::new(),
            };
            for i in rows {
                let pi = grains_ref.pos[i];
                let ri = grains_ref.radius[i];
                let own_cell = cell_of[i] as usize;
                let c = grid.coords(pi);
                let before = out.partner.len();
                for nc in grid.neighbourhood(c) {
                    if nc < own_cell {
                        continue;
                    }
                    let (s, e) = (cell_start[nc] as usize, cell_start[nc + 1] as usize);
                    for j in s.max(i + 1)..e {
                        let reach = ri + grains_ref.radius[j] + skin;
                        let mut d = pi - grains_ref.pos[j];
                        let mut code = NO_SHIFT;
                        if let Some(per) = period {
                            code = per.image_code(d);
                            d += shifts[code as usize];
                        }
                        if d.norm2() < reach * reach {
                            if period.is_some() {
                                out.image.push(code);
                            }
                            let (a, b) = (order[i], order[j]);
                            let h = if old_pairs.offsets.is_empty() {
                                None
                            } else if a < b {
                                old_pairs.find(a, b)
                            } else {
                                old_pairs.find(b, a).map(|h| -h)
                            };
                            out.partner.push(j as u32);
                            out.history.push(h.unwrap_or(Vec3::ZERO));
                        }
                    }
                }
                out.pair_counts.push((out.partner.len() - before) as u32);

                let before = out.body.len();
                let mut add = |body: u8| {
                    let h = if old_bodies.offsets.is_empty() {
                        None
                    } else {
                        old_bodies.find(order[i], body)
                    };
                    out.body.push(body);
                    out.body_history.push(h.unwrap_or(Vec3::ZERO));
                };
                for (w, wall) in walls.iter().enumerate() {
                    if (pi - wall.point).dot(wall.normal) < ri + skin {
                        add(w as u8);
                    }
                }
                if let Some(intr) = intruder {
                    if intr.touch(pi, ri + skin).is_some() {
                        add(INTRUDER);
                    }
                }
                out.body_counts.push((out.body.len() - before) as u32);
            }
            out
        })
        .collect();
    drop(old_pairs);
    drop(old_bodies);

    let mut offsets = Vec::with_capacity(n + 1);
    let mut body_offsets = Vec::with_capacity(n + 1);
    offsets.push(0u32);
    body_offsets.push(0u32);
    let n_pairs: usize = chunks.iter().map(|c| c.partner.len()).sum();
    let n_body: usize = chunks.iter().map(|c| c.body.len()).sum();
    let mut partner = Vec::with_capacity(n_pairs);
    let mut history = Vec::with_capacity(n_pairs);
    let mut image = Vec::with_capacity(if period.is_some() { n_pairs } else { 0 });
    let mut body = Vec::with_capacity(n_body);
    let mut body_history = Vec::with_capacity(n_body);
    let mut body_grain = Vec::with_capacity(n_body);
    for c in chunks {
        for k in c.pair_counts {
            offsets.push(offsets[offsets.len() - 1] + k);
        }
        for k in c.body_counts {
            let grain = body_offsets.len() as u32 - 1;
            body_offsets.push(body_offsets[body_offsets.len() - 1] + k);
            body_grain.extend(std::iter::repeat_n(grain, k as usize));
        }
        partner.extend_from_slice(&c.partner);
        history.extend_from_slice(&c.history);
        image.extend_from_slice(&c.image);
        body.extend_from_slice(&c.body);
        body_history.extend_from_slice(&c.body_history);
    }

    *pairs = PairList {
        offsets,
        partner,
        history,
        image,
        ..Default::default()
    };
    pairs.derive_scratch(&grains.radius, &grains.mass);
    *bodies = BodyList {
        out: vec![BodyOut::default(); body.len()],
        offsets: body_offsets,
        body,
        grain: body_grain,
        history: body_history,
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::contact::ContactLaw;
    use crate::dem::contact::Laws;
    use crate::dem::world::World;

    /// A period of 1/16 m over [−1/32, 1/32): dyadic, so the positions below and their
    /// differences are exact in floating point.
    const PERIOD: Period = Period {
        lo: [-0.03125, -0.03125],
        len: [0.0625, 0.0625],
    };
    const R: f64 = 0.0005;
    const RHO: f64 = 1500.0;

    fn laws() -> Laws {
        let law = ContactLaw::new(48.8e6, 0.3, -0.2, 0.5);
        Laws {
            grain: law,
            wall: law,
            intruder: law,
        }
    }

    /// Two grains a, b at `xa`, `xb` with velocities and spins that load the normal and the
    /// tangential spring; periodic or not.
    fn pair(xa: Vec3, xb: Vec3, period: Option<Period>) -> World {
        let mut g = Grains::default();
        g.push(xa, R, RHO);
        g.push(xb, R, RHO);
        g.vel[0] = Vec3::new(0.01, 0.02, -0.005);
        g.vel[1] = Vec3::new(-0.01, -0.01, 0.0);
        g.omega[0] = Vec3::new(1.0, -2.0, 3.0);
        g.omega[1] = Vec3::new(0.5, 0.0, -1.0);
        World::with_period(g, vec![], period, Vec3::ZERO, 1e-6, laws(), 1e-4)
    }

    /// Force on the grain of id `id`, N.
    fn force_on(w: &World, id: u32) -> Vec3 {
        let k = w.grains.id.iter().position(|&i| i == id).unwrap();
        w.grains.force[k]
    }

    #[test]
    fn minimum_image_and_wrap() {
        let p = PERIOD;
        assert_eq!(
            p.wrap(Vec3::new(0.03125, -0.03125, 1.0)),
            Vec3::new(-0.03125, -0.03125, 1.0)
        );
        assert_eq!(p.wrap(Vec3::new(-0.04, 0.1, 0.0)).x, -0.04 + 0.0625);
        // a separation just past half a period is the short way round
        let d = p.separation(Vec3::new(0.03, 0.0, 0.0), Vec3::new(-0.03, 0.0, 0.0));
        assert!((d.x - (0.06 - 0.0625)).abs() < 1e-15, "{d:?}");
        assert_eq!(p.shifts()[NO_SHIFT as usize], Vec3::ZERO);
    }

    /// The same pair (the same separation, velocities and spins) across the corner seam of
    /// a periodic box and without periods: the same force to the bit (the positions are
    /// dyadic, so both separations are exact), and to rounding as they move on (a position
    /// and its image round differently).
    #[test]
    fn a_pair_across_the_seam_feels_the_force_of_the_same_pair_inside() {
        let (a, b) = (
            Vec3::new(0.03125 - 0.00048828125, 0.03125 - 0.000244140625, 0.0),
            Vec3::new(-0.03125 + 0.000366210937, -0.03125 + 0.000244140625, 0.0),
        );
        let mut across = pair(a, b, Some(PERIOD));
        // b's image next to a: b + L in x and y
        let mut inside = pair(a, b + Vec3::new(0.0625, 0.0625, 0.0), None);
        assert!(across.closed_pair_contacts() == 1 && inside.closed_pair_contacts() == 1);
        for id in [0, 1] {
            assert_eq!(force_on(&across, id), force_on(&inside, id));
        }
        assert!(force_on(&across, 0).norm() > 0.0);
        for _ in 0..50 {
            across.step();
            inside.step();
            let (fp, fq) = (force_on(&across, 0), force_on(&inside, 0));
            assert!((fp - fq).norm() <= 1e-9 * fq.norm(), "{fp:?} vs {fq:?}");
        }
    }

    /// A grain resting on another on a frictionless floor, spinning so that the contact
    /// slides, both drifting across a seam: the seam is crossed, the lists are rebuilt with
    /// every grain wrapped, and the force stays that of the same pair away from any seam (to
    /// rounding), its tangential spring kept through the crossing.
    #[test]
    fn a_contact_keeps_its_spring_across_the_seam() {
        let floor = Wall {
            point: Vec3::ZERO,
            normal: Vec3::new(0.0, 0.0, 1.0),
        };
        let mut law = laws();
        law.wall = law.wall.with_friction(0.0);
        let drift = Vec3::new(0.5, 0.3, 0.0); // m/s, both grains
        let run = |origin: Vec3, period: Option<Period>| -> World {
            let mut g = Grains::default();
            g.push(origin + Vec3::new(0.0, 0.0, R - 1e-7), R, RHO);
            g.push(
                origin
                    + Vec3::new(
                        0.0002,
                        0.0,
                        R - 1e-7 + (4.0 * R * R - 0.0002f64.powi(2)).sqrt() - 1e-7,
                    ),
                R,
                RHO,
            );
            g.vel = vec![drift; 2];
            g.omega[1] = Vec3::new(0.0, 20.0, 0.0);
            let gravity = Vec3::new(0.0, 0.0, -9.81);
            World::with_period(g, vec![floor], period, gravity, 1e-6, law, 1e-4)
        };
        let mut p = run(Vec3::new(0.0305, 0.0306, 0.0), Some(PERIOD));
        let mut q = run(Vec3::new(0.0005, 0.0006, 0.0), None);
        let rebuilds = p.rebuilds;
        let mut crossed = false;
        for _ in 0..4000 {
            p.step();
            q.step();
            crossed |= p.grains.pos.iter().any(|x| x.x < 0.0);
            let (fp, fq) = (force_on(&p, 1), force_on(&q, 1));
            assert!((fp - fq).norm() <= 1e-6 * fq.norm(), "{fp:?} vs {fq:?}");
        }
        assert!(
            crossed && p.rebuilds > rebuilds + 2,
            "the pair crossed the seam"
        );
        assert!(p.closed_pair_contacts() == 1, "still in contact");
        let spring = |w: &World| w.springs_by_id().get(&(0, 1)).copied().unwrap_or_default();
        assert!(
            spring(&q).norm() > 1e-9,
            "the spring is loaded: {:?}",
            spring(&q)
        );
        assert!((spring(&p) - spring(&q)).norm() <= 1e-6 * spring(&q).norm());
    }

    /// A free grain crossing a seam comes back in at the other side with its momentum and
    /// spin unchanged to the bit.
    #[test]
    fn a_grain_crossing_the_seam_keeps_its_momentum_and_spin() {
        let mut g = Grains::default();
        g.push(Vec3::new(0.0300, -0.0305, 0.01), R, RHO);
        let (v, omega) = (Vec3::new(0.7, -0.4, 0.1), Vec3::new(3.0, -1.0, 2.0));
        g.vel[0] = v;
        g.omega[0] = omega;
        let mut w = World::with_period(g, vec![], Some(PERIOD), Vec3::ZERO, 1e-5, laws(), 1e-4);
        let start = w.grains.pos[0];
        w.run(1000); // 7 mm in x, 4 mm in y: across both seams
        w.rebuild_now();
        assert_eq!(w.grains.vel[0], v);
        assert_eq!(w.grains.omega[0], omega);
        let x = w.grains.pos[0];
        assert!(x.x < 0.0 && x.y > 0.0, "wrapped to the other side: {x:?}");
        let travelled = PERIOD.separation(x, start);
        assert!((travelled - v * 1e-2).norm() < 1e-12, "{travelled:?}");
    }

    #[test]
    fn folding_keeps_neighbours_around_the_ring_within_two_cells() {
        for n in 3..40 {
            let mut seen = vec![false; n];
            for c in 0..n {
                let (a, b) = (folded(c, n), folded((c + 1) % n, n));
                assert!(
                    a < n && !seen[a],
                    "n {n}: cell {c} numbered {a} twice or past n"
                );
                seen[a] = true;
                assert!(
                    a.abs_diff(b) <= 2,
                    "n {n}: cells {c}, {} numbered {a}, {b}",
                    c + 1
                );
            }
        }
    }

    /// A wide, shallow bed (48 × 48 grains, 6 layers) in a box and with periodic sides:
    /// the periodic lists hold every pair a search over all pairs by the minimum image
    /// finds, and a grain's upper partners lie within about two slabs of cells, as close as
    /// in the box, not a horizontal layer of the bed away (a sixth of the bed here).
    #[test]
    fn a_periodic_bed_lists_its_partners_as_near_as_a_walled_one() {
        let (side, layers, gap) = (48, 6, 2.0 * R);
        let period = Period {
            lo: [0.0, 0.0],
            len: [side as f64 * gap, side as f64 * gap],
        };
        let mut g = Grains::default();
        for k in 0..side * side * layers {
            let (i, j, l) = (k % side, (k / side) % side, k / (side * side));
            // a small deterministic jitter, so that the cell counts vary
            let jitter = |m: usize| 0.05 * gap * (((k * 7919 + m * 104_729) % 101) as f64 / 100.0);
            let p = Vec3::new(
                (i as f64 + 0.5) * gap + jitter(1),
                (j as f64 + 0.5) * gap + jitter(2),
                (l as f64 + 0.5) * gap + jitter(3),
            );
            g.push(p, R, RHO);
        }
        let skin = 1e-4;
        let walled = World::with_period(g.clone(), vec![], None, Vec3::ZERO, 1e-6, laws(), skin);
        let periodic = World::with_period(
            g.clone(),
            vec![],
            Some(period),
            Vec3::ZERO,
            1e-6,
            laws(),
            skin,
        );

        let reach = 2.0 * R + skin;
        let mut expected = 0;
        for a in 0..g.len() {
            for b in a + 1..g.len() {
                if period.separation(g.pos[a], g.pos[b]).norm2() < reach * reach {
                    expected += 1;
                }
            }
        }
        assert_eq!(periodic.listed_pairs(), expected);
        assert!(walled.listed_pairs() < expected, "the seams add pairs");

        let (walled_reach, periodic_reach) = (walled.list_reach(), periodic.list_reach());
        assert!(
            periodic_reach <= 5 * walled_reach / 2 && periodic_reach < g.len() / 12,
            "reach {periodic_reach} with periods, {walled_reach} in the box, of {} grains",
            g.len()
        );
    }
}
