//! Kernel throughput of the lattice Boltzmann step on a periodic box, in million lattice
//! updates per second: `cargo run --release -p granflow-fluid --example lbm_mlups -- d3q19 f64 128 20 trt` (or bgk, regularized).
//! `SPLIT=1` also prints the seconds of the even and the odd timed steps (the two in-place
//! steps of the AA pattern); `GRANFLOW_LBM_PATTERN=two-lattice` turns the AA pattern off.

use granflow_fluid::lbm::{Collision, LbmBoundary, LbmSettings, new_lattice_fluid};
use std::time::Instant;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let lattice = a.get(1).map(String::as_str).unwrap_or("d3q19");
    let precision = a.get(2).map(String::as_str).unwrap_or("f64");
    let n: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(128);
    let steps: usize = a.get(4).and_then(|s| s.parse().ok()).unwrap_or(20);
    let collision = match a.get(5).map(String::as_str) {
        Some("trt") => Collision::Trt { magic: 0.25 },
        Some("regularized") => Collision::Regularized,
        _ => Collision::Bgk,
    };
    let dim = if lattice == "d2q9" { 2 } else { 3 };
    let cells = if dim == 2 { [n, n, 1] } else { [n, n, n] };
    let s = LbmSettings {
        cells,
        dim,
        tau: 1.0 / 1.8,
        collision,
        force: [0.0; 3],
        boundaries: [[LbmBoundary::Periodic; 2]; 3],
    };
    let mut lbm = new_lattice_fluid(lattice, precision, s).unwrap();
    lbm.set_equilibrium(&|c| (1.0, [0.01 * (c[1] as f64 * 0.1).sin(), 0.0, 0.0]));
    for _ in 0..2 {
        lbm.step();
    }
    let t = Instant::now();
    let mut split = [0.0f64; 2];
    for n in 0..steps {
        let t1 = Instant::now();
        lbm.step();
        split[n % 2] += t1.elapsed().as_secs_f64();
    }
    let s = t.elapsed().as_secs_f64();
    if std::env::var("SPLIT").is_ok() {
        eprintln!(
            "seconds in steps 0, 2, ..: {:.4}; in steps 1, 3, ..: {:.4}",
            split[0], split[1]
        );
    }
    let cells: usize = cells.iter().product();
    println!(
        "{lattice} {precision} {n} {:?} isa={} pattern={} threads={}: {:.1} MLUPS",
        collision,
        lbm.isa(),
        lbm.pattern(),
        rayon::current_num_threads(),
        (cells * steps) as f64 / s / 1e6
    );
}
