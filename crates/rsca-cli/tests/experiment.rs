//! `rsca experiment all --quick` end to end: every protocol on reduced levels and seeds writes
//! every result file with finite values, a protocol run alone writes the same bytes as inside
//! `all` (where its runs were shared), and `rsca experiment report` produces every claim row.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use rsca_lab::report;

fn rsca() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rsca"))
}

/// A temp directory removed when the test passes.
struct Temp(PathBuf);

impl Drop for Temp {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn json(p: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn finite(v: &serde_json::Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(x.is_finite(), "{what} = {x}");
    x
}

/// Protocol, number of variants, experiment-level plots.
const PROTOCOLS: [(&str, usize, &[&str]); 9] = [
    ("hysteresis", 3, &[]),
    (
        "noise",
        6,
        &["chatter_vs_noise.png", "failure_vs_noise.png"],
    ),
    ("boundary", 2, &["failure_by_level.png"]),
    ("frozen", 2, &["activation_active_vs_frozen.png"]),
    ("buffer", 4, &["area_vs_buffer.png", "buffer_lag.png"]),
    ("tau", 5, &["tau_sensitivity.png", "activation_vs_tau.png"]),
    (
        "baselines",
        5,
        &[
            "return_vs_difficulty.png",
            "h_rate_vs_difficulty.png",
            "return_vs_h_calls.png",
        ],
    ),
    (
        "nonstationary",
        3,
        &["activation_vs_level.png", "return_vs_level.png"],
    ),
    (
        "adaptive",
        8,
        &["chatter_vs_noise.png", "failure_by_level.png"],
    ),
];

#[test]
fn experiment_all_quick_end_to_end() {
    let t0 = Instant::now();
    let base = Temp(std::env::temp_dir().join(format!("rsca-exp-all-{}", std::process::id())));
    let out = base.0.join("results");
    let o = rsca()
        .args(["experiment", "all", "--quick", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "stdout: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let all_s = t0.elapsed().as_secs_f64();

    for (name, n_variants, pngs) in PROTOCOLS {
        let dir = out.join(name);
        assert!(stdout.contains(&format!(
            "{name} — rsca experiment {name} --seeds 2 --quick"
        )));
        for f in ["summary.json", "summary.csv", "timing.json"]
            .iter()
            .chain(pngs.iter())
        {
            let p = dir.join(f);
            assert!(
                std::fs::metadata(&p).map(|m| m.len() > 0).unwrap_or(false),
                "{} missing",
                p.display()
            );
        }
        let s = json(&dir.join("summary.json"));
        assert_eq!(s["experiment"], name);
        assert_eq!(s["seeds"], serde_json::json!([0, 1]));
        let variants = s["variants"].as_array().unwrap();
        assert_eq!(variants.len(), n_variants, "{name}");
        let csv = std::fs::read_to_string(dir.join("summary.csv")).unwrap();
        assert_eq!(
            csv.lines().count(),
            n_variants + 1,
            "{name}: summary.csv rows"
        );
        for v in variants {
            let vn = v["name"].as_str().unwrap();
            let vd = dir.join(vn);
            let random = v["schedule"] == "random_per_episode";
            let mut files = vec![
                "config.toml",
                "levels.csv",
                "summary.json",
                "timing.json",
                "returns.png",
                "uncertainty.png",
                "alpha_trace.png",
            ];
            files.push(if random {
                "activation.png"
            } else {
                "hysteresis_loop.png"
            });
            for f in files {
                let p = vd.join(f);
                assert!(
                    std::fs::metadata(&p).map(|m| m.len() > 0).unwrap_or(false),
                    "{} missing",
                    p.display()
                );
            }
            let vs = json(&vd.join("summary.json"));
            let what = format!("{name}/{vn}");
            for key in [
                "activation_rate",
                "chatter_per_episode",
                "mean_return",
                "failure_rate",
                "h_layer_calls",
                "decisions",
            ] {
                finite(&vs[key]["mean"], &format!("{what} {key}"));
                assert_eq!(vs[key]["per_seed"].as_array().unwrap().len(), 2);
            }
            let act = finite(&vs["activation_rate"]["mean"], &what);
            assert!((0.0..=1.0).contains(&act), "{what}: activation {act}");
            if random {
                assert!(vs["hysteresis_area"]["mean"].is_null(), "{what}");
            } else {
                let a = finite(&vs["hysteresis_area"]["mean"], &format!("{what} area"));
                assert!((0.0..=1.0).contains(&a), "{what}: area {a}");
            }
            let per_level = vs["per_level"].as_array().unwrap();
            assert_eq!(
                per_level.len(),
                if random { 5 } else { 10 },
                "{what}: quick grids have 5 levels"
            );
        }
        for f in s["findings"].as_array().unwrap() {
            assert_eq!(
                f["value"]["per_seed"].as_array().map(Vec::len),
                Some(if f["name"].as_str().unwrap().starts_with("bonferroni") {
                    1
                } else {
                    2
                }),
                "{name}: {}",
                f["name"]
            );
        }
    }
    // Sharing is visible: with --quick every protocol plays 1 episode per level, so all of
    // boundary's runs come from hysteresis (β = 0.9) and noise (β = 0, σ = 0).
    let boundary = json(&out.join("boundary/timing.json"));
    assert_eq!(boundary["runs_played"], 0);
    assert_eq!(boundary["runs_reused"], 4);
    // The gates that must never plan did not; the Full Ensemble planned every step.
    let fast = json(&out.join("baselines/single_policy/summary.json"));
    assert_eq!(fast["h_layer_calls"]["mean"], 0.0);
    let slow = json(&out.join("baselines/full_ensemble/summary.json"));
    assert_eq!(
        slow["h_layer_calls"]["mean"], slow["decisions"]["mean"],
        "the Full Ensemble plans every step"
    );
    let frozen = json(&out.join("frozen/frozen/summary.json"));
    assert_eq!(frozen["h_layer_calls"]["mean"], 0.0);
    let all_timing = json(&out.join("timing.json"));
    assert_eq!(all_timing["protocols"].as_array().unwrap().len(), 9);

    // A protocol alone, fresh, writes the bytes it wrote inside `all` (from shared runs).
    let alone = base.0.join("alone");
    let o = rsca()
        .args(["experiment", "frozen", "--quick", "--out"])
        .arg(&alone)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "frozen/summary.json",
        "frozen/summary.csv",
        "frozen/rsca/summary.json",
        "frozen/rsca/levels.csv",
        "frozen/frozen/summary.json",
        "frozen/frozen/config.toml",
    ] {
        assert!(
            std::fs::read(out.join(f)).unwrap() == std::fs::read(alone.join(f)).unwrap(),
            "{f} differs between `all` and a run alone"
        );
    }

    // The report: every claim row, the MuJoCo rows marked as the Python client's.
    let doc = base.0.join("docs").join("REPORT.md");
    let dev = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/deviations.md");
    let o = rsca()
        .args(["experiment", "report", "--results"])
        .arg(&out)
        .arg("--out")
        .arg(&doc)
        .arg("--deviations")
        .arg(&dev)
        .arg("--assets")
        .arg(base.0.join("docs").join("report"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(&doc).unwrap();
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| {
            l.split('|')
                .nth(1)
                .is_some_and(|c| c.trim().parse::<u32>().is_ok())
        })
        .collect();
    assert_eq!(rows.len(), 27, "{md}");
    let mut not_run = 0;
    for r in &rows {
        let cells: Vec<&str> = r.split('|').map(str::trim).collect();
        // | # | claim | paper | ours | test | verdict | why |
        let (claim, ours, verdict) = (cells[2], cells[4], cells[6]);
        assert!(
            [
                "**reproduced**",
                "**differs**",
                "**not reproduced**",
                "**not run**"
            ]
            .contains(&verdict),
            "{r}"
        );
        if verdict == "**not run**" {
            not_run += 1;
            assert!(claim.contains("Hopper") || claim.contains("Ant"), "{r}");
            assert!(r.contains("needs the Python client"), "{r}");
        } else {
            assert!(ours.chars().any(|c| c.is_ascii_digit()), "{r}");
            assert!(!ours.contains("NaN") && !ours.contains("inf"), "{r}");
        }
    }
    assert_eq!(not_run, 6, "only the MuJoCo rows lack results");
    assert_eq!(stdout.lines().filter(|l| l.contains("not run")).count(), 6);
    assert!(md.contains("Test-sized results"));
    assert!(md.contains("## Deviations from the paper"));
    assert!(md.contains("| where | the paper | rsca | why |"));
    assert!(
        !md.contains(base.0.to_str().unwrap()),
        "no absolute paths in the report"
    );
    let links = report::links(&md);
    assert!(links.iter().filter(|l| l.ends_with(".png")).count() > 20);
    for l in links {
        // Into the copy beside the report (`--assets`), never into the results.
        assert!(l.starts_with("report/"), "{l}");
        assert!(doc.parent().unwrap().join(l).exists(), "broken link {l}");
    }
    eprintln!(
        "experiment all --quick: {all_s:.1} s; whole test {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn bad_experiment_arguments_are_clear_errors() {
    for (args, needle) in [
        (vec!["experiment", "nope"], "unknown experiment"),
        (vec!["experiment", "tau", "--seeds", "0"], "--seeds"),
        (vec!["experiment", "report", "--quick"], "reads results"),
        (
            vec!["experiment", "report", "--results", "/nonexistent/rsca"],
            "not a results directory",
        ),
        (
            vec!["experiment", "noise", "--results", "x"],
            "belong to `rsca experiment report`",
        ),
        (
            vec!["experiment", "noise", "--assets", "x"],
            "belong to `rsca experiment report`",
        ),
    ] {
        let o = rsca().args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    }
}
