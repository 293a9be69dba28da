//! Equation of state and collision frequency of a dilute elastic soft-sphere gas, measured by
//! the DEM, for comparison with hard-sphere theory (and a hard-sphere event-driven engine).
//!
//! Identical frictionless spheres with a stiff linear spring and no dashpot (restitution 1) in
//! a fully periodic cube, no gravity. After a warm-up the run measures over a fixed number of
//! collisions (new contacts; `collisions_per_particle * N` of them, DynamO's convention):
//! - the mass-specific temperature kT/m = <sum |v - v_mean|^2> / (3 N), time-averaged;
//! - the compressibility factor from the virial, Z = P V / (N m kT/m) = 1 + <W> / (3 N m kT/m),
//!   W = sum over contacts of r_ij . F_ij ([`diagnostics::pair_virial`]), time-averaged;
//! - the collision frequency per particle, omega = 2 (new contacts) / (N t).
//!
//! Hard-sphere references: Carnahan & Starling (J. Chem. Phys. 51, 635, 1969)
//! Z = (1 + p + p^2 - p^3) / (1 - p)^3 and g(sigma) = (1 - p/2) / (1 - p)^3, and the Enskog
//! collision frequency omega = 4 n sigma^2 g(sigma) sqrt(pi kT/m) (Chapman & Cowling, The
//! Mathematical Theory of Non-uniform Gases, 3rd ed., 1970, sec. 16.5). In equilibrium the
//! Enskog rate is exact for the rate at which pair distances cross sigma inward, soft or hard,
//! given the contact value g(sigma); a soft sphere differs from the hard one only through that
//! g(sigma) and through the contact lasting t_c, both of order (overlap / sigma).

use crate::validation::scenario;
use granflow_core::{Error, Result, Vec3};
use granflow_solid::diagnostics;
use granflow_solid::hard::packing::maxwell_velocities;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use std::f64::consts::PI;
use std::time::Instant;

/// Sphere diameter, m.
pub const DIAMETER: f64 = 1e-3;
/// kg/m^3
pub const DENSITY: f64 = 2500.0;
/// The start temperature kT/m, m^2/s^2 (thermal speed sqrt(kT/m) = 1 m/s); energy is conserved,
/// so the measured temperature stays within the contact energy of it.
pub const TEMPERATURE: f64 = 1.0;
/// Largest overlap / diameter of a collision at the mean normal approach speed of colliding
/// pairs, sqrt(pi kT/m): sets the spring stiffness.
pub const OVERLAP: f64 = 0.002;
/// Time steps per contact duration t_c = pi sqrt(m_eff / k). Fewer than the DEM default of 50:
/// velocity Verlet on the undamped linear spring (whose force is continuous at first touch)
/// returns every pair with |e - 1| < 3e-4 at 20 steps per contact, exact on average, and the
/// impulse it transmits (hence the virial) is exact; the total energy drifts by about 2e-5
/// over 20 collisions per particle. Z and omega at 50, 20 and 10 steps agree within their
/// statistical errors.
pub const STEPS_PER_CONTACT: f64 = 20.0;
/// Warm-up before measuring, in new contacts per particle (each is two particle collisions):
/// the velocities start Maxwellian, so only the structure of the random insertion relaxes.
pub const WARMUP_COLLISIONS_PER_PARTICLE: f64 = 1.5;
/// Contiguous blocks of the measurement used for the standard errors.
const BLOCKS: usize = 10;

/// What one run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SoftGas {
    /// Z = P V / (N m kT/m), from the time-averaged kinetic energy and pair virial
    pub compressibility: f64,
    /// collisions per particle per unit time, 2 (new contacts) / (N t), 1/s
    pub collision_frequency: f64,
    /// time-averaged kT/m = <|v - v_mean|^2> / 3, m^2/s^2
    pub temperature: f64,
    pub solid_fraction: f64,
    pub particles: usize,
    /// new contacts during the measurement
    pub collisions: u64,
    /// measured simulated time, s
    pub sim_time: f64,
    /// wall time of the measured stepping (steps and the per-step sampling), s
    pub loop_s: f64,
    /// measured steps
    pub steps: u64,
    /// contact duration t_c = pi sqrt(m_eff / k), s
    pub contact_time: f64,
    /// 1 / omega_Enskog at the measured temperature (CS contact value), s
    pub mean_free_time_enskog: f64,
    /// standard error of `compressibility` from 10 contiguous blocks of the measurement
    pub compressibility_stderr: f64,
    /// standard error of `collision_frequency` from the same blocks, 1/s
    pub collision_frequency_stderr: f64,
    /// largest overlap seen at the end of a step, as a fraction of the diameter
    pub max_overlap: f64,
    /// relative change of the total (kinetic + elastic) energy over the measurement
    pub energy_drift: f64,
    /// wall time of building the start state (placement, velocities, lists), s
    pub setup_s: f64,
    /// wall time of the warm-up steps, s
    pub warmup_s: f64,
}

/// Where the gas starts.
#[derive(Debug, Clone, PartialEq)]
pub enum Start {
    /// random insertion in the cube that holds the solid fraction (dilute gases, p < 0.3)
    Random,
    /// these positions (m) in the periodic box [0, hi]^3, e.g. a hard-sphere packing
    List(Vec<Vec3>, [f64; 3]),
}

/// Carnahan-Starling compressibility factor Z(p) of hard spheres at solid fraction p
/// (Carnahan & Starling, J. Chem. Phys. 51, 635, 1969).
pub fn carnahan_starling(p: f64) -> f64 {
    (1.0 + p + p * p - p * p * p) / (1.0 - p).powi(3)
}

/// Carnahan-Starling contact value of the pair distribution, g(sigma) = (1 - p/2) / (1 - p)^3.
pub fn contact_value(p: f64) -> f64 {
    (1.0 - 0.5 * p) / (1.0 - p).powi(3)
}

/// Enskog collision frequency per particle omega = 4 n sigma^2 g(sigma) sqrt(pi kT/m), 1/s,
/// with the Carnahan-Starling g(sigma); `temperature` is kT/m (m^2/s^2), `diameter` sigma (m).
pub fn enskog_collision_frequency(solid_fraction: f64, diameter: f64, temperature: f64) -> f64 {
    let n = solid_fraction / (PI / 6.0 * diameter.powi(3));
    4.0 * n * diameter * diameter * contact_value(solid_fraction) * (PI * temperature).sqrt()
}

/// Runs the gas: `particles` spheres at `solid_fraction`, measured over
/// `collisions_per_particle * particles` new contacts after a warm-up of
/// [`WARMUP_COLLISIONS_PER_PARTICLE`]. Placement and velocities come from `seed`.
pub fn soft_sphere_gas(
    solid_fraction: f64,
    particles: usize,
    collisions_per_particle: f64,
    seed: u64,
) -> Result<SoftGas> {
    soft_sphere_gas_with(
        solid_fraction,
        particles,
        collisions_per_particle,
        seed,
        OVERLAP,
        STEPS_PER_CONTACT,
    )
}

/// [`soft_sphere_gas`] with the overlap at the mean approach speed (fraction of the diameter)
/// and the steps per contact chosen, to measure how the results depend on them.
///
/// Runs on a worker of a rayon pool with the default thread count (`RAYON_NUM_THREADS` or all
/// cores), as `granflow run` does, unless called from inside a pool already: each step's
/// parallel passes then start without waking a thread from outside the pool.
pub fn soft_sphere_gas_with(
    solid_fraction: f64,
    particles: usize,
    collisions_per_particle: f64,
    seed: u64,
    overlap: f64,
    steps_per_contact: f64,
) -> Result<SoftGas> {
    let run = || {
        run_gas(
            solid_fraction,
            particles,
            collisions_per_particle,
            seed,
            (overlap, steps_per_contact),
            &Start::Random,
        )
    };
    in_pool(run)
}

/// [`soft_sphere_gas`] from the given start (a list of positions reaches any solid fraction
/// a packing does).
pub fn soft_sphere_gas_from(
    start: &Start,
    solid_fraction: f64,
    collisions_per_particle: f64,
    seed: u64,
) -> Result<SoftGas> {
    let particles = match start {
        Start::Random => {
            return soft_sphere_gas(solid_fraction, 2000, collisions_per_particle, seed);
        }
        Start::List(x, _) => x.len(),
    };
    in_pool(|| {
        run_gas(
            solid_fraction,
            particles,
            collisions_per_particle,
            seed,
            (OVERLAP, STEPS_PER_CONTACT),
            start,
        )
    })
}

fn in_pool(run: impl FnOnce() -> Result<SoftGas> + Send) -> Result<SoftGas> {
    if rayon::current_thread_index().is_some() {
        return run();
    }
    rayon::ThreadPoolBuilder::new()
        .build()
        .map_err(|e| Error::input("threads", 0, e.to_string()))?
        .install(run)
}

fn run_gas(
    solid_fraction: f64,
    particles: usize,
    collisions_per_particle: f64,
    seed: u64,
    (overlap, steps_per_contact): (f64, f64),
    start: &Start,
) -> Result<SoftGas> {
    let clock = Instant::now();
    if *start == Start::Random && !(solid_fraction > 0.0 && solid_fraction < 0.3) {
        return Err(Error::input(
            "solid_fraction",
            solid_fraction,
            "the soft-sphere gas is set up for dilute gases, 0 < p < 0.3",
        ));
    }
    let n = particles;
    let d = DIAMETER;
    let mass = DENSITY * PI / 6.0 * d.powi(3);
    let side = (n as f64 * PI / 6.0 * d.powi(3) / solid_fraction).cbrt();
    // mean normal approach speed of colliding pairs in a Maxwell gas: sqrt(pi kT/m)
    let approach = (PI * TEMPERATURE).sqrt();
    // largest overlap delta = v sqrt(m_eff / k) = overlap d at v = approach, m_eff = m/2
    let stiffness = 0.5 * mass * (approach / (overlap * d)).powi(2);
    let (hi, placement) = match start {
        Start::Random => (
            [side; 3],
            format!("count = {n}\n[particles]\nplacement = \"random\"\n"),
        ),
        Start::List(x, hi) => {
            let mut s = String::from("[particles]\nplacement = \"list\"\nlist = [\n");
            for p in x {
                s.push_str(&format!(
                    "  {{ position = [{:e}, {:e}, {:e}] }},\n",
                    p.x, p.y, p.z
                ));
            }
            s.push_str("]\n");
            (*hi, s)
        }
    };
    let text = format!(
        r#"
[run]
name = "soft-sphere-gas"
seed = {seed}
steps_per_contact = {steps_per_contact}
impact_velocity = {approach}
[output]
vtk = false
[domain]
lo = [0.0, 0.0, 0.0]
hi = [{}, {}, {}]
periodic = [true, true, true]
gravity = [0.0, 0.0, 0.0]
[contact]
stiffness = {stiffness}
restitution = 1.0
friction = 0.0
[[species]]
name = "glass"
density = {DENSITY}
diameter = {d}
{placement}"#,
        hi[0], hi[1], hi[2]
    );
    let mut s = scenario(&text, &[])?;
    let contact_time = s.derived["contact_time"];
    let dem = &mut s.dem;
    // Maxwell velocities, zero total momentum, kT/m exactly TEMPERATURE
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x5eed_5eed_5eed_5eed);
    dem.particles.velocity = maxwell_velocities(&dem.particles.mass, TEMPERATURE, &mut rng);
    dem.initialize()?;
    let setup_s = clock.elapsed().as_secs_f64();

    // warm-up: the random insertion relaxes to the equilibrium structure
    let clock = Instant::now();
    let warm = (WARMUP_COLLISIONS_PER_PARTICLE * n as f64).ceil() as u64;
    while dem.stats.collisions < warm {
        dem.step()?;
    }
    let warmup_s = clock.elapsed().as_secs_f64();

    // measurement, binned by steps for the block errors
    let target = (collisions_per_particle * n as f64).ceil() as u64;
    let expected_time = 2.0 * target as f64
        / (n as f64 * enskog_collision_frequency(solid_fraction, d, TEMPERATURE));
    let bin = ((expected_time / dem.settings.dt) as u64 / (20 * BLOCKS as u64)).max(1);
    // per bin: steps, new contacts, sum of kinetic energies, sum of virials
    let mut bins: Vec<(u64, u64, f64, f64)> = Vec::new();
    let mut current = (0u64, 0u64, 0.0, 0.0);
    let c0 = dem.stats.collisions;
    let t0 = dem.time;
    let mut max_overlap: f64 = 0.0;
    let e_start = diagnostics::energies(dem).total();
    let clock = Instant::now();
    while dem.stats.collisions - c0 < target {
        let before = dem.stats.collisions;
        dem.step()?;
        // kinetic energy about the mean velocity (zero up to round-off)
        current.0 += 1;
        current.1 += dem.stats.collisions - before;
        current.2 += diagnostics::kinetic_energy(dem);
        current.3 += diagnostics::pair_virial(dem);
        max_overlap = max_overlap.max(dem.stats.max_overlap_ratio);
        if current.0 == bin {
            bins.push(current);
            current = (0, 0, 0.0, 0.0);
        }
    }
    let loop_s = clock.elapsed().as_secs_f64();
    let energy_drift = diagnostics::energies(dem).total() / e_start - 1.0;
    if current.0 > 0 {
        bins.push(current);
    }
    let steps: u64 = bins.iter().map(|b| b.0).sum();
    let collisions = dem.stats.collisions - c0;
    let sim_time = dem.time - t0;
    let dt = dem.settings.dt;
    let momentum = diagnostics::linear_momentum(dem) / dem.particles.total_mass();

    // (Z, omega, kT/m) of a set of bins
    let estimate = |b: &[(u64, u64, f64, f64)]| {
        let st: u64 = b.iter().map(|x| x.0).sum();
        let c: u64 = b.iter().map(|x| x.1).sum();
        let ke = b.iter().map(|x| x.2).sum::<f64>() / st as f64;
        let w = b.iter().map(|x| x.3).sum::<f64>() / st as f64;
        // N m kT/m = 2/3 KE about the mean (the mean velocity is zero up to round-off)
        let ke = ke - 0.5 * n as f64 * mass * momentum.length_squared();
        let temperature = 2.0 * ke / (3.0 * n as f64 * mass);
        (
            1.0 + w / (2.0 * ke),
            2.0 * c as f64 / (n as f64 * st as f64 * dt),
            temperature,
        )
    };
    let (z, omega, temperature) = estimate(&bins);
    let (mut z_var, mut w_var) = (0.0, 0.0);
    let blocks = BLOCKS.min(bins.len());
    if blocks > 1 {
        for k in 0..blocks {
            let (zb, wb, _) =
                estimate(&bins[k * bins.len() / blocks..(k + 1) * bins.len() / blocks]);
            z_var += (zb - z).powi(2);
            w_var += (wb - omega).powi(2);
        }
        let norm = (blocks * (blocks - 1)) as f64;
        z_var /= norm;
        w_var /= norm;
    }
    Ok(SoftGas {
        compressibility: z,
        collision_frequency: omega,
        temperature,
        solid_fraction: dem.particles.volume() / dem.settings.domain.volume(),
        particles: n,
        collisions,
        sim_time,
        loop_s,
        steps,
        contact_time,
        mean_free_time_enskog: 1.0 / enskog_collision_frequency(solid_fraction, d, temperature),
        compressibility_stderr: z_var.sqrt(),
        collision_frequency_stderr: w_var.sqrt(),
        max_overlap: 0.5 * max_overlap,
        energy_drift,
        setup_s,
        warmup_s,
    })
}
