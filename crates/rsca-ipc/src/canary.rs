//! The stall canary: one thread per CPU, pinned there, with nothing to do but sleep to 2 ms
//! deadlines and note how late it woke.
//!
//! The shared 2-core VMs rsca is measured on lose tens of milliseconds to their host now and
//! then (a C probe with nothing of rsca running saw a sleeper wake up to 57 ms late). The host
//! stalls a virtual CPU, not the whole machine: a thread asleep or runnable on that vCPU at that
//! moment, its canary included, comes back that late, while the other vCPU may run on. So each
//! CPU has its canary, and a deadline miss or a late reply whose time window (widened by
//! [`MARGIN`] on both sides) overlaps an oversleep of at least [`STALL`] of any of them is put
//! down to the host; one that overlaps none is rsca's to explain (rsca's own, or another
//! process competing for the same cores: a canary wakes on time through ordinary contention).
//! [`CanaryLog::attribute`] does that sorting. Seen with `perf sched` in `rsca bench capacity`
//! (always-slow, 8 clients): a session thread was on CPU 0 for 8.6 ms to run a 1.1 ms plan,
//! while CPU 0's canary waited those 8.6 ms to run and CPU 1 went on serving other sessions;
//! a single canary that happened to sleep on CPU 1 would have called that reply rsca's.
//!
//! A canary costs what its wake-ups cost, and [`CanaryLog::cpu_share`] reports the figure of
//! each run (all canaries together, in cores). The period is 2 ms, not 1 ms: on these 2-core
//! VMs a sleeper that wakes every millisecond costs 1.0 % of a core at the floor (a C probe,
//! `nanosleep` or an absolute `clock_nanosleep` alike) and 1.3–1.6 % under load, and one that
//! wakes every 2 ms 0.4–0.5 %. What the longer period gives up is conservative: a host stall is
//! seen as an oversleep of its length less the sleep it interrupted, so a 5–7 ms stall may now
//! fall under [`STALL`] and its lapses count as rsca's, never the other way round.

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
    /// CPU time the canaries' threads used together (Linux; zero elsewhere).
    pub cpu: Duration,
    /// Canary threads merged into this log (one per CPU).
    pub canaries: usize,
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

    /// One log of several canaries' (one per CPU): see [`Canary::stop`].
    pub fn merge(logs: Vec<CanaryLog>) -> CanaryLog {
        let mut out = CanaryLog::default();
        let mut stalls = Vec::new();
        for l in logs {
            out.canaries += l.canaries;
            out.wakes += l.wakes;
            out.late_wakes += l.late_wakes;
            out.max_oversleep = out.max_oversleep.max(l.max_oversleep);
            out.stall_count += l.stall_count;
            out.elapsed = out.elapsed.max(l.elapsed);
            out.cpu += l.cpu;
            stalls.extend(l.stalls);
        }
        stalls.sort_by_key(|s| s.from);
        for s in stalls {
            let kept = out.stalls.len();
            match out.stalls.last_mut() {
                Some(last) if s.from <= last.to => last.to = last.to.max(s.to),
                _ if kept < MAX_STALLS => out.stalls.push(s),
                _ => {}
            }
        }
        out
    }

    /// The canaries' CPU time over their wall time, in cores (0 when the CPU time is
    /// unknown): two canaries at 0.4 % of a core each give 0.008.
    pub fn cpu_share(&self) -> f64 {
        if self.elapsed.is_zero() {
            return 0.0;
        }
        self.cpu.as_secs_f64() / self.elapsed.as_secs_f64()
    }
}

/// The running canary threads, one pinned to each CPU the process may run on;
/// [`Canary::stop`] ends them and returns their merged [`CanaryLog`].
///
/// One per CPU, because the host stalls a virtual CPU, not the machine: a vCPU that went idle
/// waits for the host to run it again when its timer fires, and a thread woken there meets the
/// same wait. A single canary sleeps on one vCPU at a time and misses what happens on the other
/// (the module doc has a case traced with `perf sched`).
pub struct Canary {
    stop: Arc<AtomicBool>,
    handles: Vec<JoinHandle<CanaryLog>>,
}

impl Canary {
    /// Starts one canary thread per CPU of the process's affinity mask, each pinned to its CPU
    /// (Linux; elsewhere one unpinned thread).
    pub fn start() -> io::Result<Canary> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut handles = Vec::new();
        for cpu in allowed_cpus() {
            let flag = Arc::clone(&stop);
            let spawned = std::thread::Builder::new()
                .name(format!("rsca-canary-{}", cpu.unwrap_or(0)))
                .spawn(move || {
                    if let Some(c) = cpu {
                        pin_to(c);
                    }
                    watch(&flag)
                });
            match spawned {
                Ok(h) => handles.push(h),
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    for h in handles {
                        let _ = h.join();
                    }
                    return Err(e);
                }
            }
        }
        Ok(Canary { stop, handles })
    }

    /// Stops the threads (within a period) and returns what they saw, merged: wake-ups and CPU
    /// time summed, the largest oversleep, and the stalls of all CPUs as one time-ordered list
    /// of disjoint windows (overlapping stalls of two CPUs become one).
    pub fn stop(mut self) -> CanaryLog {
        self.stop.store(true, Ordering::Relaxed);
        let logs: Vec<CanaryLog> = std::mem::take(&mut self.handles)
            .into_iter()
            .filter_map(|h| h.join().ok())
            .collect();
        CanaryLog::merge(logs)
    }
}

impl Drop for Canary {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for h in std::mem::take(&mut self.handles) {
            let _ = h.join();
        }
    }
}

/// The CPUs of the calling thread's affinity mask (`Some(cpu)` each), or one `None` where
/// that is unknown.
#[cfg(target_os = "linux")]
fn allowed_cpus() -> Vec<Option<usize>> {
    // SAFETY: cpu_set_t is plain data, zeroed is the empty set; sched_getaffinity with pid 0
    // writes at most size_of::<cpu_set_t>() bytes into it.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return vec![None];
    }
    // SAFETY: CPU_ISSET only reads the set for indices below CPU_SETSIZE.
    let cpus: Vec<Option<usize>> = (0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .map(Some)
        .collect();
    if cpus.is_empty() { vec![None] } else { cpus }
}

#[cfg(not(target_os = "linux"))]
fn allowed_cpus() -> Vec<Option<usize>> {
    vec![None]
}

/// Pins the calling thread to `cpu` (best effort: unpinned, it still watches some CPU).
#[cfg(target_os = "linux")]
fn pin_to(cpu: usize) {
    // SAFETY: as in `allowed_cpus`; CPU_SET writes the bit of `cpu` < CPU_SETSIZE (it came
    // from the mask) and sched_setaffinity with pid 0 changes only this thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        let _ = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

#[cfg(not(target_os = "linux"))]
fn pin_to(_: usize) {}

/// The canary's loop: sleep to the next due time, note the oversleep.
fn watch(stop: &AtomicBool) -> CanaryLog {
    let mut log = CanaryLog {
        canaries: 1,
        ..CanaryLog::default()
    };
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
    fn the_stalls_of_two_cpus_merge_into_disjoint_windows() {
        let t0 = Instant::now();
        let a = CanaryLog {
            canaries: 1,
            wakes: 10,
            max_oversleep: Duration::from_millis(30),
            stall_count: 2,
            cpu: Duration::from_millis(1),
            elapsed: Duration::from_secs(1),
            ..log_with(&[(100, 130), (500, 507)], t0)
        };
        let b = CanaryLog {
            canaries: 1,
            wakes: 7,
            max_oversleep: Duration::from_millis(12),
            stall_count: 2,
            cpu: Duration::from_millis(2),
            elapsed: Duration::from_secs(1),
            ..log_with(&[(120, 140), (300, 312)], t0)
        };
        let m = CanaryLog::merge(vec![a, b]);
        let ms = |x: u64| t0 + Duration::from_millis(x);
        let windows: Vec<_> = m.stalls.iter().map(|s| (s.from, s.to)).collect();
        assert_eq!(
            windows,
            vec![(ms(100), ms(140)), (ms(300), ms(312)), (ms(500), ms(507))]
        );
        assert_eq!((m.canaries, m.wakes, m.stall_count), (2, 17, 4));
        assert_eq!(m.max_oversleep, Duration::from_millis(30));
        assert_eq!(m.cpu, Duration::from_millis(3));
        // A lapse in the second CPU's stall only is the host's; one between them is rsca's.
        assert!(m.explains(ms(305), ms(309)));
        assert!(m.explains(ms(138), ms(144)));
        assert!(!m.explains(ms(200), ms(250)));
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
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(log.canaries, cpus);
        // Roughly one wake per period and canary (a loaded test machine wakes them late, never
        // early).
        let periods = (log.elapsed.as_secs_f64() / PERIOD.as_secs_f64()) as u64;
        let n = log.canaries as u64;
        assert!(
            log.wakes >= 5 * n && log.wakes <= (periods + 1) * n,
            "wakes {} in {periods} periods",
            log.wakes
        );
        assert!(log.elapsed >= Duration::from_millis(120));
        // Stalls of two CPUs at the same moment (a loaded test machine) merge into one window,
        // so the merged list can be shorter than the count, never longer.
        assert!(log.stalls.len() as u64 <= log.stall_count);
        assert_eq!(log.stall_count == 0, log.stalls.is_empty());
        for s in &log.stalls {
            assert!(s.length() >= STALL);
        }
        for w in log.stalls.windows(2) {
            assert!(w[0].to < w[1].from, "merged stalls overlap: {w:?}");
        }
        assert!(log.cpu_share() >= 0.0 && log.cpu_share() <= n as f64);
    }
}
