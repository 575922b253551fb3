//! Helpers shared by the integration tests: a random instance per test, an echo daemon in a
//! thread, and a check that nothing of the instance is left in shared memory.
#![allow(dead_code)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::prelude::{CallbackProgression, Service};
use rsca_ipc::bench::{EchoStats, echo_server};
use rsca_ipc::{Ipc, Server, ServerError, ServerOptions, SessionId, WaitStrategy};

/// A fresh instance name (`t` + 24 hex digits), so parallel tests never share services.
pub fn instance() -> String {
    let id = SessionId::random().expect("OS randomness");
    format!("t{}", &id.to_string()[..24])
}

/// Names of the iceoryx2 services of `instance` that exist now.
pub fn services_of(instance: &str) -> Vec<String> {
    let prefix = format!("rsca/{instance}/");
    let mut v = Vec::new();
    Ipc::list(Config::global_config(), |s| {
        let name = s.static_details.name().as_str().to_string();
        if name.starts_with(&prefix) {
            v.push(name);
        }
        CallbackProgression::Continue
    })
    .expect("list services");
    v
}

/// Asserts that no service of `instance` is left (waits a little for drops in other threads).
pub fn assert_clean(instance: &str) {
    for _ in 0..100 {
        if services_of(instance).is_empty() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!(
        "leftover services of {instance}: {:?}",
        services_of(instance)
    );
}

/// An echo daemon running in a thread until dropped.
pub struct EchoDaemon {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<EchoStats, ServerError>>>,
}

impl EchoDaemon {
    pub fn start(instance: &str, wait: WaitStrategy) -> EchoDaemon {
        Self::start_with(instance, wait, ServerOptions::default())
    }

    pub fn start_with(instance: &str, wait: WaitStrategy, opts: ServerOptions) -> EchoDaemon {
        let mut server = Server::new(instance, opts).expect("server");
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let handle = std::thread::spawn(move || echo_server(&mut server, wait, &s2));
        EchoDaemon {
            stop,
            handle: Some(handle),
        }
    }

    /// Stops the daemon (SHUTDOWN to every session) and returns what it did.
    pub fn stop(mut self) -> EchoStats {
        self.stop_inner().expect("echo server")
    }

    fn stop_inner(&mut self) -> Result<EchoStats, ServerError> {
        self.stop.store(true, Ordering::Release);
        match self.handle.take() {
            Some(h) => h.join().expect("echo thread panicked"),
            None => Ok(EchoStats::default()),
        }
    }
}

impl Drop for EchoDaemon {
    fn drop(&mut self) {
        let _ = self.stop_inner();
    }
}
