//! The 3-minute version of `rsca bench chaos`: an `rsca serve` child, 8 client processes under
//! continuous faults (clients SIGKILLed, SIGSTOPped, restarted; the daemon SIGKILLed every
//! 60 s), through the built binary. Prints the report (`--nocapture`).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

#[test]
fn three_minutes_of_chaos_lose_no_checkpoint_and_hang_no_client() {
    let t0 = Instant::now();
    let out = Command::new(rsca_tests::rsca())
        .args(["bench", "chaos", "--minutes", "3", "--sessions", "8"])
        .args(["--daemon-kill-every-s", "60", "--json"])
        .stdin(Stdio::null())
        .output()
        .expect("run rsca bench chaos");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("chaos report ({:?}): {stdout}", t0.elapsed());
    let v: Value = stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no JSON report; stderr: {stderr}"));
    assert!(
        out.status.success(),
        "exit {:?}; stderr: {stderr}",
        out.status
    );
    let n = |k: &str| {
        v[k].as_u64()
            .unwrap_or_else(|| panic!("{k} missing in {v}"))
    };
    // 8 clients × 100 Hz × 180 s is 144,000; faults, warm-up fits and 2 shared cores take
    // their share (136,098 in the first run on a 2-core VM), half is the floor.
    assert!(n("decisions") > 72_000, "decisions {}", n("decisions"));
    assert_eq!(n("lost_checkpoints"), 0, "{}", v["checkpoints"]);
    assert_eq!(n("corrupted_checkpoints"), 0, "{}", v["checkpoints"]);
    assert_eq!(n("hangs"), 0, "{}", v["hang_details"]);
    assert!(n("sessions_resumed") > 0);
    assert!(n("sessions_fresh") >= 8, "fresh {}", n("sessions_fresh"));
    assert!(v["checkpoints"]["resumes_checked"].as_u64() > Some(0));
    let gens = v["daemon_generations"].as_array().expect("generations");
    assert!(gens.len() >= 2, "{gens:?}");
    for g in gens {
        assert!(g["peak_rss_kb"].as_u64() > Some(0), "{g}");
    }
    for kind in [
        "client_kill",
        "client_stop",
        "client_restart",
        "daemon_kill",
    ] {
        assert!(
            v["faults"][kind].as_u64() > Some(0),
            "no {kind}: {}",
            v["faults"]
        );
    }
    assert!(
        t0.elapsed() < Duration::from_secs(300),
        "took {:?}",
        t0.elapsed()
    );
}
