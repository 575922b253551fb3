//! A session whose L-layer is an ONNX file: the daemon's spec → settings path acts with the
//! file's policy, bad files are typed errors, and a checkpoint stores the file's source and
//! refuses a changed file on resume.

use std::path::Path;

use rsca_core::ActionSpace;
use rsca_core::policy::LPolicy;
use rsca_core::task::Task;
use rsca_daemon::SessionError;
use rsca_daemon::checkpoint::{Checkpoint, decode, encode};
use rsca_daemon::config::DaemonConfig;
use rsca_daemon::daemon::settings_from_spec;
use rsca_daemon::group::Groups;
use rsca_daemon::session::{Request, Session};
use rsca_daemon::trainer::Trainer;
use rsca_ipc::{LLayerSpec, SessionSpec};
use rsca_onnx::fixture::{Activation, Batch, mlp};

fn onnx_spec(path: &Path) -> SessionSpec {
    let mut spec = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    spec.l_layer = LLayerSpec::Onnx {
        path: path.to_string_lossy().into_owned(),
    };
    spec.warmup_steps = 1_000_000;
    spec
}

/// `[4 → 2]` logits `x[2]` and `-x[2]`: push toward where the pole falls.
fn pole_file(path: &Path, sign: f32) {
    let w = vec![0.0, 0.0, -sign, 0.0, 0.0, 0.0, sign, 0.0];
    std::fs::write(
        path,
        mlp(&[(w, vec![0.0; 2])], Activation::Relu, Batch::One),
    )
    .unwrap();
}

fn reset_action(s: &mut Session, obs: &[f32], trainer: &Trainer) -> f32 {
    let d = s
        .handle(
            Request::Reset {
                obs,
                client_action: None,
            },
            trainer,
        )
        .unwrap();
    d.action()[0]
}

#[test]
fn the_session_acts_with_the_files_policy() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pi.onnx");
    pole_file(&path, 1.0);
    let settings = settings_from_spec(&onnx_spec(&path), &DaemonConfig::default()).unwrap();
    assert!(matches!(settings.l_layer, LPolicy::External(_)));
    let trainer = Trainer::start(1, 4).unwrap();
    let mut s = Session::new(settings, &Groups::new()).unwrap();
    assert_eq!(reset_action(&mut s, &[0.0, 0.0, 0.1, 0.0], &trainer), 1.0);
    assert_eq!(reset_action(&mut s, &[0.0, 0.0, -0.1, 0.0], &trainer), 0.0);
}

#[test]
fn bad_files_are_typed_onnx_errors() {
    let dir = tempfile::tempdir().unwrap();
    let err = |spec: &SessionSpec, config: &DaemonConfig| match settings_from_spec(spec, config) {
        Err(SessionError::Onnx(m)) => m,
        other => panic!("want an Onnx error, got {other:?}"),
    };
    let d = DaemonConfig::default();
    assert!(err(&onnx_spec(&dir.path().join("nope.onnx")), &d).starts_with("onnx missing:"));
    assert!(err(&onnx_spec(dir.path()), &d).starts_with("onnx unreadable:"));
    let path = dir.path().join("pi.onnx");
    pole_file(&path, 1.0);
    let small = DaemonConfig {
        max_onnx_bytes: 16,
        ..DaemonConfig::default()
    };
    assert!(err(&onnx_spec(&path), &small).starts_with("onnx too large:"));
    let mut wide = onnx_spec(&path);
    wide.action = ActionSpace::Discrete { n: 3 };
    assert!(err(&wide, &d).starts_with("onnx output shape:"));
    assert!(small.validate().is_ok());
    let zero = DaemonConfig {
        max_onnx_bytes: 0,
        ..DaemonConfig::default()
    };
    assert!(zero.validate().is_err());
}

#[test]
fn a_checkpoint_keeps_the_source_and_a_changed_file_is_refused_on_resume() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pi.onnx");
    pole_file(&path, 1.0);
    let spec = onnx_spec(&path);
    let config = DaemonConfig::default();
    let trainer = Trainer::start(1, 4).unwrap();
    let mut s = Session::new(settings_from_spec(&spec, &config).unwrap(), &Groups::new()).unwrap();
    let obs = [0.0, 0.0, 0.1, 0.0];
    assert_eq!(reset_action(&mut s, &obs, &trainer), 1.0);
    let c = Checkpoint::now("n", &spec, s.agent().snapshot());
    let back = decode(&encode(&c).unwrap(), Path::new("n.ckpt")).unwrap();
    let LPolicy::External(stored) = &back.state.policy else {
        panic!("the checkpoint's L-layer is {:?}", back.state.policy);
    };
    assert!(!stored.is_bound());
    assert_eq!(stored.source().path, path.to_string_lossy());
    assert_eq!(
        stored.source().size,
        std::fs::metadata(&path).unwrap().len()
    );
    assert_eq!(back.spec, spec);

    // The same file: resumed and bound, it acts as before.
    let settings = settings_from_spec(&spec, &config).unwrap();
    let mut r = Session::resume(settings, &Groups::new(), back.state.clone()).unwrap();
    assert_eq!(reset_action(&mut r, &obs, &trainer), 1.0);

    // Another file at the path: refused, saying so.
    pole_file(&path, -1.0);
    let settings = settings_from_spec(&spec, &config).unwrap();
    match Session::resume(settings, &Groups::new(), back.state) {
        Err(SessionError::Onnx(m)) => assert!(m.starts_with("onnx changed:"), "{m}"),
        Err(e) => panic!("want onnx changed, got {e}"),
        Ok(_) => panic!("want onnx changed, got a session"),
    }
}
