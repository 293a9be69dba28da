//! Acceptance 5 of issue #2: a poured bed.

use granflow_cases::validation::poured_bed;

/// 5,000 spheres poured into a box with periodic sides settle to a random packing with solid
/// fraction between 0.57 (random loose) and 0.64 (random close) (Onoda & Liniger, PRL 64,
/// 1990), and the floor carries the bed's weight within 1 % once at rest (statics).
/// In a narrow box with frictional walls (6 d wide) the floor carries less (Janssen 1895).
#[test]
fn poured_bed_packing_and_floor_load() {
    let d = 2e-3;
    let b = poured_bed(5000, 15.0 * d, true, 0.5, 2.0e4, 0.5).unwrap();
    eprintln!(
        "solid fraction {}, floor/weight {}, KE {}",
        b.solid_fraction,
        b.floor_force / b.weight,
        b.kinetic_energy
    );
    assert!(
        b.solid_fraction > 0.57 && b.solid_fraction < 0.64,
        "solid fraction {}",
        b.solid_fraction
    );
    assert!(
        (b.floor_force / b.weight - 1.0).abs() < 1e-2,
        "floor {} vs weight {}",
        b.floor_force,
        b.weight
    );
    let narrow = poured_bed(1200, 6.0 * d, false, 0.5, 2.0e3, 0.9).unwrap();
    let fraction = narrow.floor_force / narrow.weight;
    eprintln!("narrow box: floor carries {fraction} of the weight");
    assert!(fraction < 0.95, "floor carries {fraction} of the weight");
}
