//! The stall canary: a thread with nothing to do but sleep to 2 ms deadlines and note how late
//! it woke.
//!
//! The shared 2-core VMs rsca is measured on lose tens of milliseconds to their host now and
//! then (a C probe with nothing of rsca running saw a sleeper wake up to 57 ms late). Any thread asleep or runnable
//! at that moment, the canary included, comes back that late. So a deadline miss or a late reply
//! whose time window (widened by [`MARGIN`] on both sides) overlaps a canary oversleep of at
//! least [`STALL`] is put down to the host; one that overlaps none is rsca's to explain (rsca's
//! own, or another process competing for the same cores: the canary wakes on time through
//! ordinary contention). [`CanaryLog::attribute`] does that sorting.
//!
//! The canary costs what its wake-ups cost, and [`CanaryLog::cpu_share`] reports the figure of
//! each run. The period is 2 ms, not 1 ms: on these 2-core VMs a sleeper that wakes every
//! millisecond costs 1.0 % of a core at the floor (a C probe, `nanosleep` or an absolute
//! `clock_nanosleep` alike) and 1.3–1.6 % under load, and one that wakes every 2 ms 0.4–0.5 %.
//! What the longer period gives up is conservative: a host stall is seen as an oversleep of its
//! length less the sleep it interrupted, so a 5–7 ms stall may now fall under [`STALL`] and its
//! lapses count as rsca's, never the other way round.

use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The canary's sleep: it is due every 2 ms (the module doc says why not every millisecond).
pub const PERIOD: Duration = Duration::from_millis(2);
/// An oversleep at least this long is a host stall.
pub const STALL: Duration = Duration::from_millis(5);
/// How far before or after a lapse's window a stall still explains it: the canary sees a stall
/// only when it wakes, and a stall just before a request delays the thread that serves it.
pub const MARGIN: Duration = STALL;
/// Stalls kept (a run that stalls more often than this is broken anyway; counting goes on).
const MAX_STALLS: usize = 100_000;

/// One canary oversleep of at least [`STALL`]: from its due time to its wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stall {
    /// When the canary should have woken.
    pub from: Instant,
    /// When it did.
    pub to: Instant,
}

impl Stall {
    /// The oversleep.
    pub fn length(&self) -> Duration {
        self.to.saturating_duration_since(self.from)
    }
}

/// What the canary saw between [`Canary::start`] and [`Canary::stop`].
#[derive(Debug, Clone, Default)]
pub struct CanaryLog {
    /// Wake-ups.
    pub wakes: u64,
    /// Wake-ups more than a period late.
    pub late_wakes: u64,
    /// The largest oversleep.
    pub max_oversleep: Duration,
    /// Oversleeps of at least [`STALL`], in time order (at most 100,000 kept).
    pub stalls: Vec<Stall>,
    /// Stalls seen, kept or not.
    pub stall_count: u64,
    /// Wall time the canary ran.
    pub elapsed: Duration,
    /// CPU time the canary's thread used (Linux; zero elsewhere).
    pub cpu: Duration,
}

/// Misses sorted by [`CanaryLog::attribute`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Attribution {
    /// Lapses with a host stall in their window.
    pub host: u64,
    /// Lapses with none.
    pub rsca: u64,
}

impl CanaryLog {
    /// Whether a stall overlaps `[from − MARGIN, to + MARGIN]`.
    pub fn explains(&self, from: Instant, to: Instant) -> bool {
        // Stalls are in time order and do not overlap, so the first one that ends late enough
        // is the only candidate.
        let first = self.stalls.partition_point(|s| s.to + MARGIN < from);
        self.stalls
            .get(first)
            .is_some_and(|s| s.from <= to + MARGIN)
    }

    /// Sorts lapses, each the `(sent, received)` window of one exchange, into host and rsca.
    pub fn attribute(&self, lapses: impl IntoIterator<Item = (Instant, Instant)>) -> Attribution {
        let mut a = Attribution::default();
        for (from, to) in lapses {
            if self.explains(from, to) {
                a.host += 1;
            } else {
                a.rsca += 1;
            }
        }
        a
    }

    /// The canary's CPU time over its wall time (0 when the CPU time is unknown).
    pub fn cpu_share(&self) -> f64 {
        if self.elapsed.is_zero() {
            return 0.0;
        }
        self.cpu.as_secs_f64() / self.elapsed.as_secs_f64()
    }
}

/// The running canary thread; [`Canary::stop`] ends it and returns its [`CanaryLog`].
pub struct Canary {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<CanaryLog>>,
}

impl Canary {
    /// Starts the canary thread.
    pub fn start() -> io::Result<Canary> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("rsca-canary".into())
            .spawn(move || watch(&flag))?;
        Ok(Canary {
            stop,
            handle: Some(handle),
        })
    }

    /// Stops the thread (within a period) and returns what it saw.
    pub fn stop(mut self) -> CanaryLog {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for Canary {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The canary's loop: sleep to the next due time, note the oversleep.
fn watch(stop: &AtomicBool) -> CanaryLog {
    let mut log = CanaryLog::default();
    let t0 = Instant::now();
    let cpu0 = thread_cpu();
    let mut due = t0 + PERIOD;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let woke = Instant::now();
        let late = woke.saturating_duration_since(due);
        log.wakes += 1;
        log.max_oversleep = log.max_oversleep.max(late);
        if late > PERIOD {
            log.late_wakes += 1;
        }
        if late >= STALL {
            log.stall_count += 1;
            if log.stalls.len() < MAX_STALLS {
                log.stalls.push(Stall {
                    from: due,
                    to: woke,
                });
            }
        }
        // After a long oversleep the next deadline is a period from now: catching up would
        // be a burst of wake-ups that measure nothing.
        due = if late > PERIOD { woke } else { due } + PERIOD;
    }
    log.elapsed = t0.elapsed();
    log.cpu = thread_cpu().saturating_sub(cpu0);
    log
}

/// CPU time of the calling thread.
#[cfg(target_os = "linux")]
fn thread_cpu() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant Linux supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return Duration::ZERO;
    }
    Duration::new(
        ts.tv_sec.max(0) as u64,
        ts.tv_nsec.clamp(0, 999_999_999) as u32,
    )
}

#[cfg(not(target_os = "linux"))]
fn thread_cpu() -> Duration {
    Duration::ZERO
}

#[cfg(test)]
mod tests {
    use super::*;

    fn log_with(stalls: &[(u64, u64)], t0: Instant) -> CanaryLog {
        let ms = |x: u64| t0 + Duration::from_millis(x);
        CanaryLog {
            stalls: stalls
                .iter()
                .map(|&(a, b)| Stall {
                    from: ms(a),
                    to: ms(b),
                })
                .collect(),
            ..CanaryLog::default()
        }
    }

    #[test]
    fn a_lapse_is_the_hosts_only_near_a_stall() {
        let t0 = Instant::now();
        let ms = |x: u64| t0 + Duration::from_millis(x);
        // Stalls at 100–130 ms and 500–507 ms.
        let log = log_with(&[(100, 130), (500, 507)], t0);
        // Inside, overlapping, and within the 5 ms margin on either side: the host's.
        assert!(log.explains(ms(110), ms(112)));
        assert!(log.explains(ms(90), ms(101)));
        assert!(log.explains(ms(134), ms(140)));
        assert!(log.explains(ms(480), ms(496)));
        // Further away, or between the stalls: rsca's.
        assert!(!log.explains(ms(136), ms(140)));
        assert!(!log.explains(ms(200), ms(300)));
        assert!(!log.explains(ms(80), ms(94)));
        assert!(!log.explains(ms(513), ms(600)));
        let a = log.attribute([(ms(110), ms(112)), (ms(200), ms(210)), (ms(505), ms(509))]);
        assert_eq!(a, Attribution { host: 2, rsca: 1 });
    }

    #[test]
    fn no_stalls_means_every_lapse_is_rscas() {
        let t0 = Instant::now();
        let log = log_with(&[], t0);
        let a = log.attribute((0..5).map(|i| (t0, t0 + Duration::from_millis(i))));
        assert_eq!(a, Attribution { host: 0, rsca: 5 });
    }

    #[test]
    fn the_canary_wakes_about_every_period() {
        let c = Canary::start().expect("spawn");
        std::thread::sleep(Duration::from_millis(120));
        let log = c.stop();
        // Roughly one wake per period (a loaded test machine wakes it late, never early).
        let periods = (log.elapsed.as_secs_f64() / PERIOD.as_secs_f64()) as u64;
        assert!(
            log.wakes >= 5 && log.wakes <= periods + 1,
            "wakes {} in {periods} periods",
            log.wakes
        );
        assert!(log.elapsed >= Duration::from_millis(120));
        assert_eq!(log.stall_count as usize, log.stalls.len());
        for s in &log.stalls {
            assert!(s.length() >= STALL);
        }
        assert!(log.cpu_share() >= 0.0 && log.cpu_share() <= 1.0);
    }
}
