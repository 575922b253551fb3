//! `rsca experiment all --quick` end to end: every protocol on reduced levels and seeds writes
//! every result file with finite values, a protocol run alone writes the same bytes as inside
//! `all` (where its runs were shared), and `rsca experiment report` produces every claim row,
//! for one configuration and for two side by side.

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

/// A markdown table row's cells, trimmed: split at every `|` not escaped as `\|` (a cell may
/// hold one, e.g. |buffer effect|).
fn cells(line: &str) -> Vec<String> {
    line.replace("\\|", "\u{1}")
        .split('|')
        .map(|c| c.trim().replace('\u{1}', "\\|"))
        .collect()
}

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
    let dev = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/deviations.md");
    // `experiment report` with these configurations into `<base>/<docs>/REPORT.md`, the assets
    // beside it.
    let report = |configurations: &[String], docs: &str| {
        let o = rsca()
            .args(["experiment", "report"])
            .args(configurations)
            .arg("--out")
            .arg(base.0.join(docs).join("REPORT.md"))
            .arg("--deviations")
            .arg(&dev)
            .arg("--assets")
            .arg(base.0.join(docs).join("report"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o
    };
    let doc = base.0.join("docs").join("REPORT.md");
    let o = report(&["--results".into(), out.display().to_string()], "docs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let md = std::fs::read_to_string(&doc).unwrap();
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| cells(l).get(1).is_some_and(|c| c.parse::<u32>().is_ok()))
        .collect();
    assert_eq!(rows.len(), 27, "{md}");
    let mut not_run = 0;
    for r in &rows {
        let cs = cells(r);
        // | # | claim | paper | ours | test | verdict | why |
        let (claim, ours, verdict) = (cs[2].as_str(), cs[4].as_str(), cs[6].as_str());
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

    // Two configurations, one column each: the same root twice (a second `all --quick` would
    // double the test), so both columns must agree, and each gets its own copy of the assets.
    let doc2 = base.0.join("docs2").join("REPORT.md");
    let column = |label: &str| ["--column".into(), format!("{label}={}", out.display())];
    let o = report(&[column("paper"), column("default")].concat(), "docs2");
    let stdout2 = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout2.starts_with("#    paper            default          claim\n"),
        "{stdout2}"
    );
    let md2 = std::fs::read_to_string(&doc2).unwrap();
    let claim_rows: Vec<Vec<String>> = md2
        .lines()
        .map(cells)
        .filter(|c| c.len() == 9 && c[1].parse::<u32>().is_ok())
        .collect();
    assert_eq!(claim_rows.len(), 27, "{md2}");
    for c in &claim_rows {
        // | # | claim | paper | ours | verdict | ours | verdict |: the same root, the same cells.
        assert_eq!((&c[4], &c[5]), (&c[6], &c[7]), "{c:?}");
    }
    let summary = md.lines().find(|l| l.starts_with("**27 claims: ")).unwrap();
    let per = summary
        .trim_start_matches("**27 claims: ")
        .trim_end_matches(".**");
    assert!(
        md2.contains(&format!("**27 claims — paper: {per}; default: {per}.**")),
        "{summary}"
    );
    let links2 = report::links(&md2);
    for label in ["paper", "default"] {
        let prefix = format!("report/{label}/");
        let pngs = links2
            .iter()
            .filter(|l| l.starts_with(&prefix) && l.ends_with(".png"))
            .count();
        assert!(pngs > 20, "{label}: {pngs} figures");
    }
    for l in links2 {
        assert!(
            l.starts_with("report/paper/") || l.starts_with("report/default/"),
            "{l}"
        );
        assert!(doc2.parent().unwrap().join(l).exists(), "broken link {l}");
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
        (
            vec!["experiment", "noise", "--column", "a=x"],
            "belong to `rsca experiment report`",
        ),
        (
            vec!["experiment", "report", "--column", "results"],
            "expected LABEL=DIR",
        ),
        (
            vec!["experiment", "report", "--results", "x", "--column", "a=y"],
            "not both",
        ),
        (
            vec!["experiment", "report", "--column", "a=/nonexistent/rsca"],
            "not a results directory",
        ),
    ] {
        let o = rsca().args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    }
}

/// `rsca experiment detection --quick`: one shift per environment, the Single Policy and every
/// signal × calibration × selection at q = 0.99 and the default's q; the summary's rows, shifts,
/// the rule's choice, a figure per environment, and the same bytes a second time.
#[test]
fn detection_quick_writes_every_row_and_the_rules_choice() {
    let dir = Temp(std::env::temp_dir().join(format!("rsca-det-{}", std::process::id())));
    let run = |out: &Path, envs: &[&str]| {
        let mut c = rsca();
        c.args([
            "experiment",
            "detection",
            "--quick",
            "--threads",
            "2",
            "--out",
        ])
        .arg(out);
        if !envs.is_empty() {
            c.arg("--envs").arg(envs.join(","));
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let stdout = run(&dir.0.join("a"), &[]);
    assert!(stdout.contains("chosen:"), "{stdout}");
    let s = json(&dir.0.join("a/detection/summary.json"));
    let shifts = s["shifts"].as_array().unwrap();
    assert_eq!(shifts.len(), 5, "the top of each stress range");
    let rows = s["rows"].as_array().unwrap();
    // Single Policy + 3 signals × (none, nominal at q = 0.99 and at the default's q) ×
    // (sample, threshold) + the CUSUM × (sample, threshold).
    let default_q = rsca_lab::config::SweepConfig::default().agent.gate.quantile;
    let nominal = if default_q == 0.99 { 1 } else { 2 };
    let variants = 1 + 3 * 2 * (1 + nominal) + 2;
    assert_eq!(rows.len(), 5 * variants);
    for sel in ["sample", "threshold"] {
        let name = format!("cusum-{sel}");
        assert!(
            rows.iter().any(|r| r["variant"] == name.as_str()),
            "{name} is measured"
        );
    }
    let default_name = format!("surprise-nominal-q{default_q}-threshold");
    assert!(
        rows.iter().any(|r| r["variant"] == default_name.as_str()),
        "the default {default_name} is measured"
    );
    for r in rows {
        let what = format!("{} {} {}", r["env"], r["shift"], r["variant"]);
        let fa = finite(&r["false_alarm_rate"]["mean"], &what);
        assert!((0.0..=1.0).contains(&fa), "{what}: {fa}");
        finite(&r["shifted_return"]["mean"], &what);
        let frac = finite(&r["detected_fraction"], &what);
        assert_eq!(frac > 0.0, r["mean_delay"].is_number(), "{what}");
        if r["variant"] == "single_policy" {
            assert_eq!(fa, 0.0, "the Single Policy never plans");
            assert!(r["detection_delay"][0].is_null());
        }
    }
    for x in shifts {
        let what = format!("{} {}", x["env"], x["shift"]);
        assert!(finite(&x["oracle_shift"], &what) > 0.0, "{what}");
        assert!(finite(&x["nominal_error"], &what) > 0.0, "{what}");
        // The oracle planned every step of the shifted physics: a return, always.
        finite(&x["oracle_return"], &what);
        assert_eq!(
            x["hurts"].as_bool().unwrap(),
            finite(&x["single_policy_loss"], &what) >= 0.5
        );
    }
    let cands = s["choice"]["candidates"].as_array().unwrap();
    assert_eq!(cands.len(), variants - 1);
    assert_eq!(s["choice"]["chosen"], cands[0]["variant"]);
    for env in [
        "cartpole",
        "acrobot",
        "mountaincar",
        "mountaincarcontinuous",
        "pendulum",
    ] {
        let png = dir.0.join(format!("a/detection/{env}.png"));
        assert!(png.is_file(), "{}", png.display());
    }
    // Deterministic for the seed, and an environment's rows do not depend on which others
    // ran beside it: CartPole alone gives the same rows and shift (a second full run would
    // cost the test's whole time again for the same check).
    run(&dir.0.join("b"), &["CartPole-v1"]);
    let b = json(&dir.0.join("b/detection/summary.json"));
    let of = |v: &serde_json::Value, key: &str| -> Vec<serde_json::Value> {
        v[key]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["env"] == "CartPole-v1")
            .cloned()
            .collect()
    };
    assert_eq!(of(&b, "rows").len(), variants);
    assert_eq!(of(&s, "rows"), of(&b, "rows"));
    assert_eq!(of(&s, "shifts"), of(&b, "shifts"));
    assert_eq!(
        b["command"],
        "rsca experiment detection --seeds 1 --quick --envs CartPole-v1"
    );
}

/// `rsca experiment stress --quick`: per environment the seven agents (the oracles and both
/// planners included) over the knob's range, their per-level returns and H-layer shares, the
/// per-level table with rescue vs the oracle, and the findings the report reads.
#[test]
fn stress_quick_writes_the_seven_agents_per_environment() {
    let dir = Temp(std::env::temp_dir().join(format!("rsca-stress-{}", std::process::id())));
    let o = rsca()
        .args(["experiment", "stress", "--quick", "--threads", "2", "--out"])
        .arg(&dir.0)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = json(&dir.0.join("stress/summary.json"));
    let variants = s["variants"].as_array().unwrap();
    assert_eq!(variants.len(), 5 * 7);
    // Every loading level of every agent: return, planner share, rescue vs both oracles.
    let table = s["levels"].as_array().unwrap();
    assert_eq!(table.len(), 5 * 7 * 5);
    for l in table {
        let what = format!("{} {} {}", l["env"], l["agent"], l["level"]);
        finite(&l["return"]["mean"], &what);
        let share = finite(&l["planner_share"]["mean"], &what);
        assert!(l["rescue_vs_oracle"]["per_seed"].is_array(), "{what}");
        assert!(l["rescue_vs_oracle_paper"]["per_seed"].is_array(), "{what}");
        let agent = l["agent"].as_str().unwrap();
        if agent.starts_with("oracle") || agent.starts_with("full_ensemble") {
            assert_eq!(share, 1.0, "{what}");
        }
        // The oracle's rescue against itself is 1 wherever it differs from the Single Policy.
        if agent == "oracle" {
            for r in l["rescue_vs_oracle"]["per_seed"].as_array().unwrap() {
                assert!(
                    r.is_null() || (r.as_f64().unwrap() - 1.0).abs() < 1e-9,
                    "{what}"
                );
            }
        }
    }
    for env in [
        "cartpole",
        "acrobot",
        "mountaincar",
        "mountaincarcontinuous",
        "pendulum",
    ] {
        for a in [
            "single_policy",
            "oracle_paper",
            "oracle",
            "full_ensemble_paper",
            "full_ensemble",
            "rsca_paper",
            "rsca_default",
        ] {
            let v = json(&dir.0.join(format!("stress/{env}-{a}/summary.json")));
            assert!(v["knob"].is_string(), "{env}-{a}");
            let levels = v["levels"].as_array().unwrap();
            assert_eq!(levels.len(), 5);
            assert_eq!(levels[0].as_f64(), Some(1.0));
            for l in v["per_level"].as_array().unwrap() {
                let what = format!("{env}-{a} {}", l["level"]);
                finite(&l["mean_return"]["mean"], &what);
                let h = finite(&l["h_rate"]["mean"], &what);
                match a {
                    "single_policy" => assert_eq!(h, 0.0, "{what}"),
                    "full_ensemble" | "full_ensemble_paper" | "oracle" | "oracle_paper" => {
                        assert_eq!(h, 1.0, "{what}")
                    }
                    _ => assert!((0.0..=1.0).contains(&h), "{what}"),
                }
            }
            assert!(dir.0.join(format!("stress/{env}-{a}/levels.csv")).is_file());
        }
        for f in ["single_policy_loss", "rescue", "compute_share"] {
            let names: Vec<&str> = s["findings"]
                .as_array()
                .unwrap()
                .iter()
                .filter_map(|x| x["name"].as_str())
                .filter(|n| n.starts_with(f) && n.contains(env))
                .collect();
            assert!(!names.is_empty(), "{f} {env}");
        }
        assert!(dir.0.join(format!("stress/{env}_return.png")).is_file());
        assert!(dir.0.join(format!("stress/{env}_compute.png")).is_file());
    }
}
