//! Cost of the resolved coupling (issue #6, performance): a random array of 54 spheres at
//! phi = 0.3, d/dx = 12, Stokes flow.
//! `cargo run --release -p granflow-couple --example coupling_cost [STEPS]`
//! - CFD: wall time per step of the bare fluid step, of the step with an idle forcing (what
//!   the step itself adds for a forcing: the ghost fill before it, walls only) and of the
//!   step with Uhlmann forcing (1 and 3 forcing iterations; and 1 with the spheres moving,
//!   their stencils made afresh every step), the coupling's share and its cost per marker;
//!   the four runs step in turn, in rounds of 5 steps, STEPS / 5 rounds, each keeping its
//!   fastest;
//! - LBM: cell updates per second with the spheres (Bouzidi links) against the bare lattice,
//!   resting and moving (each sphere at 0.01 cells per step in its own direction: cells
//!   covered and uncovered, links rebuilt every step), with the moving run's time split.
//!   The three lattices step in turn, in rounds of 20 steps, STEPS / 5 rounds, and each
//!   reports its fastest round. ONLY_MOVING=1 runs the moving lattice alone, ONLY_CFD=1
//!   the CFD part alone.
use granflow_couple::bounce::SphereLattice;
use granflow_couple::drag::{Arrangement, DragSetup};
use granflow_couple::ibm::{Bodies, Ibm};
use granflow_couple::kernel::Roma3;
use granflow_couple::moving::MovingSpheres;
use granflow_fluid::Grid;
use granflow_fluid::cfd::boundary::Boundary;
use granflow_fluid::cfd::{Cfd, CfdSettings, Convection, TimeScheme};
use granflow_fluid::lbm::{Collision, LbmBoundary, LbmSettings};
use granflow_fluid::poisson::{MultigridOptions, SolverKind};
use std::time::Instant;

fn main() {
    let steps: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(100);
    let setup = DragSetup {
        arrangement: Arrangement::Random { count: 54 },
        solid_fraction: 0.3,
        d_over_dx: 12.0,
        ..Default::default()
    };
    let geo = setup.geometry().unwrap();
    let n = geo.cells;
    let side = geo.side;
    let only_moving = std::env::var("ONLY_MOVING").is_ok();
    let cfd = || {
        let mut c = Cfd::new(CfdSettings {
            grid: Grid::new(&[n, n, n], [0.0; 3], [side; 3]).unwrap(),
            boundaries: [[Boundary::Periodic; 2]; 3],
            density: 1000.0,
            viscosity: 1e-6,
            bulk_viscosity: 0.0,
            body_acceleration: [1e-3, 0.0, 0.0],
            convection: Convection::Stokes,
            time_scheme: TimeScheme::Euler,
            poisson: SolverKind::Fft,
            multigrid: MultigridOptions::default(),
            divergence_tolerance: 1e-6,
            poisson_max_iterations: 200,
        })
        .unwrap();
        c.set_velocity(|_| [1e-3, 0.0, 0.0]).unwrap();
        c
    };
    if !only_moving {
        // the bare step and the steps with 1 and 3 forcing iterations in turn, in rounds of
        // 5 steps, each run's fastest round kept (with the coupling's time in that round)
        let mut bare = cfd();
        let dt = 0.9 * bare.limits_with_floor(1e-3).min();
        // (forcing iterations, moving spheres): the moving spheres translate by 1e-3 cells
        // per step, so that the stencils are made afresh every step
        let mut forced: Vec<((usize, bool), Cfd, Ibm<Roma3>)> = [(1, false), (3, false), (1, true)]
            .into_iter()
            .map(|(iterations, moving)| {
                let c = cfd();
                let mut bodies =
                    Bodies::at_rest(geo.centres.clone(), vec![0.5 * geo.input_diameter; 54]);
                if moving {
                    let speed = 1e-3 * side / n as f64 / dt;
                    for v in &mut bodies.velocity {
                        *v = [speed, 0.5 * speed, 0.25 * speed];
                    }
                }
                let ibm = Ibm::<Roma3>::new(&c, bodies, iterations, 0.0).unwrap();
                ((iterations, moving), c, ibm)
            })
            .collect();
        let (round, rounds) = (5, (steps / 5).max(2));
        // a forcing that does nothing but is active, reading the ghosts as the IBM does:
        // the step's own cost of a forcing (the ghost fills around it)
        struct Idle;
        impl granflow_fluid::cfd::StageForcing for Idle {
            fn reads_periodic_ghosts(&self) -> bool {
                false
            }
            fn apply(&mut self, _: &Cfd, _: &mut [Vec<f64>], _: f64) -> granflow_core::Result<()> {
                Ok(())
            }
        }
        let mut idle = cfd();
        let mut t_idle = f64::INFINITY;
        let mut t_bare = f64::INFINITY;
        let mut best = vec![(f64::INFINITY, 0.0, [0.0; 3]); forced.len()];
        for _ in 0..rounds {
            let t = Instant::now();
            for _ in 0..round {
                bare.step(dt).unwrap();
            }
            t_bare = t_bare.min(t.elapsed().as_secs_f64() / round as f64);
            let t = Instant::now();
            for _ in 0..round {
                idle.step_forced(dt, &mut Idle).unwrap();
            }
            t_idle = t_idle.min(t.elapsed().as_secs_f64() / round as f64);
            for ((_, c, ibm), b) in forced.iter_mut().zip(&mut best) {
                let (s0, p0) = (ibm.seconds, ibm.seconds_parts);
                let t = Instant::now();
                for _ in 0..round {
                    for (x, v) in ibm.bodies.centre.iter_mut().zip(&ibm.bodies.velocity) {
                        for a in 0..3 {
                            x[a] += v[a] * dt;
                        }
                    }
                    c.step_forced(dt, ibm).unwrap();
                }
                let s = t.elapsed().as_secs_f64() / round as f64;
                if s < b.0 {
                    let per = |x: f64| x / round as f64;
                    *b = (
                        s,
                        per(ibm.seconds - s0),
                        std::array::from_fn(|i| per(ibm.seconds_parts[i] - p0[i])),
                    );
                }
            }
        }
        println!(
            "{n}^3 cells, {} spheres; CFD bare step {:.2} ms; with an idle forcing (the ghost fill before it) {:.2} ms",
            geo.centres.len(),
            1e3 * t_bare,
            1e3 * t_idle
        );
        for (((iterations, moving), _, ibm), &(total, coupling, parts)) in forced.iter().zip(&best)
        {
            let spheres = if *moving {
                "moving spheres (stencils made every step)"
            } else {
                "spheres at rest"
            };
            println!(
                "CFD + IBM, {spheres}, {iterations} forcing iteration(s): step {:.2} ms = {:.0} % more than the bare step; coupling {:.2} ms (interpolation {:.2}, spreading {:.2}, stencils {:.2}) = {:.0} % of the bare step, {:.0} ns per marker and iteration ({} markers)",
                1e3 * total,
                100.0 * (total / t_bare - 1.0),
                1e3 * coupling,
                1e3 * parts[0],
                1e3 * parts[1],
                1e3 * parts[2],
                100.0 * coupling / t_bare,
                1e9 * coupling / (ibm.markers() * iterations) as f64,
                ibm.markers()
            );
        }
    }
    if std::env::var("ONLY_CFD").is_ok() {
        return;
    }
    let dx = side / n as f64;
    // the three lattices step in turn, in rounds of `round` steps, and each reports its
    // fastest round: the machine's noise (other tenants) only ever slows a round down
    let mut lattices: Vec<SphereLattice> = [Vec::new(), geo.centres.clone()]
        .iter()
        .map(|centres| {
            let mut l =
                SphereLattice::new(n, 1.0, centres, 0.5 * geo.input_diameter / dx, dx, true)
                    .unwrap();
            l.set_force(1e-6);
            l
        })
        .collect();
    // moving spheres: prescribed velocities of 0.01 cells per step in fixed pseudo-random
    // directions (golden-angle spiral), the force measured each step
    let count = geo.centres.len();
    let velocities: Vec<[f64; 3]> = (0..count)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / count as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = 2.399963 * i as f64;
            [0.01 * r * phi.cos(), 0.01 * r * phi.sin(), 0.01 * z]
        })
        .collect();
    let settings = LbmSettings {
        cells: [n; 3],
        dim: 3,
        tau: 1.0,
        collision: Collision::Trt { magic: 3.0 / 16.0 },
        force: [1e-6, 0.0, 0.0],
        boundaries: [[LbmBoundary::Periodic; 2]; 3],
    };
    let centres: Vec<[f64; 3]> = geo
        .centres
        .iter()
        .map(|c| [c[0] / dx, c[1] / dx, c[2] / dx])
        .collect();
    let radii = vec![0.5 * geo.input_diameter / dx; count];
    let mut m = MovingSpheres::new(settings, &centres, &radii, &velocities).unwrap();
    for _ in 0..10 {
        m.step_prescribed().unwrap();
        for l in &mut lattices {
            l.step();
        }
    }
    let (round, rounds) = (20, (steps / 5).max(2));
    let mut best = [f64::INFINITY; 3];
    // the moving run's fastest round, split: geometry, exchange, its parts
    let mut best_split = (0.0, 0.0, [0.0; 3]);
    let c0 = m.created;
    for _ in 0..rounds {
        if !only_moving {
            for (l, b) in lattices.iter_mut().zip(&mut best) {
                let t = Instant::now();
                for _ in 0..round {
                    l.step();
                }
                *b = b.min(t.elapsed().as_secs_f64() / round as f64);
            }
        }
        let (g0, e0, p0) = (m.seconds_geometry, m.seconds_exchange, m.seconds_parts);
        let t = Instant::now();
        for _ in 0..round {
            m.step_prescribed().unwrap();
        }
        let s = t.elapsed().as_secs_f64() / round as f64;
        if s < best[2] {
            best[2] = s;
            let per = |x: f64| x / round as f64;
            best_split = (
                per(m.seconds_geometry - g0),
                per(m.seconds_exchange - e0),
                std::array::from_fn(|i| per(m.seconds_parts[i] - p0[i])),
            );
        }
    }
    let cells = (n * n * n) as f64;
    if !only_moving {
        for (label, (l, &s)) in ["bare", "54 spheres"]
            .iter()
            .zip(lattices.iter().zip(&best))
        {
            println!(
                "LBM {label}: {:.1} MLUPS over all cells, {:.1} over fluid cells ({} fluid cells, {} links), {:.2} ms per step",
                cells / s / 1e6,
                l.fluid_cells() as f64 / s / 1e6,
                l.fluid_cells(),
                l.links(),
                1e3 * s
            );
        }
    }
    let (s, (g, e, parts)) = (best[2], best_split);
    println!(
        "LBM {count} moving spheres: {:.1} MLUPS over all cells, {:.1} over fluid cells ({} fluid cells, {} links, {:.0} cells created per step); per step {:.2} ms: geometry {:.2} ms, boundary fill or unfill, slab cut, sums (and in place the links' bounce-back and exchange) {:.2} ms, sweep (between two lattices with the links) {:.2} ms",
        cells / s / 1e6,
        m.fluid_cells() as f64 / s / 1e6,
        m.fluid_cells(),
        m.links(),
        (m.created - c0) as f64 / (rounds * round) as f64,
        1e3 * s,
        1e3 * g,
        1e3 * e,
        1e3 * (s - g - e)
    );
    println!(
        "geometry by part, ms per step: changed cells {:.2}, links {:.2}, lattice cells {:.2}",
        1e3 * parts[0],
        1e3 * parts[1],
        1e3 * parts[2]
    );
    if !only_moving {
        println!(
            "moving spheres against the bare lattice: {:.2} x its time per step (resting spheres {:.2} x)",
            best[2] / best[0],
            best[1] / best[0]
        );
    }
}
