//! The examples as real processes: an echo server and a client in two processes, a killed
//! daemon (found through iceoryx2's dead-node cleanup), a killed client.

mod common;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rsca_ipc::bench::{BENCH_OBS, bench_spec};
use rsca_ipc::{Client, ClientError, ClientOptions, Server, ServerOptions, WaitStrategy};

/// Where cargo put this package's examples (built by `cargo test -p rsca-ipc`).
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    let dir = exe
        .parent()
        .and_then(|p| p.parent())
        .expect("target profile dir")
        .join("examples");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo test -p rsca-ipc` (which builds the examples)",
        path.display()
    );
    path
}

/// Spawns an example with piped stdout; returns it and a channel of its stdout lines.
fn spawn(name: &str, args: &[&str]) -> (Child, mpsc::Receiver<String>) {
    let mut child = Command::new(example(name))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn example");
    let out = child.stdout.take().expect("stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

fn expect_line(rx: &mpsc::Receiver<String>, prefix: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(l) if l.starts_with(prefix) => return l,
            Ok(_) => {}
            Err(e) => panic!("no line starting with {prefix:?}: {e}"),
        }
    }
}

fn wait_exit(child: &mut Child, within: Duration) -> std::process::ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            return s;
        }
        if t.elapsed() > within {
            let _ = child.kill();
            panic!("process did not exit within {within:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn echo_examples_across_processes_and_a_killed_daemon() {
    let inst = common::instance();
    let (mut server, server_out) = spawn(
        "echo_server",
        &["--instance", &inst, "--seconds", "60", "--wait", "block"],
    );
    expect_line(&server_out, "ready");

    let (mut client, client_out) = spawn(
        "echo_client",
        &["--instance", &inst, "--steps", "300", "--wait", "block"],
    );
    let ok = expect_line(&client_out, "ok steps=300");
    assert!(ok.contains("p50="), "{ok}");
    assert!(wait_exit(&mut client, Duration::from_secs(20)).success());

    // A session of this process with the server process, then SIGKILL the server.
    let opts = ClientOptions {
        wait: WaitStrategy::Block,
        timeout: Duration::from_secs(3),
    };
    let mut c = Client::connect(&inst, &bench_spec(), opts).expect("connect");
    c.reset(&[0.0; BENCH_OBS], None).expect("reset");
    c.step(&[1.0; BENCH_OBS], 0.0, false, false, None, None)
        .expect("step");
    server.kill().expect("kill");
    wait_exit(&mut server, Duration::from_secs(5));
    let t = Instant::now();
    let r = c
        .step(&[2.0; BENCH_OBS], 0.0, false, false, None, None)
        .map(|_| ());
    assert!(
        matches!(r, Err(ClientError::DaemonUnavailable { .. })),
        "{r:?}"
    );
    assert!(t.elapsed() < Duration::from_secs(3), "{:?}", t.elapsed());
    drop(c);

    // The dead daemon's resources are gone; a new daemon can serve the instance.
    let again = Server::new(&inst, ServerOptions::default()).expect("restart");
    drop(again);
    common::assert_clean(&inst);
}

#[test]
fn a_killed_client_process_is_reported_lost() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Block);
    let (mut client, out) = spawn(
        "echo_client",
        &[
            "--instance",
            &inst,
            "--steps",
            "100000000",
            "--wait",
            "block",
        ],
    );
    expect_line(&out, "connected");
    std::thread::sleep(Duration::from_millis(100));
    client.kill().expect("kill");
    wait_exit(&mut client, Duration::from_secs(5));
    // The echo daemon runs the dead-node cleanup every 100 ms.
    std::thread::sleep(Duration::from_millis(600));
    let stats = daemon.stop();
    assert_eq!(stats.accepted, 1);
    assert_eq!(stats.lost, 1);
    assert!(stats.decisions > 10, "{stats:?}");
    common::assert_clean(&inst);
}
