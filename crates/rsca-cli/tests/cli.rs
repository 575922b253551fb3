//! The `rsca` binary end to end: `sweep --quick` writes its directory and prints the table;
//! bad flags are clear errors; `bench --json` prints one JSON object of the documented shape;
//! `demo` reports the gate per phase (nominal, shifted, back), as tables or one JSON object.

use std::process::Command;

/// Held by every test that runs a paced loop or keeps the cores busy: a 100 Hz client's step
/// count is what the soak and demo tests check, and on a 2-core machine a sweep or a benchmark
/// running beside them would starve it (one soak interval measured 185 steps of the 400 its
/// two clients pace for, next to the demo and sweep tests). The tests then run one at a time.
fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn rsca() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rsca"))
}

#[test]
fn sweep_quick_writes_every_result_file() {
    let _one_at_a_time = exclusive();
    let out = std::env::temp_dir().join(format!("rsca-cli-quick-{}", std::process::id()));
    let o = rsca()
        .args(["sweep", "--quick", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    for f in [
        "config.toml",
        "levels.csv",
        "summary.json",
        "timing.json",
        "hysteresis_loop.png",
        "alpha_trace.png",
        "returns.png",
        "uncertainty.png",
    ] {
        let p = out.join(f);
        assert!(
            std::fs::metadata(&p).map(|m| m.len() > 0).unwrap_or(false),
            "{f} missing"
        );
        assert!(stdout.contains(f), "table does not list {f}");
    }
    assert!(stdout.contains("hysteresis area"));
    assert!(stdout.contains("compute savings"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for key in [
        "hysteresis_area",
        "chatter_per_episode",
        "compute_savings",
        "activation_rate",
        "failure_rate",
        "ood_variance_increase",
        "survival_margin_analytic",
        "buffer_lag_at_end",
        "h_layer_calls",
        "hysteresis_wilcoxon",
    ] {
        assert!(!s[key].is_null(), "summary.json lacks {key}");
    }
    assert_eq!(s["survival_margin_analytic"], 7);
    let area = s["hysteresis_area"]["mean"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&area));
    let csv = std::fs::read_to_string(out.join("levels.csv")).unwrap();
    // 5 levels × 2 phases × (RSCA + Full Ensemble) rows + header.
    assert_eq!(csv.lines().count(), 21);
    let png = std::fs::read(out.join("hysteresis_loop.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_config_is_a_clear_error() {
    for (args, needle) in [
        (vec!["sweep", "--tau", "0", "--print-config"], "tau"),
        (vec!["sweep", "--beta", "1.5", "--print-config"], "beta"),
        (vec!["sweep", "--members", "0", "--print-config"], "member"),
        (
            vec!["sweep", "--env", "Nope-v9", "--print-config"],
            "unknown environment",
        ),
        (
            vec!["sweep", "--levels", "12,10", "--print-config"],
            "increasing",
        ),
    ] {
        let o = rsca().args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    }
}

#[test]
fn print_config_shows_the_papers_defaults() {
    let o = rsca().args(["sweep", "--print-config"]).output().unwrap();
    assert!(o.status.success());
    let c: toml::Value = toml::from_str(&String::from_utf8_lossy(&o.stdout)).unwrap();
    assert_eq!(c["agent"]["gate"]["beta"].as_float(), Some(0.9));
    assert_eq!(c["agent"]["gate"]["tau"].as_float(), Some(0.5));
    assert_eq!(c["agent"]["gate"]["k"].as_float(), Some(10.0));
    assert_eq!(c["agent"]["ensemble"]["members"].as_integer(), Some(5));
    assert_eq!(c["level_step"].as_float(), Some(0.2));
    assert_eq!(c["seeds"].as_integer(), Some(10));
}

#[test]
fn bench_json_has_the_documented_shape() {
    let _one_at_a_time = exclusive();
    let o = rsca()
        .args(["bench", "--json", "--n", "20", "--skip-pretrain"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "plan",
        "plan_hopper",
        "uncertainty_m2",
        "uncertainty_m8",
        "online_update",
        "cusum",
        "onnx_policy",
    ] {
        let e = &v[k];
        assert!(e["median_us"].as_f64().unwrap() > 0.0, "{k}");
        assert!(
            e["p99_us"].as_f64().unwrap() >= e["median_us"].as_f64().unwrap(),
            "{k}"
        );
        assert!(e["n"].as_u64().unwrap() >= 20, "{k}");
    }
}

/// `rsca demo` with short phases (`--seconds 3`: one second each) and a short warm-up (which
/// runs before them).
fn demo(extra: &[&str]) -> std::process::Output {
    rsca()
        .args(["demo", "--rate", "100", "--warmup", "50"])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn demo_runs_clients_through_the_daemon_and_reports_the_gate_per_phase() {
    let _one_at_a_time = exclusive();
    let o = demo(&["--clients", "3", "--seconds", "2"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // Three tables: the gate per phase, latency and misses (from its header line on), then
    // the return per phase beside the control's (the same L-layer alone).
    let at = out.find("\nclient decisions").expect("the latency table");
    let (gate, rest) = out.split_at(at);
    let at = rest.find("\nreturn per episode").expect("the return table");
    let (latency, returns) = rest.split_at(at);
    assert!(returns.contains("rsca vs the same L-layer alone"), "{out}");
    // One row per client and the total, each phase "rsca vs control" (or - without an
    // episode that ended there).
    let ret_rows: Vec<&str> = returns
        .lines()
        .filter(|l| {
            let w = l.trim_start();
            w.starts_with("total")
                || w.split_whitespace()
                    .next()
                    .is_some_and(|x| x.parse::<u32>().is_ok())
        })
        .collect();
    assert_eq!(ret_rows.len(), 4, "{out}");
    assert!(
        ret_rows.iter().all(|r| r.matches(" vs ").count() == 3),
        "{out}"
    );
    assert!(gate.contains("the gate per phase"), "{out}");
    for phase in ["nominal", "shifted", "back"] {
        assert!(gate.contains(phase), "{out}");
    }
    assert!(gate.contains("slow%") && gate.contains("mean α"), "{out}");
    let rows = |t: &str| -> Vec<Vec<String>> {
        t.lines()
            .map(|l| l.split_whitespace().map(String::from).collect::<Vec<_>>())
            .filter(|w| w.first().is_some_and(|w| w.parse::<u32>().is_ok()))
            .collect()
    };
    // Per phase: steps, slow% (or - without gated decisions), mean α; one row per client + total.
    let g = rows(gate);
    assert_eq!(g.len(), 3, "{out}");
    assert!(g.iter().all(|r| r.len() == 10), "{out}");
    assert!(
        gate.lines().any(|l| l.trim_start().starts_with("total")),
        "{out}"
    );
    assert!(
        latency.contains("rtt p99") && latency.contains("misses"),
        "{out}"
    );
    assert!(latency.contains("warm-up s"), "{out}");
    // Three client rows: the warm-up's decisions (at least its 50 transitions) and seconds,
    // then ~200 paced decisions, every one gated; and the daemon's summary.
    let l = rows(latency);
    assert_eq!(l.len(), 3, "{out}");
    for (r, gr) in l.iter().zip(&g) {
        let decisions: u64 = r[1].parse().unwrap();
        let warmup: u64 = r[2].parse().unwrap();
        let warmup_s: f64 = r[3].parse().unwrap();
        assert!(warmup >= 45 && warmup_s > 0.0, "{r:?}");
        assert!((100..=220).contains(&(decisions - warmup)), "{r:?}");
        let gated: Vec<u64> = [1, 4, 7]
            .iter()
            .map(|&i| gr[i].parse::<u64>().unwrap())
            .collect();
        assert_eq!(gated.iter().sum::<u64>() + warmup, decisions, "{out}");
        // The warm-up is over before the paced run: its nominal phase is gated too.
        assert!(gated.iter().all(|&n| n > 0), "{out}");
    }
    // Three gated sessions and their three controls.
    assert!(out.contains("daemon: 6 sessions"), "{out}");
}

/// The phase shares and α of a `--json` phases object, checked for shape; returns the steps.
fn check_phases(p: &serde_json::Value) -> [u64; 3] {
    let mut steps = [0; 3];
    for (i, name) in ["nominal", "shifted", "back"].into_iter().enumerate() {
        let ph = &p[name];
        steps[i] = ph["steps"]
            .as_u64()
            .unwrap_or_else(|| panic!("{name}: {p}"));
        for k in ["slow_share", "mean_alpha"] {
            if steps[i] == 0 {
                assert!(ph[k].is_null(), "{name}.{k} without decisions: {p}");
            } else {
                let x = ph[k].as_f64().unwrap_or_else(|| panic!("{name}.{k}: {p}"));
                assert!((0.0..=1.0).contains(&x), "{name}.{k}: {p}");
            }
        }
    }
    assert_eq!(p.as_object().unwrap().len(), 3, "{p}");
    steps
}

#[test]
fn demo_json_is_one_object_with_every_phase() {
    let _one_at_a_time = exclusive();
    let o = demo(&["--clients", "2", "--seconds", "3", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    // The banner went to stderr.
    assert!(String::from_utf8_lossy(&o.stderr).contains("rsca demo: daemon on instance"));
    let shift = &v["shift"];
    assert!(shift["knob"].is_string() && shift["multiplier"].as_f64().unwrap() > 0.0);
    assert!(
        (shift["from_s"].as_f64().unwrap() - 1.0).abs() < 1e-9,
        "{shift}"
    );
    assert!(
        (shift["until_s"].as_f64().unwrap() - 2.0).abs() < 1e-9,
        "{shift}"
    );
    // The gate flags default to GateConfig::default().
    let d = rsca_core::gate::GateConfig::default();
    assert_eq!(v["gate"]["signal"], d.signal.name(), "{}", v["gate"]);
    assert_eq!(v["gate"]["calibration"], d.calibration.name());
    assert_eq!(v["gate"]["quantile"].as_f64(), Some(d.quantile));
    let clients = v["clients"].as_array().unwrap();
    assert_eq!(clients.len(), 2);
    let mut sum = [0; 3];
    for (i, c) in clients.iter().enumerate() {
        assert_eq!(c["client"], i);
        let steps = check_phases(&c["phases"]);
        let decisions = c["decisions"].as_u64().unwrap();
        let warmup = c["warmup_decisions"].as_u64().unwrap();
        // 50 warm-up transitions and the fit on the trainer thread, before the paced run.
        assert!(warmup >= 45 && warmup < decisions, "{c}");
        assert!(c["warmup_s"].as_f64().unwrap() > 0.0, "{c}");
        assert_eq!(steps.iter().sum::<u64>(), decisions - warmup, "{c}");
        // Every phase of the paced run is gated, the nominal one included (~100 decisions).
        assert!(steps.iter().all(|&n| n > 50), "{c}");
        for k in [
            "rtt_p50_us",
            "rtt_p99_us",
            "rtt_max_us",
            "deadline_misses",
            "late_ticks",
        ] {
            assert!(c[k].is_u64(), "{k}: {c}");
        }
        assert!(c["error"].is_null(), "{c}");
        for (s, x) in sum.iter_mut().zip(steps) {
            *s += x;
        }
    }
    assert_eq!(check_phases(&v["total"]["phases"]), sum);
    // Beside the two gated sessions, their controls: the same L-layer alone, never planning.
    assert_eq!(v["daemon"]["sessions"], 4);
    let control = &v["control"];
    assert_eq!(control["gate"], "always_fast", "{control}");
    let cc = control["clients"].as_array().unwrap();
    assert_eq!(cc.len(), 2);
    for c in cc {
        for name in ["nominal", "shifted", "back"] {
            let share = c["phases"][name]["slow_share"].as_f64();
            assert!(share.is_none_or(|x| x == 0.0), "{c}");
        }
    }
    for name in ["nominal", "shifted", "back"] {
        for p in [&v["total"]["phases"][name], &control[name]] {
            let r = &p["return"];
            assert!(
                r.is_null() || r.as_f64().is_some_and(f64::is_finite),
                "{name}: {p}"
            );
            assert_eq!(r.is_null(), p["episodes"] == 0, "{name}: {p}");
        }
    }
    let d = rsca_core::agent::AgentConfig::default();
    assert_eq!(
        v["calibration_steps"].as_u64(),
        Some(d.calibration_steps as u64)
    );
    assert!(
        v["total"]["warmup_s_max"].as_f64().unwrap() > 0.0,
        "{}",
        v["total"]
    );
    // Every lapse is sorted by the stall canary, which woke about every millisecond of the
    // paced run (3 s) at a small fraction of a core.
    let t = &v["total"];
    assert!(
        t["host_misses"].is_u64() && t["rsca_misses"].is_u64(),
        "{t}"
    );
    let canary = &v["canary"];
    assert!(canary["wakes"].as_u64().unwrap() > 1000, "{canary}");
    assert!(canary["cpu_share"].as_f64().unwrap() < 0.05, "{canary}");
    assert!(canary["max_oversleep_us"].is_u64(), "{canary}");
}

#[test]
fn demo_runs_the_calibration_window_before_the_paced_run() {
    let _one_at_a_time = exclusive();
    // Nominal calibration: after the 50 warm-up transitions and the fit, 200 decisions of
    // the calibration window (the L-layer acting, flagged warming up), all before the start
    // line; the paced 1.5 s are gated from their first tick.
    let o = demo(&[
        "--clients",
        "2",
        "--seconds",
        "1.5",
        "--signal",
        "surprise",
        "--calibration",
        "nominal",
        "--calibration-steps",
        "200",
        "--json",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("then a calibration window of 200 decisions"),
        "{err}"
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["calibration_steps"], 200);
    assert_eq!(v["gate"]["calibration"], "nominal");
    for c in v["clients"].as_array().unwrap() {
        let steps = check_phases(&c["phases"]);
        let decisions = c["decisions"].as_u64().unwrap();
        let warmup = c["warmup_decisions"].as_u64().unwrap();
        // At least the window's 200 recorded transitions and the warm-up's 50 (less one
        // unrecorded decision per episode start).
        assert!(warmup >= 240, "{c}");
        assert_eq!(steps.iter().sum::<u64>(), decisions - warmup, "{c}");
        assert!(steps.iter().all(|&n| n > 20), "{c}");
        assert!(c["error"].is_null(), "{c}");
    }
}

#[test]
fn demo_counts_the_baseline_gates_modes_in_every_phase() {
    let _one_at_a_time = exclusive();
    // Deterministic gates: always-fast never plans; always-slow plans (unless a deadline
    // leaves no room for one CEM iteration, hence > 0 rather than 1).
    for (gate, fast) in [("always-fast", true), ("always-slow", false)] {
        let o = demo(&[
            "--clients",
            "1",
            "--seconds",
            "1.5",
            "--gate",
            gate,
            "--shift",
            "force=2",
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["shift"]["knob"], "force");
        assert_eq!(v["shift"]["shifted"].as_f64(), Some(20.0));
        let p = &v["total"]["phases"];
        let steps = check_phases(p);
        for (i, name) in ["nominal", "shifted", "back"].into_iter().enumerate() {
            if steps[i] > 0 {
                let share = p[name]["slow_share"].as_f64().unwrap();
                assert!(if fast { share == 0.0 } else { share > 0.0 }, "{gate}: {p}");
            }
        }
    }
}

#[test]
fn bad_demo_flags_are_clear_errors() {
    for (args, needles) in [
        (
            vec!["--shift", "wind=2"],
            vec!["unknown knob", "gravity, force"],
        ),
        (vec!["--shift", "gravity=0"], vec!["multiplier", "> 0"]),
        (vec!["--shift", "gravity=fast"], vec!["bad multiplier"]),
        (vec!["--shift", "gravity"], vec!["KNOB=MULTIPLIER"]),
        (
            vec!["--signal", "variance"],
            vec!["variance", "disagreement, surprise, combined"],
        ),
        (vec!["--calibration", "global"], vec!["none, nominal"]),
        (vec!["--quantile", "1.5"], vec!["quantile"]),
        (vec!["--gate", "oracle"], vec!["unknown --gate"]),
        (vec!["--g-max", "15"], vec!["--g-max"]),
        (
            vec!["--calibration-steps", "2000000"],
            vec!["calibration_steps", "1000000"],
        ),
        (
            vec!["--calibration-steps=-1"],
            vec!["invalid value", "--calibration-steps"],
        ),
        (vec!["--warmup", "0"], vec!["--warmup must be >= 1"]),
    ] {
        let o = rsca().arg("demo").args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&o.stderr);
        for n in needles {
            assert!(err.contains(n), "{args:?}: {err}");
        }
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    }
}

#[test]
fn bench_soak_json_reports_every_interval_and_the_rss() {
    let _one_at_a_time = exclusive();
    let v = json_of(&[
        "bench",
        "soak",
        "--json",
        "--clients",
        "2",
        "--minutes",
        "0.1",
        "--churn-s",
        "2",
        "--warmup",
        "50",
    ]);
    let iv = v["intervals"].as_array().unwrap();
    assert_eq!(iv.len(), 3);
    // Every interval: both clients opened a session and stepped at ~100 Hz.
    for r in iv {
        assert_eq!(r["sessions"], 2);
        assert!(r["steps"].as_u64().unwrap() > 200, "{r}");
        assert!(r["rtt_p50_us"].as_u64().unwrap() > 0);
    }
    assert_eq!(v["sessions_accepted"], 6);
    assert_eq!(v["sessions_opened"], 6);
    assert_eq!(v["errors"], 0, "{v}");
    assert_eq!(v["clients_lost"], 0);
    assert!(v["rss_end_kb"].as_u64().unwrap() > 0);
    assert!(v["rss_growth_pct"].as_f64().unwrap().is_finite());
    // Each lapse (a missed deadline, a late reply or both) is the host's or rsca's, once.
    let (mut host, mut rsca) = (0, 0);
    for r in iv {
        let (h, x) = (
            r["host_misses"].as_u64().unwrap(),
            r["rsca_misses"].as_u64().unwrap(),
        );
        let (m, l) = (
            r["deadline_misses"].as_u64().unwrap(),
            r["late_replies"].as_u64().unwrap(),
        );
        assert!(h + x >= m.max(l) && h + x <= m + l, "{r}");
        (host, rsca) = (host + h, rsca + x);
    }
    assert_eq!(v["host_misses"], host);
    assert_eq!(v["rsca_misses"], rsca);
    assert!(
        v["canary"]["wakes"].as_u64().unwrap() > 2000,
        "{}",
        v["canary"]
    );
}

#[test]
fn bench_capacity_json_sorts_each_trials_misses() {
    let _one_at_a_time = exclusive();
    let v = capacity_json(2, &[]);
    for gate in ["rsca_gate", "always_slow"] {
        let g = &v[gate];
        let trials = g["trials"].as_array().unwrap();
        assert_eq!(trials.len(), 1, "{g}");
        let t = &trials[0];
        assert_eq!(t["clients"], 2);
        let (h, x) = (
            t["host_misses"].as_u64().unwrap(),
            t["rsca_misses"].as_u64().unwrap(),
        );
        assert!(
            h + x <= t["deadline_misses_and_late_replies"].as_u64().unwrap(),
            "{t}"
        );
        assert_eq!(g["host_misses"], h);
        assert_eq!(g["rsca_misses"], x);
        // A trial is clean when rsca caused no lapse and no client failed.
        let clean = x == 0 && t["errors"] == 0;
        assert_eq!(g["max_clients"], if clean { 2 } else { 0 }, "{g}");
    }
}

#[test]
fn bench_capacity_shift_warms_up_first_and_reports_the_gate_per_phase() {
    let _one_at_a_time = exclusive();
    let v = capacity_json(3, &["--shift"]);
    assert_eq!(v["shift"], "gravity=10");
    for gate in ["rsca_gate", "always_slow"] {
        let t = &v[gate]["trials"][0];
        // Warmed up before the trial: every phase of it is gated (~100 decisions per client).
        for phase in ["nominal", "shifted", "back"] {
            let p = &t["phases"][phase];
            assert!(p["steps"].as_u64().unwrap() > 100, "{gate} {phase}: {t}");
        }
        for phase in ["nominal", "shifted", "back"] {
            let share = t["phases"][phase]["slow_share"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&share), "{gate} {phase}: {t}");
        }
    }
}

/// Runs `rsca ARGS`, which must succeed, and parses its stdout as one JSON object.
fn json_of(args: &[&str]) -> serde_json::Value {
    let o = rsca().args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

/// One `rsca bench capacity --json` trial per gate: 2 clients for `seconds`, 50 warm-up
/// transitions, plus `extra` flags.
fn capacity_json(seconds: u32, extra: &[&str]) -> serde_json::Value {
    let seconds = seconds.to_string();
    let mut args = vec![
        "bench",
        "capacity",
        "--json",
        "--clients",
        "2",
        "--seconds",
        &seconds,
        "--warmup",
        "50",
    ];
    args.extend_from_slice(extra);
    json_of(&args)
}

#[test]
fn bench_rogue_reports_both_phases_and_what_the_rogue_was_told() {
    let v = json_of(&[
        "bench",
        "rogue",
        "--json",
        "--clients",
        "2",
        "--seconds",
        "1",
        "--max-sessions",
        "6",
    ]);
    assert_eq!(v["worker_errors"], 0, "{v}");
    assert_eq!(
        v["rogue"]["sessions_held"], 4,
        "the free slots and no more: {v}"
    );
    assert!(
        v["rogue"]["refused"]["TooManySessions"].as_u64().unwrap() > 0,
        "{v}"
    );
    for phase in ["without_rogue", "with_rogue"] {
        // 2 clients at 100 Hz for 1 s each phase.
        let n = v[phase]["n"].as_u64().unwrap();
        assert!((150..=210).contains(&n), "{phase}: {v}");
        let (p50, p99) = (
            v[phase]["p50_us"].as_u64().unwrap(),
            v[phase]["p99_us"].as_u64().unwrap(),
        );
        assert!(p50 >= 1 && p99 >= p50, "{phase}: {v}");
    }
    let ratio = v["p99_ratio"].as_f64().unwrap();
    let want = v["with_rogue"]["p99_us"].as_f64().unwrap()
        / v["without_rogue"]["p99_us"].as_f64().unwrap();
    assert!((ratio - want).abs() < 1e-9, "{v}");
}

#[test]
fn experiment_ray_hands_the_command_to_the_python_driver() {
    let dir = tempfile::tempdir().unwrap();
    // A stand-in interpreter that records what it was asked to run.
    let fake = dir.path().join("python");
    let args_file = dir.path().join("args");
    std::fs::write(
        &fake,
        format!(
            "#!/bin/sh\nprintf '%s\\n' \"$@\" > '{}'\n",
            args_file.display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let o = rsca()
        .env("RSCA_PYTHON", &fake)
        .args([
            "experiment",
            "frozen",
            "--seeds",
            "2",
            "--quick",
            "--out",
            "res",
            "--paper-gate",
            "--signal",
            "surprise",
            "--selection",
            "threshold",
            "--threads",
            "2",
            "--ray",
            "auto",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = std::fs::read_to_string(&args_file).unwrap();
    let got: Vec<&str> = got.lines().collect();
    assert_eq!(
        got,
        [
            "-m",
            "rsca.ray",
            "experiment",
            "frozen",
            "--address",
            "auto",
            "--seeds",
            "2",
            "--quick",
            "--out",
            "res",
            "--cpus-per-unit",
            "2",
            "--paper-gate",
            "--signal",
            "surprise",
            "--selection",
            "threshold"
        ]
    );
    // `local` starts Ray in the driver: no address is passed.
    let o = rsca()
        .env("RSCA_PYTHON", &fake)
        .args(["experiment", "tau", "--ray", "local"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let got = std::fs::read_to_string(&args_file).unwrap();
    assert_eq!(
        got.lines().collect::<Vec<_>>(),
        ["-m", "rsca.ray", "experiment", "tau"]
    );
    // What it cannot hand over is a clear error.
    let o = rsca()
        .args(["experiment", "detection", "--ray", "auto"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not `detection`"));
    let o = rsca()
        .env("RSCA_PYTHON", dir.path().join("no-such-python"))
        .args(["experiment", "frozen", "--ray", "auto"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("RSCA_PYTHON"));
}

#[test]
fn bench_ipc_measures_only_the_strategies_asked_for_beside_its_raw_floor() {
    let v = json_of(&[
        "bench",
        "ipc",
        "--json",
        "--n",
        "300",
        "--only",
        "spin,hybrid",
        "--runs",
        "3",
    ]);
    let o = v.as_object().expect("an object");
    let mut keys: Vec<&str> = o.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(keys, ["hybrid", "spin"]);
    for (name, r) in o {
        assert_eq!(r["n"], 300, "{name}");
        let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{name}.{k}: {r}"));
        for k in [
            "p50_us",
            "raw_p50_us",
            "raw_protocol_sizes_p50_us",
            "echo_p50_us",
        ] {
            assert!(f(k) > 0.0, "{name}.{k} = {}", f(k));
        }
        assert!(
            f("p50_us") <= f("p99_us") && f("p99_us") <= f("p999_us"),
            "{r}"
        );
        // Each run's ratio is taken within the run; the figure is their median.
        let runs = r["runs"].as_array().expect("runs");
        assert_eq!(runs.len(), 3, "{name}");
        let mut ratios: Vec<f64> = runs
            .iter()
            .map(|run| {
                let g = |k: &str| run[k].as_f64().unwrap();
                assert!((g("ratio_to_raw") - g("p50_us") / g("raw_p50_us")).abs() < 1e-9);
                assert!(
                    (g("ratio_to_raw_protocol_sizes")
                        - g("p50_us") / g("raw_protocol_sizes_p50_us"))
                    .abs()
                        < 1e-9
                );
                g("ratio_to_raw")
            })
            .collect();
        ratios.sort_by(f64::total_cmp);
        assert_eq!(
            f("ratio_to_raw"),
            ratios[1],
            "{name}: the median run's ratio"
        );
        assert_eq!(
            (f("ratio_to_raw_min"), f("ratio_to_raw_max")),
            (ratios[0], ratios[2])
        );
    }
    let bad = rsca()
        .args(["bench", "ipc", "--only", "sleepy"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("sleepy"));
}
