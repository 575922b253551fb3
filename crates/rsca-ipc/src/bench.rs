//! Latency floors and a stand-in daemon.
//!
//! - [`raw_ping_pong`]: bare iceoryx2 publish-subscribe + events between two threads with the
//!   protocol's payload sizes (17 `f32` up, 6 `f32` down): the floor that the rsca client's
//!   round trip is compared with (`ratio_to_raw`). [`raw_ping_pong_sized`] with the protocol's
//!   header sizes as well, to split the protocol's cost into its fixed headers and its logic. [`raw_pong`] and [`raw_ping`] are its two
//!   halves, to run in two processes (`examples/raw_ping_pong.rs`); [`RawPinger`] is the ping
//!   half one round trip per call.
//! - [`echo_server`]: a daemon stand-in over [`Server`] that answers every RESET/STEP with a
//!   DECISION whose action echoes the first observation floats; used by the tests, the
//!   examples and [`echo_round_trips`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::{AllocationStrategy, PortFactory, ZeroCopySend};
use rsca_core::ActionSpace;
use rsca_core::task::Task;
use thiserror::Error;

use crate::client::{Client, ClientError, ClientOptions};
use crate::protocol::{ActHeader, ObsKind, Status};
use crate::server::{Server, ServerError, ServerOptions, SessionEndpoint};
use crate::services::{
    EventService, SessionPubSub, create_node, ipc_err, service_name, session_event, session_pubsub,
};
use crate::spec::{LLayerSpec, SessionSpec};
use crate::wait::{WaitStrategy, pause};

/// Observation floats per ping (the protocol benchmark's size).
pub const BENCH_OBS: usize = 17;
/// Action floats per pong.
pub const BENCH_ACTION: usize = 6;
/// Round trips run and discarded before measuring.
pub const WARMUP: usize = 200;

/// Round-trip latency summary, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LatencyStats {
    /// Round trips measured.
    pub n: usize,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
    /// Mean.
    pub mean_us: f64,
}

impl LatencyStats {
    /// Summarises round-trip times in nanoseconds (sorts them).
    pub fn from_nanos(samples: &mut [u64]) -> Self {
        if samples.is_empty() {
            return LatencyStats::default();
        }
        samples.sort_unstable();
        let n = samples.len();
        let q = |p: f64| samples[((n as f64 - 1.0) * p).round() as usize] as f64 / 1e3;
        LatencyStats {
            n,
            p50_us: q(0.5),
            p90_us: q(0.9),
            p99_us: q(0.99),
            max_us: samples[n - 1] as f64 / 1e3,
            mean_us: samples.iter().map(|&x| x as f64).sum::<f64>() / n as f64 / 1e3,
        }
    }
}

impl core::fmt::Display for LatencyStats {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "n={} p50={:.2}us p90={:.2}us p99={:.2}us max={:.1}us mean={:.2}us",
            self.n, self.p50_us, self.p90_us, self.p99_us, self.max_us, self.mean_us
        )
    }
}

/// A benchmark that could not run.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BenchError {
    /// iceoryx2 failed.
    #[error("iceoryx2: {0}")]
    Ipc(String),
    /// The peer did not show up or stopped answering.
    #[error("bench peer: {0}")]
    Peer(String),
    /// The rsca client failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The rsca server failed.
    #[error(transparent)]
    Server(#[from] ServerError),
    /// A thread panicked.
    #[error("bench thread panicked")]
    Panicked,
}

/// User header of the raw benchmark's samples: the round trip's number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("rsca_bench_header_v1")]
#[repr(C)]
pub struct BenchHeader {
    /// Round-trip number; `u64::MAX` asks the pong side to stop.
    pub seq: u64,
}

/// A raw ping's header of [`ObsHeader`](crate::protocol::ObsHeader)'s size (32 bytes): the
/// seq, and filler the pinger writes and the ponger reads, as the daemon reads the whole header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("rsca_bench_obs_sized_v1")]
#[repr(C)]
pub struct ObsSizedHeader {
    /// Round-trip number; `u64::MAX` asks the pong side to stop.
    pub seq: u64,
    /// Filler to the protocol header's size.
    pub fill: [u64; 3],
}

/// A raw pong's header of [`ActHeader`](crate::protocol::ActHeader)'s size (176 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("rsca_bench_act_sized_v1")]
#[repr(C)]
pub struct ActSizedHeader {
    /// Round-trip number.
    pub seq: u64,
    /// Filler to the protocol header's size.
    pub fill: [u64; 21],
}

/// A raw benchmark header: the seq, written and read with the whole header.
pub trait SeqHeader:
    core::fmt::Debug + Copy + Default + ZeroCopySend + Send + Sync + 'static
{
    /// The header of round trip `seq` (filler set from it, so that it is written).
    fn at(seq: u64) -> Self;
    /// Its round-trip number, `u64::MAX` for STOP; reads the whole header.
    fn seq_of(self) -> u64;
}

impl SeqHeader for BenchHeader {
    fn at(seq: u64) -> Self {
        BenchHeader { seq }
    }
    fn seq_of(self) -> u64 {
        self.seq
    }
}

impl SeqHeader for ObsSizedHeader {
    fn at(seq: u64) -> Self {
        ObsSizedHeader {
            seq,
            fill: [seq; 3],
        }
    }
    fn seq_of(self) -> u64 {
        // The filler is folded in (it equals the seq) so the copy cannot be skipped.
        self.fill.iter().fold(self.seq, |a, &f| a | (f ^ self.seq))
    }
}

impl SeqHeader for ActSizedHeader {
    fn at(seq: u64) -> Self {
        ActSizedHeader {
            seq,
            fill: [seq; 21],
        }
    }
    fn seq_of(self) -> u64 {
        self.fill.iter().fold(self.seq, |a, &f| a | (f ^ self.seq))
    }
}

/// Header sizes of a raw ping-pong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawSizes {
    /// 8-byte headers both ways: the bare transport.
    Minimal,
    /// The protocol's header sizes (32 bytes up, 176 down), whole headers written and read:
    /// what the protocol's fixed headers cost before any of its logic runs.
    Protocol,
}

const STOP: u64 = u64::MAX;
const PEER_TIMEOUT: Duration = Duration::from_secs(10);

struct Side<O: SeqHeader = BenchHeader, I: SeqHeader = BenchHeader> {
    publisher: iceoryx2::port::publisher::Publisher<crate::Ipc, [f32], O>,
    notifier: iceoryx2::port::notifier::Notifier<crate::Ipc>,
    subscriber: iceoryx2::port::subscriber::Subscriber<crate::Ipc, [f32], I>,
    listener: iceoryx2::port::listener::Listener<crate::Ipc>,
    out_service: SessionPubSub<O>,
    in_service: SessionPubSub<I>,
    _events: (EventService, EventService),
    _node: iceoryx2::node::Node<crate::Ipc>,
}

impl<O: SeqHeader, I: SeqHeader> Side<O, I> {
    fn open(instance: &str, out: &str, inp: &str, out_len: usize) -> Result<Self, BenchError> {
        crate::protocol::validate_instance(instance).map_err(|e| BenchError::Ipc(e.to_string()))?;
        let node = create_node("rsca-bench").map_err(BenchError::Ipc)?;
        let out_name =
            service_name(&format!("rsca/{instance}/bench/{out}")).map_err(BenchError::Ipc)?;
        let in_name =
            service_name(&format!("rsca/{instance}/bench/{inp}")).map_err(BenchError::Ipc)?;
        let e = |m| move |x: String| BenchError::Ipc(format!("{m}: {x}"));
        let out_service = session_pubsub::<O>(&node, &out_name)
            .open_or_create()
            .map_err(ipc_err("out service"))
            .map_err(e("bench"))?;
        let in_service = session_pubsub::<I>(&node, &in_name)
            .open_or_create()
            .map_err(ipc_err("in service"))
            .map_err(e("bench"))?;
        let out_event = session_event(&node, &out_name)
            .open_or_create()
            .map_err(ipc_err("out event"))
            .map_err(e("bench"))?;
        let in_event = session_event(&node, &in_name)
            .open_or_create()
            .map_err(ipc_err("in event"))
            .map_err(e("bench"))?;
        let publisher = out_service
            .publisher_builder()
            .initial_max_slice_len(out_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(ipc_err("publisher"))
            .map_err(e("bench"))?;
        let notifier = out_event
            .notifier_builder()
            .create()
            .map_err(ipc_err("notifier"))
            .map_err(e("bench"))?;
        let subscriber = in_service
            .subscriber_builder()
            .buffer_size(crate::protocol::SESSION_BUFFER)
            .create()
            .map_err(ipc_err("subscriber"))
            .map_err(e("bench"))?;
        let listener = in_event
            .listener_builder()
            .create()
            .map_err(ipc_err("listener"))
            .map_err(e("bench"))?;
        Ok(Side {
            publisher,
            notifier,
            subscriber,
            listener,
            out_service,
            in_service,
            _events: (out_event, in_event),
            _node: node,
        })
    }

    /// Waits until the peer's ports exist.
    fn await_peer(&self) -> Result<(), BenchError> {
        let t = Instant::now();
        while self.out_service.dynamic_config().number_of_subscribers() == 0
            || self.in_service.dynamic_config().number_of_publishers() == 0
        {
            if t.elapsed() > PEER_TIMEOUT {
                return Err(BenchError::Peer("the other side did not start".into()));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    fn send(&self, seq: u64, len: usize, value: f32) -> Result<(), BenchError> {
        let mut s = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(ipc_err("loan"))
            .map_err(BenchError::Ipc)?;
        *s.user_header_mut() = O::at(seq);
        s.write_from_fn(|i| value + i as f32)
            .send()
            .map_err(ipc_err("send"))
            .map_err(BenchError::Ipc)?;
        self.notifier
            .notify()
            .map_err(ipc_err("notify"))
            .map_err(BenchError::Ipc)?;
        Ok(())
    }

    /// One ping of round trip `seq` and its pong (the ping side's step).
    fn round_trip(&self, seq: u64, wait: WaitStrategy) -> Result<(), BenchError> {
        self.send(seq, BENCH_OBS, 1.0)?;
        let got = self.recv(wait)?;
        if got != seq {
            return Err(BenchError::Peer(format!("pong {got} for ping {seq}")));
        }
        Ok(())
    }

    /// Receives the next sample's seq (and checks the first float).
    fn recv(&self, wait: WaitStrategy) -> Result<u64, BenchError> {
        let started = Instant::now();
        let deadline = started + PEER_TIMEOUT;
        loop {
            if let Some(s) = self
                .subscriber
                .receive()
                .map_err(ipc_err("receive"))
                .map_err(BenchError::Ipc)?
            {
                return Ok(s.user_header().seq_of());
            }
            if Instant::now() >= deadline {
                return Err(BenchError::Peer("no answer within 10 s".into()));
            }
            pause(wait, started, deadline, &self.listener, || {
                self.subscriber.has_samples().unwrap_or(true)
            })
            .map_err(BenchError::Ipc)?;
        }
    }
}

/// The pong half: answers pings with 6-float pongs until told to stop. Blocks.
pub fn raw_pong(instance: &str, wait: WaitStrategy) -> Result<u64, BenchError> {
    pong::<BenchHeader, BenchHeader>(instance, wait)
}

fn pong<O: SeqHeader, I: SeqHeader>(instance: &str, wait: WaitStrategy) -> Result<u64, BenchError> {
    let side = Side::<O, I>::open(instance, "pong", "ping", BENCH_ACTION)?;
    side.await_peer()?;
    let mut answered = 0;
    loop {
        let seq = side.recv(wait)?;
        if seq == STOP {
            return Ok(answered);
        }
        side.send(seq, BENCH_ACTION, 0.5)?;
        answered += 1;
    }
}

/// The ping half as an object, one round trip per call, for hosts that drive the loop
/// themselves (the Python benchmark measures its own call overhead on top of this floor).
/// Dropping it tells the pong side to stop.
pub struct RawPinger {
    side: Side,
    seq: u64,
}

impl core::fmt::Debug for RawPinger {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RawPinger")
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl RawPinger {
    /// Opens the ping side of `instance` and waits (≤ 10 s) for the pong side's ports.
    pub fn open(instance: &str) -> Result<RawPinger, BenchError> {
        let side = Side::open(instance, "ping", "pong", BENCH_OBS)?;
        side.await_peer()?;
        Ok(RawPinger { side, seq: 0 })
    }

    /// One round trip: a 17-float ping, then waits (≤ 10 s) for the 6-float pong.
    pub fn round_trip(&mut self, wait: WaitStrategy) -> Result<(), BenchError> {
        self.side.round_trip(self.seq, wait)?;
        self.seq += 1;
        Ok(())
    }
}

impl Drop for RawPinger {
    fn drop(&mut self) {
        let _ = self.side.send(STOP, BENCH_OBS, 0.0);
    }
}

/// The ping half: `iterations` measured round trips (after [`WARMUP`]), then tells the pong
/// side to stop.
pub fn raw_ping(
    instance: &str,
    iterations: usize,
    wait: WaitStrategy,
) -> Result<LatencyStats, BenchError> {
    ping::<BenchHeader, BenchHeader>(instance, iterations, wait)
}

/// [`raw_ping`] with any headers; sends STOP at the end, also after an error.
fn ping<O: SeqHeader, I: SeqHeader>(
    instance: &str,
    iterations: usize,
    wait: WaitStrategy,
) -> Result<LatencyStats, BenchError> {
    let side = Side::<O, I>::open(instance, "ping", "pong", BENCH_OBS)?;
    side.await_peer()?;
    let mut nanos = Vec::with_capacity(iterations);
    let run = (|| {
        for seq in 0..(WARMUP + iterations) as u64 {
            let t = Instant::now();
            side.round_trip(seq, wait)?;
            let dt = t.elapsed().as_nanos() as u64;
            if seq as usize >= WARMUP {
                nanos.push(dt);
            }
        }
        Ok(())
    })();
    let _ = side.send(STOP, BENCH_OBS, 0.0);
    run.map(|()| LatencyStats::from_nanos(&mut nanos))
}

/// [`raw_ping_pong`] with the headers of `sizes`: [`RawSizes::Protocol`] moves and copies the
/// protocol's header bytes (32 up, 176 down) and nothing else of it, so the difference to
/// [`RawSizes::Minimal`] is what the fixed headers cost and the rest up to the echo server's
/// round trip is the protocol's logic.
pub fn raw_ping_pong_sized(
    instance: &str,
    iterations: usize,
    wait: WaitStrategy,
    sizes: RawSizes,
) -> Result<LatencyStats, BenchError> {
    match sizes {
        RawSizes::Minimal => ping_pong::<BenchHeader, BenchHeader>(instance, iterations, wait),
        RawSizes::Protocol => {
            ping_pong::<ObsSizedHeader, ActSizedHeader>(instance, iterations, wait)
        }
    }
}

/// Both halves in two threads of this process: pings carry `U`, pongs `D`.
fn ping_pong<U: SeqHeader, D: SeqHeader>(
    instance: &str,
    iterations: usize,
    wait: WaitStrategy,
) -> Result<LatencyStats, BenchError> {
    let inst = instance.to_string();
    let pong = std::thread::spawn(move || pong::<D, U>(&inst, wait));
    let stats = ping::<U, D>(instance, iterations, wait);
    let pong = pong.join().map_err(|_| BenchError::Panicked)?;
    let stats = stats?;
    pong?;
    Ok(stats)
}

/// Both halves in two threads of this process; both sides wait with `wait`.
pub fn raw_ping_pong(
    instance: &str,
    iterations: usize,
    wait: WaitStrategy,
) -> Result<LatencyStats, BenchError> {
    ping_pong::<BenchHeader, BenchHeader>(instance, iterations, wait)
}

/// What [`echo_server`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EchoStats {
    /// Sessions accepted.
    pub accepted: u64,
    /// Hellos rejected.
    pub rejected: u64,
    /// DECISION/DONE replies sent.
    pub decisions: u64,
    /// ERROR replies sent.
    pub errors: u64,
    /// Sessions whose client went away without CLOSE.
    pub lost: u64,
}

/// Answers one message of an echo session.
fn echo_one(ep: &mut SessionEndpoint, stats: &mut EchoStats) -> Result<(), ServerError> {
    let dim = ep.spec().action.dim();
    let Some(msg) = ep.try_recv() else {
        return Ok(());
    };
    match msg {
        Err(code) => {
            ep.reply_error(code, code.describe())?;
            stats.errors += 1;
        }
        Ok(m) if m.kind == ObsKind::Close => {
            ep.reply_closed()?;
        }
        Ok(m) => {
            let mut action = [0.0f32; crate::protocol::MAX_REPLY_ACTION];
            let done = m.is_done();
            let seq = m.seq;
            for (i, a) in action.iter_mut().enumerate().take(dim) {
                *a = m.obs.get(i % m.obs.len().max(1)).copied().unwrap_or(0.0);
            }
            let mut h = ActHeader::status(
                seq,
                if done { Status::Done } else { Status::Decision },
                None,
            );
            h.alpha = seq as f64;
            let action = if done { &action[..0] } else { &action[..dim] };
            ep.reply_with(h, action)?;
            stats.decisions += 1;
        }
    }
    Ok(())
}

/// A daemon stand-in on `server`: accepts every valid hello and answers every RESET/STEP with
/// a DECISION whose action echoes the first observation floats (`alpha` = the seq), every
/// invalid message with its ERROR, CLOSE with CLOSED, until `stop` is set or a termination
/// signal arrives (blocking strategies); then sends SHUTDOWN to every session.
pub fn echo_server(
    server: &mut Server,
    wait: WaitStrategy,
    stop: &AtomicBool,
) -> Result<EchoStats, ServerError> {
    let mut stats = EchoStats::default();
    let mut sessions: Vec<SessionEndpoint> = Vec::new();
    let mut last_cleanup = Instant::now();
    while !stop.load(Ordering::Acquire) {
        while let Some(h) = server.poll_hello() {
            match h {
                Ok(req) => match server.accept(req.id) {
                    Ok(ep) => {
                        sessions.push(ep);
                        stats.accepted += 1;
                    }
                    Err(ServerError::ClientGone(_)) => {}
                    Err(e) => return Err(e),
                },
                Err(_) => stats.rejected += 1,
            }
        }
        for ep in &mut sessions {
            while ep.has_pending() {
                echo_one(ep, &mut stats)?;
            }
        }
        // A closed session stays until its client's ports are gone, so that a message sent
        // after CLOSE is answered with SESSION_CLOSED.
        sessions.retain(|s| !s.is_closed() || s.client_alive());
        if last_cleanup.elapsed() > Duration::from_millis(100) {
            let gone = server.cleanup_dead_clients();
            stats.lost += gone.len() as u64;
            sessions.retain(|s| !gone.contains(&s.id()));
            last_cleanup = Instant::now();
        }
        match wait {
            WaitStrategy::Spin => core::hint::spin_loop(),
            WaitStrategy::Block | WaitStrategy::Hybrid { .. } => {
                let refs: Vec<&SessionEndpoint> = sessions.iter().collect();
                let wakes = server.wait(&refs, Duration::from_millis(50))?;
                if wakes.contains(&crate::server::Wake::Terminate) {
                    break;
                }
            }
        }
    }
    server.shutdown();
    Ok(stats)
}

/// A spec of the benchmark's shape: 17 observation floats, Box(6) actions, client L-layer.
pub fn bench_spec() -> SessionSpec {
    let mut s = SessionSpec::new(
        BENCH_OBS as u32,
        ActionSpace::uniform_box(-1.0, 1.0, BENCH_ACTION),
        Task::Learned,
    );
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0; BENCH_OBS * BENCH_ACTION],
        bias: vec![0.0; BENCH_ACTION],
    };
    s
}

/// Round trips of the rsca client against [`echo_server`] in another thread of this process
/// (17 floats up, 6 down): `iterations` STEPs measured after [`WARMUP`].
pub fn echo_round_trips(
    instance: &str,
    iterations: usize,
    client_wait: WaitStrategy,
    server_wait: WaitStrategy,
) -> Result<LatencyStats, BenchError> {
    let mut server = Server::new(instance, ServerOptions::default())?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let handle = std::thread::spawn(move || echo_server(&mut server, server_wait, &stop2));
    let run = || -> Result<LatencyStats, BenchError> {
        let opts = ClientOptions {
            wait: client_wait,
            timeout: Duration::from_secs(5),
        };
        let mut client = Client::connect(instance, &bench_spec(), opts)?;
        let mut obs = [0.25f32; BENCH_OBS];
        client.reset(&obs, None)?;
        let mut nanos = Vec::with_capacity(iterations);
        for i in 0..WARMUP + iterations {
            obs[0] = i as f32;
            let t = Instant::now();
            let r = client.step(&obs, 1.0, false, false, None, None)?;
            let dt = t.elapsed().as_nanos() as u64;
            if r.action.len() != BENCH_ACTION || r.action[0] != i as f32 {
                return Err(BenchError::Peer(format!("wrong echo at step {i}")));
            }
            if i >= WARMUP {
                nanos.push(dt);
            }
        }
        client.close()?;
        Ok(LatencyStats::from_nanos(&mut nanos))
    };
    let result = run();
    stop.store(true, Ordering::Release);
    let served = handle.join().map_err(|_| BenchError::Panicked)?;
    let stats = result?;
    served?;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_pinger_round_trips_then_stops_the_pong_side() {
        crate::quiet_iceoryx2_log();
        let id = crate::SessionId::random().unwrap().to_string();
        let instance = format!("rp{}", &id[..16]);
        let inst = instance.clone();
        let pong = std::thread::spawn(move || raw_pong(&inst, WaitStrategy::Block));
        let mut pinger = RawPinger::open(&instance).unwrap();
        for _ in 0..100 {
            pinger
                .round_trip(WaitStrategy::Hybrid { spin_us: 20 })
                .unwrap();
        }
        drop(pinger);
        assert_eq!(pong.join().unwrap().unwrap(), 100);
    }
}
