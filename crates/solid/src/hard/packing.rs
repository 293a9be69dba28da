//! Dense random packings by the Lubachevsky-Stillinger algorithm (Lubachevsky & Stillinger
//! 1990, J. Stat. Phys. 60, 561; Donev, Torquato & Stillinger 2005, J. Comput. Phys. 202,
//! 737): points placed at random grow into spheres during an event-driven run, all radii in
//! proportion, R_i(t) = a_i (s_0 + gamma t), until the target solid fraction is reached.
//! A collision of growing spheres sends them apart at least as fast as their contact
//! distance grows (see [`super::collide::smooth_impulse`]), which heats the system; the
//! velocities are rescaled to the set temperature after every N collisions.
//!
//! The growth rate is given dimensionless, kappa = (d sigma / dt) / sqrt(T), with sigma the
//! mean diameter and T = <|v|^2>/3 the temperature (m^2/s^2): slow growth (kappa ~ 1e-3)
//! equilibrates on the way and crystallises above phi ~ 0.55; fast growth (kappa ~ 0.1)
//! jams early, near 0.64 at the fastest (random close packing).

use super::{Body, HardSphereSettings, HardSpheres};
use crate::walls::PlaneWall;
use granflow_core::{Error, Result, Vec3};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// What a packing run reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PackingReport {
    pub solid_fraction: f64,
    pub collisions: u64,
    /// smallest gap between two spheres over their contact distance (>= 0: no overlap)
    pub min_gap: f64,
    /// simulated time of the growth, s
    pub time: f64,
}

/// Random points for spheres of radii `radius * scale`, none overlapping each other or
/// the non-periodic faces of the box; the start of a packing. O(N) with a hash grid.
pub fn random_start(
    settings: &HardSphereSettings,
    radius: &[f64],
    scale: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> Result<Vec<Vec3>> {
    let d = &settings.domain;
    let len = d.length();
    let rmax = radius.iter().copied().fold(0.0, f64::max) * scale;
    let width = (2.0 * rmax).max(1e-300);
    let n = [0, 1, 2].map(|k| ((len[k] / width).floor() as usize).max(1));
    let w = Vec3::new(
        len.x / n[0] as f64,
        len.y / n[1] as f64,
        len.z / n[2] as f64,
    );
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); n[0] * n[1] * n[2]];
    let mut x: Vec<Vec3> = Vec::with_capacity(radius.len());
    for (i, &a) in radius.iter().enumerate() {
        let r = a * scale;
        let mut placed = false;
        for _ in 0..10_000 {
            let mut p = Vec3::ZERO;
            for k in 0..3 {
                let (lo, hi) = if d.periodic[k] {
                    (d.lo[k], d.hi[k])
                } else {
                    (d.lo[k] + r, d.hi[k] - r)
                };
                if hi <= lo {
                    return Err(Error::input(
                        "domain",
                        format!("{:e} m", len[k]),
                        "narrower than a sphere",
                    ));
                }
                p[k] = rng.random_range(lo..hi);
            }
            let c = [0, 1, 2].map(|k| (((p[k] - d.lo[k]) / w[k]) as usize).min(n[k] - 1));
            let mut free = true;
            'scan: for dz in -1i64..=1 {
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let mut cc = [0usize; 3];
                        for (k, o) in [dx, dy, dz].into_iter().enumerate() {
                            let m = c[k] as i64 + o;
                            let nk = n[k] as i64;
                            cc[k] = if d.periodic[k] {
                                m.rem_euclid(nk) as usize
                            } else if m < 0 || m >= nk {
                                usize::MAX
                            } else {
                                m as usize
                            };
                        }
                        if cc.contains(&usize::MAX) {
                            continue;
                        }
                        for &j in &grid[(cc[2] * n[1] + cc[1]) * n[0] + cc[0]] {
                            let s = d.separation(p, x[j as usize]);
                            let sigma = r + radius[j as usize] * scale;
                            if s.length_squared() < sigma * sigma {
                                free = false;
                                break 'scan;
                            }
                        }
                    }
                }
            }
            if free {
                grid[(c[2] * n[1] + c[1]) * n[0] + c[0]].push(i as u32);
                x.push(p);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(Error::input(
                "particles",
                radius.len(),
                "random placement found no room: lower the starting solid fraction",
            ));
        }
    }
    Ok(x)
}

/// Velocities drawn from the Maxwell-Boltzmann distribution at temperature `temperature`
/// (m^2/s^2), then shifted to zero total momentum and scaled to exactly that temperature.
pub fn maxwell_velocities(
    mass: &[f64],
    temperature: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> Vec<Vec3> {
    let mut gauss = || {
        // Box-Muller
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let mean_mass = mass.iter().sum::<f64>() / mass.len().max(1) as f64;
    let mut v: Vec<Vec3> = mass
        .iter()
        .map(|&m| {
            let s = (temperature * mean_mass / m).sqrt();
            Vec3::new(gauss(), gauss(), gauss()) * s
        })
        .collect();
    set_temperature(&mut v, mass, temperature);
    v
}

/// Shifts velocities to zero momentum and scales them to the temperature
/// T = sum m |v|^2 / (3 sum m), m^2/s^2 (with one particle: only the scaling).
pub fn set_temperature(v: &mut [Vec3], mass: &[f64], temperature: f64) {
    let total: f64 = mass.iter().sum();
    if v.len() > 1 {
        let u: Vec3 = v.iter().zip(mass).map(|(v, m)| *v * *m).sum::<Vec3>() / total;
        for x in v.iter_mut() {
            *x -= u;
        }
    }
    let t: f64 = v
        .iter()
        .zip(mass)
        .map(|(v, m)| m * v.length_squared())
        .sum::<f64>()
        / (3.0 * total);
    if t > 0.0 {
        let f = (temperature / t).sqrt();
        for x in v.iter_mut() {
            *x *= f;
        }
    }
}

/// Grows random points into spheres of the given final radii (m) until they fill
/// `solid_fraction` of the box (between `walls`, held at rest, elastic), at growth rate
/// `kappa` (see the module notes) and temperature `temperature` (m^2/s^2). The radii must
/// fill exactly that fraction at scale 1.
/// Returns the final positions (no overlaps) and the report.
pub fn lubachevsky_stillinger(
    settings: &HardSphereSettings,
    walls: &[PlaneWall],
    radius: &[f64],
    mass: &[f64],
    kappa: f64,
    temperature: f64,
    seed: u64,
) -> Result<(Vec<Vec3>, PackingReport)> {
    let n = radius.len();
    let volume = settings.domain.volume();
    let target: f64 = radius
        .iter()
        .map(|a| 4.0 / 3.0 * std::f64::consts::PI * a.powi(3))
        .sum::<f64>()
        / volume;
    if !(target > 0.0 && target < 0.7) {
        return Err(Error::input(
            "particles.solid_fraction",
            target,
            "a random packing must lie in (0, 0.7) (random close packing is about 0.64)",
        ));
    }
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    // start at a solid fraction where random insertion is easy
    let phi0 = (0.5 * target).min(0.05);
    let s0 = (phi0 / target).cbrt();
    let x = random_start(settings, radius, s0, &mut rng)?;
    let v = maxwell_velocities(mass, temperature, &mut rng);
    let bodies: Vec<Body> = (0..n)
        .map(|i| Body {
            x: x[i],
            v: v[i],
            t: 0.0,
            a: radius[i],
        })
        .collect();
    let mut settings = settings.clone();
    settings.gravity = Vec3::ZERO;
    // walls stay where they rest while the spheres grow
    let walls = walls
        .iter()
        .map(|w| PlaneWall {
            motion: crate::walls::WallMotion::Fixed,
            ..w.clone()
        })
        .collect();
    settings.law = super::CollisionLaw::ELASTIC;
    settings.wall_law = super::CollisionLaw::ELASTIC;
    settings.collapse = super::Collapse::None;
    let mut hs = HardSpheres::new(
        settings,
        walls,
        bodies,
        mass.to_vec(),
        (1..=n as u64).collect(),
        vec![0; n],
    )?;
    let mean_diameter = 2.0 * radius.iter().sum::<f64>() / n as f64;
    // d sigma / dt = 2 a_mean gamma = kappa sqrt(T)
    let gamma = kappa * temperature.sqrt() / mean_diameter;
    hs.scale = s0;
    hs.scale_time = 0.0;
    hs.growth_rate = gamma;
    let d_final = 2.0 * radius.iter().copied().fold(0.0, f64::max);
    hs.initialize(d_final)?;
    let t_end = (1.0 - s0) / gamma;
    loop {
        let goal = hs.stats.collisions + n as u64;
        let reached = hs.run(t_end, goal)?;
        hs.sync_all();
        if reached == super::Reached::Time {
            break;
        }
        let mut vel: Vec<Vec3> = hs.bodies.iter().map(|b| b.v).collect();
        set_temperature(&mut vel, mass, temperature);
        for (b, v) in hs.bodies.iter_mut().zip(vel) {
            b.v = v;
        }
        hs.initialize(d_final)?;
    }
    hs.set_growth(0.0);
    hs.scale = 1.0;
    let (min_gap, _, _) = hs.closest_pair();
    let report = PackingReport {
        solid_fraction: hs.solid_fraction(),
        collisions: hs.stats.collisions,
        min_gap,
        time: hs.time,
    };
    Ok((hs.bodies.iter().map(|b| b.x).collect(), report))
}
