//! Grain state as a structure of arrays: one flat `Vec` per quantity, indexed by grain.
//!
//! Spheres of one material: mass m = ρ (4/3) π R³, moment of inertia I = (2/5) m R².
//! Grains are reordered along the cell grid at neighbour-list rebuilds for cache locality;
//! `id` keeps each grain's identity across reorderings.

use super::vec3::Vec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// All grains of a simulation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Grains {
    /// Centre positions, m.
    pub pos: Vec<Vec3>,
    /// Velocities, m/s.
    pub vel: Vec<Vec3>,
    /// Angular velocities, rad/s.
    pub omega: Vec<Vec3>,
    /// Total force of the last force pass (contacts + gravity), N.
    pub force: Vec<Vec3>,
    /// Total torque of the last force pass, N·m.
    pub torque: Vec<Vec3>,
    /// Radii, m.
    pub radius: Vec<f64>,
    /// Masses, kg.
    pub mass: Vec<f64>,
    /// 1/m, 1/kg.
    pub inv_mass: Vec<f64>,
    /// 1/I, 1/(kg·m²); 0 locks the rotation (tests use this).
    pub inv_inertia: Vec<f64>,
    /// Identity of each grain, stable across reorderings.
    pub id: Vec<u32>,
}

impl Grains {
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Adds a grain at rest of radius `radius` (m) and material density `density` (kg/m³).
    pub fn push(&mut self, pos: Vec3, radius: f64, density: f64) {
        let mass = density * 4.0 / 3.0 * PI * radius.powi(3);
        let inertia = 0.4 * mass * radius * radius;
        self.id.push(self.pos.len() as u32);
        self.pos.push(pos);
        self.vel.push(Vec3::ZERO);
        self.omega.push(Vec3::ZERO);
        self.force.push(Vec3::ZERO);
        self.torque.push(Vec3::ZERO);
        self.radius.push(radius);
        self.mass.push(mass);
        self.inv_mass.push(1.0 / mass);
        self.inv_inertia.push(1.0 / inertia);
    }

    /// Reorders every array so that new grain k is old grain `order[k]`.
    pub fn permute(&mut self, order: &[u32]) {
        fn apply<T: Copy + Send + Sync>(v: &mut Vec<T>, order: &[u32]) {
            let old = std::mem::take(v);
            *v = order.iter().map(|&k| old[k as usize]).collect();
        }
        apply(&mut self.pos, order);
        apply(&mut self.vel, order);
        apply(&mut self.omega, order);
        apply(&mut self.force, order);
        apply(&mut self.torque, order);
        apply(&mut self.radius, order);
        apply(&mut self.mass, order);
        apply(&mut self.inv_mass, order);
        apply(&mut self.inv_inertia, order);
        apply(&mut self.id, order);
    }

    /// Translational plus rotational kinetic energy of grain k, J.
    fn grain_kinetic_energy(&self, k: usize) -> f64 {
        let rot = if self.inv_inertia[k] > 0.0 {
            self.omega[k].norm2() / self.inv_inertia[k]
        } else {
            0.0
        };
        0.5 * (self.mass[k] * self.vel[k].norm2() + rot)
    }

    /// Translational plus rotational kinetic energy, J (summed in grain order).
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.len()).map(|k| self.grain_kinetic_energy(k)).sum()
    }

    /// The share of the kinetic energy in the motion of the centre of mass, M v_cm² / 2 over
    /// E_kin (0 when nothing moves): near 1 when the whole bed moves as one, e.g. bouncing on
    /// the floor with periodic sides.
    pub fn centre_of_mass_share(&self) -> f64 {
        let (mut momentum, mut mass) = (Vec3::ZERO, 0.0);
        for k in 0..self.len() {
            momentum += self.vel[k] * self.mass[k];
            mass += self.mass[k];
        }
        let total = self.kinetic_energy();
        if total > 0.0 && mass > 0.0 {
            0.5 * momentum.norm2() / mass / total
        } else {
            0.0
        }
    }

    /// For each n of `ns`, the share of the kinetic energy that the n most energetic grains
    /// hold (0 when nothing moves): how concentrated the motion is, e.g. in a settle's tail.
    pub fn kinetic_energy_shares(&self, ns: &[usize]) -> Vec<f64> {
        let mut e: Vec<f64> = (0..self.len())
            .map(|k| self.grain_kinetic_energy(k))
            .collect();
        e.sort_unstable_by(|a, b| b.total_cmp(a));
        let total: f64 = e.iter().sum();
        ns.iter()
            .map(|&n| {
                if total > 0.0 {
                    e[..n.min(e.len())].iter().sum::<f64>() / total
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Potential energy Σ m g (z − R) above the floor z = 0, J, for gravity `g` (m/s²).
    pub fn potential_energy(&self, g: f64) -> f64 {
        (0..self.len())
            .map(|k| self.mass[k] * g * (self.pos[k].z - self.radius[k]).max(0.0))
            .sum()
    }

    /// Total volume of the grains, m³.
    pub fn volume(&self) -> f64 {
        self.radius.iter().map(|r| 4.0 / 3.0 * PI * r.powi(3)).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn energy_shares_rank_the_grains_by_their_kinetic_energy() {
        let mut g = Grains::default();
        for k in 0..3 {
            g.push(Vec3::new(k as f64, 0.0, 1.0), 0.001, 1500.0);
        }
        assert_eq!(g.kinetic_energy_shares(&[1, 3]), vec![0.0, 0.0], "at rest");
        // grain 2 moves at √3 times grain 0's speed (3 E0), grain 1 spins with grain 0's
        // E0: 3/5 of the total for the first, 4/5 for the first two
        g.vel[0] = Vec3::new(1.0, 0.0, 0.0);
        g.vel[2] = Vec3::new(0.0, 3f64.sqrt(), 0.0);
        let e0 = 0.5 * g.mass[0];
        g.omega[1] = Vec3::new(0.0, 0.0, (2.0 * e0 * g.inv_inertia[1]).sqrt());
        let s = g.kinetic_energy_shares(&[1, 2, 3, 10]);
        let expect = [0.6, 0.8, 1.0, 1.0];
        for (got, want) in s.iter().zip(expect) {
            assert!((got - want).abs() < 1e-12, "{s:?}");
        }
        assert!((g.kinetic_energy() - 5.0 * e0).abs() < 1e-12 * e0);
    }

    #[test]
    fn the_centre_of_mass_share_separates_moving_together_from_moving_apart() {
        let mut g = Grains::default();
        for k in 0..2 {
            g.push(Vec3::new(k as f64, 0.0, 1.0), 0.001, 1500.0);
        }
        assert_eq!(g.centre_of_mass_share(), 0.0, "at rest");
        let v = Vec3::new(0.0, 0.0, 0.01);
        g.vel = vec![v, v];
        assert!((g.centre_of_mass_share() - 1.0).abs() < 1e-12, "together");
        g.vel[1] = v * -1.0;
        assert!(g.centre_of_mass_share().abs() < 1e-12, "apart");
        // one moving, one at rest: M (v/2)² / 2 over m v² / 2 = 1/2; a spin adds energy, not
        // momentum
        g.vel[1] = Vec3::ZERO;
        assert!((g.centre_of_mass_share() - 0.5).abs() < 1e-12);
        g.omega[1] = Vec3::new(1.0, 0.0, 0.0);
        assert!(g.centre_of_mass_share() < 0.5);
    }
}
