//! Rogue clients against the real `rsca serve`: one that floods hellos until the daemon is
//! full, and one process that opens more sessions than `max_sessions_per_client` allows. Each
//! gets a typed REJECTED, and the sessions beside them keep being answered.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::{
    StopOnDrop, connect, connect_once_free, instance, run, serve_config, signal, wait_exit,
};
use rsca_envs::{CartPole, Env};
use rsca_ipc::{Client, ClientError, ClientOptions, ErrorCode};

/// Child side: connect to `RSCA_ROGUE_INSTANCE`, step 20 times, print `stepped`.
#[test]
fn child_client() {
    let Ok(inst) = std::env::var("RSCA_ROGUE_INSTANCE") else {
        return;
    };
    rsca_ipc::quiet_iceoryx2_log();
    let mut c = connect(&inst, 7, Duration::from_secs(5));
    let mut env = CartPole::new();
    env.reset(Some(7), &mut [0.0; 4]);
    run(&mut c, &mut env, 20).expect("the child's session serves");
    c.close().expect("close");
    println!("stepped");
}

#[test]
fn a_client_flooding_hellos_is_refused_once_the_daemon_is_full_and_the_other_sessions_are_unharmed()
{
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    let mut daemon = serve_config(&inst, dir.path(), "max_sessions = 6\n");
    let mut workers: Vec<Client> = (0..2)
        .map(|i| connect(&inst, i + 1, Duration::from_secs(5)))
        .collect();
    let stop = AtomicBool::new(false);
    let (held, refused, messages) = std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        let steppers: Vec<_> = workers
            .iter_mut()
            .enumerate()
            .map(|(i, w)| {
                let stop = &stop;
                s.spawn(move || {
                    let mut env = CartPole::new();
                    env.reset(Some(i as u64), &mut [0.0; 4]);
                    let mut steps = 0;
                    while !stop.load(Ordering::Acquire) {
                        run(w, &mut env, 20).expect("a worker's session is unharmed");
                        steps += 20;
                        std::thread::sleep(Duration::from_millis(2));
                    }
                    steps
                })
            })
            .collect();
        // The rogue: hellos in a loop for 2 s, keeping every session it gets.
        let mut held = Vec::new();
        let mut refused = 0;
        let mut messages = Vec::new();
        let t0 = Instant::now();
        let mut seed = 100;
        while t0.elapsed() < Duration::from_secs(2) {
            seed += 1;
            match Client::connect(&inst, &common::spec(seed), ClientOptions::default()) {
                Ok(c) => held.push(c),
                Err(ClientError::Rejected { code, message }) => {
                    assert_eq!(code, ErrorCode::TooManySessions, "{message}");
                    refused += 1;
                    messages.push(message);
                }
                Err(e) => panic!("the rogue got an untyped error: {e}"),
            }
        }
        stop.store(true, Ordering::Release);
        for h in steppers {
            assert!(h.join().expect("worker") > 0, "every worker stepped");
        }
        (held, refused, messages)
    });
    assert_eq!(held.len(), 4, "the rogue gets the free slots and no more");
    assert!(refused > 0, "the full daemon refused the rogue");
    assert!(
        messages
            .iter()
            .all(|m| m.contains("the daemon hosts 6 sessions")),
        "{messages:?}"
    );
    // The workers still serve, and once the rogue is gone its slots are free again.
    for (i, w) in workers.iter_mut().enumerate() {
        let mut env = CartPole::new();
        env.reset(Some(10 + i as u64), &mut [0.0; 4]);
        run(w, &mut env, 20).expect("after the flood");
    }
    drop(held);
    let again = connect_once_free(
        &inst,
        &common::spec(99),
        ErrorCode::TooManySessions,
        Duration::from_secs(5),
    );
    again.close().unwrap();
    for w in workers {
        w.close().unwrap();
    }
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn max_sessions_per_client_counts_one_client_process_and_leaves_another_process_its_sessions() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    let mut daemon = serve_config(
        &inst,
        dir.path(),
        "max_sessions = 8\nmax_sessions_per_client = 2\n",
    );
    let mut mine: Vec<Client> = (0..2)
        .map(|i| connect(&inst, i + 1, Duration::from_secs(5)))
        .collect();
    // Separate nodes of one process: still one client.
    match Client::connect(&inst, &common::spec(3), ClientOptions::default()) {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, ErrorCode::ClientSessionLimit);
            let pid = std::process::id();
            assert!(
                message.contains(&format!(
                    "client process {pid} holds 2 sessions, the limit per client is 2"
                )),
                "{message}"
            );
        }
        r => panic!("a third session of one process: {:?}", r.map(|c| c.id())),
    }
    // Another process is another client.
    let mut child = common::Reaped(
        Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "child_client",
                "--nocapture",
                "--test-threads",
                "1",
            ])
            .env("RSCA_ROGUE_INSTANCE", &inst)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let out = child.stdout.take().unwrap();
    // Read to the end: a pipe closed early would fail the child's last prints.
    let lines: Vec<String> = BufReader::new(out).lines().map_while(Result::ok).collect();
    let stepped = lines.iter().any(|l| l.contains("stepped"));
    assert!(stepped, "the other process's session was served");
    assert!(wait_exit(&mut child, Duration::from_secs(10)).is_some_and(|s| s.success()));
    // Our sessions were unharmed, and closing one frees a slot of ours.
    for (i, c) in mine.iter_mut().enumerate() {
        let mut env = CartPole::new();
        env.reset(Some(i as u64), &mut [0.0; 4]);
        run(c, &mut env, 20).expect("our sessions serve");
    }
    mine.pop().unwrap().close().unwrap();
    let third = connect_once_free(
        &inst,
        &common::spec(4),
        ErrorCode::ClientSessionLimit,
        Duration::from_secs(5),
    );
    third.close().unwrap();
    for c in mine {
        c.close().unwrap();
    }
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}
