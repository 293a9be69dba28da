//! DEM against DNS (the lecture's "Comparison DEM/DNS"): each particle's resolved drag in a
//! random array against what an unresolved model would give it, F(phi_local, Re) with
//!
//! - phi_cell: the solid fraction of the CFD-DEM grid cell holding the particle's centre
//!   (cells of `cell_diameters` particle diameters, the box divided evenly), and
//! - phi_i: the particle's individual solid fraction V_p / V_i with V_i its Voronoi cell (the
//!   lecture's proposal, "use individual volume fractions").
//!
//! Both volumes are measured by sampling the periodic box on a regular lattice of points
//! (each point goes to the cell it lies in and to the nearest centre, minimum image), so the
//! result is deterministic; with about 20 points per diameter the sampled sphere volumes
//! are within 2 %.

use crate::closure::DragClosure;

/// Deviations of the resolved forces from a closure.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Comparison {
    /// (sum F_closure - sum F_dns) / sum F_dns: the closure's bias on the mean force
    pub mean_deviation: f64,
    /// fraction of particles whose |F_closure - F_dns| exceeds 0.25 F_dns
    pub over_25_percent: f64,
}

/// The closure's per-particle deviations with the grid-cell and the individual solid
/// fractions: (cell, individual).
#[allow(clippy::too_many_arguments)]
pub fn compare(
    closure: &dyn DragClosure,
    re: f64,
    centres: &[[f64; 3]],
    diameter: f64,
    side: f64,
    f_dns: &[f64],
    cell_diameters: f64,
    samples_per_side: usize,
) -> (Comparison, Comparison) {
    let n = centres.len();
    let cells = ((side / (cell_diameters * diameter)).round() as usize).max(1);
    let (phi_cell_of, phi_i) = solid_fractions(centres, diameter, side, cells, samples_per_side);
    let cell_of = |c: [f64; 3]| -> usize {
        let idx: [usize; 3] = std::array::from_fn(|a| {
            (((c[a] / side).rem_euclid(1.0) * cells as f64) as usize).min(cells - 1)
        });
        idx[0] + cells * (idx[1] + cells * idx[2])
    };
    let phi_cell: Vec<f64> = (0..n).map(|p| phi_cell_of[cell_of(centres[p])]).collect();
    (
        compare_with(closure, re, &phi_cell, f_dns),
        compare_with(closure, re, &phi_i, f_dns),
    )
}

/// The closure's deviations from the resolved forces with a given solid fraction per
/// particle (such as the sphere-averaged phi_i of [`crate::individual`]).
pub fn compare_with(closure: &dyn DragClosure, re: f64, phi: &[f64], f_dns: &[f64]) -> Comparison {
    let n = phi.len();
    let model: Vec<f64> = phi.iter().map(|&p| closure.drag(p, re)).collect();
    let total: f64 = f_dns.iter().sum();
    Comparison {
        mean_deviation: (model.iter().sum::<f64>() - total) / total,
        over_25_percent: (0..n)
            .filter(|&p| (model[p] - f_dns[p]).abs() > 0.25 * f_dns[p].abs())
            .count() as f64
            / n.max(1) as f64,
    }
}

/// (solid fraction of each grid cell, individual solid fraction of each particle).
pub fn solid_fractions(
    centres: &[[f64; 3]],
    diameter: f64,
    side: f64,
    cells: usize,
    samples_per_side: usize,
) -> (Vec<f64>, Vec<f64>) {
    use rayon::prelude::*;
    let n = centres.len();
    let m = samples_per_side;
    let h = side / m as f64;
    let r2 = 0.25 * diameter * diameter;
    let image = |d: f64| d - side * (d / side).round();
    // per z-plane of samples: (solid and total counts per grid cell, samples per particle)
    let planes: Vec<(Vec<u64>, Vec<u64>, Vec<u64>)> = (0..m)
        .into_par_iter()
        .map(|k| {
            let mut solid = vec![0u64; cells * cells * cells];
            let mut total = vec![0u64; cells * cells * cells];
            let mut owned = vec![0u64; n];
            let z = (k as f64 + 0.5) * h;
            for j in 0..m {
                let y = (j as f64 + 0.5) * h;
                for i in 0..m {
                    let x = (i as f64 + 0.5) * h;
                    let (mut best, mut nearest) = (f64::INFINITY, 0);
                    for (p, c) in centres.iter().enumerate() {
                        let d2 = image(x - c[0]).powi(2)
                            + image(y - c[1]).powi(2)
                            + image(z - c[2]).powi(2);
                        if d2 < best {
                            best = d2;
                            nearest = p;
                        }
                    }
                    owned[nearest] += 1;
                    let cell =
                        (i * cells / m) + cells * ((j * cells / m) + cells * (k * cells / m));
                    total[cell] += 1;
                    if best < r2 {
                        solid[cell] += 1;
                    }
                }
            }
            (solid, total, owned)
        })
        .collect();
    let mut solid = vec![0u64; cells * cells * cells];
    let mut total = vec![0u64; cells * cells * cells];
    let mut owned = vec![0u64; n];
    for (s, t, o) in planes {
        for c in 0..solid.len() {
            solid[c] += s[c];
            total[c] += t[c];
        }
        for p in 0..n {
            owned[p] += o[p];
        }
    }
    let phi_cell = solid
        .iter()
        .zip(&total)
        .map(|(&s, &t)| s as f64 / t.max(1) as f64)
        .collect();
    let vp = std::f64::consts::PI * diameter.powi(3) / 6.0;
    let sample_volume = h * h * h;
    let phi_i = owned
        .iter()
        .map(|&o| vp / (o.max(1) as f64 * sample_volume))
        .collect();
    (phi_cell, phi_i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voronoi_of_a_simple_cubic_lattice_is_its_cell() {
        // 8 spheres on a simple cubic lattice of spacing L/2: every Voronoi cell is (L/2)^3,
        // so phi_i is the lattice's solid fraction exactly, and so is every grid cell's
        let side = 4.0;
        let d = 1.2;
        let mut c = Vec::new();
        for k in 0..2 {
            for j in 0..2 {
                for i in 0..2 {
                    c.push([
                        1.0 + 2.0 * i as f64,
                        1.0 + 2.0 * j as f64,
                        1.0 + 2.0 * k as f64,
                    ]);
                }
            }
        }
        let (cell, ind) = solid_fractions(&c, d, side, 2, 64);
        let exact = std::f64::consts::PI * d.powi(3) / 6.0 / 8.0;
        for p in &ind {
            assert!((p / exact - 1.0).abs() < 1e-9, "{p} vs {exact}");
        }
        for p in &cell {
            // the sampled sphere volume: 1.6 % low at 19 points per diameter
            assert!((p / exact - 1.0).abs() < 0.02, "{p} vs {exact}");
        }
    }
}
