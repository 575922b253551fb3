//! Keeps the Python process's signal handling when iceoryx2 is loaded into it.
//!
//! `iceoryx2_bb_posix::signal::SignalHandler` is a lazily created process-wide singleton; the
//! first time anything touches it, it installs its own `sigaction` handlers for SIGINT,
//! SIGTERM, SIGTSTP, SIGUSR1 and other signals, which only record the signal. A WaitSet with
//! termination handling touches it on every wait (the daemon's `Server::wait`, so a daemon
//! hosted in this process), and iceoryx2 also does when it zeroes a shared-memory segment on
//! platforms with its advanced signal handling. In a Python process that would silence
//! Ctrl-C (no `KeyboardInterrupt`), Jupyter's interrupt, and any `signal.signal` handler
//! installed earlier; checked here: after a hosted `Daemon::run`, SIGINT's handler was
//! iceoryx2's. The singleton never installs them again, so [`init`] creates it at import time
//! and then restores every disposition the process had. rsca's nodes disable iceoryx2's
//! signal handling, and the hosted daemon's WaitSet only reads the singleton's flag (so it
//! does not react to SIGINT/SIGTERM: Python does, and stops it).

use std::sync::atomic::{AtomicBool, Ordering};

use pyo3::prelude::*;

static PRESERVED: AtomicBool = AtomicBool::new(false);

/// Signals whose disposition is saved and restored: every catchable standard signal.
fn signals() -> impl Iterator<Item = libc::c_int> {
    (1..32).filter(|&s| s != libc::SIGKILL && s != libc::SIGSTOP)
}

/// Lets iceoryx2 create its signal singleton now, then gives the process its previous
/// handlers back. Idempotent.
pub fn init() -> Result<(), String> {
    if PRESERVED.load(Ordering::Acquire) {
        return Ok(());
    }
    let mut saved: Vec<(libc::c_int, libc::sigaction)> = Vec::new();
    for sig in signals() {
        // SAFETY: a zeroed sigaction is a valid out-parameter; a null `act` only queries.
        let mut old: libc::sigaction = unsafe { std::mem::zeroed() };
        let rc = unsafe { libc::sigaction(sig, std::ptr::null(), &mut old) };
        if rc == 0 {
            saved.push((sig, old));
        }
    }
    // Creates (once per process) iceoryx2's handler singleton, which installs its handlers.
    let _ = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
    for (sig, old) in &saved {
        // SAFETY: `old` was filled by the kernel for this very signal above.
        let rc = unsafe { libc::sigaction(*sig, old, std::ptr::null_mut()) };
        if rc != 0 {
            return Err(format!(
                "could not restore the handler of signal {sig}: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    PRESERVED.store(true, Ordering::Release);
    Ok(())
}

/// Whether the process's own signal handlers were restored after iceoryx2 loaded.
#[pyfunction]
pub fn signals_preserved() -> bool {
    PRESERVED.load(Ordering::Acquire)
}
