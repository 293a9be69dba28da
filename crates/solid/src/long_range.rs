//! Long-range pair forces with a cutoff, added to the contact force of the lecture
//! (F_ab = F_coll + F_el + F_coh).
//!
//! Electrostatic (Coulomb): on particle a, with n the unit vector from b to a and r the centre
//! distance, F_a = q_a q_b / (4 pi eps r^2) n (like charges repel), zero for r > r_c.
//! This is the lecture's F_el = -q_a q_b/(4 pi eps R_ab^2) n_ab with n_ab pointing from a to b.
//! Potential energy U = q_a q_b / (4 pi eps r) inside the cutoff (not shifted).
//!
//! Van der Waals (Hamaker 1937, Derjaguin approximation for two spheres, Israelachvili,
//! Intermolecular and Surface Forces, eq. 13.11): attraction along -n of magnitude
//! F = A R* / (6 S^2), R* = R_a R_b / (R_a + R_b) (R* = R_a against a plane wall), S the surface
//! gap clamped below at the minimum separation S_0 (about 0.4 nm), so that the force stays
//! finite in contact, and zero for S > S_c. For equal spheres of diameter d, R* = d/4 and
//! F = A d / (24 S^2). Potential U = -A R* / (6 S) for S >= S_0 and -A R*/(6 S_0) (2 - S/S_0)
//! below it, the integral of the clamped force.

use granflow_core::Vec3;

/// Coulomb interaction between charged spheres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coulomb {
    /// 1 / (4 pi eps), N m^2 / C^2
    pub coulomb_constant: f64,
    /// centre-distance cutoff, m
    pub cutoff: f64,
}

impl Coulomb {
    /// Force on a (N) given the separation vector d = x_a - x_b and its length r.
    #[inline(always)]
    pub fn force(&self, qa: f64, qb: f64, d: Vec3, r: f64) -> Vec3 {
        if r > self.cutoff || qa == 0.0 || qb == 0.0 {
            return Vec3::ZERO;
        }
        let k = self.coulomb_constant * qa * qb / (r * r * r);
        k * d
    }

    /// Pair potential, J.
    pub fn energy(&self, qa: f64, qb: f64, r: f64) -> f64 {
        if r > self.cutoff {
            0.0
        } else {
            self.coulomb_constant * qa * qb / r
        }
    }
}

/// Van der Waals cohesion with a Hamaker constant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VanDerWaals {
    /// Hamaker constant A, J
    pub hamaker: f64,
    /// S_0, m
    pub min_separation: f64,
    /// S_c: the force is zero for surface gaps above this, m
    pub cutoff: f64,
}

impl VanDerWaals {
    /// Attractive force magnitude (N) at surface gap `gap` (m; negative in contact).
    #[inline(always)]
    pub fn magnitude(&self, gap: f64, r_eff: f64) -> f64 {
        if gap > self.cutoff {
            return 0.0;
        }
        let s = gap.max(self.min_separation);
        self.hamaker * r_eff / (6.0 * s * s)
    }

    /// Potential energy, J (zero beyond the cutoff; not shifted).
    pub fn energy(&self, gap: f64, r_eff: f64) -> f64 {
        if gap > self.cutoff {
            return 0.0;
        }
        let s0 = self.min_separation;
        if gap >= s0 {
            -self.hamaker * r_eff / (6.0 * gap)
        } else {
            -self.hamaker * r_eff / (6.0 * s0) * (2.0 - gap / s0)
        }
    }
}

/// The long-range forces active in a run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LongRange {
    pub coulomb: Option<Coulomb>,
    pub van_der_waals: Option<VanDerWaals>,
}

impl LongRange {
    pub fn is_active(&self) -> bool {
        self.coulomb.is_some() || self.van_der_waals.is_some()
    }

    /// How far beyond touching (surface gap, m) a pair of radii sum `rsum` can still interact.
    pub fn reach(&self, rsum: f64) -> f64 {
        let mut reach: f64 = 0.0;
        if let Some(c) = self.coulomb {
            reach = reach.max(c.cutoff - rsum);
        }
        if let Some(v) = self.van_der_waals {
            reach = reach.max(v.cutoff);
        }
        reach
    }
}
