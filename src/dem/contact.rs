//! Hertz–Mindlin contact with tangential history and Coulomb sliding (LIGGGHTS'
//! `hertz tangential history`), split Yade-style into geometry, physics and law.
//!
//! Geometry (where do two bodies touch): overlap δ = R_i + R_j − |x_i − x_j| > 0 and the unit
//! normal n = (x_i − x_j)/|x_i − x_j| pointing from j to i (from the rigid body to the grain
//! for walls and the intruder).
//!
//! Physics (the contact's parameters), with R* = R_i R_j/(R_i + R_j) (R_i against a body),
//! m* = m_i m_j/(m_i + m_j) (m_i against a body):
//!
//! ```text
//!   E* = E / (2 (1 − ν²))          G* = G / (2 (2 − ν)),   G = E / (2 (1 + ν))
//!   S_n = 2 E* √(R* δ)             S_t = 8 G* √(R* δ)
//!   F_n,el = (4/3) E* √R* δ^{3/2} = (2/3) S_n δ
//!   β = ln e / √(ln² e + π²)                       ("liggghts" damping)
//!   γ_n = −2 √(5/6) β √(S_n m*)    γ_t = −2 √(5/6) β √(S_t m*)
//! ```
//!
//! Law (what force results), v the velocity of i's contact point relative to j's:
//!
//! ```text
//!   v_n = (v·n) n,   v_t = v − v_n
//!   F_n = F_n,el − γ_n (v·n)                        (along n; > 0 pushes i away from j)
//!   ξ ← ξ + v_t Δt,  then ξ ← ξ − (ξ·n) n           (history, kept in the tangent plane)
//!   F_t = −S_t ξ − γ_t v_t                          if |S_t ξ| ≤ μ |F_n|   (sticking)
//!   F_t = −μ |F_n| ξ/|ξ|,  ξ ← −F_t / S_t            otherwise            (sliding, undamped)
//!   force on i: F_n n + F_t;   torque on i: −R_i n × F_t,  on j: −R_j n × F_t
//! ```
//!
//! The paper prints K_n = (3/4) E* √R* (a misprint of Hertz's 4/3), a G* unlike Mindlin's and
//! a Kuwabara–Kono normal damping; these are the standard forms, as in LIGGGHTS.

use super::vec3::Vec3;

/// Where two bodies touch: the unit normal (from the other body to this grain) and the overlap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Touch {
    /// Unit contact normal, pointing from the other body towards the grain.
    pub normal: Vec3,
    /// Overlap δ > 0, m.
    pub overlap: f64,
}

/// Geometry: two spheres (centres m, radii m). `None` when they do not overlap.
#[inline(always)]
pub fn sphere_sphere(xi: Vec3, xj: Vec3, ri: f64, rj: f64) -> Option<Touch> {
    let d = xi - xj;
    let r2 = d.norm2();
    let rsum = ri + rj;
    if r2 >= rsum * rsum || r2 == 0.0 {
        return None;
    }
    let r = r2.sqrt();
    Some(Touch {
        normal: d * (1.0 / r),
        overlap: rsum - r,
    })
}

/// Geometry: a sphere (centre m, radius m) against the plane through `point` with unit
/// `normal` pointing into the free side. `None` when they do not overlap.
#[inline(always)]
pub fn sphere_plane(centre: Vec3, radius: f64, point: Vec3, normal: Vec3) -> Option<Touch> {
    let gap = (centre - point).dot(normal);
    let overlap = radius - gap;
    (overlap > 0.0).then_some(Touch { normal, overlap })
}

/// The constants of one kind of contact (grain–grain, grain–wall, grain–intruder).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContactLaw {
    /// Effective Young's modulus E*, Pa.
    pub e_star: f64,
    /// Effective shear modulus G*, Pa.
    pub g_star: f64,
    /// −2 √(5/6) β ≥ 0, dimensionless: γ = damping · √(S m*).
    pub damping: f64,
    /// √(S_t / S_n) = √(4 G* / E*), dimensionless: γ_t = γ_n · this.
    pub shear_damping_ratio: f64,
    /// Coulomb friction coefficient μ.
    pub friction: f64,
}

/// The three kinds of contact and their laws.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Laws {
    pub grain: ContactLaw,
    pub wall: ContactLaw,
    pub intruder: ContactLaw,
}

impl ContactLaw {
    /// A law from the material constants: E (Pa), ν, β (≤ 0) and μ.
    pub fn new(youngs_modulus: f64, poisson_ratio: f64, beta: f64, friction: f64) -> Self {
        let nu = poisson_ratio;
        let e_star = youngs_modulus / (2.0 * (1.0 - nu * nu));
        let shear_modulus = youngs_modulus / (2.0 * (1.0 + nu));
        let g_star = shear_modulus / (2.0 * (2.0 - nu));
        ContactLaw {
            e_star,
            g_star,
            damping: -2.0 * (5.0f64 / 6.0).sqrt() * beta,
            shear_damping_ratio: (4.0 * g_star / e_star).sqrt(),
            friction,
        }
    }

    /// The same law with another friction coefficient.
    pub fn with_friction(mut self, friction: f64) -> Self {
        self.friction = friction;
        self
    }
}

/// Physics: the parameters of one contact at overlap δ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactPhysics {
    /// Normal stiffness S_n, N/m.
    pub s_n: f64,
    /// Tangential stiffness S_t, N/m.
    pub s_t: f64,
    /// Normal damping γ_n, N·s/m.
    pub gamma_n: f64,
    /// Tangential damping γ_t, N·s/m.
    pub gamma_t: f64,
    /// Elastic normal force (4/3) E* √R* δ^{3/2}, N.
    pub f_n_elastic: f64,
}

/// Equivalent radius R* = R_i R_j / (R_i + R_j) of two spheres of radii `ri`, `rj`, m.
#[inline(always)]
pub fn equivalent_radius(ri: f64, rj: f64) -> f64 {
    ri * rj / (ri + rj)
}

/// Equivalent mass m* = m_i m_j / (m_i + m_j) of two grains of masses `mi`, `mj`, kg.
#[inline(always)]
pub fn equivalent_mass(mi: f64, mj: f64) -> f64 {
    mi * mj / (mi + mj)
}

/// Physics of a contact with effective radius `r_eff` (m), effective mass `m_eff` (kg) and
/// overlap `overlap` (m).
#[inline(always)]
pub fn contact_physics(law: &ContactLaw, r_eff: f64, m_eff: f64, overlap: f64) -> ContactPhysics {
    let sqrt_rd = (r_eff * overlap).sqrt();
    let s_n = 2.0 * law.e_star * sqrt_rd;
    let s_t = 8.0 * law.g_star * sqrt_rd;
    let gamma_n = law.damping * (s_n * m_eff).sqrt();
    ContactPhysics {
        s_n,
        s_t,
        gamma_n,
        gamma_t: gamma_n * law.shear_damping_ratio,
        f_n_elastic: (2.0 / 3.0) * s_n * overlap,
    }
}

/// The force of a contact on the grain (body i), and its tangential part (for torques).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactForce {
    /// Total force on i, N.
    pub force: Vec3,
    /// Tangential part F_t, N.
    pub tangential: Vec3,
    /// Signed normal force F_n along the normal (> 0 repulsive), N.
    pub normal: f64,
    /// Whether the contact slid this step.
    pub sliding: bool,
}

/// Law: the force from a contact's physics, its normal, the relative velocity `v_rel` (m/s)
/// of i's contact point with respect to j's, and the tangential spring `xi` (m), updated.
#[inline(always)]
pub fn hertz_mindlin(
    law: &ContactLaw,
    phys: &ContactPhysics,
    normal: Vec3,
    v_rel: Vec3,
    xi: &mut Vec3,
    dt: f64,
) -> ContactForce {
    let vn = v_rel.dot(normal);
    let vt = v_rel - normal * vn;
    let f_n = phys.f_n_elastic - phys.gamma_n * vn;

    let mut spring = *xi + vt * dt;
    spring -= normal * spring.dot(normal);
    let f_spring = spring * (-phys.s_t);
    let f_spring2 = f_spring.norm2();
    let limit = law.friction * f_n.abs();
    let (tangential, sliding) = if f_spring2 > limit * limit {
        let mag = f_spring2.sqrt();
        let ft = f_spring * (limit / mag);
        spring = ft * (-1.0 / phys.s_t);
        (ft, true)
    } else {
        (f_spring - vt * phys.gamma_t, false)
    };
    *xi = spring;
    ContactForce {
        force: normal * f_n + tangential,
        tangential,
        normal: f_n,
        sliding,
    }
}

/// Relative velocity of grain i's contact point against grain j's (normal n from j to i).
#[inline(always)]
pub fn relative_velocity_pair(
    vi: Vec3,
    vj: Vec3,
    wi: Vec3,
    wj: Vec3,
    ri: f64,
    rj: f64,
    normal: Vec3,
) -> Vec3 {
    (vi - vj) - (wi * ri + wj * rj).cross(normal)
}

/// Relative velocity of a grain's contact point against a rigid body moving at `v_body`
/// (normal n from the body to the grain).
#[inline(always)]
pub fn relative_velocity_body(v: Vec3, w: Vec3, r: f64, normal: Vec3, v_body: Vec3) -> Vec3 {
    v - (w * r).cross(normal) - v_body
}

/// β of the LIGGGHTS/LAMMPS damping: ln e / √(ln² e + π²), dimensionless, ≤ 0.
pub fn beta_liggghts(restitution: f64) -> f64 {
    let l = restitution.ln();
    l / (l * l + std::f64::consts::PI.powi(2)).sqrt()
}

/// The restitution a binary Hertz collision with this damping form and β produces
/// (independent of impact speed and of the material: in units where the collision is
/// s'' = −s^{3/2} + √5 β s^{1/4} s', s(0) = 0, s'(0) = 1, it is −s' when s returns to 0).
pub fn restitution_of_beta(beta: f64) -> f64 {
    let c = 5.0f64.sqrt() * beta;
    let accel = |s: f64, v: f64| {
        let sp = s.max(0.0);
        -sp * sp.sqrt() + c * sp.sqrt().sqrt() * v
    };
    let h = 2e-4;
    let (mut s, mut v) = (0.0f64, 1.0f64);
    for _ in 0..1_000_000 {
        let (k1s, k1v) = (v, accel(s, v));
        let (k2s, k2v) = (
            v + 0.5 * h * k1v,
            accel(s + 0.5 * h * k1s, v + 0.5 * h * k1v),
        );
        let (k3s, k3v) = (
            v + 0.5 * h * k2v,
            accel(s + 0.5 * h * k2s, v + 0.5 * h * k2v),
        );
        let (k4s, k4v) = (v + h * k3v, accel(s + h * k3s, v + h * k3v));
        let s_new = s + h / 6.0 * (k1s + 2.0 * k2s + 2.0 * k3s + k4s);
        let v_new = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        if s_new <= 0.0 && v_new < 0.0 {
            // interpolate the exit velocity at s = 0
            let f = s / (s - s_new);
            return -(v + f * (v_new - v));
        }
        if v_new >= 0.0 && s_new <= 0.0 {
            return 0.0; // captured: the grains stick
        }
        s = s_new;
        v = v_new;
    }
    0.0
}

/// β for which a Hertz collision rebounds with exactly `restitution` (bisection on
/// [`restitution_of_beta`]); the "exact" damping of docs/model.md.
pub fn beta_exact(restitution: f64) -> f64 {
    if restitution >= 1.0 {
        return 0.0;
    }
    let (mut lo, mut hi) = (-5.0f64, 0.0f64); // e(lo) < restitution < e(hi) = 1
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if restitution_of_beta(mid) < restitution {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law(mu: f64) -> ContactLaw {
        ContactLaw::new(48.8e6, 0.3, beta_liggghts(0.5), mu)
    }

    #[test]
    fn sphere_sphere_geometry() {
        let t = sphere_sphere(Vec3::new(0.0, 0.0, 1.9), Vec3::ZERO, 1.0, 1.0).unwrap();
        assert!((t.overlap - 0.1).abs() < 1e-12);
        assert!((t.normal - Vec3::new(0.0, 0.0, 1.0)).norm() < 1e-15);
        assert!(sphere_sphere(Vec3::new(2.0, 0.0, 0.0), Vec3::ZERO, 1.0, 1.0).is_none());
    }

    #[test]
    fn sphere_plane_geometry() {
        let n = Vec3::new(0.0, 0.0, 1.0);
        let t = sphere_plane(Vec3::new(5.0, 3.0, 0.9), 1.0, Vec3::ZERO, n).unwrap();
        assert!((t.overlap - 0.1).abs() < 1e-12);
        assert!(sphere_plane(Vec3::new(0.0, 0.0, 1.1), 1.0, Vec3::ZERO, n).is_none());
    }

    #[test]
    fn hertz_force_is_four_thirds() {
        let l = law(0.5);
        let (r, d) = (1e-3, 1e-5);
        let p = contact_physics(&l, r, 1e-5, d);
        let hertz = 4.0 / 3.0 * l.e_star * r.sqrt() * d.powf(1.5);
        assert!((p.f_n_elastic - hertz).abs() < 1e-12 * hertz);
    }

    #[test]
    fn coulomb_limit_sticks_below_and_slides_above() {
        let l = law(0.5);
        let n = Vec3::new(0.0, 0.0, 1.0);
        let p = contact_physics(&l, 1e-3, 1e-5, 1e-5);
        let limit = 0.5 * p.f_n_elastic;
        // a spring just below the limit sticks, and the force is the spring force
        let mut xi = Vec3::new(0.99 * limit / p.s_t, 0.0, 0.0);
        let f = hertz_mindlin(&l, &p, n, Vec3::ZERO, &mut xi, 1e-6);
        assert!(!f.sliding);
        assert!((f.tangential.x + 0.99 * limit).abs() < 1e-12 * limit);
        // above it the force is capped at mu F_n and the spring reset to match
        let mut xi = Vec3::new(3.0 * limit / p.s_t, 0.0, 0.0);
        let f = hertz_mindlin(&l, &p, n, Vec3::ZERO, &mut xi, 1e-6);
        assert!(f.sliding);
        assert!((f.tangential.norm() - limit).abs() < 1e-12 * limit);
        assert!((xi.x * p.s_t - limit).abs() < 1e-9 * limit);
    }

    #[test]
    fn history_stays_in_the_tangent_plane() {
        let l = law(0.5);
        let n = Vec3::new(0.0, 0.6, 0.8);
        let p = contact_physics(&l, 1e-3, 1e-5, 1e-5);
        let mut xi = Vec3::new(1e-7, 0.0, 1e-7);
        hertz_mindlin(&l, &p, n, Vec3::new(0.01, 0.02, 0.03), &mut xi, 1e-6);
        assert!(xi.dot(n).abs() < 1e-20);
    }

    /// The design first expected the LIGGGHTS β to miss e by a few percent under Hertz. Integrating
    /// the collision (s'' = −s^{3/2} + √5 β s^{1/4} s') says otherwise: with γ ∝ √(S_n m*)
    /// and the factor 2√(5/6) the linear-spring β gives e to about 1e-6. This test pins that
    /// finding; the "exact" calibration is kept for users who want it stated.
    #[test]
    fn liggghts_beta_is_exact_under_hertz() {
        for e in [0.3, 0.5, 0.9] {
            let got = restitution_of_beta(beta_liggghts(e));
            assert!((got - e).abs() < 1e-5, "e = {e}: {got}");
            assert!((beta_exact(e) - beta_liggghts(e)).abs() < 1e-5);
        }
        // and the integrator is not blind to β: no damping, no loss
        assert!((restitution_of_beta(0.0) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn exact_beta_reproduces_e() {
        for e in [0.3, 0.5, 0.9] {
            let got = restitution_of_beta(beta_exact(e));
            assert!((got - e).abs() < 1e-4, "e = {e}: {got}");
        }
    }
}

/// Validation against theory: binary collisions (restitution, Hertz contact time), a grain
/// resting on the floor (static Hertz overlap) and Coulomb sliding, run through the whole
/// solver (lists, pair and body passes, integrator).
///
/// Hertz theory of a head-on collision at relative speed v, k = (4/3) E* √R*:
/// δ_max = (5 m* v² / (4 k))^{2/5} and duration t_c = 2.9432 δ_max / v. At rest on a floor,
/// m g = k δ^{3/2}. On a slope of angle θ a block sticks while tan θ < μ and otherwise
/// slides with acceleration g (sin θ − μ cos θ).
#[cfg(test)]
mod validation {
    use super::*;
    use crate::dem::contact::Laws;
    use crate::dem::grains::Grains;
    use crate::dem::neighbors::Wall;
    use crate::dem::world::World;

    const E: f64 = 48.8e6;
    const NU: f64 = 0.3;
    const RHO: f64 = 1500.0;
    const R: f64 = 0.0015;

    fn laws(beta: f64, mu: f64) -> Laws {
        let l = ContactLaw::new(E, NU, beta, mu);
        Laws {
            grain: l,
            wall: l,
            intruder: l,
        }
    }

    /// Critical step of the paper's Eq. 4 for radius R.
    fn t_max() -> f64 {
        let g = E / (2.0 * (1.0 + NU));
        std::f64::consts::PI * R / (0.163 * NU + 0.8766) * (RHO / g).sqrt()
    }

    /// Two equal grains approaching head-on at relative speed `v`; returns the measured
    /// restitution and the contact duration (s).
    fn collide(beta: f64, v: f64) -> (f64, f64) {
        let mut g = Grains::default();
        g.push(Vec3::new(-R - 1e-5, 0.0, 0.0), R, RHO);
        g.push(Vec3::new(R + 1e-5, 0.0, 0.0), R, RHO);
        g.vel[0] = Vec3::new(0.5 * v, 0.0, 0.0);
        g.vel[1] = Vec3::new(-0.5 * v, 0.0, 0.0);
        let dt = 0.01 * t_max();
        let mut w = World::new(g, vec![], Vec3::ZERO, dt, laws(beta, 0.5), 1e-4);
        let mut touching_steps = 0u64;
        let mut touched = false;
        for _ in 0..2_000_000 {
            w.step();
            let (a, b) = (w.grains.pos[0], w.grains.pos[1]);
            let in_contact = (a - b).norm() < 2.0 * R;
            if in_contact {
                touching_steps += 1;
                touched = true;
            } else if touched {
                break;
            }
        }
        let ids = &w.grains.id;
        let (v0, v1) = if ids[0] == 0 {
            (w.grains.vel[0], w.grains.vel[1])
        } else {
            (w.grains.vel[1], w.grains.vel[0])
        };
        ((v1.x - v0.x) / v, touching_steps as f64 * dt)
    }

    #[test]
    fn exact_damping_rebounds_with_e() {
        for e in [0.3, 0.5, 0.9] {
            let (measured, _) = collide(beta_exact(e), 0.1);
            assert!(
                (measured - e).abs() / e < 0.01,
                "e = {e}: measured {measured}"
            );
        }
    }

    #[test]
    fn liggghts_damping_restitution_is_speed_independent() {
        for e in [0.3, 0.5, 0.9] {
            let beta = beta_liggghts(e);
            let (slow, _) = collide(beta, 0.05);
            let (fast, _) = collide(beta, 0.5);
            assert!(
                (slow - fast).abs() / slow < 0.01,
                "e = {e}: {slow} vs {fast}"
            );
            // and the solver says how far from e it is
            let predicted = restitution_of_beta(beta);
            assert!(
                (slow - predicted).abs() / predicted < 0.01,
                "e = {e}: {slow} vs {predicted}"
            );
        }
    }

    #[test]
    fn undamped_contact_lasts_the_hertz_time() {
        let v = 0.1;
        let (e, duration) = collide(0.0, v);
        let m_eff = 0.5 * RHO * 4.0 / 3.0 * std::f64::consts::PI * R.powi(3);
        let r_eff = 0.5 * R;
        let e_star = E / (2.0 * (1.0 - NU * NU));
        let k = 4.0 / 3.0 * e_star * r_eff.sqrt();
        let delta_max = (5.0 * m_eff * v * v / (4.0 * k)).powf(0.4);
        let t_c = 2.9432 * delta_max / v;
        assert!((duration - t_c).abs() / t_c < 0.02, "{duration} vs {t_c}");
        assert!((e - 1.0).abs() < 0.01, "elastic: {e}");
    }

    fn floor() -> Vec<Wall> {
        vec![Wall {
            point: Vec3::ZERO,
            normal: Vec3::new(0.0, 0.0, 1.0),
        }]
    }

    #[test]
    fn resting_grain_has_the_static_hertz_overlap() {
        let mut g = Grains::default();
        g.push(Vec3::new(0.0, 0.0, R), R, RHO);
        let m = g.mass[0];
        let gravity = 9.81;
        let dt = 0.2 * t_max();
        let mut w = World::new(
            g,
            floor(),
            Vec3::new(0.0, 0.0, -gravity),
            dt,
            laws(beta_liggghts(0.5), 0.5),
            1e-4,
        );
        w.run((0.05 / dt) as u64);
        let overlap = R - w.grains.pos[0].z;
        let e_star = E / (2.0 * (1.0 - NU * NU));
        let theory = (3.0 * m * gravity / (4.0 * e_star * R.sqrt())).powf(2.0 / 3.0);
        assert!(
            (overlap - theory).abs() / theory < 0.01,
            "{overlap} vs {theory}"
        );
        assert!(w.grains.vel[0].norm() < 1e-6);
    }

    /// A grain with its rotation locked on a floor, gravity tilted by θ with tan θ = ratio μ.
    fn on_slope(ratio: f64, mu: f64) -> (World, f64) {
        let (mut w, theta) = rolling_on_slope(ratio * mu, mu);
        w.grains.inv_inertia[0] = 0.0;
        (w, theta)
    }

    #[test]
    fn coulomb_sticks_below_the_limit() {
        let (mut w, _) = on_slope(0.8, 0.5);
        w.run((0.05 / w.dt) as u64);
        let p = w.grains.pos[0];
        assert!(w.grains.vel[0].norm() < 1e-6, "{:?}", w.grains.vel[0]);
        // only the elastic creep of the tangential spring: far below a grain size
        assert!(p.x.abs() < 1e-5, "crept {} m", p.x);
    }

    #[test]
    fn coulomb_slides_above_the_limit_at_the_coulomb_rate() {
        let mu = 0.5;
        let (mut w, theta) = on_slope(1.2, mu);
        w.run((0.01 / w.dt) as u64);
        let (t1, v1) = (w.steps as f64 * w.dt, w.grains.vel[0].x);
        w.run((0.02 / w.dt) as u64);
        let (t2, v2) = (w.steps as f64 * w.dt, w.grains.vel[0].x);
        let accel = (v2 - v1) / (t2 - t1);
        let theory = 9.81 * (theta.sin() - mu * theta.cos());
        assert!(
            (accel - theory).abs() / theory < 0.01,
            "{accel} vs {theory}"
        );
    }

    /// A sphere on a slope (gravity tilted by θ), rotation free, starting at rest at its
    /// static overlap: returns the world and θ.
    fn rolling_on_slope(tan_theta: f64, mu: f64) -> (World, f64) {
        let theta = tan_theta.atan();
        let gravity = 9.81;
        let mut g = Grains::default();
        let m = RHO * 4.0 / 3.0 * std::f64::consts::PI * R.powi(3);
        let e_star = E / (2.0 * (1.0 - NU * NU));
        let rest = (3.0 * m * gravity * theta.cos() / (4.0 * e_star * R.sqrt())).powf(2.0 / 3.0);
        g.push(Vec3::new(0.0, 0.0, R - rest), R, RHO);
        let dt = 0.2 * t_max();
        let w = World::new(
            g,
            floor(),
            Vec3::new(gravity * theta.sin(), 0.0, -gravity * theta.cos()),
            dt,
            laws(beta_liggghts(0.5), mu),
            1e-4,
        );
        (w, theta)
    }

    /// Acceleration of the centre along the slope (m/s²) between 10 and 30 ms, and the
    /// final speed (m/s) and spin about y (rad/s).
    fn roll(w: &mut World) -> (f64, f64, f64) {
        w.run((0.01 / w.dt) as u64);
        let (t1, v1) = (w.steps as f64 * w.dt, w.grains.vel[0].x);
        w.run((0.02 / w.dt) as u64);
        let (t2, v2) = (w.steps as f64 * w.dt, w.grains.vel[0].x);
        ((v2 - v1) / (t2 - t1), v2, w.grains.omega[0].y)
    }

    /// Rolling without slip below tan θ = 3.5 μ: a = (5/7) g sin θ (the moment of inertia
    /// 2/5 m R² and the lever arm R take 2/7 of the pull) and ω = v / R. The torque, the
    /// lever arm and I all enter; every other slope test locks the rotation.
    #[test]
    fn a_sphere_rolls_down_a_slope_at_five_sevenths_g_sin_theta() {
        let mu = 0.5;
        let (mut w, theta) = rolling_on_slope(0.5 * 3.5 * mu, mu);
        let (a, v, omega) = roll(&mut w);
        let theory = 5.0 / 7.0 * 9.81 * theta.sin();
        assert!((a - theory).abs() / theory < 0.01, "{a} vs {theory}");
        // rolling: the contact point v + ω × (−R ẑ) is at rest, so ω_y R = v
        assert!(
            (omega * R - v).abs() / v < 0.01,
            "ω R = {}, v = {v}",
            omega * R
        );
    }

    /// Above tan θ = 3.5 μ the sphere slides while it rolls: a = g (sin θ − μ cos θ), and
    /// the spin grows at 5 μ g cos θ / (2 R).
    #[test]
    fn a_sphere_slides_down_a_steep_slope_at_the_coulomb_rate() {
        let mu = 0.2;
        let (mut w, theta) = rolling_on_slope(1.5 * 3.5 * mu, mu);
        let (a, v, omega) = roll(&mut w);
        let g = 9.81;
        let theory = g * (theta.sin() - mu * theta.cos());
        assert!((a - theory).abs() / theory < 0.01, "{a} vs {theory}");
        assert!(
            omega * R < 0.9 * v,
            "slipping: ω R = {} < v = {v}",
            omega * R
        );
        let t = w.steps as f64 * w.dt;
        let spin = 2.5 * mu * g * theta.cos() / R * t;
        assert!((omega - spin).abs() / spin < 0.02, "ω {omega} vs {spin}");
    }

    /// Zero crossings of a signal sampled every `dt`: the mean period, s.
    fn period(signal: &[f64], dt: f64) -> f64 {
        let crossings: Vec<usize> = (1..signal.len())
            .filter(|&k| signal[k - 1] < 0.0 && signal[k] >= 0.0)
            .collect();
        assert!(crossings.len() >= 3, "{} crossings", crossings.len());
        (crossings[crossings.len() - 1] - crossings[0]) as f64 * dt / (crossings.len() - 1) as f64
    }

    /// Mindlin's G*: a grain resting on the floor, undamped, rotation locked, oscillates
    /// tangentially at √(S_t / S_n) = √(4 G*/E*) = √(2(1−ν)/(2−ν)) of its normal frequency,
    /// 0.9075 at ν = 0.3. The paper's G* would give another ratio.
    #[test]
    fn tangential_over_normal_frequency_is_mindlins() {
        let oscillate = |kick: Vec3| {
            let mut g = Grains::default();
            let m = RHO * 4.0 / 3.0 * std::f64::consts::PI * R.powi(3);
            let e_star = E / (2.0 * (1.0 - NU * NU));
            let rest = (3.0 * m * 9.81 / (4.0 * e_star * R.sqrt())).powf(2.0 / 3.0);
            g.push(Vec3::new(0.0, 0.0, R - rest), R, RHO);
            g.inv_inertia[0] = 0.0;
            g.vel[0] = kick;
            let dt = 0.02 * t_max();
            let mut w = World::new(
                g,
                floor(),
                Vec3::new(0.0, 0.0, -9.81),
                dt,
                laws(0.0, 10.0),
                1e-4,
            );
            let mut trace = Vec::new();
            for _ in 0..40_000 {
                w.step();
                let v = w.grains.vel[0];
                trace.push(if kick.x != 0.0 { v.x } else { v.z });
            }
            period(&trace, dt)
        };
        let normal = oscillate(Vec3::new(0.0, 0.0, 1e-4));
        let tangential = oscillate(Vec3::new(1e-4, 0.0, 0.0));
        let ratio = normal / tangential; // frequency ratio t/n
        let theory = (2.0 * (1.0 - NU) / (2.0 - NU)).sqrt();
        assert!((theory - 0.9075).abs() < 1e-4);
        assert!((ratio - theory).abs() < 0.005, "{ratio} vs {theory}");
    }

    /// An oblique impact that slides throughout (Chung & Ooi 2011, test 6 regime), with e the
    /// rebound measured in the same impact; returns Δv_t / (μ (1 + e) v_n) and the spin
    /// check I Δω / (R m Δv_t).
    fn sliding_impact(restitution: f64) -> (f64, f64) {
        let (vn, vt, mu) = (0.2, 2.0, 0.3);
        let mut g = Grains::default();
        g.push(Vec3::new(0.0, 0.0, R + 1e-6), R, RHO);
        g.vel[0] = Vec3::new(vt, 0.0, -vn);
        let dt = 0.01 * t_max();
        let beta = if restitution == 1.0 {
            0.0
        } else {
            beta_exact(restitution)
        };
        let mut w = World::new(g, floor(), Vec3::ZERO, dt, laws(beta, mu), 1e-4);
        let mut touched = false;
        for _ in 0..1_000_000 {
            w.step();
            let in_contact = w.grains.pos[0].z < R;
            touched |= in_contact;
            if touched && !in_contact {
                break;
            }
        }
        assert!(touched);
        let v = w.grains.vel[0];
        let e = v.z / vn;
        assert!((e - restitution).abs() < 0.01, "rebound {e}");
        let dvt = vt - v.x;
        // I Δω = R × impulse: Δω_y = (5/2) Δv_t / R
        let spin = w.grains.omega[0].y / (2.5 * dvt / R);
        (dvt / (mu * (1.0 + e) * vn), spin)
    }

    /// Sliding throughout, the tangential impulse is μ times the normal one, so the centre's
    /// tangential velocity changes by Δv_t = μ (1 + e) v_n. Exact for an elastic impact; with
    /// damping, the normal force of this law (LIGGGHTS' `hertz` without `limitForce`) turns
    /// attractive just before separation, and Coulomb's μ |F_n| then adds twice that
    /// impulse: +1.6% at e = 0.9, +15% at e = 0.5 (measured), so those are bounded, not equal.
    #[test]
    fn a_sliding_oblique_impact_loses_mu_one_plus_e_vn() {
        let (elastic, spin) = sliding_impact(1.0);
        assert!((elastic - 1.0).abs() < 0.005, "e = 1: {elastic}");
        assert!((spin - 1.0).abs() < 0.005, "spin {spin}");
        let (e09, _) = sliding_impact(0.9);
        assert!((1.0..1.03).contains(&e09), "e = 0.9: {e09}");
        let (e05, _) = sliding_impact(0.5);
        assert!((1.0..1.2).contains(&e05) && e05 > e09, "e = 0.5: {e05}");
    }

    /// With e = 1 and μ = 0 nothing dissipates: in a closed box without gravity, the kinetic
    /// energy plus the Hertz elastic energy (8/15) E* √R* δ^{5/2} of every contact stays
    /// constant over thousands of collisions.
    #[test]
    fn energy_is_conserved_with_e_one_and_no_friction() {
        let side = 0.012;
        let mut walls = Vec::new();
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let mut n = [0.0; 3];
                n[axis] = -sign;
                let mut p = [0.0; 3];
                p[axis] = 0.5 * side * sign;
                walls.push(Wall {
                    point: Vec3::new(p[0], p[1], p[2]),
                    normal: Vec3::new(n[0], n[1], n[2]),
                });
            }
        }
        let mut g = Grains::default();
        let mut rng = crate::dem::bed::SplitMix64::salted(11);
        for ix in 0..3 {
            for iy in 0..3 {
                for iz in 0..3 {
                    let c = |i: i32| (i as f64 - 1.0) * 0.0038;
                    g.push(Vec3::new(c(ix), c(iy), c(iz)), R, RHO);
                    let k = g.len() - 1;
                    g.vel[k] = Vec3::new(
                        rng.next_f64() - 0.5,
                        rng.next_f64() - 0.5,
                        rng.next_f64() - 0.5,
                    ) * 0.4;
                }
            }
        }
        let dt = 0.1 * t_max();
        let mut w = World::new(g, walls.clone(), Vec3::ZERO, dt, laws(0.0, 0.0), 2e-4);
        let e_star = E / (2.0 * (1.0 - NU * NU));
        let energy = |w: &World| {
            let gr = &w.grains;
            let mut elastic = 0.0;
            for a in 0..gr.len() {
                for b in 0..a {
                    let d = 2.0 * R - (gr.pos[a] - gr.pos[b]).norm();
                    if d > 0.0 {
                        elastic += 8.0 / 15.0 * e_star * (0.5 * R).sqrt() * d.powf(2.5);
                    }
                }
                for wall in &walls {
                    let d = R - (gr.pos[a] - wall.point).dot(wall.normal);
                    if d > 0.0 {
                        elastic += 8.0 / 15.0 * e_star * R.sqrt() * d.powf(2.5);
                    }
                }
            }
            gr.kinetic_energy() + elastic
        };
        let by_id = |w: &World| {
            let mut v = vec![Vec3::ZERO; w.grains.len()];
            for (k, &id) in w.grains.id.iter().enumerate() {
                v[id as usize] = w.grains.vel[k];
            }
            v
        };
        let v_start = by_id(&w);
        let e0 = energy(&w);
        let mut worst: f64 = 0.0;
        for _ in 0..40 {
            w.run(1000);
            worst = worst.max((energy(&w) - e0).abs() / e0);
        }
        // collisions did happen: most grains changed velocity
        let changed = v_start
            .iter()
            .zip(by_id(&w))
            .filter(|(a, b)| (**a - *b).norm() > 0.1 * a.norm())
            .count();
        assert!(changed > 20, "only {changed} of 27 grains collided");
        assert!(worst < 2e-3, "energy drifted by {worst:e} of {e0:e} J");
    }
}
