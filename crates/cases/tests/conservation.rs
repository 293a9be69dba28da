//! Acceptance 3 and 4 of issue #2: conservation laws and long-range forces.

use granflow_cases::validation::{
    charged_approach, charged_orbit, cohesion_critical_speed_reference, cohesive_sticks,
    elastic_gas, free_cluster_angular_momentum,
};

/// Elastic frictionless spheres, periodic box, solid fraction 0.3, dt = t_c/50, 100 collisions
/// per particle: relative total-energy drift below 1e-4 (acceptance 3); momentum to round-off.
#[test]
fn elastic_gas_conserves_energy_and_momentum() {
    let g = elastic_gas(1000, 100.0, 7).unwrap();
    assert!(g.collisions_per_particle >= 100.0);
    assert!(g.energy_drift < 1e-4, "drift {}", g.energy_drift);
    assert!(g.momentum_error < 1e-12, "momentum {}", g.momentum_error);
    // frictionless contacts exert no torque: the spins stay exactly zero
    assert_eq!(g.spin_error, 0.0);
}

/// A free frictional, dissipative cluster: total (orbital + spin) angular momentum is conserved
/// to round-off, because the contact point lies mid-overlap (lever arms sum to the distance).
#[test]
fn free_cluster_conserves_angular_momentum() {
    let (change, l0, collisions) = free_cluster_angular_momentum(300, 4000).unwrap();
    assert!(collisions > 100.0, "only {collisions} collisions");
    assert!(l0 > 0.0);
    assert!(change < 1e-12, "relative change {change}");
}

/// Two charged spheres on an elliptic orbit and a head-on approach of like charges:
/// kinetic + Coulomb energy conserved within 1e-4 (acceptance 4); the closest approach of the
/// like charges follows from m v^2 + k q^2/r0 = k q^2/r_min within 0.1 %.
#[test]
fn charged_spheres_conserve_energy() {
    let (dev, orbits, _) = charged_orbit(3.0).unwrap();
    assert!(orbits > 2.9);
    assert!(dev < 1e-4, "orbit energy deviation {dev}");
    let (dev, closest, r_min) = charged_approach().unwrap();
    assert!(dev < 1e-4, "approach energy deviation {dev}");
    assert!((closest / r_min - 1.0).abs() < 1e-3, "{closest} vs {r_min}");
}

/// Cohesive (van der Waals) spheres stick below a critical impact speed and bounce above it
/// (acceptance 4); the critical speed agrees within 2 % with an independent RK4 integration of
/// the same force law.
#[test]
fn cohesive_spheres_stick_below_critical_speed() {
    let a = 1e-19;
    let vc = cohesion_critical_speed_reference(a, 0.5, 4e-10, 1e-5);
    assert!(cohesive_sticks(0.9 * vc, a).unwrap());
    assert!(!cohesive_sticks(1.1 * vc, a).unwrap());
    assert!(cohesive_sticks(0.98 * vc, a).unwrap() && !cohesive_sticks(1.02 * vc, a).unwrap());
}
