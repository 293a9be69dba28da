//! Unresolved CFD-DEM validation cases (issue #7): the momentum balance of gas and particles,
//! a single particle settling to the closure's terminal velocity, a fixed bed against Ergun,
//! and a bed fluidized by a rising then falling gas velocity against its weight and the
//! Wen-Yu / Ergun minimum fluidization velocity. The tests in `crates/cases/tests/cfdem.rs`
//! run the same scenarios through these functions.

use super::hard::run_text;
use super::num;
use super::{Check, Curve, Plot, Validation};
use crate::cfdem_run::{self, CfdDemScenario};
use crate::config::parse_case;
use granflow_core::{Error, Result};
use granflow_couple::closure;

/// A periodic box of gas with 300 spheres (d = 0.5 mm) moving at random, cells of 1 mm.
pub const PERIODIC: &str = r#"
[run]
name = "momentum"
duration = 0.002
dt = 2.0e-6
seed = 7

[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.006, 0.006, 0.006]
periodic = [true, true, true]
gravity = [0.0, 0.0, 0.0]

[contact]
model = "linear"
stiffness = 200.0
restitution = 0.8
friction = 0.3

[[species]]
name = "glass"
density = 2500.0
diameter = 5.0e-4
count = 300

[particles]
placement = "lattice"
spacing = 7.5e-4
jitter = 5.0e-5
velocity_spread = 0.5

[gas]
cells = [6, 6, 6]
substeps = 10
outlet = false
closure = "beetstra-2007"
"#;

/// One glass sphere (d = 0.1 mm) released in still air in a closed box of 1.5 mm cells.
pub const SETTLE: &str = r#"
[run]
name = "settle-one"
duration = 0.5
dt = 4.0e-6

[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.015, 0.015, 0.15]
gravity = [0.0, 0.0, -9.81]

[contact]
model = "linear"
stiffness = 100.0
restitution = 0.8

[[species]]
name = "glass"
density = 2500.0
diameter = 1.0e-4
count = 0

[[particles.list]]
position = [0.0075, 0.0075, 0.14]

[gas]
cells = [10, 10, 100]
substeps = 25
outlet = false
closure = "beetstra-2007"
"#;

/// A fixed bed: 1 mm spheres on a simple cubic lattice (phi = pi/6), periodic sides, air
/// from below; 8 spheres per 2 mm cell.
pub const FIXED_BED: &str = r#"
[run]
name = "fixed-bed"
duration = 0.05
dt = 1.0e-5

[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.008, 0.008, 0.04]
periodic = [true, true, false]
gravity = [0.0, 0.0, -9.81]

[contact]
model = "linear"
stiffness = 1000.0
restitution = 0.8

[[species]]
name = "glass"
density = 2500.0
diameter = 1.0e-3
count = 1024

[particles]
placement = "lattice"
spacing = 1.0e-3
jitter = 0.0
allow_overlap = true     # touching spheres, held in place
region = { lo = [0.0, 0.0, 0.004], hi = [0.0080001, 0.0080001, 0.0200001] }

[gas]
cells = [4, 4, 20]
substeps = 5
fixed_particles = true
closure = "gidaspow"
inflow_velocity = 0.1
"#;

/// The fluidization ramp (examples/fluidized-bed-ramp.toml).
pub const RAMP: &str = include_str!("../../../../examples/fluidized-bed-ramp.toml");

const SRC_ERGUN: &str = "Ergun (1952): -dP/dz = 150 mu phi^2 U / (eps^3 d^2) + 1.75 rho phi U^2 / (eps^3 d); issue #7, point 3: 5 %";
const SRC_TERMINAL: &str = "the closure's single-particle limit, 3 pi mu d v F(0, Re) = (rho_p - rho_g) V g (Beetstra et al. 2007); issue #7, point 2: 2 %";
const SRC_WEIGHT: &str = "force balance: above minimum fluidization the gas carries the bed, dp = (M - rho_g V) g / A; issue #7, point 4: 3 %";
const SRC_UMF: &str = "Wen & Yu (1966) Re_mf = sqrt(33.7^2 + 0.0408 Ar) - 33.7; Ergun (1952) at the interior void fraction of the falling fixed-bed branch (the bed's floor and surface layers left out); issue #7, point 4: 15 %";
const SRC_MOMENTUM: &str = "Newton's third law: the drag and pressure impulses the particles receive are those the gas loses; issue #7, point 1: round-off (1e-12 of sum m |v|)";

/// The numeric rows of a CSV file below its header, each cut to the fields that parse and
/// kept when it has at least `min_fields` of them.
fn csv_rows(path: &std::path::Path, min_fields: usize) -> Result<Vec<Vec<f64>>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path.display(), e))?;
    Ok(text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .filter_map(|x| x.parse().ok())
                .collect::<Vec<f64>>()
        })
        .filter(|f| f.len() >= min_fields)
        .collect())
}

/// Builds a CFD-DEM case from its text and overrides.
pub fn build(text: &str, set: &[String]) -> Result<CfdDemScenario> {
    let case = parse_case(text, set)?;
    cfdem_run::build(&case, std::path::Path::new("."))
}

/// Periodic box without gravity: (momentum moved from the particles to the gas, drift of the
/// total, scale sum m |v|) after `steps` gas steps, kg m/s.
pub fn momentum_drift(mapping: &str, steps: usize) -> Result<(f64, f64, f64)> {
    let mut set = vec![format!("gas.mapping=\"{mapping}\"")];
    if mapping == "kernel" {
        set.push("gas.kernel_width=8e-4".into());
    }
    momentum_drift_with(&set, steps)
}

/// [`momentum_drift`] with the case's overrides given whole.
pub fn momentum_drift_with(set: &[String], steps: usize) -> Result<(f64, f64, f64)> {
    let mut s = build(PERIODIC, set)?;
    let c = &mut s.coupled;
    let (g0, p0) = c.momentum();
    let scale: f64 = c
        .dem
        .particles
        .velocity
        .iter()
        .zip(&c.dem.particles.mass)
        .map(|(v, m)| m * v.length())
        .sum();
    for _ in 0..steps {
        c.step()?;
    }
    let (g1, p1) = c.momentum();
    Ok(((g1 - g0).length(), (g1 + p1 - g0 - p0).length(), scale))
}

/// The settling sphere: (time, downward speed) samples and the closure's terminal velocity.
pub fn settling(until: f64) -> Result<(Vec<(f64, f64)>, f64)> {
    settling_with(&[], until)
}

/// [`settling`] with overrides of the case.
pub fn settling_with(set: &[String], until: f64) -> Result<(Vec<(f64, f64)>, f64)> {
    let mut s = build(SETTLE, set)?;
    let c = &mut s.coupled;
    let p = &c.dem.particles;
    let d = 2.0 * p.radius[0];
    let rho_p = p.mass[0] / (std::f64::consts::PI / 6.0 * d.powi(3));
    let v_t = closure::single_particle_terminal_velocity(
        c.closure.as_dyn(),
        d,
        rho_p,
        c.gas.settings.density,
        c.gas.settings.density * c.gas.settings.viscosity,
        9.81,
    );
    let mut trace = vec![(0.0, 0.0)];
    let mut k = 0;
    while c.gas.time < until {
        c.step()?;
        k += 1;
        if k % 20 == 0 {
            trace.push((c.gas.time, -c.dem.particles.velocity[0].z));
        }
        if c.dem.particles.position[0].z < 0.01 {
            return Err(Error::unstable(
                "settling",
                "the sphere reached the floor before its terminal velocity",
            ));
        }
    }
    trace.push((c.gas.time, -c.dem.particles.velocity[0].z));
    Ok((trace, v_t))
}

/// The fixed bed at superficial velocity `u`: (-dP/dz inside the bed less the gas's weight,
/// Ergun at the bed's void fraction, that void fraction).
pub fn fixed_bed(u: f64) -> Result<(f64, f64, f64)> {
    let mut s = build(FIXED_BED, &[format!("gas.inflow_velocity={u}")])?;
    let c = &mut s.coupled;
    for _ in 0..400 {
        c.step()?;
    }
    let grid = *c.gas.grid();
    let p = c.gas.compact(&c.gas.p);
    let eps = c.gas.compact(&c.gas.eps_cell);
    let n = grid.cells[0] * grid.cells[1];
    let layer =
        |k: usize, f: &[f64]| -> f64 { f[k * n..(k + 1) * n].iter().sum::<f64>() / n as f64 };
    // the bed fills cell layers 2..=9 (z from 4 to 20 mm); the gradient between the centres
    // of layers 3 and 8 lies inside it
    let (k0, k1) = (3, 8);
    let dz = (k1 - k0) as f64 * grid.spacing[2];
    let rho = c.gas.settings.density;
    let grad = (layer(k0, &p) - layer(k1, &p)) / dz - rho * 9.81;
    let e = (k0..=k1).map(|k| layer(k, &eps)).sum::<f64>() / (k1 - k0 + 1) as f64;
    let mu = rho * c.gas.settings.viscosity;
    let ergun = closure::ergun_pressure_gradient(1.0 - e, 1e-3, mu, rho, u);
    Ok((grad, ergun, e))
}

/// Points 1-3: momentum balance, settling, fixed bed.
pub fn validate_cfdem() -> Result<Validation> {
    let mut v = Validation {
        name: "cfdem".into(),
        title: "Unresolved CFD-DEM: momentum balance, a settling sphere, a fixed bed against Ergun"
            .into(),
        ..Default::default()
    };
    for mapping in ["centre", "volume", "kernel"] {
        let (moved, drift, scale) = momentum_drift(mapping, 100)?;
        v.checks.push(Check::absolute(
            format!("periodic box, {mapping} mapping: |total momentum change| / sum m|v| (moved between phases {:.2e})", moved / scale),
            drift / scale,
            0.0,
            1e-12,
            SRC_MOMENTUM,
        ));
    }
    let (trace, v_t) = settling(0.25)?;
    let v_end = trace.last().map(|p| p.1).unwrap_or(f64::NAN);
    v.checks.push(Check::relative(
        "settling 0.1 mm glass sphere in air (cells 15 d): terminal velocity, m/s",
        v_end,
        v_t,
        0.02,
        SRC_TERMINAL,
    ));
    v.plots.push(Plot {
        file: "cfdem_settling.png".into(),
        title: "A 0.1 mm glass sphere settling in air (closed box, 1.5 mm cells)".into(),
        x_label: "t (s)".into(),
        y_label: "downward velocity (m/s)".into(),
        curves: vec![
            Curve {
                label: "granflow CFD-DEM".into(),
                points: trace.clone(),
                markers: true,
            },
            Curve {
                label: "terminal velocity (Beetstra 2007, phi = 0)".into(),
                points: vec![(0.0, v_t), (trace.last().unwrap().0, v_t)],
                markers: false,
            },
        ],
        log_y: false,
    });
    let mut computed = Vec::new();
    let mut reference = Vec::new();
    for u in [0.05, 0.1, 0.2, 0.3, 0.4] {
        let (grad, ergun, e) = fixed_bed(u)?;
        v.checks.push(Check::relative(
            format!("fixed bed (eps {e:.3}), U = {u} m/s: -dP/dz, Pa/m"),
            grad,
            ergun,
            0.05,
            SRC_ERGUN,
        ));
        computed.push((u, grad));
        reference.push((u, ergun));
    }
    v.plots.push(Plot {
        file: "cfdem_ergun.png".into(),
        title: "Fixed bed of 1 mm spheres (phi = 0.524): pressure gradient against Ergun".into(),
        x_label: "superficial velocity U (m/s)".into(),
        y_label: "-dP/dz (Pa/m)".into(),
        curves: vec![
            Curve {
                label: "granflow CFD-DEM (Gidaspow closure)".into(),
                points: computed,
                markers: true,
            },
            Curve {
                label: "Ergun (1952)".into(),
                points: reference,
                markers: false,
            },
        ],
        log_y: false,
    });
    Ok(v)
}

/// Point 4: the fluidization ramp.
pub fn validate_fluidization() -> Result<Validation> {
    let mut v = Validation {
        name: "fluidization".into(),
        title: "A bed of 1,600 glass spheres (2 mm) fluidized by a rising, holding, then falling air velocity"
            .into(),
        ..Default::default()
    };
    let out = std::env::temp_dir().join(format!("granflow-hs-fluidization-{}", std::process::id()));
    let s = run_text(RAMP, &[], "fluidization")?;
    let r = &s["results"];
    let (plateau, weight) = (num(r, "dp_plateau")?, num(r, "bed_weight_per_area")?);
    v.checks.push(Check::relative(
        "pressure-drop plateau above minimum fluidization, Pa",
        plateau,
        weight,
        0.03,
        SRC_WEIGHT,
    ));
    let rate = num(r, "momentum_rate_plateau")?;
    v.checks.push(Check::relative(
        "plateau plus the floor's load less the particles' momentum change per area and time, over the hold (momentum balance of the bed), Pa",
        plateau + num(r, "wall_load_plateau")? - rate,
        weight,
        0.01,
        "momentum balance of the particles over the hold: gas pressure drop and floor load carry the weight and change the bed's momentum (every gas step averaged)",
    ));
    let u_mf = num(r, "u_mf")?;
    for (key, what) in [("u_mf_wen_yu", "Wen-Yu"), ("u_mf_ergun", "Ergun")] {
        v.checks.push(Check::relative(
            format!("minimum fluidization velocity against {what}, m/s"),
            u_mf,
            num(r, key)?,
            0.15,
            SRC_UMF,
        ));
    }
    v.notes.push(format!(
        "void fraction of the settled bed {:.3} (its interior {:.3}), of the falling fixed-bed branch's interior {:.3} (Ergun's estimate takes it; Ergun at the settled bed's {:.3}: {:.3} m/s), at u_mf {:.3}; floor load during the hold {:.1} Pa, the particles' momentum change {:.1} Pa, plateau plus floor load: {:.1} Pa; particle-steps/s {:.3e}; gas {:.1} s, mapping {:.1} s, drag {:.1} s, DEM {:.1} s of {:.1} s",
        num(r, "void_fraction_initial")?,
        num(r, "void_fraction_interior_initial")?,
        num(r, "void_fraction_fixed_branch")?,
        num(r, "void_fraction_initial")?,
        num(r, "u_mf_ergun_initial")?,
        num(r, "void_fraction_mf")?,
        num(r, "wall_load_plateau")?,
        rate,
        plateau + num(r, "wall_load_plateau")?,
        num(&s["timing"], "particle_steps_per_s")?,
        num(&s["timing"], "gas_s")?,
        num(&s["timing"], "mapping_s")?,
        num(&s["timing"], "drag_s")?,
        num(&s["timing"], "dem_s")?,
        num(&s["timing"], "loop_s")?,
    ));
    // the curve from series.csv
    let mut rising = Vec::new();
    let mut falling = Vec::new();
    let mut last_u = 0.0;
    let mut peaked = false;
    for f in csv_rows(&out.join("series.csv"), 5)? {
        let (u, dp) = (f[2], f[3]);
        if u < last_u {
            peaked = true;
        }
        last_u = u;
        if u > 0.0 {
            if peaked { &mut falling } else { &mut rising }.push((u, dp));
        }
    }
    let u_max = rising.iter().map(|p| p.0).fold(0.0, f64::max);
    let h = num(r, "bed_height")?;
    let ergun = |eps: f64| -> Vec<(f64, f64)> {
        (0..=40)
            .map(|i| {
                let u = u_max * i as f64 / 40.0;
                (
                    u,
                    (closure::ergun_pressure_gradient(1.0 - eps, 2e-3, 1.8e-5, 1.2, u) * h)
                        .min(2.0 * weight),
                )
            })
            .collect()
    };
    v.plots.push(Plot {
        file: "fluidization_curve.png".into(),
        title: "Bed pressure drop against superficial velocity (rise, then fall)".into(),
        x_label: "superficial velocity U (m/s)".into(),
        y_label: "pressure drop (Pa)".into(),
        curves: vec![
            Curve {
                label: "granflow, rising".into(),
                points: rising,
                markers: true,
            },
            Curve {
                label: "granflow, falling".into(),
                points: falling,
                markers: true,
            },
            Curve {
                label: "bed weight per area".into(),
                points: vec![(0.0, weight), (u_max, weight)],
                markers: false,
            },
            Curve {
                label: "Ergun, the settled bed's mean void fraction".into(),
                points: ergun(num(r, "void_fraction_initial")?),
                markers: false,
            },
            Curve {
                label: "Ergun, the falling fixed bed's interior".into(),
                points: ergun(num(r, "void_fraction_fixed_branch")?),
                markers: false,
            },
        ],
        log_y: false,
    });
    Ok(v)
}

/// The Goldschmidt bed (examples/fluidized-bed-goldschmidt.toml).
pub const GOLDSCHMIDT: &str = include_str!("../../../../examples/fluidized-bed-goldschmidt.toml");

/// Point 5 in part: the pseudo-2-D bubbling bed of 24,750 spheres, 1.2 s with the averages
/// and the bubbles over its last 0.6 s (the start-up's first eruption and collapse left out): the time-averaged solid fraction as a picture and across the bed at
/// two heights, the particles' vertical velocity there, and the bed's momentum balance. No
/// published experiment with numbers was found to put beside it (see
/// crates/cases/data/README-fluidized-bed-profiles.md).
pub fn validate_bubbling() -> Result<Validation> {
    let mut v = Validation {
        name: "bubbling".into(),
        title: "Pseudo-2-D bubbling bed (24,750 glass spheres of 2.5 mm, U = 1.875 m/s, DPMFoam's Goldschmidt case): time-averaged solid fraction and particle velocity".into(),
        ..Default::default()
    };
    let set: Vec<String> = [
        "run.duration=1.2",
        "gas.average_from=0.6",
        "output.every=100",
        "output.vtk=false",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let s = run_text(GOLDSCHMIDT, &set, "bubbling")?;
    let out = std::env::temp_dir().join(format!("granflow-hs-bubbling-{}", std::process::id()));
    let r = &s["results"];
    let weight = num(r, "bed_weight_per_area")?;
    // the bed's momentum balance over the averaging window, every gas step averaged
    let (dp, load) = (
        num(r, "pressure_drop_average")?,
        num(r, "wall_load_average")?,
    );
    let rate = num(r, "momentum_rate_average")?;
    v.checks.push(Check::relative(
        "time-averaged pressure drop plus wall load less the particles' momentum change per area and time (0.6 - 1.2 s, every gas step), Pa",
        dp + load - rate,
        weight,
        0.01,
        "momentum balance of the particles over the window: gas pressure drop and walls carry the weight and change the bed's momentum",
    ));
    v.checks.push(Check::relative(
        "time-averaged pressure drop plus wall load (0.6 - 1.2 s, every gas step), Pa",
        dp + load,
        weight,
        0.10,
        "force balance of the bed: the gas and the walls carry its weight; 10 %, as the bed's momentum changes over a window of a few bubble periods",
    ));
    // the pressure drop's fluctuation, from the rows of series.csv
    let rows: Vec<f64> = csv_rows(&out.join("series.csv"), 17)?
        .into_iter()
        .filter(|f| f[1] >= 0.6)
        .map(|f| f[3])
        .collect();
    let n = rows.len();
    let mean = rows.iter().sum::<f64>() / n.max(1) as f64;
    let spread = (rows.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n.max(1) as f64).sqrt();
    // bubbles over the averaging window (gas.average_from on): bubbles.csv and the results
    let burst = num(r, "bubbles_burst")?;
    v.checks.push(Check::at_least(
        "bubbles that rose to the surface and burst (0.6 - 1.2 s)",
        burst,
        1.0,
        "issue #7, point 5: the bed forms and bursts bubbles (cells of void fraction > 0.8, face-connected, tracked by overlap: crates/cases/src/bubbles.rs)",
    ));
    v.notes.push(format!(
        "bubbles (void fraction > 0.8): {:.2} in the bed on average, mean equivalent diameter (circle of the bubble's area in the front plane) {:.1} mm, mean rise velocity {:.3} m/s, i.e. {:.2} sqrt(g d_b); {} formed, {} burst at the surface, {} collapsed inside the bed, over {} samples",
        num(r, "bubble_count_mean")?,
        num(r, "bubble_diameter_mean")? * 1e3,
        num(r, "bubble_rise_velocity_mean")?,
        num(r, "bubble_rise_velocity_mean")?
            / (9.81 * num(r, "bubble_diameter_mean")?).max(1e-30).sqrt(),
        num(r, "bubbles_formed")?,
        burst,
        num(r, "bubbles_collapsed")?,
        num(r, "bubble_samples")?,
    ));
    v.notes.push(format!(
        "pressure drop {dp:.0} Pa averaged over every gas step (weight {weight:.0} Pa), wall load {load:.1} Pa, the particles' momentum change {rate:.1} Pa; the rows' pressure drop fluctuates by {spread:.0} Pa (standard deviation of {n} samples): the bed bubbles; average void fraction {:.3}; particle-steps/s {:.3e} ({} threads). No published experiment with numeric profiles for this bed was found to compare with (issue #7, point 5, is open).",
        num(r, "average_void_fraction")?,
        num(&s["timing"], "particle_steps_per_s")?,
        s["threads"],
    ));
    let counts: Vec<(f64, f64)> = csv_rows(&out.join("bubbles.csv"), 4)?
        .into_iter()
        .map(|f| (f[1], f[2]))
        .collect();
    v.plots.push(Plot {
        file: "bubbling_bubbles.png".into(),
        title: "Bubbles in the bed (void fraction > 0.8) against time".into(),
        x_label: "time (s)".into(),
        y_label: "number of bubbles".into(),
        curves: vec![Curve {
            label: "granflow".into(),
            points: counts,
            markers: true,
        }],
        log_y: false,
    });
    let rows = csv_rows(&out.join("profiles.csv"), 4)?;
    let (ny, nz) = (30usize, 90usize);
    if rows.len() != ny * nz {
        return Err(Error::unstable(
            "validation",
            format!("profiles.csv has {} rows, expected {}", rows.len(), ny * nz),
        ));
    }
    v.pictures.push(super::Picture {
        file: "bubbling_solid_fraction.png".into(),
        title: "Time-averaged solid fraction, 0.6 - 1.2 s (depth-averaged)".into(),
        x_label: "y (m)".into(),
        y_label: "z (m)".into(),
        value_label: "solid fraction".into(),
        cells: [ny, nz],
        extent: [0.0, 0.15, 0.0, 0.45],
        values: rows.iter().map(|r| 1.0 - r[2]).collect(),
        range: [0.0, 0.6],
    });
    let mut phi_curves = Vec::new();
    let mut v_curves = Vec::new();
    for height in [0.05, 0.1] {
        let layer = ((height / 0.005) as usize).min(nz - 1);
        let z = rows[layer * ny][0];
        let slice = &rows[layer * ny..(layer + 1) * ny];
        phi_curves.push(Curve {
            label: format!("granflow, z = {:.0} mm", z * 1e3),
            points: slice.iter().map(|r| (r[1], 1.0 - r[2])).collect(),
            markers: true,
        });
        v_curves.push(Curve {
            label: format!("granflow, z = {:.0} mm", z * 1e3),
            points: slice.iter().map(|r| (r[1], r[3])).collect(),
            markers: true,
        });
    }
    v.plots.push(Plot {
        file: "bubbling_solid_fraction_profiles.png".into(),
        title: "Time-averaged solid fraction across the bed".into(),
        x_label: "y (m)".into(),
        y_label: "solid fraction".into(),
        curves: phi_curves,
        log_y: false,
    });
    v.plots.push(Plot {
        file: "bubbling_particle_velocity_profiles.png".into(),
        title: "Time-averaged vertical particle velocity across the bed".into(),
        x_label: "y (m)".into(),
        y_label: "particle velocity v_z (m/s)".into(),
        curves: v_curves,
        log_y: false,
    });
    Ok(v)
}
