//! Runs of the lattice against analytic solutions, shared by the tests and by
//! `granflow validate`: plane Poiseuille flow between bounce-back walls, and two exact
//! decaying vortices (Taylor & Green 1937 in 2-D; the Arnold-Beltrami-Childress flow,
//! a Beltrami field and so an exact Navier-Stokes solution, in 3-D).

use super::lattice::{D2Q9, D3Q19, Lattice, Real};
use super::{Collision, Lbm, LbmBoundary, LbmSettings};
use std::f64::consts::PI;

const P: LbmBoundary = LbmBoundary::Periodic;
const WALL: LbmBoundary = LbmBoundary::Wall { velocity: [0.0; 3] };

/// A 2-D channel of `ny` cells between resting walls, 4 cells long and periodic in x.
pub fn channel(ny: usize, tau: f64, collision: Collision, force: f64) -> LbmSettings {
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
pub fn steady<L: Lattice, T: Real>(lbm: &mut Lbm<L, T>, max_steps: usize) -> Vec<[f64; 3]> {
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
pub fn poiseuille_error(ny: usize, tau: f64, collision: Collision) -> f64 {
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

/// An exact decaying flow on a periodic n^d box: velocity and density (from the pressure)
/// at time t for lattice viscosity nu and amplitude u0.
#[derive(Clone, Copy)]
pub enum Vortex {
    /// Taylor & Green (1937): u = u0 (sin kx cos ky, -cos kx sin ky) e^(-2 nu k^2 t),
    /// p = rho u0^2 / 4 (cos 2kx + cos 2ky) e^(-4 nu k^2 t)
    TaylorGreen,
    /// the Arnold-Beltrami-Childress flow with A = B = C = u0, a Beltrami field (curl u = k u)
    /// and so an exact 3-D Navier-Stokes solution: u e^(-nu k^2 t), p = -rho |u|^2 / 2
    Abc,
}

impl Vortex {
    pub fn velocity(self, n: usize, u0: f64, decay: f64, c: [usize; 3]) -> [f64; 3] {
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
    pub fn rate(self) -> f64 {
        match self {
            Vortex::TaylorGreen => 2.0,
            Vortex::Abc => 1.0,
        }
    }
    pub fn dim(self) -> usize {
        match self {
            Vortex::TaylorGreen => 2,
            Vortex::Abc => 3,
        }
    }
}

/// Runs the vortex on n^d cells at relaxation time `tau` for `decay_time` e-folds of the
/// velocity; returns (measured velocity decay rate / exact, relative L2 velocity error at the end).
pub fn vortex(v: Vortex, n: usize, tau: f64, u0: f64, collision: Collision) -> (f64, f64) {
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
pub fn run_decay<L: Lattice>(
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

/// The velocity error of `v` on each of the box sizes `ns` under diffusive scaling (tau
/// fixed, amplitude `amp_n / n`), and the measured orders log2(e_k / e_k+1) between them.
pub fn vortex_orders(
    v: Vortex,
    ns: &[usize],
    tau: f64,
    amp_n: f64,
    collision: Collision,
) -> (Vec<f64>, Vec<f64>) {
    let errors: Vec<f64> = ns
        .iter()
        .map(|&n| vortex(v, n, tau, amp_n / n as f64, collision).1)
        .collect();
    let orders = errors.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    (errors, orders)
}
