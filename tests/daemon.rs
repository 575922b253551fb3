//! The daemon across real processes: `rsca serve` spawned here, clients in this process and in
//! child processes, signals sent with `kill`.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use rsca_core::gate::GateKind;
use rsca_core::uncertainty::{Calibration, Signal};
use rsca_envs::{CartPole, Env};
use rsca_ipc::{Client, ClientError, ClientOptions, Resume};

#[test]
fn serve_round_trip_then_sigterm_tells_clients_and_exits_clean() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let mut client = connect(&inst, 1, Duration::from_secs(5));
    let mut env = CartPole::new();
    env.reset(Some(3), &mut [0.0; 4]);
    // Past the warm-up (100 transitions): the ensemble is fitted in the background meanwhile.
    run(&mut client, &mut env, 600).expect("600 steps through the daemon");
    signal(&daemon, "-TERM");
    let status =
        wait_exit(&mut daemon, Duration::from_secs(10)).expect("daemon exits after SIGTERM");
    assert!(status.success(), "exit status {status:?}");
    // The client hears about it instead of hanging.
    let t0 = Instant::now();
    let err = run(&mut client, &mut env, 10).expect_err("daemon is gone");
    assert!(t0.elapsed() < Duration::from_secs(6));
    assert!(
        matches!(
            err,
            ClientError::DaemonUnavailable { .. } | ClientError::Rejected { .. }
        ),
        "{err:?}"
    );
    drop(client);
    for _ in 0..100 {
        if services_of(&inst).is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        services_of(&inst).is_empty(),
        "stale: {:?}",
        services_of(&inst)
    );
}

#[test]
fn sigkill_daemon_gives_daemon_unavailable_then_a_restart_serves() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let mut client = connect(&inst, 2, Duration::from_secs(2));
    let mut env = CartPole::new();
    env.reset(Some(4), &mut [0.0; 4]);
    run(&mut client, &mut env, 50).unwrap();
    signal(&daemon, "-KILL");
    let _ = daemon.wait();
    let t0 = Instant::now();
    let err = run(&mut client, &mut env, 10).expect_err("daemon was killed");
    assert!(
        t0.elapsed() < Duration::from_secs(4),
        "took {:?}",
        t0.elapsed()
    );
    assert!(
        matches!(err, ClientError::DaemonUnavailable { .. }),
        "{err:?}"
    );
    drop(client);
    // A new daemon cleans up after the dead one and serves.
    let mut again = serve(&inst);
    let mut c2 = connect(&inst, 3, Duration::from_secs(5));
    run(&mut c2, &mut env, 200).expect("the restarted daemon serves");
    drop(c2);
    signal(&again, "-TERM");
    assert!(wait_exit(&mut again, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

/// Child side of `a_killed_client_does_not_harm_the_others` (runs only when spawned by it).
#[test]
fn child_client_loop() {
    let Ok(inst) = std::env::var("RSCA_TEST_CHILD_INSTANCE") else {
        return;
    };
    rsca_ipc::quiet_iceoryx2_log();
    let mut client = connect(&inst, 9, Duration::from_secs(5));
    let mut env = CartPole::new();
    env.reset(Some(9), &mut [0.0; 4]);
    println!("child connected");
    loop {
        if run(&mut client, &mut env, 1000).is_err() {
            return;
        }
    }
}

#[test]
fn a_killed_client_does_not_harm_the_others() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let mut ours = connect(&inst, 4, Duration::from_secs(5));
    let mut env = CartPole::new();
    env.reset(Some(5), &mut [0.0; 4]);
    run(&mut ours, &mut env, 100).unwrap();
    let mut child = Reaped(
        Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "child_client_loop", "--nocapture"])
            .env("RSCA_TEST_CHILD_INSTANCE", &inst)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // Let the child step a while alongside us, then kill it mid-session.
    run(&mut ours, &mut env, 500).unwrap();
    signal(&child, "-KILL");
    let _ = child.wait();
    // We keep stepping without an error.
    run(&mut ours, &mut env, 1000).expect("the other client is unaffected");
    drop(ours);
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

/// Child side of `sixteen_concurrent_client_processes…`: 300 checked steps, then "ok".
#[test]
fn child_client_steps() {
    let Ok(inst) = std::env::var("RSCA_TEST_STEPS_INSTANCE") else {
        return;
    };
    rsca_ipc::quiet_iceoryx2_log();
    let seed: u64 = std::env::var("RSCA_TEST_SEED").unwrap().parse().unwrap();
    let mut c = connect(&inst, seed, Duration::from_secs(10));
    let mut env = CartPole::new();
    env.reset(Some(seed), &mut [0.0; 4]);
    let (n, _) = run(&mut c, &mut env, 300).expect("client steps");
    c.close().expect("close");
    println!("ok {n}");
}

#[test]
fn sixteen_concurrent_client_processes_get_their_own_replies_in_order() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let children: Vec<Child> = (0..16u64)
        .map(|i| {
            Command::new(std::env::current_exe().unwrap())
                .args(["--exact", "child_client_steps", "--nocapture"])
                .env("RSCA_TEST_STEPS_INSTANCE", &inst)
                .env("RSCA_TEST_SEED", (100 + i).to_string())
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let out = c.wait_with_output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && text.contains("ok 300"),
            "child: {text}"
        );
    }
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn decisions_through_the_daemon_equal_the_in_process_agent() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let sp = deterministic_spec(7);
    let mut client = connect_spec(&inst, &sp, Duration::from_secs(10));
    let remote = drive(11, 400, &mut |o, r, te, tr, re| {
        remote_step(&mut client, o, r, te, tr, re)
    });
    let trainer = rsca_daemon::trainer::Trainer::start(1, 4).unwrap();
    let mut local = local_session(&sp);
    let here = drive(11, 400, &mut |o, r, te, tr, re| {
        local_step(&mut local, &trainer, o, r, te, tr, re)
    });
    assert!(
        remote.iter().filter(|r| r.1).count() > 5,
        "the H-layer should act sometimes"
    );
    assert!(
        remote.iter().filter(|r| !r.1).count() > 5,
        "and the L-layer too"
    );
    assert_eq!(remote, here);
    drop(client);
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn a_named_session_resumes_from_its_checkpoint_as_if_never_interrupted() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let state = tempfile::tempdir().unwrap();
    let start = || serve_checkpointing(&inst, state.path());
    let mut daemon = start();
    let mut sp = deterministic_spec(8);
    sp.name = Some("pole-1".into());
    // Phase 1 on the daemon, then CLOSE (the last checkpoint).
    let mut client = connect_spec(&inst, &sp, Duration::from_secs(10));
    let _ = drive(21, 250, &mut |o, r, te, tr, re| {
        remote_step(&mut client, o, r, te, tr, re)
    });
    client.close().unwrap();
    // Right after CLOSED the name is free and its checkpoint on disk: resume at once, no retry.
    let mut again = sp.clone();
    again.resume = Resume::Must;
    let c =
        Client::connect(&inst, &again, ClientOptions::default()).expect("resume right after close");
    assert!(
        c.resumed(),
        "ACCEPTED says the session continues its checkpoint"
    );
    // ...and while it lives, a second session may not take the name.
    match Client::connect(&inst, &sp, ClientOptions::default()) {
        Err(ClientError::Rejected { message, .. }) => {
            assert!(message.contains("already live"), "{message}")
        }
        r => panic!("a duplicate name was accepted: {:?}", r.map(|c| c.id())),
    }
    c.close().unwrap();
    // A second live session may not take the same name, and resume needs a checkpoint.
    let mut other = sp.clone();
    other.name = Some("never-saved".into());
    other.resume = Resume::Must;
    match Client::connect(&inst, &other, ClientOptions::default()) {
        Err(ClientError::Rejected { message, .. }) => {
            assert!(message.contains("no checkpoint"), "{message}")
        }
        r => panic!("resume of an unknown name: {:?}", r.map(|c| c.id())),
    }
    // The daemon restarts between the phases: only the checkpoint carries the session.
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
    let mut daemon = start();
    let mut resumed = sp.clone();
    resumed.resume = Resume::Must;
    let mut client = connect_spec(&inst, &resumed, Duration::from_secs(10));
    let remote = drive(22, 200, &mut |o, r, te, tr, re| {
        remote_step(&mut client, o, r, te, tr, re)
    });
    client.close().unwrap();

    // The same two phases in one uninterrupted in-process session.
    let trainer = rsca_daemon::trainer::Trainer::start(1, 4).unwrap();
    let (here, local) = uninterrupted(&sp, &trainer);
    let store = rsca_daemon::checkpoint::Store::open(state.path().join("sessions")).unwrap();
    // The checkpoint written at the second CLOSE holds the whole history.
    let saved = checkpoint_at(&store, "pole-1", local.agent().counters().decisions);
    assert!(remote.iter().any(|r| r.1) && remote.iter().any(|r| !r.1));
    assert_eq!(
        remote, here,
        "resumed decisions differ from the uninterrupted run"
    );
    // Bit-identical weights, buffer, gate and streams.
    let mine = local.agent().snapshot();
    let (a, b) = (&saved.state, &mine);
    assert!(a.ensemble == b.ensemble, "ensemble differs");
    assert!(a.replay == b.replay, "replay differs");
    assert!(a.gate == b.gate, "gate differs");
    assert!(a.planner == b.planner, "planner warm start differs");
    assert!(a.rngs == b.rngs, "random streams differ");
    assert!(a.config == b.config, "config differs");
    assert!(a.policy == b.policy, "policy differs");
    assert_eq!(
        (
            a.prev_obs.clone(),
            a.prev_action.clone(),
            a.in_episode,
            a.planned_last_step
        ),
        (
            b.prev_obs.clone(),
            b.prev_action.clone(),
            b.in_episode,
            b.planned_last_step
        )
    );
    assert_eq!(
        (
            a.last_signal,
            a.last_surprise,
            a.lar_decays,
            a.pending,
            a.counters
        ),
        (
            b.last_signal,
            b.last_surprise,
            b.lar_decays,
            b.pending,
            b.counters
        )
    );
    assert_eq!(
        saved.state.counters.decisions,
        local.agent().counters().decisions
    );
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));

    // `rsca sessions` lists, shows and removes it.
    let sessions = |args: &[&str]| {
        let o = Command::new(rsca_tests::rsca())
            .arg("sessions")
            .args(args)
            .arg("--state-dir")
            .arg(state.path().join("sessions"))
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stdout).into_owned(),
        )
    };
    let (ok, ls) = sessions(&["ls"]);
    let steps = saved.state.counters.steps.to_string();
    assert!(
        ok && ls.contains("pole-1") && ls.contains(&steps) && ls.contains(" ok"),
        "{ls}"
    );
    let (ok, show) = sessions(&["show", "pole-1"]);
    assert!(ok && show.contains("fitted true"), "{show}");
    // The gate input it was opened with, and the nominal reference its warm-up fit measured.
    let g = &sp.gate;
    let input = format!(
        "signal {} · calibration {} · q {}",
        g.signal.name(),
        g.calibration.name(),
        g.quantile
    );
    assert!(show.contains(&input), "{input:?} not in:\n{show}");
    let reference = saved
        .state
        .ensemble
        .reference()
        .expect("fitted, so calibrated");
    assert!(
        show.contains(&format!(
            "reference       {} held-out nominal transitions",
            reference.transitions
        )),
        "{show}"
    );
    assert!(sessions(&["rm", "pole-1"]).0);
    let (ok, ls) = sessions(&["ls"]);
    assert!(ok && ls.contains("no checkpoints"), "{ls}");
    assert!(!sessions(&["rm", "pole-1"]).0, "rm of a missing name fails");
}

#[test]
fn top_once_lists_the_live_sessions_from_telemetry() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    // Counters often enough that the totals of both sessions are in the 600 ms snapshot.
    let mut daemon = serve_config(&inst, dir.path(), "counters_interval_ms = 50\n");
    // One session whose planner acts at every step after the warm-up, its gate reading the
    // surprise uncalibrated (so its gate input is S itself); one that never plans.
    let mut slow_spec = spec(21);
    slow_spec.gate.kind = GateKind::AlwaysSlow;
    slow_spec.gate.signal = Signal::Surprise;
    slow_spec.gate.calibration = Calibration::None;
    // The warm-up fit inside the step: no wait for a trainer thread on a loaded machine.
    slow_spec.inline_training = true;
    let mut slow = connect_spec(&inst, &slow_spec, Duration::from_secs(5));
    let mut fast_spec = spec(22);
    fast_spec.gate.kind = GateKind::AlwaysFast;
    // Never fitted: warming up all along.
    fast_spec.warmup_steps = 1_000_000;
    let mut fast = connect_spec(&inst, &fast_spec, Duration::from_secs(5));
    let (slow_id, fast_id) = (slow.id().to_string(), fast.id().to_string());
    // Past the warm-up fit: the planner has acted.
    let mut env = CartPole::new();
    env.reset(Some(21), &mut [0.0; 4]);
    let t0 = Instant::now();
    while run(&mut slow, &mut env, 50).unwrap().1 == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no Slow Mode after the warm-up"
        );
    }
    let stop = std::sync::atomic::AtomicBool::new(false);
    let out = std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        for (client, seed) in [(&mut slow, 21), (&mut fast, 22)] {
            let stop = &stop;
            s.spawn(move || {
                let mut env = CartPole::new();
                env.reset(Some(seed), &mut [0.0; 4]);
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    run(client, &mut env, 20).unwrap();
                    std::thread::sleep(Duration::from_millis(5));
                }
            });
        }
        let o = Command::new(rsca_tests::rsca())
            .args(["top", "--instance", &inst, "--once", "--interval-ms", "600"])
            .output()
            .unwrap();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        o
    });
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    let header = text.lines().next().unwrap_or_default();
    for col in [
        "mean U", "mean S", "mean x", "fired", "iters", "cut%", "Σ fired", "prior", "phase",
    ] {
        assert!(header.contains(col), "no column {col:?} in:\n{text}");
    }
    let row = |id: &str| -> Vec<String> {
        let line = text.lines().find(|l| l.starts_with(id));
        let line = line.unwrap_or_else(|| panic!("session {id} not in:\n{text}"));
        line.split_whitespace().map(str::to_string).collect()
    };
    // session, steps/s, slow%, mean α, mean U, mean S, mean x, fired (2 tokens, or "-")…
    let r = row(&slow_id);
    let num = |i: usize| -> f64 { r[i].parse().unwrap_or_else(|_| panic!("{r:?}")) };
    // Every decision but the DONE answers (episode ends) is the planner's.
    assert!(num(2) > 50.0, "slow% {r:?}");
    assert!(num(5) > 0.0 && num(5).is_finite(), "mean S {r:?}");
    assert_eq!(
        r[5], r[6],
        "uncalibrated surprise: the gate input is S ({r:?})"
    );
    assert_ne!(r[4], r[5], "U and S are different signals ({r:?})");
    assert_eq!((r[7].as_str(), r[8].as_str()), ("S", "100%"), "{r:?}");
    // …iters, cut%: no time budget, so every plan ran its I = 3 iterations, the cap.
    assert_eq!((r[9].as_str(), r[10].as_str()), ("3.0/3", "0%"), "{r:?}");
    // …lat p50, lat p99, misses, step, diff, Σ misses, Σ fired (from the counters).
    assert_eq!((r[17].as_str(), r[18].as_str()), ("S", "100%"), "{r:?}");
    // …errors, swaps, eps, ckpt fail, prior (a linear L-layer: yes), phase.
    assert_eq!(r[r.len() - 2], "yes", "{r:?}");
    assert_eq!(r.last().map(String::as_str), Some("gating"), "{r:?}");
    let f = row(&fast_id);
    assert_eq!(f[7], "-", "the planner never acted: {f:?}");
    assert_eq!((f[8].as_str(), f[9].as_str()), ("-/3", "-"), "{f:?}");
    assert_eq!(f[16], "-", "nor in the totals: {f:?}");
    assert_eq!(f.last().map(String::as_str), Some("warmup"), "{f:?}");
    drop((slow, fast));
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn replies_and_telemetry_say_warming_up_through_the_fit_and_the_calibration_window() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    let monitor = rsca_ipc::TelemetrySubscriber::new(&inst).unwrap();
    let mut sp = spec(41);
    sp.gate.signal = Signal::Surprise;
    sp.gate.calibration = Calibration::Nominal;
    sp.warmup_steps = 100;
    sp.calibration_steps = 150;
    // The fit inside the step: the window opens right after the 100th transition.
    sp.inline_training = true;
    let mut c = connect_spec(&inst, &sp, Duration::from_secs(10));
    let id = c.id();
    let mut env = CartPole::new();
    let mut obs = [0.0f32; 4];
    env.reset(Some(41), &mut obs);
    // Per reply: (transitions sent before it, is a STEP's DECISION, warming_up, U > 0, done).
    let mut seen = Vec::new();
    let mut telemetry = Vec::new();
    let mut transitions = 0;
    let r = c.reset(&obs, None).unwrap();
    seen.push((0, false, r.warming_up, r.uncertainty > 0.0, false));
    let mut a = r.action[0];
    while seen.len() < 400 {
        let o = env.step(&[a], &mut obs).unwrap();
        let r = c
            .step(&obs, 1.0, o.terminated, o.truncated, None, None)
            .unwrap();
        transitions += 1;
        seen.push((
            transitions,
            !r.is_done(),
            r.warming_up,
            r.uncertainty > 0.0,
            r.is_done(),
        ));
        if r.is_done() {
            env.reset(None, &mut obs);
            let r = c.reset(&obs, None).unwrap();
            seen.push((transitions, false, r.warming_up, r.uncertainty > 0.0, false));
            a = r.action[0];
        } else {
            a = r.action[0];
        }
        // Drain as we go: the monitor's buffer is bounded.
        monitor.drain_into(&mut telemetry).unwrap();
    }
    // Warming up is a prefix of the replies, DONE answers included.
    let warm = seen.iter().take_while(|x| x.2).count();
    assert!(warm > 0 && seen[warm..].iter().all(|x| !x.2), "{seen:?}");
    // Before the fit U is 0; the first reply with U > 0 answers the 100th transition (or the
    // RESET after it, when that transition ended an episode).
    let first_u = seen.iter().position(|x| x.3).unwrap();
    assert_eq!(seen[first_u].0, 100, "{seen:?}");
    // The window: 150 STEP decisions (one recorded transition each), still flagged.
    let window = seen[first_u..warm].iter().filter(|x| x.1).count();
    assert_eq!(window, 150, "{seen:?}");
    // Gated from then on, U measured at every decision.
    assert!(seen[warm..].iter().all(|x| x.3 || x.4), "{seen:?}");
    // The telemetry carries the same flag, record for record (the first answers the RESET).
    let deadline = Instant::now() + Duration::from_secs(5);
    while telemetry.iter().filter(|t| t.session_id() == id).count() < seen.len()
        && Instant::now() < deadline
    {
        monitor.drain_into(&mut telemetry).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let flags: Vec<bool> = telemetry
        .iter()
        .filter(|t| t.session_id() == id)
        .map(|t| t.flags & rsca_ipc::protocol::ACT_FLAG_WARMING_UP != 0)
        .collect();
    assert_eq!(flags, seen.iter().map(|x| x.2).collect::<Vec<_>>());
    c.close().unwrap();
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn rsca_serve_passes_the_bad_input_conformance_suite() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let mut daemon = serve(&inst);
    // A healthy CartPole client steps in another thread the whole time.
    let mut other = connect(&inst, 33, Duration::from_secs(10));
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (hellos, messages, steps) = std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        let stepper = s.spawn(|| {
            let mut env = CartPole::new();
            env.reset(Some(33), &mut [0.0; 4]);
            let mut steps = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                steps += run(&mut other, &mut env, 20).expect("the other client").0;
            }
            steps
        });
        let h = rsca_ipc::conformance::bad_hellos(&inst, Duration::from_secs(10));
        let m = rsca_ipc::conformance::bad_messages(&inst, Duration::from_secs(10));
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        (h, m, stepper.join().unwrap())
    });
    let hellos = hellos.unwrap();
    let messages = messages.unwrap();
    assert_eq!((hellos.accepted, hellos.rejected), (1, 15));
    assert_eq!((messages.accepted, messages.errors), (2, 12));
    assert!(steps > 0);
    other.close().unwrap();
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
    assert!(services_of(&inst).is_empty(), "{:?}", services_of(&inst));
}

#[test]
fn counters_report_each_session_periodically_and_at_its_end() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    let mut daemon = serve_config(&inst, dir.path(), "counters_interval_ms = 50\n");
    let sub = rsca_ipc::CountersSubscriber::new(&inst).unwrap();
    let mut client = connect(&inst, 5, Duration::from_secs(5));
    let id = client.id();
    let mut env = CartPole::new();
    env.reset(Some(5), &mut [0.0; 4]);
    run(&mut client, &mut env, 30).unwrap();
    // Periodic records arrive while the session idles.
    let mut seen = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(5) && seen.len() < 3 {
        while let Some(c) = sub.try_recv().unwrap() {
            if c.session_id() == id {
                seen.push(c);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(seen.len() >= 3, "{seen:?}");
    let last = seen.last().unwrap();
    // 30 steps + the RESETs (one per episode started).
    assert_eq!(last.decisions, 30 + last.episodes);
    assert!(last.episodes >= 1);
    assert_eq!((last.errors, last.closed), (0, 0));
    assert!(last.latency_p50_us > 0.0 && last.latency_p50_us <= last.latency_p99_us);
    assert!(last.latency_p99_us <= last.latency_max_us);
    let before = last.decisions;
    client.close().unwrap();
    // The final record says closed, with the same totals.
    let t0 = Instant::now();
    let mut fin = None;
    while t0.elapsed() < Duration::from_secs(5) && fin.is_none() {
        while let Some(c) = sub.try_recv().unwrap() {
            if c.session_id() == id && c.closed == 1 {
                fin = Some(c);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let fin = fin.expect("a closing counters record");
    assert_eq!(fin.decisions, before);
    drop(sub);
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn serve_flags_override_the_file_and_print_config_shows_the_result() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("rsca.toml");
    std::fs::write(
        &file,
        "max_sessions = 3\ncheckpoint_every = 5\ntrainer_threads = 2\n",
    )
    .unwrap();
    let state = dir.path().join("state");
    let o = std::process::Command::new(rsca_tests::rsca())
        .args(["serve", "--config"])
        .arg(&file)
        .args(["--max-sessions", "7", "--state-dir"])
        .arg(&state)
        .args([
            "--session-wait",
            "spin",
            "--telemetry",
            "false",
            "--trainer-queue",
            "9",
            "--default-deadline-us",
            "4000",
            "--print-config",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c: rsca_daemon::config::DaemonConfig =
        toml::from_str(&String::from_utf8_lossy(&o.stdout)).expect("print-config is rsca.toml");
    // The flags win; what no flag set comes from the file, the rest from the defaults.
    assert_eq!(c.max_sessions, 7);
    assert_eq!(c.state_dir.as_deref(), Some(state.as_path()));
    assert_eq!(c.session_wait, rsca_daemon::config::SessionWait::Spin);
    assert!(!c.telemetry);
    assert_eq!(c.trainer_queue, 9);
    assert_eq!(c.default_deadline_us, Some(4000));
    assert_eq!((c.checkpoint_every, c.trainer_threads), (5, 2));
    let d = rsca_daemon::config::DaemonConfig::default();
    assert_eq!(c.counters_interval_ms, d.counters_interval_ms);
    // Defaults computed at start are printed as the values in force, not left out.
    assert_eq!(c.memory_budget_mb, d.effective().memory_budget_mb);
    assert!(c.memory_budget_mb.is_some_and(|mb| mb >= 1));
}

/// An expected error is one line on stderr and exit status 1, with no backtrace even when
/// `RUST_BACKTRACE=1` is set, as it is in many shells.
fn one_line_error(o: &std::process::Output, needle: &str) {
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("rsca: ")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains(needle), "{err}");
    assert!(
        !err.contains("backtrace") && !err.contains("Backtrace"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn expected_errors_are_one_line_without_a_backtrace() {
    rsca_ipc::quiet_iceoryx2_log();
    let rsca = || {
        let mut c = std::process::Command::new(rsca_tests::rsca());
        c.env("RUST_BACKTRACE", "1");
        c
    };
    let bad = rsca()
        .args(["serve", "--max-sessions", "0", "--print-config"])
        .output()
        .unwrap();
    one_line_error(&bad, "max_sessions must be in 1..=4096");
    let missing = rsca()
        .args(["serve", "--config", "/nonexistent/rsca.toml"])
        .output()
        .unwrap();
    one_line_error(&missing, "reading /nonexistent/rsca.toml");
    // A second daemon on a served instance.
    let inst = instance();
    let _daemon = serve(&inst);
    let client = connect(&inst, 1, Duration::from_secs(5));
    let second = rsca()
        .args(["serve", "--instance", &inst])
        .output()
        .unwrap();
    one_line_error(
        &second,
        &format!("another rsca daemon serves instance {inst:?}"),
    );
    drop(client);
}

#[test]
fn resume_auto_starts_a_new_name_fresh_and_then_resumes_it_bit_identically() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let state = tempfile::tempdir().unwrap();
    let start = || serve_checkpointing(&inst, state.path());
    // One script, run twice: the same spec both times.
    let mut sp = deterministic_spec(8);
    sp.name = Some("auto-1".into());
    sp.resume = Resume::Auto;
    let mut daemon = start();
    let mut client = connect_spec(&inst, &sp, Duration::from_secs(10));
    assert!(!client.resumed(), "a new name starts fresh");
    let _ = drive(21, 250, &mut |o, r, te, tr, re| {
        remote_step(&mut client, o, r, te, tr, re)
    });
    client.close().unwrap();
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
    let mut daemon = start();
    let mut client = connect_spec(&inst, &sp, Duration::from_secs(10));
    assert!(client.resumed(), "the second run continues the checkpoint");
    let remote = drive(22, 200, &mut |o, r, te, tr, re| {
        remote_step(&mut client, o, r, te, tr, re)
    });
    client.close().unwrap();
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
    let trainer = rsca_daemon::trainer::Trainer::start(1, 4).unwrap();
    let (here, _) = uninterrupted(&sp, &trainer);
    assert!(remote.iter().any(|r| r.1) && remote.iter().any(|r| !r.1));
    assert_eq!(
        remote, here,
        "auto-resumed decisions differ from the uninterrupted run"
    );
}

#[test]
fn a_hello_past_the_memory_budget_is_rejected_with_the_numbers_and_the_others_serve_on() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    // One default CartPole session declares ~0.83 MiB (replay, planner, calibration window).
    let sp = common::spec(1);
    let mib = sp.memory_floats() as f64 * 4.0 / (1u64 << 20) as f64;
    assert!(mib > 0.5 && mib < 1.0, "{mib}");
    let mut daemon = serve_config(&inst, dir.path(), "memory_budget_mb = 1\n");
    let mut first = connect(&inst, 1, Duration::from_secs(5));
    let mut env = CartPole::new();
    env.reset(Some(3), &mut [0.0; 4]);
    run(&mut first, &mut env, 50).expect("the first session serves");
    match Client::connect(&inst, &common::spec(2), ClientOptions::default()) {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, rsca_ipc::ErrorCode::MemoryBudget);
            assert!(
                message.contains(&format!("need {mib:.1} MiB"))
                    && message.contains("budget 1.0 MiB")
                    && message.contains(&format!("{mib:.1} MiB used by 1 sessions")),
                "{message}"
            );
        }
        r => panic!(
            "a hello past the budget was accepted: {:?}",
            r.map(|c| c.id())
        ),
    }
    // The first session is unharmed, and once it has gone its budget is free again.
    run(&mut first, &mut env, 50).expect("the first session still serves");
    first.close().unwrap();
    let third = connect_once_free(
        &inst,
        &common::spec(3),
        rsca_ipc::ErrorCode::MemoryBudget,
        Duration::from_secs(3),
    );
    third.close().unwrap();
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}

#[test]
fn a_session_never_stepped_is_reclaimed_after_the_idle_timeout_and_a_stepped_one_is_not() {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    // Two slots: a rogue client's idle session holds one until the timeout frees it.
    let mut daemon = serve_config(&inst, dir.path(), "idle_timeout_s = 1\nmax_sessions = 2\n");
    let mut worker = connect(&inst, 1, Duration::from_secs(5));
    let mut env = CartPole::new();
    env.reset(Some(3), &mut [0.0; 4]);
    run(&mut worker, &mut env, 20).expect("the stepping session serves");
    let mut idle = Client::connect(&inst, &common::spec(2), ClientOptions::default()).unwrap();
    let t0 = std::time::Instant::now();
    match Client::connect(&inst, &common::spec(3), ClientOptions::default()) {
        Err(ClientError::Rejected { code, .. }) => {
            assert_eq!(code, rsca_ipc::ErrorCode::TooManySessions)
        }
        r => panic!("a third session was accepted: {:?}", r.map(|c| c.id())),
    }
    // After the timeout the idle slot is free again, and the idle client is told why.
    let third = connect_once_free(
        &inst,
        &common::spec(4),
        rsca_ipc::ErrorCode::TooManySessions,
        Duration::from_secs(5),
    );
    assert!(
        t0.elapsed() >= Duration::from_millis(900),
        "{:?}",
        t0.elapsed()
    );
    match idle.reset(&[0.0; 4], None) {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, rsca_ipc::ErrorCode::SessionClosed);
            assert!(message.contains("reclaimed"), "{message}");
        }
        r => panic!("the reclaimed session answered: {r:?}"),
    }
    // The session that stepped, then paused past the timeout, still serves.
    run(&mut worker, &mut env, 20).expect("a stepped session is not reclaimed");
    drop(third);
    signal(&daemon, "-TERM");
    assert!(wait_exit(&mut daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}
