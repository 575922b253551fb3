//! Helpers of the cross-process daemon tests: fresh instance names, `rsca serve` children,
//! signals, CartPole clients, and in-process twins of a daemon session.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::prelude::{CallbackProgression, Service};
use rsca_core::task::Task;
use rsca_core::{ActionSpace, Mode};
use rsca_envs::{CartPole, Env};
use rsca_ipc::{
    Client, ClientError, ClientOptions, Ipc, LLayerSpec, SessionId, SessionSpec, WaitStrategy,
};

pub fn instance() -> String {
    format!("t{}", &SessionId::random().unwrap().to_string()[..24])
}

/// A child process that is killed (SIGKILL) and reaped when dropped, so a failing test never
/// leaves a daemon or client behind.
pub struct Reaped(pub Child);

impl std::ops::Deref for Reaped {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for Reaped {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Sets its flag when dropped. Held by a `thread::scope` body whose threads loop until the flag
/// is set: if the body panics, the threads still stop, and the scope re-raises the panic
/// instead of waiting for them forever.
pub struct StopOnDrop<'a>(pub &'a std::sync::atomic::AtomicBool);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Release);
    }
}

pub fn serve(instance: &str) -> Reaped {
    Reaped(
        Command::new(rsca_tests::rsca())
            .args(["serve", "--instance", instance])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn rsca serve"),
    )
}

pub fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill")
        .success();
    assert!(ok, "kill {sig} failed");
}

pub fn spec(seed: u64) -> SessionSpec {
    let mut s = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5],
        bias: vec![0.0; 2],
    };
    s.seed = seed;
    s.warmup_steps = 100;
    s
}

pub fn connect(instance: &str, seed: u64, timeout: Duration) -> Client {
    connect_spec(instance, &spec(seed), timeout)
}

/// Connects with `spec`, retrying while the spawned daemon is still starting.
pub fn connect_spec(instance: &str, spec: &SessionSpec, timeout: Duration) -> Client {
    let t0 = Instant::now();
    loop {
        let opts = ClientOptions {
            wait: WaitStrategy::Hybrid { spin_us: 20 },
            timeout,
        };
        match Client::connect(instance, spec, opts) {
            Ok(c) => return c,
            Err(ClientError::DaemonUnavailable { .. })
                if t0.elapsed() < Duration::from_secs(10) =>
            {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("connect: {e}"),
        }
    }
}

/// Steps a CartPole through `client` for `n` steps; returns the first error.
pub fn run(
    client: &mut Client,
    env: &mut CartPole,
    n: usize,
) -> Result<(usize, usize), ClientError> {
    let mut obs = [0.0f32; 4];
    env.reset(None, &mut obs);
    let mut a = client.reset(&obs, None)?.action[0];
    let mut last_seq = 0;
    let mut slow = 0;
    for _ in 0..n {
        let o = env.step(&[a], &mut obs).unwrap();
        let r = client.step(
            &obs,
            o.reward as f32,
            o.terminated,
            o.truncated,
            None,
            Some(9.8),
        )?;
        assert!(r.seq > last_seq, "replies out of order");
        last_seq = r.seq;
        slow += usize::from(r.mode == Mode::Slow);
        if r.is_done() {
            env.reset(None, &mut obs);
            a = client.reset(&obs, None)?.action[0];
        } else {
            assert!(r.action[0] == 0.0 || r.action[0] == 1.0);
            a = r.action[0];
        }
    }
    Ok((n, slow))
}

pub fn services_of(instance: &str) -> Vec<String> {
    let prefix = format!("rsca/{instance}/");
    let mut v = Vec::new();
    let _ = Ipc::list(Config::global_config(), |s| {
        let name = s.static_details.name().as_str().to_string();
        if name.starts_with(&prefix) {
            v.push(name);
        }
        CallbackProgression::Continue
    });
    v
}

pub fn wait_exit(child: &mut Child, bound: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < bound {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// `rsca serve --instance <instance> --config <dir>/rsca.toml` with `toml` as the file.
pub fn serve_config(instance: &str, dir: &Path, toml: &str) -> Reaped {
    let cfg = dir.join("rsca.toml");
    std::fs::write(&cfg, toml).expect("write rsca.toml");
    Reaped(
        Command::new(rsca_tests::rsca())
            .args(["serve", "--instance", instance, "--config"])
            .arg(&cfg)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn rsca serve"),
    )
}

/// (action, slow, α bits, U bits) of one decision.
pub type Row = (u32, bool, u64, u64);
/// (obs, reward, terminated, truncated, is_reset) → decision.
pub type Stepper<'a> = dyn FnMut(&[f32], f32, bool, bool, bool) -> Row + 'a;

/// Drives a CartPole (reset with `seed`) for `n` decisions through `step(obs, reward,
/// terminated, truncated, is_reset)`, resetting after every episode.
pub fn drive(seed: u64, n: usize, step: &mut Stepper<'_>) -> Vec<Row> {
    let mut env = CartPole::new();
    let mut obs = [0.0f32; 4];
    env.reset(Some(seed), &mut obs);
    let mut rows = vec![];
    let mut r = step(&obs, 0.0, false, false, true);
    for _ in 0..n {
        rows.push(r);
        let o = env.step(&[r.0 as f32], &mut obs).unwrap();
        r = step(&obs, o.reward as f32, o.terminated, o.truncated, false);
        if o.terminated || o.truncated {
            env.reset(None, &mut obs);
            r = step(&obs, 0.0, false, false, true);
        }
    }
    rows
}

/// One decision through the daemon.
pub fn remote_step(
    client: &mut Client,
    obs: &[f32],
    reward: f32,
    term: bool,
    trunc: bool,
    reset: bool,
) -> Row {
    let r = if reset {
        client.reset(obs, None).unwrap()
    } else {
        client
            .step(obs, reward, term, trunc, None, Some(9.8))
            .unwrap()
    };
    let a = r.action.first().copied().unwrap_or(0.0) as u32;
    (
        a,
        r.mode == Mode::Slow,
        r.alpha.to_bits(),
        r.uncertainty.to_bits(),
    )
}

/// One decision of an in-process session.
pub fn local_step(
    s: &mut rsca_daemon::session::Session,
    trainer: &rsca_daemon::trainer::Trainer,
    obs: &[f32],
    reward: f32,
    terminated: bool,
    truncated: bool,
    reset: bool,
) -> Row {
    use rsca_daemon::session::Request;
    let req = if reset {
        Request::Reset {
            obs,
            client_action: None,
        }
    } else {
        Request::Step {
            input: rsca_core::agent::StepInput {
                obs,
                reward,
                terminated,
                truncated,
                // As the daemon sees the client's f32 tag.
                difficulty: f64::from(9.8f32),
                client_action: None,
            },
        }
    };
    let d = s.handle(req, trainer).unwrap();
    let a = if d.done { 0 } else { d.action()[0] as u32 };
    (
        a,
        d.mode == Mode::Slow,
        d.alpha.to_bits(),
        d.uncertainty.to_bits(),
    )
}

pub fn local_session(sp: &SessionSpec) -> rsca_daemon::session::Session {
    let settings =
        rsca_daemon::daemon::settings_from_spec(sp, &rsca_daemon::config::DaemonConfig::default())
            .unwrap();
    rsca_daemon::session::Session::new(settings, &rsca_daemon::group::Groups::new()).unwrap()
}

/// A spec whose decisions are a function of the messages alone (training inside the step),
/// with a threshold low enough that the gate really switches between the layers.
pub fn deterministic_spec(seed: u64) -> SessionSpec {
    let mut sp = spec(seed);
    sp.inline_training = true;
    // The paper's gate input with a low absolute τ, so that both layers act within a few
    // hundred steps (the default's calibration window alone is 5000 decisions).
    sp.gate = rsca_core::gate::GateConfig::paper();
    sp.gate.tau = 0.005;
    sp
}

/// The checkpoint of `name` once it holds `decisions` decisions (the daemon writes on its own
/// thread after answering CLOSE), waiting at most 5 s.
pub fn checkpoint_at(
    store: &rsca_daemon::checkpoint::Store,
    name: &str,
    decisions: u64,
) -> rsca_daemon::checkpoint::Checkpoint {
    let t0 = Instant::now();
    loop {
        if let Ok((c, _)) = store.load(name)
            && c.state.counters.decisions == decisions
        {
            return c;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "no checkpoint of {name} at {decisions} decisions"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `rsca serve` keeping named sessions' checkpoints in `state/sessions`, every 100 decisions.
pub fn serve_checkpointing(instance: &str, state: &Path) -> Reaped {
    let toml = format!(
        "state_dir = {:?}\ncheckpoint_every = 100\n",
        state.join("sessions")
    );
    serve_config(instance, state, &toml)
}

/// What the resume tests compare a resumed session with: its two phases (250 decisions from
/// CartPole seed 21, then 200 from seed 22) in one uninterrupted in-process session. Returns
/// the second phase's rows and the session.
pub fn uninterrupted(
    sp: &SessionSpec,
    trainer: &rsca_daemon::trainer::Trainer,
) -> (Vec<Row>, rsca_daemon::session::Session) {
    let mut fresh = sp.clone();
    fresh.resume = rsca_ipc::Resume::No;
    let mut local = local_session(&fresh);
    let _ = drive(21, 250, &mut |o, r, te, tr, re| {
        local_step(&mut local, trainer, o, r, te, tr, re)
    });
    let here = drive(22, 200, &mut |o, r, te, tr, re| {
        local_step(&mut local, trainer, o, r, te, tr, re)
    });
    (here, local)
}

/// Connects with `spec`, retrying while the daemon refuses it with `code` (a slot or budget
/// still held by a session that is going), for at most `bound`.
pub fn connect_once_free(
    instance: &str,
    spec: &SessionSpec,
    code: rsca_ipc::ErrorCode,
    bound: Duration,
) -> Client {
    let t0 = Instant::now();
    loop {
        match Client::connect(instance, spec, ClientOptions::default()) {
            Ok(c) => return c,
            Err(ClientError::Rejected { code: c, .. }) if c == code && t0.elapsed() < bound => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("still refused after {:?}: {e}", t0.elapsed()),
        }
    }
}
