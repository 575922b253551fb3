//! How a side waits for its peer: spin, block on the companion event, or spin then block.

use std::time::{Duration, Instant};

use iceoryx2::port::listener::{Listener, ListenerWaitError};

use crate::Ipc;
use crate::protocol::{EVENT_NOTIFIER_DEAD, EVENT_NOTIFIER_DROPPED};

/// How to wait for a reply (or, on the daemon side, for a message).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitStrategy {
    /// Busy-poll the subscriber: ~1 µs round trips, one core busy while waiting.
    Spin,
    /// Block on the companion event service (listener) until notified or timed out.
    Block,
    /// Spin for `spin_us` microseconds, then block.
    Hybrid {
        /// How long to spin before blocking, µs.
        spin_us: u32,
    },
}

impl Default for WaitStrategy {
    /// `Hybrid { spin_us: 20 }`.
    fn default() -> Self {
        WaitStrategy::Hybrid { spin_us: 20 }
    }
}

/// What one pause saw.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Pause {
    /// A notifier of the peer was dropped or found dead: check the peer's liveness now.
    pub peer_event: bool,
}

fn collect(p: &mut Pause) -> impl FnMut(iceoryx2::prelude::EventActivation) + '_ {
    move |ev| {
        let id = ev.id.as_value();
        if id == EVENT_NOTIFIER_DROPPED || id == EVENT_NOTIFIER_DEAD {
            p.peer_event = true;
        }
    }
}

/// `spin_loop` hints per spin pause. A PAUSE costs tens of cycles on these AMD cores, so
/// 16 of them made each poll of the peer's queue wait ≈ 0.3 µs, and a reply was seen half of
/// that late on average on each side. Measured with `rsca bench ipc`, four A/B pairs in one
/// sitting: spin p50 2.52 → 1.97 µs through the daemon (raw 1.87 → 1.36), hybrid 2.60 → 2.01;
/// the spin phase still ends by time, so a spinning waiter burns no more CPU than before.
const SPINS: usize = 2;

/// One pause of a wait loop that started at `started` and must look again by `until`.
///
/// Blocking follows "drain, then re-check, then block": pending notifications are consumed,
/// `has_data` is asked once more, and only then does the listener block, so a notification
/// sent after the caller's last poll always ends the block.
pub(crate) fn pause(
    strategy: WaitStrategy,
    started: Instant,
    until: Instant,
    listener: &Listener<Ipc>,
    has_data: impl Fn() -> bool,
) -> Result<Pause, String> {
    let spin = match strategy {
        WaitStrategy::Spin => true,
        WaitStrategy::Block => false,
        WaitStrategy::Hybrid { spin_us } => {
            started.elapsed() < Duration::from_micros(u64::from(spin_us))
        }
    };
    let mut p = Pause::default();
    if spin {
        for _ in 0..SPINS {
            core::hint::spin_loop();
        }
        return Ok(p);
    }
    match listener.try_wait(collect(&mut p)) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
        Err(e) => return Err(format!("listener try_wait: {e:?}")),
    }
    if p.peer_event || has_data() {
        return Ok(p);
    }
    let now = Instant::now();
    if until <= now {
        return Ok(p);
    }
    // A signal, or a stop and continue (SIGSTOP/SIGTSTP then SIGCONT: Linux fails a socket
    // wait with a timeout with EINTR even without a handler), only ends this pause early: the
    // caller looks again and its deadline still bounds the wait.
    match listener.timed_wait(collect(&mut p), until - now) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(p),
        Err(e) => Err(format!("listener timed_wait: {e:?}")),
    }
}
