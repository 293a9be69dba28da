//! Validation cases: each runs the solver on a problem with a known answer and returns the
//! computed figures beside the reference, with the tolerance and the source of each.
//! `granflow validate` turns these into a report with plots; the tests in tests/ assert them.

pub mod cfd;
pub mod cfdem;
pub mod drag;
pub mod hard;
pub mod lbm;
pub mod soft_gas;
pub mod vibrated;

use crate::build::{self, Scenario};
use crate::config::parse_case;
use crate::probes::{self, CollisionProbe, TakeoffProbe};
use granflow_core::{Result, Vec3};
use granflow_solid::{ContactModel, Dem, diagnostics};
use std::f64::consts::PI;
use std::path::Path;

/// A number from a summary's results (or any JSON object); missing is an error of the case.
pub(crate) fn num(v: &serde_json::Value, key: &str) -> Result<f64> {
    v[key].as_f64().ok_or_else(|| {
        granflow_core::Error::unstable("validation", format!("results.{key} is missing: {v}"))
    })
}

/// One computed figure against its reference.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub quantity: String,
    pub computed: f64,
    pub reference: f64,
    /// the largest accepted |computed - reference| / |reference| (or absolute, see `absolute`)
    pub tolerance: f64,
    pub absolute: bool,
    /// a lower bound: passes where computed >= reference (the error is the shortfall)
    pub at_least: bool,
    pub source: String,
}

impl Check {
    pub fn relative(
        quantity: impl Into<String>,
        computed: f64,
        reference: f64,
        tolerance: f64,
        source: &str,
    ) -> Self {
        Check {
            quantity: quantity.into(),
            computed,
            reference,
            tolerance,
            absolute: false,
            at_least: false,
            source: source.into(),
        }
    }

    /// computed >= minimum.
    pub fn at_least(
        quantity: impl Into<String>,
        computed: f64,
        minimum: f64,
        source: &str,
    ) -> Self {
        Check {
            at_least: true,
            ..Check::absolute(quantity, computed, minimum, 0.0, source)
        }
    }

    /// |computed - reference| <= tolerance.
    pub fn absolute(
        quantity: impl Into<String>,
        computed: f64,
        reference: f64,
        tolerance: f64,
        source: &str,
    ) -> Self {
        Check {
            absolute: true,
            ..Check::relative(quantity, computed, reference, tolerance, source)
        }
    }

    pub fn error(&self) -> f64 {
        if self.at_least {
            (self.reference - self.computed).max(0.0)
        } else if self.absolute {
            (self.computed - self.reference).abs()
        } else {
            ((self.computed - self.reference) / self.reference).abs()
        }
    }

    pub fn passed(&self) -> bool {
        self.error() <= self.tolerance
    }
}

/// A line or set of points for a plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// draw as markers (computed) rather than a line (reference)
    pub markers: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// PNG file name
    pub file: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub curves: Vec<Curve>,
    pub log_y: bool,
}

/// A picture of a field on a 2-D grid of cells (a heat map).
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    /// PNG file name
    pub file: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// what the colours mean
    pub value_label: String,
    /// cells along x and y
    pub cells: [usize; 2],
    /// [x_lo, x_hi, y_lo, y_hi], m
    pub extent: [f64; 4],
    /// cell values, x fastest
    pub values: Vec<f64>,
    /// the colour scale's ends
    pub range: [f64; 2],
}

/// The outcome of one validation case.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Validation {
    pub name: String,
    pub title: String,
    pub checks: Vec<Check>,
    pub plots: Vec<Plot>,
    /// heat maps of fields
    pub pictures: Vec<Picture>,
    /// figures reported without a pass/fail bound
    pub notes: Vec<String>,
}

impl Validation {
    pub fn passed(&self) -> bool {
        self.checks.iter().all(Check::passed)
    }
}

/// Builds a scenario from case text with overrides.
pub fn scenario(text: &str, overrides: &[String]) -> Result<Scenario> {
    let case = parse_case(text, overrides)?;
    let mut s = build::build(&case, Path::new("."))?;
    s.dem.initialize()?;
    Ok(s)
}

const SRC_LSD: &str = "analytic linear spring-dashpot: t_c = pi/sqrt(k/m - (eta/2m)^2), e = exp(-eta t_c/2m) \
                       (e.g. Schafer, Dippel & Wolf, J. Phys. I France 6, 1996)";

/// Head-on collision: measured restitution and contact time for particle-particle or
/// particle-wall impact, against the analytic values.
pub struct Impact {
    pub restitution_measured: f64,
    pub restitution_analytic: f64,
    pub contact_time_measured: f64,
    pub contact_time_analytic: f64,
}

pub const HEAD_ON: &str = include_str!("../../../examples/head-on.toml");

const WALL_IMPACT: &str = r#"
[run]
name = "wall-impact"
duration = 4.0e-4
[output]
vtk = false
[domain]
lo = [-0.005, -0.005, 0.0]
hi = [0.005, 0.005, 0.01]
gravity = [0.0, 0.0, 0.0]
[contact]
stiffness = 1000.0
restitution = 0.9
friction = 0.0
[[species]]
name = "glass"
density = 2500.0
diameter = 1.0e-3
[[particles.list]]
position = [0.0, 0.0, 0.00055]
velocity = [0.0, 0.0, -1.0]
[probe]
collision = true
"#;

/// Runs one impact. `wall`: sphere against the floor instead of two spheres.
pub fn impact(restitution: f64, wall: bool, steps_per_contact: f64) -> Result<Impact> {
    let text = if wall { WALL_IMPACT } else { HEAD_ON };
    let mut s = scenario(
        text,
        &[
            format!("contact.restitution={restitution}"),
            format!("run.steps_per_contact={steps_per_contact}"),
        ],
    )?;
    let mut probe = CollisionProbe::default();
    probe.observe(&s.dem);
    while probe.end.is_none() && s.dem.time < 4e-3 {
        s.dem.step()?;
        probe.observe(&s.dem);
    }
    let key = if wall {
        "contact_time_wall"
    } else {
        "contact_time"
    };
    let rkey = if wall {
        "restitution_wall"
    } else {
        "restitution"
    };
    Ok(Impact {
        restitution_measured: probe.restitution.unwrap_or(f64::NAN),
        restitution_analytic: s.derived[rkey],
        contact_time_measured: probe.contact_time.unwrap_or(f64::NAN),
        contact_time_analytic: s.derived[key],
    })
}

pub fn validate_head_on() -> Result<Validation> {
    let mut v = Validation {
        name: "head-on".into(),
        title: "Head-on particle-particle and particle-wall collisions (linear spring-dashpot, dt = t_c/200)".into(),
        ..Default::default()
    };
    let mut e_pp = Vec::new();
    let mut e_pw = Vec::new();
    let mut line = Vec::new();
    for e in [0.5, 0.7, 0.9, 1.0] {
        line.push((e, e));
        for wall in [false, true] {
            let r = impact(e, wall, 200.0)?;
            let kind = if wall { "wall" } else { "pair" };
            v.checks.push(Check::relative(
                format!("restitution, {kind}, e = {e}"),
                r.restitution_measured,
                r.restitution_analytic,
                5e-3,
                SRC_LSD,
            ));
            v.checks.push(Check::relative(
                format!("contact time, {kind}, e = {e} [s]"),
                r.contact_time_measured,
                r.contact_time_analytic,
                5e-3,
                SRC_LSD,
            ));
            if wall {
                e_pw.push((e, r.restitution_measured));
            } else {
                e_pp.push((e, r.restitution_measured));
            }
        }
    }
    v.plots.push(Plot {
        file: "head_on_restitution.png".into(),
        title: "Restitution: measured against the set value".into(),
        x_label: "e (set)".into(),
        y_label: "e (measured)".into(),
        curves: vec![
            Curve {
                label: "analytic".into(),
                points: line,
                markers: false,
            },
            Curve {
                label: "particle-particle".into(),
                points: e_pp,
                markers: true,
            },
            Curve {
                label: "particle-wall".into(),
                points: e_pw,
                markers: true,
            },
        ],
        log_y: false,
    });
    // first-order convergence in dt: the dashpot sees the half-step velocity (as in LAMMPS nve/sphere)
    let mut conv = Vec::new();
    for n in [25.0, 50.0, 100.0, 200.0, 400.0] {
        let r = impact(0.5, false, n)?;
        conv.push((
            n,
            (r.restitution_measured / r.restitution_analytic - 1.0).abs(),
        ));
    }
    v.notes.push(format!(
        "e = 0.5, pair: |relative restitution error| against steps per contact {:?} (first order in dt)",
        conv.iter().map(|c| (c.0, format!("{:.2e}", c.1))).collect::<Vec<_>>()
    ));
    v.plots.push(Plot {
        file: "head_on_convergence.png".into(),
        title: "Restitution error against time step, e = 0.5, pair".into(),
        x_label: "steps per contact t_c/dt".into(),
        y_label: "|e_measured/e - 1|".into(),
        curves: vec![Curve {
            label: "granflow".into(),
            points: conv,
            markers: true,
        }],
        log_y: true,
    });
    // Hertz: elastic contact time against Johnson's formula
    let hertz = hertz_impact(1.0, 1.0)?;
    v.checks.push(Check::relative(
        "Hertz elastic contact time, pair, v = 1 m/s [s]",
        hertz.contact_time_measured,
        hertz.contact_time_elastic,
        5e-3,
        "Hertz: t_c = 2.868 (m*^2/(R* E*^2 v))^(1/5) (Johnson, Contact Mechanics, 1985, sec. 11.4)",
    ));
    for (e, speed) in [(0.5, 1.0), (0.5, 0.1), (0.9, 1.0), (0.9, 0.1)] {
        let h = hertz_impact(speed, e)?;
        v.checks.push(Check::relative(
            format!("Hertz restitution, pair, e = {e}, v = {speed} m/s"),
            h.restitution_measured,
            e,
            5e-3,
            "Tsuji et al. (Powder Technol. 71, 1992): with eta ~ sqrt(S_n m*) the restitution does not depend on the impact speed; beta from ln e sets it to e",
        ));
    }
    Ok(v)
}

/// Hertz impact of two spheres at relative speed v with restitution e: measured restitution,
/// measured contact time and, for e = 1, Johnson's elastic contact time.
pub struct HertzImpact {
    pub restitution_measured: f64,
    pub contact_time_measured: f64,
    pub contact_time_elastic: f64,
}

pub fn hertz_impact(v: f64, restitution: f64) -> Result<HertzImpact> {
    // the Hertz model takes Young's modulus instead of a spring stiffness
    let text = HEAD_ON
        .replace("stiffness = 1000.0       # N/m\n", "")
        .replace(
            "velocity = [0.5, 0.0, 0.0]",
            &format!("velocity = [{}, 0.0, 0.0]", 0.5 * v),
        )
        .replace(
            "velocity = [-0.5, 0.0, 0.0]",
            &format!("velocity = [{}, 0.0, 0.0]", -0.5 * v),
        );
    let mut s = scenario(
        &text,
        &[
            "contact.model=hertz".into(),
            "contact.youngs_modulus=1e7".into(),
            format!("contact.restitution={restitution}"),
            "run.steps_per_contact=200".into(),
            format!("run.impact_velocity={v}"),
        ],
    )?;
    let mut probe = CollisionProbe::default();
    probe.observe(&s.dem);
    while probe.end.is_none() && s.dem.time < 4e-3 {
        s.dem.step()?;
        probe.observe(&s.dem);
    }
    let ContactModel::Hertz(h) = s.dem.settings.contact else {
        unreachable!()
    };
    let p = &s.dem.particles;
    let m_eff = 0.5 * p.mass[0];
    let r_eff = 0.5 * p.radius[0];
    Ok(HertzImpact {
        restitution_measured: probe.restitution.unwrap_or(f64::NAN),
        contact_time_measured: probe.contact_time.unwrap_or(f64::NAN),
        contact_time_elastic: h.elastic_contact_time(m_eff, r_eff, v),
    })
}

/// A sphere launched sliding (no spin) on a floor with friction mu.
pub struct Sliding {
    pub slip_end_time: f64,
    pub slip_end_time_analytic: f64,
    pub rolling_speed: f64,
    pub rolling_speed_analytic: f64,
    pub trace: Vec<(f64, f64, f64)>,
}

pub fn sliding(mu: f64, v0: f64) -> Result<Sliding> {
    let (d, rho, k, g) = (1e-3, 2500.0, 1e5, 9.81);
    let m = rho * PI / 6.0 * d * d * d;
    let z = 0.5 * d - m * g / k;
    let text = format!(
        r#"
[run]
name = "sliding"
[output]
vtk = false
[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.01, 0.01, 0.01]
periodic = [true, true, false]
gravity = [0.0, 0.0, -{g}]
[contact]
stiffness = {k}
restitution = 0.5
friction = {mu}
wall_friction = {mu}
[[species]]
name = "glass"
density = {rho}
diameter = {d}
[particles]
allow_overlap = true
[[particles.list]]
position = [0.005, 0.005, {z}]
velocity = [{v0}, 0.0, 0.0]
"#
    );
    let mut s = scenario(&text, &[])?;
    let t_roll = 2.0 * v0 / (7.0 * mu * g);
    let mut slip_end = f64::NAN;
    let mut prev = (0.0, v0);
    let mut trace = Vec::new();
    let r = 0.5 * d;
    let steps = (2.0 * t_roll / s.dem.settings.dt) as u64;
    let every = (steps / 200).max(1);
    for n in 0..steps {
        s.dem.step()?;
        let p = &s.dem.particles;
        // slip velocity of the contact point: v_x - w_y R (w_y > 0 when rolling in +x)
        let slip = p.velocity[0].x - p.omega[0].y * r;
        if slip_end.is_nan() && slip <= 0.0 {
            slip_end = prev.0 + (s.dem.time - prev.0) * prev.1 / (prev.1 - slip);
        }
        prev = (s.dem.time, slip);
        if n % every == 0 {
            trace.push((s.dem.time, p.velocity[0].x, p.omega[0].y * r));
        }
    }
    Ok(Sliding {
        slip_end_time: slip_end,
        slip_end_time_analytic: t_roll,
        rolling_speed: s.dem.particles.velocity[0].x,
        rolling_speed_analytic: 5.0 * v0 / 7.0,
        trace,
    })
}

pub fn validate_sliding() -> Result<Validation> {
    let src = "rigid sphere on a plane with Coulomb friction: slip ends at t = 2 v0/(7 mu g), then rolls at 5 v0/7 \
               (e.g. Shafer, Dippel & Wolf 1996; any mechanics text)";
    let mut v = Validation {
        name: "sliding".into(),
        title: "A sphere launched sliding on a frictional floor starts to roll".into(),
        ..Default::default()
    };
    for (mu, v0) in [(0.3, 1.0), (0.1, 0.5)] {
        let s = sliding(mu, v0)?;
        v.checks.push(Check::relative(
            format!("slip end time, mu = {mu}, v0 = {v0} m/s [s]"),
            s.slip_end_time,
            s.slip_end_time_analytic,
            1e-2,
            src,
        ));
        v.checks.push(Check::relative(
            format!("rolling speed, mu = {mu}, v0 = {v0} m/s [m/s]"),
            s.rolling_speed,
            s.rolling_speed_analytic,
            1e-2,
            src,
        ));
        if mu == 0.3 {
            let tr = s.slip_end_time_analytic;
            v.plots.push(Plot {
                file: "sliding.png".into(),
                title: format!("Sliding to rolling, mu = {mu}, v0 = {v0} m/s"),
                x_label: "t [s]".into(),
                y_label: "speed [m/s]".into(),
                curves: vec![
                    Curve {
                        label: "v (centre)".into(),
                        points: s.trace.iter().map(|t| (t.0, t.1)).collect(),
                        markers: true,
                    },
                    Curve {
                        label: "omega R".into(),
                        points: s.trace.iter().map(|t| (t.0, t.2)).collect(),
                        markers: true,
                    },
                    Curve {
                        label: "analytic".into(),
                        points: vec![(0.0, v0), (tr, 5.0 * v0 / 7.0), (2.0 * tr, 5.0 * v0 / 7.0)],
                        markers: false,
                    },
                ],
                log_y: false,
            });
        }
    }
    Ok(v)
}

/// Elastic frictionless gas in a periodic box.
pub struct GasRun {
    pub particles: usize,
    pub collisions_per_particle: f64,
    pub energy_drift: f64,
    pub max_energy_deviation: f64,
    pub momentum_error: f64,
    pub spin_error: f64,
    pub energy_trace: Vec<(f64, f64)>,
}

pub fn elastic_gas(n: usize, collisions_per_particle: f64, seed: u64) -> Result<GasRun> {
    let d = 1e-3;
    let phi = 0.3;
    let l = (n as f64 * PI / 6.0 * d * d * d / phi).cbrt();
    let text = format!(
        r#"
[run]
name = "elastic-gas"
seed = {seed}
steps_per_contact = 50
[output]
vtk = false
[domain]
lo = [0.0, 0.0, 0.0]
hi = [{l}, {l}, {l}]
periodic = [true, true, true]
gravity = [0.0, 0.0, 0.0]
[contact]
stiffness = 1000.0
restitution = 1.0
friction = 0.0
[[species]]
name = "glass"
density = 2500.0
diameter = {d}
count = {n}
[particles]
placement = "random"
velocity_spread = 0.5
"#
    );
    let mut s = scenario(&text, &[])?;
    // remove the mean velocity so that the gas is at rest as a whole
    let p0 = diagnostics::linear_momentum(&s.dem) / s.dem.particles.total_mass();
    for v in s.dem.particles.velocity.iter_mut() {
        *v -= p0;
    }
    let e0 = diagnostics::energies(&s.dem).total();
    let mom0 = diagnostics::linear_momentum(&s.dem);
    let scale: f64 = (0..n)
        .map(|i| s.dem.particles.mass[i] * s.dem.particles.velocity[i].length())
        .sum();
    let mut max_dev: f64 = 0.0;
    let mut trace = vec![(0.0, 0.0)];
    let target = (collisions_per_particle * n as f64 / 2.0) as u64;
    while s.dem.stats.collisions < target {
        s.dem.step()?;
        if s.dem.steps % 200 == 0 {
            let e = diagnostics::energies(&s.dem).total();
            max_dev = max_dev.max(((e - e0) / e0).abs());
            trace.push((s.dem.time, (e - e0) / e0));
        }
    }
    let e1 = diagnostics::energies(&s.dem).total();
    Ok(GasRun {
        particles: n,
        collisions_per_particle: 2.0 * s.dem.stats.collisions as f64 / n as f64,
        energy_drift: ((e1 - e0) / e0).abs(),
        max_energy_deviation: max_dev,
        momentum_error: (diagnostics::linear_momentum(&s.dem) - mom0).length() / scale,
        spin_error: diagnostics::spin_angular_momentum(&s.dem).length(),
        energy_trace: trace,
    })
}

/// A free cluster (no walls, no gravity) of frictional, dissipative spheres: total angular
/// momentum about the origin, orbital plus spin, before and after. Returns (relative change, L0).
pub fn free_cluster_angular_momentum(n: usize, steps: u64) -> Result<(f64, f64, f64)> {
    let text = format!(
        r#"
[run]
name = "free-cluster"
[output]
vtk = false
[domain]
lo = [-0.05, -0.05, -0.05]
hi = [0.05, 0.05, 0.05]
gravity = [0.0, 0.0, 0.0]
[domain.walls.xlo]
wall = false
[domain.walls.xhi]
wall = false
[domain.walls.ylo]
wall = false
[domain.walls.yhi]
wall = false
[domain.walls.zlo]
wall = false
[domain.walls.zhi]
wall = false
[contact]
stiffness = 1000.0
restitution = 0.5
friction = 0.5
[[species]]
name = "glass"
density = 2500.0
diameter_range = [0.8e-3, 1.2e-3]
count = {n}
[particles]
placement = "random"
region = {{ lo = [-0.0055, -0.0055, -0.0055], hi = [0.0055, 0.0055, 0.0055] }}
velocity_spread = 0.5
"#
    );
    let mut s = scenario(&text, &[])?;
    // a converging, spinning flow so that the cluster collides and rotates
    for i in 0..n {
        let x = s.dem.particles.position[i];
        s.dem.particles.velocity[i] += -50.0 * x + Vec3::new(0.0, 0.0, 100.0).cross(x);
    }
    s.dem.initialize()?;
    let l0 = diagnostics::angular_momentum(&s.dem);
    let p = &s.dem.particles;
    let scale: f64 = (0..n)
        .map(|i| {
            (p.mass[i] * p.position[i].cross(p.velocity[i])).length()
                + (p.inertia[i] * p.omega[i]).length()
        })
        .sum();
    for _ in 0..steps {
        s.dem.step()?;
    }
    let l1 = diagnostics::angular_momentum(&s.dem);
    Ok((
        (l1 - l0).length() / scale,
        l0.length(),
        s.dem.stats.collisions as f64,
    ))
}

pub fn validate_energy() -> Result<Validation> {
    let mut v = Validation {
        name: "energy".into(),
        title: "Elastic frictionless spheres in a periodic box at solid fraction 0.3".into(),
        ..Default::default()
    };
    let g = elastic_gas(1000, 100.0, 7)?;
    v.notes.push(format!(
        "{} particles, {:.1} collisions per particle, dt = t_c/50; largest deviation of the total energy along the run {:.2e}",
        g.particles, g.collisions_per_particle, g.max_energy_deviation
    ));
    v.checks.push(Check::absolute(
        "relative drift of total energy",
        g.energy_drift,
        0.0,
        1e-4,
        "energy conservation (issue #2: below 1e-4)",
    ));
    v.checks.push(Check::absolute(
        "linear momentum change / sum m|v|",
        g.momentum_error,
        0.0,
        1e-12,
        "momentum conservation, round-off",
    ));
    v.checks.push(Check::absolute(
        "spin angular momentum |sum I w| [kg m^2/s]",
        g.spin_error,
        0.0,
        1e-30,
        "frictionless contacts exert no torque",
    ));
    let (dl, _, coll) = free_cluster_angular_momentum(300, 4000)?;
    v.notes
        .push(format!("free frictional cluster: {coll} collisions"));
    v.checks.push(Check::absolute(
        "angular momentum change / sum |L_i|, free frictional cluster",
        dl,
        0.0,
        1e-12,
        "angular momentum conservation (contact point at mid-overlap), round-off",
    ));
    v.plots.push(Plot {
        file: "energy_drift.png".into(),
        title: "Total energy of an elastic gas, phi = 0.3".into(),
        x_label: "t [s]".into(),
        y_label: "(E - E0)/E0".into(),
        curves: vec![Curve {
            label: "granflow".into(),
            points: g.energy_trace,
            markers: false,
        }],
        log_y: false,
    });
    Ok(v)
}

/// Two charged spheres on a bound orbit: (largest relative energy deviation, orbits done).
/// Points of a trace: (time s, value).
pub type Trace = Vec<(f64, f64)>;

pub fn charged_orbit(orbits: f64) -> Result<(f64, f64, Trace)> {
    let (d, rho, sep, q) = (1e-3, 2500.0, 5e-3, 1e-10);
    let m = rho * PI / 6.0 * d * d * d;
    let k = 1.0 / (4.0 * PI * granflow_core::VACUUM_PERMITTIVITY);
    let mu = 0.5 * m;
    // 0.9 of the circular speed: an ellipse
    let v_rel = 0.9 * (k * q * q / sep / mu).sqrt();
    let text = format!(
        r#"
[run]
name = "charged-orbit"
dt = 1e-5
[output]
vtk = false
[domain]
lo = [-0.02, -0.02, -0.02]
hi = [0.02, 0.02, 0.02]
gravity = [0.0, 0.0, 0.0]
[contact]
stiffness = 1000.0
restitution = 0.9
[electrostatics]
cutoff = 0.03
[[species]]
name = "glass"
density = {rho}
diameter = {d}
[[particles.list]]
position = [{x1}, 0.0, 0.0]
velocity = [0.0, {v1}, 0.0]
charge = {q}
[[particles.list]]
position = [{x2}, 0.0, 0.0]
velocity = [0.0, {v2}, 0.0]
charge = -{q}
"#,
        x1 = -0.5 * sep,
        x2 = 0.5 * sep,
        v1 = 0.5 * v_rel,
        v2 = -0.5 * v_rel,
    );
    let mut s = scenario(&text, &[])?;
    let energy = |dem: &Dem| {
        let e = diagnostics::energies(dem);
        e.kinetic + e.long_range
    };
    let e0 = energy(&s.dem);
    // period of the ellipse: a = -k q^2 / (2 E), T = 2 pi sqrt(mu a^3 / (k q^2))
    let a = -k * q * q / (2.0 * e0);
    let period = 2.0 * PI * (mu * a * a * a / (k * q * q)).sqrt();
    let steps = (orbits * period / s.dem.settings.dt) as u64;
    let mut dev: f64 = 0.0;
    let mut trace = Vec::new();
    for n in 0..steps {
        s.dem.step()?;
        if n % 100 == 0 {
            let e = (energy(&s.dem) - e0) / e0.abs();
            dev = dev.max(e.abs());
            trace.push((s.dem.time, e));
        }
    }
    Ok((dev, s.dem.time / period, trace))
}

/// Like charges approaching head-on: (relative energy deviation, closest distance, analytic).
pub fn charged_approach() -> Result<(f64, f64, f64)> {
    let (d, rho, q, v) = (1e-3, 2500.0, 1e-10, 0.1);
    let k = 1.0 / (4.0 * PI * granflow_core::VACUUM_PERMITTIVITY);
    let sep0 = 0.03;
    let text = format!(
        r#"
[run]
name = "charged-approach"
dt = 1e-5
[output]
vtk = false
[domain]
lo = [-0.03, -0.03, -0.03]
hi = [0.03, 0.03, 0.03]
gravity = [0.0, 0.0, 0.0]
[contact]
stiffness = 1000.0
restitution = 0.9
[electrostatics]
cutoff = 0.1
[[species]]
name = "glass"
density = {rho}
diameter = {d}
charge = {q}
[[particles.list]]
position = [{x1}, 0.0, 0.0]
velocity = [{v}, 0.0, 0.0]
[[particles.list]]
position = [{x2}, 0.0, 0.0]
velocity = [-{v}, 0.0, 0.0]
"#,
        x1 = -0.5 * sep0,
        x2 = 0.5 * sep0,
    );
    let mut s = scenario(&text, &[])?;
    let energy = |dem: &Dem| {
        let e = diagnostics::energies(dem);
        e.kinetic + e.long_range
    };
    let e0 = energy(&s.dem);
    let mut dev: f64 = 0.0;
    let mut closest = f64::INFINITY;
    let mut n = 0u64;
    loop {
        s.dem.step()?;
        n += 1;
        let p = &s.dem.particles;
        let r = (p.position[0] - p.position[1]).length();
        closest = closest.min(r);
        if n.is_multiple_of(50) {
            dev = dev.max(((energy(&s.dem) - e0) / e0).abs());
        }
        if p.velocity[0].x < 0.0 && r > 0.5 * sep0 || n > 10_000_000 {
            break;
        }
    }
    // E0 = 2 * 1/2 m v^2 + k q^2 / r0 = k q^2 / r_min
    let r_min = k * q * q / (e0);
    Ok((dev, closest, r_min))
}

/// Two cohesive spheres colliding at speed v (relative): true if they stick.
pub fn cohesive_sticks(v: f64, hamaker: f64) -> Result<bool> {
    let text = format!(
        r#"
[run]
name = "cohesion"
[output]
vtk = false
[domain]
lo = [-0.005, -0.005, -0.005]
hi = [0.005, 0.005, 0.005]
gravity = [0.0, 0.0, 0.0]
[contact]
stiffness = 1000.0
restitution = 0.5
[cohesion]
hamaker = {hamaker}
min_separation = 4e-10
cutoff = 1e-5
[[species]]
name = "glass"
density = 2500.0
diameter = 1e-3
[[particles.list]]
position = [-0.000501, 0.0, 0.0]
velocity = [{h}, 0.0, 0.0]
[[particles.list]]
position = [0.000501, 0.0, 0.0]
velocity = [-{h}, 0.0, 0.0]
"#,
        h = 0.5 * v
    );
    let mut s = scenario(&text, &[])?;
    // as the reference: it bounced if, after touching, the gap passes the force cutoff
    let tc = s.derived["contact_time"];
    let steps = ((2e-6 / v + 100.0 * tc) / s.dem.settings.dt) as u64;
    let mut touched = false;
    for _ in 0..steps {
        s.dem.step()?;
        let p = &s.dem.particles;
        let gap = (p.position[1] - p.position[0]).length() - p.radius[0] - p.radius[1];
        touched |= gap < 0.0;
        if touched && gap > 1e-5 {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Reference critical sticking speed of two equal spheres (d = 1 mm, rho = 2500 kg/m^3,
/// k = 1000 N/m) with the van der Waals force of [`granflow_solid::VanDerWaals`], found by
/// integrating the one-dimensional relative motion m* S'' = F(S, S') with classical RK4 at a
/// time step 1/2000 of the contact time, independently of the DEM code, and bisecting on the
/// impact speed.
pub fn cohesion_critical_speed_reference(
    hamaker: f64,
    restitution: f64,
    min_separation: f64,
    cutoff: f64,
) -> f64 {
    let (d, rho, k) = (1e-3, 2500.0, 1000.0);
    let m = 0.5 * rho * PI / 6.0 * d * d * d;
    let r_eff = 0.25 * d;
    let beta = granflow_solid::contact::damping_ratio_for_restitution(restitution);
    let eta = 2.0 * beta * (m * k).sqrt();
    // force along the separation S (positive pushes apart); S < 0 is overlap
    let force = |s: f64, v: f64| {
        let mut f = 0.0;
        if s < 0.0 {
            f += -k * s - eta * v;
        }
        if s <= cutoff {
            let g = s.max(min_separation);
            f -= hamaker * r_eff / (6.0 * g * g);
        }
        f
    };
    let tc = PI / (k / m - (eta / (2.0 * m)).powi(2)).sqrt();
    let h = tc / 2000.0;
    let sticks = |v0: f64| {
        let (mut s, mut v) = (2e-6, -v0);
        let mut t = 0.0;
        let mut touched = false;
        while t < 2e-6 / v0 + 100.0 * tc {
            let a = |s: f64, v: f64| force(s, v) / m;
            let (k1s, k1v) = (v, a(s, v));
            let (k2s, k2v) = (v + 0.5 * h * k1v, a(s + 0.5 * h * k1s, v + 0.5 * h * k1v));
            let (k3s, k3v) = (v + 0.5 * h * k2v, a(s + 0.5 * h * k2s, v + 0.5 * h * k2v));
            let (k4s, k4v) = (v + h * k3v, a(s + h * k3s, v + h * k3v));
            s += h / 6.0 * (k1s + 2.0 * k2s + 2.0 * k3s + k4s);
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
            t += h;
            touched |= s < 0.0;
            if touched && s > cutoff {
                return false;
            }
        }
        true
    };
    let (mut lo, mut hi): (f64, f64) = (1e-6, 1.0);
    for _ in 0..40 {
        let mid = (lo * hi).sqrt();
        if sticks(mid) { lo = mid } else { hi = mid }
    }
    (lo * hi).sqrt()
}

pub fn validate_long_range() -> Result<Validation> {
    let mut v = Validation {
        name: "long-range".into(),
        title: "Charged and cohesive spheres".into(),
        ..Default::default()
    };
    let (dev, orbits, trace) = charged_orbit(3.0)?;
    v.notes.push(format!(
        "Coulomb orbit: {orbits:.2} orbits of an ellipse (0.9 of the circular speed), dt = 1e-5 s"
    ));
    v.checks.push(Check::absolute(
        "orbit: largest |dE|/|E0| (kinetic + Coulomb)",
        dev,
        0.0,
        1e-4,
        "energy conservation (issue #2: within 1e-4)",
    ));
    let (dev2, closest, r_min) = charged_approach()?;
    v.checks.push(Check::absolute(
        "head-on approach of like charges: largest |dE|/E0",
        dev2,
        0.0,
        1e-4,
        "energy conservation (issue #2: within 1e-4)",
    ));
    v.checks.push(Check::relative(
        "closest approach of like charges [m]",
        closest,
        r_min,
        1e-3,
        "energy balance: m v^2 + k q^2/r0 = k q^2/r_min",
    ));
    let a = 1e-19;
    let vc = cohesion_critical_speed_reference(a, 0.5, 4e-10, 1e-5);
    let mut lo = 0.05 * vc;
    let mut hi = 20.0 * vc;
    let stick_lo = cohesive_sticks(0.5 * vc, a)?;
    let stick_hi = cohesive_sticks(2.0 * vc, a)?;
    for _ in 0..12 {
        let mid = (lo * hi).sqrt();
        if cohesive_sticks(mid, a)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let measured = (lo * hi).sqrt();
    v.checks.push(Check::relative(
        "critical sticking speed, A = 1e-19 J, e = 0.5 [m/s]",
        measured,
        vc,
        2e-2,
        "the same force law integrated in 1D with RK4 (cohesion_critical_speed_reference)",
    ));
    v.checks.push(Check::absolute(
        "cohesive pair at 0.5 x the critical speed sticks (1 = yes)",
        stick_lo as u8 as f64,
        1.0,
        0.0,
        "cohesion: sticking below the critical speed",
    ));
    v.checks.push(Check::absolute(
        "cohesive pair at 2 x the critical speed bounces (1 = yes)",
        (!stick_hi) as u8 as f64,
        1.0,
        0.0,
        "cohesion: rebound above the critical speed",
    ));
    v.plots.push(Plot {
        file: "coulomb_orbit_energy.png".into(),
        title: "Energy of two charged spheres on an elliptic orbit".into(),
        x_label: "t [s]".into(),
        y_label: "(E - E0)/|E0|".into(),
        curves: vec![Curve {
            label: "granflow".into(),
            points: trace,
            markers: false,
        }],
        log_y: false,
    });
    Ok(v)
}

/// A sphere resting on a floor that vibrates with Gamma at f: the take-off probe after `periods`.
pub fn vibrated_sphere(gamma: f64, frequency: f64, periods: f64) -> Result<TakeoffProbe> {
    let (d, rho, k, g) = (1e-3, 2500.0, 1e4, 9.81);
    let m = rho * PI / 6.0 * d * d * d;
    let w = 2.0 * PI * frequency;
    let amplitude = gamma * g / (w * w);
    // riding on the floor: at rest relative to it, on its static overlap
    let z = 0.5 * d - m * g / k;
    let text = format!(
        r#"
[run]
name = "vibrated-sphere"
duration = {dur}
[output]
vtk = false
[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.01, 0.01, 0.05]
periodic = [true, true, false]
gravity = [0.0, 0.0, -{g}]
[domain.walls.zlo]
motion = {{ kind = "sinusoidal", gamma = {gamma}, frequency = {frequency} }}
[contact]
stiffness = {k}
restitution = 0.5
friction = 0.3
[[species]]
name = "glass"
density = {rho}
diameter = {d}
[particles]
allow_overlap = true
[[particles.list]]
position = [0.005, 0.005, {z}]
velocity = [0.0, 0.0, {vz}]
[probe]
takeoff = true
"#,
        dur = periods / frequency,
        vz = amplitude * w,
    );
    let mut s = scenario(&text, &[])?;
    let mut probe = TakeoffProbe::default();
    probe.observe(&s.dem);
    let steps = (periods / frequency / s.dem.settings.dt) as u64;
    for _ in 0..steps {
        s.dem.step()?;
        probe.observe(&s.dem);
        if probe.first_takeoff.is_some() && periods <= 1.0 {
            break;
        }
    }
    Ok(probe)
}

pub fn validate_vibrated() -> Result<Validation> {
    let mut v = Validation {
        name: "vibrated".into(),
        title: "A sphere on a vibrating floor: take-off when the floor's acceleration exceeds g"
            .into(),
        ..Default::default()
    };
    let src = "ball on a sinusoidally vibrating plate leaves it at phase arcsin(1/Gamma) (e.g. Mehta & Luck, PRL 65, 1990)";
    for gamma in [0.5, 0.9] {
        let p = vibrated_sphere(gamma, 20.0, 5.0)?;
        v.checks.push(Check::absolute(
            format!("take-offs in 5 periods, Gamma = {gamma}"),
            p.takeoffs as f64,
            0.0,
            0.0,
            "a floor with Gamma < 1 never accelerates down faster than g",
        ));
    }
    let mut computed = Vec::new();
    let mut theory = Vec::new();
    for gamma in [1.2, 1.5, 2.0, 3.0, 5.0] {
        let p = vibrated_sphere(gamma, 20.0, 1.0)?;
        let expected = (1.0 / gamma).asin();
        let phase = p.first_phase.unwrap_or(f64::NAN);
        v.checks.push(Check::relative(
            format!("take-off phase, Gamma = {gamma} [rad]"),
            phase,
            expected,
            2e-2,
            src,
        ));
        computed.push((gamma, phase));
    }
    for i in 0..=40 {
        let gamma = 1.0 + 4.0 * i as f64 / 40.0 + 1e-9;
        theory.push((gamma, (1.0 / gamma).asin()));
    }
    v.plots.push(Plot {
        file: "takeoff_phase.png".into(),
        title: "Take-off phase of a sphere on a vibrating floor".into(),
        x_label: "Gamma".into(),
        y_label: "phase [rad]".into(),
        curves: vec![
            Curve {
                label: "arcsin(1/Gamma)".into(),
                points: theory,
                markers: false,
            },
            Curve {
                label: "granflow".into(),
                points: computed,
                markers: true,
            },
        ],
        log_y: false,
    });
    Ok(v)
}

/// A settled bed: solid fraction, floor load and weight.
pub struct Bed {
    pub particles: usize,
    pub solid_fraction: f64,
    /// time-averaged force on the floor over the last part of the run, N (along -z)
    pub floor_force: f64,
    /// N
    pub weight: f64,
    pub bed_height: f64,
    pub kinetic_energy: f64,
    pub steps: u64,
}

/// Pours `n` spheres (d = 2 mm) at `rate` per second from an inlet above the bed into a box of
/// `width` x `width` (m), periodic sides or walls with friction `wall_mu`, and lets them settle
/// until `duration` (s).
pub fn poured_bed(
    n: usize,
    width: f64,
    periodic_sides: bool,
    wall_mu: f64,
    rate: f64,
    duration: f64,
) -> Result<Bed> {
    let d = 2e-3;
    let bed_est = n as f64 * PI / 6.0 * d * d * d / 0.6 / (width * width);
    let z0 = bed_est + 2.0 * d;
    let inlet = 15.0 * d;
    let top = z0 + inlet;
    let text = format!(
        r#"
[run]
name = "poured-bed"
duration = {duration}
steps_per_contact = 30
max_overlap = 0.3
seed = 3
[output]
vtk = false
[domain]
lo = [0.0, 0.0, 0.0]
hi = [{width}, {width}, {top}]
periodic = [{periodic_sides}, {periodic_sides}, false]
gravity = [0.0, 0.0, -9.81]
[contact]
stiffness = 2000.0
restitution = 0.3
friction = 0.5
wall_friction = {wall_mu}
[[species]]
name = "glass"
density = 2500.0
diameter = {d}
count = {n}
[particles]
placement = "pour"
rate = {rate}
region = {{ lo = [0.0, 0.0, {z0}], hi = [{width}, {width}, {top}] }}
velocity = [0.0, 0.0, -0.3]
velocity_spread = 0.05
"#
    );
    let mut s = scenario(&text, &[])?;
    let steps = (duration / s.dem.settings.dt) as u64;
    let floor = s.dem.walls.iter().position(|w| w.name == "zlo").unwrap();
    let mut pour = s.pour.take().expect("a pouring case");
    let mut rng = crate::run::pour_rng(&pour);
    let mut sum = 0.0;
    let mut samples = 0usize;
    let average_from = steps - steps / 10;
    for n in 0..steps {
        if !pour.queue.is_empty() && s.dem.steps % 100 == 0 {
            crate::run::pour_step(&mut s.dem, &mut pour, &mut rng, &s.species)?;
        }
        s.dem.step()?;
        if n >= average_from {
            sum += -s.dem.wall_force[floor].z;
            samples += 1;
        }
    }
    let weight = -probes::weight(&s.dem).z;
    let top = probes::bed_top(&s.dem);
    // slab clear of the floor layer and the loose top (2 d from each)
    let phi = probes::slab_solid_fraction(&s.dem, 2.0 * d, top - 2.0 * d);
    if !pour.queue.is_empty() {
        return Err(granflow_core::Error::unstable(
            "pouring",
            format!(
                "{} particles were still queued at the end",
                pour.queue.len()
            ),
        ));
    }
    Ok(Bed {
        particles: n,
        solid_fraction: phi,
        floor_force: sum / samples as f64,
        weight,
        bed_height: top,
        kinetic_energy: diagnostics::kinetic_energy(&s.dem),
        steps: s.dem.steps,
    })
}

/// Janssen's floor load fraction for a square column of width W, height H (m), wall friction
/// mu and stress ratio K: W/(4 mu K H) (1 - exp(-4 mu K H / W)) (Janssen 1895; Sperl 2006).
pub fn janssen_fraction(width: f64, height: f64, mu: f64, k: f64) -> f64 {
    let x = 4.0 * mu * k * height / width;
    (1.0 - (-x).exp()) / x
}

pub fn validate_bed() -> Result<Validation> {
    let mut v = Validation {
        name: "bed".into(),
        title:
            "A poured bed settles: solid fraction and floor load; Janssen screening in a narrow box"
                .into(),
        ..Default::default()
    };
    let d = 2e-3;
    let b = poured_bed(5000, 15.0 * d, true, 0.5, 2.0e4, 0.5)?;
    v.notes.push(format!(
        "periodic bed: {} spheres, d = 2 mm, height {:.4} m, solid fraction {:.4}, floor force / weight {:.5}, kinetic energy at the end {:.3e} J",
        b.particles, b.bed_height, b.solid_fraction, b.floor_force / b.weight, b.kinetic_energy
    ));
    v.checks.push(Check::absolute(
        "solid fraction of the settled bed (0.57..0.64)",
        b.solid_fraction,
        0.605,
        0.035,
        "random packings of frictional spheres: between random loose (~0.57) and random close (~0.64) packing (Onoda & Liniger, PRL 64, 1990; Scott & Kilgour 1969)",
    ));
    v.checks.push(Check::relative(
        "floor force / bed weight, periodic sides",
        b.floor_force / b.weight,
        1.0,
        1e-2,
        "static equilibrium: with periodic sides the floor carries the whole weight",
    ));
    let narrow = poured_bed(1200, 6.0 * d, false, 0.5, 2.0e3, 0.9)?;
    let fraction = narrow.floor_force / narrow.weight;
    let j = janssen_fraction(6.0 * d, narrow.bed_height, 0.5, 0.5);
    v.notes.push(format!(
        "narrow box 6 d x 6 d with walls of friction 0.5: bed height {:.4} m ({:.1} widths), floor carries {:.3} of the weight \
         (Janssen with K = 0.5 and fully mobilised wall friction: {:.3})",
        narrow.bed_height,
        narrow.bed_height / (6.0 * d),
        fraction,
        j
    ));
    v.checks.push(Check::absolute(
        "floor force / weight in a narrow box, below 0.95",
        fraction,
        0.0,
        0.95,
        "Janssen (1895): frictional side walls carry part of the weight",
    ));
    v.plots.push(Plot {
        file: "floor_load.png".into(),
        title: "Floor load over bed weight".into(),
        x_label: "bed height / width".into(),
        y_label: "floor force / weight".into(),
        curves: vec![
            Curve {
                label: "Janssen K = 0.5, mu_w = 0.5".into(),
                points: (1..=40)
                    .map(|i| {
                        let h = i as f64 * 0.25;
                        (h, janssen_fraction(1.0, h, 0.5, 0.5))
                    })
                    .collect(),
                markers: false,
            },
            Curve {
                label: "narrow box".into(),
                points: vec![(narrow.bed_height / (6.0 * d), fraction)],
                markers: true,
            },
            Curve {
                label: "periodic".into(),
                points: vec![(b.bed_height / (15.0 * d), b.floor_force / b.weight)],
                markers: true,
            },
        ],
        log_y: false,
    });
    Ok(v)
}

/// The validation cases by name.
/// A validation case: its name and the function that runs it.
pub type Case = (&'static str, fn() -> Result<Validation>);

pub const CASES: &[Case] = &[
    ("head-on", validate_head_on),
    ("sliding", validate_sliding),
    ("energy", validate_energy),
    ("long-range", validate_long_range),
    ("vibrated", validate_vibrated),
    ("bed", validate_bed),
    ("cavity", cfd::validate_cavity),
    ("taylor-green", cfd::validate_taylor_green),
    ("poiseuille", cfd::validate_poiseuille),
    ("poisson", cfd::validate_poisson),
    ("lbm-cavity", lbm::validate_cavity),
    ("lbm-poiseuille", lbm::validate_poiseuille),
    ("lbm-vortex", lbm::validate_vortex),
    ("hs-gas", hard::validate_gas),
    ("hs-cooling", hard::validate_cooling),
    ("hs-packing", hard::validate_packing),
    ("hs-soft", hard::validate_soft),
    ("drag-sc", drag::validate_sc),
    ("drag-random", drag::validate_random),
    ("drag-pair", drag::validate_pair),
    ("drag-settle", drag::validate_settle),
    ("drag-study", drag::validate_study),
    ("cfdem", cfdem::validate_cfdem),
    ("fluidization", cfdem::validate_fluidization),
    ("bubbling", cfdem::validate_bubbling),
    ("bronze-glass", vibrated::validate_bronze_glass),
    ("faraday", vibrated::validate_faraday),
];
