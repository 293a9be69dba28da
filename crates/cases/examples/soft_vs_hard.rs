//! Soft-sphere DEM against hard-sphere event-driven dynamics on the same elastic gas.
//!
//!     cargo run --release -p granflow-cases --example soft_vs_hard -- [N] [C]
//!
//! N identical elastic spheres (diameter 1e-3 m, density 2500 kg/m^3, kT/m = 1 m^2/s^2) in a
//! periodic cube, at solid fractions 0.01 ... 0.4; both engines run a warm-up of
//! W = 1.5 collisions per particle and then measure over C collisions per particle (N C pair
//! collisions, DynamO's convention; default N = 2000, C = 10), one core each. Printed: the
//! compressibility Z and the collision frequency each engine measures, against
//! Carnahan-Starling and Enskog, and the wall time each needs.
//!
//! - Soft side: [`soft_sphere_gas`] (stiff linear springs, 0.2 % overlap at the mean approach
//!   speed, 20 steps per contact, random insertion), in a one-thread rayon pool. It accepts
//!   only p < 0.3; at p >= 0.3 the same procedure ([`soft_sphere_gas_from`]) starts
//!   instead from the Lubachevsky-Stillinger packing the hard side starts from, placed as a
//!   particle list (marked with a dagger).
//! - Hard side: examples/hard-sphere-gas.toml through [`parse_case`] and [`run_case`].
//! - Wall times cover the stepping of warm-up and measurement, not the building of the start
//!   state (random insertion, packing, neighbour lists, event calendar). Hard: the
//!   summary's `timing.loop_s` (events, plus a series row every ten mean free times). Soft:
//!   `warmup_s + loop_s` of [`soft_sphere_gas`] (warm-up steps plus measured steps with their
//!   per-step kinetic-energy and virial sampling).

use granflow_cases::config::parse_case;
use granflow_cases::hard_run;
use granflow_cases::run::{Quiet, RunOptions, run_case};
use granflow_cases::validation::soft_gas::{
    DENSITY, DIAMETER, Start, TEMPERATURE, WARMUP_COLLISIONS_PER_PARTICLE, carnahan_starling,
    contact_value, enskog_collision_frequency, soft_sphere_gas, soft_sphere_gas_from,
};
use granflow_core::{Error, Result, Vec3};
use serde_json::Value;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

const SOLID_FRACTIONS: [f64; 7] = [0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4];
const SEED: u64 = 1;
const HARD_CASE: &str = include_str!("../../../examples/hard-sphere-gas.toml");

/// What the soft side measured and how long it took.
#[derive(Clone)]
struct Soft {
    z: f64,
    z_err: f64,
    freq: f64,
    freq_err: f64,
    /// time-averaged kT/m over the measurement, m^2/s^2
    temperature: f64,
    /// measured steps (after the warm-up)
    steps: u64,
    /// building the start state, s (not counted in `wall_s`)
    setup_s: f64,
    /// warm-up and measured steps, s
    wall_s: f64,
    /// measured steps alone, s
    measure_s: f64,
    contact_time: f64,
    max_overlap: f64,
    energy_drift: f64,
    /// started from the hard side's packing (the library refuses this solid fraction)
    from_packing: bool,
}

/// What the hard side measured and how long it took.
struct Hard {
    z: f64,
    freq: f64,
    temperature: f64,
    /// summary timing.loop_s: warm-up and measurement
    loop_s: f64,
    /// the whole run_case call, packing and files included, s
    call_s: f64,
    events_per_collision: f64,
    collisions: u64,
    energy_drift: f64,
}

/// The hard-sphere case of this comparison.
fn hard_case(phi: f64, n: usize, c: f64) -> Result<granflow_cases::Case> {
    let w = WARMUP_COLLISIONS_PER_PARTICLE;
    let overrides = [
        format!("particles.solid_fraction={phi}"),
        format!("particles.count={n}"),
        format!("particles.temperature={TEMPERATURE:?}"),
        format!("run.collisions_per_particle={:?}", c + w),
        format!("run.warmup_collisions_per_particle={w:?}"),
    ];
    parse_case(HARD_CASE, &overrides)
}

/// The soft side: random insertion where it reaches `phi`, else the hard side's packing.
fn soft(phi: f64, n: usize, c: f64, notes: &mut Vec<String>) -> Result<Soft> {
    let g = if phi < 0.3 {
        soft_sphere_gas(phi, n, c, SEED)?
    } else {
        notes.push(format!(
            "p = {phi}: random insertion cannot reach it; the soft row (marked †) starts from \
             the hard side's Lubachevsky-Stillinger packing (seed {SEED}) placed as a particle list"
        ));
        let hs = hard_run::build(&hard_case(phi, n, c)?, None)?.hs;
        let x: Vec<Vec3> = (0..hs.len()).map(|i| hs.state_at(i, hs.time).0).collect();
        let hi = hs.settings.domain.hi.to_array();
        soft_sphere_gas_from(&Start::List(x, hi), phi, c, SEED)?
    };
    Ok(Soft {
        z: g.compressibility,
        z_err: g.compressibility_stderr,
        freq: g.collision_frequency,
        freq_err: g.collision_frequency_stderr,
        temperature: g.temperature,
        steps: g.steps,
        setup_s: g.setup_s,
        wall_s: g.warmup_s + g.loop_s,
        measure_s: g.loop_s,
        contact_time: g.contact_time,
        max_overlap: g.max_overlap,
        energy_drift: g.energy_drift,
        from_packing: phi >= 0.3,
    })
}

fn num(v: &Value, path: &[&str]) -> Result<f64> {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_f64()
        .ok_or_else(|| Error::input(path.join("."), x.to_string(), "missing from summary.json"))
}

fn hard(phi: f64, n: usize, c: f64, out: &Path) -> Result<Hard> {
    let case = hard_case(phi, n, c)?;
    let opts = RunOptions {
        out: out.to_path_buf(),
        restart: None,
        stop: Arc::new(AtomicBool::new(false)),
    };
    let clock = Instant::now();
    let outcome = run_case(&case, Path::new("examples"), &opts, &mut Quiet)?;
    let call_s = clock.elapsed().as_secs_f64();
    if let Some(e) = outcome.error {
        return Err(e);
    }
    let s = &outcome.summary;
    Ok(Hard {
        z: num(s, &["results", "compressibility"])?,
        freq: num(s, &["results", "collision_frequency"])?,
        temperature: num(s, &["results", "granular_temperature"])?,
        loop_s: num(s, &["timing", "loop_s"])?,
        call_s,
        events_per_collision: num(s, &["timing", "events_per_collision"])?,
        collisions: num(s, &["results", "collisions"])? as u64,
        energy_drift: num(s, &["results", "energy_drift"]).unwrap_or(f64::NAN),
    })
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).map_or(Ok(2000), |s| s.parse()).map_err(|_| {
        Error::input(
            "N",
            &args[1],
            "usage: soft_vs_hard [N particles] [C collisions/particle]",
        )
    })?;
    let c: f64 = args.get(2).map_or(Ok(10.0), |s| s.parse()).map_err(|_| {
        Error::input(
            "C",
            &args[2],
            "usage: soft_vs_hard [N particles] [C collisions/particle]",
        )
    })?;
    let w = WARMUP_COLLISIONS_PER_PARTICLE;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| Error::input("threads", 1, e.to_string()))?;
    let tmp: PathBuf = std::env::temp_dir().join(format!("soft_vs_hard_{}", std::process::id()));
    let started = Instant::now();
    let mut notes = Vec::new();
    let mut rows = Vec::new();
    for &phi in &SOLID_FRACTIONS {
        let out = tmp.join(format!("p{phi}"));
        let (s, h) = pool.install(|| -> Result<(Soft, Hard)> {
            let s = soft(phi, n, c, &mut notes)?;
            let h = hard(phi, n, c, &out)?;
            Ok((s, h))
        })?;
        let _ = std::fs::remove_dir_all(&out);
        eprintln!(
            "p = {phi}: soft {:.2} s ({} measured steps), hard {:.3} s",
            s.wall_s, s.steps, h.loop_s
        );
        rows.push((phi, s, h));
    }
    // optional: at p = 0.2 the random start against the packing start (must agree within
    // the errors: the packing is a fair equilibrium start after the warm-up)
    if std::env::var_os("SOFT_VS_HARD_CHECK").is_some() {
        let phi = 0.2;
        let (lib, packed) = pool.install(|| -> Result<(Soft, Soft)> {
            let lib = soft(phi, n, c, &mut notes)?;
            let hs = hard_run::build(&hard_case(phi, n, c)?, None)?.hs;
            let x: Vec<Vec3> = (0..hs.len()).map(|i| hs.state_at(i, hs.time).0).collect();
            let g = soft_sphere_gas_from(
                &Start::List(x, hs.settings.domain.hi.to_array()),
                phi,
                c,
                SEED,
            )?;
            let packed = Soft {
                z: g.compressibility,
                z_err: g.compressibility_stderr,
                freq: g.collision_frequency,
                freq_err: g.collision_frequency_stderr,
                temperature: g.temperature,
                wall_s: g.warmup_s + g.loop_s,
                ..lib.clone()
            };
            Ok((lib, packed))
        })?;
        for (name, g) in [("random start", &lib), ("packing start", &packed)] {
            notes.push(format!(
                "check p = {phi}, {name}: Z = {:.5} ± {:.5}, freq*sigma/sqrt(T) = {:.5} ± {:.5}, stepping {:.2} s",
                g.z,
                g.z_err,
                g.freq * DIAMETER / g.temperature.sqrt(),
                g.freq_err * DIAMETER / g.temperature.sqrt(),
                g.wall_s
            ));
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
    let total_s = started.elapsed().as_secs_f64();

    let line: Vec<String> = args.iter().skip(1).cloned().collect();
    println!(
        "Command: `cargo run --release -p granflow-cases --example soft_vs_hard -- {n} {c}`  \n\
         (invoked as `{}`{}; one thread each side, RAYON pool of 1; seed {SEED})\n",
        std::iter::once(args[0].as_str())
            .chain(line.iter().map(String::as_str))
            .collect::<Vec<_>>()
            .join(" "),
        if line.is_empty() { ", defaults" } else { "" }
    );
    println!(
        "Elastic monodisperse spheres, d = {DIAMETER} m, density {DENSITY} kg/m^3, kT/m = \
         {TEMPERATURE} m^2/s^2, periodic cube; warm-up {w} + measured {c} collisions per particle \
         (N C pair collisions). Frequencies in units of sqrt(kT/m)/sigma, each engine's own \
         measured kT/m. Wall times: warm-up + measurement stepping, one core, start-state \
         building excluded.\n"
    );
    println!(
        "| phi | N | collisions/particle | soft Z | hard Z | Z_CS | soft freq*sigma/sqrt(T) | hard freq*sigma/sqrt(T) | Enskog | soft wall s | hard wall s | ratio soft/hard |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (phi, s, h) in &rows {
        let mark = if s.from_packing { " †" } else { "" };
        let enskog = 4.0 * (6.0 / PI) * phi * contact_value(*phi) * PI.sqrt();
        println!(
            "| {phi} | {n} | {c} (+{w} warm-up) | {:.4} ± {:.4}{mark} | {:.4} | {:.4} | {:.4} ± {:.4}{mark} | {:.4} | {:.4} | {:.2}{mark} | {:.3} | {} |",
            s.z,
            s.z_err,
            h.z,
            carnahan_starling(*phi),
            s.freq * DIAMETER / s.temperature.sqrt(),
            s.freq_err * DIAMETER / s.temperature.sqrt(),
            h.freq * DIAMETER / h.temperature.sqrt(),
            enskog,
            s.wall_s,
            h.loop_s,
            {
                let r = s.wall_s / h.loop_s;
                if r < 10.0 {
                    format!("{r:.1}")
                } else {
                    format!("{r:.0}")
                }
            }
        );
        debug_assert!(
            (enskog - enskog_collision_frequency(*phi, DIAMETER, 1.0) * DIAMETER).abs() < 1e-12
        );
    }
    println!(
        "\n± : standard error of the soft value from 10 contiguous blocks (the hard engine reports none).\n"
    );
    println!("Details:\n");
    println!(
        "| phi | soft measured steps | soft s/step (measured) | soft measured-only s | soft start build s | t_c * omega_soft | soft max overlap/d | soft energy drift | hard collisions | hard events/collision | hard run_case s (packing, files) | hard energy drift |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (phi, s, h) in &rows {
        println!(
            "| {phi} | {} | {:.2e} | {:.3} | {:.3} | {:.4} | {:.2e} | {:.1e} | {} | {:.2} | {:.3} | {:.1e} |",
            s.steps,
            s.measure_s / s.steps as f64,
            s.measure_s,
            s.setup_s,
            s.contact_time * s.freq,
            s.max_overlap,
            s.energy_drift,
            h.collisions,
            h.events_per_collision,
            h.call_s,
            h.energy_drift
        );
    }
    for note in &notes {
        println!("\nNote: {note}");
    }
    println!("\nTotal wall time of this example: {total_s:.1} s");
    Ok(())
}
