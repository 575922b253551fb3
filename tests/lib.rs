//! # rsca-tests — end-to-end tests across crates
//!
//! The top-level `tests/` of the workspace: tests that cross crate and process boundaries
//! (crate-internal tests stay in their crates). Each `*.rs` beside this file is one test
//! binary; this library holds what they share.
//!
//! - `units_reassemble`: an experiment cut into rsca-lab work units, each encoded, run on
//!   its own (another thread, its own worker pool, its own cache) and brought back, writes
//!   files byte-identical to the same sweep run in one piece — what `rsca.ray` relies on.
//! - `cli_vs_units`: the `rsca` binary's `rsca sweep` against the units path, byte for byte.
//! - `daemon`: `rsca serve` as a child process: sessions, the conformance suite against it,
//!   signals, checkpoints across restarts, the CLI's errors.
//! - `faults`, `rogue`, `chaos`: clients and daemons killed, stopped and misbehaving; other
//!   sessions unharmed and no checkpoint lost.
//! - `disk`: a state directory that fills up or turns read-only under a serving daemon.
#![deny(missing_docs)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::SystemTime;

use rsca_lab::SweepConfig;

// rsca-lab's own tests' tiny sweep: one definition of "small enough" for both.
#[path = "../crates/rsca-lab/tests/common/mod.rs"]
mod lab_common;

/// rsca-lab's tiny test sweep (3 levels, 80-step episodes, tiny pre-training) with 2 seeds, so
/// that the seeds' units run apart.
pub fn tiny_sweep() -> SweepConfig {
    let mut c = lab_common::tiny();
    c.seeds = 2;
    c
}

/// Every file under `root` (relative path, contents), sorted by path.
pub fn files(root: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, root, out);
            } else if let (Ok(rel), Ok(bytes)) = (p.strip_prefix(root), std::fs::read(&p)) {
                out.push((rel.display().to_string(), bytes));
            }
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out.sort();
    out
}

/// The files of a results directory that are deterministic for the command: everything but
/// `timing.json` (wall times) and the PNG plots (compared elsewhere by their data).
pub fn deterministic_files(root: &Path) -> Vec<(String, Vec<u8>)> {
    files(root)
        .into_iter()
        .filter(|(p, _)| !p.ends_with("timing.json") && !p.ends_with(".png"))
        .collect()
}

/// The `rsca` binary these tests run: `$RSCA_BIN` if set; else the workspace's `rsca` of the
/// profile this test binary was built with (`target/<profile>/deps/…` → `target/<profile>/rsca`),
/// which `cargo test --workspace` builds (rsca-cli's own tests need it). A test in another
/// package cannot use `CARGO_BIN_EXE_rsca`, and a nested `cargo build` would resolve features
/// apart from the outer `cargo test` and rebuild half the workspace, so this only checks: a
/// missing binary, or one older than a crate's `src/` file or `Cargo.toml` (every crate under
/// `crates/` but `rsca-c`, the C ABI, is in the binary), stops the test with what to run
/// instead of testing stale code.
pub fn rsca() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(p) = std::env::var_os("RSCA_BIN") {
            return PathBuf::from(p);
        }
        let exe = std::env::current_exe().expect("the test binary's own path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("a test binary lives in target/<profile>/deps");
        let p = profile_dir.join(format!("rsca{}", std::env::consts::EXE_SUFFIX));
        let how =
            "run `cargo test --workspace` (or `cargo build -p rsca-cli` first), or set RSCA_BIN";
        let built = std::fs::metadata(&p)
            .and_then(|m| m.modified())
            .unwrap_or_else(|_| panic!("no rsca binary at {}: {how}", p.display()));
        let crates = Path::new(env!("CARGO_MANIFEST_DIR")).join("../crates");
        let newest = std::fs::read_dir(&crates)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|c| c.file_name() != NOT_IN_THE_BINARY)
            .flat_map(|c| {
                let toml = c.path().join("Cargo.toml");
                let t = std::fs::metadata(&toml).and_then(|m| m.modified()).ok();
                [newest_source(&c.path().join("src")), t.map(|t| (t, toml))]
            })
            .flatten()
            .max_by_key(|(t, _)| *t);
        if let Some(newer) = newest.filter(|(t, _)| *t > built) {
            panic!("{} is older than {}: {how}", p.display(), newer.1.display());
        }
        p
    })
}

/// The crate under `crates/` that the `rsca` binary does not contain (librsca, the C ABI).
const NOT_IN_THE_BINARY: &str = "rsca-c";

/// The most recently modified `.rs` file under `dir`.
fn newest_source(dir: &Path) -> Option<(SystemTime, PathBuf)> {
    let mut best: Option<(SystemTime, PathBuf)> = None;
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let p = e.path();
        let cand = if p.is_dir() {
            newest_source(&p)
        } else if p.extension().is_some_and(|x| x == "rs") {
            e.metadata()
                .ok()
                .and_then(|m| m.modified().ok())
                .map(|t| (t, p))
        } else {
            None
        };
        if let Some(c) = cand
            && best.as_ref().is_none_or(|b| c.0 > b.0)
        {
            best = Some(c);
        }
    }
    best
}
