//! One run comparing the rsca client's round trip with the bare iceoryx2 floor, in two threads
//! of this process (17 floats up, 6 down): both sides spinning, then both blocking, then the
//! client's default hybrid wait.
//!
//! `cargo run --release -p rsca-ipc --example latency -- --iterations 20000`
//!
//! Prints one line per configuration with p50/p99 and the ratio of the echo p50 to the raw p50.

use rsca_ipc::WaitStrategy;
use rsca_ipc::bench::{LatencyStats, echo_round_trips, raw_ping_pong};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn line(what: &str, s: &LatencyStats, raw: &LatencyStats) {
    println!(
        "{what:<34} p50 {:>8.2} us  p99 {:>8.2} us  max {:>8.1} us  ratio_to_raw(p50) {:.2}",
        s.p50_us,
        s.p99_us,
        s.max_us,
        s.p50_us / raw.p50_us
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let args: Vec<String> = std::env::args().collect();
    let n: usize = arg(&args, "--iterations").map_or(Ok(20_000), |s| s.parse())?;
    let pid = std::process::id();
    let spin = WaitStrategy::Spin;
    let block = WaitStrategy::Block;
    let hybrid = WaitStrategy::default();

    let raw_spin = raw_ping_pong(&format!("lat{pid}rs"), n, spin)?;
    line("raw iceoryx2, both spin", &raw_spin, &raw_spin);
    let echo_spin = echo_round_trips(&format!("lat{pid}es"), n, spin, spin)?;
    line("rsca echo, both spin", &echo_spin, &raw_spin);
    let echo_hybrid_spin = echo_round_trips(&format!("lat{pid}eh"), n, hybrid, spin)?;
    line(
        "rsca echo, client hybrid/srv spin",
        &echo_hybrid_spin,
        &raw_spin,
    );

    let raw_block = raw_ping_pong(&format!("lat{pid}rb"), n, block)?;
    line("raw iceoryx2, both block", &raw_block, &raw_block);
    let echo_block = echo_round_trips(&format!("lat{pid}eb"), n, block, block)?;
    line("rsca echo, both block", &echo_block, &raw_block);
    let echo_hybrid = echo_round_trips(&format!("lat{pid}ehb"), n, hybrid, block)?;
    line(
        "rsca echo, client hybrid/srv block",
        &echo_hybrid,
        &raw_block,
    );
    Ok(())
}
