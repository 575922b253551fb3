//! Checkpoint writes that fail, through the real `rsca serve`: the state directory on a 1 MiB
//! tmpfs that fills up and then turns read-only. Each failed write must give one log line
//! naming the session and the OS error, a count in the session's counters record, no effect on
//! the session (it keeps serving, and so does another one beside it), and the previous good
//! checkpoint intact and loadable; the first write that succeeds again clears the state.
//!
//! The test mounts the tmpfs itself (CI runs as root). Where mounting is not allowed it says so
//! and runs the same checks with a child daemon under `RLIMIT_FSIZE` (every write fails with
//! EFBIG) and a directory made read-only with its permission bits.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{Reaped, connect_spec, run, signal, wait_exit};
use rsca_daemon::checkpoint::{Checkpoint, Store};
use rsca_envs::{CartPole, Env};
use rsca_ipc::{Client, CountersSubscriber, SessionCounters, SessionId, SessionSpec};

/// A tmpfs mounted for the test, unmounted when dropped (also when the test fails).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path) -> Result<Tmpfs, String> {
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=1M", "tmpfs"])
            .arg(at)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if out.status.success() {
            Ok(Tmpfs(at.to_path_buf()))
        } else {
            Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
        }
    }

    fn remount(&self, mode: &str) {
        let ok = Command::new("mount")
            .args(["-o", &format!("remount,{mode}")])
            .arg(&self.0)
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "mount -o remount,{mode} failed");
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// A named session with a small replay buffer, so that its checkpoints are a few hundred kB.
fn named_spec() -> SessionSpec {
    let mut s = common::spec(11);
    s.name = Some("disk".into());
    s.replay_capacity = 2000;
    s.resume = rsca_ipc::Resume::Auto;
    s
}

/// `rsca serve` with its log in `log`; `ignore_sigxfsz`: a write past a file-size limit fails
/// with EFBIG instead of killing the daemon (an ignored signal survives exec).
fn serve(instance: &str, state: &Path, log: &Path, ignore_sigxfsz: bool) -> Reaped {
    let mut cmd = Command::new(rsca_tests::rsca());
    cmd.args(["serve", "--instance", instance, "--state-dir"])
        .arg(state)
        .args(["--checkpoint-every", "40", "--counters-interval-ms", "50"])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).expect("log file"));
    if ignore_sigxfsz {
        use std::os::unix::process::CommandExt;
        // SAFETY: signal(2) is async-signal-safe, the only call between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                Ok(())
            });
        }
    }
    Reaped(cmd.spawn().expect("spawn rsca serve"))
}

/// Sets the running daemon's `RLIMIT_FSIZE` (prlimit(2)); iceoryx2's shared-memory files are
/// files too, so the limit comes after the sessions' services exist.
fn limit_file_size(daemon: &Child, bytes: u64) {
    let r = libc::rlimit {
        rlim_cur: bytes,
        rlim_max: bytes,
    };
    // SAFETY: `r` is a valid rlimit; a null old-limit pointer is allowed.
    let rc = unsafe {
        libc::prlimit(
            daemon.id() as libc::pid_t,
            libc::RLIMIT_FSIZE,
            &r,
            std::ptr::null_mut(),
        )
    };
    assert_eq!(rc, 0, "prlimit: {}", std::io::Error::last_os_error());
}

/// Polls `f` every 20 ms for at most `bound`.
fn until<T>(bound: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < bound, "{what}: not within {bound:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The client pair: the named session whose writes fail and an unnamed one beside it.
struct Pair {
    named: Client,
    other: Client,
    env: CartPole,
    other_env: CartPole,
}

impl Pair {
    /// Both sessions, their CartPoles reset with `seed` and `seed + 1`.
    fn connect(inst: &str, seed: u64) -> Pair {
        let mut p = Pair {
            named: connect_spec(inst, &named_spec(), Duration::from_secs(5)),
            other: connect_spec(inst, &common::spec(12), Duration::from_secs(5)),
            env: CartPole::new(),
            other_env: CartPole::new(),
        };
        p.env.reset(Some(seed), &mut [0.0; 4]);
        p.other_env.reset(Some(seed + 1), &mut [0.0; 4]);
        p
    }

    /// Steps both; both must serve every step.
    fn step(&mut self, n: usize) {
        run(&mut self.named, &mut self.env, n).expect("the session whose writes fail serves on");
        run(&mut self.other, &mut self.other_env, n).expect("the other session is unharmed");
    }
}

/// The latest counters record of `id` (draining the subscriber into `seen`).
fn counters_of(
    sub: &CountersSubscriber,
    seen: &mut Option<SessionCounters>,
    id: SessionId,
) -> Option<SessionCounters> {
    let mut v = Vec::new();
    let _ = sub.drain_into(&mut v);
    for c in v.into_iter().filter(|c| c.session_id() == id) {
        *seen = Some(c);
    }
    *seen
}

fn log_lines(log: &Path, needle: &str) -> Vec<String> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("checkpoint write failed") && l.contains(needle))
        .map(str::to_string)
        .collect()
}

fn sessions_ls(state: &Path) -> String {
    let out = Command::new(rsca_tests::rsca())
        .args(["sessions", "ls", "--state-dir"])
        .arg(state)
        .output()
        .expect("rsca sessions ls");
    assert!(out.status.success(), "{out:?}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn loaded(store: &Store) -> Checkpoint {
    store.load("disk").expect("a good checkpoint is loadable").0
}

fn no_temp_file_left(state: &Path) {
    assert!(
        !state.join("disk.ckpt.tmp").exists(),
        "a failed write removes its temp file"
    );
}

/// Waits until the session's counters show at least `failures` failed writes, the last one
/// failed; checks the log has a line per failure naming the session and `os_error`.
fn failing(
    sub: &CountersSubscriber,
    seen: &mut Option<SessionCounters>,
    id: SessionId,
    failures: u32,
    log: &Path,
    os_error: &str,
) -> u32 {
    let c = until(Duration::from_secs(10), "failed writes counted", || {
        counters_of(sub, seen, id)
            .filter(|c| c.checkpoint_failures >= failures && c.checkpoint_failing == 1)
    });
    let lines = until(Duration::from_secs(5), "the log line", || {
        let l = log_lines(log, os_error);
        (!l.is_empty()).then_some(l)
    });
    assert!(
        lines.iter().all(|l| l.contains("name=disk")),
        "each line names the session: {lines:?}"
    );
    c.checkpoint_failures
}

#[test]
fn checkpoint_writes_that_fail_on_a_full_then_read_only_disk_leave_the_sessions_serving_and_the_last_good_checkpoint_loadable()
 {
    rsca_ipc::quiet_iceoryx2_log();
    let inst = common::instance();
    let base = tempfile::tempdir().unwrap();
    let state = base.path().join("state");
    std::fs::create_dir(&state).unwrap();
    let log = base.path().join("daemon.log");
    let forced = std::env::var_os("RSCA_TEST_NO_MOUNT").is_some();
    match if forced {
        Err("RSCA_TEST_NO_MOUNT is set".to_string())
    } else {
        Tmpfs::mount(&state)
    } {
        Ok(fs) => on_tmpfs(&inst, &state, &log, &fs),
        Err(why) => {
            eprintln!(
                "cannot mount a tmpfs ({why}): running the checks under RLIMIT_FSIZE and a read-only directory instead"
            );
            without_mount(&inst, &state, &log);
        }
    }
}

fn on_tmpfs(inst: &str, state: &Path, log: &Path, fs: &Tmpfs) {
    let store = Store::open(state).unwrap();
    let mut daemon = serve(inst, state, log, false);
    let sub = CountersSubscriber::new(inst).unwrap();
    let mut seen = None;
    let mut p = Pair::connect(inst, 1);
    let id = p.named.id();
    p.step(100);
    let first = until(Duration::from_secs(5), "a first checkpoint", || {
        store.load("disk").ok().map(|(c, _)| c)
    });

    // The disk fills up: a checkpoint is ~400 kB (the ensemble, its Adam moments and the
    // nominal copy), so 1 MiB holds the current and the previous file but not a third.
    let n = until(Duration::from_secs(20), "a write that fails", || {
        p.step(40);
        counters_of(&sub, &mut seen, id).filter(|c| c.checkpoint_failing == 1)
    })
    .checkpoint_failures;
    let n = failing(&sub, &mut seen, id, n, log, "No space left on device");
    let kept = loaded(&store);
    assert!(kept.state.counters.decisions >= first.state.counters.decisions);
    p.step(100);
    let n = failing(&sub, &mut seen, id, n + 1, log, "No space left on device");
    assert!(
        loaded(&store) == kept,
        "the last good checkpoint stays as it was"
    );
    no_temp_file_left(state);
    let ls = sessions_ls(state);
    assert!(
        ls.contains("last write failed") && ls.contains("No space left on device"),
        "{ls}"
    );

    // Space comes back: the next write succeeds and clears the state.
    fs.remount("size=4M");
    p.step(100);
    let c = until(Duration::from_secs(10), "a write that succeeds", || {
        counters_of(&sub, &mut seen, id).filter(|c| c.checkpoint_failing == 0)
    });
    assert!(c.checkpoint_failures >= n, "the count stays: {c:?}");
    let newer = until(Duration::from_secs(5), "a newer checkpoint", || {
        Some(loaded(&store)).filter(|c| c.state.counters.decisions > kept.state.counters.decisions)
    });
    assert!(store.last_failure("disk").is_none());
    assert!(!sessions_ls(state).contains("last write failed"));

    // The file system turns read-only.
    fs.remount("ro");
    p.step(100);
    let m = failing(
        &sub,
        &mut seen,
        id,
        c.checkpoint_failures + 1,
        log,
        "Read-only file system",
    );
    assert!(m > c.checkpoint_failures);
    assert!(
        loaded(&store) == newer,
        "the last good checkpoint is intact"
    );
    let ls = sessions_ls(state);
    assert!(ls.contains("is not writable"), "{ls}");

    // Writable again: cleared.
    fs.remount("rw");
    p.step(100);
    until(Duration::from_secs(10), "a write that succeeds", || {
        counters_of(&sub, &mut seen, id).filter(|c| c.checkpoint_failing == 0)
    });
    assert!(!sessions_ls(state).contains("not writable"));

    p.named.close().unwrap();
    p.other.close().unwrap();
    stop(&mut daemon);
}

fn without_mount(inst: &str, state: &Path, log: &Path) {
    let store = Store::open(state).unwrap();
    // A first daemon writes good checkpoints.
    let mut daemon = serve(inst, state, log, false);
    let mut p = Pair::connect(inst, 1);
    p.step(200);
    p.named.close().unwrap();
    p.other.close().unwrap();
    stop(&mut daemon);
    let kept = loaded(&store);

    // A daemon that, once its sessions' shared memory exists, can write no file larger than
    // 4 KiB: every checkpoint write fails (EFBIG).
    let mut daemon = serve(inst, state, log, true);
    let sub = CountersSubscriber::new(inst).unwrap();
    let mut seen = None;
    let mut p = Pair::connect(inst, 3);
    limit_file_size(&daemon, 4096);
    let id = p.named.id();
    p.step(100);
    failing(&sub, &mut seen, id, 2, log, "File too large");
    assert!(loaded(&store) == kept, "the last good checkpoint is intact");
    no_temp_file_left(state);
    assert!(sessions_ls(state).contains("last write failed"));
    p.named.close().unwrap();
    p.other.close().unwrap();
    stop(&mut daemon);

    // A read-only directory, by its permission bits, which only bind an unprivileged user.
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        eprintln!(
            "running as root without mount: permission bits cannot make the directory read-only here, so that case is not run"
        );
        return;
    }
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(state, std::fs::Permissions::from_mode(0o555)).unwrap();
    let mut daemon = serve(inst, state, log, false);
    let mut seen = None;
    let mut p = Pair::connect(inst, 5);
    let id = p.named.id();
    p.step(100);
    failing(&sub, &mut seen, id, 1, log, "Permission denied");
    assert!(sessions_ls(state).contains("is not writable"));
    std::fs::set_permissions(state, std::fs::Permissions::from_mode(0o755)).unwrap();
    p.step(100);
    until(Duration::from_secs(10), "a write that succeeds", || {
        counters_of(&sub, &mut seen, id).filter(|c| c.checkpoint_failing == 0)
    });
    assert!(store.last_failure("disk").is_none());
    p.named.close().unwrap();
    p.other.close().unwrap();
    stop(&mut daemon);
}

fn stop(daemon: &mut Child) {
    signal(daemon, "-TERM");
    assert!(wait_exit(daemon, Duration::from_secs(10)).is_some_and(|s| s.success()));
}
