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

    // summary.json reads back into a Summary (the report's input), with a failure threshold
    // and without one (−∞, as the Python sweep sends: `null`).
    let mut none = tiny();
    none.failure_threshold = Some(f64::NEG_INFINITY);
    let d = base.join("d");
    rsca_lab::sweep::run(&none, &d, &NoProgress).unwrap();
    for (dir, thr) in [(&a, Some(195.0)), (&d, None)] {
        let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
        let s: rsca_lab::results::Summary = serde_json::from_str(&text).unwrap();
        assert_eq!(s.failure_threshold, thr);
        assert_eq!(s.levels, vec![9.8, 12.4, 15.0]);
        assert_eq!(s.per_level.len(), 6);
    }
    let _ = std::fs::remove_dir_all(&base);
}
