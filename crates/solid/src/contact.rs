//! Contact laws for soft spheres: normal spring-dashpot (linear or Hertzian) and a tangential
//! spring with history limited by Coulomb friction (Cundall & Strack, Geotechnique 29, 1979).
//!
//! Normal force on particle a (n points from b to a, overlap delta > 0, v_n = v_ab . n):
//! - linear:  F_n = (k delta - eta v_n) n, the lecture's F = -k delta n_ab - eta v_ab,n.
//!   With a restitution e given, eta = 2 beta sqrt(m_eff k), beta = -ln e / sqrt(pi^2 + ln^2 e),
//!   which gives exactly e = exp(-eta t_c / (2 m_eff)) and t_c = pi / sqrt(k/m_eff - (eta/2m_eff)^2)
//!   for every pair, whatever its effective mass (the contact ends when delta returns to 0,
//!   as in LAMMPS gran/hooke; the force is not clipped, so it turns slightly attractive at the end).
//! - Hertz: F_n = (4/3 E* sqrt(R* delta) delta - eta v_n) n with the damping of Tsuji et al.
//!   (Powder Technol. 71, 1992) in the form used by LIGGGHTS: eta = 2 sqrt(5/6) beta sqrt(S_n m_eff),
//!   S_n = 2 E* sqrt(R* delta); Mindlin tangential stiffness k_t = 8 G* sqrt(R* delta).
//!
//! Tangential force (as LAMMPS gran/hooke/history): the spring xi integrates the tangential
//! velocity of the contact point, is rotated into the current tangent plane every step, and
//! F_t = -(k_t xi + eta_t v_t) is capped at mu |F_n|; when it slides, xi is reset so that the
//! capped force is reproduced.
//!
//! The contact point sits in the middle of the overlap: lever arms a_a = R_a - delta/2 and
//! a_b = R_b - delta/2, so that the torques conserve total angular momentum exactly.

use crate::lanes::{F4, NormalLanes};
use granflow_core::Vec3;

/// The normal part of a contact law, monomorphised into the force loops (no dynamic dispatch).
pub trait NormalLaw: Sync + Send + Copy {
    /// Normal force magnitude along n (N, positive = repulsive) and the tangential spring
    /// stiffness (N/m) and damping (kg/s) at this overlap; `sqrt_m_eff` = sqrt(m_eff) (kg^1/2),
    /// passed in because the callers know it without a square root for equal masses.
    fn evaluate(&self, overlap: f64, v_n: f64, sqrt_m_eff: f64, r_eff: f64) -> NormalResponse;

    /// [`NormalLaw::evaluate`] for four contacts at once, lane by lane the same operations
    /// (so the same bits).
    fn evaluate_lanes(&self, overlap: F4, v_n: F4, sqrt_m_eff: F4, r_eff: F4) -> NormalLanes;

    /// Elastic energy stored at this overlap, J.
    fn elastic_energy(&self, overlap: f64, r_eff: f64) -> f64;
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalResponse {
    /// N
    pub force: f64,
    /// N/m
    pub tangential_stiffness: f64,
    /// kg/s
    pub tangential_damping: f64,
}

/// beta = -ln e / sqrt(pi^2 + ln^2 e): the damping ratio that gives restitution e.
pub fn damping_ratio_for_restitution(e: f64) -> f64 {
    if e >= 1.0 {
        return 0.0;
    }
    let l = e.ln();
    -l / (std::f64::consts::PI.powi(2) + l * l).sqrt()
}

/// How the linear dashpot is specified.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinearDamping {
    /// eta in kg/s, the same for every pair.
    Coefficient(f64),
    /// eta from the normal restitution coefficient, per pair (through m_eff). Holds beta.
    Restitution { restitution: f64, beta: f64 },
}

/// Linear spring-dashpot F_n = k delta - eta v_n.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearSpringDashpot {
    /// N/m
    pub stiffness: f64,
    pub damping: LinearDamping,
    /// k_t / k_n (2/7 is the usual choice: equal normal and tangential oscillation periods)
    pub tangential_stiffness_ratio: f64,
    /// eta_t / eta_n
    pub tangential_damping_ratio: f64,
    /// 2 beta sqrt(k) for restitution damping (0 otherwise), kg^1/2 / s
    eta_scale: f64,
}

impl LinearSpringDashpot {
    pub fn new(
        stiffness: f64,
        damping: LinearDamping,
        tangential_stiffness_ratio: f64,
        tangential_damping_ratio: f64,
    ) -> Self {
        let eta_scale = match damping {
            LinearDamping::Restitution { beta, .. } => 2.0 * beta * stiffness.sqrt(),
            LinearDamping::Coefficient(_) => 0.0,
        };
        LinearSpringDashpot {
            stiffness,
            damping,
            tangential_stiffness_ratio,
            tangential_damping_ratio,
            eta_scale,
        }
    }

    /// eta for a pair of effective mass `m_eff`, kg/s.
    pub fn eta(&self, m_eff: f64) -> f64 {
        self.eta_sqrt(m_eff.sqrt())
    }

    #[inline(always)]
    fn eta_sqrt(&self, sqrt_m_eff: f64) -> f64 {
        match self.damping {
            LinearDamping::Coefficient(eta) => eta,
            LinearDamping::Restitution { .. } => self.eta_scale * sqrt_m_eff,
        }
    }

    /// Analytic contact duration t_c = pi / omega, omega = sqrt(k/m - (eta/2m)^2), s.
    /// `None` when the contact is overdamped.
    pub fn contact_time(&self, m_eff: f64) -> Option<f64> {
        let w0sq = self.stiffness / m_eff;
        let g = self.eta(m_eff) / (2.0 * m_eff);
        let wsq = w0sq - g * g;
        (wsq > 0.0).then(|| std::f64::consts::PI / wsq.sqrt())
    }

    /// Analytic restitution e = exp(-eta t_c / (2 m_eff)).
    pub fn restitution(&self, m_eff: f64) -> Option<f64> {
        let tc = self.contact_time(m_eff)?;
        Some((-self.eta(m_eff) * tc / (2.0 * m_eff)).exp())
    }
}

impl NormalLaw for LinearSpringDashpot {
    #[inline(always)]
    fn evaluate(&self, overlap: f64, v_n: f64, sqrt_m_eff: f64, _r_eff: f64) -> NormalResponse {
        let eta = self.eta_sqrt(sqrt_m_eff);
        NormalResponse {
            force: self.stiffness * overlap - eta * v_n,
            tangential_stiffness: self.tangential_stiffness_ratio * self.stiffness,
            tangential_damping: self.tangential_damping_ratio * eta,
        }
    }

    #[inline(always)]
    fn evaluate_lanes(&self, overlap: F4, v_n: F4, sqrt_m_eff: F4, _r_eff: F4) -> NormalLanes {
        let eta = match self.damping {
            LinearDamping::Coefficient(eta) => F4::splat(eta),
            LinearDamping::Restitution { .. } => F4::splat(self.eta_scale) * sqrt_m_eff,
        };
        NormalLanes {
            force: F4::splat(self.stiffness) * overlap - eta * v_n,
            tangential_stiffness: F4::splat(self.tangential_stiffness_ratio * self.stiffness),
            tangential_damping: F4::splat(self.tangential_damping_ratio) * eta,
        }
    }

    fn elastic_energy(&self, overlap: f64, _r_eff: f64) -> f64 {
        0.5 * self.stiffness * overlap * overlap
    }
}

/// Hertz-Mindlin with Tsuji-type damping.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hertz {
    /// E* = 1 / (2 (1 - nu^2) / E) for two spheres of one material, Pa
    pub effective_modulus: f64,
    /// G* = E / (4 (2 - nu)(1 + nu)), Pa
    pub effective_shear_modulus: f64,
    /// beta from the restitution coefficient
    pub beta: f64,
    pub restitution: f64,
    /// eta_t / eta_n
    pub tangential_damping_ratio: f64,
}

impl Hertz {
    /// From Young's modulus E (Pa), Poisson ratio nu and restitution e; the same material
    /// on both sides (the wall counts as the same material).
    pub fn new(
        youngs_modulus: f64,
        poisson_ratio: f64,
        restitution: f64,
        tangential_damping_ratio: f64,
    ) -> Self {
        let e_star = youngs_modulus / (2.0 * (1.0 - poisson_ratio * poisson_ratio));
        let g_star = youngs_modulus / (4.0 * (2.0 - poisson_ratio) * (1.0 + poisson_ratio));
        Hertz {
            effective_modulus: e_star,
            effective_shear_modulus: g_star,
            beta: damping_ratio_for_restitution(restitution),
            restitution,
            tangential_damping_ratio,
        }
    }

    /// Elastic Hertz contact duration at impact speed v (Johnson, Contact Mechanics 1985, eq. 11.24):
    /// t_c = 2.868 (m*^2 / (R* E*^2 v))^(1/5), s.
    pub fn elastic_contact_time(&self, m_eff: f64, r_eff: f64, v: f64) -> f64 {
        2.868_265_699 * (m_eff * m_eff / (r_eff * self.effective_modulus.powi(2) * v)).powf(0.2)
    }
}

impl NormalLaw for Hertz {
    #[inline(always)]
    fn evaluate(&self, overlap: f64, v_n: f64, sqrt_m_eff: f64, r_eff: f64) -> NormalResponse {
        let root = (r_eff * overlap).sqrt();
        let s_n = 2.0 * self.effective_modulus * root;
        let k_t = 8.0 * self.effective_shear_modulus * root;
        const TWO_SQRT_FIVE_SIXTHS: f64 = 1.825_741_858_350_553_7;
        let eta = TWO_SQRT_FIVE_SIXTHS * self.beta * s_n.sqrt() * sqrt_m_eff;
        NormalResponse {
            force: 4.0 / 3.0 * self.effective_modulus * root * overlap - eta * v_n,
            tangential_stiffness: k_t,
            tangential_damping: self.tangential_damping_ratio
                * TWO_SQRT_FIVE_SIXTHS
                * self.beta
                * k_t.sqrt()
                * sqrt_m_eff,
        }
    }

    #[inline(always)]
    fn evaluate_lanes(&self, overlap: F4, v_n: F4, sqrt_m_eff: F4, r_eff: F4) -> NormalLanes {
        let root = (r_eff * overlap).sqrt();
        let s_n = F4::splat(2.0 * self.effective_modulus) * root;
        let k_t = F4::splat(8.0 * self.effective_shear_modulus) * root;
        const TWO_SQRT_FIVE_SIXTHS: f64 = 1.825_741_858_350_553_7;
        let eta = F4::splat(TWO_SQRT_FIVE_SIXTHS * self.beta) * s_n.sqrt() * sqrt_m_eff;
        NormalLanes {
            force: F4::splat(4.0 / 3.0 * self.effective_modulus) * root * overlap - eta * v_n,
            tangential_stiffness: k_t,
            tangential_damping: F4::splat(
                self.tangential_damping_ratio * TWO_SQRT_FIVE_SIXTHS * self.beta,
            ) * k_t.sqrt()
                * sqrt_m_eff,
        }
    }

    fn elastic_energy(&self, overlap: f64, r_eff: f64) -> f64 {
        8.0 / 15.0 * self.effective_modulus * r_eff.sqrt() * overlap.powf(2.5)
    }
}

/// The normal law chosen in a case file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ContactModel {
    Linear(LinearSpringDashpot),
    Hertz(Hertz),
}

/// Geometry and kinematics of one contact, from the point of view of particle a.
#[derive(Debug, Clone, Copy)]
pub struct ContactKinematics {
    /// unit normal from b to a
    pub normal: Vec3,
    /// m, > 0
    pub overlap: f64,
    /// velocity of a's contact point relative to b's, m/s
    pub relative_velocity: Vec3,
    /// sqrt(m_eff), kg^1/2
    pub sqrt_m_eff: f64,
    /// m
    pub r_eff: f64,
}

/// Force on a (N) and the tangential part of it, for one contact; updates the spring `xi` (m).
#[inline(always)]
pub fn contact_force<L: NormalLaw>(
    law: &L,
    friction: f64,
    c: &ContactKinematics,
    xi: &mut Vec3,
    dt: f64,
) -> (Vec3, Vec3) {
    let n = c.normal;
    let v_n = c.relative_velocity.dot(n);
    let resp = law.evaluate(c.overlap, v_n, c.sqrt_m_eff, c.r_eff);
    let f_normal = resp.force * n;
    if friction <= 0.0 {
        return (f_normal, Vec3::ZERO);
    }
    let v_t = c.relative_velocity - v_n * n;
    let mut s = *xi + v_t * dt;
    let nonzero = s != Vec3::ZERO;
    s -= s.dot(n) * n;
    let kt = resp.tangential_stiffness;
    let damp = resp.tangential_damping * v_t;
    let mut f_t = -(kt * s + damp);
    let ft_sq = f_t.length_squared();
    let limit = friction * resp.force.abs();
    if ft_sq > limit * limit {
        if nonzero && kt > 0.0 {
            let scale = limit / ft_sq.sqrt();
            s = scale * (s + damp / kt) - damp / kt;
            f_t *= scale;
        } else {
            f_t = Vec3::ZERO;
        }
    }
    *xi = s;
    (f_normal + f_t, f_t)
}

/// The peer benchmark's linear law (../shared/peers/dem/: kn = 1000 N/m, e = 0.9,
/// kt = 2/7 kn, gamma_t = gamma_n / 2), for tests.
#[cfg(test)]
pub(crate) fn peer_linear_law() -> LinearSpringDashpot {
    LinearSpringDashpot::new(
        1000.0,
        LinearDamping::Restitution {
            restitution: 0.9,
            beta: damping_ratio_for_restitution(0.9),
        },
        2.0 / 7.0,
        0.5,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// beta for e = 0.9 reproduces the benchmark's gamma_n = 2620.351748 1/s for m_eff = m/2
    /// (../shared/peers/dem/params.py: gamma_n = 2 omega_0 (-ln e)/sqrt(pi^2 + ln^2 e)).
    #[test]
    fn restitution_damping_matches_peer_parameters() {
        let m = 2500.0 * std::f64::consts::PI / 6.0 * 1e-9;
        let law = peer_linear_law();
        let gamma = law.eta(m / 2.0) / (m / 2.0);
        assert!((gamma - 2620.351748).abs() < 1e-5, "{gamma}");
        let tc = law.contact_time(m / 2.0).unwrap();
        assert!((tc / 8.0417e-5 - 1.0).abs() < 1e-4, "{tc}");
        assert!((law.restitution(m).unwrap() - 0.9).abs() < 1e-12);
    }
}
