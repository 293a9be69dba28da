//! Lattice Boltzmann against analytic solutions: Poiseuille and Couette channels,
//! conservation, and the decaying Taylor-Green vortex.

use granflow_fluid::lbm::analytic::{
    Vortex, channel, poiseuille_error, steady, vortex, vortex_orders,
};
use granflow_fluid::lbm::lattice::{D2Q9, D3Q19};
use granflow_fluid::lbm::{Collision, Lbm, LbmBoundary, LbmSettings};
use std::f64::consts::PI;

const P: LbmBoundary = LbmBoundary::Periodic;
const WALL: LbmBoundary = LbmBoundary::Wall { velocity: [0.0; 3] };

#[test]
fn trt_magic_poiseuille_is_exact() {
    // Ginzburg, Verhaeghe & d'Humieres (2008), Commun. Comput. Phys. 3:427: with
    // Lambda = 3/16 halfway bounce-back holds the parabola exactly, for any tau.
    for tau in [0.6, 1.0, 2.5] {
        let e = poiseuille_error(16, tau, Collision::Trt { magic: 3.0 / 16.0 });
        assert!(e < 1e-10, "tau = {tau}: relative error {e:e}");
    }
}

#[test]
fn bgk_poiseuille_converges_second_order() {
    // BGK places the bounce-back wall off the halfway point by O(tau^2) / H: second order.
    // The regularised operator (Latt & Chopard 2006) relaxes the third-order moments fully,
    // as TRT with tau- = 1, Lambda = (tau - 1/2) / 2 would: its wall sits off halfway by an
    // amount set by Lambda, so its error too falls at second order.
    let tau = 1.5;
    for collision in [Collision::Bgk, Collision::Regularized] {
        let e1 = poiseuille_error(8, tau, collision);
        let e2 = poiseuille_error(16, tau, collision);
        let e3 = poiseuille_error(32, tau, collision);
        let o1 = (e1 / e2).log2();
        let o2 = (e2 / e3).log2();
        assert!(
            e1 > 1e-6,
            "{collision:?} at tau = 1.5 should carry a wall slip error: {e1:e}"
        );
        assert!(
            o1 > 1.9 && o2 > 1.9,
            "{collision:?}: orders {o1} {o2} (errors {e1:e} {e2:e} {e3:e})"
        );
    }
}

#[test]
fn trt_magic_poiseuille_is_exact_in_3d() {
    // the same exact parabola on D3Q19 and D3Q27: periodic in x and z, walls in y
    fn check<L: granflow_fluid::lbm::lattice::Lattice>() {
        let ny = 12;
        let tau = 0.8;
        let nu = (tau - 0.5) / 3.0;
        let h = ny as f64;
        let force = 8.0 * nu * 0.02 / (h * h);
        let s = LbmSettings {
            cells: [4, ny, 3],
            dim: 3,
            tau,
            collision: Collision::Trt { magic: 3.0 / 16.0 },
            force: [force, 0.0, 0.0],
            boundaries: [[P, P], [WALL, WALL], [P, P]],
        };
        let mut lbm = Lbm::<L, f64>::new(s).unwrap();
        let u = steady(&mut lbm, 1_000_000);
        let peak = 0.02;
        for k in 0..3 {
            for j in 0..ny {
                let y = j as f64 + 0.5;
                let exact = force / (2.0 * nu) * y * (h - y);
                let e = (u[4 * (j + ny * k)][0] - exact).abs() / peak;
                assert!(
                    e < 1e-10,
                    "{}: j = {j}, k = {k}: relative error {e:e}",
                    L::NAME
                );
            }
        }
    }
    check::<D3Q19>();
    check::<granflow_fluid::lbm::lattice::D3Q27>();
}

#[test]
fn moving_wall_couette_is_exact() {
    // Ladd's (1994) moving-wall term: the linear profile u = U y / H, exact for BGK, TRT and
    // the regularised operator (its stress is uniform, so the projection keeps it whole)
    for collision in [
        Collision::Bgk,
        Collision::Trt { magic: 0.25 },
        Collision::Regularized,
    ] {
        let ny = 10;
        let uw = 0.03;
        let s = LbmSettings {
            boundaries: [
                [P, P],
                [
                    WALL,
                    LbmBoundary::Wall {
                        velocity: [uw, 0.0, 0.0],
                    },
                ],
                [P, P],
            ],
            ..channel(ny, 0.9, collision, 0.0)
        };
        let mut lbm = Lbm::<D2Q9, f64>::new(s).unwrap();
        let u = steady(&mut lbm, 1_000_000);
        for j in 0..ny {
            let exact = uw * (j as f64 + 0.5) / ny as f64;
            let e = (u[4 * j][0] - exact).abs() / uw;
            assert!(e < 1e-11, "{collision:?}, j = {j}: relative error {e:e}");
            assert!(u[4 * j][1].abs() < 1e-12 * uw, "v = {:e}", u[4 * j][1]);
        }
    }
}

fn swirl(n: usize, amp: f64) -> impl Fn([usize; 3]) -> (f64, [f64; 3]) {
    move |c| {
        let k = 2.0 * PI / n as f64;
        let x = (c[0] as f64 + 0.5) * k;
        let y = (c[1] as f64 + 0.5) * k;
        let z = (c[2] as f64 + 0.5) * k;
        (
            1.0 + 0.01 * (x + 2.0 * y).sin(),
            [
                amp * x.sin() * y.cos() * (1.0 + z.cos()),
                -amp * x.cos() * y.sin(),
                amp * z.sin() * x.cos(),
            ],
        )
    }
}

#[test]
fn mass_is_conserved_to_round_off() {
    // closed box (resting walls) and periodic box, 2-D and 3-D, f64 and BGK/TRT. Bounce-back
    // and streaming move mass exactly; what is left is the round-off of the sums, a random walk
    // of about 1e-16 sqrt(steps x populations) ~ 3e-13 here: the bound is 1e-12 (a link that
    // lost or created mass would drift by 1e-4 or more)
    for boundaries in [
        [[WALL, WALL], [WALL, WALL], [WALL, WALL]],
        [[P, P], [P, P], [P, P]],
    ] {
        let s2 = LbmSettings {
            cells: [24, 20, 1],
            dim: 2,
            tau: 0.7,
            collision: Collision::Bgk,
            force: [0.0; 3],
            boundaries,
        };
        let mut lbm = Lbm::<D2Q9, f64>::new(s2).unwrap();
        lbm.set_equilibrium(&swirl(24, 0.05));
        let m0 = lbm.mass();
        for _ in 0..2000 {
            lbm.step();
        }
        let drift = (lbm.mass() - m0).abs() / m0;
        assert!(
            drift < 1e-12,
            "2-D {boundaries:?}: relative mass drift {drift:e}"
        );

        let s3 = LbmSettings {
            cells: [12, 10, 8],
            dim: 3,
            tau: 0.6,
            collision: Collision::Trt { magic: 0.25 },
            force: [0.0; 3],
            boundaries,
        };
        let mut lbm = Lbm::<D3Q19, f64>::new(s3).unwrap();
        lbm.set_equilibrium(&swirl(12, 0.05));
        let m0 = lbm.mass();
        for _ in 0..500 {
            lbm.step();
        }
        let drift = (lbm.mass() - m0).abs() / m0;
        assert!(
            drift < 1e-12,
            "3-D {boundaries:?}: relative mass drift {drift:e}"
        );
    }
}

#[test]
fn taylor_green_decay_rate_and_second_order_convergence_2d() {
    // Taylor & Green (1937): decay rate 2 nu k^2 within 0.5 % on 32^2; velocity error
    // converging at second order under diffusive scaling (tau fixed, u0 = 0.64 / n: lattice
    // Mach 0.07 on 16^2 down to 0.017 on 64^2). The start state carries the vortex's pressure
    // p = rho u0^2 / 4 (cos 2kx + cos 2ky), so no sound wave spoils the order.
    for collision in [
        Collision::Bgk,
        Collision::Trt { magic: 0.25 },
        Collision::Regularized,
    ] {
        let (r, _) = vortex(Vortex::TaylorGreen, 32, 0.8, 0.02, collision);
        assert!((r - 1.0).abs() < 0.005, "{collision:?}: rate / exact = {r}");
        let (errors, orders) =
            vortex_orders(Vortex::TaylorGreen, &[16, 32, 64], 0.8, 0.64, collision);
        for order in orders {
            assert!(
                order >= 1.9,
                "{collision:?}: order {order} (errors {errors:?})"
            );
        }
    }
}

#[test]
fn beltrami_decay_rate_and_second_order_convergence_3d() {
    // the ABC flow, an exact 3-D solution: decay rate nu k^2 within 0.5 % on 24^3; second
    // order under diffusive scaling on 12^3, 24^3, 48^3
    for collision in [Collision::Bgk, Collision::Regularized] {
        let (r, _) = vortex(Vortex::Abc, 24, 0.8, 0.02, collision);
        assert!((r - 1.0).abs() < 0.005, "{collision:?}: rate / exact = {r}");
    }
    for collision in [Collision::Trt { magic: 3.0 / 16.0 }, Collision::Regularized] {
        let (errors, orders) = vortex_orders(Vortex::Abc, &[12, 24, 48], 0.8, 0.24, collision);
        for order in orders {
            assert!(
                order >= 1.9,
                "{collision:?}: order {order} (errors {errors:?})"
            );
        }
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // 40^3 cells run in parallel over rows; every cell's update is independent of the
    // partition, so 1 and 2 threads give the same bits (f64 and f32, with a body force)
    fn run<T: granflow_fluid::lbm::lattice::Real>(threads: usize) -> Vec<[f64; 3]> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let s = LbmSettings {
                cells: [40, 40, 40],
                dim: 3,
                tau: 0.7,
                collision: Collision::Trt { magic: 0.25 },
                force: [1e-6, 0.0, 0.0],
                boundaries: [[P, P], [WALL, WALL], [P, P]],
            };
            let mut lbm = Lbm::<D3Q19, T>::new(s).unwrap();
            lbm.set_equilibrium(&|c| (1.0, [0.01 * (c[2] as f64 * 0.3).sin(), 0.0, 0.002]));
            for _ in 0..20 {
                lbm.step();
            }
            lbm.fields().1
        })
    }
    let bits = |u: Vec<[f64; 3]>| -> Vec<u64> { u.iter().flatten().map(|x| x.to_bits()).collect() };
    assert_eq!(bits(run::<f64>(1)), bits(run::<f64>(2)));
    assert_eq!(bits(run::<f32>(1)), bits(run::<f32>(2)));
}

#[test]
fn mass_is_conserved_around_obstacles_and_their_periodic_images() {
    // a sphere cut by the periodic faces and a slab on the wall: bounce-back on every
    // obstacle link moves mass exactly (round-off bound as above)
    let s = LbmSettings {
        cells: [16, 14, 12],
        dim: 3,
        tau: 0.7,
        collision: Collision::Trt { magic: 3.0 / 16.0 },
        force: [1e-5, 0.0, 2e-6],
        boundaries: [[P, P], [WALL, WALL], [P, P]],
    };
    let mut lbm = Lbm::<D3Q19, f64>::new(s).unwrap();
    lbm.set_obstacles(&|c| {
        let d2 =
            (c[0] as f64 - 1.0).powi(2) + (c[1] as f64 - 7.0).powi(2) + (c[2] as f64 - 0.5).powi(2);
        d2 < 16.0 || c[1] >= 12
    });
    lbm.set_equilibrium(&swirl(16, 0.03));
    let m0 = lbm.mass();
    for _ in 0..600 {
        lbm.step();
    }
    let drift = (lbm.mass() - m0).abs() / m0;
    assert!(drift < 1e-12, "relative mass drift {drift:e}");
    assert!(lbm.first_unphysical(0.4).is_none());
}

/// The doubly periodic shear layer of Minion & Brown (1997), J. Comput. Phys. 138:734
/// (thickness parameter 80, perturbation 0.05), on 64^2 cells at U = 0.05 and
/// nu = 3.2e-5 (Re = U n / nu = 1e5, tau = 0.5001): far below what the grid resolves.
/// Returns the kinetic energy after each of `chunks` blocks of 200 steps relative to the
/// start (NaN once the run has blown up).
fn shear_layer(collision: Collision, chunks: usize) -> Vec<f64> {
    let n = 64;
    let u0 = 0.05;
    let s = LbmSettings {
        cells: [n, n, 1],
        dim: 2,
        tau: 0.5 + 3.0 * u0 * n as f64 / 1e5,
        collision,
        force: [0.0; 3],
        boundaries: [[P, P]; 3],
    };
    let mut lbm = Lbm::<D2Q9, f64>::new(s).unwrap();
    lbm.set_equilibrium(&|c| {
        let x = (c[0] as f64 + 0.5) / n as f64;
        let y = (c[1] as f64 + 0.5) / n as f64;
        let ux = if y <= 0.5 {
            u0 * (80.0 * (y - 0.25)).tanh()
        } else {
            u0 * (80.0 * (0.75 - y)).tanh()
        };
        let uy = 0.05 * u0 * (2.0 * PI * (x + 0.25)).sin();
        (1.0, [ux, uy, 0.0])
    });
    let energy = |lbm: &Lbm<D2Q9, f64>| {
        let (_, u) = lbm.fields();
        u.iter().map(|v| v[0] * v[0] + v[1] * v[1]).sum::<f64>()
    };
    let e0 = energy(&lbm);
    (0..chunks)
        .map(|_| {
            for _ in 0..200 {
                lbm.step();
            }
            energy(&lbm) / e0
        })
        .collect()
}

#[test]
fn regularized_collision_survives_an_unresolved_shear_layer() {
    // Latt & Chopard (2006), Math. Comput. Simul. 72:165: projecting the non-equilibrium on
    // its stress removes the kinetic modes that grow when tau is near 1/2. At Re = 1e5 on
    // 64^2 BGK and TRT (Lambda = 1/4, the most stable) blow up within 1,200 steps (measured:
    // energy x 6e3 and x 2e5 by then); the regularised run stays finite and, with almost no
    // viscosity, loses only the little energy the roll-up dissipates (measured 0.973 of the
    // start after 4,000 steps, two turnover times n / U): between 90 % and 100 %.
    for unstable in [Collision::Bgk, Collision::Trt { magic: 0.25 }] {
        let e = shear_layer(unstable, 10);
        assert!(
            e.iter().any(|e| !e.is_finite() || *e > 2.0),
            "{unstable:?} was expected to go unstable here: {e:?}"
        );
    }
    let reg = shear_layer(Collision::Regularized, 20);
    for (i, e) in reg.iter().enumerate() {
        assert!(
            e.is_finite() && *e > 0.9 && *e <= 1.0 + 1e-9,
            "regularised, step {}: energy ratio {e} ({reg:?})",
            200 * (i + 1)
        );
    }
}

#[test]
fn scaling_the_populations_restores_mass_and_keeps_the_velocity() {
    // Lbm::scale_populations multiplies every fluid population by the same factor: the
    // density scales by it exactly (to round-off) and u = sum c f / sum f not at all
    let s = LbmSettings {
        cells: [12, 10, 8],
        dim: 3,
        tau: 0.6,
        collision: Collision::Trt { magic: 0.1875 },
        force: [0.0; 3],
        boundaries: [[P, P], [WALL, WALL], [P, P]],
    };
    let mut lbm = Lbm::<D3Q19, f64>::new(s).unwrap();
    lbm.set_obstacles(&|c| c[0] == 5 && c[2] < 4);
    lbm.set_equilibrium(&swirl(12, 0.05));
    for _ in 0..20 {
        lbm.step();
    }
    let m0 = lbm.mass();
    let (_, u0) = lbm.fields();
    lbm.scale_populations(1.03);
    let (_, u1) = lbm.fields();
    assert!(
        (lbm.mass() / m0 - 1.03).abs() < 1e-14,
        "{}",
        lbm.mass() / m0
    );
    for (a, b) in u0.iter().zip(&u1) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-16, "{a:?} {b:?}");
        }
    }
}

#[test]
fn every_instruction_set_gives_the_portable_kernels_bits() {
    // the AVX2 sweep (4 f64 or 8 f32 lanes) keeps the portable kernel's operations and their
    // order (no fused multiply-add), so a flow with walls, an obstacle, a body force and
    // cells in short runs between them must come out bit for bit the same: TRT, BGK and
    // the regularised operator, f64 and f32; with the streaming stores of large lattices too
    // (AVX2 chunks of a cache line, two vectors). (AVX-512 fuses multiply-adds: not compared.)
    use granflow_fluid::lbm::kernel::Isa;
    if !Isa::Avx2.available() {
        eprintln!("no AVX2 on this CPU: nothing to compare");
        return;
    }
    fn run<T: granflow_fluid::lbm::lattice::Real>(
        collision: Collision,
        isa: Isa,
        stream: bool,
    ) -> Vec<u64> {
        // streaming stores are for the two-lattice step; the in-place step has none
        let s = LbmSettings {
            cells: [27, 13, 11],
            dim: 3,
            tau: 0.62,
            collision,
            force: [2e-6, -1e-6, 0.0],
            boundaries: [[P, P], [WALL, WALL], [P, P]],
        };
        let mut lbm = Lbm::<D3Q19, T>::new(s).unwrap();
        lbm.set_isa(isa).unwrap();
        lbm.set_stream_stores(stream);
        lbm.set_in_place(!stream);
        lbm.set_obstacles(&|c| (c[0] as i64 - 9).pow(2) + (c[1] as i64 - 6).pow(2) < 10);
        lbm.set_equilibrium(&swirl(27, 0.04));
        for _ in 0..30 {
            lbm.step();
        }
        let (rho, u) = lbm.fields();
        rho.iter()
            .chain(u.iter().flatten())
            .map(|x| x.to_bits())
            .collect()
    }
    for collision in [
        Collision::Trt { magic: 0.25 },
        Collision::Bgk,
        Collision::Regularized,
    ] {
        let (portable64, portable32) = (
            run::<f64>(collision, Isa::Baseline, false),
            run::<f32>(collision, Isa::Baseline, false),
        );
        for stream in [false, true] {
            assert!(
                portable64 == run::<f64>(collision, Isa::Avx2, stream),
                "f64 {collision:?}, streaming stores {stream}"
            );
            assert!(
                portable32 == run::<f32>(collision, Isa::Avx2, stream),
                "f32 {collision:?}, streaming stores {stream}"
            );
        }
    }
}

#[test]
fn in_place_steps_give_the_two_lattice_bits() {
    // The in-place (AA) steps read the same values per cell and do the same arithmetic as
    // the two-lattice pull (kernel::Access), with the boundary values moved back after each
    // streamed step (boundary::unfill). So a flow with periodic faces, a resting and a
    // moving wall, obstacles cut by the periodic faces and a body force must come out bit
    // for bit the same after odd and even step counts (the two states of the AA pattern),
    // in every diagnostic: fields, totals, the momentum exchange of the obstacle links;
    // and a checkpoint taken between the two in-place steps must continue the same bits.
    // Also with the obstacles' links interpolated (Bouzidi et al. 2001: walls nearer and
    // farther than half way, second populations behind the fluid cell, in periodic ghosts
    // among them, or opposite it).
    use granflow_fluid::lbm::LatticeFluid;
    use granflow_fluid::lbm::lattice::{D3Q27, Lattice, Real};
    struct Out {
        fields: Vec<u64>,
        totals: Vec<u64>,
        exchange: Vec<u64>,
    }
    fn lattice<L: Lattice, T: Real>(
        collision: Collision,
        in_place: bool,
        interpolated: bool,
    ) -> Lbm<L, T> {
        let lid = LbmBoundary::Wall {
            velocity: [0.03, 0.0, 0.0],
        };
        let (cells, z) = if L::D == 3 {
            ([34, 33, 31], [P, P])
        } else {
            ([70, 41, 1], [P, P])
        };
        let s = LbmSettings {
            cells,
            dim: L::D,
            tau: 0.6,
            collision,
            force: [2e-6, 0.0, if L::D == 3 { -1e-6 } else { 0.0 }],
            boundaries: [[P, P], [WALL, lid], z],
        };
        let mut lbm = Lbm::<L, T>::new(s).unwrap();
        lbm.set_in_place(in_place);
        lbm.set_obstacles(&|c| {
            let d2 = (c[0] as f64 - 1.0).powi(2)
                + (c[1] as f64 - 12.0).powi(2)
                + if L::D == 3 {
                    (c[2] as f64 - 29.5).powi(2)
                } else {
                    0.0
                };
            d2 < 25.0 || (c[0] > 20 && c[0] < 24 && c[1] < 5)
        });
        if interpolated {
            lbm.set_obstacle_wall_distance(&|x, q| {
                0.05 + 0.1 * ((x[0] + 2 * x[1] + 3 * x[2] + q) % 10) as f64
            });
        }
        lbm.set_equilibrium(&swirl(cells[0], 0.03));
        lbm
    }
    fn out<L: Lattice, T: Real>(lbm: &Lbm<L, T>) -> Out {
        let (rho, u) = lbm.fields();
        let (m, j) = lbm.totals();
        let mut exchange = Vec::new();
        lbm.obstacle_exchange(&mut |x, q, m| {
            exchange.extend(x.iter().map(|&i| i as u64));
            exchange.push(q as u64);
            exchange.push(m.to_bits());
        });
        Out {
            fields: rho
                .iter()
                .chain(u.iter().flatten())
                .map(|x| x.to_bits())
                .collect(),
            totals: std::iter::once(m).chain(j).map(|x| x.to_bits()).collect(),
            exchange,
        }
    }
    fn check<L: Lattice, T: Real>(collision: Collision, threads: usize, interpolated: bool) {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut aa = lattice::<L, T>(collision, true, interpolated);
            let mut two = lattice::<L, T>(collision, false, interpolated);
            assert_eq!((aa.pattern(), two.pattern()), ("aa", "two-lattice"));
            let mut checkpoint = None;
            for n in 1..=11 {
                aa.step();
                two.step();
                let (a, b) = (out(&aa), out(&two));
                let what = format!(
                    "{} {} {collision:?}, interpolated {interpolated}, step {n}",
                    L::NAME,
                    T::NAME
                );
                assert!(a.fields == b.fields, "fields: {what}");
                assert!(a.totals == b.totals, "totals: {what}");
                assert!(
                    !a.exchange.is_empty() && a.exchange == b.exchange,
                    "exchange: {what}"
                );
                if n == 5 {
                    checkpoint = Some(LatticeFluid::populations(&aa));
                }
            }
            // a restart from step 5 (state S) continues both ways with the same bits
            for in_place in [true, false] {
                let mut again = lattice::<L, T>(collision, in_place, interpolated);
                LatticeFluid::restore(&mut again, checkpoint.as_ref().unwrap()).unwrap();
                for _ in 5..11 {
                    again.step();
                }
                assert!(
                    out(&again).fields == out(&aa).fields,
                    "restart, in place {in_place}"
                );
            }
        });
    }
    for interpolated in [false, true] {
        for threads in [1, 2] {
            check::<D3Q19, f64>(Collision::Trt { magic: 0.25 }, threads, interpolated);
            check::<D3Q19, f32>(Collision::Regularized, threads, interpolated);
        }
        check::<D2Q9, f32>(Collision::Bgk, 1, interpolated);
        check::<D3Q27, f64>(Collision::Trt { magic: 3.0 / 16.0 }, 1, interpolated);
    }
}

#[test]
fn interpolated_links_set_mid_run_keep_the_two_lattice_bits() {
    // Bouzidi's interpolated bounce-back set on a lattice mid-run, from either state of
    // the AA pattern, goes on in place with the bits of two lattices
    let s = LbmSettings {
        cells: [24, 18, 16],
        dim: 3,
        tau: 0.65,
        collision: Collision::Trt { magic: 0.25 },
        force: [1e-5, 0.0, 0.0],
        boundaries: [[P, P], [WALL, WALL], [P, P]],
    };
    let run = |in_place: bool, switch_at: usize| {
        let mut lbm = Lbm::<D3Q19, f64>::new(s.clone()).unwrap();
        lbm.set_in_place(in_place);
        lbm.set_obstacles(&|c| (c[0] as i64 - 12).pow(2) + (c[1] as i64 - 9).pow(2) < 12);
        lbm.set_equilibrium(&swirl(24, 0.03));
        for n in 0..12 {
            if n == switch_at {
                lbm.set_obstacle_wall_distance(&|x, q| 0.3 + 0.05 * ((x[2] + q) % 9) as f64);
                let pattern = if in_place { "aa" } else { "two-lattice" };
                assert_eq!(lbm.pattern(), pattern);
            }
            lbm.step();
        }
        let (rho, u) = lbm.fields();
        rho.iter()
            .chain(u.iter().flatten())
            .map(|x| x.to_bits())
            .collect::<Vec<u64>>()
    };
    let reference = run(false, 4);
    assert!(run(true, 4) == reference, "switched in state C");
    assert!(run(true, 5) != reference, "a later switch is another run");
    assert!(run(true, 5) == run(false, 5), "switched in state S");
}
