//! Every bad input gets its typed rejection or error while another session keeps working: the
//! conformance suite against the echo stand-in (the daemon runs it in `rsca-cli`'s tests).

mod common;

use std::time::Duration;

use rsca_core::ActionSpace;
use rsca_core::task::Task;
use rsca_ipc::{
    Client, ClientError, ClientOptions, ErrorCode, LLayerSpec, SessionSpec, WaitStrategy,
    conformance,
};

fn spec() -> SessionSpec {
    let mut s = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0; 8],
        bias: vec![0.0; 2],
    };
    s
}

fn opts() -> ClientOptions {
    ClientOptions {
        wait: WaitStrategy::Block,
        timeout: Duration::from_secs(10),
    }
}

fn rejected(r: Result<Client, ClientError>) -> (ErrorCode, String) {
    match r {
        Err(ClientError::Rejected { code, message }) => (code, message),
        other => panic!("expected a rejection, got {other:?}"),
    }
}

/// The healthy session: one step that must still work.
fn healthy_step(c: &mut Client, i: usize) {
    let r = c
        .step(&[i as f32, 0.0, 0.0, 0.0], 1.0, false, false, None, None)
        .expect("the healthy session keeps working");
    assert_eq!(r.action[0], i as f32);
}

#[test]
fn bad_hellos_are_rejected_with_their_code() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Block);
    let rep = conformance::bad_hellos(&inst, Duration::from_secs(10)).unwrap();
    let stats = daemon.stop();
    assert_eq!((rep.accepted, rep.rejected), (1, 15));
    assert_eq!(stats.accepted, rep.accepted);
    assert_eq!(stats.rejected, rep.rejected);
    common::assert_clean(&inst);
}

#[test]
fn bad_messages_get_their_error_and_the_session_goes_on() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Hybrid { spin_us: 20 });
    let rep = conformance::bad_messages(&inst, Duration::from_secs(10)).unwrap();
    let stats = daemon.stop();
    assert_eq!(rep.errors, 12);
    assert_eq!(stats.errors, rep.errors);
    common::assert_clean(&inst);
}

#[test]
fn a_full_daemon_rejects_with_too_many_sessions() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start_with(
        &inst,
        WaitStrategy::Block,
        rsca_ipc::ServerOptions {
            max_sessions: 2,
            ..rsca_ipc::ServerOptions::default()
        },
    );
    let mut a = Client::connect(&inst, &spec(), opts()).expect("a");
    let b = Client::connect(&inst, &spec(), opts()).expect("b");
    let (code, _) = rejected(Client::connect(&inst, &spec(), opts()));
    assert_eq!(code, ErrorCode::TooManySessions);
    a.reset(&[0.0; 4], None).expect("reset");
    healthy_step(&mut a, 1);
    drop(b);
    a.close().expect("close");
    daemon.stop();
    common::assert_clean(&inst);
}
