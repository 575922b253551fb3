//! Keeps a host program's signal handling when iceoryx2 is loaded into it (the C and Python
//! bindings, which live inside someone else's process).
//!
//! `iceoryx2_bb_posix::signal::SignalHandler` is a lazily created process-wide singleton; the
//! first time anything touches it, it installs its own `sigaction` handlers for SIGINT,
//! SIGTERM, SIGTSTP and other signals, which only record the signal. In a host program that
//! silently replaces the program's own handlers (Ctrl-C would stop nothing, Python would raise
//! no `KeyboardInterrupt`). The singleton never installs them again, so [`preserve`] creates it
//! before anything else touches it and then restores every disposition the process had.
//! rsca's nodes disable iceoryx2's signal handling, so no client depends on those handlers.

use std::sync::OnceLock;

/// The result of the one [`preserve`] of this process.
static PRESERVED: OnceLock<Result<(), String>> = OnceLock::new();

/// Signals whose disposition is saved and restored: every catchable standard signal.
fn signals() -> impl Iterator<Item = libc::c_int> {
    (1..32).filter(|&s| s != libc::SIGKILL && s != libc::SIGSTOP)
}

/// Lets iceoryx2 create its signal singleton now, then gives the process its previous
/// handlers back. Runs once per process; later calls return the first one's result.
pub fn preserve() -> Result<(), String> {
    PRESERVED
        .get_or_init(|| {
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
            Ok(())
        })
        .clone()
}

/// Whether [`preserve`] has run and restored every handler.
pub fn preserved() -> bool {
    matches!(PRESERVED.get(), Some(Ok(())))
}
