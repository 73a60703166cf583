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
//! extents (the solver's sweep keeps that slab in cache, see `sweep.rs`). The half list is stored in CSR form by the lower index, partners in
//! ascending order; a reverse index lists, for each grain, the pairs where it is the upper
//! partner, so forces can be gathered per grain in a fixed order without atomics.
//!
//! The history ξ of pair (i, j) is i's spring against j; seen from j it is −ξ. A contact's
//! history survives a rebuild when the pair is listed again, whatever the new indices.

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

/// Half neighbour list of grain pairs, in CSR form by the lower index.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PairList {
    /// Row starts, one per grain plus one.
    pub offsets: Vec<u32>,
    /// Upper partner of each pair, ascending within a row.
    pub partner: Vec<u32>,
    /// Tangential spring ξ of each pair (i's against j), m; zero when open.
    pub history: Vec<Vec3>,
    /// Reverse index (derived from `partner`, rebuilt on load): for grain j, its slots
    /// `rev_offsets[j]..rev_offsets[j + 1]` of `out` are the pairs where it is the upper
    /// partner, ascending.
    #[serde(skip)]
    pub rev_offsets: Vec<u32>,
    /// Reverse index: the slot of each pair in `out` (a permutation of 0..len).
    #[serde(skip)]
    pub rev_slot: Vec<u32>,
    /// Scratch of the force pass (not part of the state), in reverse order: pair p's result
    /// is `out[rev_slot[p]]`, so that each grain gathers its upper-partner pairs from one
    /// contiguous run.
    #[serde(skip)]
    pub out: Vec<PairOut>,
    /// Scratch of the force pass: whether each pair may hold a force or a spring (it touched
    /// in the last pass, or has a spring); `false` promises a zero `out` and `history` slot.
    #[serde(skip)]
    pub touched: Vec<bool>,
    /// Scratch of the force pass: per grain, the summed force of its own row's contacts, N.
    #[serde(skip)]
    pub row_force: Vec<Vec3>,
    /// Scratch of the force pass: per grain, the summed n × F_t of its own row, N.
    #[serde(skip)]
    pub row_cross: Vec<Vec3>,
    /// Scratch of the force pass: per grain, gravity minus the forces of the pairs where it
    /// is the upper partner, summed as the rows go, N.
    #[serde(skip)]
    pub run_force: Vec<Vec3>,
    /// Scratch of the force pass: per grain, the running sum of those pairs' n × F_t, N.
    #[serde(skip)]
    pub run_cross: Vec<Vec3>,
    /// The largest j − i of a listed pair (i, j) (derived).
    #[serde(skip)]
    pub reach: usize,
    /// Each pair's equivalent radius and mass (derived).
    #[serde(skip)]
    pub equivalents: Vec<PairEquivalents>,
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
        self.run_force = vec![Vec3::ZERO; n];
        self.run_cross = vec![Vec3::ZERO; n];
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
    inv_cell: f64,
    dims: [usize; 3],
    /// The axes from the slowest-varying cell index to the fastest: the axis with the most
    /// cells first, so that a grain's upper partners (the next cells along the fastest axes)
    /// lie within the smallest slab of cells.
    axes: [usize; 3],
}

impl Grid {
    fn new(origin: Vec3, cell: f64, dims: [usize; 3]) -> Self {
        let mut axes = [0, 1, 2];
        // most cells first; ties keep x, y, z order (a stable sort)
        axes.sort_by_key(|&a| std::cmp::Reverse(dims[a]));
        Grid {
            origin,
            inv_cell: 1.0 / cell,
            dims,
            axes,
        }
    }

    fn coords(&self, p: Vec3) -> [usize; 3] {
        let c = |v: f64, o: f64, n: usize| (((v - o) * self.inv_cell) as usize).min(n - 1);
        [
            c(p.x, self.origin.x, self.dims[0]),
            c(p.y, self.origin.y, self.dims[1]),
            c(p.z, self.origin.z, self.dims[2]),
        ]
    }

    fn index(&self, c: [usize; 3]) -> usize {
        let [a0, a1, a2] = self.axes;
        (c[a0] * self.dims[a1] + c[a1]) * self.dims[a2] + c[a2]
    }

    /// The cells of the 3 × 3 × 3 block around cell `c` inside the grid, in ascending index.
    fn neighbourhood(&self, c: [usize; 3]) -> impl Iterator<Item = usize> + '_ {
        let [a0, a1, a2] = self.axes;
        let span = move |axis: usize| {
            let lo = c[axis].saturating_sub(1);
            let hi = (c[axis] + 1).min(self.dims[axis] - 1);
            lo..=hi
        };
        span(a0).flat_map(move |u| {
            span(a1).flat_map(move |v| {
                span(a2).map(move |w| {
                    let mut k = [0; 3];
                    (k[a0], k[a1], k[a2]) = (u, v, w);
                    self.index(k)
                })
            })
        })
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

/// Sorts grains by cell, rebuilds both lists and carries the contact history over.
pub fn rebuild(
    grains: &mut Grains,
    pairs: &mut PairList,
    bodies: &mut BodyList,
    walls: &[Wall],
    intruder: Option<&Intruder>,
    skin: f64,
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
    let grid = Grid::new(lo, cell, dims);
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
    old_pairs.run_force = Vec::new();
    old_pairs.run_cross = Vec::new();
    old_bodies.out = Vec::new();
    let grains_ref = &*grains;

    struct Chunk {
        pair_counts: Vec<u32>,
        partner: Vec<u32>,
        history: Vec<Vec3>,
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
                        if (pi - grains_ref.pos[j]).norm2() < reach * reach {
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
        body.extend_from_slice(&c.body);
        body_history.extend_from_slice(&c.body_history);
    }

    *pairs = PairList {
        offsets,
        partner,
        history,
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
