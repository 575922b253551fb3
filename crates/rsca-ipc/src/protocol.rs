//! Wire layouts, service names, codes and the stateless validation of messages.
//!
//! Everything a peer must agree on lives here; `docs/protocol.md` describes the same
//! contract for implementers in other languages. The `#[repr(C)]` headers have no implicit
//! padding: every byte is a named field, so their layout is the same in C, Python (`ctypes`)
//! and Rust.

use core::fmt;
use core::str::FromStr;

use iceoryx2::prelude::ZeroCopySend;
use rsca_core::agent::{Decision, MAX_ACTION_DIM, Phase};
use rsca_core::spec::Mode;
use rsca_core::uncertainty::Trigger;
use thiserror::Error;

use crate::spec::{LLayerSpec, SessionSpec};

/// Version of this protocol; a hello with another version is rejected with
/// [`ErrorCode::WrongProtocolVersion`]. History: 1 first release; 2 `SessionSpec::resume`;
/// 3 the gate's `signal`, `calibration` and `quantile` in the spec, surprise, gate input and
/// trigger in [`ActHeader`], [`TelemetryRecord`] (v2) and per-trigger Slow-Mode counts in
/// [`SessionCounters`] (v2); 4 `Resume` as an enum, ACCEPTED's `RESUMED` flag, error code 17
/// (memory budget), SHUTDOWN for a reclaimed session; 5 error code 18 (sessions per client)
/// and the checkpoint-write health in [`SessionCounters`] (v3); 6 the `distill` L-layer
/// (`LLayerSpec` variant 2), the session's phase in [`ActHeader::flags`] bits 3–4
/// ([`ACT_FLAG_PHASE_SHIFT`]) and in [`SessionCounters`] (v4, at the old `reserved`), and the
/// ONNX L-layer (`LLayerSpec::Onnx`, variant 3) with error code 19 (`OnnxInvalid`); 7 the
/// project planner's fields in `CemConfig`, the tasks `cartpole_paper` and `hopper_paper`,
/// [`TelemetryRecord`] v3 (the plan's iterations) and [`SessionCounters`] v5 (plans,
/// iterations, cut plans, the iteration cap, the time budget, the policy prior); 8 the gate's
/// `signal = "cusum"` (`Signal` variant 3, the spec's sequential test) and trigger code 4
/// ([`TRIGGER_CUSUM`]); 9 [`SessionCounters`] v6 (the calibration windows the world moved in); 10 the gate's
/// `episode_probe` (a `bool` after `quantile` in the spec's `GateConfig`).
pub const PROTOCOL_VERSION: u32 = 10;

/// First field of every hello: the ASCII bytes `RSCAHELO` read as a little-endian `u64`.
pub const HELLO_MAGIC: u64 = u64::from_le_bytes(*b"RSCAHELO");

/// Largest encoded [`SessionSpec`] a hello may carry, in bytes.
pub const MAX_SPEC_BYTES: usize = 8192;

/// Length of [`ActHeader::message`], in bytes (96 up to protocol version 2: the last 16 bytes
/// now carry [`ActHeader::surprise`] and [`ActHeader::signal`], which are 0 in a REJECTED, so
/// a version-2 client still reads a NUL-terminated message there).
pub const MESSAGE_LEN: usize = 80;

/// Instance name used when none is given.
pub const DEFAULT_INSTANCE: &str = "default";

/// Longest instance name, in bytes.
pub const MAX_INSTANCE_LEN: usize = 32;

/// Event id a peer sends after every sample (`notify()` with the default id).
pub const EVENT_DATA: usize = 0;
/// Event id iceoryx2 emits on a session's event service when a notifier is dropped.
pub const EVENT_NOTIFIER_DROPPED: usize = 1;
/// Event id iceoryx2 emits on a session's event service when a notifier's node is found dead.
pub const EVENT_NOTIFIER_DEAD: usize = 2;
/// Largest event id used on rsca event services.
pub const EVENT_ID_MAX: usize = 3;

/// Subscriber buffer (samples) of a session's `obs` and `act` channels.
pub const SESSION_BUFFER: usize = 4;

// ---------------------------------------------------------------------------------------------
// Names
// ---------------------------------------------------------------------------------------------

/// An instance name that is not `[A-Za-z0-9_-]{1,32}`.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("instance name {0:?} must match [A-Za-z0-9_-]{{1,32}}")]
pub struct InstanceNameError(pub String);

/// Checks an instance name: 1 to 32 bytes of `[A-Za-z0-9_-]`.
pub fn validate_instance(instance: &str) -> Result<(), InstanceNameError> {
    let ok = !instance.is_empty()
        && instance.len() <= MAX_INSTANCE_LEN
        && instance
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(InstanceNameError(instance.to_string()))
    }
}

/// `rsca/<instance>/hello`: the publish-subscribe service (and its event service) on which
/// clients announce sessions.
pub fn hello_service_name(instance: &str) -> String {
    format!("rsca/{instance}/hello")
}

/// `rsca/<instance>/telemetry`: one [`TelemetryRecord`] per step per session.
pub fn telemetry_service_name(instance: &str) -> String {
    format!("rsca/{instance}/telemetry")
}

/// `rsca/<instance>/counters`: one [`SessionCounters`] per session every counters period and
/// when the session ends.
pub fn counters_service_name(instance: &str) -> String {
    format!("rsca/{instance}/counters")
}

/// `rsca/<instance>/session/<id>/obs`: client → daemon observations of one session.
pub fn obs_service_name(instance: &str, id: SessionId) -> String {
    format!("rsca/{instance}/session/{id}/obs")
}

/// `rsca/<instance>/session/<id>/act`: daemon → client replies of one session.
pub fn act_service_name(instance: &str, id: SessionId) -> String {
    format!("rsca/{instance}/session/{id}/act")
}

/// `rsca/<instance>/`: the prefix of every service of an instance.
pub fn instance_prefix(instance: &str) -> String {
    format!("rsca/{instance}/")
}

// ---------------------------------------------------------------------------------------------
// Session id
// ---------------------------------------------------------------------------------------------

/// A session's identity: 128 random bits, printed as 32 lower-case hex digits (`hi` first).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct SessionId {
    /// High 64 bits (the first 16 hex digits).
    pub hi: u64,
    /// Low 64 bits (the last 16 hex digits).
    pub lo: u64,
}

/// The operating system's random source failed.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("OS randomness unavailable: {0}")]
pub struct RandomError(pub String);

impl SessionId {
    /// A fresh id from the operating system's random source.
    pub fn random() -> Result<Self, RandomError> {
        let mut b = [0u8; 16];
        getrandom::fill(&mut b).map_err(|e| RandomError(e.to_string()))?;
        let (hi, lo) = b.split_at(8);
        let mut h = [0u8; 8];
        let mut l = [0u8; 8];
        h.copy_from_slice(hi);
        l.copy_from_slice(lo);
        Ok(SessionId {
            hi: u64::from_le_bytes(h),
            lo: u64::from_le_bytes(l),
        })
    }

    /// The id as one 128-bit number (`hi << 64 | lo`).
    pub fn as_u128(self) -> u128 {
        (u128::from(self.hi) << 64) | u128::from(self.lo)
    }
}

impl fmt::Display for SessionId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}{:016x}", self.hi, self.lo)
    }
}

/// A string that is not 32 hex digits.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("session id must be 32 hex digits, got {0:?}")]
pub struct SessionIdParseError(pub String);

impl FromStr for SessionId {
    type Err = SessionIdParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || SessionIdParseError(s.to_string());
        if s.len() != 32 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(err());
        }
        let hi = u64::from_str_radix(&s[..16], 16).map_err(|_| err())?;
        let lo = u64::from_str_radix(&s[16..], 16).map_err(|_| err())?;
        Ok(SessionId { hi, lo })
    }
}

// ---------------------------------------------------------------------------------------------
// Codes
// ---------------------------------------------------------------------------------------------

/// Why the daemon rejected a hello or a message; the number travels in
/// [`ActHeader::error_code`] and never changes meaning. `0` means "no error".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ErrorCode {
    /// 1: the hello's `protocol_version` is not [`PROTOCOL_VERSION`].
    WrongProtocolVersion = 1,
    /// 2: the hello's `magic` is not [`HELLO_MAGIC`].
    BadMagic = 2,
    /// 3: the hello's spec bytes are not a postcard-encoded [`SessionSpec`].
    SpecUndecodable = 3,
    /// 4: the hello's spec is longer than [`MAX_SPEC_BYTES`].
    SpecTooLarge = 4,
    /// 5: the spec decoded but is inconsistent or outside the daemon's limits.
    SpecInvalid = 5,
    /// 6: a session with this id exists already (or is being set up).
    DuplicateSessionId = 6,
    /// 7: `obs_len` is not the spec's `obs_dim`.
    ObsLengthMismatch = 7,
    /// 8: an observation, reward, difficulty or client action value is NaN or infinite.
    NonFinite = 8,
    /// 9: a STEP arrived with no episode in progress (before the first RESET, or after a
    /// terminated/truncated STEP).
    StepBeforeReset = 9,
    /// 10: a message arrived after the session was closed.
    SessionClosed = 10,
    /// 11: the daemon is shutting down; the session is over.
    ShuttingDown = 11,
    /// 12: informational, in a DECISION: the step overran the session's deadline and answers
    /// with the best action found in time.
    DeadlineMissed = 12,
    /// 13: a fault inside the daemon; the message may be retried.
    Internal = 13,
    /// 14: the message is malformed: unknown `kind` or `flags` bits, payload length not
    /// `obs_len + action_len`, an action without `HAS_CLIENT_ACTION`, or a payload on CLOSE.
    BadMessage = 14,
    /// 15: the client action has the wrong length, is missing although the spec's L-layer is
    /// `client`, or is not a valid Discrete index.
    ClientActionInvalid = 15,
    /// 16: the daemon already hosts its maximum number of sessions.
    TooManySessions = 16,
    /// 17: the session's declared buffers would take the daemon's sessions past its memory
    /// budget (`memory_budget_mb`); the message gives the numbers.
    MemoryBudget = 17,
    /// 18: the hello's client already holds `max_sessions_per_client` sessions (protocol 5).
    ClientSessionLimit = 18,
    /// 19: the spec's ONNX L-layer file cannot be used (protocol 6); the message starts with
    /// `onnx <case>:` — `missing`, `unreadable`, `too large`, `malformed`, `input shape`,
    /// `output shape` — then the path.
    OnnxInvalid = 19,
}

impl ErrorCode {
    /// Every code, in numeric order.
    pub const ALL: [ErrorCode; 19] = [
        ErrorCode::WrongProtocolVersion,
        ErrorCode::BadMagic,
        ErrorCode::SpecUndecodable,
        ErrorCode::SpecTooLarge,
        ErrorCode::SpecInvalid,
        ErrorCode::DuplicateSessionId,
        ErrorCode::ObsLengthMismatch,
        ErrorCode::NonFinite,
        ErrorCode::StepBeforeReset,
        ErrorCode::SessionClosed,
        ErrorCode::ShuttingDown,
        ErrorCode::DeadlineMissed,
        ErrorCode::Internal,
        ErrorCode::BadMessage,
        ErrorCode::ClientActionInvalid,
        ErrorCode::TooManySessions,
        ErrorCode::MemoryBudget,
        ErrorCode::ClientSessionLimit,
        ErrorCode::OnnxInvalid,
    ];

    /// The stable number.
    pub fn as_u32(self) -> u32 {
        self as u32
    }

    /// The code with this number, if any.
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.iter().copied().find(|c| c.as_u32() == v)
    }

    /// A short human-readable description.
    pub fn describe(self) -> &'static str {
        match self {
            ErrorCode::WrongProtocolVersion => "wrong protocol version",
            ErrorCode::BadMagic => "bad magic",
            ErrorCode::SpecUndecodable => "spec undecodable",
            ErrorCode::SpecTooLarge => "spec too large",
            ErrorCode::SpecInvalid => "spec invalid",
            ErrorCode::DuplicateSessionId => "duplicate session id",
            ErrorCode::ObsLengthMismatch => "observation length mismatch",
            ErrorCode::NonFinite => "non-finite value",
            ErrorCode::StepBeforeReset => "step before reset",
            ErrorCode::SessionClosed => "session closed",
            ErrorCode::ShuttingDown => "daemon shutting down",
            ErrorCode::DeadlineMissed => "deadline missed",
            ErrorCode::Internal => "internal error",
            ErrorCode::BadMessage => "malformed message",
            ErrorCode::ClientActionInvalid => "client action invalid",
            ErrorCode::TooManySessions => "too many sessions",
            ErrorCode::MemoryBudget => "memory budget exceeded",
            ErrorCode::ClientSessionLimit => "too many sessions for this client",
            ErrorCode::OnnxInvalid => "ONNX L-layer file refused",
        }
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.describe(), self.as_u32())
    }
}

/// [`ObsHeader::kind`]: start an episode.
pub const KIND_RESET: u32 = 1;
/// [`ObsHeader::kind`]: one control step.
pub const KIND_STEP: u32 = 2;
/// [`ObsHeader::kind`]: end the session.
pub const KIND_CLOSE: u32 = 3;

/// [`ObsHeader::flags`]: the observation is terminal.
pub const FLAG_TERMINATED: u32 = 1;
/// [`ObsHeader::flags`]: the episode was cut by a time limit.
pub const FLAG_TRUNCATED: u32 = 2;
/// [`ObsHeader::flags`]: the payload ends with the client's own action (`action_len` floats).
pub const FLAG_HAS_CLIENT_ACTION: u32 = 4;
/// [`ObsHeader::flags`]: [`ObsHeader::difficulty`] carries the client's difficulty tag.
pub const FLAG_HAS_DIFFICULTY: u32 = 8;
/// Every defined [`ObsHeader::flags`] bit.
pub const KNOWN_OBS_FLAGS: u32 =
    FLAG_TERMINATED | FLAG_TRUNCATED | FLAG_HAS_CLIENT_ACTION | FLAG_HAS_DIFFICULTY;

/// [`ActHeader::flags`] / [`TelemetryRecord::flags`]: an online ensemble update (or the
/// warm-up fit) ran inside this step (sessions with `inline_training`; the daemon's trainer
/// threads train outside the step).
pub const ACT_FLAG_TRAINED: u32 = 1;
/// [`ActHeader::flags`] / [`TelemetryRecord::flags`]: the session is still warming up, i.e.
/// collecting its warm-up transitions, waiting for its warm-up fit, or in its calibration
/// window (`SessionSpec::calibration_steps`): the L-layer acted and the gate was not
/// consulted. Clear from the first gated decision on.
pub const ACT_FLAG_WARMING_UP: u32 = 2;
/// [`ActHeader::flags`] of an ACCEPTED reply: the session continues its checkpoint (a hello
/// with `resume = must`, or `auto` when the daemon kept a checkpoint of the name).
pub const ACT_FLAG_RESUMED: u32 = 4;
/// [`ActHeader::flags`] / [`TelemetryRecord::flags`] of a DECISION or DONE: bits 3–4 hold the
/// session's phase (rsca-core's `Phase::code`: 0 gating, 1 warmup, 2 distilling,
/// 3 calibrating). Read it with [`act_phase`].
pub const ACT_FLAG_PHASE_SHIFT: u32 = 3;
/// The phase's bits of [`ActHeader::flags`] (see [`ACT_FLAG_PHASE_SHIFT`]).
pub const ACT_FLAG_PHASE_MASK: u32 = 0b11 << ACT_FLAG_PHASE_SHIFT;
/// Every defined [`ActHeader::flags`] bit.
pub const KNOWN_ACT_FLAGS: u32 =
    ACT_FLAG_TRAINED | ACT_FLAG_WARMING_UP | ACT_FLAG_RESUMED | ACT_FLAG_PHASE_MASK;

/// The [`ActHeader::flags`] of a decision.
pub fn act_flags(d: &Decision) -> u32 {
    let mut f = d.phase.code() << ACT_FLAG_PHASE_SHIFT;
    if d.trained {
        f |= ACT_FLAG_TRAINED;
    }
    if d.warming_up {
        f |= ACT_FLAG_WARMING_UP;
    }
    f
}

/// The phase a DECISION's or DONE's [`ActHeader::flags`] carry.
pub fn act_phase(flags: u32) -> Phase {
    // Two bits hold exactly the four codes.
    Phase::from_code((flags & ACT_FLAG_PHASE_MASK) >> ACT_FLAG_PHASE_SHIFT).unwrap_or_default()
}

/// [`ActHeader::mode`] / [`TelemetryRecord::mode`]: the L-layer acted (Fast Mode).
pub const MODE_FAST: u32 = 0;
/// [`ActHeader::mode`] / [`TelemetryRecord::mode`]: the planner acted (Slow Mode).
pub const MODE_SLOW: u32 = 1;

/// Encodes a mode as it travels.
pub fn mode_to_u32(m: Mode) -> u32 {
    match m {
        Mode::Fast => MODE_FAST,
        Mode::Slow => MODE_SLOW,
    }
}

/// Decodes a travelling mode (anything but [`MODE_SLOW`] is Fast).
pub fn mode_from_u32(v: u32) -> Mode {
    if v == MODE_SLOW {
        Mode::Slow
    } else {
        Mode::Fast
    }
}

/// [`ActHeader::trigger`] / [`TelemetryRecord::trigger`]: no signal was measured (warm-up).
pub const TRIGGER_NONE: u32 = 0;
/// [`ActHeader::trigger`] / [`TelemetryRecord::trigger`]: the disagreement D set the gate input.
pub const TRIGGER_DISAGREEMENT: u32 = 1;
/// [`ActHeader::trigger`] / [`TelemetryRecord::trigger`]: the surprise S set the gate input.
pub const TRIGGER_SURPRISE: u32 = 2;
/// [`ActHeader::trigger`] / [`TelemetryRecord::trigger`]: the L-layer's entropy (entropy
/// gating; a session spec cannot ask for it, but the code is reserved with rsca-core's).
pub const TRIGGER_ENTROPY: u32 = 3;
/// [`ActHeader::trigger`] / [`TelemetryRecord::trigger`]: the CUSUM on the one-step surprise
/// set the gate input (`signal = "cusum"`).
pub const TRIGGER_CUSUM: u32 = 4;

/// Encodes a trigger as it travels (rsca-core's [`Trigger::code`], widened).
pub fn trigger_to_u32(t: Trigger) -> u32 {
    u32::from(t.code())
}

/// Decodes a travelling trigger; a code this build does not know is [`Trigger::None`].
pub fn trigger_from_u32(v: u32) -> Trigger {
    u8::try_from(v).map_or(Trigger::None, Trigger::from_code)
}

/// [`ActHeader::status`]: what a reply is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Status {
    /// 1: answers the hello (seq 0): the session exists.
    Accepted = 1,
    /// 2: answers a RESET or STEP: the payload is the action to apply.
    Decision = 2,
    /// 3: answers a terminated/truncated STEP: the transition was recorded, no action.
    Done = 3,
    /// 4: answers the hello (seq 0): no session; `error_code` and `message` say why.
    Rejected = 4,
    /// 5: answers a RESET/STEP/CLOSE that was refused; the session goes on.
    Error = 5,
    /// 6: answers a CLOSE: the session is over.
    Closed = 6,
    /// 7: unsolicited, any seq: the daemon is shutting down; the session is over.
    Shutdown = 7,
}

impl Status {
    /// The status with this number, if any.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Status::Accepted,
            2 => Status::Decision,
            3 => Status::Done,
            4 => Status::Rejected,
            5 => Status::Error,
            6 => Status::Closed,
            7 => Status::Shutdown,
            _ => return None,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Headers
// ---------------------------------------------------------------------------------------------

/// User header of a hello sample (payload: the encoded spec, `[u8]`). 32 bytes, align 8.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("rsca_hello_header_v1")]
#[repr(C)]
pub struct HelloHeader {
    /// [`HELLO_MAGIC`].
    pub magic: u64,
    /// [`SessionId::hi`] of the new session.
    pub session_hi: u64,
    /// [`SessionId::lo`] of the new session.
    pub session_lo: u64,
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// Zero.
    pub reserved: u32,
}

impl HelloHeader {
    /// The header a conforming client sends for `id`.
    pub fn new(id: SessionId) -> Self {
        HelloHeader {
            magic: HELLO_MAGIC,
            session_hi: id.hi,
            session_lo: id.lo,
            protocol_version: PROTOCOL_VERSION,
            reserved: 0,
        }
    }

    /// The session id it carries.
    pub fn session_id(&self) -> SessionId {
        SessionId {
            hi: self.session_hi,
            lo: self.session_lo,
        }
    }
}

/// User header of an `obs` sample (payload: `obs_len` observation floats followed by
/// `action_len` client-action floats). 32 bytes, align 8.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rsca_obs_header_v1")]
#[repr(C)]
pub struct ObsHeader {
    /// Client-chosen sequence number, echoed by the reply; 1 for the first message, then +1.
    pub seq: u64,
    /// [`KIND_RESET`], [`KIND_STEP`] or [`KIND_CLOSE`].
    pub kind: u32,
    /// Bits of [`FLAG_TERMINATED`], [`FLAG_TRUNCATED`], [`FLAG_HAS_CLIENT_ACTION`],
    /// [`FLAG_HAS_DIFFICULTY`].
    pub flags: u32,
    /// STEP: reward of the previous action. Ignored otherwise.
    pub reward: f32,
    /// The difficulty tag of the transition, if [`FLAG_HAS_DIFFICULTY`].
    pub difficulty: f32,
    /// Number of observation floats at the start of the payload.
    pub obs_len: u32,
    /// Number of client-action floats after the observation (0 without
    /// [`FLAG_HAS_CLIENT_ACTION`]).
    pub action_len: u32,
}

/// User header of an `act` sample (payload: the action, `[f32]`). 176 bytes, align 8.
///
/// Its iceoryx2 type name and size, and the offsets of `seq`, `status`, `error_code` and
/// `message`, are the same in every protocol version: the `act` service is created by the
/// client, and a daemon must be able to open it to answer a hello of *another* version with a
/// readable REJECTED (WRONG_PROTOCOL_VERSION). The fields in between are guarded by the
/// hello's protocol version: no DECISION is ever exchanged across versions.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("rsca_act_header_v1")]
#[repr(C)]
pub struct ActHeader {
    /// The seq of the message this answers (0 for the hello's answer).
    pub seq: u64,
    /// A [`Status`] number.
    pub status: u32,
    /// An [`ErrorCode`] number, 0 when none.
    pub error_code: u32,
    /// [`MODE_FAST`] or [`MODE_SLOW`] (DECISION only).
    pub mode: u32,
    /// CEM iterations run (0 in Fast Mode).
    pub plan_iterations: u32,
    /// 1 if the step overran the session's deadline, else 0.
    pub deadline_missed: u32,
    /// Bits of [`ACT_FLAG_TRAINED`], [`ACT_FLAG_WARMING_UP`] and the phase
    /// ([`ACT_FLAG_PHASE_SHIFT`]) (DECISION/DONE); [`ACT_FLAG_RESUMED`] (ACCEPTED); 0 otherwise.
    pub flags: u32,
    /// α_t after this step.
    pub alpha: f64,
    /// σ(k(x − τ)) of this step.
    pub alpha_raw: f64,
    /// U(s_t).
    pub uncertainty: f64,
    /// L-layer time, µs.
    pub policy_us: f32,
    /// U(s) time, µs.
    pub uncertainty_us: f32,
    /// CEM time, µs.
    pub plan_us: f32,
    /// Online-update time, µs.
    pub train_us: f32,
    /// Whole step inside the daemon, µs.
    pub total_us: f32,
    /// Which signal set the gate input: [`TRIGGER_NONE`], [`TRIGGER_DISAGREEMENT`],
    /// [`TRIGGER_SURPRISE`], [`TRIGGER_ENTROPY`] or [`TRIGGER_CUSUM`] (DECISION/DONE; 0
    /// otherwise).
    pub trigger: u32,
    /// REJECTED/ERROR: UTF-8 explanation, NUL-padded (may be empty).
    pub message: [u8; MESSAGE_LEN],
    /// S_t, the surprise of the transition that led to this step (rsca-core's
    /// `uncertainty` module); 0 before the first fit.
    pub surprise: f64,
    /// x_t, the gate's input: the session's signal after calibration.
    pub signal: f64,
}

impl Default for ActHeader {
    fn default() -> Self {
        ActHeader {
            seq: 0,
            status: 0,
            error_code: 0,
            mode: MODE_FAST,
            plan_iterations: 0,
            deadline_missed: 0,
            flags: 0,
            alpha: 0.0,
            alpha_raw: 0.0,
            uncertainty: 0.0,
            policy_us: 0.0,
            uncertainty_us: 0.0,
            plan_us: 0.0,
            train_us: 0.0,
            total_us: 0.0,
            trigger: TRIGGER_NONE,
            message: [0; MESSAGE_LEN],
            surprise: 0.0,
            signal: 0.0,
        }
    }
}

impl ActHeader {
    /// A reply header with only `seq`, `status` and `error_code` set.
    pub fn status(seq: u64, status: Status, code: Option<ErrorCode>) -> Self {
        ActHeader {
            seq,
            status: status as u32,
            error_code: code.map_or(0, ErrorCode::as_u32),
            ..ActHeader::default()
        }
    }

    /// Writes `msg` into [`ActHeader::message`], cut at a character boundary to fit.
    pub fn set_message(&mut self, msg: &str) {
        self.message = encode_message(msg);
    }

    /// The message as text (up to the first NUL; invalid UTF-8 is replaced).
    pub fn message_text(&self) -> String {
        decode_message(&self.message)
    }
}

/// Encodes a message into the fixed NUL-padded field, cut at a UTF-8 boundary.
pub fn encode_message(msg: &str) -> [u8; MESSAGE_LEN] {
    let mut out = [0u8; MESSAGE_LEN];
    let mut end = msg.len().min(MESSAGE_LEN);
    while !msg.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&msg.as_bytes()[..end]);
    out
}

/// Decodes the fixed NUL-padded message field.
pub fn decode_message(bytes: &[u8; MESSAGE_LEN]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(MESSAGE_LEN);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// One step of one session as the daemon reports it on `telemetry`. 88 bytes, align 8.
///
/// Version 2 (protocol 3) appended `surprise`, `signal`, `trigger` and `flags`; version 3
/// (protocol 7) `plan_iterations` and `reserved`. The type name carries the version, so a
/// monitor built for another version cannot open the service and misread records.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rsca_telemetry_v3")]
#[repr(C)]
pub struct TelemetryRecord {
    /// [`SessionId::hi`].
    pub session_hi: u64,
    /// [`SessionId::lo`].
    pub session_lo: u64,
    /// The session's step counter (transitions observed).
    pub step: u64,
    /// α_t.
    pub alpha: f64,
    /// U(s_t).
    pub uncertainty: f64,
    /// [`MODE_FAST`] or [`MODE_SLOW`].
    pub mode: u32,
    /// Time from receiving the observation to sending the reply, µs.
    pub latency_us: f32,
    /// The client's difficulty tag, NaN when the client gave none.
    pub difficulty: f32,
    /// 1 if the step overran the session's deadline, else 0.
    pub deadline_missed: u32,
    /// S_t, the surprise of the transition that led here.
    pub surprise: f64,
    /// x_t, the gate's input (the session's signal after calibration).
    pub signal: f64,
    /// Which signal set x_t ([`TRIGGER_NONE`] … [`TRIGGER_CUSUM`]).
    pub trigger: u32,
    /// The reply's [`ActHeader::flags`]: [`ACT_FLAG_TRAINED`], [`ACT_FLAG_WARMING_UP`], the
    /// phase ([`act_phase`]).
    pub flags: u32,
    /// CEM iterations this decision's plan ran ([`ActHeader::plan_iterations`]; 0 when CEM
    /// did not run). With `deadline_missed`, the time budget cut the plan below the spec's
    /// `iterations`.
    pub plan_iterations: u32,
    /// Zero.
    pub reserved: u32,
}

impl TelemetryRecord {
    /// The session id it carries.
    pub fn session_id(&self) -> SessionId {
        SessionId {
            hi: self.session_hi,
            lo: self.session_lo,
        }
    }
}

/// A session's running totals as the daemon reports them on `counters`: published every
/// counters period (1 s by default) while the session lives and once more, with `closed = 1`,
/// when it ends. 160 bytes, align 8, no padding.
///
/// Version 2 (protocol 3) appended the Slow-Mode decisions per trigger; version 3 (protocol 5)
/// the checkpoint-write health; version 4 (protocol 6) the phase, at version 3's `reserved`;
/// version 5 (protocol 7) the planner's work against its budget (`plans` … `prior`, from
/// offset 112); version 6 (protocol 9) `calibration_drifts`. The type name carries the
/// version.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rsca_counters_v6")]
#[repr(C)]
pub struct SessionCounters {
    /// [`SessionId::hi`].
    pub session_hi: u64,
    /// [`SessionId::lo`].
    pub session_lo: u64,
    /// Requests answered with a decision.
    pub decisions: u64,
    /// Slow-Mode decisions (the planner acted).
    pub slow: u64,
    /// Decisions whose plan the deadline cut short.
    pub deadline_misses: u64,
    /// Requests answered with an error.
    pub errors: u64,
    /// Trained weights swapped into the session (warm-up fit and online updates).
    pub weight_swaps: u64,
    /// Episodes started (RESETs answered).
    pub episodes: u64,
    /// Median latency (observation received → reply sent) since the session began, µs.
    pub latency_p50_us: f32,
    /// 99th percentile of the same, µs.
    pub latency_p99_us: f32,
    /// Largest latency so far, µs.
    pub latency_max_us: f32,
    /// Seconds since the session was accepted.
    pub age_s: f32,
    /// 1 on the session's last record (it was closed, its client died or the daemon stops).
    pub closed: u32,
    /// Checkpoint writes of this (named) session that failed: a full disk, a read-only
    /// directory, a file-size limit. Each is logged with the OS error.
    pub checkpoint_failures: u32,
    /// Slow-Mode decisions whose gate input the disagreement D set.
    pub slow_disagreement: u64,
    /// Slow-Mode decisions whose gate input the surprise S set (or its CUSUM, `signal =
    /// "cusum"`).
    pub slow_surprise: u64,
    /// 1 while the session's last checkpoint write failed (the newest file on disk is older
    /// than the session); a write that succeeds clears it.
    pub checkpoint_failing: u32,
    /// The session's phase at its last decision (rsca-core's `Phase::code`: 0 gating,
    /// 1 warmup, 2 distilling, 3 calibrating).
    pub phase: u32,
    /// Decisions for which CEM ran (Slow Mode, and a distillation's labelling plans, which
    /// may be applied in Fast Mode); at least one iteration each.
    pub plans: u64,
    /// CEM iterations over all of `plans`.
    pub plan_iterations: u64,
    /// Plans the time budget cut short: fewer iterations than the spec's `iterations` I.
    pub plans_cut: u64,
    /// The spec's I (`CemConfig::iterations`): a plan runs this many without a time budget.
    pub iterations: u32,
    /// The most iterations one plan may run, its budget in iterations: with a time budget,
    /// `CemConfig::iteration_cap` (the anytime `max_iterations`, at least I); without one, I.
    pub iteration_cap: u32,
    /// The session's time budget per decision (its `deadline_us`, or the daemon's default),
    /// µs; 0 = none.
    pub budget_us: u32,
    /// Whether the planner rolls the L-layer through the model: [`PRIOR_YES`] (the policy
    /// prior rows and the tail), [`PRIOR_NO`] (it cannot: a `client` L-layer, or one still
    /// being distilled) or [`PRIOR_OFF`] (the spec's planner asks for neither).
    pub prior: u32,
    /// Calibration windows of this session in which the world moved (rsca-core's
    /// `window_drift`): their reference was measured on the nominal side of the change point,
    /// and the daemon's log names it.
    pub calibration_drifts: u64,
}

/// [`SessionCounters::prior`]: the planner plans without a policy prior and tail although its
/// configuration asks for them, because the L-layer cannot act on the model's states (a
/// `client` L-layer acts in the client's process; a `distill` session's L-layer is being
/// learned from these very plans).
pub const PRIOR_NO: u32 = 0;
/// [`SessionCounters::prior`]: the planner's policy-prior rows and tail roll the L-layer
/// (linear, ONNX, distilled) through the model.
pub const PRIOR_YES: u32 = 1;
/// [`SessionCounters::prior`]: the spec's planner has `policy_prior = 0` and `tail = 0`
/// (Alg. 2): there is no prior to give, whatever the L-layer.
pub const PRIOR_OFF: u32 = 2;

impl SessionCounters {
    /// The session id it carries.
    pub fn session_id(&self) -> SessionId {
        SessionId {
            hi: self.session_hi,
            lo: self.session_lo,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Validation
// ---------------------------------------------------------------------------------------------

/// What an observation message asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObsKind {
    /// Start an episode at `obs`.
    Reset,
    /// One control step.
    Step,
    /// End the session.
    Close,
}

/// A validated observation message, borrowing its floats from the sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObsMessage<'a> {
    /// The client's sequence number.
    pub seq: u64,
    /// RESET, STEP or CLOSE.
    pub kind: ObsKind,
    /// s_t (`obs_dim` finite floats; empty for CLOSE).
    pub obs: &'a [f32],
    /// STEP: reward of the previous action (finite). 0 otherwise.
    pub reward: f32,
    /// STEP: s_t is terminal.
    pub terminated: bool,
    /// STEP: the episode was cut by a time limit.
    pub truncated: bool,
    /// The difficulty tag, if the client sent one (finite).
    pub difficulty: Option<f32>,
    /// The client's own L-layer action (valid for the spec's action space), if sent.
    pub client_action: Option<&'a [f32]>,
}

impl ObsMessage<'_> {
    /// A STEP that ends the episode (terminated or truncated).
    pub fn is_done(&self) -> bool {
        self.kind == ObsKind::Step && (self.terminated || self.truncated)
    }
}

/// Validates an observation message against its session's spec: kind, flags, lengths,
/// finiteness, and the client action. Stateless (episode state is the endpoint's business);
/// never panics, whatever the header and payload hold.
pub fn validate_obs_message<'a>(
    header: &ObsHeader,
    payload: &'a [f32],
    spec: &SessionSpec,
) -> Result<ObsMessage<'a>, ErrorCode> {
    let kind = match header.kind {
        KIND_RESET => ObsKind::Reset,
        KIND_STEP => ObsKind::Step,
        KIND_CLOSE => ObsKind::Close,
        _ => return Err(ErrorCode::BadMessage),
    };
    if header.flags & !KNOWN_OBS_FLAGS != 0 {
        return Err(ErrorCode::BadMessage);
    }
    let obs_len = header.obs_len as usize;
    let action_len = header.action_len as usize;
    if obs_len.checked_add(action_len) != Some(payload.len()) {
        return Err(ErrorCode::BadMessage);
    }
    let has_action = header.flags & FLAG_HAS_CLIENT_ACTION != 0;
    if !has_action && action_len != 0 {
        return Err(ErrorCode::BadMessage);
    }
    let terminated = header.flags & FLAG_TERMINATED != 0;
    let truncated = header.flags & FLAG_TRUNCATED != 0;
    if kind == ObsKind::Close {
        if !payload.is_empty() || header.flags != 0 {
            return Err(ErrorCode::BadMessage);
        }
        return Ok(ObsMessage {
            seq: header.seq,
            kind,
            obs: &[],
            reward: 0.0,
            terminated: false,
            truncated: false,
            difficulty: None,
            client_action: None,
        });
    }
    if kind == ObsKind::Reset && (terminated || truncated) {
        return Err(ErrorCode::BadMessage);
    }
    if obs_len != spec.obs_dim as usize {
        return Err(ErrorCode::ObsLengthMismatch);
    }
    let (obs, action) = payload.split_at(obs_len);
    if !obs.iter().all(|x| x.is_finite()) {
        return Err(ErrorCode::NonFinite);
    }
    let reward = if kind == ObsKind::Step {
        if !header.reward.is_finite() {
            return Err(ErrorCode::NonFinite);
        }
        header.reward
    } else {
        0.0
    };
    let difficulty = if header.flags & FLAG_HAS_DIFFICULTY != 0 {
        if !header.difficulty.is_finite() {
            return Err(ErrorCode::NonFinite);
        }
        Some(header.difficulty)
    } else {
        None
    };
    let client_action = if has_action {
        if action.len() != spec.action.dim() {
            return Err(ErrorCode::ClientActionInvalid);
        }
        if !action.iter().all(|x| x.is_finite()) {
            return Err(ErrorCode::NonFinite);
        }
        if spec.action.check(action).is_err() {
            return Err(ErrorCode::ClientActionInvalid);
        }
        Some(action)
    } else {
        let done = terminated || truncated;
        // A distilling session's warm-up takes the client's action when it comes, and acts at
        // random without one.
        if matches!(spec.l_layer, LLayerSpec::Client) && !done {
            return Err(ErrorCode::ClientActionInvalid);
        }
        None
    };
    Ok(ObsMessage {
        seq: header.seq,
        kind,
        obs,
        reward,
        terminated,
        truncated,
        difficulty,
        client_action,
    })
}

/// Fills a DECISION/DONE reply header from an agent decision (`seq` and the rest are the
/// caller's).
pub fn decision_header(seq: u64, d: &Decision, deadline_missed: bool) -> ActHeader {
    let status = if d.done {
        Status::Done
    } else {
        Status::Decision
    };
    ActHeader {
        seq,
        status: status as u32,
        error_code: if deadline_missed {
            ErrorCode::DeadlineMissed.as_u32()
        } else {
            0
        },
        mode: mode_to_u32(d.mode),
        plan_iterations: d.plan_iterations,
        deadline_missed: u32::from(deadline_missed),
        flags: act_flags(d),
        alpha: d.alpha,
        alpha_raw: d.alpha_raw,
        uncertainty: d.uncertainty,
        policy_us: d.timings.policy_us,
        uncertainty_us: d.timings.uncertainty_us,
        plan_us: d.timings.plan_us,
        train_us: d.timings.train_us,
        total_us: d.timings.total_us,
        trigger: trigger_to_u32(d.trigger),
        message: [0; MESSAGE_LEN],
        surprise: d.surprise,
        signal: d.signal,
    }
}

/// Largest action a reply carries (rsca-core's [`MAX_ACTION_DIM`]).
pub const MAX_REPLY_ACTION: usize = MAX_ACTION_DIM;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_as_documented() {
        use core::mem::{align_of, offset_of, size_of};
        assert_eq!(size_of::<HelloHeader>(), 32);
        assert_eq!(align_of::<HelloHeader>(), 8);
        assert_eq!(size_of::<ObsHeader>(), 32);
        assert_eq!(offset_of!(ObsHeader, reward), 16);
        assert_eq!(offset_of!(ObsHeader, action_len), 28);
        assert_eq!(size_of::<ActHeader>(), 176);
        assert_eq!(offset_of!(ActHeader, alpha), 32);
        assert_eq!(offset_of!(ActHeader, policy_us), 56);
        assert_eq!(offset_of!(ActHeader, total_us), 72);
        assert_eq!(offset_of!(ActHeader, trigger), 76);
        // The frozen prefix every version's client reads a REJECTED with.
        assert_eq!(offset_of!(ActHeader, error_code), 12);
        assert_eq!(offset_of!(ActHeader, message), 80);
        assert_eq!(offset_of!(ActHeader, surprise), 160);
        assert_eq!(offset_of!(ActHeader, signal), 168);
        assert_eq!(size_of::<TelemetryRecord>(), 88);
        assert_eq!(align_of::<TelemetryRecord>(), 8);
        assert_eq!(offset_of!(TelemetryRecord, mode), 40);
        assert_eq!(offset_of!(TelemetryRecord, deadline_missed), 52);
        assert_eq!(offset_of!(TelemetryRecord, surprise), 56);
        assert_eq!(offset_of!(TelemetryRecord, signal), 64);
        assert_eq!(offset_of!(TelemetryRecord, trigger), 72);
        assert_eq!(offset_of!(TelemetryRecord, flags), 76);
        assert_eq!(offset_of!(TelemetryRecord, plan_iterations), 80);
        assert_eq!(offset_of!(TelemetryRecord, reserved), 84);
        assert_eq!(size_of::<SessionCounters>(), 160);
        assert_eq!(align_of::<SessionCounters>(), 8);
        assert_eq!(offset_of!(SessionCounters, latency_p50_us), 64);
        assert_eq!(offset_of!(SessionCounters, closed), 80);
        assert_eq!(offset_of!(SessionCounters, slow_disagreement), 88);
        assert_eq!(offset_of!(SessionCounters, slow_surprise), 96);
        assert_eq!(offset_of!(SessionCounters, checkpoint_failing), 104);
        assert_eq!(offset_of!(SessionCounters, phase), 108);
        assert_eq!(offset_of!(SessionCounters, plans), 112);
        assert_eq!(offset_of!(SessionCounters, plan_iterations), 120);
        assert_eq!(offset_of!(SessionCounters, plans_cut), 128);
        assert_eq!(offset_of!(SessionCounters, iterations), 136);
        assert_eq!(offset_of!(SessionCounters, iteration_cap), 140);
        assert_eq!(offset_of!(SessionCounters, budget_us), 144);
        assert_eq!(offset_of!(SessionCounters, prior), 148);
        assert_eq!(offset_of!(SessionCounters, calibration_drifts), 152);
        assert_eq!(HELLO_MAGIC, 0x4f4c_4548_4143_5352);
    }

    #[test]
    fn a_decision_s_flags_say_whether_the_session_warms_up() {
        use rsca_core::ActionSpace;
        use rsca_core::agent::{AgentConfig, RscaAgent};
        use rsca_core::ensemble::{Ensemble, EnsembleConfig};
        use rsca_core::policy::{LPolicy, LinearPolicy};
        let space = ActionSpace::Discrete { n: 2 };
        let agent = |warmup_steps| {
            let e = Ensemble::new(4, space.clone(), false, EnsembleConfig::default()).unwrap();
            let l = LinearPolicy::new(vec![0.0; 8], vec![0.0; 2], 4, space.clone()).unwrap();
            let cfg = AgentConfig {
                warmup_steps,
                ..AgentConfig::default()
            };
            RscaAgent::new(cfg, 4, space.clone(), e, LPolicy::Linear(l)).unwrap()
        };
        // Its warm-up fit pending: the L-layer acts, WARMING_UP is set.
        let d = agent(100).reset(&[0.0; 4], None).unwrap();
        assert!(d.warming_up && !d.trained);
        let h = decision_header(7, &d, false);
        assert_eq!(h.flags, ACT_FLAG_WARMING_UP | (1 << ACT_FLAG_PHASE_SHIFT));
        assert_eq!(act_phase(h.flags), Phase::Warmup);
        assert_eq!(h.flags & !KNOWN_ACT_FLAGS, 0);
        // An agent with nothing to warm up: a gated decision, no flag.
        let d = agent(0).reset(&[0.0; 4], None).unwrap();
        assert!(!d.warming_up);
        assert_eq!(decision_header(7, &d, false).flags, 0);
        assert_eq!(act_flags(&d), 0);
        // The two bits are distinct, and TRAINED keeps bit 0.
        assert_eq!((ACT_FLAG_TRAINED, ACT_FLAG_WARMING_UP), (1, 2));
        // The phase's two bits hold every phase and nothing else.
        for p in Phase::ALL {
            let f = p.code() << ACT_FLAG_PHASE_SHIFT;
            assert_eq!(f & !ACT_FLAG_PHASE_MASK, 0);
            assert_eq!(act_phase(f | ACT_FLAG_TRAINED | ACT_FLAG_WARMING_UP), p);
        }
        assert_eq!(
            ACT_FLAG_PHASE_MASK & (ACT_FLAG_TRAINED | ACT_FLAG_WARMING_UP | ACT_FLAG_RESUMED),
            0
        );
    }

    #[test]
    fn session_id_round_trips() {
        let id = SessionId {
            hi: 0x0123_4567_89ab_cdef,
            lo: 0xfedc_ba98_7654_3210,
        };
        let s = id.to_string();
        assert_eq!(s, "0123456789abcdeffedcba9876543210");
        assert_eq!(s.parse::<SessionId>(), Ok(id));
        assert!("xyz".parse::<SessionId>().is_err());
        assert!(
            "+123456789abcdeffedcba9876543210"
                .parse::<SessionId>()
                .is_err()
        );
        let a = SessionId::random().unwrap();
        let b = SessionId::random().unwrap();
        assert_ne!(a, b);
    }

    #[test]
    fn instance_names() {
        assert!(validate_instance("default").is_ok());
        assert!(validate_instance("a-b_C9").is_ok());
        assert!(validate_instance("").is_err());
        assert!(validate_instance("a/b").is_err());
        assert!(validate_instance(&"x".repeat(33)).is_err());
        assert!(validate_instance(&"x".repeat(32)).is_ok());
    }

    #[test]
    fn codes_are_stable() {
        for (i, c) in ErrorCode::ALL.iter().enumerate() {
            assert_eq!(c.as_u32(), i as u32 + 1);
            assert_eq!(ErrorCode::from_u32(c.as_u32()), Some(*c));
        }
        assert_eq!(ErrorCode::from_u32(0), None);
        assert_eq!(Status::from_u32(7), Some(Status::Shutdown));
        assert_eq!(Status::from_u32(0), None);
    }

    #[test]
    fn message_field_cuts_at_char_boundary() {
        let long = "é".repeat(60); // 120 bytes
        let m = encode_message(&long);
        let back = decode_message(&m);
        assert_eq!(back.len(), MESSAGE_LEN);
        assert!(back.chars().all(|c| c == 'é'));
        assert_eq!(decode_message(&encode_message("hi")), "hi");
    }
}
