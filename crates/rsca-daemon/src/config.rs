//! `rsca.toml`: the daemon's configuration. Every field has a default; CLI flags override the
//! file; a client's session spec sets per-session values within the limits set here.
//!
//! There is deliberately no gate setting (no default signal, calibration or quantile, no list
//! of allowed signals): every spec carries a complete `GateConfig` (postcard has no "unset"
//! field), so a daemon-side default could never take effect; which signal suits a simulator
//! is the client's knowledge; and every signal costs the same forward pass, so a daemon has no
//! resource to protect by forbidding one. What must hold for any spec (a quantile in (0, 1),
//! a known signal) is the protocol's rule, checked for every hello.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// How a session's thread waits for its client's next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SessionWait {
    /// Sleep on the session's event (costs a wake-up, ~50 µs across cores here; no CPU).
    Block,
    /// Busy-poll (lowest latency; one core per busy session).
    Spin,
    /// Spin 20 µs after each reply, then block.
    Hybrid,
}

/// The daemon's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Service instance: services live under `rsca/<instance>/…`; `default`.
    pub instance: String,
    /// Background trainer threads; 1.
    pub trainer_threads: usize,
    /// Training jobs that may wait; further ones are dropped and counted; 64.
    pub trainer_queue: usize,
    /// Concurrent sessions accepted; 128.
    pub max_sessions: usize,
    /// Concurrent sessions of one client process (the pid of the hello's iceoryx2 node);
    /// further hellos are REJECTED (CLIENT_SESSION_LIMIT); 64.
    pub max_sessions_per_client: usize,
    /// Dead-client detection period, ms (DESIGN: ≤ 100); 100.
    pub cleanup_interval_ms: u64,
    /// Publish one telemetry record per step and per-session counters; true.
    pub telemetry: bool,
    /// Period of each session's `counters` record, ms; 1000.
    pub counters_interval_ms: u64,
    /// Per-step time budget for sessions that set none, µs (none = unbounded).
    pub default_deadline_us: Option<u32>,
    /// How session threads wait for messages; hybrid.
    pub session_wait: SessionWait,
    /// Where named sessions keep their checkpoints (none = named sessions are not saved).
    pub state_dir: Option<PathBuf>,
    /// A named session checkpoints every this many decisions (0 = only when it ends); 1000.
    pub checkpoint_every: u64,
    /// Bound on the sum of the live sessions' declared buffers (replay, planner, calibration
    /// window: `SessionSpec::memory_floats`), MiB; a hello that would exceed it is REJECTED
    /// (MEMORY_BUDGET) before anything is allocated. None: half the machine's memory, read at
    /// start ([`DaemonConfig::memory_budget_bytes`]).
    pub memory_budget_mb: Option<u64>,
    /// A session that has not had a RESET or STEP this many seconds after it was accepted is
    /// reclaimed (its client told, a closing counters record published); 0 = never; 300.
    pub idle_timeout_s: u64,
    /// Largest ONNX L-layer file a session may name, bytes; larger ones are REJECTED
    /// (ONNX_INVALID, `onnx too large`) before they are read; 64 MiB (docs/security.md).
    pub max_onnx_bytes: u64,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        DaemonConfig {
            instance: "default".into(),
            trainer_threads: 1,
            trainer_queue: 64,
            max_sessions: 128,
            max_sessions_per_client: 64,
            cleanup_interval_ms: 100,
            telemetry: true,
            counters_interval_ms: 1000,
            default_deadline_us: None,
            session_wait: SessionWait::Hybrid,
            state_dir: None,
            checkpoint_every: 1000,
            memory_budget_mb: None,
            idle_timeout_s: 300,
            max_onnx_bytes: rsca_onnx::DEFAULT_MAX_BYTES,
        }
    }
}

impl DaemonConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), String> {
        if self.max_sessions == 0 || self.max_sessions > 4096 {
            return Err(format!(
                "max_sessions must be in 1..=4096, got {}",
                self.max_sessions
            ));
        }
        if self.max_sessions_per_client == 0 || self.max_sessions_per_client > 4096 {
            return Err(format!(
                "max_sessions_per_client must be in 1..=4096, got {}",
                self.max_sessions_per_client
            ));
        }
        if !(1..=100).contains(&self.cleanup_interval_ms) {
            return Err(format!(
                "cleanup_interval_ms must be in 1..=100, got {}",
                self.cleanup_interval_ms
            ));
        }
        if !(10..=3_600_000).contains(&self.counters_interval_ms) {
            return Err(format!(
                "counters_interval_ms must be in 10..=3600000, got {}",
                self.counters_interval_ms
            ));
        }
        if self.trainer_threads == 0 || self.trainer_queue == 0 {
            return Err("trainer_threads and trainer_queue must be >= 1".into());
        }
        if self.memory_budget_mb == Some(0) {
            return Err("memory_budget_mb must be >= 1 when set".into());
        }
        if self.max_onnx_bytes == 0 {
            return Err("max_onnx_bytes must be >= 1".into());
        }
        Ok(())
    }

    /// The configuration as the daemon runs it: every default that is computed at start
    /// filled in (today `memory_budget_mb`, from the machine's memory), so that
    /// `rsca serve --print-config` shows each value in force. `None` fields that stay `None`
    /// mean "unset" in the daemon too (no state dir, no default deadline).
    pub fn effective(&self) -> DaemonConfig {
        const MIB: u64 = 1 << 20;
        let mut c = self.clone();
        c.memory_budget_mb = Some(self.memory_budget_bytes() / MIB);
        c
    }

    /// The memory budget in bytes: `memory_budget_mb`, or half of `MemTotal` in
    /// `/proc/meminfo` (4 GiB where that cannot be read).
    pub fn memory_budget_bytes(&self) -> u64 {
        const MIB: u64 = 1 << 20;
        match self.memory_budget_mb {
            Some(mb) => mb.saturating_mul(MIB),
            None => machine_memory_bytes().map_or(4096 * MIB, |b| b / 2),
        }
    }
}

/// `MemTotal` of `/proc/meminfo`, bytes.
fn machine_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb.saturating_mul(1024))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_effective_config_fills_the_memory_budget_and_keeps_a_set_one() {
        let d = DaemonConfig::default();
        let e = d.effective();
        assert_eq!(
            e.memory_budget_mb.map(|mb| mb << 20),
            Some(d.memory_budget_bytes() >> 20 << 20)
        );
        let set = DaemonConfig {
            memory_budget_mb: Some(64),
            ..DaemonConfig::default()
        };
        assert_eq!(set.effective().memory_budget_mb, Some(64));
        // Filling is idempotent: the effective config runs the same budget.
        assert_eq!(e.effective(), e);
    }
}
