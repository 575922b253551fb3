//! The `rsca` binary against the units path: `rsca sweep --config C` writes the same
//! `summary.json`, `levels.csv` and `config.toml` as C cut into work units, run apart and
//! written from their results (what `rsca.ray.sweep` does).

use std::process::Command;
use std::time::{Duration, Instant};

use rsca_lab::sweep::{self, NoProgress, Shared};
use rsca_lab::units::{self, UnitResult};
use rsca_tests::{deterministic_files, rsca, tiny_sweep};

#[test]
fn rsca_sweep_equals_units_run_apart() {
    let bin = rsca();
    let config = tiny_sweep();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(&cfg, config.to_toml()).unwrap();
    let cli_out = dir.path().join("cli");
    let t0 = Instant::now();
    let mut child = Command::new(bin)
        .args(["sweep", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&cli_out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn rsca sweep");
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(240) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("rsca sweep took over 240 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "rsca sweep failed: {status:?}");

    let resolved = config.resolved().unwrap();
    let shared = Shared::default();
    for u in units::sweep_units(&resolved).unwrap() {
        let r = units::run_unit(&units::Unit::decode(&u.encode().unwrap()).unwrap()).unwrap();
        units::absorb(&shared, UnitResult::decode(&r.encode().unwrap()).unwrap());
    }
    let units_out = dir.path().join("units");
    sweep::run_shared(&config, &units_out, &NoProgress, &shared).unwrap();
    let (a, b) = (
        deterministic_files(&cli_out),
        deterministic_files(&units_out),
    );
    assert!(!a.is_empty());
    assert_eq!(a, b, "the binary's files and the units path's differ");
}
