//! Lattice Boltzmann cases in SI units: the cavity against Ghia et al. (1982), channels
//! against their analytic profiles, unit conversion, lattice limits and restart.

use granflow_cases::checkpoint;
use granflow_cases::validation::cfd::{self, GHIA_U, GHIA_V, GHIA_V400_SUSPECT};
use granflow_cases::{Quiet, RunOptions, parse_case, run_case};
use granflow_core::Error;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

const CAVITY: &str = include_str!("../../../examples/cavity.toml");

fn run(text: &str, set: &[&str], name: &str) -> serde_json::Value {
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    cfd::run_text(text, &set, name).expect("run completes")
}

fn cavity_deviation(re: f64, column: usize) -> (f64, f64) {
    let (u, v, steady, s) = cfd::cavity_with(re, 128, &["fluid.solver=\"lbm\"".into()]).unwrap();
    assert!(steady, "the cavity reaches steady state");
    assert_eq!(s["results"]["lattice"], "d2q9");
    let du = (0..17)
        .map(|k| (u[k] - GHIA_U[column][k]).abs())
        .fold(0.0, f64::max);
    let dv = (0..17)
        .filter(|&k| !(column == 1 && k == GHIA_V400_SUSPECT))
        .map(|k| (v[k] - GHIA_V[column][k]).abs())
        .fold(0.0, f64::max);
    eprintln!("LBM cavity Re {re}: max |du| {du:.4}, max |dv| {dv:.4}");
    (du, dv)
}

#[test]
fn lbm_cavity_re100_matches_ghia() {
    // Ghia, Ghia & Shin (1982), Tables I and II, Re = 100: within 0.01 of the lid speed,
    // the bound of the CFD solver (issue #4), on the same 128^2 case
    let (du, dv) = cavity_deviation(100.0, 0);
    assert!(du <= 0.01 && dv <= 0.01, "du {du}, dv {dv}");
}

#[test]
fn lbm_cavity_re400_matches_ghia() {
    // Re = 400: within 0.02; Table II's x = 0.9063 entry is left out as for the CFD solver
    let (du, dv) = cavity_deviation(400.0, 1);
    assert!(du <= 0.02 && dv <= 0.02, "du {du}, dv {dv}");
}

/// A channel of height 1 m between walls at y = 0 and 1, periodic along x, driven by a mean
/// pressure gradient G: u_max = G H^2 / (8 rho nu) = 0.1 m/s with nu = 0.1 m^2/s,
/// G = 0.08 Pa/m (Re = 1).
const CHANNEL: &str = r#"
[run]
name = "channel"
duration = 200.0
steady_tolerance = 1e-7

[output]
every = 200
vtk = false

[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.25, 1.0, 0.01]
periodic = [true, false, false]

[grid]
cells = [4, 16]

[fluid]
solver = "lbm"
collision = "bgk"
density = 1.0
viscosity = 0.1
pressure_gradient = [0.08, 0.0, 0.0]
reference_velocity = 0.1
reference_length = 1.0
"#;

#[test]
fn unit_conversion_gives_the_same_si_answer_at_two_resolutions_and_two_tau() {
    // BGK Poiseuille: the centreline speed G H^2 / (8 rho nu) = 0.1 m/s in SI, whatever the
    // lattice: 16 and 32 cells across, tau = 0.6 and 1.0. BGK's wall-slip error is
    // (4 (tau - 1/2)^2 - 1) ... / N^2 of order 1e-3 here (He et al. 1997, J. Stat. Phys.
    // 87:115): the four answers agree within 1 % of each other and of the exact value.
    let mut speeds = Vec::new();
    for (cells, hi_x) in [("[4,16]", "0.25"), ("[8,32]", "0.25")] {
        for tau in ["0.6", "1.0"] {
            let s = run(
                CHANNEL,
                &[
                    &format!("grid.cells={cells}"),
                    &format!("domain.hi=[{hi_x},1.0,0.01]"),
                    &format!("fluid.tau={tau}"),
                ],
                &format!("lbm-units-{cells}-{tau}"),
            );
            assert_eq!(s["results"]["steady"], true);
            let tau_out = s["derived"]["tau"].as_f64().unwrap();
            assert!((tau_out - tau.parse::<f64>().unwrap()).abs() < 1e-12);
            speeds.push(s["results"]["max_velocity"].as_f64().unwrap());
        }
    }
    eprintln!("centreline speeds (16, 0.6), (16, 1.0), (32, 0.6), (32, 1.0): {speeds:?}");
    // the node nearest the centre sits half a cell off it: u = u_max (1 - 1 / N^2)
    for (k, &u) in speeds.iter().enumerate() {
        let n = if k < 2 { 16.0 } else { 32.0 };
        let exact = 0.1 * (1.0 - 1.0 / (n * n));
        assert!(
            (u - exact).abs() < 0.01 * exact,
            "case {k}: {u} m/s against {exact}"
        );
    }
    for (k, &u) in speeds.iter().enumerate().skip(1) {
        assert!(
            (u - speeds[0]).abs() < 0.01 * speeds[0],
            "case {k}: {u} against {}",
            speeds[0]
        );
    }
}

/// The TRT channel 2 m long and 1 m wide between a face at 0.16 Pa (x = 0) and one at 0 Pa
/// (x = 2 m), G = 0.08 Pa/m, with the given extra settings: its steady peak speed, m/s.
fn pressure_channel(extra: &[&str], name: &str) -> f64 {
    let mut set = vec![
        "domain.hi=[2.0,1.0,0.01]",
        "domain.periodic=[false,false,false]",
        "fluid.pressure_gradient=[0.0,0.0,0.0]",
        "fluid.collision=\"trt\"",
        "fluid.boundary.xlo={kind=\"outflow\",pressure=0.16}",
        "fluid.boundary.xhi={kind=\"outflow\",pressure=0.0}",
    ];
    set.extend_from_slice(extra);
    let s = run(CHANNEL, &set, name);
    assert_eq!(s["results"]["steady"], true, "{name}");
    s["results"]["max_velocity"].as_f64().unwrap()
}

#[test]
fn pressure_outflow_faces_drive_poiseuille_flow() {
    // pressure faces at both ends: p = 0.16 Pa at x = 0 and 0 at x = 2 m over walls 1 m
    // apart give G = 0.08 Pa/m and u_max = 0.1 m/s (the parabola of the test above), within
    // 0.5 % (measured 0.01 %; anti-bounce-back, the rule before, gave 7-8 % too much).
    // The lattice gas is compressible: the drop must be small against rho c_s^2, here
    // 0.16 Pa against 100 Pa at Mach 0.01 (at the default Mach 0.05 it is 4 Pa, and the
    // density falls by 4 % along the channel)
    let u = pressure_channel(
        &["grid.cells=[32,16]", "fluid.mach=0.01"],
        "lbm-pressure-channel",
    );
    let exact = 0.1 * (1.0 - 1.0 / 256.0);
    assert!(
        (u - exact).abs() < 0.005 * exact,
        "u_max {u} m/s against {exact}"
    );
}

#[test]
fn pressure_faces_hold_the_parabola_at_re_100() {
    // the same channel at Re = u_max H / nu = 100 (nu = 0.01 m^2/s, tau = 0.53 on 64 x 32
    // cells): unidirectional flow solves the Navier-Stokes equations, so u_max = G H^2 / (8
    // rho nu) = 1 m/s still; within 1 % (measured -0.17 %); the face rule must stay stable
    // this close to tau = 1/2
    let u = pressure_channel(
        &[
            "grid.cells=[64,32]",
            "fluid.viscosity=0.01",
            "fluid.reference_velocity=1.0",
        ],
        "lbm-pressure-channel-re100",
    );
    let exact = 1.0 - 1.0 / 1024.0;
    assert!(
        (u - exact).abs() < 0.01 * exact,
        "u_max {u} m/s against {exact}"
    );
}

#[test]
fn velocity_inflow_develops_into_the_poiseuille_parabola() {
    // a uniform inflow U = 0.1 m/s at x = 0, pressure outflow at x = 4 m: the flow develops
    // within about H (Re = 1) into the parabola whose peak is 3/2 U
    let s = run(
        CHANNEL,
        &[
            "domain.hi=[4.0,1.0,0.01]",
            "domain.periodic=[false,false,false]",
            "grid.cells=[64,16]",
            "fluid.pressure_gradient=[0.0,0.0,0.0]",
            "fluid.collision=\"trt\"",
            "fluid.boundary.xlo={kind=\"inflow\",velocity=[0.1,0.0,0.0]}",
            "fluid.boundary.xhi={kind=\"outflow\",pressure=0.0}",
        ],
        "lbm-inflow-channel",
    );
    assert_eq!(s["results"]["steady"], true);
    let u = s["results"]["max_velocity"].as_f64().unwrap();
    let exact = 0.15 * (1.0 - 1.0 / 256.0);
    assert!(
        (u - exact).abs() < 0.02 * exact,
        "u_max {u} m/s against {exact}"
    );
}

fn input_error(set: &[&str]) -> Error {
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    let case = match parse_case(CAVITY, &set) {
        Ok(c) => c,
        Err(e) => return e,
    };
    let opts = RunOptions {
        out: std::env::temp_dir().join("granflow-test-lbm-bad"),
        restart: None,
        stop: Arc::new(AtomicBool::new(false)),
    };
    run_case(&case, std::path::Path::new("."), &opts, &mut Quiet).expect_err("refused")
}

#[test]
fn bad_lattice_input_gets_a_clear_error() {
    let cases: &[(&[&str], &str, &str)] = &[
        (
            &["fluid.solver=\"lbm\"", "fluid.mach=0.2"],
            "fluid.mach",
            "Mach",
        ),
        (
            &[
                "fluid.solver=\"lbm\"",
                "fluid.collision=\"bgk\"",
                "fluid.tau=0.505",
            ],
            "fluid.tau",
            "below 0.51",
        ),
        (
            &["fluid.solver=\"lbm\"", "fluid.lattice=\"d3q19\""],
            "fluid.lattice",
            "2-D grid",
        ),
        (&["fluid.tau=0.8"], "fluid.tau", "fluid.solver"),
        (
            &["fluid.solver=\"lbm\"", "fluid.tau=0.8", "fluid.mach=0.05"],
            "fluid.mach",
            "already fixes",
        ),
        (
            &["fluid.solver=\"lbm\"", "fluid.precision=\"f16\""],
            "fluid.precision",
            "f64, f32",
        ),
        (
            &[
                "fluid.solver=\"lbm\"",
                "fluid.boundary.xlo={kind=\"free-slip\"}",
            ],
            "fluid.boundary.xlo.kind",
            "free-slip",
        ),
        (
            &["fluid.solver=\"lbm\"", "grid.cells=[128,64]"],
            "grid.cells",
            "cubic",
        ),
        (&["fluid.solver=\"lbm\"", "run.dt=0.01"], "run.dt", "Mach"),
        (
            &[
                "fluid.solver=\"lbm\"",
                "fluid.collision=\"regularized\"",
                "fluid.magic=0.25",
            ],
            "fluid.magic",
            "\"trt\"",
        ),
    ];
    for (set, key, words) in cases {
        let e = input_error(set);
        let text = e.to_string();
        assert!(matches!(e, Error::Input { .. }), "{set:?}: {text}");
        assert!(
            text.contains(key) && text.contains(words),
            "{set:?}: {text}"
        );
    }
    // the limits can be overridden on purpose: a short run at Mach 0.2 goes ahead
    let s = run(
        CAVITY,
        &[
            "fluid.solver=\"lbm\"",
            "fluid.mach=0.2",
            "fluid.check_lattice_limits=false",
            "grid.cells=[16,16]",
            "run.steps=10",
        ],
        "lbm-override",
    );
    assert!((s["derived"]["lattice_mach"].as_f64().unwrap() - 0.2).abs() < 1e-12);
}

#[test]
fn a_run_past_the_lattice_mach_limit_stops_with_the_cell() {
    // Mach 0.35 at the lid and Re = 10^5 on 16^2: the flow blows up; the run stops naming
    // the limit and the cell, and leaves a checkpoint of the state it stopped at
    let set: Vec<String> = [
        "fluid.solver=\"lbm\"",
        "fluid.mach=0.35",
        "fluid.collision=\"bgk\"",
        "fluid.check_lattice_limits=false",
        "fluid.viscosity=1e-5",
        "grid.cells=[16,16]",
        "run.steps=20000",
        "output.every=10",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let case = parse_case(CAVITY, &set).unwrap();
    let out = std::env::temp_dir().join("granflow-test-lbm-unstable");
    let _ = std::fs::remove_dir_all(&out);
    let opts = RunOptions {
        out: out.clone(),
        restart: None,
        stop: Arc::new(AtomicBool::new(false)),
    };
    let o = run_case(&case, std::path::Path::new("."), &opts, &mut Quiet).unwrap();
    let text = o.error.expect("stopped").to_string();
    assert!(text.contains("lattice") && text.contains("cell"), "{text}");
}

#[test]
fn lbm_restart_continues_bit_for_bit() {
    let base = std::env::temp_dir().join("granflow-test-lbm-restart");
    let _ = std::fs::remove_dir_all(&base);
    for precision in ["f64", "f32"] {
        let set: Vec<String> = [
            "fluid.solver=\"lbm\"",
            &format!("fluid.precision=\"{precision}\""),
            "grid.cells=[24,24]",
            "run.steps=400",
            "run.steady_tolerance=1e-9",
            "output.every=50",
            "output.checkpoint_every=200",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let case = parse_case(CAVITY, &set).unwrap();
        let go = |out: &str, restart: Option<std::path::PathBuf>| {
            let opts = RunOptions {
                out: base.join(precision).join(out),
                restart,
                stop: Arc::new(AtomicBool::new(false)),
            };
            run_case(&case, std::path::Path::new("."), &opts, &mut Quiet).unwrap()
        };
        go("full", None);
        go(
            "restarted",
            Some(base.join(precision).join("full/checkpoint_0000000200.gfc")),
        );
        let arrays = |run: &str| {
            let p = base
                .join(precision)
                .join(run)
                .join("checkpoint_0000000400.gfc");
            let (_, body) = checkpoint::read(&p).unwrap();
            checkpoint::read_arrays(&p, &body).unwrap()
        };
        let (a, b) = (arrays("full"), arrays("restarted"));
        assert_eq!(a.len(), 2);
        assert!(
            a[0].iter()
                .zip(&b[0])
                .all(|(x, y)| x.to_bits() == y.to_bits())
        );
        assert!(
            a[1].iter()
                .zip(&b[1])
                .all(|(x, y)| x.to_bits() == y.to_bits())
        );
        let series = |run: &str| {
            std::fs::read_to_string(base.join(precision).join(run).join("series.csv")).unwrap()
        };
        // the restarted run (in its own folder) writes the rows after step 200 exactly as
        // the uninterrupted one
        let (full, restarted) = (series("full"), series("restarted"));
        let tail: Vec<&str> = restarted.lines().skip(1).collect();
        assert!(!tail.is_empty());
        assert!(full.ends_with(&(tail.join("\n") + "\n")), "{restarted}");
    }
}

#[test]
fn an_obstacle_slab_bounds_a_poiseuille_channel_exactly() {
    // a solid box over y in [0.75, 1.25] m of a 1.25 m channel: halfway bounce-back on its
    // face makes a 0.75 m channel; TRT with Lambda = 3/16 holds its parabola exactly
    // (Ginzburg et al. 2008): u at the nodes half a cell off the centre is
    // u_max (1 - (dx / H)^2) with u_max = G H^2 / (8 rho nu)
    let s = run(
        CHANNEL,
        &[
            "domain.hi=[0.25,1.25,0.01]",
            "grid.cells=[4,20]",
            "fluid.collision=\"trt\"",
            "fluid.obstacles=[{shape=\"box\",lo=[-1.0,0.75,-1.0],hi=[1.0,2.0,1.0]}]",
        ],
        "lbm-obstacle-slab",
    );
    assert_eq!(s["results"]["steady"], true);
    let h: f64 = 0.75;
    let umax = 0.08 * h * h / (8.0 * 0.1);
    let exact = umax * (1.0 - (1.0 / 16.0 / h).powi(2));
    let u = s["results"]["max_velocity"].as_f64().unwrap();
    assert!(
        (u - exact).abs() < 1e-6 * exact,
        "u_max {u} m/s against {exact}"
    );
    // and obstacles are refused for the CFD solver
    let set: Vec<String> =
        vec!["fluid.obstacles=[{shape=\"sphere\",centre=[0.5,0.5,0.0],radius=0.1}]".into()];
    let e = parse_case(CAVITY, &set).and_then(|c| {
        run_case(
            &c,
            std::path::Path::new("."),
            &RunOptions {
                out: std::env::temp_dir().join("granflow-test-lbm-obstacle-cfd"),
                restart: None,
                stop: Arc::new(AtomicBool::new(false)),
            },
            &mut Quiet,
        )
    });
    let text = e.expect_err("refused").to_string();
    assert!(
        text.contains("fluid.obstacles") && text.contains("lbm"),
        "{text}"
    );
}
