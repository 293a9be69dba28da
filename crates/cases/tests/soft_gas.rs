//! A dilute elastic soft-sphere gas (stiff linear spring, restitution 1, no friction, fully
//! periodic, no gravity) measured by the DEM against hard-sphere theory: the compressibility
//! factor Z from the virial and the collision frequency per particle.
//!
//! Statistical errors (measured over 6 seeds at N = 2000, 20,000 new contacts: 0.6 % on omega,
//! 0.2 % on Z at p = 0.1) fall as 1/sqrt(new contacts); with 40,000 new contacts they are about
//! 0.4 % on omega and below 0.2 % on Z. The soft contact (largest overlap 0.2 % of the
//! diameter at the mean approach speed) shifts both by about -0.2 % to -0.3 % (the
//! Barker-Henderson diameter is sigma (1 - 0.002)).

use granflow_cases::validation::soft_gas::{
    DIAMETER, SoftGas, carnahan_starling, enskog_collision_frequency, soft_sphere_gas,
};

fn report(p: f64, g: &SoftGas) -> (f64, f64) {
    let z_cs = carnahan_starling(p);
    let omega_e = enskog_collision_frequency(p, DIAMETER, g.temperature);
    let (ez, eo) = (
        g.compressibility / z_cs - 1.0,
        g.collision_frequency / omega_e - 1.0,
    );
    eprintln!(
        "p = {p}: N = {}, {} new contacts, {} steps, {:.3} s loop, t_c = {:.4e} s, \
         mean free time (Enskog) = {:.4e} s = {:.0} t_c, kT/m = {:.6} m^2/s^2, \
         largest overlap {:.4} d, energy drift {:.2e}",
        g.particles,
        g.collisions,
        g.steps,
        g.loop_s,
        g.contact_time,
        g.mean_free_time_enskog,
        g.mean_free_time_enskog / g.contact_time,
        g.temperature,
        g.max_overlap,
        g.energy_drift,
    );
    eprintln!(
        "p = {p}: Z = {:.5} +- {:.5} (CS {z_cs:.5}, {:+.3} %); omega = {:.2} +- {:.2} 1/s \
         (Enskog {omega_e:.2}, {:+.3} %); omega sigma / sqrt(kT/m) = {:.4}",
        g.compressibility,
        g.compressibility_stderr,
        100.0 * ez,
        g.collision_frequency,
        g.collision_frequency_stderr,
        100.0 * eo,
        g.collision_frequency * DIAMETER / g.temperature.sqrt(),
    );
    (ez, eo)
}

fn check(p: f64, particles: usize, collisions_per_particle: f64) {
    let g = soft_sphere_gas(p, particles, collisions_per_particle, 1).unwrap();
    assert!((g.solid_fraction / p - 1.0).abs() < 1e-9);
    assert!(g.collisions as f64 >= collisions_per_particle * particles as f64);
    // the stiff limit: contacts much shorter than the flight between them
    assert!(g.mean_free_time_enskog > 100.0 * g.contact_time);
    assert!(
        g.energy_drift.abs() < 1e-4,
        "energy drift {}",
        g.energy_drift
    );
    let (ez, eo) = report(p, &g);
    // Carnahan & Starling, J. Chem. Phys. 51, 635 (1969): Z = (1 + p + p^2 - p^3) / (1 - p)^3.
    // Tolerance 2 % (the planned comparison with the event-driven hard-sphere engine).
    assert!(
        ez.abs() < 0.02,
        "Z = {} vs CS {}",
        g.compressibility,
        carnahan_starling(p)
    );
    // Enskog (Chapman & Cowling, The Mathematical Theory of Non-uniform Gases, 3rd ed. 1970,
    // sec. 16.5): omega = 4 n sigma^2 g(sigma) sqrt(pi kT/m), CS contact value
    // g(sigma) = (1 - p/2) / (1 - p)^3, at the measured kT/m. Tolerance 2 % (as above).
    assert!(
        eo.abs() < 0.02,
        "omega = {} 1/s, {:+.3} % off Enskog",
        g.collision_frequency,
        100.0 * eo
    );
    // Issue #3, point 5: the hard-sphere engine on the same gas (N, p, sizes, kT/m = 1)
    // gives the same pressure and collision frequency within 2 % (stiff springs).
    let h = hard_sphere_gas(p, particles);
    let (hz, ho) = (
        f(&h["compressibility"]),
        f(&h["collision_frequency"]) / f(&h["granular_temperature"]).sqrt(),
    );
    let so = g.collision_frequency / g.temperature.sqrt();
    eprintln!(
        "p = {p}: soft / hard Z {:.5} / {hz:.5} ({:+.3} %), omega/sqrt(T) {so:.3} / {ho:.3} ({:+.3} %)",
        g.compressibility,
        100.0 * (g.compressibility / hz - 1.0),
        100.0 * (so / ho - 1.0)
    );
    assert!(
        (g.compressibility / hz - 1.0).abs() < 0.02,
        "Z soft {} hard {hz}",
        g.compressibility
    );
    assert!((so / ho - 1.0).abs() < 0.02, "omega soft {so} hard {ho}");
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The event-driven engine on the gas of [`soft_sphere_gas`] (same N, p, diameter, density,
/// kT/m = 1): summary.json "results".
fn hard_sphere_gas(p: f64, particles: usize) -> serde_json::Value {
    let n = format!("particles.count={particles}");
    granflow_cases::validation::hard::gas(p, &["particles.temperature=1.0", &n]).unwrap()
}

/// p = 0.05: Z_CS = 1.22744, omega sigma / sqrt(kT/m) = 0.7699.
#[test]
fn soft_gas_at_solid_fraction_005_matches_carnahan_starling_and_enskog() {
    check(0.05, 2000, 20.0);
}

/// p = 0.1: Z_CS = 1.52126, omega sigma / sqrt(kT/m) = 1.76454 (mean free time 0.56672;
/// DynamO measured 0.5666 in reduced units).
#[test]
fn soft_gas_at_solid_fraction_01_matches_carnahan_starling_and_enskog() {
    check(0.1, 2000, 20.0);
}

/// The reference values quoted above.
#[test]
fn hard_sphere_references() {
    assert!((carnahan_starling(0.05) - 1.227_44).abs() < 1e-5);
    assert!((carnahan_starling(0.1) - 1.521_26).abs() < 1e-5);
    let reduced = |p: f64| enskog_collision_frequency(p, 1.0, 1.0);
    assert!((reduced(0.05) - 0.7699).abs() < 1e-4, "{}", reduced(0.05));
    assert!((reduced(0.1) - 1.76454).abs() < 1e-5, "{}", reduced(0.1));
    // DynamO's hard-sphere mean free time at p = 0.1, 0.5666, is 0.02 % from Enskog-CS
    assert!((1.0 / reduced(0.1) - 0.5666).abs() < 2e-4);
}
