//! Lattice Boltzmann against analytic solutions: Poiseuille and Couette channels,
//! conservation, and the decaying Taylor-Green vortex.

use granflow_fluid::lbm::lattice::{D2Q9, D3Q19, Lattice, Real};
use granflow_fluid::lbm::{Collision, Lbm, LbmBoundary, LbmSettings};
use std::f64::consts::PI;

const P: LbmBoundary = LbmBoundary::Periodic;
const WALL: LbmBoundary = LbmBoundary::Wall { velocity: [0.0; 3] };

fn channel(ny: usize, tau: f64, collision: Collision, force: f64) -> LbmSettings {
    LbmSettings {
        cells: [4, ny, 1],
        dim: 2,
        tau,
        collision,
        force: [force, 0.0, 0.0],
        boundaries: [[P, P], [WALL, WALL], [P, P]],
    }
}

/// Runs to steady state (velocity change per step below 1e-15 of the peak).
fn steady<L: Lattice, T: Real>(lbm: &mut Lbm<L, T>, max_steps: usize) -> Vec<[f64; 3]> {
    let mut last = lbm.fields().1;
    for _ in 0..max_steps / 100 {
        for _ in 0..100 {
            lbm.step();
        }
        let u = lbm.fields().1;
        let peak = u.iter().map(|v| v[0].abs()).fold(0.0, f64::max);
        let change = u
            .iter()
            .zip(&last)
            .map(|(a, b)| (a[0] - b[0]).abs())
            .fold(0.0, f64::max);
        last = u;
        if change < 1e-14 * peak {
            break;
        }
    }
    last
}

/// Largest deviation of the x=0 column from the parabola u = F / (2 nu) y (H - y), walls at
/// y = 0 and H (halfway between the wall ghost and the first node), relative to the peak.
fn poiseuille_error(ny: usize, tau: f64, collision: Collision) -> f64 {
    // a peak velocity of 0.02 (lattice Mach 0.035)
    let h = ny as f64;
    let nu = (tau - 0.5) / 3.0;
    let force = 8.0 * nu * 0.02 / (h * h);
    let s = channel(ny, tau, collision, force);
    let mut lbm = Lbm::<D2Q9, f64>::new(s).unwrap();
    let u = steady(&mut lbm, 2_000_000);
    let peak = force / (2.0 * nu) * (h / 2.0) * (h / 2.0);
    (0..ny)
        .map(|j| {
            let y = j as f64 + 0.5;
            let exact = force / (2.0 * nu) * y * (h - y);
            (u[4 * j][0] - exact).abs() / peak
        })
        .fold(0.0, f64::max)
}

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
    // BGK places the bounce-back wall off the halfway point by O(tau^2) / H: second order
    let tau = 1.5;
    let e1 = poiseuille_error(8, tau, Collision::Bgk);
    let e2 = poiseuille_error(16, tau, Collision::Bgk);
    let e3 = poiseuille_error(32, tau, Collision::Bgk);
    let o1 = (e1 / e2).log2();
    let o2 = (e2 / e3).log2();
    assert!(
        e1 > 1e-6,
        "BGK at tau = 1.5 should carry a wall slip error: {e1:e}"
    );
    assert!(
        o1 > 1.9 && o2 > 1.9,
        "orders {o1} {o2} (errors {e1:e} {e2:e} {e3:e})"
    );
}

#[test]
fn trt_magic_poiseuille_is_exact_in_3d() {
    // the same exact parabola on D3Q19: periodic in x and z, walls in y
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
    let mut lbm = Lbm::<D3Q19, f64>::new(s).unwrap();
    let u = steady(&mut lbm, 1_000_000);
    let peak = 0.02;
    for k in 0..3 {
        for j in 0..ny {
            let y = j as f64 + 0.5;
            let exact = force / (2.0 * nu) * y * (h - y);
            let e = (u[4 * (j + ny * k)][0] - exact).abs() / peak;
            assert!(e < 1e-10, "j = {j}, k = {k}: relative error {e:e}");
        }
    }
}

#[test]
fn moving_wall_couette_is_exact() {
    // Ladd's (1994) moving-wall term: the linear profile u = U y / H, exact for BGK and TRT
    for collision in [Collision::Bgk, Collision::Trt { magic: 0.25 }] {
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

/// An exact decaying flow on a periodic n^d box: velocity and density (from the pressure)
/// at time t for lattice viscosity nu and amplitude u0.
#[derive(Clone, Copy)]
enum Vortex {
    /// Taylor & Green (1937): u = u0 (sin kx cos ky, -cos kx sin ky) e^(-2 nu k^2 t),
    /// p = rho u0^2 / 4 (cos 2kx + cos 2ky) e^(-4 nu k^2 t)
    TaylorGreen,
    /// the Arnold-Beltrami-Childress flow with A = B = C = u0, a Beltrami field (curl u = k u)
    /// and so an exact 3-D Navier-Stokes solution: u e^(-nu k^2 t), p = -rho |u|^2 / 2
    Abc,
}

impl Vortex {
    fn velocity(self, n: usize, u0: f64, decay: f64, c: [usize; 3]) -> [f64; 3] {
        let k = 2.0 * PI / n as f64;
        let [x, y, z] = c.map(|i| (i as f64 + 0.5) * k);
        let a = u0 * decay;
        match self {
            Vortex::TaylorGreen => [a * x.sin() * y.cos(), -a * x.cos() * y.sin(), 0.0],
            Vortex::Abc => [
                a * (z.sin() + y.cos()),
                a * (x.sin() + z.cos()),
                a * (y.sin() + x.cos()),
            ],
        }
    }
    /// the velocity decay rate over nu k^2
    fn rate(self) -> f64 {
        match self {
            Vortex::TaylorGreen => 2.0,
            Vortex::Abc => 1.0,
        }
    }
    fn dim(self) -> usize {
        match self {
            Vortex::TaylorGreen => 2,
            Vortex::Abc => 3,
        }
    }
}

/// Runs the vortex on n^d cells at relaxation time `tau` for `decay_time` e-folds of the
/// velocity; returns (measured velocity decay rate / exact, relative L2 velocity error at the end).
fn vortex(v: Vortex, n: usize, tau: f64, u0: f64, collision: Collision) -> (f64, f64) {
    let dim = v.dim();
    let s = LbmSettings {
        cells: [n, n, if dim == 3 { n } else { 1 }],
        dim,
        tau,
        collision,
        force: [0.0; 3],
        boundaries: [[P, P]; 3],
    };
    let nu = s.viscosity();
    let k = 2.0 * PI / n as f64;
    let rate = v.rate() * nu * k * k;
    let init = |c: [usize; 3]| {
        let u = v.velocity(n, u0, 1.0, c);
        let p = match v {
            Vortex::TaylorGreen => {
                let [x, y] = [c[0], c[1]].map(|i| (i as f64 + 0.5) * k);
                u0 * u0 / 4.0 * ((2.0 * x).cos() + (2.0 * y).cos())
            }
            Vortex::Abc => -0.5 * u.iter().map(|x| x * x).sum::<f64>(),
        };
        (1.0 + 3.0 * p, u)
    };
    let energy = |u: &[[f64; 3]]| {
        u.iter()
            .map(|v| v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            .sum::<f64>()
    };
    let (out, steps) = match dim {
        2 => {
            let mut lbm = Lbm::<D2Q9, f64>::new(s).unwrap();
            lbm.set_equilibrium(&init);
            run_decay(&mut lbm, rate, energy)
        }
        _ => {
            let mut lbm = Lbm::<D3Q19, f64>::new(s).unwrap();
            lbm.set_equilibrium(&init);
            run_decay(&mut lbm, rate, energy)
        }
    };
    let (measured, u) = out;
    let decay = (-rate * steps as f64).exp();
    let (mut err, mut norm) = (0.0, 0.0);
    let mut idx = 0;
    for kk in 0..(if dim == 3 { n } else { 1 }) {
        for j in 0..n {
            for i in 0..n {
                let e = v.velocity(n, u0, decay, [i, j, kk]);
                for a in 0..3 {
                    err += (u[idx][a] - e[a]).powi(2);
                    norm += e[a] * e[a];
                }
                idx += 1;
            }
        }
    }
    (measured / rate, (err / norm).sqrt())
}

/// Steps one e-fold of the velocity; the decay rate comes from the kinetic energy between
/// the first tenth and the end (after the initial non-equilibrium layer).
fn run_decay<L: Lattice>(
    lbm: &mut Lbm<L, f64>,
    rate: f64,
    energy: impl Fn(&[[f64; 3]]) -> f64,
) -> ((f64, Vec<[f64; 3]>), usize) {
    let steps = (1.0 / rate).round() as usize;
    let first = steps / 10;
    for _ in 0..first {
        lbm.step();
    }
    let e1 = energy(&lbm.fields().1);
    for _ in first..steps {
        lbm.step();
    }
    let u = lbm.fields().1;
    let e2 = energy(&u);
    let measured = (e1 / e2).ln() / (2.0 * (steps - first) as f64);
    ((measured, u), steps)
}

#[test]
fn taylor_green_decay_rate_and_second_order_convergence_2d() {
    // Taylor & Green (1937): decay rate 2 nu k^2 within 0.5 % on 32^2; velocity error
    // converging at second order under diffusive scaling (tau fixed, u0 ~ 1/n). The start
    // state is the equilibrium without its non-equilibrium part, which launches sound waves
    // of relative size ~ Ma (Mei et al. 2006, Comput. Fluids 35:855); at Ma ~ 0.04 their phase
    // at the end time scatters the error, so the order is measured at Ma <= 0.007.
    for collision in [Collision::Bgk, Collision::Trt { magic: 0.25 }] {
        let (r, _) = vortex(Vortex::TaylorGreen, 32, 0.8, 0.02, collision);
        assert!((r - 1.0).abs() < 0.005, "{collision:?}: rate / exact = {r}");
        let errors: Vec<f64> = [16, 32, 64]
            .iter()
            .map(|&n| vortex(Vortex::TaylorGreen, n, 0.8, 0.064 / n as f64, collision).1)
            .collect();
        for w in errors.windows(2) {
            let order = (w[0] / w[1]).log2();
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
    let (r, _) = vortex(Vortex::Abc, 24, 0.8, 0.02, Collision::Bgk);
    assert!((r - 1.0).abs() < 0.005, "rate / exact = {r}");
    let errors: Vec<f64> = [12, 24, 48]
        .iter()
        .map(|&n| {
            vortex(
                Vortex::Abc,
                n,
                0.8,
                0.24 / n as f64,
                Collision::Trt { magic: 3.0 / 16.0 },
            )
            .1
        })
        .collect();
    for w in errors.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!(order >= 1.9, "order {order} (errors {errors:?})");
    }
}
