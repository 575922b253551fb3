//! A client against an echo daemon in another thread: replies in order, many clients at once.

mod common;

use std::time::Duration;

use rsca_core::ActionSpace;
use rsca_core::task::Task;
use rsca_ipc::{Client, ClientOptions, LLayerSpec, SessionSpec, Status, WaitStrategy};

fn spec() -> SessionSpec {
    let mut s = SessionSpec::new(4, ActionSpace::uniform_box(-5.0, 5.0, 2), Task::Learned);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0; 8],
        bias: vec![0.0; 2],
    };
    s
}

fn opts(wait: WaitStrategy) -> ClientOptions {
    ClientOptions {
        wait,
        timeout: Duration::from_secs(10),
    }
}

fn run_steps(client: &mut Client, n: usize) {
    let r = client.reset(&[0.5, 1.0, 2.0, 3.0], None).expect("reset");
    assert_eq!(r.status, Status::Decision);
    assert_eq!(r.seq, 1);
    for i in 0..n {
        let obs = [i as f32, 1.0, 2.0, 3.0];
        let r = client
            .step(&obs, 1.0, false, false, None, Some(0.5))
            .expect("step");
        assert_eq!(r.seq, i as u64 + 2, "replies come in order");
        assert_eq!(
            r.action,
            &[i as f32, 1.0][..],
            "the reply answers this step"
        );
        assert_eq!(r.alpha, r.seq as f64);
    }
    let r = client
        .step(&[0.0; 4], 0.0, true, false, None, None)
        .expect("final step");
    assert!(r.is_done());
    assert!(r.action.is_empty());
}

#[test]
fn thousand_steps_in_order_each_strategy() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Block);
    for wait in [
        WaitStrategy::Block,
        WaitStrategy::Spin,
        WaitStrategy::Hybrid { spin_us: 20 },
    ] {
        let mut client = Client::connect(&inst, &spec(), opts(wait)).expect("connect");
        run_steps(&mut client, 1000);
        client.close().expect("close");
    }
    let stats = daemon.stop();
    assert_eq!(stats.accepted, 3);
    assert_eq!(stats.decisions, 3 * 1002);
    common::assert_clean(&inst);
}

#[test]
fn sixteen_clients_at_once() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Block);
    let threads: Vec<_> = (0..16)
        .map(|_| {
            let inst = inst.clone();
            std::thread::spawn(move || {
                let mut client =
                    Client::connect(&inst, &spec(), opts(WaitStrategy::Block)).expect("connect");
                run_steps(&mut client, 200);
                client.close().expect("close");
            })
        })
        .collect();
    for t in threads {
        t.join().expect("client thread");
    }
    let stats = daemon.stop();
    assert_eq!(stats.accepted, 16);
    common::assert_clean(&inst);
}

#[test]
fn sixty_four_sessions_at_once() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Block);
    let mut clients: Vec<Client> = (0..64)
        .map(|_| Client::connect(&inst, &spec(), opts(WaitStrategy::Block)).expect("connect"))
        .collect();
    for c in &mut clients {
        c.reset(&[0.0; 4], None).expect("reset");
    }
    for round in 0..10 {
        for (k, c) in clients.iter_mut().enumerate() {
            let x = (round * 100 + k) as f32;
            let r = c
                .step(&[x, 0.0, 0.0, 0.0], 0.0, false, false, None, None)
                .expect("step");
            assert_eq!(r.action[0], x);
        }
    }
    for c in clients {
        c.close().expect("close");
    }
    let stats = daemon.stop();
    assert_eq!(stats.accepted, 64);
    assert_eq!(stats.decisions, 64 * 11);
    common::assert_clean(&inst);
}

#[test]
fn ports_are_send() {
    fn send<T: Send>() {}
    send::<Client>();
    send::<rsca_ipc::Server>();
    send::<rsca_ipc::SessionEndpoint>();
    send::<rsca_ipc::TelemetryPublisher>();
}
