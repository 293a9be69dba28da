//! Collisions per second of the hard-sphere engine: elastic spheres in a periodic box.
//! `cargo run --release -p granflow-solid --example hs_rate -- N PHI COLLISIONS_PER_PARTICLE`
use granflow_core::{Domain, Vec3};
use granflow_solid::hard::packing::{lubachevsky_stillinger, maxwell_velocities};
use granflow_solid::hard::{Body, Collapse, CollisionLaw, HardSphereSettings, HardSpheres};
use rand::SeedableRng;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).map_or(10_000, |s| s.parse().unwrap());
    let phi: f64 = args.get(2).map_or(0.1, |s| s.parse().unwrap());
    let c: f64 = args.get(3).map_or(300.0, |s| s.parse().unwrap());
    let a = 0.5;
    let side = (n as f64 * 4.0 / 3.0 * std::f64::consts::PI * a * a * a / phi).cbrt();
    let settings = HardSphereSettings {
        domain: Domain::new(Vec3::ZERO, Vec3::splat(side), [true; 3]),
        gravity: Vec3::ZERO,
        law: CollisionLaw::ELASTIC,
        wall_law: CollisionLaw::ELASTIC,
        collapse: Collapse::None,
        cell_spacing_factor: std::env::var("CELL").map_or(0.0, |s| s.parse().unwrap()),
    };
    let t0 = Instant::now();
    let (x, rep) =
        lubachevsky_stillinger(&settings, &[], &vec![a; n], &vec![1.0; n], 0.1, 1.0, 1).unwrap();
    eprintln!("packing {:.2} s {:?}", t0.elapsed().as_secs_f64(), rep);
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(2);
    let v = maxwell_velocities(&vec![1.0; n], 1.0, &mut rng);
    let bodies = (0..n)
        .map(|i| Body {
            x: x[i],
            v: v[i],
            t: 0.0,
            a,
        })
        .collect();
    let mut hs = HardSpheres::new(
        settings,
        vec![],
        bodies,
        vec![1.0; n],
        (1..=n as u64).collect(),
        vec![0; n],
    )
    .unwrap();
    hs.initialize(1.0).unwrap();
    hs.run(f64::INFINITY, 5 * n as u64).unwrap();
    hs.reset_window();
    let s0 = hs.stats;
    let t0 = Instant::now();
    hs.run(f64::INFINITY, s0.collisions + (c * n as f64) as u64)
        .unwrap();
    let dt = t0.elapsed().as_secs_f64();
    let s = hs.stats;
    let coll = (s.collisions - s0.collisions) as f64;
    println!(
        "N {n} phi {phi}: {:.0} coll/s, events/coll {:.3} (cells {:.3}, recalcs {:.3}, full {:.3}), Z {:.4}, mft {:.4}, {:.0} B/particle, cells {:?}",
        coll / dt,
        (s.events() - s0.events()) as f64 / coll,
        (s.cell_crossings - s0.cell_crossings) as f64 / coll,
        (s.recalculations - s0.recalculations) as f64 / coll,
        (s.full_recalculations - s0.full_recalculations) as f64 / coll,
        hs.compressibility(),
        1.0 / hs.collision_frequency(),
        hs.bytes_per_particle(),
        hs.cells.n
    );
}
