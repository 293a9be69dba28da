fn main() {
    let d = 2e-3;
    let which = std::env::args().nth(1).unwrap();
    let t = std::time::Instant::now();
    let b = if which == "narrow" {
        granflow_cases::validation::poured_bed(1200, 6.0 * d, false, 0.5, 2.0e3, 0.9)
    } else {
        granflow_cases::validation::poured_bed(5000, 15.0 * d, true, 0.5, 2.0e4, 0.5)
    }
    .unwrap();
    println!("{which}: phi {:.4} floor/W {:.4} KE {:.3e} height {:.4} time {:.1}s", b.solid_fraction, b.floor_force / b.weight, b.kinetic_energy, b.bed_height, t.elapsed().as_secs_f64());
}
