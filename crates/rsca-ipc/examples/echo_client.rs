//! A client of the rsca protocol in its own process: one session of 17-float observations and
//! 6-float actions against a daemon (or `echo_server`), printing the round-trip latency.
//!
//! Terminal 1: `cargo run --release -p rsca-ipc --example echo_server -- --instance demo`
//! Terminal 2: `cargo run --release -p rsca-ipc --example echo_client -- --instance demo`
//!
//! Options: `--instance NAME` (default `default`), `--steps N` (default 10000),
//! `--wait spin|block|hybrid` (default hybrid). Prints `ok steps=N …` and exits 0 on success.

use std::time::{Duration, Instant};

use rsca_ipc::bench::{BENCH_OBS, LatencyStats, bench_spec};
use rsca_ipc::{Client, ClientOptions, WaitStrategy};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let args: Vec<String> = std::env::args().collect();
    let instance = arg(&args, "--instance").unwrap_or_else(|| "default".into());
    let steps: usize = arg(&args, "--steps").map_or(Ok(10_000), |s| s.parse())?;
    let wait = match arg(&args, "--wait").as_deref() {
        None | Some("hybrid") => WaitStrategy::default(),
        Some("spin") => WaitStrategy::Spin,
        Some("block") => WaitStrategy::Block,
        Some(other) => return Err(format!("unknown wait strategy {other:?}").into()),
    };
    let opts = ClientOptions {
        wait,
        timeout: Duration::from_secs(5),
    };
    let mut client = Client::connect(&instance, &bench_spec(), opts)?;
    println!("connected session={}", client.id());
    let mut obs = [0.5f32; BENCH_OBS];
    client.reset(&obs, None)?;
    let mut nanos = Vec::with_capacity(steps);
    for i in 0..steps {
        obs[0] = i as f32;
        let t = Instant::now();
        let r = client.step(&obs, 1.0, false, false, None, Some(1.0))?;
        nanos.push(t.elapsed().as_nanos() as u64);
        if r.action.first() != Some(&(i as f32)) {
            return Err(format!("step {i}: reply does not answer this step").into());
        }
    }
    client.close()?;
    println!(
        "ok steps={steps} wait={wait:?} {}",
        LatencyStats::from_nanos(&mut nanos)
    );
    Ok(())
}
