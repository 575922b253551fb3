//! Every bad input gets its typed rejection or error while another session keeps working.

mod common;

use std::time::Duration;

use rsca_core::ActionSpace;
use rsca_core::task::Task;
use rsca_ipc::protocol::{FLAG_HAS_CLIENT_ACTION, KIND_CLOSE, KIND_STEP};
use rsca_ipc::{
    Client, ClientError, ClientOptions, ErrorCode, HelloHeader, LLayerSpec, MAX_SPEC_BYTES,
    RawHello, SessionId, SessionSpec, SpecError, Status, WaitStrategy,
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

fn raw(header: HelloHeader, spec_bytes: Vec<u8>) -> RawHello {
    RawHello {
        header,
        spec_bytes,
        max_payload: 8,
    }
}

fn fresh_header() -> HelloHeader {
    HelloHeader::new(SessionId::random().expect("random"))
}

fn rejected(r: Result<Client, ClientError>) -> (ErrorCode, String) {
    match r {
        Err(ClientError::Rejected { code, message }) => (code, message),
        other => panic!("expected a rejection, got {other:?}"),
    }
}

fn error_of<T: std::fmt::Debug>(r: Result<T, ClientError>) -> ErrorCode {
    match r {
        Err(ClientError::Rejected { code, .. }) => code,
        other => panic!("expected an error reply, got {other:?}"),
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
    let mut good = Client::connect(&inst, &spec(), opts()).expect("connect");
    good.reset(&[0.0; 4], None).expect("reset");
    let bytes = spec().encode().expect("encode");

    let mut h = fresh_header();
    h.protocol_version = 2;
    let (code, msg) = rejected(Client::connect_raw(&inst, &raw(h, bytes.clone()), opts()));
    assert_eq!(code, ErrorCode::WrongProtocolVersion);
    assert!(msg.contains("protocol version 2"), "{msg}");
    healthy_step(&mut good, 1);

    let mut h = fresh_header();
    h.magic ^= 1;
    let (code, _) = rejected(Client::connect_raw(&inst, &raw(h, bytes.clone()), opts()));
    assert_eq!(code, ErrorCode::BadMagic);
    healthy_step(&mut good, 2);

    let garbage = vec![0xff, 0x13, 0x37, 0x00, 0x42];
    let (code, _) = rejected(Client::connect_raw(
        &inst,
        &raw(fresh_header(), garbage),
        opts(),
    ));
    assert_eq!(code, ErrorCode::SpecUndecodable);
    healthy_step(&mut good, 3);

    let big = vec![0u8; MAX_SPEC_BYTES + 808];
    let (code, _) = rejected(Client::connect_raw(
        &inst,
        &raw(fresh_header(), big),
        opts(),
    ));
    assert_eq!(code, ErrorCode::SpecTooLarge);
    healthy_step(&mut good, 4);

    // Inconsistent spaces: Box bounds reversed, and a task that needs other dims.
    let mut bad = spec();
    bad.action = ActionSpace::Box {
        low: vec![1.0],
        high: vec![-1.0],
    };
    bad.l_layer = LLayerSpec::Client;
    bad.task = Task::Learned;
    let (code, msg) = rejected(Client::connect_raw(
        &inst,
        &raw(fresh_header(), bad.encode().expect("encode")),
        opts(),
    ));
    assert_eq!(code, ErrorCode::SpecInvalid);
    assert!(msg.contains("Box"), "{msg}");
    let mut bad = spec();
    bad.obs_dim = 3;
    let (code, _) = rejected(Client::connect_raw(
        &inst,
        &raw(fresh_header(), bad.encode().expect("encode")),
        opts(),
    ));
    assert_eq!(code, ErrorCode::SpecInvalid);
    healthy_step(&mut good, 5);

    // Out-of-range parameters.
    let mut bad = spec();
    bad.gate.beta = 1.5;
    let (code, msg) = rejected(Client::connect_raw(
        &inst,
        &raw(fresh_header(), bad.encode().expect("encode")),
        opts(),
    ));
    assert_eq!(code, ErrorCode::SpecInvalid);
    assert!(msg.contains("beta"), "{msg}");
    let mut bad = spec();
    bad.planner.horizon = 100_000;
    let (code, _) = rejected(Client::connect_raw(
        &inst,
        &raw(fresh_header(), bad.encode().expect("encode")),
        opts(),
    ));
    assert_eq!(code, ErrorCode::SpecInvalid);
    healthy_step(&mut good, 6);

    // The same bad spec through the normal path fails locally, before any hello.
    let mut bad = spec();
    bad.gate.k = -1.0;
    assert!(matches!(
        Client::connect(&inst, &bad, opts()),
        Err(ClientError::Spec(SpecError::Gate(_)))
    ));

    // A second hello with a live session's id.
    let (code, _) = rejected(Client::connect_raw(
        &inst,
        &raw(HelloHeader::new(good.id()), bytes.clone()),
        opts(),
    ));
    assert_eq!(code, ErrorCode::DuplicateSessionId);
    healthy_step(&mut good, 7);

    good.close().expect("close");
    let stats = daemon.stop();
    assert_eq!(stats.accepted, 1);
    assert_eq!(stats.rejected, 9);
    common::assert_clean(&inst);
}

#[test]
fn bad_messages_get_their_error_and_the_session_goes_on() {
    let inst = common::instance();
    let daemon = common::EchoDaemon::start(&inst, WaitStrategy::Hybrid { spin_us: 20 });
    let mut good = Client::connect(&inst, &spec(), opts()).expect("connect");
    good.reset(&[0.0; 4], None).expect("reset");
    let mut bad = Client::connect(&inst, &spec(), opts()).expect("connect");

    // Step before reset.
    assert_eq!(
        error_of(bad.step(&[0.0; 4], 0.0, false, false, None, None)),
        ErrorCode::StepBeforeReset
    );
    healthy_step(&mut good, 1);
    bad.reset(&[0.0; 4], None).expect("reset after the error");

    // Observation length ≠ spec.
    assert_eq!(
        error_of(bad.step(&[0.0; 3], 0.0, false, false, None, None)),
        ErrorCode::ObsLengthMismatch
    );
    // NaN / Inf in the observation, the reward, the difficulty.
    assert_eq!(
        error_of(bad.step(&[0.0, f32::NAN, 0.0, 0.0], 0.0, false, false, None, None)),
        ErrorCode::NonFinite
    );
    assert_eq!(
        error_of(bad.step(
            &[f32::INFINITY, 0.0, 0.0, 0.0],
            0.0,
            false,
            false,
            None,
            None
        )),
        ErrorCode::NonFinite
    );
    assert_eq!(
        error_of(bad.step(&[0.0; 4], f32::NAN, false, false, None, None)),
        ErrorCode::NonFinite
    );
    assert_eq!(
        error_of(bad.step(&[0.0; 4], f32::NEG_INFINITY, false, false, None, None)),
        ErrorCode::NonFinite
    );
    assert_eq!(
        error_of(bad.step(&[0.0; 4], 0.0, false, false, None, Some(f32::NAN))),
        ErrorCode::NonFinite
    );
    healthy_step(&mut good, 2);
    // A client action that is not a Discrete(2) index; unknown flag bits; bad kind.
    assert_eq!(
        error_of(bad.step(&[0.0; 4], 0.0, false, false, Some(&[3.0]), None)),
        ErrorCode::ClientActionInvalid
    );
    assert_eq!(
        error_of(bad.send_raw(KIND_STEP, 0x100, 0.0, 0.0, &[0.0; 4])),
        ErrorCode::BadMessage
    );
    assert_eq!(
        error_of(bad.send_raw(99, 0, 0.0, 0.0, &[0.0; 4])),
        ErrorCode::BadMessage
    );
    assert_eq!(
        error_of(bad.send_raw(KIND_STEP, FLAG_HAS_CLIENT_ACTION, 0.0, 0.0, &[0.0; 4])),
        ErrorCode::ClientActionInvalid
    );
    // After all that, the bad session still steps.
    let r = bad
        .step(&[9.0, 0.0, 0.0, 0.0], 0.0, false, false, None, None)
        .expect("the session survives its errors");
    assert_eq!(r.action, &[9.0][..]);
    healthy_step(&mut good, 3);

    // Step on a closed session: the daemon answers SESSION_CLOSED...
    assert_eq!(
        bad.send_raw(KIND_CLOSE, 0, 0.0, 0.0, &[]).expect("close"),
        Status::Closed
    );
    assert_eq!(
        error_of(bad.send_raw(KIND_STEP, 0, 0.0, 0.0, &[0.0; 4])),
        ErrorCode::SessionClosed
    );
    // ...and the client refuses locally too.
    assert_eq!(
        error_of(bad.step(&[0.0; 4], 0.0, false, false, None, None)),
        ErrorCode::SessionClosed
    );
    drop(bad);
    healthy_step(&mut good, 4);

    good.close().expect("close");
    let stats = daemon.stop();
    assert_eq!(stats.errors, 12);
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
