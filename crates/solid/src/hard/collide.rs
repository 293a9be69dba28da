//! Instantaneous binary collisions: momentum and angular momentum about the contact point
//! are conserved; the normal relative velocity at contact is reversed and scaled by -e, the
//! tangential one by -beta (Walton 1993; Luding, Huthmann, McNamara & Zippelius 1998,
//! Phys. Rev. E 58, 3416, eqs. 2-5). beta = -1 is a smooth sphere (no tangential impulse),
//! beta = +1 perfectly rough; solid spheres have I = q m R^2 with q = 2/5.
//!
//! With n the unit vector from j to i, g = v_i - v_j - (R_i w_i + R_j w_j) x n the velocity
//! of i's surface relative to j's at the contact, and mu = m_i m_j / (m_i + m_j):
//!   impulse on i: P = -(1 + e) mu (g.n) n - (1 + beta) mu q / (1 + q) (g - (g.n) n),
//!   v_i += P / m_i, v_j -= P / m_j, w_i -= R_i n x P / I_i, w_j -= R_j n x P / I_j.
//!
//! Restitution may depend on the normal impact speed: constant e, or the viscoelastic law
//! e(v) = 1 - (1 - e_ref) (v / v_ref)^(1/5) of Brilliantov, Spahn, Hertzsch & Poeschel
//! (1996, Phys. Rev. E 53, 5382) to leading order, and elastic below a threshold speed
//! (as DynamO's ElasticV). The TC model (Luding & McNamara 1998, Granular Matter 1, 113)
//! makes a collision elastic when either partner collided less than t_c before, which
//! stops inelastic collapse.

use granflow_core::Vec3;

/// Shape factor of a solid sphere, I = q m R^2.
pub const Q_SPHERE: f64 = 0.4;

/// How the normal restitution depends on the impact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Restitution {
    Constant(f64),
    /// e = 1 - (1 - e_ref) (v_n / v_ref)^(1/5), at least 0
    Viscoelastic {
        e_ref: f64,
        v_ref: f64,
    },
}

/// Everything that decides the coefficients of one collision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionLaw {
    pub restitution: Restitution,
    /// collisions with a normal impact speed below this are elastic, m/s (0: never)
    pub elastic_below: f64,
    /// tangential restitution beta in [-1, 1]; None: smooth spheres without rotation
    pub tangential: Option<f64>,
}

impl CollisionLaw {
    pub const ELASTIC: CollisionLaw = CollisionLaw {
        restitution: Restitution::Constant(1.0),
        elastic_below: 0.0,
        tangential: None,
    };

    /// e for a normal impact speed `vn` (m/s, positive).
    #[inline(always)]
    pub fn normal(&self, vn: f64) -> f64 {
        if vn < self.elastic_below {
            return 1.0;
        }
        match self.restitution {
            Restitution::Constant(e) => e,
            Restitution::Viscoelastic { e_ref, v_ref } => {
                (1.0 - (1.0 - e_ref) * (vn / v_ref).powf(0.2)).max(0.0)
            }
        }
    }

    /// True when every collision conserves energy.
    pub fn is_elastic(&self) -> bool {
        matches!(self.restitution, Restitution::Constant(e) if e == 1.0)
            && self.tangential.is_none_or(|b| b.abs() == 1.0)
    }
}

/// Velocity change of a smooth-sphere collision, for i (the change for j is -dp / m_j).
///
/// `n` unit from j to i, `dv` = v_i - v_j, `mu` the reduced mass, `e` the restitution,
/// `separation_rate` the speed at which the contact distance grows (growing spheres; the
/// spheres then leave each other at least that fast). Returns the impulse on i, kg m/s.
#[inline(always)]
pub fn smooth_impulse(n: Vec3, dv: Vec3, mu: f64, e: f64, separation_rate: f64) -> Vec3 {
    let gn = dv.dot(n) - separation_rate;
    -(1.0 + e) * mu * gn * n
}

/// Impulse on i of a rough-sphere collision, kg m/s (see the module notes).
#[inline(always)]
pub fn rough_impulse(g: Vec3, n: Vec3, mu: f64, e: f64, beta: f64) -> Vec3 {
    let gn = g.dot(n);
    let gt = g - gn * n;
    -(1.0 + e) * mu * gn * n - (1.0 + beta) * mu * Q_SPHERE / (1.0 + Q_SPHERE) * gt
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn restitution_and_conservation_of_a_rough_collision() {
        let (mi, mj, ri, rj) = (1.3, 0.7, 0.6, 0.4);
        let (ii, ij) = (Q_SPHERE * mi * ri * ri, Q_SPHERE * mj * rj * rj);
        let n = Vec3::new(1.0, 2.0, -0.5).normalize();
        let (mut vi, mut vj) = (Vec3::new(-1.0, 0.3, 0.2), Vec3::new(0.5, -0.1, 0.9));
        let (mut wi, mut wj) = (Vec3::new(0.2, -3.0, 1.0), Vec3::new(-2.0, 0.5, 0.1));
        let contact =
            |vi: Vec3, vj: Vec3, wi: Vec3, wj: Vec3| vi - vj - (ri * wi + rj * wj).cross(n);
        let g0 = contact(vi, vj, wi, wj);
        let (e, beta) = (0.8, 0.35);
        let mu = mi * mj / (mi + mj);
        let p = rough_impulse(g0, n, mu, e, beta);
        // angular momentum about the origin, with the contact point on the line of centres
        let (xi, xj) = (Vec3::ZERO, -(ri + rj) * n);
        let ang = |vi: Vec3, vj: Vec3, wi: Vec3, wj: Vec3| {
            mi * xi.cross(vi) + mj * xj.cross(vj) + ii * wi + ij * wj
        };
        let (p0, l0) = (mi * vi + mj * vj, ang(vi, vj, wi, wj));
        vi += p / mi;
        vj -= p / mj;
        wi -= ri * n.cross(p) / ii;
        wj -= rj * n.cross(p) / ij;
        let g1 = contact(vi, vj, wi, wj);
        let (gn0, gn1) = (g0.dot(n), g1.dot(n));
        // normal: g.n -> -e g.n; tangential: g_t -> -beta g_t (to round-off)
        assert!((gn1 + e * gn0).abs() < 1e-14, "{gn1} {gn0}");
        let (gt0, gt1) = (g0 - gn0 * n, g1 - gn1 * n);
        assert!((gt1 + beta * gt0).length() < 1e-14, "{gt1} {gt0}");
        assert!((mi * vi + mj * vj - p0).length() < 1e-14);
        assert!((ang(vi, vj, wi, wj) - l0).length() < 1e-13);
    }

    #[test]
    fn viscoelastic_restitution_falls_with_speed() {
        let law = CollisionLaw {
            restitution: Restitution::Viscoelastic {
                e_ref: 0.9,
                v_ref: 1.0,
            },
            elastic_below: 1e-3,
            tangential: None,
        };
        assert_eq!(law.normal(1.0), 0.9);
        assert!(law.normal(0.1) > 0.9 && law.normal(10.0) < 0.9);
        // 1 - e grows as v^(1/5): 32x the speed doubles it
        assert!((1.0 - law.normal(32.0) - 0.2).abs() < 1e-12);
        assert_eq!(law.normal(1e-4), 1.0);
    }
}
