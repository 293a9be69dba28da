use super::packing::{lubachevsky_stillinger, maxwell_velocities, random_start};
use super::*;
use crate::walls::WallMotion;
use granflow_core::Domain;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

fn settings(lo: [f64; 3], hi: [f64; 3], periodic: [bool; 3], gravity: Vec3) -> HardSphereSettings {
    HardSphereSettings {
        domain: Domain::new(Vec3::from(lo), Vec3::from(hi), periodic),
        gravity,
        law: CollisionLaw::ELASTIC,
        wall_law: CollisionLaw::ELASTIC,
        collapse: Collapse::None,
        cell_spacing_factor: 0.0,
    }
}

fn system(settings: HardSphereSettings, walls: Vec<PlaneWall>, bodies: Vec<Body>) -> HardSpheres {
    let n = bodies.len();
    let d = 2.0 * bodies.iter().map(|b| b.a).fold(0.0, f64::max);
    let mut hs = HardSpheres::new(
        settings,
        walls,
        bodies,
        vec![1.0; n],
        (1..=n as u64).collect(),
        vec![0; n],
    )
    .unwrap();
    hs.initialize(d).unwrap();
    hs
}

fn body(x: [f64; 3], v: [f64; 3], a: f64) -> Body {
    Body {
        x: Vec3::from(x),
        v: Vec3::from(v),
        t: 0.0,
        a,
    }
}

/// A random elastic gas in a periodic box: N, solid fraction, seed.
fn gas(n: usize, phi: f64, seed: u64) -> HardSpheres {
    let a = 0.5;
    let side = (n as f64 * 4.0 / 3.0 * std::f64::consts::PI * a * a * a / phi).cbrt();
    let s = settings([0.0; 3], [side; 3], [true; 3], Vec3::ZERO);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let x = if phi <= 0.2 {
        random_start(&s, &vec![a; n], 1.0, &mut rng).unwrap()
    } else {
        lubachevsky_stillinger(&s, &[], &vec![a; n], &vec![1.0; n], 0.1, 1.0, seed)
            .unwrap()
            .0
    };
    let v = maxwell_velocities(&vec![1.0; n], 1.0, &mut rng);
    let bodies = (0..n)
        .map(|i| Body {
            x: x[i],
            v: v[i],
            t: 0.0,
            a,
        })
        .collect();
    system(s, Vec::new(), bodies)
}

#[test]
fn head_on_equal_spheres_exchange_velocities() {
    let s = settings([-10.0; 3], [10.0; 3], [false; 3], Vec3::ZERO);
    let mut hs = system(
        s,
        Vec::new(),
        vec![
            body([-2.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.5),
            body([2.0, 0.0, 0.0], [-1.0, 0.0, 0.0], 0.5),
        ],
    );
    hs.run(10.0, 1).unwrap();
    // gap 4 - 1 closing at 2: contact at t = 1.5 exactly
    assert!((hs.time - 1.5).abs() < 1e-15, "{}", hs.time);
    let (_, v0) = hs.state_at(0, hs.time);
    let (_, v1) = hs.state_at(1, hs.time);
    assert_eq!(v0, Vec3::new(-1.0, 0.0, 0.0));
    assert_eq!(v1, Vec3::new(1.0, 0.0, 0.0));
}

#[test]
fn periodic_box_brings_a_particle_back() {
    let s = settings([0.0; 3], [10.0; 3], [true; 3], Vec3::ZERO);
    let mut hs = system(
        s,
        Vec::new(),
        vec![body([1.0, 2.0, 3.0], [1.0, 0.5, 0.25], 0.5)],
    );
    hs.run(40.0, u64::MAX).unwrap();
    hs.sync_all();
    let x = hs.bodies[0].x;
    // after 40 s: x = 41 -> 1, y = 22 -> 2, z = 13 -> 3
    assert!((x - Vec3::new(1.0, 2.0, 3.0)).length() < 1e-12, "{x}");
    assert!(hs.stats.cell_crossings > 0);
}

#[test]
fn elastic_ball_under_gravity_returns_to_its_height_and_inelastic_loses_e_squared() {
    let g = Vec3::new(0.0, 0.0, -9.81);
    let floor = PlaneWall {
        name: "zlo".into(),
        point: Vec3::ZERO,
        normal: Vec3::Z,
        motion: WallMotion::Fixed,
        friction: 0.0,
    };
    let mut s = settings([-1.0, -1.0, 0.0], [1.0, 1.0, 2.0], [false; 3], g);
    let (h, r) = (1.0, 0.01);
    let drop = (2.0 * (h - r) / 9.81f64).sqrt();
    for e in [1.0, 0.7] {
        s.wall_law.restitution = Restitution::Constant(e);
        // first impact after the drop time, then the apex at e v / g later
        let mut hs2 = system(
            s.clone(),
            vec![floor.clone()],
            vec![body([0.0, 0.0, h], [0.0; 3], r)],
        );
        hs2.run(drop * (1.0 + 1e-12), u64::MAX).unwrap();
        assert_eq!(hs2.stats.wall_collisions, 1);
        let apex = drop + e * drop;
        hs2.run(apex, u64::MAX).unwrap();
        let (x, v) = hs2.state_at(0, apex);
        let height = r + e * e * (h - r);
        assert!((x.z - height).abs() < 1e-12, "e = {e}: {} vs {height}", x.z);
        assert!(v.z.abs() < 1e-12);
    }
}

#[test]
fn ball_on_a_vibrating_plate_never_enters_it() {
    let g = Vec3::new(0.0, 0.0, -9.81);
    let (f, amp) = (50.0, 0.4e-3); // Gamma = A w^2 / g = 4.0
    let plate = PlaneWall {
        name: "zlo".into(),
        point: Vec3::ZERO,
        normal: Vec3::Z,
        motion: WallMotion::Sinusoidal {
            amplitude: amp,
            frequency: f,
            phase: 0.0,
            direction: Vec3::Z,
        },
        friction: 0.0,
    };
    let mut s = settings([-0.01, -0.01, 0.0], [0.01, 0.01, 0.05], [false; 3], g);
    s.wall_law.restitution = Restitution::Constant(0.8);
    let r = 1e-3;
    let mut hs = system(
        s,
        vec![plate.clone()],
        vec![body([0.0, 0.0, 3e-3], [0.0; 3], r)],
    );
    let mut worst = f64::INFINITY;
    let mut t = 0.0;
    while t < 2.0 {
        t += 1e-5;
        hs.run(t, u64::MAX).unwrap();
        let (x, _) = hs.state_at(0, t);
        let gap = x.z - plate.point_at(t).z - r;
        worst = worst.min(gap);
    }
    assert!(
        hs.stats.wall_collisions > 10,
        "{}",
        hs.stats.wall_collisions
    );
    // never inside the plate by more than round-off (1e-12 of the radius is the
    // root tolerance)
    assert!(worst > -1e-14, "deepest penetration {worst:e} m");
}

/// No two spheres ever overlap: every collision was found (checked against all pairs).
#[test]
fn dense_gas_never_overlaps_and_conserves_energy_and_momentum() {
    let mut hs = gas(300, 0.35, 3);
    let e0 = hs.kinetic_energy();
    let p0 = hs.momentum();
    for k in 1..=40 {
        hs.run(f64::INFINITY, 300 * k * 5).unwrap();
        let (gap, i, j) = hs.closest_pair();
        assert!(gap > -1e-10, "overlap {gap:e} between {i} and {j}");
        // brute force over all pairs at the same time
        let t = hs.time;
        let mut worst = f64::INFINITY;
        for i in 0..hs.len() {
            for j in i + 1..hs.len() {
                let r = hs
                    .settings
                    .domain
                    .separation(hs.state_at(i, t).0, hs.state_at(j, t).0);
                worst = worst.min(r.length() - 1.0);
            }
        }
        assert!(worst > -1e-10, "brute force: overlap {worst:e}");
    }
    let e1 = hs.kinetic_energy();
    let p1 = hs.momentum();
    assert!(((e1 - e0) / e0).abs() < 1e-12, "energy {e0} -> {e1}");
    assert!((p1 - p0).length() < 1e-10, "momentum {p0} -> {p1}");
    assert!(hs.stats.collisions >= 60_000);
}

#[test]
fn save_and_restore_continue_bit_for_bit() {
    let mut a = gas(200, 0.2, 5);
    a.run(f64::INFINITY, 5_000).unwrap();
    let saved = a.save();
    let mut b = gas(200, 0.2, 5);
    b.restore(&saved).unwrap();
    a.run(f64::INFINITY, 20_000).unwrap();
    b.run(f64::INFINITY, 20_000).unwrap();
    assert_eq!(a.time.to_bits(), b.time.to_bits());
    for i in 0..a.len() {
        assert_eq!(a.bodies[i], b.bodies[i]);
    }
}

#[test]
fn packing_reaches_0_60_without_overlap() {
    let n = 1000;
    let a = 0.5;
    let phi = 0.60;
    let side = (n as f64 * 4.0 / 3.0 * std::f64::consts::PI * a * a * a / phi).cbrt();
    let s = settings([0.0; 3], [side; 3], [true; 3], Vec3::ZERO);
    let (x, report) =
        lubachevsky_stillinger(&s, &[], &vec![a; n], &vec![1.0; n], 0.05, 1.0, 7).unwrap();
    assert!((report.solid_fraction - phi).abs() < 1e-12, "{report:?}");
    // brute force over all pairs, minimum image: no overlap beyond round-off
    let mut worst = f64::INFINITY;
    for i in 0..n {
        for j in i + 1..n {
            worst = worst.min(s.domain.separation(x[i], x[j]).length() - 2.0 * a);
        }
    }
    assert!(worst > -1e-9, "overlap {worst:e}");
    assert!(report.min_gap > -1e-9);
}

/// After a promotion the second place is unknown: a later offer must not claim it (the
/// scans that could have found an earlier one did not run), an earlier one still wins.
/// The bug this guards against let spheres pass through each other in a 10^5-sphere
/// packing run.
#[test]
fn unknown_second_place_is_not_filled_by_a_partial_scan() {
    let ev = |time: f64, partner: u32| Event {
        time,
        partner,
        stamp: 0,
    };
    let mut top = Top2 {
        first: ev(2.0, 1),
        second: Event::UNKNOWN,
    };
    assert_eq!(top.cut(), 2.0);
    top.offer(ev(3.0, 2));
    assert_eq!(
        top.second,
        Event::UNKNOWN,
        "a later event is not the second"
    );
    top.offer(ev(1.0, 3));
    assert_eq!((top.first.partner, top.second.partner), (3, 1));
    assert_eq!(top.cut(), 2.0);
}

/// Growth, rescaling and many partial scans: no pair ever overlaps (checked by cells and
/// by brute force after each block of collisions).
#[test]
fn packing_runs_never_overlap() {
    let n = 3000;
    let a = 0.5;
    let phi = 0.45;
    let side = (n as f64 * 4.0 / 3.0 * std::f64::consts::PI * a * a * a / phi).cbrt();
    let s = settings([0.0; 3], [side; 3], [true; 3], Vec3::ZERO);
    let (x, report) =
        lubachevsky_stillinger(&s, &[], &vec![a; n], &vec![1.0; n], 0.2, 1.0, 11).unwrap();
    assert!(report.min_gap > -1e-9, "{report:?}");
    let mut worst = f64::INFINITY;
    for i in 0..n {
        for j in i + 1..n {
            worst = worst.min(s.domain.separation(x[i], x[j]).length() - 2.0 * a);
        }
    }
    assert!(worst > -1e-9, "overlap {worst:e}");
}
