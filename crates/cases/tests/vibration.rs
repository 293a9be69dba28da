//! Acceptance 6 of issue #2: a sphere on a vibrating floor.

use granflow_cases::validation::vibrated_sphere;

/// Gamma < 1: the floor never accelerates downward faster than g, so the sphere never leaves it.
#[test]
fn sphere_stays_on_floor_below_gamma_one() {
    for gamma in [0.5, 0.9] {
        let p = vibrated_sphere(gamma, 20.0, 5.0).unwrap();
        assert_eq!(
            p.takeoffs, 0,
            "Gamma = {gamma}: {} take-offs, gap {}",
            p.takeoffs, p.max_gap
        );
    }
}

/// Gamma > 1: it takes off at the phase arcsin(1/Gamma) of the floor motion
/// A sin(2 pi f t), within 2 % (ball on a vibrating plate, e.g. Mehta & Luck, PRL 65, 1990).
#[test]
fn takeoff_phase_is_arcsin_inverse_gamma() {
    for gamma in [1.2, 2.0, 5.0] {
        let p = vibrated_sphere(gamma, 20.0, 1.0).unwrap();
        let phase = p.first_phase.expect("no take-off");
        let expected = (1.0 / gamma).asin();
        assert!(
            (phase / expected - 1.0).abs() < 2e-2,
            "Gamma = {gamma}: {phase} vs {expected}"
        );
    }
}
