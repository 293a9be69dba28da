//! The hard-sphere run driver (`solid.model = "hard-sphere"`): the same `[domain]`,
//! `[[species]]`, `[particles]`, `[[plane]]` and `[contact]` sections as the soft-sphere
//! engine wherever the physics is the same, and the same outputs.
//!
//! - Collisions: `contact.restitution` (default 1), `contact.tangential_restitution`
//!   (rough spheres), `contact.wall_restitution`, `contact.restitution_model`
//!   ("constant" or "viscoelastic" with `contact.reference_speed`), `contact.elastic_below`,
//!   `contact.collapse` ("none" or "tc" with `contact.tc`).
//! - Particles: `particles.count`, `particles.solid_fraction` (a cube of the domain is
//!   scaled to fit when both are given), `particles.placement` = "packing"
//!   (Lubachevsky-Stillinger, the default with a solid fraction), "random" or "list";
//!   `particles.temperature` for a Maxwell-Boltzmann start.
//! - Run: `run.collisions_per_particle` (N C collisions in all) and/or `run.duration`;
//!   `run.warmup_collisions_per_particle` before the measuring window opens.
//! - Outputs at fixed times (`output.interval`, `output.vtk_interval`,
//!   `output.checkpoint_interval`, s): states are advanced to those times, not sampled at
//!   events. summary.json "results" hold `compressibility` (Z = P / (n k T), collisional
//!   virial), `collision_frequency` (collisions per particle per second), the mean free time,
//!   granular temperature, a Kolmogorov-Smirnov distance of the velocities from a Maxwellian;
//!   "timing" holds `loop_s`, `collisions_per_s`, `events_per_s`.
//!
//! Kinetic theory printed beside them (Chapman & Cowling 1970, chapter 16): the
//! Carnahan-Starling (1969) equation of state Z = (1 + p + p^2 - p^3) / (1 - p)^3, its
//! contact value g(sigma) = (1 - p/2) / (1 - p)^3, the Enskog collision frequency
//! omega = 4 n sigma^2 g(sigma) sqrt(pi T), and Haff's (1983) cooling time
//! t0 = 6 / ((1 - e^2) omega) of T(t) = T0 / (1 + t / t0)^2.

use crate::build::diameter_range;
use crate::checkpoint::{self, Header};
use crate::config::{Case, check_restitution, non_negative, positive};
use crate::output::vtk::{ParticleFrame, Pvd, write_particles_vtu};
use crate::run::{Ending, Observer, Outcome, Progress, RunOptions, Status, finish, io_err};
use crate::validation::soft_gas::{carnahan_starling, contact_value, enskog_collision_frequency};
use granflow_core::{Domain, Error, Result, Vec3};
use granflow_solid::hard::packing::{lubachevsky_stillinger, maxwell_velocities, random_start};
use granflow_solid::hard::{
    Body, Collapse, CollisionLaw, HardSphereSettings, HardSpheres, Reached, Restitution,
};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};
use std::f64::consts::PI;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Instant;

/// Default Lubachevsky-Stillinger growth rate kappa = (d sigma/dt) / sqrt(T).
pub const DEFAULT_GROWTH_RATE: f64 = 0.1;
/// Random sequential insertion stalls well before 0.38; above this, use "packing".
pub const RANDOM_PLACEMENT_LIMIT: f64 = 0.3;

const SERIES_HEADER: &str = "time,collisions,wall_collisions,kinetic_energy,rotational_energy,granular_temperature,collision_frequency,compressibility,pressure";

/// Range checks of a hard-sphere case (called from [`Case::validate`]).
pub fn validate(case: &Case) -> Result<()> {
    if case.fluid.is_some() {
        return Err(Error::input(
            "solid.model",
            "hard-sphere",
            "the hard-sphere engine does not couple to a fluid yet",
        ));
    }
    if case.electrostatics.is_some() || case.cohesion.is_some() {
        return Err(Error::input(
            if case.electrostatics.is_some() {
                "electrostatics"
            } else {
                "cohesion"
            },
            "(given)",
            "hard spheres interact by collisions only",
        ));
    }
    if case.probe.collision || case.probe.takeoff || case.probe.solid_fraction_slab.is_some() {
        return Err(Error::input(
            "probe",
            "(given)",
            "the probes belong to the soft-sphere engine",
        ));
    }
    if let Some(c) = &case.contact {
        let soft = [
            ("contact.stiffness", c.stiffness.is_some()),
            ("contact.damping", c.damping.is_some()),
            ("contact.youngs_modulus", c.youngs_modulus.is_some()),
            ("contact.friction", c.friction != 0.0),
            ("contact.wall_friction", c.wall_friction.is_some()),
        ];
        if let Some((k, _)) = soft.iter().find(|(_, g)| *g) {
            return Err(Error::input(
                *k,
                "(given)",
                "hard spheres have no contact law in time: use contact.restitution and contact.tangential_restitution",
            ));
        }
        if let Some(e) = c.restitution {
            check_restitution(e)?;
        }
        if let Some(e) = c.wall_restitution
            && !(e > 0.0 && e <= 1.0)
        {
            return Err(Error::input(
                "contact.wall_restitution",
                e,
                "must lie in (0, 1]",
            ));
        }
        for (k, b) in [
            ("contact.tangential_restitution", c.tangential_restitution),
            (
                "contact.wall_tangential_restitution",
                c.wall_tangential_restitution,
            ),
        ] {
            if let Some(b) = b
                && !(-1.0..=1.0).contains(&b)
            {
                return Err(Error::input(
                    k,
                    b,
                    "must lie in [-1, 1] (-1 smooth, +1 perfectly rough)",
                ));
            }
        }
        match c.restitution_model.as_deref() {
            None | Some("constant") => {}
            Some("viscoelastic") => {
                let v = c.reference_speed.ok_or_else(|| {
                    Error::input(
                        "contact.reference_speed",
                        "(missing)",
                        "the viscoelastic restitution needs the impact speed (m/s) at which e = contact.restitution",
                    )
                })?;
                positive("contact.reference_speed", v)?;
            }
            Some(other) => {
                return Err(Error::input(
                    "contact.restitution_model",
                    other,
                    "use \"constant\" or \"viscoelastic\"",
                ));
            }
        }
        if let Some(v) = c.elastic_below {
            non_negative("contact.elastic_below", v)?;
        }
        match c.collapse.as_deref() {
            None | Some("none") => {
                if let Some(tc) = c.tc {
                    return Err(Error::input(
                        "contact.tc",
                        tc,
                        "set contact.collapse = \"tc\" to use the TC model",
                    ));
                }
            }
            Some("tc") => {
                let tc = c.tc.ok_or_else(|| {
                    Error::input(
                        "contact.tc",
                        "(missing)",
                        "the TC model needs its time t_c in s",
                    )
                })?;
                positive("contact.tc", tc)?;
            }
            Some(other) => {
                return Err(Error::input(
                    "contact.collapse",
                    other,
                    "use \"none\" or \"tc\"",
                ));
            }
        }
    }
    if case.particles.from_lammps_data.is_some() {
        return Err(Error::input(
            "particles.from_lammps_data",
            "(given)",
            "the hard-sphere engine places by packing, random or list",
        ));
    }
    for (i, pl) in case.plane.iter().enumerate() {
        if let Some(mu) = pl.friction {
            return Err(Error::input(
                format!("plane[{i}].friction"),
                mu,
                "hard spheres take contact.wall_tangential_restitution instead of friction",
            ));
        }
    }
    for (name, face) in &case.domain.walls {
        if let Some(mu) = face.friction {
            return Err(Error::input(
                format!("domain.walls.{name}.friction"),
                mu,
                "hard spheres take contact.wall_tangential_restitution instead of friction",
            ));
        }
    }
    non_negative("solid.cell_spacing_factor", case.solid.cell_spacing_factor)?;
    if case.species.is_empty() {
        return Err(Error::input(
            "species",
            "(missing)",
            "a hard-sphere case needs at least one [[species]]",
        ));
    }
    case.check_species()?;
    let p = &case.particles;
    if let Some(n) = p.count
        && n == 0
    {
        return Err(Error::input("particles.count", 0, "must be at least 1"));
    }
    if let Some(t) = p.temperature {
        positive("particles.temperature", t)?;
    }
    if let Some(k) = p.growth_rate {
        positive("particles.growth_rate", k)?;
    }
    let placement = placement(case);
    match placement.as_str() {
        "packing" | "random" | "list" => {}
        other => {
            return Err(Error::input(
                "particles.placement",
                other,
                "hard spheres are placed by \"packing\" (Lubachevsky-Stillinger), \"random\" or \"list\"",
            ));
        }
    }
    if let Some(phi) = p.solid_fraction {
        if !(phi > 0.0 && phi < 0.7) {
            return Err(Error::input(
                "particles.solid_fraction",
                phi,
                "must lie in (0, 0.7): random close packing is about 0.64",
            ));
        }
        if placement == "random" && phi > RANDOM_PLACEMENT_LIMIT {
            return Err(Error::input(
                "particles.solid_fraction",
                phi,
                format!(
                    "random insertion cannot reach it (above {RANDOM_PLACEMENT_LIMIT}): use particles.placement = \"packing\""
                ),
            ));
        }
    } else if placement == "packing" {
        return Err(Error::input(
            "particles.solid_fraction",
            "(missing)",
            "placement \"packing\" grows the spheres to a solid fraction",
        ));
    }
    let r = &case.run;
    if let Some(c) = r.collisions_per_particle {
        positive("run.collisions_per_particle", c)?;
    }
    non_negative(
        "run.warmup_collisions_per_particle",
        r.warmup_collisions_per_particle,
    )?;
    if let Some(d) = r.duration {
        positive("run.duration", d)?;
    }
    if r.collisions_per_particle.is_none() && r.duration.is_none() {
        return Err(Error::input(
            "run.duration",
            "(missing)",
            "a hard-sphere run needs run.duration (s) or run.collisions_per_particle",
        ));
    }
    if r.steps.is_some() || r.dt.is_some() {
        return Err(Error::input(
            if r.steps.is_some() {
                "run.steps"
            } else {
                "run.dt"
            },
            "(given)",
            "an event-driven run has no time step: use run.duration or run.collisions_per_particle",
        ));
    }
    for (k, v) in [
        ("output.interval", case.output.interval),
        ("output.vtk_interval", case.output.vtk_interval),
        (
            "output.checkpoint_interval",
            case.output.checkpoint_interval,
        ),
    ] {
        if let Some(v) = v {
            positive(k, v)?;
        }
    }
    Ok(())
}

fn placement(case: &Case) -> String {
    let p = &case.particles;
    match &p.placement {
        Some(s) => s.clone(),
        None if !p.list.is_empty() => "list".into(),
        None if p.solid_fraction.is_some() => "packing".into(),
        None => "random".into(),
    }
}

/// A hard-sphere case, built and ready to run.
pub struct HardScenario {
    pub hs: HardSpheres,
    pub derived: Vec<(String, f64)>,
    pub notes: Vec<String>,
    /// m
    pub max_diameter: f64,
    /// one size only: kinetic theory applies as printed
    pub monodisperse: bool,
}

fn collision_law(case: &Case, wall: bool) -> CollisionLaw {
    let Some(c) = &case.contact else {
        return CollisionLaw::ELASTIC;
    };
    let e = if wall {
        c.wall_restitution.or(c.restitution)
    } else {
        c.restitution
    }
    .unwrap_or(1.0);
    let restitution = match c.restitution_model.as_deref() {
        Some("viscoelastic") => Restitution::Viscoelastic {
            e_ref: e,
            v_ref: c.reference_speed.unwrap_or(1.0),
        },
        _ => Restitution::Constant(e),
    };
    let beta = if wall {
        c.wall_tangential_restitution.or(c.tangential_restitution)
    } else {
        c.tangential_restitution
    };
    CollisionLaw {
        restitution,
        elastic_below: c.elastic_below.unwrap_or(0.0),
        tangential: beta.filter(|&b| b != -1.0),
    }
}

fn sphere_volume(d: f64) -> f64 {
    PI / 6.0 * d * d * d
}

/// Builds the system: sizes, domain, walls, placement, velocities. `restart` holds the
/// checkpoint's arrays: then nothing is placed and the saved state is restored.
pub fn build(case: &Case, restart: Option<&[Vec<f64>]>) -> Result<HardScenario> {
    let mut notes = Vec::new();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(case.run.seed);
    let p = &case.particles;
    let mut domain = Domain::new(
        Vec3::from(case.domain.lo),
        Vec3::from(case.domain.hi),
        case.domain.periodic,
    );
    // how many of each species
    let mean_volume = |s: &crate::config::Species| {
        let (a, b) = diameter_range(s);
        // <d^3> for d uniform in [a, b]
        if b > a {
            PI / 6.0 * (b.powi(4) - a.powi(4)) / (4.0 * (b - a))
        } else {
            sphere_volume(a)
        }
    };
    let weights: Vec<f64> = if case.species.iter().all(|s| s.count == 0) {
        vec![1.0; case.species.len()]
    } else {
        case.species.iter().map(|s| s.count as f64).collect()
    };
    let wsum: f64 = weights.iter().sum();
    let total = if !p.list.is_empty() {
        p.list.len()
    } else if let Some(n) = p.count {
        n
    } else if let Some(phi) = p.solid_fraction {
        let v_mean: f64 = case
            .species
            .iter()
            .zip(&weights)
            .map(|(s, w)| mean_volume(s) * w / wsum)
            .sum();
        ((phi * domain.volume() / v_mean).round() as usize).max(1)
    } else {
        case.species.iter().map(|s| s.count).sum()
    };
    if total == 0 {
        return Err(Error::input(
            "particles.count",
            0,
            "no particles: give particles.count, particles.solid_fraction or species counts",
        ));
    }
    let mut species_of: Vec<u32> = Vec::with_capacity(total);
    if p.list.is_empty() {
        let mut left = total;
        for (k, w) in weights.iter().enumerate() {
            let c = if k + 1 == weights.len() {
                left
            } else {
                ((total as f64 * w / wsum).round() as usize).min(left)
            };
            species_of.extend(std::iter::repeat_n(k as u32, c));
            left -= c;
        }
    } else {
        species_of.extend(p.list.iter().map(|q| q.species as u32));
    }
    let diameter: Vec<f64> = species_of
        .iter()
        .enumerate()
        .map(|(i, &k)| {
            if let Some(d) = p.list.get(i).and_then(|q| q.diameter) {
                return d;
            }
            let (a, b) = diameter_range(&case.species[k as usize]);
            if b > a { rng.random_range(a..=b) } else { a }
        })
        .collect();
    let solid_volume: f64 = diameter.iter().map(|&d| sphere_volume(d)).sum();
    if let (Some(phi), Some(_)) = (p.solid_fraction, p.count) {
        // scale the box about its lower corner to hold exactly this solid fraction
        let f = (solid_volume / (phi * domain.volume())).cbrt();
        domain.hi = domain.lo + f * domain.length();
        notes.push(format!(
            "domain scaled by {f:.6} to hold {total} spheres at solid fraction {phi}: hi = {:?}",
            domain.hi.to_array()
        ));
    }
    let monodisperse = diameter.iter().all(|&d| d == diameter[0]);
    let max_diameter = diameter.iter().copied().fold(0.0, f64::max);
    let mass: Vec<f64> = species_of
        .iter()
        .zip(&diameter)
        .map(|(&k, &d)| case.species[k as usize].density * sphere_volume(d))
        .collect();
    let g = Vec3::from(case.domain.gravity);
    let law = collision_law(case, false);
    let wall_law = collision_law(case, true);
    let collapse = match case.contact.as_ref().and_then(|c| c.collapse.as_deref()) {
        Some("tc") => Collapse::Tc(case.contact.as_ref().unwrap().tc.unwrap()),
        _ => Collapse::None,
    };
    let settings = HardSphereSettings {
        domain,
        gravity: g,
        law,
        wall_law,
        collapse,
        cell_spacing_factor: case.solid.cell_spacing_factor,
    };
    let g_norm = if g.length() > 0.0 {
        g.length()
    } else {
        granflow_core::STANDARD_GRAVITY
    };
    let walls = crate::build::walls(case, &domain, g_norm, 0.0);
    let temperature = p.temperature.unwrap_or(1.0);
    let radius: Vec<f64> = diameter.iter().map(|d| 0.5 * d).collect();
    let place = placement(case);
    let positions: Vec<Vec3> = if let Some(arrays) = restart {
        // the checkpoint's positions (restore then sets the whole state)
        let b = arrays.get(1).map_or(&[][..], |v| &v[..]);
        if b.len() != 8 * total {
            return Err(Error::input(
                "--restart",
                format!("{} particles", b.len() / 8),
                format!("the case has {total} particles"),
            ));
        }
        b.chunks_exact(8)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect()
    } else {
        match place.as_str() {
            "packing" => {
                let kappa = p.growth_rate.unwrap_or(DEFAULT_GROWTH_RATE);
                let (x, report) = lubachevsky_stillinger(
                    &settings,
                    &walls,
                    &radius,
                    &mass,
                    kappa,
                    temperature,
                    case.run.seed,
                )?;
                notes.push(format!(
                    "packing (Lubachevsky-Stillinger, kappa = {kappa}): solid fraction {:.6} after {} collisions, closest gap {:.3e} of a contact distance",
                    report.solid_fraction, report.collisions, report.min_gap
                ));
                x
            }
            "random" => match &p.region {
                // sample inside the region, kept off its faces where it is narrower than
                // the box
                Some(reg) => {
                    let mut inner = settings.clone();
                    let (lo, hi) = (
                        Vec3::from(reg.lo).max(domain.lo),
                        Vec3::from(reg.hi).min(domain.hi),
                    );
                    for k in 0..3 {
                        inner.domain.periodic[k] &= lo[k] <= domain.lo[k] && hi[k] >= domain.hi[k];
                    }
                    inner.domain.lo = lo;
                    inner.domain.hi = hi;
                    random_start(&inner, &radius, 1.0, &mut rng)?
                }
                None => random_start(&settings, &radius, 1.0, &mut rng)?,
            },
            _ => p.list.iter().map(|q| Vec3::from(q.position)).collect(),
        }
    };
    let velocity: Vec<Vec3> = if !p.list.is_empty() {
        p.list.iter().map(|q| Vec3::from(q.velocity)).collect()
    } else if p.temperature.is_some() {
        maxwell_velocities(&mass, temperature, &mut rng)
    } else {
        (0..total)
            .map(|_| crate::build::draw_velocity(p, &mut rng))
            .collect()
    };
    let bodies: Vec<Body> = (0..total)
        .map(|i| Body {
            x: positions[i],
            v: velocity[i],
            t: 0.0,
            a: radius[i],
        })
        .collect();
    let mut hs = HardSpheres::new(
        settings,
        walls,
        bodies,
        mass,
        (1..=total as u64).collect(),
        species_of,
    )?;
    if let Some(arrays) = restart {
        hs.build_grid(max_diameter)?;
        hs.restore(arrays)?;
    } else {
        if !p.list.is_empty() && hs.omega.len() == total {
            for (w, q) in hs.omega.iter_mut().zip(&p.list) {
                *w = Vec3::from(q.omega);
            }
        }
        hs.initialize(max_diameter)?;
    }

    // what kinetic theory expects
    let n = total as f64;
    let volume = hs.settings.domain.volume();
    let phi = solid_volume / volume;
    let t0 = hs.granular_temperature();
    let mut derived = vec![
        ("particles".to_string(), n),
        ("solid_fraction".into(), phi),
        ("number_density".into(), n / volume),
        ("granular_temperature".into(), t0),
        ("max_diameter".into(), max_diameter),
        ("cell_width".into(), hs.cells.width.min_element()),
        ("cells".into(), hs.cells.n.iter().product::<usize>() as f64),
        ("bytes_per_particle".into(), hs.bytes_per_particle()),
    ];
    if monodisperse {
        let d = max_diameter;
        let omega = enskog_collision_frequency(phi, d, t0);
        derived.extend([
            ("contact_value_cs".to_string(), contact_value(phi)),
            ("compressibility_cs".into(), carnahan_starling(phi)),
            ("collision_frequency_enskog".into(), omega),
            ("mean_free_time_enskog".into(), 1.0 / omega),
            ("mean_free_path_enskog".into(), (3.0 * t0).sqrt() / omega),
        ]);
        if let Restitution::Constant(e) = law.restitution
            && e < 1.0
        {
            derived.push(("haff_time".into(), 6.0 / ((1.0 - e * e) * omega)));
        }
    }
    if let Collapse::Tc(tc) = collapse {
        derived.push(("tc".into(), tc));
    }
    Ok(HardScenario {
        hs,
        derived,
        notes,
        max_diameter,
        monodisperse,
    })
}

/// Kolmogorov-Smirnov distance between the velocity components (in units of the granular
/// temperature, mean removed) and the standard normal law; with the 1 % critical value
/// 1.628 / sqrt(n) for n samples (Massey 1951).
pub fn velocity_ks(hs: &HardSpheres) -> (f64, f64) {
    let mut x: Vec<f64> = reduced_velocities(hs)
        .into_iter()
        .flat_map(|v| v.to_array())
        .collect();
    x.sort_by(f64::total_cmp);
    let n = x.len() as f64;
    let d = x
        .iter()
        .enumerate()
        .map(|(k, &v)| {
            let f = normal_cdf(v);
            (f - k as f64 / n).abs().max(((k + 1) as f64 / n - f).abs())
        })
        .fold(0.0, f64::max);
    (d, 1.628 / n.sqrt())
}

/// Peculiar velocities in units of sqrt(T), each scaled by sqrt(m / <m>) so that a mixture
/// in equilibrium shares one standard normal law per component.
fn reduced_velocities(hs: &HardSpheres) -> Vec<Vec3> {
    let t = hs.granular_temperature();
    let total: f64 = hs.mass.iter().sum();
    let u = hs.momentum() / total;
    let mean_mass = total / hs.len() as f64;
    (0..hs.len())
        .map(|i| (hs.state_at(i, hs.time).1 - u) * ((hs.mass[i] / mean_mass).sqrt() / t.sqrt()))
        .collect()
}

/// Writes velocity_distribution.csv: histograms (bins of 0.1 sqrt(T)) of the velocity
/// components c and of the speed s, both in units of sqrt(T) with the mass scaling of
/// [`velocity_ks`], beside the Maxwell-Boltzmann densities exp(-c^2/2)/sqrt(2 pi) and
/// sqrt(2/pi) s^2 exp(-s^2/2).
fn write_velocity_distribution(hs: &HardSpheres, path: &Path) -> std::io::Result<()> {
    const BINS: usize = 50;
    const WIDTH: f64 = 0.1;
    let v = reduced_velocities(hs);
    let (mut comp, mut speed) = ([0u64; 2 * BINS], [0u64; BINS]);
    for w in &v {
        for c in w.to_array() {
            let k = ((c / WIDTH).floor() + BINS as f64) as i64;
            if (0..2 * BINS as i64).contains(&k) {
                comp[k as usize] += 1;
            }
        }
        let k = (w.length() / WIDTH) as usize;
        if k < BINS {
            speed[k] += 1;
        }
    }
    let n = v.len().max(1) as f64;
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "c,component_density,maxwell_component_density,speed_density,maxwell_speed_density"
    )?;
    for (k, &count) in comp.iter().enumerate() {
        let c = (k as f64 - BINS as f64 + 0.5) * WIDTH;
        let gauss = (-0.5 * c * c).exp() / (2.0 * PI).sqrt();
        let (sd, ms) = if c > 0.0 {
            let j = k - BINS;
            (
                format!("{:.6e}", speed[j] as f64 / (n * WIDTH)),
                format!("{:.6e}", (2.0 / PI).sqrt() * c * c * (-0.5 * c * c).exp()),
            )
        } else {
            (String::new(), String::new())
        };
        writeln!(
            f,
            "{c:.3},{:.6e},{gauss:.6e},{sd},{ms}",
            count as f64 / (3.0 * n * WIDTH)
        )?;
    }
    f.flush()
}

/// Standard normal CDF by the complementary error function (Numerical Recipes' erfc
/// Chebyshev fit, fractional error below 1.2e-7).
fn normal_cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * z);
    let erfc = t
        * (-z * z - 1.26551223
            + t * (1.00002368
                + t * (0.37409196
                    + t * (0.09678418
                        + t * (-0.18628806
                            + t * (0.27886807
                                + t * (-1.13520398
                                    + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277)))))))))
            .exp();
    if x >= 0.0 {
        1.0 - 0.5 * erfc
    } else {
        0.5 * erfc
    }
}

/// Driver state that a checkpoint carries besides the engine.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct HardDriver {
    pvd: Vec<(f64, String)>,
    /// s
    interval: f64,
    rows: u64,
    frames: u64,
    checkpoints: u64,
    window_open: bool,
    loop_s: f64,
    /// J (for the energy drift of elastic runs)
    energy0: f64,
    events0: u64,
    collisions0: u64,
    /// time of the last row of series.csv, s
    last_row: f64,
}

fn series_row(w: &mut dyn Write, hs: &HardSpheres, pressure_ok: bool) -> std::io::Result<()> {
    let window = hs.time > hs.stats.window_start;
    let (freq, z, p) = if window {
        (
            hs.collision_frequency(),
            if pressure_ok {
                hs.compressibility()
            } else {
                f64::NAN
            },
            if pressure_ok { hs.pressure() } else { f64::NAN },
        )
    } else {
        (f64::NAN, f64::NAN, f64::NAN)
    };
    writeln!(
        w,
        "{:.12e},{},{},{:.10e},{:.10e},{:.10e},{:.8e},{:.8e},{:.8e}",
        hs.time,
        hs.stats.collisions,
        hs.stats.wall_collisions,
        hs.kinetic_energy(),
        hs.rotational_energy(),
        hs.granular_temperature(),
        freq,
        z,
        p
    )
}

fn vtk_frame(hs: &HardSpheres, out: &Path, index: u64, pvd: &mut Vec<(f64, String)>) -> Result<()> {
    let name = format!("particles_{index:010}.vtu");
    let path = out.join(&name);
    let t = hs.time;
    let (x, v): (Vec<Vec3>, Vec<Vec3>) = (0..hs.len()).map(|i| hs.state_at(i, t)).unzip();
    let s = hs.scale_at(t);
    let radius: Vec<f64> = hs.bodies.iter().map(|b| b.a * s).collect();
    let omega = if hs.omega.is_empty() {
        vec![Vec3::ZERO; hs.len()]
    } else {
        hs.omega.clone()
    };
    let force = vec![Vec3::ZERO; hs.len()];
    write_particles_vtu(
        &path,
        &ParticleFrame {
            id: &hs.id,
            position: &x,
            velocity: &v,
            omega: &omega,
            force: &force,
            radius: &radius,
            species: &hs.species,
        },
    )
    .map_err(io_err(&path))?;
    pvd.retain(|(_, f)| *f != name);
    pvd.push((t, name));
    let index = out.join("particles.pvd");
    Pvd::from_entries(pvd.clone())
        .write(&index)
        .map_err(io_err(&index))
}

/// Runs a hard-sphere case to its end (collisions or duration), to a signal or to an
/// instability, writing the outputs at fixed times.
pub fn run_hard_case(
    case: &Case,
    opts: &RunOptions,
    observer: &mut dyn Observer,
) -> Result<Outcome> {
    let wall_start = Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(io_err(&opts.out))?;
    let case_text = toml::to_string(case).map_err(|e| Error::io("case", e))?;
    let restart = match &opts.restart {
        Some(path) => {
            let (header, body) = checkpoint::read(path)?;
            let arrays = checkpoint::read_arrays(path, &body)?;
            Some((header, arrays))
        }
        None => None,
    };
    let HardScenario {
        mut hs,
        derived,
        notes,
        monodisperse,
        ..
    } = build(case, restart.as_ref().map(|(_, a)| &a[..]))?;
    for n in &notes {
        observer.message(&format!("note: {n}"));
    }
    let n = hs.len();
    let omega_enskog = derived
        .iter()
        .find(|(k, _)| k == "collision_frequency_enskog")
        .map(|(_, v)| *v);
    let mut state = HardDriver {
        interval: case.output.interval.unwrap_or_else(|| {
            // ten mean free times, from kinetic theory or from the spacing and speed
            let t = hs.granular_temperature().max(1e-300);
            match omega_enskog {
                Some(w) => 10.0 / w,
                None => 10.0 * (hs.settings.domain.volume() / n as f64).cbrt() / t.sqrt(),
            }
        }),
        energy0: hs.kinetic_energy() + hs.rotational_energy(),
        ..Default::default()
    };
    if let Some((header, _)) = &restart {
        state = serde_json::from_value(header.driver.clone()).map_err(|e| {
            Error::input(
                "--restart",
                opts.restart.as_ref().unwrap().display(),
                format!("driver state: {e}"),
            )
        })?;
        observer.message(&format!(
            "restarted from {} at t = {:e} s after {} collisions",
            opts.restart.as_ref().unwrap().display(),
            hs.time,
            hs.stats.collisions
        ));
    }
    observer.message(&format!(
        "case `{}`: {} hard spheres, {} walls, cells {:?}",
        case.run.name,
        n,
        hs.walls.len(),
        hs.cells.n
    ));
    for (k, v) in &derived {
        observer.message(&format!("  {k:<34} {v:.6e}"));
    }
    // the pressure from the virial needs a closed periodic box without gravity
    let pressure_ok = hs.walls.is_empty() && hs.settings.gravity == Vec3::ZERO;
    let end_time = case.run.duration.unwrap_or(f64::INFINITY);
    let end_collisions = case
        .run
        .collisions_per_particle
        .map_or(u64::MAX, |c| (c * n as f64).round() as u64);
    let warmup = (case.run.warmup_collisions_per_particle * n as f64).round() as u64;

    let series_path = opts.out.join("series.csv");
    // rows written up to the checkpoint's time stay; later ones are written again
    let kept: String = match &restart {
        Some((header, _)) => std::fs::read_to_string(&series_path)
            .unwrap_or_default()
            .lines()
            .skip(1)
            .filter(|l| {
                l.split(',')
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .is_some_and(|t| t <= header.time * (1.0 + 1e-11))
            })
            .map(|l| format!("{l}\n"))
            .collect(),
        None => String::new(),
    };
    let mut series =
        std::io::BufWriter::new(std::fs::File::create(&series_path).map_err(io_err(&series_path))?);
    writeln!(series, "{SERIES_HEADER}").map_err(io_err(&series_path))?;
    series
        .write_all(kept.as_bytes())
        .map_err(io_err(&series_path))?;
    if restart.is_none() {
        series_row(&mut series, &hs, pressure_ok).map_err(io_err(&series_path))?;
        if case.output.vtk {
            vtk_frame(&hs, &opts.out, 0, &mut state.pvd)?;
        }
        state.rows = 1;
        state.frames = 1;
        state.checkpoints = 1;
        state.window_open = warmup == 0;
        state.collisions0 = hs.stats.collisions;
        state.events0 = hs.stats.events();
    }

    let write_checkpoint =
        |hs: &HardSpheres, state: &HardDriver, name: String| -> Result<std::path::PathBuf> {
            let path = opts.out.join(name);
            let header = Header {
                granflow_version: env!("CARGO_PKG_VERSION").into(),
                case: case_text.clone(),
                steps: hs.stats.collisions,
                time: hs.time,
                dt: 0.0,
                collisions: hs.stats.collisions,
                list_builds: 0,
                driver: serde_json::to_value(state).unwrap(),
            };
            let arrays = hs.save();
            let refs: Vec<&[f64]> = arrays.iter().map(|a| &a[..]).collect();
            checkpoint::write_arrays(&path, &header, &refs)?;
            Ok(path)
        };

    let mut status = Status::Completed;
    let mut error = None;
    let mut last_checkpoint = None;
    let mut last_report = Instant::now();
    let vtk_interval = case.output.vtk_interval.filter(|_| case.output.vtk);
    let ckpt_interval = case.output.checkpoint_interval;
    loop {
        if opts.stop.load(Ordering::Relaxed) {
            status = Status::Interrupted;
            break;
        }
        let next_row = state.rows as f64 * state.interval;
        let next_vtk = vtk_interval.map_or(f64::INFINITY, |d| state.frames as f64 * d);
        let next_ckpt = ckpt_interval.map_or(f64::INFINITY, |d| state.checkpoints as f64 * d);
        let target = next_row.min(next_vtk).min(next_ckpt).min(end_time);
        let goal = if state.window_open {
            end_collisions
        } else {
            warmup.min(end_collisions)
        };
        // come back at least every 2^20 collisions for signals and progress
        let chunk = hs.stats.collisions.saturating_add(1 << 20).min(goal);
        let t0 = Instant::now();
        let reached = hs.run(target, chunk);
        state.loop_s += t0.elapsed().as_secs_f64();
        match reached {
            Err(e) => {
                observer.message(&format!("error: {e}"));
                status = Status::Unstable;
                let _ = write_checkpoint(
                    &hs,
                    &state,
                    format!("checkpoint_unstable_{:012}.gfc", hs.stats.collisions),
                );
                error = Some(e);
                break;
            }
            Ok(Reached::Collisions) => {
                if hs.stats.collisions >= goal {
                    if !state.window_open && goal == warmup && warmup < end_collisions {
                        hs.reset_window();
                        state.window_open = true;
                    } else {
                        break;
                    }
                }
            }
            Ok(Reached::Time) => {
                let t = hs.time;
                if t >= next_row {
                    series_row(&mut series, &hs, pressure_ok).map_err(io_err(&series_path))?;
                    state.rows += 1;
                    state.last_row = t;
                }
                if t >= next_vtk {
                    vtk_frame(&hs, &opts.out, state.frames, &mut state.pvd)?;
                    state.frames += 1;
                }
                if t >= next_ckpt {
                    state.checkpoints += 1;
                    last_checkpoint = Some(write_checkpoint(
                        &hs,
                        &state,
                        format!("checkpoint_{:012}.gfc", hs.stats.collisions),
                    )?);
                }
                if t >= end_time {
                    break;
                }
            }
        }
        if last_report.elapsed().as_secs_f64() > 0.25 {
            last_report = Instant::now();
            observer.progress(&Progress {
                step: hs.stats.collisions,
                total_steps: end_collisions.min(u64::MAX / 2),
                sim_time: hs.time,
                end_time: if end_time.is_finite() {
                    end_time
                } else {
                    hs.time
                },
                particles: n,
                particle_steps_per_s: (hs.stats.collisions - state.collisions0) as f64
                    / state.loop_s.max(1e-12),
            });
        }
    }
    observer.finish();
    if status != Status::Unstable {
        // the end state, unless a row or a frame was written at this very time
        if hs.time > state.last_row || state.rows == 0 {
            series_row(&mut series, &hs, pressure_ok).map_err(io_err(&series_path))?;
            state.last_row = hs.time;
        }
        if case.output.vtk && state.pvd.last().is_none_or(|(t, _)| hs.time > *t) {
            vtk_frame(&hs, &opts.out, state.frames, &mut state.pvd)?;
        }
        last_checkpoint = Some(write_checkpoint(
            &hs,
            &state,
            format!("checkpoint_{:012}.gfc", hs.stats.collisions),
        )?);
    }
    series.flush().map_err(io_err(&series_path))?;

    let s = hs.stats;
    let mut r = Map::new();
    let window = hs.time > s.window_start && s.window_collisions > 0;
    r.insert("particles".into(), json!(n));
    r.insert("solid_fraction".into(), json!(hs.solid_fraction()));
    r.insert("collisions".into(), json!(s.collisions));
    r.insert("wall_collisions".into(), json!(s.wall_collisions));
    r.insert(
        "collisions_per_particle".into(),
        json!(s.collisions as f64 / n as f64),
    );
    r.insert("tc_elastic_collisions".into(), json!(s.tc_elastic));
    r.insert("kinetic_energy".into(), json!(hs.kinetic_energy()));
    r.insert("rotational_energy".into(), json!(hs.rotational_energy()));
    r.insert(
        "granular_temperature".into(),
        json!(hs.granular_temperature()),
    );
    let freq = window.then(|| hs.collision_frequency());
    r.insert("collision_frequency".into(), json!(freq));
    r.insert("mean_free_time".into(), json!(freq.map(|f| 1.0 / f)));
    r.insert(
        "compressibility".into(),
        json!((window && pressure_ok).then(|| hs.compressibility())),
    );
    r.insert(
        "pressure".into(),
        json!((window && pressure_ok).then(|| hs.pressure())),
    );
    r.insert("measured_time".into(), json!(hs.time - s.window_start));
    let (ks, ks_critical) = velocity_ks(&hs);
    let vd_path = opts.out.join("velocity_distribution.csv");
    write_velocity_distribution(&hs, &vd_path).map_err(io_err(&vd_path))?;
    r.insert("velocity_ks_statistic".into(), json!(ks));
    r.insert("velocity_ks_critical_1pct".into(), json!(ks_critical));
    if hs.settings.law.is_elastic()
        && hs.settings.wall_law.is_elastic()
        && hs.settings.gravity == Vec3::ZERO
    {
        let e = hs.kinetic_energy() + hs.rotational_energy();
        r.insert(
            "energy_drift".into(),
            json!((e - state.energy0) / state.energy0),
        );
    }
    if monodisperse && pressure_ok {
        r.insert(
            "compressibility_cs".into(),
            json!(carnahan_starling(hs.solid_fraction())),
        );
        r.insert(
            "collision_frequency_enskog".into(),
            json!(enskog_collision_frequency(
                hs.solid_fraction(),
                2.0 * hs.radius(0),
                hs.granular_temperature()
            )),
        );
    }
    let coll = (s.collisions - state.collisions0) as f64;
    let events = (s.events() - state.events0) as f64;
    let timing = json!({
        "loop_s": state.loop_s,
        "collisions_per_s": coll / state.loop_s.max(1e-12),
        "events_per_s": events / state.loop_s.max(1e-12),
        "events_per_collision": events / coll.max(1.0),
        "cell_crossings_per_collision": s.cell_crossings as f64 / s.collisions.max(1) as f64,
        "recalculations_per_collision": s.recalculations as f64 / s.collisions.max(1) as f64,
        "bytes_per_particle": hs.bytes_per_particle(),
    });
    let vtk = case.output.vtk.then_some("particles.pvd");
    finish(
        &opts.out,
        Ending {
            case,
            steps: s.collisions,
            sim_time: hs.time,
            wall_start,
            status,
            error,
            restarted_from: opts.restart.clone(),
            derived,
            checkpoint: last_checkpoint,
        },
        Value::Object(r),
        timing,
        ("particles", vtk),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_cdf_matches_tabulated_values() {
        // Abramowitz & Stegun table 26.1
        for (x, p) in [
            (0.0, 0.5),
            (1.0, 0.841344746),
            (-1.96, 0.024997895),
            (2.5, 0.993790335),
        ] {
            assert!((normal_cdf(x) - p).abs() < 2e-7, "{x}: {}", normal_cdf(x));
        }
    }
}
