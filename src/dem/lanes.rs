//! The grain–grain contact law in lanes: a batch of closed contacts laid out as structure of
//! arrays, so that the arithmetic of [`super::contact`] runs on 2, 4 or 8 contacts per
//! instruction.
//!
//! The equations are those of `contact.rs` (geometry, physics, law), in the same order of
//! operations, so each lane is bitwise what [`sphere_sphere`](super::contact::sphere_sphere),
//! [`contact_physics`](super::contact::contact_physics),
//! [`relative_velocity_pair`](super::contact::relative_velocity_pair) and
//! [`hertz_mindlin`](super::contact::hertz_mindlin) give (a test below checks it). Two changes
//! of form, none of value: the sliding branch becomes a select (both sides are computed), and
//! the inputs arrive pre-subtracted, and R*, m* precomputed per listed pair (at each rebuild):
//!
//! ```text
//!   d = x_i − x_j,  R_sum = R_i + R_j,  Δv = v_i − v_j,  w = ω_i R_i + ω_j R_j
//!   R* = R_i R_j / (R_i + R_j),  m* = m_i m_j / (m_i + m_j)
//!   r = |d|,  n = d / r,  δ = R_sum − r
//!   v_rel = Δv − w × n
//! ```
//!
//! IEEE 754 makes +, −, ×, ÷ and √ correctly rounded at every vector width and Rust does not
//! contract a·b + c into a fused multiply-add, so the AVX2 path and the baseline SSE2 path
//! give the same bits: workers on different machines produce the same curves.

use super::contact::ContactLaw;

/// Contacts per batch: small enough that the law of one batch overlaps with the memory work
/// around it (32 against 64: docs/performance.md, "batches of 32 lanes").
pub const LANES: usize = 32;

/// A batch of closed grain–grain contacts, one lane per contact (SI units: m, kg, m/s).
#[derive(Clone, Debug)]
pub struct Batch {
    /// d = x_i − x_j, m.
    pub dx: [f64; LANES],
    pub dy: [f64; LANES],
    pub dz: [f64; LANES],
    /// Radii R_i, R_j, m.
    pub ri: [f64; LANES],
    pub rj: [f64; LANES],
    /// Equivalent radius R* (m) and mass m* (kg) of the pair.
    pub r_eff: [f64; LANES],
    pub m_eff: [f64; LANES],
    /// Δv = v_i − v_j, m/s.
    pub vx: [f64; LANES],
    pub vy: [f64; LANES],
    pub vz: [f64; LANES],
    /// w = ω_i R_i + ω_j R_j, m/s.
    pub wx: [f64; LANES],
    pub wy: [f64; LANES],
    pub wz: [f64; LANES],
    /// Tangential spring ξ, m: in before the law, updated after.
    pub hx: [f64; LANES],
    pub hy: [f64; LANES],
    pub hz: [f64; LANES],
    /// Out: force on i, N.
    pub fx: [f64; LANES],
    pub fy: [f64; LANES],
    pub fz: [f64; LANES],
    /// Out: n × F_t, N.
    pub cx: [f64; LANES],
    pub cy: [f64; LANES],
    pub cz: [f64; LANES],
    /// Scratch for the lanes that slide (see [`pair_law_lanes`]).
    slide: SlideScratch,
}

/// What a lane keeps for its sliding fix-up: the normal n, F_n (N), the trial tangential
/// force −S_t ξ (N) and its squared norm (N²), the Coulomb limit μ|F_n| (N), S_t (N/m).
#[derive(Clone, Debug)]
struct SlideScratch {
    nx: [f64; LANES],
    ny: [f64; LANES],
    nz: [f64; LANES],
    f_n: [f64; LANES],
    px: [f64; LANES],
    py: [f64; LANES],
    pz: [f64; LANES],
    p2: [f64; LANES],
    limit: [f64; LANES],
    s_t: [f64; LANES],
}

impl Default for Batch {
    fn default() -> Self {
        let z = [0.0; LANES];
        Batch {
            dx: z,
            dy: z,
            dz: z,
            ri: z,
            rj: z,
            r_eff: z,
            m_eff: z,
            vx: z,
            vy: z,
            vz: z,
            wx: z,
            wy: z,
            wz: z,
            hx: z,
            hy: z,
            hz: z,
            fx: z,
            fy: z,
            fz: z,
            cx: z,
            cy: z,
            cz: z,
            slide: SlideScratch {
                nx: z,
                ny: z,
                nz: z,
                f_n: z,
                px: z,
                py: z,
                pz: z,
                p2: z,
                limit: z,
                s_t: z,
            },
        }
    }
}

/// Applies the law to lanes `0..n` of `b` (every lane a closed contact, |d| > 0): fills the
/// force and n × F_t, and updates the springs. Uses AVX2 where the processor has it.
pub fn pair_law(law: &ContactLaw, dt: f64, b: &mut Batch, n: usize) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor supports AVX2 (checked just above).
        unsafe { pair_law_avx2(law, dt, b, n) };
        return;
    }
    pair_law_lanes(law, dt, b, n);
}

/// [`pair_law_lanes`] compiled for AVX2 (4 lanes of f64 per instruction).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pair_law_avx2(law: &ContactLaw, dt: f64, b: &mut Batch, n: usize) {
    pair_law_lanes(law, dt, b, n);
}

/// The lane loop itself: straight-line arithmetic the compiler vectorises.
#[inline(always)]
pub fn pair_law_lanes(law: &ContactLaw, dt: f64, b: &mut Batch, n: usize) {
    let n = n.min(LANES);
    let two_e = 2.0 * law.e_star;
    let eight_g = 8.0 * law.g_star;
    let mut sliding = 0usize;
    for k in 0..n {
        // geometry
        let (dx, dy, dz) = (b.dx[k], b.dy[k], b.dz[k]);
        let (ri, rj) = (b.ri[k], b.rj[k]);
        let r2 = dx * dx + dy * dy + dz * dz;
        let r = r2.sqrt();
        let inv = 1.0 / r;
        let (nx, ny, nz) = (dx * inv, dy * inv, dz * inv);
        let overlap = (ri + rj) - r;
        // physics
        let (r_eff, m_eff) = (b.r_eff[k], b.m_eff[k]);
        let sqrt_rd = (r_eff * overlap).sqrt();
        let s_n = two_e * sqrt_rd;
        let s_t = eight_g * sqrt_rd;
        let gamma_n = law.damping * (s_n * m_eff).sqrt();
        let gamma_t = gamma_n * law.shear_damping_ratio;
        let f_n_elastic = (2.0 / 3.0) * s_n * overlap;
        // relative velocity of the contact point: Δv − w × n
        let (wx, wy, wz) = (b.wx[k], b.wy[k], b.wz[k]);
        let vx = b.vx[k] - (wy * nz - wz * ny);
        let vy = b.vy[k] - (wz * nx - wx * nz);
        let vz = b.vz[k] - (wx * ny - wy * nx);
        // law
        let vn = vx * nx + vy * ny + vz * nz;
        let (tx, ty, tz) = (vx - nx * vn, vy - ny * vn, vz - nz * vn);
        let f_n = f_n_elastic - gamma_n * vn;
        let (sx, sy, sz) = (b.hx[k] + tx * dt, b.hy[k] + ty * dt, b.hz[k] + tz * dt);
        let sn = sx * nx + sy * ny + sz * nz;
        let (sx, sy, sz) = (sx - nx * sn, sy - ny * sn, sz - nz * sn);
        let (px, py, pz) = (sx * -s_t, sy * -s_t, sz * -s_t);
        let p2 = px * px + py * py + pz * pz;
        let limit = law.friction * f_n.abs();
        // sticking, the common case (0.3% of the lanes slide in a settled bed); the sliding
        // lanes are redone below, so the divisions of the Coulomb branch run only for them
        let (ftx, fty, ftz) = (px - tx * gamma_t, py - ty * gamma_t, pz - tz * gamma_t);
        write_lane(b, k, (nx, ny, nz), f_n, (ftx, fty, ftz), (sx, sy, sz));
        let keep = &mut b.slide;
        (keep.nx[k], keep.ny[k], keep.nz[k]) = (nx, ny, nz);
        (keep.px[k], keep.py[k], keep.pz[k]) = (px, py, pz);
        (keep.f_n[k], keep.p2[k], keep.limit[k], keep.s_t[k]) = (f_n, p2, limit, s_t);
        sliding += (p2 > limit * limit) as usize;
    }
    if sliding > 0 {
        for k in 0..n {
            let keep = &b.slide;
            if keep.p2[k] > keep.limit[k] * keep.limit[k] {
                slide_lane(b, k);
            }
        }
    }
}

/// A lane beyond the Coulomb limit: F_t = −μ|F_n| ξ/|ξ| (the trial force scaled back to the
/// limit), ξ ← −F_t/S_t; the force and n × F_t again.
#[inline(never)]
fn slide_lane(b: &mut Batch, k: usize) {
    let keep = &b.slide;
    let (nx, ny, nz) = (keep.nx[k], keep.ny[k], keep.nz[k]);
    let (px, py, pz) = (keep.px[k], keep.py[k], keep.pz[k]);
    let scale = keep.limit[k] / keep.p2[k].sqrt();
    let (ftx, fty, ftz) = (px * scale, py * scale, pz * scale);
    let back = -1.0 / keep.s_t[k];
    let spring = (ftx * back, fty * back, ftz * back);
    write_lane(b, k, (nx, ny, nz), keep.f_n[k], (ftx, fty, ftz), spring);
}

/// Lane `k`'s results from the normal `n`, F_n (N), F_t (N) and the new spring ξ (m): the
/// force F_n n + F_t, n × F_t and ξ.
#[inline(always)]
fn write_lane(
    b: &mut Batch,
    k: usize,
    (nx, ny, nz): (f64, f64, f64),
    f_n: f64,
    (ftx, fty, ftz): (f64, f64, f64),
    (sx, sy, sz): (f64, f64, f64),
) {
    b.hx[k] = sx;
    b.hy[k] = sy;
    b.hz[k] = sz;
    b.fx[k] = nx * f_n + ftx;
    b.fy[k] = ny * f_n + fty;
    b.fz[k] = nz * f_n + ftz;
    b.cx[k] = ny * ftz - nz * fty;
    b.cy[k] = nz * ftx - nx * ftz;
    b.cz[k] = nx * fty - ny * ftx;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::contact::{
        beta_liggghts, contact_physics, equivalent_mass, equivalent_radius, hertz_mindlin,
        relative_velocity_pair, sphere_sphere,
    };
    use crate::dem::vec3::Vec3;

    /// A small deterministic generator for test inputs.
    struct Lcg(u64);
    impl Lcg {
        fn unit(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn sym(&mut self, scale: f64) -> f64 {
            scale * (2.0 * self.unit() - 1.0)
        }
        fn vec(&mut self, scale: f64) -> Vec3 {
            Vec3::new(self.sym(scale), self.sym(scale), self.sym(scale))
        }
    }

    /// Every lane equals the reference functions of contact.rs to the bit, sticking and
    /// sliding, on the baseline and on the AVX2 path.
    #[test]
    fn lanes_equal_the_reference_law_bit_for_bit() {
        let law = ContactLaw::new(48.8e6, 0.3, beta_liggghts(0.5), 0.5);
        let dt = 7.6e-6;
        let mut rng = Lcg(7);
        let mut batch = Batch::default();
        let mut expected = Vec::new();
        for k in 0..LANES {
            let (ri, rj) = (
                0.00125 + rng.unit() * 0.00075,
                0.00125 + rng.unit() * 0.00075,
            );
            let (mi, mj) = (1500.0 * 4.19 * ri.powi(3), 1500.0 * 4.19 * rj.powi(3));
            let dir = rng.vec(1.0);
            let dir = dir * (1.0 / dir.norm());
            let gap = (ri + rj) * (1.0 - 1e-3 * rng.unit());
            let (xi, xj) = (rng.vec(0.05), Vec3::ZERO);
            let xj = xi - dir * gap + xj;
            let (vi, vj, wi, wj) = (rng.vec(0.05), rng.vec(0.05), rng.vec(20.0), rng.vec(20.0));
            // springs from loose to far beyond the Coulomb limit: both branches are hit
            let xi_spring = rng.vec(1e-6 * (1.0 + 50.0 * (k % 3) as f64));
            let d = xi - xj;
            batch.dx[k] = d.x;
            batch.dy[k] = d.y;
            batch.dz[k] = d.z;
            batch.ri[k] = ri;
            batch.rj[k] = rj;
            batch.r_eff[k] = equivalent_radius(ri, rj);
            batch.m_eff[k] = equivalent_mass(mi, mj);
            let dv = vi - vj;
            let w = wi * ri + wj * rj;
            batch.vx[k] = dv.x;
            batch.vy[k] = dv.y;
            batch.vz[k] = dv.z;
            batch.wx[k] = w.x;
            batch.wy[k] = w.y;
            batch.wz[k] = w.z;
            batch.hx[k] = xi_spring.x;
            batch.hy[k] = xi_spring.y;
            batch.hz[k] = xi_spring.z;

            let touch = sphere_sphere(xi, xj, ri, rj).expect("overlapping");
            let phys = contact_physics(
                &law,
                equivalent_radius(ri, rj),
                equivalent_mass(mi, mj),
                touch.overlap,
            );
            let v_rel = relative_velocity_pair(vi, vj, wi, wj, ri, rj, touch.normal);
            let mut spring = xi_spring;
            let f = hertz_mindlin(&law, &phys, touch.normal, v_rel, &mut spring, dt);
            expected.push((f.force, touch.normal.cross(f.tangential), spring, f.sliding));
        }
        let slid = expected.iter().filter(|e| e.3).count();
        assert!(
            slid > 5 && slid < LANES - 5,
            "{slid} of {LANES} lanes slide"
        );
        let check = |b: &Batch| {
            for (k, (force, cross, spring, _)) in expected.iter().enumerate() {
                assert_eq!(
                    Vec3::new(b.fx[k], b.fy[k], b.fz[k]),
                    *force,
                    "force, lane {k}"
                );
                assert_eq!(
                    Vec3::new(b.cx[k], b.cy[k], b.cz[k]),
                    *cross,
                    "n x F_t, lane {k}"
                );
                assert_eq!(
                    Vec3::new(b.hx[k], b.hy[k], b.hz[k]),
                    *spring,
                    "spring, lane {k}"
                );
            }
        };
        let mut baseline = batch.clone();
        pair_law_lanes(&law, dt, &mut baseline, LANES);
        check(&baseline);
        let mut dispatched = batch;
        pair_law(&law, dt, &mut dispatched, LANES);
        check(&dispatched);
    }
}
