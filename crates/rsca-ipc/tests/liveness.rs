//! A client never hangs: no daemon, a daemon that vanishes, a stuck daemon, a shutdown.

mod common;

use std::sync::mpsc;
use std::time::{Duration, Instant};

use rsca_core::ActionSpace;
use rsca_core::task::Task;
use rsca_ipc::protocol::{ActHeader, Status};
use rsca_ipc::{
    Client, ClientError, ClientOptions, LLayerSpec, ObsKind, Server, ServerError, ServerOptions,
    SessionSpec, TelemetryRecord, TelemetrySubscriber, WaitStrategy,
};

fn spec() -> SessionSpec {
    let mut s = SessionSpec::new(3, ActionSpace::uniform_box(-2.0, 2.0, 1), Task::Pendulum);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0; 3],
        bias: vec![0.0],
    };
    s
}

fn opts(wait: WaitStrategy, timeout_ms: u64) -> ClientOptions {
    ClientOptions {
        wait,
        timeout: Duration::from_millis(timeout_ms),
    }
}

const STRATEGIES: [WaitStrategy; 3] = [
    WaitStrategy::Spin,
    WaitStrategy::Block,
    WaitStrategy::Hybrid { spin_us: 20 },
];

#[test]
fn no_daemon_is_unavailable_at_once() {
    let inst = common::instance();
    let t = Instant::now();
    let r = Client::connect(&inst, &spec(), ClientOptions::default());
    assert!(
        matches!(r, Err(ClientError::DaemonUnavailable { .. })),
        "{r:?}"
    );
    assert!(t.elapsed() < Duration::from_secs(1));
    common::assert_clean(&inst);
}

/// A daemon thread that accepts one session, answers `answers` messages, then drops every
/// port without SHUTDOWN (as if it had vanished) — or, with `stay`, keeps them and goes quiet.
fn one_shot_daemon(inst: &str, answers: usize, stay: bool) -> mpsc::Receiver<()> {
    let mut server = Server::new(inst, ServerOptions::default()).expect("server");
    let (done_tx, done_rx) = mpsc::channel();
    std::thread::spawn(move || {
        let t = Instant::now();
        let mut ep = loop {
            if let Some(Ok(h)) = server.poll_hello() {
                break server.accept(h.id).expect("accept");
            }
            assert!(t.elapsed() < Duration::from_secs(10), "no hello");
            std::thread::sleep(Duration::from_millis(1));
        };
        let mut answered = 0;
        while answered < answers {
            if let Some(Ok(m)) = ep.try_recv() {
                assert_ne!(m.kind, ObsKind::Close);
                ep.reply_with(ActHeader::status(0, Status::Decision, None), &[0.5])
                    .expect("reply");
                answered += 1;
            }
            std::thread::yield_now();
        }
        if stay {
            let _ = done_tx.send(());
            std::thread::sleep(Duration::from_secs(3));
        }
        drop(ep);
        drop(server);
        let _ = done_tx.send(());
    });
    done_rx
}

#[test]
fn vanished_daemon_is_detected_within_the_timeout() {
    for wait in STRATEGIES {
        let inst = common::instance();
        let done = one_shot_daemon(&inst, 1, false);
        let mut c = Client::connect(&inst, &spec(), opts(wait, 2000)).expect("connect");
        c.reset(&[0.0; 3], None).expect("reset");
        done.recv().expect("daemon thread");
        let t = Instant::now();
        let r = c.step(&[0.0; 3], 0.0, false, false, None, None).map(|_| ());
        let dt = t.elapsed();
        assert!(
            matches!(r, Err(ClientError::DaemonUnavailable { .. })),
            "{wait:?}: {r:?}"
        );
        assert!(dt < Duration::from_millis(2500), "{wait:?}: took {dt:?}");
        drop(c);
        common::assert_clean(&inst);
    }
}

#[test]
fn stuck_daemon_times_out() {
    for wait in STRATEGIES {
        let inst = common::instance();
        let done = one_shot_daemon(&inst, 1, true);
        let mut c = Client::connect(&inst, &spec(), opts(wait, 300)).expect("connect");
        c.reset(&[0.0; 3], None).expect("reset");
        done.recv().expect("daemon thread");
        let t = Instant::now();
        let r = c.step(&[0.0; 3], 0.0, false, false, None, None).map(|_| ());
        let dt = t.elapsed();
        assert!(matches!(r, Err(ClientError::Timeout(_))), "{wait:?}: {r:?}");
        assert!(
            dt >= Duration::from_millis(290) && dt < Duration::from_millis(1500),
            "{wait:?}: took {dt:?}"
        );
        drop(c);
        done.recv().expect("daemon thread end");
        common::assert_clean(&inst);
    }
}

#[test]
fn shutdown_reaches_every_client() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Block);
    let mut a = Client::connect(&inst, &spec(), opts(WaitStrategy::Block, 5000)).expect("a");
    let mut b = Client::connect(&inst, &spec(), opts(WaitStrategy::Spin, 5000)).expect("b");
    a.reset(&[0.0; 3], None).expect("reset");
    b.reset(&[0.0; 3], None).expect("reset");
    daemon.stop();
    for c in [&mut a, &mut b] {
        let r = c.step(&[0.0; 3], 0.0, false, false, None, None).map(|_| ());
        assert!(
            matches!(r, Err(ClientError::DaemonUnavailable { .. })),
            "{r:?}"
        );
    }
    drop((a, b));
    common::assert_clean(&inst);
}

#[test]
fn second_daemon_on_an_instance_is_refused() {
    let inst = common::instance();
    let first = Server::new(&inst, ServerOptions::default()).expect("first");
    let second = Server::new(&inst, ServerOptions::default());
    assert!(
        matches!(second, Err(ServerError::AlreadyRunning(_))),
        "{second:?}"
    );
    drop(second);
    drop(first);
    common::assert_clean(&inst);
    // Once the first is gone the instance is free again.
    let again = Server::new(&inst, ServerOptions::default()).expect("again");
    drop(again);
    common::assert_clean(&inst);
}

#[test]
fn a_client_that_goes_away_is_reported_once() {
    let inst = common::instance();
    let mut server = Server::new(&inst, ServerOptions::default()).expect("server");
    let inst2 = inst.clone();
    let client = std::thread::spawn(move || {
        Client::connect(&inst2, &spec(), opts(WaitStrategy::Block, 5000)).expect("connect")
    });
    let t = Instant::now();
    let ep = loop {
        if let Some(Ok(h)) = server.poll_hello() {
            break server.accept(h.id).expect("accept");
        }
        assert!(t.elapsed() < Duration::from_secs(10), "no hello");
        std::thread::sleep(Duration::from_millis(1));
    };
    let c = client.join().expect("client thread");
    assert!(ep.client_alive());
    assert!(server.cleanup_dead_clients().is_empty());
    drop(c);
    assert!(!ep.client_alive());
    assert_eq!(server.cleanup_dead_clients(), vec![ep.id()]);
    assert!(server.cleanup_dead_clients().is_empty());
    drop(ep);
    assert!(server.sessions().is_empty());
    drop(server);
    common::assert_clean(&inst);
}

#[test]
fn a_client_that_closed_and_left_is_not_reported_lost() {
    let inst = common::instance();
    let mut server = Server::new(&inst, ServerOptions::default()).expect("server");
    let inst2 = inst.clone();
    let (closed_tx, closed_rx) = mpsc::channel();
    let client = std::thread::spawn(move || {
        let c = Client::connect(&inst2, &spec(), opts(WaitStrategy::Block, 5000)).expect("connect");
        c.close().expect("close");
        // The client is gone (ports dropped) before the server looks again.
        closed_tx.send(()).expect("send");
    });
    let t = Instant::now();
    let mut ep = loop {
        if let Some(Ok(h)) = server.poll_hello() {
            break server.accept(h.id).expect("accept");
        }
        assert!(t.elapsed() < Duration::from_secs(10), "no hello");
        std::thread::sleep(Duration::from_millis(1));
    };
    // Answer the CLOSE, then keep the endpoint: the session thread has not noticed yet.
    let t = Instant::now();
    loop {
        assert!(t.elapsed() < Duration::from_secs(10), "no CLOSE");
        if ep
            .wait(WaitStrategy::Block, Duration::from_millis(50))
            .expect("wait")
        {
            let kind = ep.try_recv().expect("a message").expect("valid").kind;
            assert_eq!(kind, ObsKind::Close);
            ep.reply_closed().expect("reply");
            break;
        }
    }
    closed_rx
        .recv_timeout(Duration::from_secs(10))
        .expect("client closed");
    client.join().expect("client thread");
    assert!(!ep.client_alive());
    assert!(ep.is_closed());
    assert!(server.cleanup_dead_clients().is_empty());
    drop(ep);
    drop(server);
    common::assert_clean(&inst);
}

#[test]
fn telemetry_reaches_a_monitor() {
    let inst = common::instance();
    let server = Server::new(&inst, ServerOptions::default()).expect("server");
    let monitor = TelemetrySubscriber::new(&inst).expect("monitor");
    let publisher = server.telemetry_publisher().expect("publisher");
    for step in 0..10 {
        let r = TelemetryRecord {
            session_hi: 1,
            session_lo: 2,
            step,
            alpha: 0.5,
            uncertainty: 0.1,
            mode: 1,
            latency_us: 3.0,
            difficulty: f32::NAN,
            deadline_missed: 0,
            surprise: 2.5,
            signal: 0.7,
            trigger: rsca_ipc::protocol::TRIGGER_SURPRISE,
            flags: rsca_ipc::protocol::ACT_FLAG_WARMING_UP,
            plan_iterations: 7,
            reserved: 0,
        };
        assert_eq!(publisher.publish(&r).expect("publish"), 1);
    }
    let mut got = Vec::new();
    monitor.drain_into(&mut got).expect("drain");
    assert_eq!(got.len(), 10);
    assert_eq!(got[9].step, 9);
    assert_eq!(got[0].session_id().lo, 2);
    // The fields of telemetry version 2 arrive intact…
    assert_eq!((got[3].surprise, got[3].signal), (2.5, 0.7));
    assert_eq!(got[3].trigger, rsca_ipc::protocol::TRIGGER_SURPRISE);
    assert_eq!(got[3].flags, rsca_ipc::protocol::ACT_FLAG_WARMING_UP);
    // …and version 3's.
    assert_eq!(got[3].plan_iterations, 7);
    drop((publisher, monitor, server));
    common::assert_clean(&inst);
}

/// More clients connecting at once than the daemon admits (`max_connecting`) is a typed
/// DaemonUnavailable that says so, at once, not an iceoryx2 error: callers retry it.
#[test]
fn one_client_too_many_connecting_at_once_is_told_to_try_again() {
    let inst = common::instance();
    let server = Server::new(
        &inst,
        ServerOptions {
            max_connecting: 1,
            ..ServerOptions::default()
        },
    )
    .expect("server");
    // The first client's hello is never answered (nobody accepts it), so it holds the only
    // slot until its own timeout.
    let inst2 = inst.clone();
    let first = std::thread::spawn(move || {
        Client::connect(&inst2, &spec(), opts(WaitStrategy::Block, 3000)).map(|_| ())
    });
    let t = Instant::now();
    while !server.has_hello() {
        assert!(t.elapsed() < Duration::from_secs(10), "no hello");
        std::thread::sleep(Duration::from_millis(5));
    }
    let t = Instant::now();
    match Client::connect(&inst, &spec(), opts(WaitStrategy::Block, 3000)) {
        Err(ClientError::DaemonUnavailable { reason, .. }) => {
            assert!(
                reason.contains("connecting") && reason.contains("try again"),
                "{reason}"
            );
        }
        other => panic!("expected DaemonUnavailable, got {:?}", other.map(|_| ())),
    }
    assert!(t.elapsed() < Duration::from_secs(1), "refused late");
    let first = first.join().expect("first client");
    assert!(matches!(first, Err(ClientError::Timeout(_))), "{first:?}");
    drop(server);
}
