//! The same configuration and seed give a byte-identical `summary.json` (and `levels.csv`).

mod common;

use common::tiny;
use rsca_lab::NoProgress;

#[test]
fn same_seed_same_summary_bytes() {
    let base = std::env::temp_dir().join(format!("rsca-determinism-{}", std::process::id()));
    let (a, b) = (base.join("a"), base.join("b"));
    rsca_lab::sweep::run(&tiny(), &a, &NoProgress).unwrap();
    rsca_lab::sweep::run(&tiny(), &b, &NoProgress).unwrap();
    for f in ["summary.json", "levels.csv", "config.toml"] {
        let x = std::fs::read(a.join(f)).unwrap();
        let y = std::fs::read(b.join(f)).unwrap();
        assert!(!x.is_empty());
        assert!(x == y, "{f} differs between identical runs");
    }
    // A different seed gives a different run.
    let mut other = tiny();
    other.first_seed = 7;
    let c = base.join("c");
    rsca_lab::sweep::run(&other, &c, &NoProgress).unwrap();
    assert_ne!(
        std::fs::read(a.join("levels.csv")).unwrap(),
        std::fs::read(c.join("levels.csv")).unwrap()
    );
    let _ = std::fs::remove_dir_all(&base);
}
