//! Hard-sphere event-driven dynamics against kinetic theory (issue #3): the
//! Carnahan-Starling equation of state, the Enskog collision frequency, energy conservation
//! and the Maxwell-Boltzmann distribution, Haff's law of homogeneous cooling; plus restart,
//! walls under gravity and input errors.

use granflow_cases::hard_run::{self, HardScenario};
use granflow_cases::validation::soft_gas::{carnahan_starling, enskog_collision_frequency};
use granflow_cases::{Quiet, RunOptions, parse_case, run_case};
use granflow_core::Error;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use granflow_cases::validation::hard::{GAS, cooling, gas, kolafa_labik_malijevsky as klm};

fn run(text: &str, set: &[&str], name: &str) -> serde_json::Value {
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    let s = granflow_cases::validation::hard::run_text(text, &set, name).expect("run");
    assert_eq!(s["status"], "completed", "{s}");
    s
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn pressure_follows_carnahan_starling() {
    // Carnahan & Starling (1969, J. Chem. Phys. 51, 635): Z = (1+p+p^2-p^3)/(1-p)^3.
    // Acceptance: within 1 % at N = 2000 (issue #3, point 1). CS itself lies 0.2 % below
    // the simulation data at p = 0.45 (KLM 2004); the statistical error of 400,000
    // collisions is below 0.2 %.
    for phi in [0.05, 0.1, 0.2, 0.3, 0.4, 0.45] {
        let r = &gas(phi, &[]).unwrap();
        assert_eq!(f(&r["particles"]), 2000.0);
        let z = f(&r["compressibility"]);
        let z_cs = carnahan_starling(phi);
        assert!((f(&r["compressibility_cs"]) - z_cs).abs() < 1e-12 * z_cs);
        let err = z / z_cs - 1.0;
        eprintln!(
            "phi {phi}: Z {z:.5}, CS {z_cs:.5} ({:+.3} %), KLM {:.5}",
            100.0 * err,
            klm(phi)
        );
        assert!(
            err.abs() < 0.01,
            "phi {phi}: Z = {z}, Carnahan-Starling {z_cs}"
        );
        assert!(f(&r["collision_frequency"]) > 0.0);
    }
}

#[test]
fn collision_frequency_matches_enskog_at_low_density() {
    // Enskog: omega = 4 n sigma^2 g(sigma) sqrt(pi T), g(sigma) = (1 - p/2)/(1 - p)^3
    // (Chapman & Cowling 1970, section 16.5). Acceptance: within 2 % (issue #3, point 2).
    for phi in [0.01, 0.05] {
        let r = &gas(phi, &["particles.placement=\"random\""]).unwrap();
        let omega = f(&r["collision_frequency"]);
        let expected = enskog_collision_frequency(phi, 1e-3, f(&r["granular_temperature"]));
        let err = omega / expected - 1.0;
        eprintln!(
            "phi {phi}: omega {omega:.4} 1/s, Enskog {expected:.4} ({:+.3} %)",
            100.0 * err
        );
        assert!(err.abs() < 0.02, "phi {phi}: {omega} vs {expected}");
        // the mean free time is its inverse
        assert!((f(&r["mean_free_time"]) * omega - 1.0).abs() < 1e-12);
    }
}

#[test]
fn energy_is_conserved_and_velocities_relax_to_maxwell_boltzmann() {
    // Elastic collisions conserve energy exactly; round-off only. Acceptance: relative drift
    // below 1e-10 over 10^6 collisions (issue #3, point 3). The start is NOT Maxwellian
    // (uniform components, particles.velocity_spread), so passing the Kolmogorov-Smirnov
    // test at the 1 % level (Massey 1951: D < 1.628 / sqrt(n)) means the collisions relaxed it.
    let uniform = GAS.replace("temperature = 1e-2", "velocity_spread = 0.1");
    let s = run(
        &uniform,
        &[
            "particles.solid_fraction=0.2",
            "run.collisions_per_particle=500",
            "run.warmup_collisions_per_particle=0",
        ],
        "energy",
    );
    let r = &s["results"];
    assert!(f(&r["collisions"]) >= 1e6, "{}", r["collisions"]);
    let drift = f(&r["energy_drift"]).abs();
    eprintln!("energy drift {drift:e} over {} collisions", r["collisions"]);
    assert!(drift < 1e-10, "energy drift {drift}");
    let (d, critical) = (
        f(&r["velocity_ks_statistic"]),
        f(&r["velocity_ks_critical_1pct"]),
    );
    eprintln!("Kolmogorov-Smirnov D = {d:.5}, 1 % critical value {critical:.5}");
    assert!(d < critical, "velocities are not Maxwellian: D = {d}");
    // the histogram beside the Maxwell-Boltzmann densities: 100 component bins that
    // integrate to 1 (bins of 0.1 sqrt(T) over +-5 sqrt(T))
    let dir = std::env::temp_dir().join(format!("granflow-hs-energy-{}", std::process::id()));
    let csv = std::fs::read_to_string(dir.join("velocity_distribution.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').take(3).map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 100);
    let mass: f64 = rows.iter().map(|r| r[1] * 0.1).sum();
    assert!((mass - 1.0).abs() < 1e-3, "{mass}");
}

#[test]
fn uniform_start_is_rejected_by_the_goodness_of_fit() {
    // the same test must be able to fail: the uniform start itself, before any collision
    let text = GAS.replace("temperature = 1e-2", "velocity_spread = 0.1");
    let case = parse_case(
        &text,
        &[
            "particles.solid_fraction=0.2".into(),
            "particles.placement=\"random\"".into(),
        ],
    )
    .unwrap();
    let HardScenario { hs, .. } = hard_run::build(&case, None).unwrap();
    let (d, critical) = hard_run::velocity_ks(&hs);
    assert!(
        d > critical,
        "uniform velocities passed as Maxwellian: D = {d}, {critical}"
    );
}

/// Homogeneous cooling: T(t) = T0 / (1 + t / t0)^2, t0 = 6 / ((1 - e^2) omega_E(T0))
/// (Haff 1983, J. Fluid Mech. 134, 401; Brilliantov & Poeschel 2004, "Kinetic Theory of
/// Granular Gases", eq. 6.15 with the Enskog factor). Acceptance (issue #3, point 4): within
/// 5 % over two decades of temperature, N >= 10,000, dilute, e = 0.9 and 0.99.
fn haff(e: f64, phi: f64) {
    let c = cooling(e, phi, 10_000).unwrap();
    let last = c.points.last().unwrap().1;
    eprintln!(
        "e {e}, phi {phi}: T fell by {:.1}x in {:.1} collisions per particle; largest deviation from Haff {:.3} %",
        1.0 / last,
        c.collisions_per_particle,
        100.0 * c.worst
    );
    assert!(last <= 0.01, "two decades");
    assert!(c.worst < 0.05, "e = {e}: {}", c.worst);
}

#[test]
fn homogeneous_cooling_follows_haff_e_0_9() {
    haff(0.9, 0.02);
}

#[test]
fn homogeneous_cooling_follows_haff_e_0_99() {
    haff(0.99, 0.02);
}

#[test]
fn restart_continues_bit_for_bit() {
    let set = [
        "particles.solid_fraction=0.3",
        "particles.count=500",
        "run.collisions_per_particle=1000000",
        "run.duration=0.05",
        "output.interval=0.01",
        "output.checkpoint_interval=0.025",
    ];
    let whole = run(GAS, &set, "restart-whole");
    let dir =
        std::env::temp_dir().join(format!("granflow-hs-restart-whole-{}", std::process::id()));
    let half = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "gfc"))
        .min()
        .unwrap();
    let case = parse_case(GAS, &set.map(String::from)).unwrap();
    let out = std::env::temp_dir().join(format!("granflow-hs-restart-half-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    std::fs::copy(dir.join("series.csv"), out.join("series.csv")).unwrap();
    let rest = run_case(
        &case,
        std::path::Path::new("."),
        &RunOptions {
            out: out.clone(),
            restart: Some(half),
            stop: Arc::new(AtomicBool::new(false)),
        },
        &mut Quiet,
    )
    .unwrap()
    .summary;
    for k in [
        "collisions",
        "kinetic_energy",
        "compressibility",
        "collision_frequency",
    ] {
        assert_eq!(whole["results"][k], rest["results"][k], "{k}");
    }
    let a = std::fs::read_to_string(dir.join("series.csv")).unwrap();
    let b = std::fs::read_to_string(out.join("series.csv")).unwrap();
    assert_eq!(a, b, "the time series continues unchanged");
}

const BED: &str = r#"
[run]
name = "vibrated-hard"
duration = 0.5
[solid]
model = "hard-sphere"
[output]
vtk = false
interval = 0.01
[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.01, 0.01, 0.03]
periodic = [true, true, false]
gravity = [0.0, 0.0, -9.81]
[domain.walls.zlo.motion]
kind = "sinusoidal"
frequency = 50.0
gamma = 4.0
[contact]
restitution = 0.9
collapse = "tc"
tc = 1e-5
[[species]]
name = "glass"
density = 2500.0
diameter = 1e-3
count = 200
[particles]
placement = "random"
region = { lo = [0.0, 0.0, 0.002], hi = [0.01, 0.01, 0.02] }
"#;

#[test]
fn vibrated_bed_under_gravity_runs_with_the_tc_model() {
    // a shaken inelastic bed at Gamma = 4: no escape through the plate, collisions made
    // elastic by the TC model are counted, energy is pumped in by the floor
    let s = run(BED, &[], "bed");
    let r = &s["results"];
    assert!(f(&r["wall_collisions"]) > 100.0, "{r}");
    assert!(f(&r["collisions"]) > 1000.0, "{r}");
    assert!(f(&r["kinetic_energy"]) > 0.0);
    assert!(
        r["compressibility"].is_null(),
        "no bulk pressure with walls and gravity"
    );
}

#[test]
fn bad_input_names_the_key() {
    let cases: [(&[&str], &str); 6] = [
        (
            &["particles.solid_fraction=0.8"],
            "particles.solid_fraction",
        ),
        (
            &[
                "particles.solid_fraction=0.4",
                "particles.placement=\"random\"",
            ],
            "particles.solid_fraction",
        ),
        (&["contact.stiffness=1e5"], "contact.stiffness"),
        (
            &["contact.tangential_restitution=1.5"],
            "contact.tangential_restitution",
        ),
        (&["contact.collapse=\"tc\""], "contact.tc"),
        (&["solid.model=\"hard-spheres\""], "solid.model"),
    ];
    for (set, key) in cases {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        let e = parse_case(GAS, &set).unwrap_err();
        assert!(
            matches!(e, Error::Input { .. }) && e.to_string().contains(key),
            "{set:?}: {e}"
        );
    }
    // hard-sphere keys in a soft-sphere case
    let soft = GAS.replace("model = \"hard-sphere\"", "model = \"soft-sphere\"");
    let e = parse_case(&soft, &[]).unwrap_err();
    assert!(e.to_string().contains("hard-sphere"), "{e}");
}

#[test]
fn rough_binary_mixture_conserves_energy_and_equipartitions_spin() {
    // Perfectly rough elastic spheres (beta = +1) conserve translational plus rotational
    // energy, and in equilibrium share it equally between the 3 + 3 degrees of freedom
    // (equipartition; Huthmann & Zippelius 1997, Phys. Rev. E 56, R6275, at e = beta = 1).
    // A bronze-glass mixture of two sizes checks unequal radii and masses on the way.
    let s = run(
        GAS,
        &[
            "particles.solid_fraction=0.2",
            "run.collisions_per_particle=150",
            "run.warmup_collisions_per_particle=0",
            "contact.tangential_restitution=1.0",
            "species=[{ name = \"glass\", density = 2500.0, diameter = 1e-3 }, { name = \"bronze\", density = 8900.0, diameter = 1.5e-3 }]",
        ],
        "rough",
    );
    let r = &s["results"];
    let drift = f(&r["energy_drift"]).abs();
    assert!(drift < 1e-10, "energy drift {drift}");
    let ratio = f(&r["rotational_energy"]) / f(&r["kinetic_energy"]);
    eprintln!("rough mixture: E_rot / E_trans = {ratio:.4}, drift {drift:e}");
    // one snapshot of 2000 spheres: statistical scatter about 2 %; 5 % bound
    assert!((ratio - 1.0).abs() < 0.05, "E_rot / E_trans = {ratio}");
}
