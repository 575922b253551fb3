//! Checkpoint files: round trip, atomic replacement with a kept previous file, and every kind of
//! bad file refused with its typed error while the previous good one is used.

use proptest::prelude::*;
use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, RscaAgent, StepInput};
use rsca_core::ensemble::{Ensemble, EnsembleConfig};
use rsca_core::gate::GateConfig;
use rsca_core::policy::{LPolicy, LinearPolicy};
use rsca_core::uncertainty::{Calibration, Scales, Signal};
use rsca_daemon::checkpoint::{
    Checkpoint, CheckpointError, FORMAT_VERSION, HEADER_LEN, Source, Store, decode, encode,
};
use rsca_ipc::SessionSpec;

/// An agent with `steps` transitions in its buffer (inline training on, so the ensemble is
/// fitted after 30).
fn agent(steps: usize) -> RscaAgent {
    agent_with(steps, GateConfig::default())
}

/// [`agent`] with this gate.
fn agent_with(steps: usize, gate: GateConfig) -> RscaAgent {
    let space = ActionSpace::Discrete { n: 2 };
    let w = vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5];
    let config = AgentConfig {
        warmup_steps: 30,
        online_training: true,
        replay_capacity: 500,
        gate,
        ..AgentConfig::default()
    };
    let ens = Ensemble::new(4, space.clone(), false, EnsembleConfig::default()).unwrap();
    let pol = LPolicy::Linear(LinearPolicy::new(w, vec![0.0; 2], 4, space.clone()).unwrap());
    let mut a = RscaAgent::new(config, 4, space, ens, pol).unwrap();
    let mut obs = [0.01f32, 0.0, 0.02, 0.0];
    a.reset(&obs, None).unwrap();
    for t in 0..steps {
        obs[0] += 0.001;
        obs[2] = (t as f32 * 0.1).sin() * 0.05;
        let input = StepInput {
            obs: &obs,
            reward: 1.0,
            terminated: false,
            truncated: false,
            difficulty: 9.8 + t as f64 * 0.01,
            client_action: None,
        };
        a.step(&input).unwrap();
    }
    a
}

fn checkpoint(name: &str, steps: usize) -> Checkpoint {
    Checkpoint::now(name, &SessionSpec::default(), agent(steps).snapshot())
}

/// A store in `dir` to which "s" was saved twice: `first` (40 steps), then `second` (70).
fn saved_twice(dir: &std::path::Path) -> (Store, Checkpoint, Checkpoint) {
    let store = Store::open(dir).unwrap();
    let first = checkpoint("s", 40);
    let second = checkpoint("s", 70);
    store.save(&first).unwrap();
    store.save(&second).unwrap();
    (store, first, second)
}

#[test]
fn a_checkpoint_round_trips_bit_for_bit_and_restores_an_equal_agent() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let c = checkpoint("s1", 60);
    assert!(c.state.ensemble.is_fitted());
    assert_eq!(c.state.replay.len(), 60);
    store.save(&c).unwrap();
    let (back, src) = store.load("s1").unwrap();
    assert_eq!(src, Source::Current);
    assert!(back == c);
    let restored = RscaAgent::restore(back.state).unwrap();
    assert!(restored.snapshot() == c.state);
}

#[test]
fn a_round_trip_keeps_the_ensembles_nominal_reference_and_the_calibrated_scales() {
    let gate = GateConfig {
        signal: Signal::Combined,
        calibration: Calibration::Nominal,
        quantile: 0.9,
        ..GateConfig::default()
    };
    // Past the warm-up fit (30 transitions), which measured the reference.
    let a = agent_with(45, gate.clone());
    let reference = a
        .ensemble()
        .reference()
        .cloned()
        .expect("fitted, so calibrated");
    assert!(reference.transitions > 0 && !reference.surprise.is_empty());
    assert_ne!(a.scales(), Scales::ONE);
    let spec = SessionSpec {
        gate,
        ..SessionSpec::default()
    };
    let c = Checkpoint::now("calibrated", &spec, a.snapshot());
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    store.save(&c).unwrap();
    let (back, _) = store.load("calibrated").unwrap();
    assert_eq!(back.state.ensemble.reference(), Some(&reference));
    assert_eq!(back.spec.gate, spec.gate);
    assert_eq!(
        (back.state.last_signal, back.state.last_surprise),
        (c.state.last_signal, c.state.last_surprise)
    );
    assert_eq!(back.state.prev_signal_obs, c.state.prev_signal_obs);
    assert_eq!(back.state.transition_ready, c.state.transition_ready);
    // The restored agent gates with the same scales (derived from the reference, not stored).
    let restored = RscaAgent::restore(back.state).unwrap();
    assert_eq!(restored.ensemble().reference(), Some(&reference));
    assert_eq!(restored.scales(), a.scales());
}

#[test]
fn a_file_of_the_previous_format_is_refused_naming_both_versions() {
    assert_eq!(FORMAT_VERSION, 7);
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let path = store.path("old");
    // A well-formed version-5 file: right magic, length and checksum; only the version (and
    // so the payload schema, whose references had no CUSUM and agents no CUSUM state) is old.
    let payload = b"a version-5 payload: a reference without its sequential test";
    let mut file = Vec::new();
    file.extend_from_slice(b"RSCACKPT");
    file.extend_from_slice(&5u32.to_le_bytes());
    file.extend_from_slice(&0u32.to_le_bytes());
    file.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    file.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    file.extend_from_slice(&0u32.to_le_bytes());
    assert_eq!(file.len(), HEADER_LEN);
    file.extend_from_slice(payload);
    std::fs::write(&path, &file).unwrap();
    let err = decode(&file, &path).unwrap_err();
    assert!(
        matches!(err, CheckpointError::Version { found: 5, .. }),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("format 5") && msg.contains(&format!("reads {FORMAT_VERSION}")),
        "{msg}"
    );
    // Through the store, with no previous file to fall back to: the same typed error, not
    // "not found" (the file is there; this build cannot read it).
    match store.load("old") {
        Err(CheckpointError::Version { found: 5, .. }) => {}
        other => panic!("{:?}", other.map(|(_, s)| s)),
    }
}

#[test]
fn torn_truncated_corrupted_and_foreign_files_are_refused_and_the_previous_one_used() {
    let dir = tempfile::tempdir().unwrap();
    let (store, first, second) = saved_twice(dir.path());
    let path = store.path("s");
    let good = std::fs::read(&path).unwrap();
    assert!(decode(&good, &path).unwrap() == second);

    // Truncated (a torn write).
    std::fs::write(&path, &good[..good.len() / 2]).unwrap();
    assert!(matches!(
        decode(&std::fs::read(&path).unwrap(), &path),
        Err(CheckpointError::Truncated { .. })
    ));
    let (c, src) = store.load("s").unwrap();
    assert_eq!(src, Source::Previous);
    assert!(c == first);

    // One flipped bit in the payload.
    let mut bad = good.clone();
    let i = HEADER_LEN + (bad.len() - HEADER_LEN) / 3;
    bad[i] ^= 0x10;
    std::fs::write(&path, &bad).unwrap();
    assert!(matches!(
        decode(&bad, &path),
        Err(CheckpointError::Checksum(_))
    ));
    assert_eq!(store.load("s").unwrap().1, Source::Previous);

    // Another program's file; a future format.
    std::fs::write(
        &path,
        b"PK\x03\x04 not a checkpoint at all, but long enough",
    )
    .unwrap();
    assert!(matches!(store.load("s").map(|x| x.1), Ok(Source::Previous)));
    assert!(matches!(
        decode(&std::fs::read(&path).unwrap(), &path),
        Err(CheckpointError::Foreign(_))
    ));
    let mut future = good.clone();
    future[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    assert!(matches!(
        decode(&future, &path),
        Err(CheckpointError::Version { found, .. }) if found == FORMAT_VERSION + 1
    ));

    // A save over a corrupted current file keeps the good previous one, not the corrupt one.
    std::fs::write(&path, &bad).unwrap();
    let third = checkpoint("s", 90);
    store.save(&third).unwrap();
    assert!(store.load("s").unwrap().0 == third);
    std::fs::write(&path, b"").unwrap();
    assert!(store.load("s").unwrap().0 == first);

    // Both gone: a typed NotFound; rm; an unsafe name.
    assert!(store.remove("s").unwrap());
    assert!(matches!(store.load("s"), Err(CheckpointError::NotFound(_))));
    assert!(!store.remove("s").unwrap());
    assert!(matches!(
        store.load("../etc/passwd"),
        Err(CheckpointError::Name(_))
    ));
}

#[test]
fn a_crash_between_the_two_renames_resumes_from_the_previous_file_and_the_next_save_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let (store, _, second) = saved_twice(dir.path());
    // A save of a third killed after `s.ckpt` moved to `s.ckpt.prev`, before the temp file
    // was renamed into place.
    let third = checkpoint("s", 90);
    std::fs::write(dir.path().join("s.ckpt.tmp"), encode(&third).unwrap()).unwrap();
    std::fs::rename(store.path("s"), dir.path().join("s.ckpt.prev")).unwrap();
    let store = Store::open(dir.path()).unwrap();
    let (c, src) = store.load("s").unwrap();
    assert_eq!(src, Source::Previous);
    assert!(c == second, "the newest complete checkpoint");
    assert!(store.list().unwrap()[0].status.is_ok());
    // The next save finds no current file to keep and must not drop the previous one.
    let fourth = checkpoint("s", 110);
    store.save(&fourth).unwrap();
    let (c, src) = store.load("s").unwrap();
    assert_eq!(src, Source::Current);
    assert!(c == fourth);
    std::fs::write(store.path("s"), b"").unwrap();
    assert!(store.load("s").unwrap().0 == second);
}

#[test]
fn list_shows_every_name_with_its_status() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    store.save(&checkpoint("a", 35)).unwrap();
    store.save(&checkpoint("b", 35)).unwrap();
    std::fs::write(store.path("b"), b"junk").unwrap();
    std::fs::write(dir.path().join("unrelated.txt"), b"x").unwrap();
    std::fs::write(dir.path().join("c.ckpt.tmp"), b"left by a crash").unwrap();
    let store = Store::open(dir.path()).unwrap();
    assert!(
        dir.path().join("c.ckpt.tmp").exists(),
        "a reader leaves temp files alone (a live daemon may be writing one)"
    );
    store.remove_temp_files();
    assert!(
        !dir.path().join("c.ckpt.tmp").exists(),
        "the owning daemon removes stale temp files"
    );
    let l = store.list().unwrap();
    let names: Vec<_> = l.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ["a", "b"]);
    assert!(l[0].status.is_ok());
    assert!(l[1].status.is_err());
}

#[test]
fn a_failed_save_keeps_the_good_files_and_marks_the_name_until_a_save_succeeds() {
    let dir = tempfile::tempdir().unwrap();
    let (store, first, second) = saved_twice(dir.path());
    assert!(store.last_failure("s").is_none());
    assert!(store.writable());
    // A temp path that cannot be a file (a directory of that name) makes the write fail the
    // way a full disk does: at the temp file, before either good file is touched.
    std::fs::create_dir(dir.path().join("s.ckpt.tmp")).unwrap();
    let err = store.save(&checkpoint("s", 90)).unwrap_err();
    assert!(matches!(err, CheckpointError::Io { .. }), "{err}");
    let mark = store.last_failure("s").expect("the failure is marked");
    assert!(mark.contains("s.ckpt.tmp"), "{mark}");
    let l = store.list().unwrap();
    assert_eq!(l.len(), 1, "the mark is not a checkpoint of its own");
    assert_eq!(l[0].last_failure.as_deref(), Some(mark.as_str()));
    let (c, src) = store.load("s").unwrap();
    assert_eq!(src, Source::Current);
    assert!(c == second, "the newest good checkpoint is intact");
    let (p, _) = Store::open(dir.path()).unwrap().load("s").unwrap();
    assert!(p == second && first != second);
    // Space comes back: the next save succeeds and clears the mark.
    std::fs::remove_dir(dir.path().join("s.ckpt.tmp")).unwrap();
    let third = checkpoint("s", 110);
    store.save(&third).unwrap();
    assert!(store.last_failure("s").is_none());
    assert!(store.list().unwrap()[0].last_failure.is_none());
    assert!(store.load("s").unwrap().0 == third);
    // Removing a name removes its mark too.
    std::fs::write(dir.path().join("s.ckpt.failed"), "1 old\n").unwrap();
    assert!(store.remove("s").unwrap());
    assert!(!dir.path().join("s.ckpt.failed").exists());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any bytes: a typed error or a checkpoint, never a panic.
    #[test]
    fn decoding_any_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let _ = decode(&bytes, std::path::Path::new("fuzz"));
    }

    /// A valid file with any one byte changed is refused.
    #[test]
    fn any_single_byte_change_is_refused(at in any::<prop::sample::Index>(), x in 1u8..=255) {
        let good = encode(&checkpoint("p", 31)).unwrap();
        let mut b = good.clone();
        let i = at.index(b.len());
        b[i] ^= x;
        prop_assert!(decode(&b, std::path::Path::new("p")).is_err());
    }
}
