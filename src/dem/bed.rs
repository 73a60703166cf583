//! The bed: a dense random packing of the grain size distribution in the box container,
//! settled under gravity until at rest (DESIGN.md protocol, step 1).
//!
//! Grains with diameters uniform in [d_min, d_max] start on a jittered cubic lattice of
//! spacing 1.05 d_max and fall under g = 9.81 m/s². The preparation has two phases:
//!
//! 1. frictionless (μ_pp = μ_pw = 0) until the kinetic energy drops below 1e-4 of the bed's
//!    potential energy: frictionless grains slip into a dense random packing (φ ≈ 0.62);
//! 2. the spec's friction switched on, until E_kin < 1e-6 E_pot: the bed at rest, with its
//!    tangential springs loaded.
//!
//! The grain count is chosen to reach the fill height `bed.height`:
//! N = φ_fill W L H / E[π d³/6] with φ_fill = 0.625, the bulk fraction (walls and the rough
//! surface included) that such beds reach to their mean top height. The solid fraction reported is measured in the interior (one d_max away from
//! walls, floor and surface), so wall layering does not bias it.

use super::grains::Grains;
use super::neighbors::Wall;
use super::vec3::Vec3;
use super::world::{Laws, World};
use super::{laws, time_step, GRAVITY, SOLVER_VERSION};
use crate::spec::{sha256_hex, RunSpec};
use serde::{Deserialize, Serialize};

/// Bulk solid fraction assumed when sizing a bed to its fill height.
pub const FILL_FRACTION: f64 = 0.625;
/// Steps between two rest checks.
const CHECK_EVERY: u64 = 1000;
/// E_kin / E_pot that ends the frictionless phase.
const PHASE1_REST: f64 = 1e-4;
/// E_kin / E_pot at which the bed counts as at rest.
pub const REST: f64 = 1e-6;
/// Longest simulated time a phase may take, s.
const MAX_PHASE_TIME: f64 = 3.0;

/// Numbers that describe a settled bed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BedReport {
    pub grains: usize,
    /// Interior solid fraction φ.
    pub solid_fraction: f64,
    /// Mean height of the tops of the highest grains over the whole bed, m.
    pub surface_z_m: f64,
    /// Steps the preparation took.
    pub settle_steps: u64,
    /// E_kin / E_pot at the end.
    pub ke_over_pe: f64,
    /// Whether the rest criterion was met (else the time cap ended the preparation).
    pub at_rest: bool,
}

/// A settled bed: the whole solver state (contact history included) and its report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bed {
    pub world: World,
    pub report: BedReport,
    /// [`bed_key`] of the spec it was built for.
    pub key: String,
}

const BED_MAGIC: &[u8; 8] = b"DSBED\x00\x01\x00";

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
/// (container, sizes, seed, material, time step, damping, skin, grain count, solver
/// version; a change to the preparation itself must bump [`SOLVER_VERSION`]).
pub fn bed_key(spec: &RunSpec) -> String {
    let raw = spec.raw();
    let key = serde_json::json!({
        "bed": raw.bed,
        "material": raw.material,
        "time_step_factor": raw.solver.time_step_factor,
        "damping": raw.solver.damping,
        "skin": raw.solver.skin,
        "grains": grain_count(spec),
        "solver": SOLVER_VERSION,
    });
    sha256_hex(key.to_string().as_bytes())
}

/// A small deterministic generator (SplitMix64), so packings do not depend on a crate's
/// version.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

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

/// Number of grains that fill the spec's box to `bed.height`.
pub fn grain_count(spec: &RunSpec) -> usize {
    let b = &spec.bed;
    (FILL_FRACTION * b.width * b.length * b.height / b.mean_grain_volume()).round() as usize
}

/// Grains on a jittered cubic lattice above the floor, radii uniform in [d_min/2, d_max/2].
pub fn lattice_grains(spec: &RunSpec, count: usize) -> Grains {
    let b = &spec.bed;
    let mut rng = SplitMix64::new(b.seed);
    let spacing = 1.05 * b.d_max;
    let nx = ((b.width / spacing).floor() as usize).max(1);
    let ny = ((b.length / spacing).floor() as usize).max(1);
    let x0 = -0.5 * (nx as f64 - 1.0) * spacing;
    let y0 = -0.5 * (ny as f64 - 1.0) * spacing;
    let jitter = 0.02 * b.d_max;
    let mut grains = Grains::default();
    for k in 0..count {
        let (ix, iy, iz) = (k % nx, (k / nx) % ny, k / (nx * ny));
        let r = 0.5 * (b.d_min + (b.d_max - b.d_min) * rng.next_f64());
        let pos = Vec3::new(
            x0 + ix as f64 * spacing + jitter * (2.0 * rng.next_f64() - 1.0),
            y0 + iy as f64 * spacing + jitter * (2.0 * rng.next_f64() - 1.0),
            0.5 * spacing + iz as f64 * spacing,
        );
        grains.push(pos, r, spec.material.density);
    }
    grains
}

/// Mean height of the tops of the highest grains, m: the region (a disc of radius `radius`
/// around (cx, cy), or everything) is cut into square columns of side `column` (m); each
/// column's highest grain top z + R counts once.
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
        let (dx, dy) = (p.x - centre.0, p.y - centre.1);
        if let Some(r) = radius {
            if dx * dx + dy * dy > r * r {
                continue;
            }
        }
        let key = ((dx / column).floor() as i64, (dy / column).floor() as i64);
        let top = p.z + grains.radius[k];
        let e = tops.entry(key).or_insert(f64::MIN);
        *e = e.max(top);
    }
    if tops.is_empty() {
        return 0.0;
    }
    tops.values().sum::<f64>() / tops.len() as f64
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
    let mut rng = SplitMix64::new(0x50F7);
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
    Frictionless,
    Frictional,
    Done,
}

/// An incremental bed preparation, so the caller can report progress between chunks.
pub struct BedBuilder {
    world: World,
    laws: Laws,
    phase: Phase,
    phase_steps: u64,
    max_phase_steps: u64,
    ke_over_pe: f64,
    at_rest: bool,
    key: String,
    spec: RunSpec,
}

impl BedBuilder {
    pub fn new(spec: &RunSpec) -> Self {
        let grains = lattice_grains(spec, grain_count(spec));
        let dt = time_step(spec);
        let laws = laws(spec);
        let frictionless = Laws {
            grain: laws.grain.with_friction(0.0),
            wall: laws.wall.with_friction(0.0),
            intruder: laws.intruder,
        };
        let world = World::new(
            grains,
            box_walls(spec.bed.width, spec.bed.length),
            Vec3::new(0.0, 0.0, -GRAVITY),
            dt,
            frictionless,
            spec.solver.skin,
        );
        BedBuilder {
            world,
            laws,
            phase: Phase::Frictionless,
            phase_steps: 0,
            max_phase_steps: (MAX_PHASE_TIME / dt).ceil() as u64,
            ke_over_pe: f64::INFINITY,
            at_rest: false,
            key: bed_key(spec),
            spec: spec.clone(),
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.world.steps
    }

    /// E_kin / E_pot at the last check.
    pub fn ke_over_pe(&self) -> f64 {
        self.ke_over_pe
    }

    pub fn grains(&self) -> usize {
        self.world.grains.len()
    }

    /// Runs one check interval (1000 steps) and moves to the next phase when due.
    pub fn advance(&mut self) -> Phase {
        if self.phase == Phase::Done {
            return Phase::Done;
        }
        self.world.run(CHECK_EVERY);
        self.phase_steps += CHECK_EVERY;
        let pe = self.world.grains.potential_energy(GRAVITY);
        let ke = self.world.grains.kinetic_energy();
        self.ke_over_pe = if pe > 0.0 { ke / pe } else { 0.0 };
        let timed_out = self.phase_steps >= self.max_phase_steps;
        match self.phase {
            Phase::Frictionless if self.ke_over_pe < PHASE1_REST || timed_out => {
                self.world.set_laws(self.laws);
                self.phase = Phase::Frictional;
                self.phase_steps = 0;
            }
            Phase::Frictional if self.ke_over_pe < REST || timed_out => {
                self.at_rest = self.ke_over_pe < REST;
                self.phase = Phase::Done;
            }
            _ => {}
        }
        self.phase
    }

    /// Runs to the end.
    pub fn build(mut self) -> Bed {
        while self.advance() != Phase::Done {}
        self.finish()
    }

    /// The settled bed (call when [`BedBuilder::advance`] returned [`Phase::Done`]).
    pub fn finish(self) -> Bed {
        let g = &self.world.grains;
        let surface = surface_height(g, (0.0, 0.0), None, self.spec.bed.d_max);
        let report = BedReport {
            grains: g.len(),
            solid_fraction: interior_solid_fraction(g, &self.spec, surface),
            surface_z_m: surface,
            settle_steps: self.world.steps,
            ke_over_pe: self.ke_over_pe,
            at_rest: self.at_rest,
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
    fn splitmix_is_uniform_enough() {
        let mut r = SplitMix64::new(7);
        let mean: f64 = (0..10_000).map(|_| r.next_f64()).sum::<f64>() / 10_000.0;
        assert!((mean - 0.5).abs() < 0.01);
    }

    #[test]
    fn grain_count_fills_the_height() {
        let spec = RunSpec::from_toml("[bed]\nwidth = 0.08\nlength = 0.08\nheight = 0.0535\n[intruder]\nradius = 0.01\nheight = 0.025\n").unwrap();
        let n = grain_count(&spec);
        assert!((11_000..11_800).contains(&n), "{n}");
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
        assert!(bed.report.solid_fraction >= 0.58, "{:?}", bed.report);
        let weight: f64 = w.grains.mass.iter().sum::<f64>() * GRAVITY;
        // floor plus the side walls' friction: the weight, to the residual elastic ringing of
        // a bed at rest (measured 0.15% here)
        let support: f64 = (0..5).map(|k| -w.wall_force(k).z).sum();
        assert!(
            (support - weight).abs() < 5e-3 * weight,
            "{support} vs {weight}"
        );
        // the surface is near the requested fill height
        let h = crate::dem::testbed::small_spec().bed.height;
        assert!(
            (bed.report.surface_z_m - h).abs() < 0.1 * h,
            "{:?}",
            bed.report
        );
    }

    /// A settled bed stays settled: left alone for 20,000 more steps, also after a trip
    /// through bytes (the bed cache), it neither gains energy nor moves enough to rebuild.
    #[test]
    fn a_settled_bed_stays_at_rest() {
        let bed = crate::dem::testbed::small_bed();
        let mut bytes = Vec::new();
        bed.write_to(&mut bytes).unwrap();
        let mut w = Bed::read_from(&mut bytes.as_slice()).unwrap().world;
        let pe = w.grains.potential_energy(GRAVITY);
        let rebuilds = w.rebuilds;
        w.run(20_000);
        let ke = w.grains.kinetic_energy();
        assert!(ke < REST * pe, "KE/PE = {} after 20,000 steps", ke / pe);
        assert_eq!(w.rebuilds, rebuilds, "grains moved half a skin");
    }

    /// The floor carries the weight of a shallow bed within 1%. Side walls with friction take
    /// a share that grows with height over width (Janssen): 1.3% in the 30 × 30 × 20 mm test
    /// bed, so this check uses a bed 3.5 times wider than deep.
    #[test]
    fn floor_carries_the_weight_of_a_shallow_bed() {
        let spec = RunSpec::from_toml(
            "[bed]\nwidth = 0.056\nlength = 0.056\nheight = 0.016\nseed = 4\n\
             [intruder]\nradius = 0.0045\nheight = 0.008\n",
        )
        .unwrap();
        let bed = BedBuilder::new(&spec).build();
        let w = &bed.world;
        assert!(bed.report.at_rest);
        let weight: f64 = w.grains.mass.iter().sum::<f64>() * GRAVITY;
        let floor = -w.wall_force(0).z; // the floor's support = −(the grains' push on it)
        assert!(
            (floor - weight).abs() < 0.01 * weight,
            "floor {floor} N, weight {weight} N"
        );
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

    #[test]
    fn bed_key_ignores_the_intruder() {
        let a = RunSpec::from_toml("[intruder]\nradius = 0.01\n").unwrap();
        let b = RunSpec::from_toml("[intruder]\nradius = 0.02\n").unwrap();
        let c = RunSpec::from_toml("[material]\nfriction_pp = 0.3\n").unwrap();
        assert_eq!(bed_key(&a), bed_key(&b));
        assert_ne!(bed_key(&a), bed_key(&c));
    }
}
