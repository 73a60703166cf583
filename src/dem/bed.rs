//! The bed: grains poured into the box container and settled under gravity until at rest
//! (docs/model.md, "Bed preparation"), or a given packing read from a file.
//!
//! Poured (the default, as LIGGGHTS `insert/pack` and a settle): diameters uniform in
//! [d_min, d_max] are inserted at rest at random, without overlap, into the box up to the
//! height where their solid fraction is [`INSERT_FRACTION`] = 0.32, and fall under
//! g = 9.81 m/s². Settling has up to two phases:
//!
//! 1. the preparation friction μ_prep (grain–grain and grain–wall; by default the spec's own
//!    friction) until E_kin < 1e-6 E_pot, or, when μ_prep differs from the spec's friction,
//!    until E_kin < 1e-4 E_pot;
//! 2. (only when μ_prep differs) the spec's friction, until E_kin < 1e-6 E_pot: at rest with
//!    its tangential springs loaded under the spec's laws.
//!
//! `dense` is μ_prep = 0: frictionless grains slip into the densest random packing
//! (φ ≈ 0.64). Lower μ_prep gives denser beds, the usual way to set φ.
//!
//! Fill height. The grain count is N = φ_fill(μ_prep) W L H / E[π d³/6], with the bulk
//! fraction (walls and the rough surface included) that such beds reach to their mean top
//! height, [`fill_fraction`]; if the settled bed's mean top misses `bed.height` by more than
//! [`FILL_TOLERANCE`], it is poured once more with N scaled by H / z_top.
//!
//! Advancing front (`bed.preparation = "front"`, [`super::front`]): the grains are placed
//! geometrically to [`FRONT_MARGIN`] above the fill height and the placement is cut back to
//! its longest prefix (in placement order, so every kept grain keeps its supports) whose
//! mean column top is the fill height, and settled under gravity like a pour, except that
//! it settles with a longer time step ([`front_settle_step`]) and its first
//! [`BOUNCE_DAMPING_TIME_WINDOW`] damps the bed's bounce on the floor. Placed with
//! no overlaps, the bed drops by its elastic sag and bounces as a whole (about 65 Hz in a
//! 60 mm bed), and nothing but the contacts damps that. Every 50 steps, each horizontal slab
//! of thickness d_max loses the share 1 − exp(−50 Δt / τ), τ = [`BOUNCE_DAMPING_TIME`], of
//! its mean vertical velocity:
//!
//! ```text
//!   v̄_z(slab) = Σ m v_z / Σ m,    v_z ← v_z − (1 − e^{−50 Δt/τ}) v̄_z(slab)
//! ```
//!
//! Relative motion within a slab (a grain rolling on, a contact's sliding) keeps its
//! velocity. Rest is only checked once the damping has ended, with the spec's laws alone,
//! and every 100 steps (a pour's bed every 1,000).
//!
//! The front's settle step is 0.6 Rayleigh times (3 Δt at the spec's default
//! `solver.time_step_factor` 0.2), shortened for deeper and softer beds, whose deepest
//! contacts are stiffer against the Rayleigh time (a Hertz contact under the pressure p
//! rings at ω ∝ (p / E)^(1/6) / t_R, p ≈ φ ρ g H):
//!
//! ```text
//!   Δt_settle = max(Δt, 0.6 t_R min(1, ((0.060 m / H) (E / E₁) (ρ₁ / ρ))^(1/6)))
//! ```
//!
//! with Table 1's E₁ = 48.8 MPa and ρ₁ = 1500 kg/m³, so that the bottom of any bed has the
//! margin the 60 mm Table 1 beds have (they heat at 0.8 t_R). A bed at rest is at rest at
//! any step, so the settled bed is handed over with the spec's Δt.
//!
//! The solid fraction reported is measured in the interior (one d_max away from walls, floor
//! and surface), so wall layering does not bias it; the report also gives the fill height and
//! the share of the weight that the side walls carry (Janssen).

use super::contact::Laws;
use super::front::{advancing_front, FrontBox};
use super::grains::Grains;
use super::neighbors::{Period, Wall};
use super::packing::Packing;
use super::vec3::Vec3;
use super::world::World;
use super::{critical_time_step, laws, solver_version, time_step, GRAVITY};
use crate::spec::{sha256_hex, Friction, Lateral, PackingMode, Preparation, RunSpec};
use serde::{Deserialize, Serialize};

/// Solid fraction of the grains as inserted, before they fall (LIGGGHTS users' usual
/// `insert/pack ... volumefraction_region 0.32`).
pub const INSERT_FRACTION: f64 = 0.32;
/// Largest miss of the fill height `bed.height` accepted without pouring again, as a
/// share of it.
pub const FILL_TOLERANCE: f64 = 0.02;
/// Height above the fill height to which the advancing front places before it is cut back
/// to the fill height, in d_max.
pub const FRONT_MARGIN: f64 = 3.0;
/// Steps between two rest checks.
const CHECK_EVERY: u64 = 1000;
/// Steps between two rest checks of an advancing-front settle: its bed is at rest when a
/// few grains end their fall, anywhere between two 1,000-step checks (docs/model.md,
/// revision 5), and a check costs two sums over the grains.
const FRONT_CHECK_EVERY: u64 = 100;
/// Simulated time at the start of each advancing-front placement's settle during which the
/// bed's bounce is damped, s: about two bounce periods of a 60 mm bed. Rounded up to whole
/// check intervals of the front's settle ([`bounce_damping_steps`]: 1,400 of its steps in
/// the 60 mm beds of Table 1's material). Taller beds bounce more slowly, so the window
/// covers less of their bounce; the rest check after it decides either way.
pub const BOUNCE_DAMPING_TIME_WINDOW: f64 = 0.030;
/// The front's settle step in Rayleigh times, for a 60 mm bed of Table 1's material.
pub const FRONT_SETTLE_STEP: f64 = 0.6;
/// Time constant of the bounce damping, s: a damping ratio 1 / (2 ω τ) ≈ 0.6 for the 60 mm
/// bed's bounce (ω ≈ 400 rad/s).
pub const BOUNCE_DAMPING_TIME: f64 = 2e-3;
/// Steps between two applications of the bounce damping (1.1 ms at the 60 mm bed's settle
/// step, a thirteenth of its bounce period; each application costs three passes over the
/// grains, the sums, the damping and a separate opening kick).
const BOUNCE_DAMPING_EVERY: u64 = 50;
// check intervals (and so the damping window) are whole damping intervals
const _: () = assert!(FRONT_CHECK_EVERY.is_multiple_of(BOUNCE_DAMPING_EVERY));
const _: () = assert!(CHECK_EVERY.is_multiple_of(FRONT_CHECK_EVERY));

/// Steps of the bounce damping at the time step `dt` (s): [`BOUNCE_DAMPING_TIME_WINDOW`]
/// rounded up to whole check intervals of the front's settle.
pub fn bounce_damping_steps(dt: f64) -> u64 {
    let steps = (BOUNCE_DAMPING_TIME_WINDOW / dt).ceil() as u64;
    steps.div_ceil(FRONT_CHECK_EVERY).max(1) * FRONT_CHECK_EVERY
}

/// The time step an advancing-front bed settles with, s (module notes): [`FRONT_SETTLE_STEP`]
/// Rayleigh times, shortened as (H E^-1 ρ)^(-1/6) from a 60 mm bed of Table 1's material,
/// and never below the spec's own step.
pub fn front_settle_step(spec: &RunSpec) -> f64 {
    let table1 = crate::spec::RawMaterial::default();
    let m = &spec.material;
    let stiffer = (0.060 / spec.bed.height)
        * (m.youngs_modulus / table1.youngs_modulus)
        * (table1.density / m.density);
    let scale = stiffer.powf(1.0 / 6.0).min(1.0);
    time_step(spec).max(FRONT_SETTLE_STEP * scale * critical_time_step(spec))
}

/// The time step the spec's bed settles with, s: [`front_settle_step`] for the advancing
/// front, the spec's own for every other preparation.
pub fn settle_step(spec: &RunSpec) -> f64 {
    match spec.bed.preparation {
        Preparation::Poured { front: true, .. } => front_settle_step(spec),
        _ => time_step(spec),
    }
}
/// E_kin / E_pot that ends the preparation-friction phase when the spec's friction follows.
const PHASE1_REST: f64 = 1e-4;
/// E_kin / E_pot at which the bed counts as at rest.
pub const REST: f64 = 1e-6;
/// Longest simulated time a phase may take, s.
const MAX_PHASE_TIME: f64 = 3.0;
/// Longest simulated time a given packing may take to show it is at rest (`check`), s.
const MAX_CHECK_TIME: f64 = 0.15;
/// Largest grain displacement a `check`ed packing may make while relaxing, as a share of
/// d_min.
pub const CHECK_DISPLACEMENT: f64 = 0.1;

/// Bulk solid fraction (walls and surface included) that a poured bed reaches to its mean
/// top height, as a function of the preparation friction μ_prep (grain–grain):
/// φ_fill = 0.566 + 0.059 exp(−μ_prep / 0.2), 0.625 frictionless, 0.571 at μ 0.5. A first
/// estimate for the grain count; the preparation corrects it (see the module notes).
pub fn fill_fraction(preparation_friction: f64) -> f64 {
    0.566 + 0.059 * (-preparation_friction / 0.2).exp()
}

/// Numbers that describe a settled bed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BedReport {
    pub grains: usize,
    /// "poured", "dense" or "packing".
    pub preparation: String,
    /// Grain–grain friction during settling (dimensionless); null for a given packing.
    pub preparation_friction: Option<f64>,
    /// Interior solid fraction φ (one d_max from the walls, the floor and the surface).
    pub solid_fraction: f64,
    /// Fill height: mean of the highest grain tops in d_max columns over the whole bed, m.
    pub fill_height_m: f64,
    /// Vertical force on the side walls over the grains' weight: the share of the weight the
    /// walls carry by friction (Janssen); the floor carries the rest.
    pub wall_weight_share: f64,
    /// Steps the preparation took (all pours), of the preparation's own step (the front's
    /// settle step for front beds, `bed::front_settle_step`).
    pub settle_steps: u64,
    /// How many times the bed was poured (or placed by the front) to reach its fill height.
    pub pours: u32,
    /// E_kin / E_pot at the end.
    pub ke_over_pe: f64,
    /// Whether the rest criterion was met (else the time cap ended the preparation, or a
    /// checked packing moved).
    pub at_rest: bool,
    /// Largest grain displacement during the preparation of a given packing, m (null for a
    /// poured bed).
    pub max_displacement_m: Option<f64>,
}

/// A settled bed: the whole solver state (contact history included), stepped with the spec's
/// time step whatever it settled with ([`BedBuilder::finish`]), and its report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bed {
    pub world: World,
    pub report: BedReport,
    /// [`bed_key`] of the spec it was built for.
    pub key: String,
}

const BED_MAGIC: &[u8; 8] = b"DSBED\x00\x03\x00";

impl Bed {
    /// Serialises the bed (for the on-disk cache) into any writer, streaming, so a large bed
    /// is never held twice in memory.
    pub fn write_to(&self, mut w: impl std::io::Write) -> Result<(), bincode::Error> {
        w.write_all(BED_MAGIC)?;
        bincode::serialize_into(w, self)
    }

    /// Reads a bed written by [`Bed::write_to`]; `None` if it is not a bed of this solver
    /// version.
    pub fn read_from(mut r: impl std::io::Read) -> Option<Bed> {
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic).ok()?;
        if &magic != BED_MAGIC {
            return None;
        }
        let mut bed: Bed = bincode::deserialize_from(r).ok()?;
        bed.world.restore_scratch();
        Some(bed)
    }
}

/// The cache key of a spec's bed: a hash of everything the settled bed depends on
/// (container, sizes, seed, preparation, material, time step, damping, skin, solver version;
/// a change to the preparation itself must bump [`super::SOLVER_VERSION`], or for the
/// advancing front alone [`super::FRONT_SOLVER_VERSION`]). `packing_digest` is the SHA-256
/// of a given packing's text.
pub fn bed_key(spec: &RunSpec, packing_digest: Option<&str>) -> String {
    bed_key_of_version(spec, packing_digest, solver_version(spec))
}

/// [`bed_key`] for a given solver version.
fn bed_key_of_version(spec: &RunSpec, packing_digest: Option<&str>, solver: &str) -> String {
    let raw = spec.raw();
    let key = serde_json::json!({
        "bed": raw.bed,
        "preparation": spec.bed.preparation,
        "packing_digest": packing_digest,
        "material": raw.material,
        "time_step_factor": raw.solver.time_step_factor,
        "damping": raw.solver.damping,
        "skin": raw.solver.skin,
        "solver": solver,
    });
    sha256_hex(key.to_string().as_bytes())
}

pub use crate::rng::SplitMix64;

/// The five walls of the open box: floor z = 0 and sides at x = ±W/2, y = ±L/2 (m).
pub fn box_walls(width: f64, length: f64) -> Vec<Wall> {
    let (hx, hy) = (0.5 * width, 0.5 * length);
    vec![
        Wall {
            point: Vec3::ZERO,
            normal: Vec3::new(0.0, 0.0, 1.0),
        },
        Wall {
            point: Vec3::new(-hx, 0.0, 0.0),
            normal: Vec3::new(1.0, 0.0, 0.0),
        },
        Wall {
            point: Vec3::new(hx, 0.0, 0.0),
            normal: Vec3::new(-1.0, 0.0, 0.0),
        },
        Wall {
            point: Vec3::new(0.0, -hy, 0.0),
            normal: Vec3::new(0.0, 1.0, 0.0),
        },
        Wall {
            point: Vec3::new(0.0, hy, 0.0),
            normal: Vec3::new(0.0, -1.0, 0.0),
        },
    ]
}

/// First estimate of the number of grains that fill the spec's box to `bed.height` (poured
/// beds; see [`fill_fraction`]).
pub fn grain_count(spec: &RunSpec) -> usize {
    let b = &spec.bed;
    let mu = match &b.preparation {
        Preparation::Poured { friction_pp, .. } => friction_pp.get(),
        Preparation::Packing { .. } => spec.material.friction_pp.get(),
    };
    (fill_fraction(mu) * b.width * b.length * b.height / b.mean_grain_volume()).round() as usize
}

/// `count` grains, diameters uniform in [d_min, d_max], inserted at rest at random positions
/// without overlap inside the box (floor and walls included), from the floor up to the height
/// where their solid fraction is [`INSERT_FRACTION`]; a grain that finds no place in 1000
/// tries raises that height by 5%. Deterministic in `bed.seed`.
pub fn poured_grains(spec: &RunSpec, count: usize) -> Grains {
    let b = &spec.bed;
    let mut rng = SplitMix64::salted(b.seed);
    let radii: Vec<f64> = (0..count)
        .map(|_| 0.5 * (b.d_min + (b.d_max - b.d_min) * rng.next_f64()))
        .collect();
    let volume: f64 = radii
        .iter()
        .map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3))
        .sum();
    let mut top = (volume / (INSERT_FRACTION * b.width * b.length)).max(b.d_max);
    // a grid of cells of side d_max over the box, z slowest so that it can grow upwards
    let cell = b.d_max;
    let (hx, hy) = (0.5 * b.width, 0.5 * b.length);
    let nx = ((b.width / cell).ceil() as usize).max(1);
    let ny = ((b.length / cell).ceil() as usize).max(1);
    let mut cells: Vec<Vec<u32>> = Vec::new();
    let index = |p: Vec3| -> (usize, usize, usize) {
        (
            (((p.x + hx) / cell) as usize).min(nx - 1),
            (((p.y + hy) / cell) as usize).min(ny - 1),
            (p.z / cell).max(0.0) as usize,
        )
    };
    let mut grains = Grains::default();
    for &r in &radii {
        let mut tries = 0;
        let pos = loop {
            tries += 1;
            if tries > 1000 {
                top *= 1.05;
                tries = 1;
            }
            let p = Vec3::new(
                -hx + r + (b.width - 2.0 * r) * rng.next_f64(),
                -hy + r + (b.length - 2.0 * r) * rng.next_f64(),
                r + (top - 2.0 * r).max(0.0) * rng.next_f64(),
            );
            let (ix, iy, iz) = index(p);
            let free = (iz.saturating_sub(1)..=iz + 1).all(|jz| {
                (iy.saturating_sub(1)..=(iy + 1).min(ny - 1)).all(|jy| {
                    (ix.saturating_sub(1)..=(ix + 1).min(nx - 1)).all(|jx| {
                        cells.get((jz * ny + jy) * nx + jx).is_none_or(|list| {
                            list.iter().all(|&g| {
                                let g = g as usize;
                                let reach = r + grains.radius[g];
                                (grains.pos[g] - p).norm2() >= reach * reach
                            })
                        })
                    })
                })
            });
            if free {
                break p;
            }
        };
        let (ix, iy, iz) = index(pos);
        let k = (iz * ny + iy) * nx + ix;
        if cells.len() <= k {
            cells.resize((iz + 1) * nx * ny, Vec::new());
        }
        cells[k].push(grains.len() as u32);
        grains.push(pos, r, spec.material.density);
    }
    grains
}

/// The grains of an advancing-front packing of the spec's box whose mean column top (as
/// [`surface_height`] measures it, columns of d_max) is `fill` (m; see [`super::front`]):
/// placed to `fill` + [`FRONT_MARGIN`] d_max, then cut back to the longest prefix in
/// placement order whose surface is at most `fill`. Sizes uniform in [d_min, d_max];
/// deterministic in `bed.seed`.
pub fn front_grains(spec: &RunSpec, fill: f64) -> Grains {
    let b = &spec.bed;
    let height = fill + FRONT_MARGIN * b.d_max;
    let mut sizes = SplitMix64::salted(b.seed);
    let mut places = SplitMix64::salted(b.seed ^ 0x5EED_F0F0_0000_0001);
    let packing = advancing_front(
        FrontBox {
            lo: [-0.5 * b.width, -0.5 * b.length],
            len: [b.width, b.length],
            periodic: b.lateral == Lateral::Periodic,
            height,
        },
        0.5 * b.d_mean(),
        0.5 * b.d_max,
        move || 0.5 * (b.d_min + (b.d_max - b.d_min) * sizes.next_f64()),
        move || places.next_f64(),
    );
    let kept = prefix_under(&packing.pos, &packing.radius, b.d_max, fill);
    let mut grains = Grains::default();
    for (&p, &r) in packing.pos.iter().zip(&packing.radius).take(kept) {
        grains.push(p, r, spec.material.density);
    }
    grains
}

/// The length of the longest prefix of the grains (centres `pos`, radii `radius`, m) whose
/// mean column top, over columns of side `column` (m) as in [`surface_height`], is at most
/// `fill` (m). One pass: the column tops and their sum grow grain by grain.
fn prefix_under(pos: &[Vec3], radius: &[f64], column: f64, fill: f64) -> usize {
    use std::collections::hash_map::{Entry, HashMap};
    let mut tops: HashMap<(i64, i64), f64> = HashMap::new();
    let mut sum = 0.0;
    let mut kept = 0;
    for (n, (p, r)) in pos.iter().zip(radius).enumerate() {
        let top = p.z + r;
        match tops.entry(column_of(*p, (0.0, 0.0), column)) {
            Entry::Vacant(e) => {
                sum += top;
                e.insert(top);
            }
            Entry::Occupied(mut e) if top > *e.get() => {
                sum += top - e.get();
                e.insert(top);
            }
            Entry::Occupied(_) => {}
        }
        if sum / tops.len() as f64 <= fill {
            kept = n + 1;
        }
    }
    kept
}

/// The surface column of a point: its cell of side `column` (m) on a grid centred on
/// `centre` (m).
fn column_of(p: Vec3, centre: (f64, f64), column: f64) -> (i64, i64) {
    (
        ((p.x - centre.0) / column).floor() as i64,
        ((p.y - centre.1) / column).floor() as i64,
    )
}

/// The grains of a given packing, of the spec's material density.
pub fn packing_grains(spec: &RunSpec, packing: &Packing) -> Grains {
    let mut grains = Grains::default();
    for (&p, &r) in packing.pos.iter().zip(&packing.radius) {
        grains.push(p, r, spec.material.density);
    }
    grains
}

/// Why a given packing cannot be a bed of this spec.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PackingFit {
    #[error("grain {index} (at {x:.6}, {y:.6}, {z:.6} m, radius {radius:.6} m) is outside the spec's box ({width} x {length} m, floor z = 0)")]
    Outside {
        index: usize,
        x: f64,
        y: f64,
        z: f64,
        radius: f64,
        width: f64,
        length: f64,
    },
}

/// Checks that every grain of a packing lies in the spec's box (overlapping a wall by at
/// most 10% of its radius, as settled grains do).
pub fn check_packing(spec: &RunSpec, packing: &Packing) -> Result<(), PackingFit> {
    let (hx, hy) = (0.5 * spec.bed.width, 0.5 * spec.bed.length);
    // with periodic sides any x and y is in the box (wrapped)
    let sides = spec.bed.lateral == Lateral::Walls;
    for (index, (&p, &r)) in packing.pos.iter().zip(&packing.radius).enumerate() {
        let slack = 0.9 * r;
        if (sides && (p.x.abs() > hx - slack || p.y.abs() > hy - slack)) || p.z < slack {
            return Err(PackingFit::Outside {
                index,
                x: p.x,
                y: p.y,
                z: p.z,
                radius: r,
                width: spec.bed.width,
                length: spec.bed.length,
            });
        }
    }
    Ok(())
}

/// Mean height of the tops of the highest grains, m. The plane is cut into square columns of
/// side `column` (m) aligned at (cx, cy); with a `radius`, the columns whose centre lies in
/// the disc of that radius around (cx, cy) count, each whole (every grain whose centre is in
/// the column, also past the disc's edge, so that a column cut by the edge is not biased
/// low); without one, every column that holds a grain. Each column's highest grain top
/// z + R counts once.
pub fn surface_height(
    grains: &Grains,
    centre: (f64, f64),
    radius: Option<f64>,
    column: f64,
) -> f64 {
    use std::collections::BTreeMap;
    let mut tops: BTreeMap<(i64, i64), f64> = BTreeMap::new();
    for k in 0..grains.len() {
        let p = grains.pos[k];
        let key = column_of(p, centre, column);
        if let Some(r) = radius {
            let (mx, my) = ((key.0 as f64 + 0.5) * column, (key.1 as f64 + 0.5) * column);
            if mx * mx + my * my > r * r {
                continue;
            }
        }
        let top = p.z + grains.radius[k];
        let e = tops.entry(key).or_insert(f64::MIN);
        *e = e.max(top);
    }
    if tops.is_empty() {
        return 0.0;
    }
    tops.values().sum::<f64>() / tops.len() as f64
}

/// The fill height of a bed, m: [`surface_height`] over the whole box in columns of d_max.
/// With periodic sides the grains are taken into the box first (they are wrapped only at
/// rebuilds, and a grain just past a seam would count as a column of its own).
fn fill_height(world: &World, spec: &RunSpec) -> f64 {
    match world.period {
        Some(_) => surface_height(&world.grains_in_box(), (0.0, 0.0), None, spec.bed.d_max),
        None => surface_height(&world.grains, (0.0, 0.0), None, spec.bed.d_max),
    }
}

/// Points sampled to measure a solid fraction (statistical error ≈ √(φ(1−φ)/n) ≈ 0.0015).
const SOLID_FRACTION_SAMPLES: usize = 100_000;

/// Solid fraction in the interior box (one d_max from the side walls and the floor, one
/// d_max below the surface): the share of uniformly sampled points (a fixed sequence) that
/// fall inside a grain.
pub fn interior_solid_fraction(grains: &Grains, spec: &RunSpec, surface_z: f64) -> f64 {
    let b = &spec.bed;
    let lo = Vec3::new(-0.5 * b.width + b.d_max, -0.5 * b.length + b.d_max, b.d_max);
    let hi = Vec3::new(
        0.5 * b.width - b.d_max,
        0.5 * b.length - b.d_max,
        surface_z - b.d_max,
    );
    if hi.z <= lo.z || grains.is_empty() {
        return 0.0;
    }
    let cell = b.d_max;
    let dims = [
        ((hi.x - lo.x) / cell) as usize + 3,
        ((hi.y - lo.y) / cell) as usize + 3,
        ((hi.z - lo.z) / cell) as usize + 3,
    ];
    let cell_of = |p: Vec3| -> Option<usize> {
        let c = [
            ((p.x - lo.x) / cell + 1.0).floor(),
            ((p.y - lo.y) / cell + 1.0).floor(),
            ((p.z - lo.z) / cell + 1.0).floor(),
        ];
        if c.iter().zip(dims).any(|(&v, n)| v < 0.0 || v >= n as f64) {
            return None;
        }
        Some((c[2] as usize * dims[1] + c[1] as usize) * dims[0] + c[0] as usize)
    };
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
    for k in 0..grains.len() {
        if let Some(c) = cell_of(grains.pos[k]) {
            cells[c].push(k as u32);
        }
    }
    let mut rng = SplitMix64::salted(0x50F7);
    let mut inside = 0usize;
    let size = hi - lo;
    for _ in 0..SOLID_FRACTION_SAMPLES {
        let p = Vec3::new(
            lo.x + size.x * rng.next_f64(),
            lo.y + size.y * rng.next_f64(),
            lo.z + size.z * rng.next_f64(),
        );
        let hit = (-1..=1).any(|dz: i64| {
            (-1..=1).any(|dy: i64| {
                (-1..=1).any(|dx: i64| {
                    let q = p + Vec3::new(dx as f64, dy as f64, dz as f64) * cell;
                    cell_of(q).is_some_and(|c| {
                        cells[c].iter().any(|&g| {
                            let g = g as usize;
                            (grains.pos[g] - p).norm2() < grains.radius[g] * grains.radius[g]
                        })
                    })
                })
            })
        });
        inside += hit as usize;
    }
    inside as f64 / SOLID_FRACTION_SAMPLES as f64
}

/// Where a bed preparation is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Settling with the preparation friction (the spec's own for a plain poured bed).
    Preparation,
    /// Settling with the spec's friction after a preparation with another one.
    Final,
    Done,
}

/// What a preparation starts from.
#[derive(Clone, Debug)]
enum Source {
    /// Poured (or placed by the front): the grain count, the fill height the front is cut to
    /// (m; `None` for a pour), the pours so far and the preparation friction.
    Poured {
        count: usize,
        front_height: Option<f64>,
        pours: u32,
        friction_pp: Friction,
        friction_pw: Friction,
    },
    /// A given packing: the grains' starting positions by id, and what to do with them.
    Packing { start: Vec<Vec3>, mode: PackingMode },
}

/// An incremental bed preparation, so the caller can report progress between chunks.
pub struct BedBuilder {
    world: World,
    /// The spec's laws (those of the penetration).
    laws: Laws,
    source: Source,
    phase: Phase,
    phase_steps: u64,
    max_phase_steps: u64,
    /// Steps of the pours before this one.
    earlier_steps: u64,
    ke_over_pe: f64,
    at_rest: bool,
    max_displacement: Option<f64>,
    key: String,
    spec: RunSpec,
}

/// Takes the share `share` (0–1) of each horizontal slab's mass-weighted mean vertical
/// velocity out of its grains' vertical velocities (slabs of `slab` m from z = 0). The
/// collective vertical motion of the bed (its bounce on the floor) decays; velocities
/// relative to the slab's mean, and horizontal ones, are left alone. In grain order, so the
/// same at any thread count.
pub fn damp_slab_bounce(grains: &mut Grains, slab: f64, share: f64) {
    // at most one slab per grain above the others (a grain flung far up, or a non-finite z,
    // shares the top slab instead of growing the table)
    let count = grains.len();
    let layer = |z: f64| ((z / slab).max(0.0) as usize).min(count);
    let top = grains.pos.iter().map(|p| layer(p.z)).max().unwrap_or(0);
    // (Σ m v_z, Σ m) per slab
    let mut sums = vec![(0.0, 0.0); top + 1];
    for k in 0..grains.len() {
        let s = &mut sums[layer(grains.pos[k].z)];
        s.0 += grains.mass[k] * grains.vel[k].z;
        s.1 += grains.mass[k];
    }
    for k in 0..grains.len() {
        let (momentum, mass) = sums[layer(grains.pos[k].z)];
        grains.vel[k].z -= share * momentum / mass;
    }
}

/// How far each grain of `world` is from its position in `then` (indexed by grain id, as
/// [`BedBuilder::positions_by_id`] gives them), m, in grain order; across periodic seams by
/// the nearest image. `then` must hold a position for every id.
fn displacements_by_id<'a>(world: &'a World, then: &'a [Vec3]) -> impl Iterator<Item = f64> + 'a {
    let g = &world.grains;
    (0..g.len()).map(move |k| {
        let (now, before) = (g.pos[k], then[g.id[k] as usize]);
        world
            .period
            .map_or(now - before, |p| p.separation(now, before))
            .norm()
    })
}

/// The spec's laws with another grain–grain and grain–wall friction.
fn with_friction(laws: Laws, pp: Friction, pw: Friction) -> Laws {
    Laws {
        grain: laws.grain.with_friction(pp.get()),
        wall: laws.wall.with_friction(pw.get()),
        intruder: laws.intruder,
    }
}

/// The walls and the period of the spec's container: the open box, or with periodic sides
/// the floor alone and x, y wrapping over [−W/2, W/2) × [−L/2, L/2).
pub fn container(spec: &RunSpec) -> (Vec<Wall>, Option<Period>) {
    let b = &spec.bed;
    match b.lateral {
        Lateral::Walls => (box_walls(b.width, b.length), None),
        Lateral::Periodic => (
            box_walls(b.width, b.length)[..1].to_vec(),
            Some(Period {
                lo: [-0.5 * b.width, -0.5 * b.length],
                len: [b.width, b.length],
            }),
        ),
    }
}

/// The spec's container holding `grains`, stepped with `dt` (s).
fn new_world(spec: &RunSpec, grains: Grains, laws: Laws, dt: f64) -> World {
    let (walls, period) = container(spec);
    World::with_period(
        grains,
        walls,
        period,
        Vec3::new(0.0, 0.0, -GRAVITY),
        dt,
        laws,
        spec.solver.skin,
    )
}

impl BedBuilder {
    /// A poured (or dense) bed of the spec. For a spec with `bed.packing`, use
    /// [`BedBuilder::from_packing`]; here such a spec is poured with its own friction.
    pub fn new(spec: &RunSpec) -> Self {
        let (friction_pp, friction_pw, front) = match &spec.bed.preparation {
            Preparation::Poured {
                friction_pp,
                friction_pw,
                front,
            } => (*friction_pp, *friction_pw, *front),
            Preparation::Packing { .. } => {
                (spec.material.friction_pp, spec.material.friction_pw, false)
            }
        };
        let laws = laws(spec);
        let front_height = front.then_some(spec.bed.height);
        let grains = match front_height {
            Some(h) => front_grains(spec, h),
            None => poured_grains(spec, grain_count(spec)),
        };
        let count = grains.len();
        let world = new_world(
            spec,
            grains,
            with_friction(laws, friction_pp, friction_pw),
            settle_step(spec),
        );
        Self::start(
            spec,
            world,
            Source::Poured {
                count,
                front_height,
                pours: 1,
                friction_pp,
                friction_pw,
            },
            bed_key(spec, None),
            MAX_PHASE_TIME,
        )
    }

    /// A bed from a given packing (already checked with [`check_packing`]), settled or
    /// checked under the spec's laws; `digest` is the SHA-256 of the packing's text.
    pub fn from_packing(spec: &RunSpec, packing: &Packing, digest: &str) -> Self {
        let mode = match &spec.bed.preparation {
            Preparation::Packing { mode, .. } => *mode,
            Preparation::Poured { .. } => PackingMode::Settle,
        };
        let world = new_world(
            spec,
            packing_grains(spec, packing),
            laws(spec),
            time_step(spec),
        );
        let cap = match mode {
            PackingMode::Settle => MAX_PHASE_TIME,
            PackingMode::Check => MAX_CHECK_TIME,
        };
        Self::start(
            spec,
            world,
            Source::Packing {
                start: packing.pos.clone(),
                mode,
            },
            bed_key(spec, Some(digest)),
            cap,
        )
    }

    fn start(spec: &RunSpec, world: World, source: Source, key: String, cap: f64) -> Self {
        BedBuilder {
            max_phase_steps: (cap / world.dt).ceil() as u64,
            world,
            laws: laws(spec),
            source,
            phase: Phase::Preparation,
            phase_steps: 0,
            earlier_steps: 0,
            ke_over_pe: f64::INFINITY,
            at_rest: false,
            max_displacement: None,
            key,
            spec: spec.clone(),
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Steps taken so far (all pours).
    pub fn steps(&self) -> u64 {
        self.earlier_steps + self.world.steps
    }

    /// E_kin / E_pot at the last check.
    pub fn ke_over_pe(&self) -> f64 {
        self.ke_over_pe
    }

    /// For each n of `ns`, the share of the kinetic energy held by the n most energetic
    /// grains of the bed as it is now (`Grains::kinetic_energy_shares`): after a check that
    /// poured again, the new bed's, where [`BedBuilder::ke_over_pe`] is still the old one's.
    pub fn kinetic_energy_shares(&self, ns: &[usize]) -> Vec<f64> {
        self.world.grains.kinetic_energy_shares(ns)
    }

    /// The share of the bed's kinetic energy in its centre of mass's motion
    /// (`Grains::centre_of_mass_share`).
    pub fn centre_of_mass_share(&self) -> f64 {
        self.world.grains.centre_of_mass_share()
    }

    /// The grains' positions indexed by grain id (a rebuild re-sorts the grains), m: the
    /// reference for [`BedBuilder::moved_shares`].
    pub fn positions_by_id(&self) -> Vec<Vec3> {
        let g = &self.world.grains;
        let mut pos = vec![Vec3::ZERO; g.len()];
        for k in 0..g.len() {
            pos[g.id[k] as usize] = g.pos[k];
        }
        pos
    }

    /// For each distance of `thresholds` (m), the share of the grains that moved farther than
    /// it since `then` ([`BedBuilder::positions_by_id`] at an earlier check), across periodic
    /// seams by the nearest image: how much of the bed is still moving in the settle. `None`
    /// when `then` holds another number of grains (the bed was poured or placed again since;
    /// a caller that may see a re-pour of the same count also compares [`BedBuilder::pours`]).
    pub fn moved_shares(&self, then: &[Vec3], thresholds: &[f64]) -> Option<Vec<f64>> {
        let g = &self.world.grains;
        if then.len() != g.len() {
            return None;
        }
        let moved: Vec<f64> = displacements_by_id(&self.world, then).collect();
        let n = g.len().max(1) as f64;
        Some(
            thresholds
                .iter()
                .map(|&t| moved.iter().filter(|&&m| m > t).count() as f64 / n)
                .collect(),
        )
    }

    /// Neighbour-list rebuilds of the current pour's world so far.
    pub fn rebuilds(&self) -> u64 {
        self.world.rebuilds
    }

    /// How many times the bed has been poured (or placed by the front) so far.
    pub fn pours(&self) -> u32 {
        match &self.source {
            Source::Poured { pours, .. } => *pours,
            Source::Packing { .. } => 1,
        }
    }

    pub fn grains(&self) -> usize {
        self.world.grains.len()
    }

    /// Whether the bed was placed by the advancing front (and so settles as one).
    fn placed_by_front(&self) -> bool {
        matches!(
            self.source,
            Source::Poured {
                front_height: Some(_),
                ..
            }
        )
    }

    /// Whether the next check interval damps the bounce: the first
    /// [`bounce_damping_steps`] of each placement by the advancing front.
    fn damps_bounce(&self) -> bool {
        self.placed_by_front() && self.world.steps < bounce_damping_steps(self.world.dt)
    }

    /// Steps between two rest checks of this preparation.
    fn check_every(&self) -> u64 {
        if self.placed_by_front() {
            FRONT_CHECK_EVERY
        } else {
            CHECK_EVERY
        }
    }

    /// Whether the preparation friction differs from the spec's (two phases).
    fn two_phase(&self) -> bool {
        match &self.source {
            Source::Poured {
                friction_pp,
                friction_pw,
                ..
            } => {
                friction_pp.get() != self.laws.grain.friction
                    || friction_pw.get() != self.laws.wall.friction
            }
            Source::Packing { .. } => false,
        }
    }

    /// Runs one check interval (1,000 steps, 100 for the advancing front) and moves to the
    /// next phase when due.
    pub fn advance(&mut self) -> Phase {
        if self.phase == Phase::Done {
            return Phase::Done;
        }
        let damping = self.damps_bounce();
        let steps = self.check_every();
        if damping {
            let share =
                1.0 - (-(BOUNCE_DAMPING_EVERY as f64) * self.world.dt / BOUNCE_DAMPING_TIME).exp();
            for _ in 0..steps / BOUNCE_DAMPING_EVERY {
                self.world.run(BOUNCE_DAMPING_EVERY);
                damp_slab_bounce(&mut self.world.grains, self.spec.bed.d_max, share);
            }
        } else {
            self.world.run(steps);
        }
        self.phase_steps += steps;
        let pe = self.world.grains.potential_energy(GRAVITY);
        let ke = self.world.grains.kinetic_energy();
        self.ke_over_pe = if pe > 0.0 { ke / pe } else { 0.0 };
        let timed_out = self.phase_steps >= self.max_phase_steps;
        // a damped bed is never taken for one at rest
        let rest = self.ke_over_pe < REST && !damping;
        match self.phase {
            // with another preparation friction, the spec's takes over once the pour is
            // nearly still (a two-phase bed never meets `rest` before this)
            Phase::Preparation
                if self.two_phase()
                    && ((self.ke_over_pe < PHASE1_REST && !damping) || timed_out) =>
            {
                self.world.set_laws(self.laws);
                self.phase = Phase::Final;
                self.phase_steps = 0;
            }
            Phase::Preparation if self.two_phase() => {}
            Phase::Preparation | Phase::Final if rest || timed_out => self.end_settling(rest),
            _ => {}
        }
        self.phase
    }

    /// The bed came to rest (or ran out of time): pour again if the fill height is missed,
    /// else done.
    fn end_settling(&mut self, rest: bool) {
        let spec = &self.spec;
        match &mut self.source {
            Source::Poured {
                count,
                front_height,
                pours,
                friction_pp,
                friction_pw,
            } => {
                let top = fill_height(&self.world, spec);
                let h = spec.bed.height;
                if *pours == 1 && rest && (top - h).abs() > FILL_TOLERANCE * h && top > 0.0 {
                    // again with the count (or the front's height) scaled by h / top
                    *pours += 1;
                    self.earlier_steps += self.world.steps;
                    let grains = match front_height {
                        Some(placed) => {
                            *placed *= h / top;
                            front_grains(spec, *placed)
                        }
                        None => {
                            *count = ((*count as f64) * h / top).round().max(1.0) as usize;
                            poured_grains(spec, *count)
                        }
                    };
                    *count = grains.len();
                    self.world = new_world(
                        spec,
                        grains,
                        with_friction(self.laws, *friction_pp, *friction_pw),
                        settle_step(spec),
                    );
                    self.phase = Phase::Preparation;
                    self.phase_steps = 0;
                    return;
                }
                self.at_rest = rest;
            }
            Source::Packing { start, mode } => {
                let moved = displacements_by_id(&self.world, start).fold(0.0, f64::max);
                self.max_displacement = Some(moved);
                self.at_rest = match mode {
                    PackingMode::Settle => rest,
                    PackingMode::Check => rest && moved <= CHECK_DISPLACEMENT * spec.bed.d_min,
                };
            }
        }
        self.phase = Phase::Done;
    }

    /// Runs to the end.
    pub fn build(mut self) -> Bed {
        while self.advance() != Phase::Done {}
        self.finish()
    }

    /// The settled bed (call when [`BedBuilder::advance`] returned [`Phase::Done`]), handed
    /// over with the spec's time step (a front bed settles with a longer one).
    pub fn finish(mut self) -> Bed {
        self.world.set_time_step(time_step(&self.spec));
        let top = fill_height(&self.world, &self.spec);
        let in_box = self.world.period.map(|_| self.world.grains_in_box());
        let g = in_box.as_ref().unwrap_or(&self.world.grains);
        let weight: f64 = g.mass.iter().sum::<f64>() * GRAVITY;
        let side: f64 = (1..self.world.walls.len())
            .map(|k| -self.world.wall_force(k).z)
            .sum();
        let (preparation, preparation_friction, pours) = match &self.source {
            Source::Poured {
                pours, friction_pp, ..
            } => (
                self.spec.raw().bed.preparation.clone(),
                Some(friction_pp.get()),
                *pours,
            ),
            Source::Packing { .. } => ("packing".to_string(), None, 1),
        };
        let report = BedReport {
            grains: g.len(),
            preparation,
            preparation_friction,
            solid_fraction: interior_solid_fraction(g, &self.spec, top),
            fill_height_m: top,
            wall_weight_share: if weight > 0.0 { side / weight } else { 0.0 },
            settle_steps: self.earlier_steps + self.world.steps,
            pours,
            ke_over_pe: self.ke_over_pe,
            at_rest: self.at_rest,
            max_displacement_m: self.max_displacement,
        };
        Bed {
            world: self.world,
            report,
            key: self.key,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grain_count_follows_the_preparation() {
        let bench = "[bed]\nwidth = 0.08\nlength = 0.08\nheight = 0.06\n[intruder]\nradius = 0.01\nheight = 0.025\n";
        let poured = grain_count(&RunSpec::from_toml(bench).unwrap());
        let dense = grain_count(
            &RunSpec::from_toml(
                &bench.replace("[intruder]", "preparation = \"dense\"\n[intruder]"),
            )
            .unwrap(),
        );
        // the LIGGGHTS bench bed: 11,285 grains poured to a 60 mm surface
        assert!((10_800..11_800).contains(&poured), "{poured}");
        let ratio = dense as f64 / poured as f64;
        assert!(
            (ratio - fill_fraction(0.0) / fill_fraction(0.5)).abs() < 1e-3,
            "{ratio}"
        );
    }

    /// Random insertion: no two grains overlap, none crosses a wall or the floor, and the
    /// grains fill the box to the height of solid fraction 0.32.
    #[test]
    fn poured_grains_are_inserted_without_overlap() {
        let spec = crate::dem::testbed::small_spec();
        let n = grain_count(&spec);
        let g = poured_grains(&spec, n);
        assert_eq!(g.len(), n);
        let (hx, hy) = (0.5 * spec.bed.width, 0.5 * spec.bed.length);
        let mut top: f64 = 0.0;
        for a in 0..n {
            let (p, r) = (g.pos[a], g.radius[a]);
            assert!(
                p.x.abs() <= hx - r && p.y.abs() <= hy - r && p.z >= r,
                "grain {a} at {p:?}"
            );
            assert!((0.5 * spec.bed.d_min..=0.5 * spec.bed.d_max).contains(&r));
            top = top.max(p.z + r);
            for b in 0..a {
                let reach = r + g.radius[b];
                assert!((g.pos[b] - p).norm2() >= reach * reach, "{a} overlaps {b}");
            }
        }
        // 0.32 where the insertion found room at once; random insertion near that fraction
        // slows down, and the region then grows (measured 0.25 over the whole column here)
        let phi = g.volume() / (spec.bed.width * spec.bed.length * top);
        assert!((0.22..=0.33).contains(&phi), "inserted at phi {phi}");
    }

    /// A settled bed is at rest and dense, and the container holds exactly its weight.
    #[test]
    fn settled_bed_is_at_rest_dense_and_in_force_balance() {
        let bed = crate::dem::testbed::small_bed();
        let w = &bed.world;
        assert!(bed.report.at_rest, "{:?}", bed.report);
        let ke = w.grains.kinetic_energy();
        let pe = w.grains.potential_energy(GRAVITY);
        assert!(ke < REST * pe, "KE/PE = {}", ke / pe);
        assert!(
            (0.55..0.63).contains(&bed.report.solid_fraction),
            "{:?}",
            bed.report
        );
        let weight: f64 = w.grains.mass.iter().sum::<f64>() * GRAVITY;
        // floor plus the side walls' friction: the weight, to the residual elastic ringing of
        // a bed at rest (measured 0.15% here)
        let support: f64 = (0..5).map(|k| -w.wall_force(k).z).sum();
        assert!(
            (support - weight).abs() < 5e-3 * weight,
            "{support} vs {weight}"
        );
        let floor = -w.wall_force(0).z;
        let share = bed.report.wall_weight_share;
        assert!(
            ((1.0 - floor / weight) - share).abs() < 5e-3,
            "{share} vs floor {floor} of {weight}"
        );
        // the fill height is the requested one (a second pour corrects the first estimate)
        let h = crate::dem::testbed::small_spec().bed.height;
        assert!(
            (bed.report.fill_height_m - h).abs() < 1.5 * FILL_TOLERANCE * h,
            "{:?}",
            bed.report
        );
    }

    /// The preparation sets the density: frictionless settling (dense) packs closer than a
    /// pour with the spec's friction, a preparation friction in between lands in between, and
    /// each bed is at rest under the spec's friction at the end.
    #[test]
    fn the_preparation_sets_the_solid_fraction() {
        let base = "[bed]\nwidth = 0.03\nlength = 0.03\nheight = 0.02\nseed = 5\n{}\n\
                    [intruder]\nradius = 0.0045\nheight = 0.008\n";
        let build = |extra: &str| {
            let spec = RunSpec::from_toml(&base.replace("{}", extra)).unwrap();
            let bed = BedBuilder::new(&spec).build();
            assert!(bed.report.at_rest, "{extra}: {:?}", bed.report);
            assert_eq!(bed.world.laws.grain.friction, 0.5, "{extra}");
            let h = spec.bed.height;
            assert!(
                (bed.report.fill_height_m - h).abs() < 1.5 * FILL_TOLERANCE * h,
                "{extra}: {:?}",
                bed.report
            );
            bed.report
        };
        let poured = build("");
        let dense = build("preparation = \"dense\"");
        let between = build("preparation_friction = 0.1");
        assert_eq!(dense.preparation, "dense");
        assert_eq!(between.preparation_friction, Some(0.1));
        let (p, b, d) = (
            poured.solid_fraction,
            between.solid_fraction,
            dense.solid_fraction,
        );
        assert!(d > p + 0.025, "dense {d} vs poured {p}");
        assert!(p < b && b < d, "poured {p} < mu 0.1 {b} < dense {d}");
        assert!(dense.grains > poured.grains);
        // friction in the pour lets the walls carry more of the weight (Janssen)
        assert!(
            poured.wall_weight_share > dense.wall_weight_share,
            "{} vs {}",
            poured.wall_weight_share,
            dense.wall_weight_share
        );
    }

    /// A settled bed stays settled: left alone for 20,000 more steps after a trip through
    /// bytes (the bed cache), it does the same to the bit as the bed that never left memory,
    /// gains no energy, and barely moves: a grain or two at the poured surface creep by half
    /// a skin (2 rebuilds measured); the kinetic energy left (8e-7 of E_pot) is mostly grains
    /// spinning about their contact normals, which Hertz–Mindlin does not resist.
    #[test]
    fn a_settled_bed_stays_at_rest() {
        let bed = crate::dem::testbed::small_bed();
        let mut bytes = Vec::new();
        bed.write_to(&mut bytes).unwrap();
        let mut w = Bed::read_from(&mut bytes.as_slice()).unwrap().world;
        let mut original = bed.world.clone();
        let pe = w.grains.potential_energy(GRAVITY);
        let ke0 = w.grains.kinetic_energy();
        let rebuilds = w.rebuilds;
        w.run(20_000);
        original.run(20_000);
        assert_eq!(w.grains, original.grains, "the cache changed the bed");
        let ke = w.grains.kinetic_energy();
        assert!(ke < REST * pe, "KE/PE = {} after 20,000 steps", ke / pe);
        assert!(ke <= 1.01 * ke0, "KE grew from {ke0} to {ke} J");
        assert!(
            w.rebuilds - rebuilds <= 3,
            "{} rebuilds",
            w.rebuilds - rebuilds
        );
    }

    /// Janssen: side walls with friction carry part of the weight, a share that grows with
    /// the bed's height over its width. With the wall friction μ_w fully mobilised, the
    /// stress ratio K = σ_h / σ_v, and the section's area A and perimeter P, the floor
    /// carries
    ///
    /// ```text
    ///   S(H) = (A / (P c H)) (1 − exp(−P c H / A)),   c = μ_w K
    /// ```
    ///
    /// of the weight of a bed of height H: the least the floor can carry while the walls'
    /// friction holds (K ≤ 1 outside passive failure). A poured bed mobilises its wall friction
    /// only in part: measured here, a tall bed (H = 1.7 W) puts 11% of its weight on the walls
    /// (an effective c = 0.036, a seventh of μ_w K₀ with Jaky's K₀ = 1 − sin 30°), a squat one
    /// (H = W/3) none (−0.3%, the elastic residue of settling), where full mobilisation with
    /// K₀ would give 52% and 15%. So: each floor share lies between Janssen's bound at K = 1
    /// and the whole weight, and the walls carry more of a taller bed.
    #[test]
    fn the_floor_carries_the_janssen_share_of_the_weight() {
        let floor_share = |w: f64, h: f64| {
            let spec = RunSpec::from_toml(&format!(
                "[bed]\nwidth = {w}\nlength = {w}\nheight = {h}\nseed = 4\n\
                 [intruder]\nradius = 0.0045\nheight = 0.008\n"
            ))
            .unwrap();
            let bed = BedBuilder::new(&spec).build();
            assert!(bed.report.at_rest, "{:?}", bed.report);
            let weight: f64 = bed.world.grains.mass.iter().sum::<f64>() * GRAVITY;
            // the floor's support = −(the grains' push on it)
            (
                -bed.world.wall_force(0).z / weight,
                bed.report.fill_height_m,
            )
        };
        let janssen = |w: f64, h: f64, c: f64| {
            let x = 4.0 * c * h / w; // P/A = 4/W for a square
            (1.0 - (-x).exp()) / x
        };
        let mu_w = 0.5;
        let (tall_w, squat_w) = (0.026, 0.052);
        let (tall, tall_h) = floor_share(tall_w, 0.044);
        let (squat, squat_h) = floor_share(squat_w, 0.017);
        for (name, share, w, h) in [
            ("tall", tall, tall_w, tall_h),
            ("squat", squat, squat_w, squat_h),
        ] {
            let bound = janssen(w, h, mu_w * 1.0);
            eprintln!("Janssen: {name} bed floor share {share:.4}, bound at K = 1: {bound:.4}");
            assert!(
                share >= bound && share <= 1.005,
                "{name} bed: floor carries {share} of the weight, Janssen's bound {bound}"
            );
        }
        assert!(
            1.0 - tall > 0.03,
            "the tall bed's walls carry {}",
            1.0 - tall
        );
        assert!(squat > tall, "tall {tall}, squat {squat}");
    }

    /// The surface counts whole columns: a column whose centre is inside the disc counts with
    /// all its grains (also the highest one, past the disc's edge); a column whose centre is
    /// outside does not count, even with grains inside the disc.
    #[test]
    fn the_surface_counts_whole_columns() {
        let mut g = Grains::default();
        let c = 0.004; // column side
                       // column (0, 0), centre (2, 2) mm, inside a 5 mm disc: a low grain inside the disc
                       // and the column's highest grain past the disc's edge
        g.push(Vec3::new(0.001, 0.001, 0.010), 0.001, 1500.0);
        g.push(Vec3::new(0.0039, 0.0039, 0.020), 0.001, 1500.0);
        // column (-1, 0), centre (−2, 2) mm: inside too
        g.push(Vec3::new(-0.001, 0.001, 0.012), 0.001, 1500.0);
        // column (1, 0), centre (6, 2) mm, outside the disc, with a grain inside it
        g.push(Vec3::new(0.0042, 0.0005, 0.050), 0.001, 1500.0);
        let z = surface_height(&g, (0.0, 0.0), Some(0.005), c);
        assert!((z - 0.5 * (0.021 + 0.013)).abs() < 1e-12, "{z}");
        // no disc: every column with a grain
        let all = surface_height(&g, (0.0, 0.0), None, c);
        assert!((all - (0.021 + 0.013 + 0.051) / 3.0).abs() < 1e-12, "{all}");
    }

    #[test]
    fn bed_round_trips_through_bytes() {
        let bed = crate::dem::testbed::small_bed();
        let mut bytes = Vec::new();
        bed.write_to(&mut bytes).unwrap();
        let back = Bed::read_from(bytes.as_slice()).unwrap();
        assert_eq!(back.world.grains, bed.world.grains);
        assert!(Bed::read_from(b"junk".as_slice()).is_none());
    }

    /// The advancing front, cut back to the fill height, settles there at the first
    /// placement (within the 2% that would make it place again), comes to rest, and reaches
    /// a poured bed's density (between walls and with periodic sides).
    #[test]
    fn front_placed_beds_settle_at_the_fill_height() {
        for lateral in ["walls", "periodic"] {
            let spec = crate::dem::testbed::small_spec()
                .with_raw(|r| {
                    r.bed.preparation = "front".into();
                    r.bed.lateral = lateral.into();
                })
                .unwrap();
            let bed = BedBuilder::new(&spec).build();
            let r = &bed.report;
            assert!(r.at_rest && r.preparation == "front", "{r:?}");
            // the placement cut back to the fill height settles there: placed once
            assert_eq!(r.pours, 1, "{lateral}: {r:?}");
            assert!(
                (r.fill_height_m - 0.020).abs() < FILL_TOLERANCE * 0.020,
                "{lateral}: fill height {} m",
                r.fill_height_m
            );
            assert!(
                (0.57..0.63).contains(&r.solid_fraction),
                "{lateral}: phi {}",
                r.solid_fraction
            );
            // settled with 3 Δt, handed over with the spec's Δt
            let ratio = front_settle_step(&spec) / time_step(&spec);
            assert!((ratio - 3.0).abs() < 1e-12, "{ratio}");
            assert_eq!(bed.world.dt, time_step(&spec));
        }
    }

    /// The front's settle step is 0.6 Rayleigh times at 60 mm of Table 1's material (and in
    /// shallower beds), shorter as (H E^-1 ρ)^(1/6) grows, never below the spec's own step;
    /// the bounce damping's window is the same 30 ms at either step, in whole checks.
    #[test]
    fn the_front_settle_step_shortens_in_deep_and_soft_beds() {
        let spec = |height: f64, youngs_modulus: f64| {
            RunSpec::from_toml(&format!(
                "[bed]\nwidth = 0.08\nlength = 0.08\nheight = {height}\npreparation = \"front\"\n\
                 [material]\nyoungs_modulus = {youngs_modulus}\n\
                 [intruder]\nradius = 0.01\nheight = 0.025\n"
            ))
            .unwrap()
        };
        let in_rayleigh_times = |s: &RunSpec| front_settle_step(s) / critical_time_step(s);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(in_rayleigh_times(&spec(0.060, 48.8e6)), 0.6));
        assert!(close(in_rayleigh_times(&spec(0.040, 48.8e6)), 0.6));
        // the paper's 200 mm bed
        let deep = in_rayleigh_times(&spec(0.200, 48.8e6));
        assert!(close(deep, 0.6 * 0.3f64.powf(1.0 / 6.0)), "{deep}");
        // 64 times softer: (1/64)^(1/6) = 1/2
        assert!(close(in_rayleigh_times(&spec(0.060, 48.8e6 / 64.0)), 0.3));
        // so soft that the spec's own 0.2 Rayleigh times is longer
        let soft = spec(0.060, 48.8e3);
        assert_eq!(front_settle_step(&soft), time_step(&soft));
        let bench = spec(0.060, 48.8e6);
        assert_eq!(bounce_damping_steps(time_step(&bench)), 4000);
        assert_eq!(bounce_damping_steps(front_settle_step(&bench)), 1400);
    }

    /// The bounce damping takes each slab's mean vertical velocity out (share 1) or a part
    /// of it, and leaves the velocities relative to the mean and the horizontal ones alone.
    #[test]
    fn the_bounce_damping_takes_out_each_slabs_mean_vertical_velocity() {
        let mut g = Grains::default();
        // two grains in the slab [0, 1) m, one in [1, 2), one in [3, 4) (and no grain in [2, 3))
        for (z, vz) in [(0.2, 1.0), (0.7, 3.0), (1.5, -2.0), (3.1, 0.5)] {
            g.push(Vec3::new(0.0, 0.0, z), 0.01, 1500.0);
            let last = g.len() - 1;
            g.vel[last] = Vec3::new(0.3, -0.1, vz);
        }
        let mut half = g.clone();
        damp_slab_bounce(&mut g, 1.0, 1.0);
        let vz: Vec<f64> = g.vel.iter().map(|v| v.z).collect();
        // equal masses: the first slab's mean is 2, the others' their one grain's
        assert_eq!(vz, vec![-1.0, 1.0, 0.0, 0.0]);
        assert!(g.vel.iter().all(|v| v.x == 0.3 && v.y == -0.1));
        damp_slab_bounce(&mut half, 1.0, 0.5);
        let vz: Vec<f64> = half.vel.iter().map(|v| v.z).collect();
        assert_eq!(vz, vec![0.0, 2.0, -1.0, 0.25]);
    }

    /// A front builder (with the preparation friction `friction`, if any) whose world is
    /// replaced by the small settled bed at step 0: a bed at rest from the first check on. At
    /// the settled bed's own fill height, so that it is not placed again.
    fn front_builder_on_a_bed_at_rest(friction: Option<f64>) -> BedBuilder {
        let settled = crate::dem::testbed::small_bed();
        let spec = crate::dem::testbed::small_spec()
            .with_raw(|r| {
                r.bed.preparation = "front".into();
                r.bed.preparation_friction = friction;
                r.bed.height = settled.report.fill_height_m;
            })
            .unwrap();
        let mut b = BedBuilder::new(&spec);
        b.world = settled.world.clone();
        b.world.steps = 0;
        // as a front bed settles: with the front's step (1,400 damped steps)
        b.world.set_time_step(front_settle_step(&spec));
        b
    }

    /// A front bed is not taken for one at rest while its bounce is damped: the rest
    /// criterion counts from the first check after the damping, with the spec's laws alone.
    /// A front builder given a bed already at rest goes on to the first undamped check.
    #[test]
    fn a_front_bed_is_at_rest_only_after_its_bounce_damping() {
        let mut b = front_builder_on_a_bed_at_rest(None);
        let mut checks = Vec::new();
        let last = loop {
            let phase = b.advance();
            checks.push((b.world.steps, b.ke_over_pe()));
            if phase == Phase::Done {
                break b.world.steps;
            }
        };
        // at rest at every check, damped or not
        assert!(checks.iter().all(|&(_, r)| r < REST), "{checks:?}");
        let damped = bounce_damping_steps(b.world.dt);
        assert_eq!(last, damped + FRONT_CHECK_EVERY, "{checks:?}");
        assert!(b.finish().report.at_rest);
    }

    /// With a preparation friction, the spec's friction does not take over while the bounce
    /// is damped either: a front builder given a bed already far below the first phase's
    /// criterion keeps the preparation friction through the damping.
    #[test]
    fn the_preparation_friction_lasts_through_the_bounce_damping() {
        let mut b = front_builder_on_a_bed_at_rest(Some(0.1));
        assert!(b.two_phase());
        while b.world.steps < bounce_damping_steps(b.world.dt) {
            assert_eq!(b.advance(), Phase::Preparation);
            assert!(b.ke_over_pe() < PHASE1_REST, "{}", b.ke_over_pe());
        }
        assert_eq!(b.advance(), Phase::Final, "the first undamped check");
    }

    /// `moved_shares` follows each grain by its id through the rebuilds that re-sort the
    /// grains: in the settle of a front bed hardly a grain moves by d_min, far less than
    /// the distance between the grains that a re-sort swaps, which a comparison by index
    /// would count as moves.
    #[test]
    fn moved_shares_follow_grains_by_id_through_re_sorting() {
        let spec = crate::dem::testbed::small_spec()
            .with_raw(|r| r.bed.preparation = "front".into())
            .unwrap();
        let mut b = BedBuilder::new(&spec);
        let then = b.positions_by_id();
        let by_index = b.world.grains.pos.clone();
        let listed = b.world.rebuilds;
        while b.world.rebuilds == listed && b.advance() != Phase::Done {}
        assert!(b.world.rebuilds > listed, "no re-sort to follow");
        let far = spec.bed.d_min;
        let moved = b.moved_shares(&then, &[0.0, far, 1.0]).unwrap();
        let g = &b.world.grains;
        let naive = (0..g.len())
            .filter(|&k| (g.pos[k] - by_index[k]).norm() > far)
            .count() as f64
            / g.len() as f64;
        assert!(
            moved[0] > 0.9,
            "the placed grains take up their weight: {moved:?}"
        );
        assert!(moved[1] < 0.01, "{moved:?}");
        assert!(
            naive > 10.0 * moved[1].max(1e-3),
            "index order kept: {naive}"
        );
        assert_eq!(moved[2], 0.0);
        // another bed's grains are not compared
        assert!(b.moved_shares(&then[1..], &[0.0]).is_none());
    }

    /// The cut-back keeps the longest prefix whose mean column top is at most the fill: two
    /// columns (of 1 m) whose tops grow grain by grain.
    #[test]
    fn the_front_is_cut_back_to_the_longest_prefix_under_the_fill() {
        let at = |x: f64, top: f64| Vec3::new(x, 0.5, top - 0.1);
        let pos = [
            at(0.5, 1.0),
            at(1.5, 1.0),
            at(0.5, 2.0),
            at(1.5, 3.0),
            at(0.5, 2.5),
        ];
        let radius = [0.1; 5];
        // mean tops after each grain: 1, 1, 1.5, 2.5, 2.75
        assert_eq!(prefix_under(&pos, &radius, 1.0, 2.0), 3);
        assert_eq!(prefix_under(&pos, &radius, 1.0, 2.6), 4);
        assert_eq!(prefix_under(&pos, &radius, 1.0, 3.0), 5);
        assert_eq!(prefix_under(&pos, &radius, 1.0, 0.5), 0);
    }

    /// Front beds carry the front's revision and periodic beds the periodic sides', every
    /// other bed the solver's own version, so that revising the front or the periodic sides
    /// leaves the cached results of walled poured beds valid.
    #[test]
    fn only_front_beds_carry_the_front_revision() {
        let poured = crate::dem::testbed::small_spec();
        let front = poured
            .with_raw(|r| r.bed.preparation = "front".into())
            .unwrap();
        let periodic = |s: &RunSpec| s.with_raw(|r| r.bed.lateral = "periodic".into()).unwrap();
        use crate::dem::{
            FRONT_PERIODIC_SOLVER_VERSION, FRONT_SOLVER_VERSION, PERIODIC_REVISION,
            PERIODIC_SOLVER_VERSION, SOLVER_VERSION,
        };
        assert_eq!(solver_version(&poured), SOLVER_VERSION);
        assert_eq!(solver_version(&front), FRONT_SOLVER_VERSION);
        assert_eq!(solver_version(&periodic(&poured)), PERIODIC_SOLVER_VERSION);
        assert_eq!(
            solver_version(&periodic(&front)),
            FRONT_PERIODIC_SOLVER_VERSION
        );
        assert_eq!(
            PERIODIC_SOLVER_VERSION,
            format!("{SOLVER_VERSION}{PERIODIC_REVISION}")
        );
        assert_eq!(
            FRONT_PERIODIC_SOLVER_VERSION,
            format!("{FRONT_SOLVER_VERSION}{PERIODIC_REVISION}")
        );
        assert_eq!(crate::dem::solver_versions().len(), 4);
        // a poured bed's key is what it was before the front had a revision of its own; a
        // front bed's is not
        assert_eq!(
            bed_key(&poured, None),
            bed_key_of_version(&poured, None, SOLVER_VERSION)
        );
        assert_ne!(
            bed_key(&front, None),
            bed_key_of_version(&front, None, SOLVER_VERSION)
        );
        assert_eq!(
            bed_key(&front, None),
            bed_key_of_version(&front, None, FRONT_SOLVER_VERSION)
        );
    }

    /// Positions wrap only at rebuilds: a grain just past a seam still counts in its column
    /// inside the box when the fill height is measured (the pour's decision to pour again,
    /// and the bed's report).
    #[test]
    fn the_fill_height_of_a_periodic_bed_counts_a_grain_past_a_seam_inside() {
        let spec = crate::dem::testbed::small_periodic_spec();
        let mut world = crate::dem::testbed::small_periodic_bed().world.clone();
        let before = fill_height(&world, &spec);
        // the highest grain, one period further along x: the same bed
        let g = &world.grains;
        let k = (0..g.len())
            .max_by(|&a, &b| g.pos[a].z.total_cmp(&g.pos[b].z))
            .unwrap();
        world.grains.pos[k].x += spec.bed.width;
        assert_eq!(fill_height(&world, &spec), before);
        let unwrapped = surface_height(&world.grains, (0.0, 0.0), None, spec.bed.d_max);
        assert_ne!(
            unwrapped, before,
            "unwrapped, the grain is a column of its own"
        );
    }

    /// Without side walls nothing but the floor can hold the grains up: a periodic bed at
    /// rest puts its whole weight on the floor (to its residual ringing, 0.5%).
    #[test]
    fn periodic_bed_at_rest_puts_its_whole_weight_on_the_floor() {
        use crate::dem::testbed::{small_bed, small_periodic_bed};
        let bed = small_periodic_bed();
        assert!(bed.report.at_rest, "{:?}", bed.report);
        assert_eq!(bed.world.walls.len(), 1, "the floor alone");
        let weight: f64 = bed.world.grains.mass.iter().sum::<f64>() * GRAVITY;
        let floor = -bed.world.wall_force(0).z;
        assert!(
            (floor - weight).abs() < 0.005 * weight,
            "floor {floor} N, weight {weight} N"
        );
        assert_eq!(bed.report.wall_weight_share, 0.0);
        // every grain in the box, the bed as dense as between walls (no wall layer)
        let (hx, hy) = (0.015, 0.015);
        assert!(bed
            .world
            .grains
            .pos
            .iter()
            .all(|p| p.x >= -hx && p.x < hx && p.y >= -hy && p.y < hy));
        let walled = small_bed();
        assert!(
            (bed.report.solid_fraction - walled.report.solid_fraction).abs() < 0.03,
            "periodic {} vs walls {}",
            bed.report.solid_fraction,
            walled.report.solid_fraction
        );
    }

    #[test]
    fn bed_key_ignores_the_intruder() {
        let a = RunSpec::from_toml("[intruder]\nradius = 0.01\n").unwrap();
        let b = RunSpec::from_toml("[intruder]\nradius = 0.02\n").unwrap();
        let c = RunSpec::from_toml("[material]\nfriction_pp = 0.3\n").unwrap();
        assert_eq!(bed_key(&a, None), bed_key(&b, None));
        assert_ne!(bed_key(&a, None), bed_key(&c, None));
        assert_ne!(bed_key(&a, None), bed_key(&a, Some("ab")));
    }
}
