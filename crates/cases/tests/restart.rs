//! Acceptance 7 of issue #2: restart equals the uninterrupted run bit for bit, and two runs
//! with the same thread count are bit-identical.

use granflow_cases::{Quiet, RunOptions, checkpoint, parse_case, run_case};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Frictional spheres poured into a box (pouring, history, walls, list rebuilds all active).
const CASE: &str = r#"
[run]
name = "restart-check"
steps = 3000
seed = 11
[output]
every = 100
vtk_every = 1000
checkpoint_every = 1000
[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.008, 0.008, 0.02]
periodic = [true, false, false]
[domain.walls.zlo]
motion = { kind = "sinusoidal", gamma = 2.0, frequency = 50.0 }
[contact]
stiffness = 1000.0
restitution = 0.7
friction = 0.4
[[species]]
name = "glass"
density = 2500.0
diameter_range = [0.8e-3, 1.0e-3]
count = 300
[[species]]
name = "bronze"
density = 8900.0
diameter = 0.9e-3
count = 100
[particles]
placement = "pour"
rate = 2.0e5
region = { lo = [0.0, 0.0, 0.012], hi = [0.008, 0.008, 0.02] }
velocity = [0.0, 0.0, -0.3]
velocity_spread = 0.05
"#;

fn run(dir: &Path, restart: Option<PathBuf>, steps: u64, threads: usize) -> serde_json::Value {
    let case = parse_case(CASE, &[format!("run.steps={steps}")]).unwrap();
    let opts = RunOptions {
        out: dir.to_path_buf(),
        restart,
        stop: Arc::new(AtomicBool::new(false)),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        run_case(&case, Path::new("."), &opts, &mut Quiet)
            .unwrap()
            .summary
    })
}

/// The arrays of a checkpoint (everything after the header).
fn state(path: &Path) -> Vec<u8> {
    checkpoint::read(path).unwrap().1
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("granflow-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn restart_continues_bit_for_bit() {
    for threads in [1, 2] {
        let full = tmp(&format!("full{threads}"));
        let part = tmp(&format!("part{threads}"));
        let a = run(&full, None, 3000, threads);
        // a run that stops at step 1000 (as if interrupted), then restarts from its checkpoint
        run(&part, None, 1000, threads);
        let b = run(
            &part,
            Some(part.join("checkpoint_0000001000.gfc")),
            3000,
            threads,
        );
        assert_eq!(
            state(&full.join("checkpoint_0000003000.gfc")),
            state(&part.join("checkpoint_0000003000.gfc")),
            "threads = {threads}"
        );
        assert_eq!(a["results"], b["results"]);
        // the restarted series continues the first part's rows
        let sa = std::fs::read_to_string(full.join("series.csv")).unwrap();
        let sb = std::fs::read_to_string(part.join("series.csv")).unwrap();
        assert_eq!(sa, sb);
        // the pour was under way: particles entered at several insertion steps
        assert!(a["results"]["particles"].as_u64().unwrap() > 50);
    }
}

#[test]
fn same_thread_count_gives_identical_runs() {
    let one = tmp("det1");
    let two = tmp("det2");
    run(&one, None, 1500, 2);
    run(&two, None, 1500, 2);
    assert_eq!(
        state(&one.join("checkpoint_0000001500.gfc")),
        state(&two.join("checkpoint_0000001500.gfc"))
    );
    assert_eq!(
        std::fs::read(one.join("series.csv")).unwrap(),
        std::fs::read(two.join("series.csv")).unwrap()
    );
    assert_eq!(
        std::fs::read(one.join("particles_0000001500.vtu")).unwrap(),
        std::fs::read(two.join("particles_0000001500.vtu")).unwrap()
    );
}
