//! Advancing-front packing: grains placed geometrically, each touching three placed objects
//! (grains, the floor, the side walls), the lowest free pocket first, so that the bed grows
//! front by front from the floor up (the geometric placement of the paper's ref. 43).
//!
//! A pocket is three objects and a side; the grain of radius r it holds has its centre p at
//!
//! ```text
//!   |p − c_k| = r + r_k          for each grain k of the three,
//!   n_k · p   = d_k + r          for each plane k (n_k · x = d_k, n_k into the box),
//! ```
//!
//! two solutions mirrored through the objects (trilateration; one plane: two circles in the
//! plane; two planes: a line and a sphere). A pocket is kept when its grain overlaps nothing.
//! Pockets wait in a queue ordered by the height of their grain's centre; when the lowest is
//! taken it is solved again for the next grain's own radius (the sizes come from the spec's
//! distribution in a fixed sequence) and checked against the grains placed since. Placing a
//! grain opens the pockets it forms with every pair of objects within reach.
//!
//! The front starts from a floor layer: grains dropped at random on the floor without
//! overlap (each touching the floor alone) up to an areal coverage of 0.3. Placement stops
//! when the lowest pocket's grain would top the box's ceiling (`FrontBox::height`; a bed
//! places past its fill height and cuts the packing back to it, `bed::front_grains`). With
//! periodic sides the objects are seen across the seams (minimum image) and there are no
//! side walls.
//!
//! The packing is geometric (no forces): the caller settles it briefly under gravity.

use super::neighbors::Period;
use super::vec3::Vec3;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// The container of an advancing-front packing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrontBox {
    /// Low corner in x and y, m.
    pub lo: [f64; 2],
    /// Extents in x and y, m.
    pub len: [f64; 2],
    /// Whether x and y wrap (no side walls).
    pub periodic: bool,
    /// Ceiling of the placement: no grain's top above it, m.
    pub height: f64,
}

/// An advancing-front packing and what it cost.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrontPacking {
    /// Grain centres, m.
    pub pos: Vec<Vec3>,
    /// Grain radii, m.
    pub radius: Vec<f64>,
    /// Grains of the floor layer (each touching the floor only).
    pub floor_layer: usize,
    /// Pockets opened and pockets taken but found blocked.
    pub pockets: u64,
    pub blocked: u64,
}

/// Relative tolerance of "touching": solved positions are exact to rounding.
const TOUCH: f64 = 1e-9;
/// Areal coverage of the floor layer that starts the front.
const FLOOR_COVERAGE: f64 = 0.3;

/// An object a grain can rest on: a placed grain or a plane.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Obj {
    Grain(u32),
    Plane(u8),
}

/// A pocket in the queue: its grain's centre height for the mean radius (the key), m.
#[derive(Clone, Copy, Debug)]
struct Pocket {
    z: f64,
    seq: u64,
    objs: [Obj; 3],
    side: bool,
}

impl PartialEq for Pocket {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Pocket {}
impl PartialOrd for Pocket {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pocket {
    /// Reversed, so that the max-heap yields the lowest pocket (the older on ties).
    fn cmp(&self, o: &Self) -> Ordering {
        o.z.total_cmp(&self.z).then(o.seq.cmp(&self.seq))
    }
}

/// Slab height of the pocket queue, in mean radii.
const QUEUE_SLAB: f64 = 0.25;

/// The pockets waiting, lowest first ([`Pocket`]'s order): one binary heap per horizontal
/// slab of height, so that the heap a pocket is taken from holds a thin slab of the front
/// and stays in cache, where one heap of the whole front (some 10⁵ pockets at 200,000
/// grains) does not. The same order as one heap: a slab's index grows with z, and pockets
/// of equal z share a slab.
struct PocketQueue {
    /// Slab height, m.
    slab: f64,
    slabs: Vec<BinaryHeap<Pocket>>,
    /// No slab below this one holds a pocket.
    lowest: usize,
    /// Pockets opened so far (the last one's `seq`).
    opened: u64,
}

impl PocketQueue {
    /// A queue for pockets up to `height` (m; higher ones share the top slab).
    fn new(slab: f64, height: f64) -> Self {
        let count = ((height / slab).ceil().max(0.0) as usize).saturating_add(2);
        PocketQueue {
            slab,
            slabs: (0..count).map(|_| BinaryHeap::new()).collect(),
            lowest: count,
            opened: 0,
        }
    }

    /// Queues a newly opened pocket (the next in the order of ties).
    fn open(&mut self, z: f64, objs: [Obj; 3], side: bool) {
        self.opened += 1;
        let seq = self.opened;
        self.push(Pocket { z, seq, objs, side });
    }

    /// The slab of a pocket at height `z` (m), monotone in `z` as [`f64::total_cmp`] orders
    /// it (a negative NaN first, a positive one last).
    fn slab_of(&self, z: f64) -> usize {
        let top = self.slabs.len() - 1;
        if z.is_nan() {
            return if z.is_sign_negative() { 0 } else { top };
        }
        ((z / self.slab).floor().max(0.0) as usize).min(top)
    }

    fn push(&mut self, pocket: Pocket) {
        let s = self.slab_of(pocket.z);
        self.slabs[s].push(pocket);
        self.lowest = self.lowest.min(s);
    }

    fn pop(&mut self) -> Option<Pocket> {
        while let Some(slab) = self.slabs.get_mut(self.lowest) {
            if let Some(pocket) = slab.pop() {
                return Some(pocket);
            }
            self.lowest += 1;
        }
        None
    }
}

/// A plane n · x = d, grains on the side n points to.
#[derive(Clone, Copy, Debug)]
struct Plane {
    n: Vec3,
    d: f64,
}

/// Scratch of a neighbourhood query ([`Front::grains_near`]): the cells' x and y indices,
/// and the grains found.
#[derive(Default)]
struct Query {
    xs: Vec<usize>,
    ys: Vec<usize>,
    ids: Vec<u32>,
}

/// Scratch of [`open_pockets`], kept from one placed grain to the next.
#[derive(Default)]
struct Opening {
    query: Query,
    /// Grains a pocket's grain could overlap.
    near: Vec<u32>,
    /// Objects a pocket's grain could touch: the object, a grain's centre near the placed
    /// grain (m) and its radius (m).
    objs: Vec<(Obj, Vec3, f64)>,
}

struct Front {
    b: FrontBox,
    period: Option<Period>,
    planes: Vec<Plane>,
    pos: Vec<Vec3>,
    radius: Vec<f64>,
    r_max: f64,
    /// Cell grid over x and y (cells of side ≥ 2 r_max), z in slabs of the same side.
    cell: [f64; 3],
    dims: [usize; 2],
    cells: Vec<Vec<u32>>,
}

impl Front {
    fn cell_of(&self, p: Vec3) -> (usize, usize, usize) {
        let c = |v: f64, lo: f64, s: f64, n: usize| {
            (((v - lo) / s).floor().max(0.0) as usize).min(n - 1)
        };
        (
            c(p.x, self.b.lo[0], self.cell[0], self.dims[0]),
            c(p.y, self.b.lo[1], self.cell[1], self.dims[1]),
            (p.z / self.cell[2]).max(0.0) as usize,
        )
    }

    /// Grain k's centre as seen from `near` (its nearest image with periodic sides), m.
    /// The placement's innermost call: the minimum image by one shift of a period, exact
    /// because placed centres lie in the box and `near` within a few radii of it (|d| < 1.5
    /// periods).
    fn centre_near(&self, k: u32, near: Vec3) -> Vec3 {
        let c = self.pos[k as usize];
        let Some(period) = &self.period else {
            return c;
        };
        let image = |d: f64, len: f64| {
            if d > 0.5 * len {
                d - len
            } else if d < -0.5 * len {
                d + len
            } else {
                d
            }
        };
        let d = c - near;
        near + Vec3::new(image(d.x, period.len[0]), image(d.y, period.len[1]), d.z)
    }

    /// The grains whose centres may lie within `reach` of `p`, each once, into `q.ids`:
    /// those of the cells that the cube of half-side `reach` about `p` meets, in the order
    /// of the cells (z, then y, then x ascending).
    fn grains_near(&self, p: Vec3, reach: f64, q: &mut Query) {
        let p = self.period.map_or(p, |per| per.wrap(p));
        let periodic = self.b.periodic;
        let span = |v: f64, lo: f64, s: f64, n: usize, cells: &mut Vec<usize>| {
            cells.clear();
            let first = ((v - reach - lo) / s).floor() as i64;
            let last = ((v + reach - lo) / s).floor() as i64;
            for i in first..=last {
                if periodic {
                    cells.push(i.rem_euclid(n as i64) as usize);
                } else if i >= 0 && (i as usize) < n {
                    cells.push(i as usize);
                }
            }
            // a span wider than the period meets a cell twice
            if periodic {
                cells.sort_unstable();
                cells.dedup();
            }
        };
        span(p.x, self.b.lo[0], self.cell[0], self.dims[0], &mut q.xs);
        span(p.y, self.b.lo[1], self.cell[1], self.dims[1], &mut q.ys);
        let nz = self.cells.len() / (self.dims[0] * self.dims[1]);
        let z_first = ((p.z - reach) / self.cell[2]).floor().max(0.0) as usize;
        let z_end = (((p.z + reach) / self.cell[2]).floor().max(0.0) as usize + 1).min(nz);
        q.ids.clear();
        for z in z_first..z_end {
            for &y in &q.ys {
                for &x in &q.xs {
                    // a cell holds a grain or two: pushed one by one, not copied as a slice
                    for &k in &self.cells[(z * self.dims[1] + y) * self.dims[0] + x] {
                        q.ids.push(k);
                    }
                }
            }
        }
    }

    /// Whether a grain of radius r at p stays in the box and overlaps none of `near`.
    /// `blocker` is where in `near` to look first, and becomes the grain found in the way
    /// if any: candidates in a row tend to be blocked by the same grain. The answer does
    /// not depend on it.
    fn free(&self, p: Vec3, r: f64, near: &[u32], blocker: &mut usize) -> bool {
        let tol = 1.0 - TOUCH;
        if p.z < r * tol {
            return false;
        }
        if !self.b.periodic {
            for pl in &self.planes[1..] {
                if pl.n.dot(p) - pl.d < r * tol {
                    return false;
                }
            }
        }
        // written as "clear of k" so that a NaN distance counts as in the way
        let clear_of = |k: u32| {
            let c = self.centre_near(k, p);
            let reach = (r + self.radius[k as usize]) * tol;
            (p - c).norm2() >= reach * reach
        };
        if near.get(*blocker).is_some_and(|&k| !clear_of(k)) {
            return false;
        }
        match near.iter().position(|&k| !clear_of(k)) {
            Some(at) => {
                *blocker = at;
                false
            }
            None => true,
        }
    }

    fn place(&mut self, p: Vec3, r: f64) -> u32 {
        let p = self.period.map_or(p, |per| per.wrap(p));
        let (x, y, z) = self.cell_of(p);
        let layer = self.dims[0] * self.dims[1];
        if self.cells.len() < (z + 1) * layer {
            self.cells.resize((z + 1) * layer, Vec::new());
        }
        let k = self.pos.len() as u32;
        self.cells[(z * self.dims[1] + y) * self.dims[0] + x].push(k);
        self.pos.push(p);
        self.radius.push(r);
        k
    }

    /// The two centres of a grain of radius r touching the three objects, seen near `near`.
    fn solve(&self, objs: [Obj; 3], r: f64, near: Vec3) -> [Option<Vec3>; 2] {
        let mut spheres: [(Vec3, f64); 3] = [(Vec3::ZERO, 0.0); 3];
        let mut planes: [Plane; 3] = [self.planes[0]; 3];
        let (mut ns, mut np) = (0, 0);
        for o in objs {
            match o {
                Obj::Grain(k) => {
                    spheres[ns] = (self.centre_near(k, near), r + self.radius[k as usize]);
                    ns += 1;
                }
                Obj::Plane(k) => {
                    let pl = self.planes[k as usize];
                    planes[np] = Plane {
                        n: pl.n,
                        d: pl.d + r,
                    };
                    np += 1;
                }
            }
        }
        match np {
            0 => three_spheres(spheres[0], spheres[1], spheres[2]),
            1 => plane_two_spheres(planes[0], spheres[0], spheres[1]),
            2 => two_planes_sphere(planes[0], planes[1], spheres[0]),
            _ => [None, None],
        }
    }
}

fn three_spheres(a: (Vec3, f64), b: (Vec3, f64), c: (Vec3, f64)) -> [Option<Vec3>; 2] {
    let ab = b.0 - a.0;
    let d = ab.norm();
    if d == 0.0 {
        return [None, None];
    }
    let ex = ab * (1.0 / d);
    let ac = c.0 - a.0;
    let i = ex.dot(ac);
    let ey_raw = ac - ex * i;
    let j = ey_raw.norm();
    if j < 1e-12 * d {
        return [None, None];
    }
    let ey = ey_raw * (1.0 / j);
    let ez = ex.cross(ey);
    let x = (a.1 * a.1 - b.1 * b.1 + d * d) / (2.0 * d);
    let y = (a.1 * a.1 - c.1 * c.1 + i * i + j * j) / (2.0 * j) - i / j * x;
    let z2 = a.1 * a.1 - x * x - y * y;
    if z2 < 0.0 {
        return [None, None];
    }
    let base = a.0 + ex * x + ey * y;
    let z = z2.sqrt();
    [Some(base + ez * z), Some(base - ez * z)]
}

fn plane_two_spheres(pl: Plane, a: (Vec3, f64), b: (Vec3, f64)) -> [Option<Vec3>; 2] {
    // both circles where the spheres of radius R_k cut the offset plane
    let circle = |s: (Vec3, f64)| -> Option<(Vec3, f64)> {
        let h = pl.n.dot(s.0) - pl.d;
        let rho2 = s.1 * s.1 - h * h;
        (rho2 >= 0.0).then(|| (s.0 - pl.n * h, rho2.sqrt()))
    };
    let (Some((qa, ra)), Some((qb, rb))) = (circle(a), circle(b)) else {
        return [None, None];
    };
    let dq = qb - qa;
    let l = dq.norm();
    if l == 0.0 || l > ra + rb || l < (ra - rb).abs() {
        return [None, None];
    }
    let e = dq * (1.0 / l);
    let t = (ra * ra - rb * rb + l * l) / (2.0 * l);
    let h = (ra * ra - t * t).max(0.0).sqrt();
    let w = pl.n.cross(e);
    let base = qa + e * t;
    [Some(base + w * h), Some(base - w * h)]
}

fn two_planes_sphere(p1: Plane, p2: Plane, s: (Vec3, f64)) -> [Option<Vec3>; 2] {
    let g = p1.n.dot(p2.n);
    let det = 1.0 - g * g;
    if det < 1e-12 {
        return [None, None];
    }
    let alpha = (p1.d - g * p2.d) / det;
    let beta = (p2.d - g * p1.d) / det;
    let q = p1.n * alpha + p2.n * beta;
    let e = p1.n.cross(p2.n) * (1.0 / det.sqrt());
    let qc = q - s.0;
    let b = e.dot(qc);
    let disc = b * b - (qc.norm2() - s.1 * s.1);
    if disc < 0.0 {
        return [None, None];
    }
    let t = disc.sqrt();
    [Some(q + e * (-b + t)), Some(q + e * (-b - t))]
}

/// Packs grains of radii drawn from `next_radius` (called once per grain placed, in order)
/// by the advancing front; `uniform` draws numbers uniform in [0, 1) for the floor layer.
/// `r_mean` (m) orders the pockets; `r_max` (m) bounds the radii.
pub fn advancing_front(
    b: FrontBox,
    r_mean: f64,
    r_max: f64,
    mut next_radius: impl FnMut() -> f64,
    mut uniform: impl FnMut() -> f64,
) -> FrontPacking {
    let period = b.periodic.then_some(Period {
        lo: b.lo,
        len: b.len,
    });
    let mut planes = vec![Plane {
        n: Vec3::new(0.0, 0.0, 1.0),
        d: 0.0,
    }];
    if !b.periodic {
        planes.extend([
            Plane {
                n: Vec3::new(1.0, 0.0, 0.0),
                d: b.lo[0],
            },
            Plane {
                n: Vec3::new(-1.0, 0.0, 0.0),
                d: -(b.lo[0] + b.len[0]),
            },
            Plane {
                n: Vec3::new(0.0, 1.0, 0.0),
                d: b.lo[1],
            },
            Plane {
                n: Vec3::new(0.0, -1.0, 0.0),
                d: -(b.lo[1] + b.len[1]),
            },
        ]);
    }
    let side = 2.0 * r_max;
    let dims = [
        ((b.len[0] / side) as usize).max(1),
        ((b.len[1] / side) as usize).max(1),
    ];
    let mut f = Front {
        b,
        period,
        planes,
        pos: Vec::new(),
        radius: Vec::new(),
        r_max,
        cell: [b.len[0] / dims[0] as f64, b.len[1] / dims[1] as f64, side],
        dims,
        cells: Vec::new(),
    };
    let mut queue = PocketQueue::new(QUEUE_SLAB * r_mean, b.height);
    let mut out = FrontPacking::default();
    let mut query = Query::default();
    let mut opening = Opening::default();
    let mut r_next = next_radius();

    // the floor layer
    let area = b.len[0] * b.len[1];
    let target = (FLOOR_COVERAGE * area / (std::f64::consts::PI * r_mean * r_mean)) as usize;
    let mut misses = 0;
    while out.floor_layer < target && misses < 1000 {
        let r = r_next;
        let p = Vec3::new(
            b.lo[0] + b.len[0] * uniform(),
            b.lo[1] + b.len[1] * uniform(),
            r,
        );
        f.grains_near(p, r + r_max, &mut query);
        if f.free(p, r, &query.ids, &mut 0) {
            let k = f.place(p, r);
            open_pockets(&mut f, k, r_mean, &mut opening, &mut queue);
            out.floor_layer += 1;
            r_next = next_radius();
            misses = 0;
        } else {
            misses += 1;
        }
    }

    // the front
    while let Some(pocket) = queue.pop() {
        if pocket.z + r_mean > b.height {
            break;
        }
        let anchor = match pocket.objs[0] {
            Obj::Grain(k) => f.pos[k as usize],
            Obj::Plane(_) => continue,
        };
        let r = r_next;
        let Some(p) = f.solve(pocket.objs, r, anchor)[pocket.side as usize] else {
            out.blocked += 1;
            continue;
        };
        f.grains_near(p, r + r_max, &mut query);
        if p.z + r > b.height || !f.free(p, r, &query.ids, &mut 0) {
            out.blocked += 1;
            continue;
        }
        let k = f.place(p, r);
        open_pockets(&mut f, k, r_mean, &mut opening, &mut queue);
        r_next = next_radius();
    }
    out.pockets = queue.opened;
    out.pos = f.pos;
    out.radius = f.radius;
    out
}

/// Widening of the distance bounds that [`open_pockets`] looks within, against rounding:
/// the bounds are exact, so the packing is the one a search of the whole neighbourhood
/// gives, only faster.
const REACH_SLACK: f64 = 1e-6;

/// Queues the free pockets grain `k` forms with each pair of objects within reach.
///
/// A pocket's grain (radius r_mean) touching k has its centre p at r_k + r_mean from k's,
/// so an object it touches lies within r_k + r_o + 2 r_mean of k's centre, two objects it
/// touches within r_a + r_b + 2 r_mean of each other, and a grain it could overlap within
/// r_k + 2 r_mean + r_max: nothing farther is looked at.
fn open_pockets(
    f: &mut Front,
    k: u32,
    r_mean: f64,
    scratch: &mut Opening,
    queue: &mut PocketQueue,
) {
    let (ps, rs) = (f.pos[k as usize], f.radius[k as usize]);
    let widen = 1.0 + REACH_SLACK;
    let reach = (rs + 2.0 * r_mean + f.r_max) * widen;
    let Opening { query, near, objs } = scratch;
    f.grains_near(ps, reach, query);
    // the grains a pocket's grain could overlap (k among them), and their centres near k
    near.clear();
    objs.clear();
    for &j in &query.ids {
        let c = f.centre_near(j, ps);
        let rj = f.radius[j as usize];
        let d2 = (c - ps).norm2();
        if d2 >= reach * reach {
            continue;
        }
        near.push(j);
        let touch = (rs + rj + 2.0 * r_mean) * widen;
        if j != k && d2 < touch * touch {
            objs.push((Obj::Grain(j), c, rj));
        }
    }
    for (i, pl) in f.planes.iter().enumerate() {
        if pl.n.dot(ps) - pl.d < (rs + 2.0 * r_mean) * widen {
            objs.push((Obj::Plane(i as u8), Vec3::ZERO, 0.0));
        }
    }
    // candidates are checked against `near`: every grain that a pocket's grain could
    // overlap lies within `reach` of k
    let mut blocker = 0;
    for a in 0..objs.len() {
        for b in a + 1..objs.len() {
            let (oa, ca, ra) = objs[a];
            let (ob, cb, rb) = objs[b];
            let close = match (oa, ob) {
                (Obj::Grain(_), Obj::Grain(_)) => {
                    (ca - cb).norm() < (ra + rb + 2.0 * r_mean) * widen
                }
                (Obj::Grain(_), Obj::Plane(p)) | (Obj::Plane(p), Obj::Grain(_)) => {
                    let pl = f.planes[p as usize];
                    let (c, r) = if matches!(oa, Obj::Grain(_)) {
                        (ca, ra)
                    } else {
                        (cb, rb)
                    };
                    pl.n.dot(c) - pl.d < (r + 2.0 * r_mean) * widen
                }
                (Obj::Plane(_), Obj::Plane(_)) => true,
            };
            if !close {
                continue;
            }
            let trio = [Obj::Grain(k), oa, ob];
            for (side, sol) in f.solve(trio, r_mean, ps).into_iter().enumerate() {
                let Some(p) = sol else { continue };
                if p.z + r_mean > f.b.height || !f.free(p, r_mean, near, &mut blocker) {
                    continue;
                }
                queue.open(p.z, trio, side == 1);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::bed::SplitMix64;

    fn pack(periodic: bool, seed: u64) -> FrontPacking {
        let (d_min, d_max) = (0.0025, 0.004);
        let mut rng = SplitMix64::salted(seed);
        let mut sizes = SplitMix64::salted(seed ^ 0xABCD);
        advancing_front(
            FrontBox {
                lo: [-0.015, -0.015],
                len: [0.03, 0.03],
                periodic,
                height: 0.02,
            },
            0.25 * (d_min + d_max),
            0.5 * d_max,
            move || 0.5 * (d_min + (d_max - d_min) * sizes.next_f64()),
            move || rng.next_f64(),
        )
    }

    #[test]
    fn the_three_contact_solutions_touch_their_objects() {
        let a = (Vec3::new(0.0, 0.0, 0.0), 0.003);
        let b = (Vec3::new(0.004, 0.0, 0.0), 0.0035);
        let c = (Vec3::new(0.001, 0.0035, 0.0), 0.0032);
        for p in three_spheres(a, b, c).into_iter().flatten() {
            for s in [a, b, c] {
                assert!(((p - s.0).norm() - s.1).abs() < 1e-15, "{p:?}");
            }
        }
        let floor = Plane {
            n: Vec3::new(0.0, 0.0, 1.0),
            d: 0.0015,
        };
        for p in plane_two_spheres(floor, a, b).into_iter().flatten() {
            assert!((p.z - 0.0015).abs() < 1e-15);
            assert!(
                ((p - a.0).norm() - a.1).abs() < 1e-15 && ((p - b.0).norm() - b.1).abs() < 1e-15
            );
        }
        let wall = Plane {
            n: Vec3::new(1.0, 0.0, 0.0),
            d: -0.001,
        };
        let sols = two_planes_sphere(floor, wall, a);
        assert!(sols.iter().all(Option::is_some));
        for p in sols.into_iter().flatten() {
            assert!((p.z - 0.0015).abs() < 1e-15 && (p.x + 0.001).abs() < 1e-15);
            assert!(((p - a.0).norm() - a.1).abs() < 1e-15);
        }
    }

    /// Every grain overlaps no other and no wall, and every grain above the floor layer
    /// touches three objects (grains within 1e-6 of contact, the floor, the walls).
    #[test]
    fn grains_touch_three_objects_and_overlap_none() {
        for periodic in [false, true] {
            let p = pack(periodic, 7);
            let n = p.pos.len();
            assert!(n > 300, "{n} grains");
            let per = Period {
                lo: [-0.015, -0.015],
                len: [0.03, 0.03],
            };
            let mut touching_three = 0;
            for i in 0..n {
                let mut touches = 0;
                for j in 0..n {
                    if i == j {
                        continue;
                    }
                    let d = if periodic {
                        per.separation(p.pos[i], p.pos[j]).norm()
                    } else {
                        (p.pos[i] - p.pos[j]).norm()
                    };
                    let rsum = p.radius[i] + p.radius[j];
                    assert!(
                        d >= rsum * (1.0 - 1e-8),
                        "grains {i} and {j} overlap: {:?} {:?} d {d} rsum {rsum} floor layer {}",
                        p.pos[i],
                        p.pos[j],
                        p.floor_layer
                    );
                    touches += (d < rsum * (1.0 + 1e-6)) as usize;
                }
                let (x, r) = (p.pos[i], p.radius[i]);
                touches += (x.z < r * (1.0 + 1e-6)) as usize;
                if !periodic {
                    for w in [x.x + 0.015, 0.015 - x.x, x.y + 0.015, 0.015 - x.y] {
                        assert!(w >= r * (1.0 - 1e-8), "grain {i} in a wall");
                        touches += (w < r * (1.0 + 1e-6)) as usize;
                    }
                }
                assert!(
                    x.z + r <= 0.02 * (1.0 + 1e-9),
                    "grain {i} above the fill height"
                );
                touching_three += (touches >= 3) as usize;
            }
            assert!(
                touching_three >= n - p.floor_layer,
                "{touching_three} of {n} grains touch three objects ({} in the floor layer)",
                p.floor_layer
            );
        }
    }

    /// The slabbed queue yields pockets in the order one binary heap does: by height, the
    /// older first on ties, pockets pushed below the lowest waiting one included, and NaN
    /// heights where `total_cmp` puts them.
    #[test]
    fn the_pocket_queue_pops_in_the_order_of_one_heap() {
        let mut rng = SplitMix64::salted(11);
        let mut queue = PocketQueue::new(0.5, 10.0);
        let mut heap = BinaryHeap::new();
        let mut seq = 0;
        let mut popped = (Vec::new(), Vec::new());
        for round in 0..2000 {
            for _ in 0..3 {
                seq += 1;
                let z = match rng.next_f64() {
                    // ties: one of a few heights
                    u if u < 0.2 => (u * 20.0).floor(),
                    u if u < 0.21 => f64::NAN,
                    u if u < 0.22 => -f64::NAN,
                    u if u < 0.23 => 25.0,
                    u if u < 0.24 => -1.0,
                    // below and above what has been taken
                    _ => 12.0 * rng.next_f64() - 1.0,
                };
                let pocket = Pocket {
                    z,
                    seq,
                    objs: [Obj::Grain(0); 3],
                    side: false,
                };
                queue.push(pocket);
                heap.push(pocket);
            }
            for _ in 0..(2 + round % 3) {
                popped.0.push(queue.pop().map(|p| (p.z.to_bits(), p.seq)));
                popped.1.push(heap.pop().map(|p| (p.z.to_bits(), p.seq)));
            }
        }
        while let Some(p) = heap.pop() {
            popped.1.push(Some((p.z.to_bits(), p.seq)));
            popped.0.push(queue.pop().map(|p| (p.z.to_bits(), p.seq)));
        }
        assert_eq!(queue.pop(), None);
        assert_eq!(popped.0, popped.1);
    }

    #[test]
    fn the_same_seed_gives_the_same_packing() {
        assert_eq!(pack(true, 3), pack(true, 3));
        assert_ne!(pack(true, 3), pack(true, 4));
    }
}
