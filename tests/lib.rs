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
#![deny(missing_docs)]

use std::path::{Path, PathBuf};

use rsca_lab::SweepConfig;

/// A sweep small enough for an end-to-end test: 2 seeds, 3 levels, 80-step episodes, tiny
/// pre-training (a few seconds).
pub fn tiny_sweep() -> SweepConfig {
    let mut c = SweepConfig::default().quick();
    c.seeds = 2;
    c.levels = Some(vec![9.8, 12.4, 15.0]);
    c.max_episode_steps = Some(80);
    c.pretrain.transitions = 1_500;
    c.pretrain.distill_steps = 150;
    c.pretrain.dagger_rounds = 0;
    c.agent.ensemble.max_epochs = 5;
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

/// The `rsca` binary of this build: `$RSCA_BIN`, else `rsca` in the target directory this
/// test binary runs from (`target/<profile>/deps/…` → `target/<profile>/rsca`), which
/// `cargo test --workspace` builds. None if neither exists.
pub fn rsca_bin() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("RSCA_BIN") {
        return Some(PathBuf::from(p));
    }
    let exe = std::env::current_exe().ok()?;
    let profile_dir = exe.parent()?.parent()?;
    let p = profile_dir.join(format!("rsca{}", std::env::consts::EXE_SUFFIX));
    p.is_file().then_some(p)
}
