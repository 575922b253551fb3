//! An experiment cut into work units that run elsewhere writes what it writes in one piece.
//!
//! Each unit is encoded, decoded and run on its own thread with its own one-thread worker
//! pool and its own cache (as a Ray task on another machine would), the results come back in
//! reverse order, and the sweep written from them is byte-identical to the sweep run at
//! once: `summary.json`, `levels.csv`, `config.toml`.

use std::sync::Arc;

use rsca_lab::sweep::{self, NoProgress, Shared};
use rsca_lab::units::{self, Unit, UnitResult};
use rsca_tests::{deterministic_files, tiny_sweep};

/// Runs one encoded unit the way a remote worker does: decode, one thread, encode the result.
fn remote(bytes: Vec<u8>) -> Vec<u8> {
    let unit = Unit::decode(&bytes).expect("a unit this code encoded decodes");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    pool.install(|| units::run_unit(&unit))
        .expect("the unit runs")
        .encode()
        .expect("its result encodes")
}

#[test]
fn units_run_apart_reassemble_byte_for_byte() {
    let config = tiny_sweep();
    let here = tempfile::tempdir().unwrap();
    let apart = tempfile::tempdir().unwrap();
    sweep::run(&config, here.path(), &NoProgress).unwrap();

    let us = units::sweep_units(&config.resolved().unwrap()).unwrap();
    assert_eq!(us.len(), config.seeds, "one unit per seed");
    let wire: Vec<Vec<u8>> = us.iter().map(|u| u.encode().unwrap()).collect();
    let results: Vec<Vec<u8>> = std::thread::scope(|s| {
        let hs: Vec<_> = wire
            .iter()
            .cloned()
            .map(|b| s.spawn(move || remote(b)))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let shared = Arc::new(Shared::default());
    // Before anything came back, every unit is missing; after the first, the others.
    assert_eq!(units::missing(&us, &shared).len(), us.len());
    for (i, r) in results.iter().rev().enumerate() {
        units::absorb(&shared, UnitResult::decode(r).unwrap());
        assert_eq!(units::missing(&us, &shared).len(), us.len() - i - 1);
    }
    let before = shared.counts();
    sweep::run_shared(&config, apart.path(), &NoProgress, &shared).unwrap();
    assert_eq!(
        shared.counts(),
        before,
        "writing computed nothing: all came back"
    );

    let (a, b) = (
        deterministic_files(here.path()),
        deterministic_files(apart.path()),
    );
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(
            x == y,
            "{name} differs between the local and the reassembled run"
        );
    }
}
