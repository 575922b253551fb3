//! Pacing of refusals: a client that is refused again and again is answered later and later.
//!
//! A client that sends hellos in a loop to a full daemon is refused every time, and every
//! round trip costs CPU on both sides: its own node and services, the daemon's rejection
//! ports. On a machine of two cores a loop of ~60 refusals a second cost the paced sessions
//! beside it 5× their round-trip p99 (`rsca bench rogue`, measured before this existed). So,
//! per client, the first [`FREE_REFUSALS`] refusals are answered at once, and each further
//! one [`FIRST_DELAY`] later than that, doubling up to [`MAX_DELAY`]; a client that has not
//! been refused for [`FORGET_AFTER`] starts again from zero. Every hello is still answered
//! with its typed REJECTED, only later: a looping client ends up waiting instead of spinning.

use std::collections::HashMap;
use std::hash::Hash;
use std::time::{Duration, Instant};

/// Refusals of one client answered without delay.
pub const FREE_REFUSALS: u32 = 16;
/// Delay of the first paced refusal.
pub const FIRST_DELAY: Duration = Duration::from_millis(10);
/// Longest delay (well inside a client's default 5-s hello timeout).
pub const MAX_DELAY: Duration = Duration::from_secs(1);
/// A client refused nothing for this long is forgotten.
pub const FORGET_AFTER: Duration = Duration::from_secs(2);
/// Clients remembered at once; the oldest are forgotten beyond it.
const MAX_CLIENTS: usize = 1024;

/// The refusals of each client ([`FREE_REFUSALS`], [`FIRST_DELAY`], [`MAX_DELAY`],
/// [`FORGET_AFTER`]).
#[derive(Debug)]
pub struct RefusalPacer<K> {
    clients: HashMap<K, (u32, Instant)>,
}

impl<K: Eq + Hash + Copy> Default for RefusalPacer<K> {
    fn default() -> Self {
        RefusalPacer {
            clients: HashMap::new(),
        }
    }
}

impl<K: Eq + Hash + Copy> RefusalPacer<K> {
    /// Records a refusal of `client` at `now`; returns how long its answer should wait.
    pub fn refuse(&mut self, client: K, now: Instant) -> Duration {
        if self.clients.len() >= MAX_CLIENTS {
            self.clients
                .retain(|_, (_, last)| now.saturating_duration_since(*last) < FORGET_AFTER);
        }
        let e = self.clients.entry(client).or_insert((0, now));
        if now.saturating_duration_since(e.1) >= FORGET_AFTER {
            e.0 = 0;
        }
        e.0 = e.0.saturating_add(1);
        e.1 = now;
        delay_of(e.0)
    }
}

/// The delay of a client's `n`-th refusal in a row (1-based).
pub fn delay_of(n: u32) -> Duration {
    if n <= FREE_REFUSALS {
        return Duration::ZERO;
    }
    let doublings = (n - FREE_REFUSALS - 1).min(16);
    (FIRST_DELAY * (1u32 << doublings)).min(MAX_DELAY)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_refusals_are_free_then_each_waits_twice_as_long_up_to_the_cap() {
        assert_eq!(delay_of(1), Duration::ZERO);
        assert_eq!(delay_of(FREE_REFUSALS), Duration::ZERO);
        assert_eq!(delay_of(FREE_REFUSALS + 1), Duration::from_millis(10));
        assert_eq!(delay_of(FREE_REFUSALS + 2), Duration::from_millis(20));
        assert_eq!(delay_of(FREE_REFUSALS + 7), Duration::from_millis(640));
        assert_eq!(delay_of(FREE_REFUSALS + 8), MAX_DELAY);
        assert_eq!(delay_of(u32::MAX), MAX_DELAY);
    }

    #[test]
    fn clients_are_paced_apart_and_a_quiet_client_is_forgotten() {
        let mut p = RefusalPacer::default();
        let t0 = Instant::now();
        for _ in 0..FREE_REFUSALS {
            assert_eq!(p.refuse(1, t0), Duration::ZERO);
        }
        assert_eq!(p.refuse(1, t0), FIRST_DELAY);
        // Another client starts from zero.
        assert_eq!(p.refuse(2, t0), Duration::ZERO);
        // Refused again just before FORGET_AFTER: still paced, and twice as long.
        let t1 = t0 + FORGET_AFTER - Duration::from_millis(1);
        assert_eq!(p.refuse(1, t1), 2 * FIRST_DELAY);
        // Quiet for FORGET_AFTER: forgotten.
        assert_eq!(p.refuse(1, t1 + FORGET_AFTER), Duration::ZERO);
    }
}
