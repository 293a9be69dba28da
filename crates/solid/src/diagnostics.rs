//! Whole-system diagnostics: energies, momenta, wall loads. Reductions run over fixed chunks
//! and are summed in order, so they are bit-identical for any thread count.

use crate::contact::{ContactModel, NormalLaw};
use crate::dem::{Dem, PASS_CHUNK};
use granflow_core::Vec3;
use rayon::prelude::*;

/// Energy budget, J.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Energies {
    /// sum 1/2 m v^2
    pub kinetic: f64,
    /// sum 1/2 I w^2
    pub rotational: f64,
    /// -sum m g . x
    pub gravitational: f64,
    /// springs of the contacts (normal and tangential), particle pairs and walls
    pub elastic: f64,
    /// Coulomb and van der Waals pair potentials
    pub long_range: f64,
}

impl Energies {
    pub fn total(&self) -> f64 {
        self.kinetic + self.rotational + self.gravitational + self.elastic + self.long_range
    }
}

/// Sum of `f(i)` over 0..n in fixed chunks, added in chunk order: the same bits for any
/// thread count.
fn chunked<T, F>(n: usize, f: F) -> T
where
    T: std::iter::Sum<T> + Copy + Send,
    F: Fn(usize) -> T + Sync,
{
    let parts: Vec<T> = (0..n.div_ceil(PASS_CHUNK))
        .into_par_iter()
        .map(|c| {
            (c * PASS_CHUNK..((c + 1) * PASS_CHUNK).min(n))
                .map(&f)
                .sum()
        })
        .collect();
    parts.into_iter().sum()
}

fn chunked_sum<F: Fn(usize) -> f64 + Sync>(n: usize, f: F) -> f64 {
    chunked(n, f)
}

fn chunked_vec_sum<F: Fn(usize) -> Vec3 + Sync>(n: usize, f: F) -> Vec3 {
    chunked(n, f)
}

/// Translational kinetic energy sum 1/2 m v^2, J (LAMMPS `ke`).
pub fn kinetic_energy(dem: &Dem) -> f64 {
    let p = &dem.particles;
    chunked_sum(p.len(), |i| {
        0.5 * p.mass[i] * p.velocity[i].length_squared()
    })
}

/// Rotational kinetic energy sum 1/2 I w^2, J.
pub fn rotational_energy(dem: &Dem) -> f64 {
    let p = &dem.particles;
    chunked_sum(p.len(), |i| {
        0.5 * p.inertia[i] * p.omega[i].length_squared()
    })
}

/// The full energy budget at the current state.
pub fn energies(dem: &Dem) -> Energies {
    let p = &dem.particles;
    let n = p.len();
    let g = dem.settings.gravity;
    let mut e = Energies {
        kinetic: kinetic_energy(dem),
        rotational: rotational_energy(dem),
        gravitational: chunked_sum(n, |i| -p.mass[i] * g.dot(p.position[i])),
        ..Default::default()
    };
    let (elastic, long_range) = match dem.settings.contact {
        ContactModel::Linear(l) => pair_energies(dem, &l),
        ContactModel::Hertz(h) => pair_energies(dem, &h),
    };
    e.elastic = elastic;
    e.long_range = long_range;
    e
}

fn tangential_stiffness<L: NormalLaw>(law: &L, overlap: f64, r_eff: f64, m_eff: f64) -> f64 {
    law.evaluate(overlap, 0.0, m_eff.sqrt(), r_eff)
        .tangential_stiffness
}

fn pair_energies<L: NormalLaw>(dem: &Dem, law: &L) -> (f64, f64) {
    let p = &dem.particles;
    let list = &dem.list;
    let domain = dem.settings.domain;
    let lr = dem.settings.long_range;
    let n = p.len();
    let mut elastic = chunked_sum(n, |i| {
        let mut e = 0.0;
        for k in list.row(i) {
            let j = list.neighbours[k] as usize;
            let r = domain.separation(p.position[i], p.position[j]).length();
            let overlap = p.radius[i] + p.radius[j] - r;
            if overlap > 0.0 {
                let r_eff = p.radius[i] * p.radius[j] / (p.radius[i] + p.radius[j]);
                let m_eff = p.mass[i] * p.mass[j] / (p.mass[i] + p.mass[j]);
                e += law.elastic_energy(overlap, r_eff);
                e += 0.5
                    * tangential_stiffness(law, overlap, r_eff, m_eff)
                    * list.shear[k].length_squared();
            }
        }
        e
    });
    for (wall, wc) in dem.walls.iter().zip(&dem.wall_contacts) {
        let point = wall.point_at(dem.time);
        for (k, &i) in wc.candidates.iter().enumerate() {
            let i = i as usize;
            let overlap = p.radius[i] - (p.position[i] - point).dot(wall.normal);
            if overlap > 0.0 {
                elastic += law.elastic_energy(overlap, p.radius[i]);
                elastic += 0.5
                    * tangential_stiffness(law, overlap, p.radius[i], p.mass[i])
                    * wc.shear[k].length_squared();
            }
        }
    }
    let long = if lr.is_active() {
        chunked_sum(n, |i| {
            let mut e = 0.0;
            for k in list.row(i) {
                let j = list.neighbours[k] as usize;
                let r = domain.separation(p.position[i], p.position[j]).length();
                if let Some(c) = lr.coulomb {
                    e += c.energy(p.charge[i], p.charge[j], r);
                }
                if let Some(v) = lr.van_der_waals {
                    let rsum = p.radius[i] + p.radius[j];
                    e += v.energy(r - rsum, p.radius[i] * p.radius[j] / rsum);
                }
            }
            e
        })
    } else {
        0.0
    };
    (elastic, long)
}

/// Total linear momentum sum m v, kg m/s.
pub fn linear_momentum(dem: &Dem) -> Vec3 {
    let p = &dem.particles;
    chunked_vec_sum(p.len(), |i| p.mass[i] * p.velocity[i])
}

/// Total angular momentum about the origin, orbital plus spin: sum m x cross v + I w, kg m^2/s.
pub fn angular_momentum(dem: &Dem) -> Vec3 {
    let p = &dem.particles;
    chunked_vec_sum(p.len(), |i| {
        p.mass[i] * p.position[i].cross(p.velocity[i]) + p.inertia[i] * p.omega[i]
    })
}

/// Spin angular momentum sum I w, kg m^2/s.
pub fn spin_angular_momentum(dem: &Dem) -> Vec3 {
    let p = &dem.particles;
    chunked_vec_sum(p.len(), |i| p.inertia[i] * p.omega[i])
}

/// Largest speed, m/s.
pub fn max_speed(dem: &Dem) -> f64 {
    dem.particles
        .velocity
        .par_iter()
        .map(|v| v.length())
        .reduce(|| 0.0, f64::max)
}
