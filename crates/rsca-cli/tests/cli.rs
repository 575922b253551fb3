//! The `rsca` binary end to end: `sweep --quick` writes its directory and prints the table;
//! bad flags are clear errors; `bench --json` prints one JSON object of the documented shape.

use std::process::Command;

fn rsca() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rsca"))
}

#[test]
fn sweep_quick_writes_every_result_file() {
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

#[test]
fn demo_runs_clients_through_the_daemon_and_reports_the_gate() {
    let o = rsca()
        .args([
            "demo",
            "--clients",
            "3",
            "--seconds",
            "2",
            "--rate",
            "100",
            "--warmup",
            "50",
        ])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.contains("slow%") && out.contains("rtt p99"), "{out}");
    // Three client rows with ~200 paced steps each, and the daemon's summary.
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| {
            l.split_whitespace()
                .next()
                .is_some_and(|w| w.parse::<u32>().is_ok())
        })
        .collect();
    assert_eq!(rows.len(), 3, "{out}");
    for r in rows {
        let steps: u64 = r.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!((100..=220).contains(&steps), "{r}");
    }
    assert!(out.contains("daemon: 3 sessions"), "{out}");
}

#[test]
fn bench_soak_json_reports_every_interval_and_the_rss() {
    let o = rsca()
        .args([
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
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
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
    assert_eq!(v["errors"], 0);
    assert_eq!(v["clients_lost"], 0);
    assert!(v["rss_end_kb"].as_u64().unwrap() > 0);
    assert!(v["rss_growth_pct"].as_f64().unwrap().is_finite());
}
