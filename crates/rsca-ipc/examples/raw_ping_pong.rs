//! The latency floor: bare iceoryx2 publish-subscribe + events, 17 floats up, 6 floats down,
//! the same payloads as an rsca step, without the protocol.
//!
//! Two processes:
//!   Terminal 1: `cargo run --release -p rsca-ipc --example raw_ping_pong -- pong --instance demo`
//!   Terminal 2: `cargo run --release -p rsca-ipc --example raw_ping_pong -- ping --instance demo`
//! Two threads of one process: `… --example raw_ping_pong -- both`.
//!
//! Options: `--wait spin|block|hybrid` (default spin; both sides), `--iterations N` (10000).

use rsca_ipc::WaitStrategy;
use rsca_ipc::bench::{raw_ping, raw_ping_pong, raw_pong};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let args: Vec<String> = std::env::args().collect();
    let role = args.get(1).cloned().unwrap_or_else(|| "both".into());
    let instance = arg(&args, "--instance").unwrap_or_else(|| "default".into());
    let iterations: usize = arg(&args, "--iterations").map_or(Ok(10_000), |s| s.parse())?;
    let wait = match arg(&args, "--wait").as_deref() {
        None | Some("spin") => WaitStrategy::Spin,
        Some("block") => WaitStrategy::Block,
        Some("hybrid") => WaitStrategy::default(),
        Some(other) => return Err(format!("unknown wait strategy {other:?}").into()),
    };
    match role.as_str() {
        "pong" => {
            println!("pong ready");
            let n = raw_pong(&instance, wait)?;
            println!("pong answered {n}");
        }
        "ping" => println!("raw {wait:?} {}", raw_ping(&instance, iterations, wait)?),
        "both" => println!(
            "raw {wait:?} {}",
            raw_ping_pong(&instance, iterations, wait)?
        ),
        other => return Err(format!("role must be ping, pong or both, not {other:?}").into()),
    }
    Ok(())
}
