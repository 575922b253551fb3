//! Fault injection across real processes: clients killed mid-session over and over, the daemon
//! killed and restarted under named sessions, a checkpoint corrupted on disk, a client that
//! stops reading. Each run prints the figures it measured (`--nocapture`).

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::*;
use rand::{Rng, SeedableRng};
use rsca_envs::{CartPole, Env};
use rsca_ipc::{Client, ClientError, ClientOptions, CountersSubscriber, SessionId, WaitStrategy};

/// Child side: connect to `RSCA_FAULT_INSTANCE`, print `connected <id>`, step until an error.
#[test]
fn child_stepper() {
    let Ok(inst) = std::env::var("RSCA_FAULT_INSTANCE") else {
        return;
    };
    rsca_ipc::quiet_iceoryx2_log();
    let seed: u64 = std::env::var("RSCA_FAULT_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let mut c = connect(&inst, seed, Duration::from_secs(5));
    println!("connected {}", c.id());
    let mut env = CartPole::new();
    env.reset(Some(seed), &mut [0.0; 4]);
    loop {
        if let Err(e) = run(&mut c, &mut env, 50) {
            println!("error {e}");
            return;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn spawn_child(inst: &str, seed: u64) -> (Reaped, SessionId) {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_stepper",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("RSCA_FAULT_INSTANCE", inst)
        .env("RSCA_FAULT_SEED", seed.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let mut lines = BufReader::new(out).lines();
    let id = loop {
        let line = lines
            .next()
            .expect("the child printed nothing")
            .expect("child stdout");
        // libtest prints "test child_stepper ... " before the child's own output.
        if let Some((_, id)) = line.split_once("connected ") {
            break id.trim().parse::<SessionId>().expect("session id");
        }
    };
    (Reaped(child), id)
}

/// Steps `client` at ~200 Hz until `stop`; returns (steps, first error).
fn keep_stepping(
    client: &mut Client,
    seed: u64,
    stop: &AtomicBool,
) -> (usize, Option<ClientError>) {
    let mut env = CartPole::new();
    env.reset(Some(seed), &mut [0.0; 4]);
    let mut steps = 0;
    while !stop.load(Ordering::Relaxed) {
        match run(client, &mut env, 10) {
            Ok((n, _)) => steps += n,
            Err(e) => return (steps, Some(e)),
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    (steps, None)
}

fn quantile(v: &mut [Duration], q: f64) -> Duration {
    v.sort();
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn fifty_clients_killed_mid_session_while_eight_others_keep_stepping() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let counters = CountersSubscriber::new(&inst).unwrap();
    let mut others: Vec<Client> = (0..8)
        .map(|i| connect(&inst, 200 + i, Duration::from_secs(5)))
        .collect();
    let stop = AtomicBool::new(false);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let (results, cleanup) = std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        let hs: Vec<_> = others
            .iter_mut()
            .enumerate()
            .map(|(i, c)| {
                let stop = &stop;
                s.spawn(move || keep_stepping(c, 300 + i as u64, stop))
            })
            .collect();
        let mut cleanup = Vec::new();
        for k in 0..50u64 {
            let (mut child, id) = spawn_child(&inst, 1000 + k);
            // A random point of its session: 0–300 ms of stepping.
            std::thread::sleep(Duration::from_millis(rng.random_range(0..300)));
            let t_kill = Instant::now();
            signal(&child, "-KILL");
            let _ = child.wait();
            // Its session's last counters record says when the daemon let go of it.
            let gone = loop {
                let closed = std::iter::from_fn(|| counters.try_recv().unwrap())
                    .any(|c| c.session_id() == id && c.closed == 1);
                if closed {
                    break t_kill.elapsed();
                }
                assert!(
                    t_kill.elapsed() < Duration::from_secs(3),
                    "session {id} of killed client {k} still open after 3 s"
                );
                std::thread::sleep(Duration::from_millis(2));
            };
            assert!(
                gone <= Duration::from_secs(1),
                "kill {k}: cleanup took {gone:?}"
            );
            cleanup.push(gone);
            assert!(
                daemon.try_wait().unwrap().is_none(),
                "the daemon died at kill {k}"
            );
        }
        stop.store(true, Ordering::Relaxed);
        let r: Vec<_> = hs.into_iter().map(|h| h.join().unwrap()).collect();
        (r, cleanup)
    });
    for (i, (steps, err)) in results.iter().enumerate() {
        assert!(err.is_none(), "client {i} got {err:?}");
        assert!(*steps > 100, "client {i} made only {steps} steps");
    }
    let mut c = cleanup;
    eprintln!(
        "faults: 50 kills, 0 daemon crashes, 0 errors in 8 other clients ({} steps); cleanup p50 {:?} p99 {:?} max {:?}",
        results.iter().map(|r| r.0).sum::<usize>(),
        quantile(&mut c, 0.5),
        quantile(&mut c, 0.99),
        quantile(&mut c, 1.0)
    );
    drop(others);
    drop(counters);
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
    assert!(services_of(&inst).is_empty(), "{:?}", services_of(&inst));
}

#[test]
fn a_stalled_client_does_not_delay_the_others() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let (mut stalled, _) = spawn_child(&inst, 77);
    std::thread::sleep(Duration::from_millis(200));
    // The child stops mid-session (its requests and replies stay unread) for 2 s.
    signal(&stalled, "-STOP");
    let mut ours = connect(&inst, 78, Duration::from_secs(5));
    let mut env = CartPole::new();
    env.reset(Some(78), &mut [0.0; 4]);
    let t0 = Instant::now();
    let mut worst = Duration::ZERO;
    let mut steps = 0;
    while t0.elapsed() < Duration::from_secs(2) {
        let t = Instant::now();
        run(&mut ours, &mut env, 1).expect("the other client keeps working");
        worst = worst.max(t.elapsed());
        steps += 1;
    }
    signal(&stalled, "-CONT");
    // A 2 s stall would show as a 2 s round trip if the daemon waited on the stalled client.
    assert!(
        worst < Duration::from_millis(500),
        "worst round trip {worst:?}"
    );
    eprintln!(
        "faults: stalled client for 2 s; the other made {steps} steps, worst round trip {worst:?}"
    );
    // The stalled client resumes and is still served.
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        stalled.try_wait().unwrap().is_none(),
        "the stalled client failed after SIGCONT"
    );
    signal(&stalled, "-KILL");
    let _ = stalled.wait();
    drop(ours);
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn daemon_killed_under_named_sessions_then_restarted_resumes_each_from_its_checkpoint() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    let sessions = dir.path().join("sessions");
    let toml = format!("state_dir = {sessions:?}\ncheckpoint_every = 40\n");
    let mut daemon = serve_config(&inst, dir.path(), &toml);
    let specs: Vec<_> = (0..8u64)
        .map(|i| {
            let mut sp = deterministic_spec(40 + i);
            sp.name = Some(format!("robot-{i}"));
            sp
        })
        .collect();
    let timeout = Duration::from_secs(2);
    let mut clients: Vec<Client> = specs
        .iter()
        .map(|sp| connect_spec(&inst, sp, timeout))
        .collect();
    // All eight step until the daemon dies under them.
    let killed_at = std::sync::Mutex::new(None::<Instant>);
    let stop = AtomicBool::new(false);
    let outcomes = std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        let hs: Vec<_> = clients
            .iter_mut()
            .enumerate()
            .map(|(i, c)| {
                let (killed_at, stop) = (&killed_at, &stop);
                s.spawn(move || {
                    let (steps, err) = keep_stepping(c, 60 + i as u64, stop);
                    let at = killed_at.lock().unwrap().expect("an error before the kill");
                    (steps, err, at.elapsed())
                })
            })
            .collect();
        std::thread::sleep(Duration::from_millis(1500));
        *killed_at.lock().unwrap() = Some(Instant::now());
        signal(&daemon, "-KILL");
        let _ = daemon.wait();
        hs.into_iter()
            .map(|h| h.join().unwrap())
            .collect::<Vec<_>>()
    });
    for (i, (steps, err, after)) in outcomes.iter().enumerate() {
        assert!(*steps >= 40, "client {i}: {steps} steps before the kill");
        assert!(
            matches!(err, Some(ClientError::DaemonUnavailable { .. })),
            "client {i}: {err:?}"
        );
        assert!(
            *after <= timeout + Duration::from_secs(1),
            "client {i} waited {after:?}"
        );
    }
    drop(clients);

    // The kill may land inside a save, between moving `<name>.ckpt` to `.prev` and renaming the
    // new file into place: that session has no current file and must resume from the previous
    // one. Of the others, one has its current file corrupted on disk and must do the same.
    let store = rsca_daemon::checkpoint::Store::open(&sessions).unwrap();
    let mid_save: Vec<bool> = (0..8)
        .map(|i| !store.path(&format!("robot-{i}")).exists())
        .collect();
    let victim = (0..8)
        .rev()
        .find(|&i| !mid_save[i])
        .expect("at least one session between saves");
    let victim_name = format!("robot-{victim}");
    let newest = store.load(&victim_name).unwrap().0;
    let p = store.path(&victim_name);
    let mut bytes = std::fs::read(&p).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&p, &bytes).unwrap();
    let saved: Vec<_> = (0..8)
        .map(|i| {
            let (c, src) = store.load(&format!("robot-{i}")).unwrap();
            let want = if i == victim || mid_save[i] {
                rsca_daemon::checkpoint::Source::Previous
            } else {
                rsca_daemon::checkpoint::Source::Current
            };
            assert_eq!(src, want, "robot-{i}");
            c
        })
        .collect();
    assert!(saved[victim].state.counters.decisions < newest.state.counters.decisions);

    // Restart: each named session resumes from exactly that checkpoint.
    let mut daemon = serve_config(&inst, dir.path(), &toml);
    let trainer = rsca_daemon::trainer::Trainer::start(1, 4).unwrap();
    for (i, sp) in specs.iter().enumerate() {
        let mut resumed = sp.clone();
        resumed.resume = rsca_ipc::Resume::Must;
        let mut client = connect_spec(&inst, &resumed, Duration::from_secs(10));
        let remote = drive(90 + i as u64, 120, &mut |o, r, te, tr, re| {
            remote_step(&mut client, o, r, te, tr, re)
        });
        client.close().unwrap();
        let settings = rsca_daemon::daemon::settings_from_spec(
            sp,
            &rsca_daemon::config::DaemonConfig::default(),
        )
        .unwrap();
        let mut twin = rsca_daemon::session::Session::resume(
            settings,
            &rsca_daemon::group::Groups::new(),
            saved[i].state.clone(),
        )
        .unwrap();
        assert!(
            twin.agent().snapshot() == saved[i].state,
            "restore is not bit-identical"
        );
        let here = drive(90 + i as u64, 120, &mut |o, r, te, tr, re| {
            local_step(&mut twin, &trainer, o, r, te, tr, re)
        });
        assert_eq!(remote, here, "robot-{i}: decisions after resume differ");
        // The daemon's closing checkpoint is the twin's state, bit for bit.
        let after = checkpoint_at(
            &store,
            &format!("robot-{i}"),
            twin.agent().counters().decisions,
        );
        assert!(
            after.state == twin.agent().snapshot(),
            "robot-{i}: checkpoint after resume"
        );
    }
    eprintln!(
        "faults: daemon SIGKILLed under 8 named sessions: 8 typed errors, 8 resumed bit-identical \
         (1 from its previous checkpoint after corruption, {} killed mid-save), 0 lost",
        mid_save.iter().filter(|&&m| m).count()
    );
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn a_client_timeout_is_typed_and_bounded_when_no_daemon_answers() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let t = Instant::now();
    let r = Client::connect(
        &inst,
        &spec(1),
        ClientOptions {
            wait: WaitStrategy::Block,
            timeout: Duration::from_millis(300),
        },
    );
    assert!(
        matches!(r, Err(ClientError::DaemonUnavailable { .. })),
        "{:?}",
        r.map(|c| c.id())
    );
    assert!(t.elapsed() < Duration::from_secs(2));
}
