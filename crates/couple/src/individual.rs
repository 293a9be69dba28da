//! Individual solid fractions: each particle's own phi_i for the drag closure, the lecture's
//! proposal ("use individual volume fractions", F_i = 3 pi mu d (u - v_i) F(phi_i, Re)) in
//! place of the solid fraction of the grid cell around it.
//!
//! phi_i is the solid fraction of particle i's surroundings: the volume of the other
//! particles inside the averaging sphere S_i of radius R about its centre, over the part of
//! S_i inside the domain,
//!
//!   phi_i = sum_{j != i} |B_j ∩ S_i| / |S_i ∩ domain|,
//!
//! with the lens volume of two spheres of radii R and r at distance s < R + r
//! (e.g. Weisstein, "Sphere-Sphere Intersection", MathWorld):
//!
//!   |B ∩ S| = pi (R + r - s)^2 (s^2 + 2 s r - 3 r^2 + 2 s R + 6 r R - 3 R^2) / (12 s),
//!
//! the smaller sphere whole where s <= |R - r|; periodic axes by the minimum image, walls by
//! cutting S_i with each wall plane (a spherical cap off per wall: exact against one wall,
//! the caps' overlap at an edge ignored). Leaving the particle itself out gives the right
//! limits: an isolated particle has phi_i = 0 (the closure's single-particle drag, where
//! a grid cell would give it V_p / V_cell), and for centres placed at random (a Poisson
//! field, overlaps allowed) the mean of phi_i is phi exactly, as the others lie independently
//! of particle i (tested; in a simple cubic lattice at phi = pi / 6, R = 3 r, phi_i is 1.5 %
//! low). Spheres that do not overlap keep their neighbours' centres at least 2 r away, so
//! in dilute random arrays phi_i reads low: its mean over random arrays of 54 spheres
//! (`granflow validate drag-study`'s, R = 3 r) is 0.073, 0.170, 0.279, 0.379 and 0.477 at
//! phi = 0.1 to 0.5 (-27 % to -5 %). Unlike a Voronoi cell (the measure of
//! `crate::compare`) it needs only the neighbours within R + r, found on a cell list: on
//! the Goldschmidt bed (24,750 spheres, one thread) it takes 15 ms per gas step, 0.6 us per
//! particle, four times the centre mapping, and the run 38 % longer.

use granflow_core::{Domain, Vec3};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Volume of the intersection of spheres of radii `big` and `small` whose centres are `s`
/// apart, m^3.
pub fn lens_volume(big: f64, small: f64, s: f64) -> f64 {
    let (r1, r2) = if big >= small {
        (big, small)
    } else {
        (small, big)
    };
    if s >= r1 + r2 {
        0.0
    } else if s <= r1 - r2 {
        4.0 / 3.0 * PI * r2.powi(3)
    } else {
        PI * (r1 + r2 - s).powi(2)
            * (s * s + 2.0 * s * r2 - 3.0 * r2 * r2 + 2.0 * s * r1 + 6.0 * r2 * r1 - 3.0 * r1 * r1)
            / (12.0 * s)
    }
}

/// Volume of a spherical cap of height `h` cut from a sphere of radius `r`, m^3.
fn cap(r: f64, h: f64) -> f64 {
    let h = h.clamp(0.0, 2.0 * r);
    PI * h * h * (3.0 * r - h) / 3.0
}

/// phi_i of every particle into `out` (see the module comment): averaging radius `radius_s`
/// (m), positions and radii of the particles in `domain`.
pub fn individual_solid_fraction(
    domain: &Domain,
    position: &[Vec3],
    radius: &[f64],
    radius_s: f64,
    out: &mut [f64],
) {
    let n = position.len();
    if n == 0 {
        return;
    }
    let r_max = radius.iter().fold(0.0f64, |m, &r| m.max(r));
    let reach = radius_s + r_max;
    let length = domain.length();
    // a cell list of cells at least `reach` wide (at least one cell per axis), and no more
    // cells than about four per particle: a sparse box gets wider cells
    let target = (4 * n).max(27) as f64;
    let mut width = reach;
    let count = |w: f64| -> [usize; 3] {
        std::array::from_fn(|a| ((length[a] / w).floor() as usize).clamp(1, 1 << 10))
    };
    while count(width).iter().map(|&c| c as f64).product::<f64>() > target {
        width *= 1.25;
    }
    let cells = count(width);
    let size: [f64; 3] = std::array::from_fn(|a| length[a] / cells[a] as f64);
    let cell_of = |x: Vec3| -> [usize; 3] {
        std::array::from_fn(|a| {
            let s = ((x[a] - domain.lo[a]) / size[a]).floor();
            (s.max(0.0) as usize).min(cells[a] - 1)
        })
    };
    let index = |c: [usize; 3]| c[0] + cells[0] * (c[1] + cells[1] * c[2]);
    let total = cells[0] * cells[1] * cells[2];
    // counting sort of the particles by cell: deterministic order
    let mut start = vec![0usize; total + 1];
    let home: Vec<usize> = position.iter().map(|&x| index(cell_of(x))).collect();
    for &c in &home {
        start[c + 1] += 1;
    }
    for c in 0..total {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut members = vec![0usize; n];
    for (p, &c) in home.iter().enumerate() {
        members[fill[c]] = p;
        fill[c] += 1;
    }
    let sphere = 4.0 / 3.0 * PI * radius_s.powi(3);
    out.par_iter_mut()
        .enumerate()
        .with_min_len(256)
        .for_each(|(i, phi)| {
            let xi = position[i];
            let ci = cell_of(xi);
            // neighbouring cells, each once (an axis of one or two cells has fewer)
            let range = |a: usize| -> ([usize; 3], usize) {
                let m = cells[a] as isize;
                let mut v = [0usize; 3];
                let mut k = 0;
                for d in -1..=1 {
                    let c = ci[a] as isize + d;
                    let c = if domain.periodic[a] {
                        c.rem_euclid(m)
                    } else if (0..m).contains(&c) {
                        c
                    } else {
                        continue;
                    } as usize;
                    if !v[..k].contains(&c) {
                        v[k] = c;
                        k += 1;
                    }
                }
                (v, k)
            };
            let ((rx, nx), (ry, ny), (rz, nz)) = (range(0), range(1), range(2));
            let reach2 = reach * reach;
            let mut solid = 0.0;
            for &cz in &rz[..nz] {
                for &cy in &ry[..ny] {
                    for &cx in &rx[..nx] {
                        let c = index([cx, cy, cz]);
                        for &j in &members[start[c]..start[c + 1]] {
                            if j == i {
                                continue;
                            }
                            let s2 = domain.separation(xi, position[j]).length_squared();
                            if s2 < reach2 {
                                solid += lens_volume(radius_s, radius[j], s2.sqrt());
                            }
                        }
                    }
                }
            }
            // the part of S_i inside the domain: a cap off per wall it crosses
            let mut inside = sphere;
            for a in 0..3 {
                if !domain.periodic[a] {
                    inside -= cap(radius_s, radius_s - (xi[a] - domain.lo[a]));
                    inside -= cap(radius_s, radius_s - (domain.hi[a] - xi[a]));
                }
            }
            *phi = solid / inside.max(1e-3 * sphere);
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    #[test]
    fn the_lens_volume_has_its_limits_and_matches_a_quadrature() {
        let (big, small) = (3.0, 1.0);
        assert_eq!(lens_volume(big, small, 4.0), 0.0);
        assert!((lens_volume(big, small, 1.5) - 4.0 / 3.0 * PI).abs() < 1e-12);
        // continuous at both ends of the overlap
        assert!(lens_volume(big, small, 4.0 - 1e-9) < 1e-12);
        assert!((lens_volume(big, small, 2.0 + 1e-9) - 4.0 / 3.0 * PI).abs() < 1e-6);
        // against a midpoint quadrature in slices along the centre line, to 1e-6
        for s in [2.3, 2.9, 3.5] {
            let m = 200_000;
            let (lo, hi) = (s - small, big.min(s + small));
            let h = (hi - lo) / m as f64;
            let v: f64 = (0..m)
                .map(|k| {
                    let z = lo + (k as f64 + 0.5) * h;
                    let a = (big * big - z * z).max(0.0);
                    let b = (small * small - (z - s).powi(2)).max(0.0);
                    PI * a.min(b) * h
                })
                .sum();
            let exact = lens_volume(big, small, s);
            assert!((v / exact - 1.0).abs() < 1e-6, "s {s}: {v} vs {exact}");
        }
    }

    #[test]
    fn random_centres_give_phi_on_average_and_a_lone_particle_zero() {
        // a Poisson field of spheres in a periodic box: E[phi_i] = phi; 4,000 spheres, R =
        // 3 r, phi = 0.2 and 0.4: the mean within 1 % (its sampling error is about 0.3 %)
        let r: f64 = 0.5e-3;
        let radius_s = 3.0 * r;
        for phi in [0.2, 0.4] {
            let n = 4000;
            let side = (n as f64 * 4.0 / 3.0 * PI * r.powi(3) / phi).cbrt();
            let domain = Domain::new(Vec3::ZERO, Vec3::splat(side), [true; 3]);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
            let x: Vec<Vec3> = (0..n)
                .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()) * side)
                .collect();
            let radius = vec![r; n];
            let mut out = vec![0.0; n];
            individual_solid_fraction(&domain, &x, &radius, radius_s, &mut out);
            let mean = out.iter().sum::<f64>() / n as f64;
            assert!((mean / phi - 1.0).abs() < 0.01, "phi {phi}: {mean}");
        }
        // one particle alone, and two just beyond each other's reach: phi_i = 0
        let domain = Domain::new(Vec3::ZERO, Vec3::splat(0.01), [true; 3]);
        let x = [
            Vec3::splat(0.005),
            Vec3::new(0.005 + 4.01 * r, 0.005, 0.005),
        ];
        let mut out = [1.0; 2];
        individual_solid_fraction(&domain, &x, &[r; 2], radius_s, &mut out);
        assert_eq!(out, [0.0, 0.0]);
    }

    #[test]
    fn a_wall_cuts_the_averaging_sphere() {
        // a simple cubic lattice of spacing 2 r filling a box with walls at z: a particle
        // against the floor sees the lattice above it only, and its phi_i counts just the
        // part of S_i inside the box; in the lattice's interior phi_i is the same for every
        // particle, and against the floor within 3 % of it (measured 2.2 % below: the cut
        // sphere samples another part of the lattice's structure)
        let r: f64 = 0.5e-3;
        let a = 2.0 * r;
        let m = 10;
        let side = m as f64 * a;
        let domain = Domain::new(Vec3::ZERO, Vec3::splat(side), [true, true, false]);
        let x: Vec<Vec3> = (0..m * m * m)
            .map(|c| {
                let (i, j, k) = (c % m, (c / m) % m, c / (m * m));
                Vec3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * a
            })
            .collect();
        let radius = vec![r; x.len()];
        let mut out = vec![0.0; x.len()];
        individual_solid_fraction(&domain, &x, &radius, 3.0 * r, &mut out);
        let interior = out[5 + m * (5 + m * 5)];
        // the lattice's pi / 6 within 2 % (measured 1.5 % low)
        assert!((interior / (PI / 6.0) - 1.0).abs() < 0.02, "{interior}");
        for k in 3..7 {
            let p = 2 + m * (7 + m * k);
            assert!(
                (out[p] - interior).abs() < 1e-12,
                "{} vs {interior}",
                out[p]
            );
        }
        let floor = out[5 + m * 5];
        assert!(
            (floor / interior - 1.0).abs() < 0.03,
            "{floor} vs {interior}"
        );
        // without the cut (the whole sphere's volume) the floor particle would read about
        // 30 % less
        let naive = floor * (1.0 - cap(3.0 * r, 2.5 * r) / (4.0 / 3.0 * PI * (3.0 * r).powi(3)));
        assert!(naive < 0.8 * interior, "{naive} vs {interior}");
    }
}
