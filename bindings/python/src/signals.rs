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

use pyo3::prelude::*;

/// Lets iceoryx2 create its signal singleton now, then gives the process its previous
/// handlers back ([`rsca_ipc::signals::preserve`]). Idempotent.
pub fn init() -> Result<(), String> {
    rsca_ipc::signals::preserve()
}

/// Whether the process's own signal handlers were restored after iceoryx2 loaded.
#[pyfunction]
pub fn signals_preserved() -> bool {
    rsca_ipc::signals::preserved()
}
