//! An echo stand-in for the rsca daemon, in its own process: answers every step with the first
//! observation floats as the action.
//!
//! Terminal 1: `cargo run --release -p rsca-ipc --example echo_server -- --instance demo`
//! Terminal 2: `cargo run --release -p rsca-ipc --example echo_client -- --instance demo`
//!
//! Options: `--instance NAME` (default `default`), `--wait spin|block|hybrid` (default block),
//! `--seconds N` (stop after N seconds; default: until Ctrl-C). Prints `ready` once serving
//! and a summary line on exit.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use rsca_ipc::bench::echo_server;
use rsca_ipc::{Server, ServerOptions, WaitStrategy};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn parse_wait(s: &str) -> Result<WaitStrategy, String> {
    match s {
        "spin" => Ok(WaitStrategy::Spin),
        "block" => Ok(WaitStrategy::Block),
        "hybrid" => Ok(WaitStrategy::default()),
        other => Err(format!(
            "unknown wait strategy {other:?} (spin|block|hybrid)"
        )),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let args: Vec<String> = std::env::args().collect();
    let instance = arg(&args, "--instance").unwrap_or_else(|| "default".into());
    let wait = parse_wait(&arg(&args, "--wait").unwrap_or_else(|| "block".into()))?;
    let seconds: Option<u64> = arg(&args, "--seconds").map(|s| s.parse()).transpose()?;
    let mut server = Server::new(&instance, ServerOptions::default())?;
    let stop = Arc::new(AtomicBool::new(false));
    if let Some(s) = seconds {
        let stop = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(s));
            stop.store(true, Ordering::Release);
        });
    }
    println!("ready instance={instance} wait={wait:?}");
    let stats = echo_server(&mut server, wait, &stop)?;
    println!(
        "served accepted={} rejected={} decisions={} errors={} lost={}",
        stats.accepted, stats.rejected, stats.decisions, stats.errors, stats.lost
    );
    Ok(())
}
