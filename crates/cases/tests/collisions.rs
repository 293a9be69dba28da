//! Acceptance 1 and 2 of issue #2: binary collisions and sliding-to-rolling.

use granflow_cases::validation::{hertz_impact, impact, sliding};

/// Restitution and contact time of head-on particle-particle and particle-wall impacts
/// against the analytic linear spring-dashpot values t_c = pi/sqrt(k/m - (eta/2m)^2) and
/// e = exp(-eta t_c / 2m), within 0.5 % (issue #2, acceptance 1), at dt = t_c/200.
#[test]
fn head_on_restitution_and_contact_time_match_analytic() {
    for e in [0.5, 0.7, 0.9, 1.0] {
        for wall in [false, true] {
            let r = impact(e, wall, 200.0).unwrap();
            let de = (r.restitution_measured / r.restitution_analytic - 1.0).abs();
            let dt = (r.contact_time_measured / r.contact_time_analytic - 1.0).abs();
            assert!(
                de < 5e-3,
                "e = {e}, wall = {wall}: restitution {} vs {}",
                r.restitution_measured,
                r.restitution_analytic
            );
            assert!(
                dt < 5e-3,
                "e = {e}, wall = {wall}: t_c {} vs {}",
                r.contact_time_measured,
                r.contact_time_analytic
            );
        }
    }
}

/// The error falls with the time step (first order: the dashpot sees the half-step velocity,
/// as in LAMMPS fix nve/sphere); at t_c/50 the e = 0.9 pair is within 0.1 %, like LAMMPS's
/// 0.9006 (../shared/peers/dem/RESULTS.md).
#[test]
fn restitution_converges_with_time_step() {
    let coarse = impact(0.5, false, 50.0).unwrap();
    let fine = impact(0.5, false, 400.0).unwrap();
    let err = |r: &granflow_cases::validation::Impact| {
        (r.restitution_measured / r.restitution_analytic - 1.0).abs()
    };
    assert!(
        err(&fine) < err(&coarse) / 4.0,
        "{} vs {}",
        err(&fine),
        err(&coarse)
    );
    let lammps_like = impact(0.9, false, 50.0).unwrap();
    assert!(err(&lammps_like) < 1e-3);
}

/// Elastic Hertz impact: t_c = 2.868 (m*^2 / (R* E*^2 v))^(1/5) (Johnson, Contact Mechanics,
/// 1985, sec. 11.4), within 0.5 %.
#[test]
fn hertz_contact_time_matches_johnson() {
    for v in [0.1, 1.0] {
        let h = hertz_impact(v, 1.0).unwrap();
        let (measured, analytic) = (h.contact_time_measured, h.contact_time_elastic);
        assert!(
            (measured / analytic - 1.0).abs() < 5e-3,
            "v = {v}: {measured} vs {analytic}"
        );
    }
}

/// Damped Hertz impact: the Tsuji-type damping eta ~ sqrt(S_n m*) gives a restitution that does
/// not depend on the impact speed (Tsuji, Tanaka & Ishida, Powder Technol. 71, 1992); with beta
/// from ln e it is the set e, within 0.5 % at 0.1 and 1 m/s.
#[test]
fn hertz_restitution_is_the_set_value_at_any_speed() {
    for e in [0.5, 0.9] {
        for v in [0.1, 1.0] {
            let h = hertz_impact(v, e).unwrap();
            assert!(
                (h.restitution_measured / e - 1.0).abs() < 5e-3,
                "e = {e}, v = {v}: {}",
                h.restitution_measured
            );
        }
    }
}

/// A sphere launched sliding at v0 on a floor with friction mu rolls without slipping after
/// t = 2 v0 / (7 mu g) at 5 v0 / 7 (rigid-body mechanics), both within 1 % (acceptance 2).
#[test]
fn sliding_sphere_starts_rolling() {
    for (mu, v0) in [(0.3, 1.0), (0.1, 0.5)] {
        let s = sliding(mu, v0).unwrap();
        assert!(
            (s.slip_end_time / s.slip_end_time_analytic - 1.0).abs() < 1e-2,
            "mu = {mu}: {} vs {}",
            s.slip_end_time,
            s.slip_end_time_analytic
        );
        assert!(
            (s.rolling_speed / s.rolling_speed_analytic - 1.0).abs() < 1e-2,
            "mu = {mu}: {} vs {}",
            s.rolling_speed,
            s.rolling_speed_analytic
        );
    }
}
