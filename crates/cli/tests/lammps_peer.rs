//! The same physics as the LAMMPS benchmark (issue #2, performance section): after 1,000
//! steps of settle-20k, granflow's translational kinetic energy is within 1e-3 (relative) of
//! LAMMPS's. Reference: LAMMPS 29 Sep 2021 (Debian 20220106), in.bench.lmp on settle_20k.data,
//! KinEng at step 1000 = 1.2685980154e-04 J (thermo 100 with %.10e; RESULTS.md in
//! ../shared/peers/dem/ gives 1.268598e-4 and LIGGGHTS 1.268176e-4).
//! The start file is written by the peers' own generator (gen_lattice.py, deterministic).

use std::path::PathBuf;
use std::process::Command;

const LAMMPS_KE_STEP_1000: f64 = 1.2685980154e-04;

#[test]
fn settle_20k_matches_lammps_kinetic_energy() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let generator = root.join("../shared/peers/dem/gen_lattice.py");
    assert!(
        generator.exists(),
        "the peer scripts are expected at {}",
        generator.display()
    );
    let dir = std::env::temp_dir().join(format!("granflow-lammps-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("settle_20k.data");
    let st = Command::new("python3")
        .arg(&generator)
        .args(["20", "20", "50", "64"])
        .arg(&data)
        .status()
        .expect("python3");
    assert!(st.success());
    let out = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .arg("run")
        .arg(root.join("examples/bench/settle-20k.toml"))
        .args(["--set", "run.steps=1000", "--set"])
        .arg(format!("particles.from_lammps_data=\"{}\"", data.display()))
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let series = std::fs::read_to_string(dir.join("out/series.csv")).unwrap();
    let ke: f64 = series
        .lines()
        .find(|l| l.starts_with("1000,"))
        .and_then(|l| l.split(',').nth(2))
        .unwrap()
        .parse()
        .unwrap();
    let rel = (ke / LAMMPS_KE_STEP_1000 - 1.0).abs();
    assert!(
        rel < 1e-3,
        "granflow {ke} J vs LAMMPS {LAMMPS_KE_STEP_1000} J: {rel:e}"
    );
}
