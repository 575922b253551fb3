//! `rsca bench`: the hot kernels timed in this process on one thread, reported as median and
//! p99 (hdrhistogram) over `n` runs. Sizes are SPEC's: CEM N=50, E=10, I=3, H=10, K=5.
//! `plan` uses an ensemble fitted on CartPole data; `plan_hopper` an initialised one of Hopper's
//! dimensions (obs 11, Box(3)); `uncertainty_m8` uses Hopper's dimensions with 8 candidates.
//! `signals_m2` / `signals_m8` are the same forward passes with the surprise of the last
//! transition measured in them (one more row, the residual and its normalisation): what the
//! gate's input costs per step; `signals_nominal_m2` / `_m8` the same once online learning
//! has moved the ensemble away from the nominal model that S is measured against (the row
//! runs through that second ensemble, then S's window median); `surprise_extra_us` gives each
//! one's median minus the disagreement alone's. `cusum` is one step of the sequential test on
//! the one-step surprise (`signal = "cusum"`: its score and G's update); `cusum_reference` what
//! the end of a 5,000-decision calibration window adds for it (the test's reference, and the
//! window's drift test between its halves, which measures two more). `onnx_policy` is one evaluation of a
//! CartPole-sized ONNX L-layer (4 → 64 → 64 → 2, ReLU, argmax) through tract, as a session
//! with `l_layer = { onnx = … }` runs it every step; the file is rsca-onnx's hand-encoded
//! fixture, written to a temp dir and loaded as the daemon loads one. `floor` is each plan's
//! multiply-adds at this core's measured FMA peak ([`crate::peak`]) and the fraction of that
//! peak the median reaches.

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use hdrhistogram::Histogram;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::ActionSpace;
use rsca_core::detector::{Cusum, CusumConfig, CusumReference};
use rsca_core::ensemble::{Ensemble, EnsembleConfig, EnsembleScratch};
use rsca_core::planner::{CemConfig, Planner, RowPolicy};
use rsca_core::policy::{LPolicy, LinearPolicy, PolicyScratch};
use rsca_core::replay::Replay;
use rsca_core::task::Task;
use rsca_core::uncertainty::SurpriseWindow;
use serde::Serialize;

#[derive(clap::Subcommand)]
pub enum BenchCommand {
    /// Round trip through the daemon (spin, block, hybrid) beside the raw iceoryx2 floor.
    Ipc(crate::bench_ipc::IpcArgs),
    /// Largest number of 100 Hz CartPole clients with zero rsca-attributable deadline misses.
    Capacity(crate::bench_ipc::CapacityArgs),
    /// Many minutes of paced clients with session churn: misses, latency over time, RSS.
    Soak(crate::soak::SoakArgs),
    /// Paced clients' round trips without and with a rogue client that floods hellos.
    Rogue(crate::rogue::RogueArgs),
    /// A chaos soak: an `rsca serve` child and N client processes under continuous faults
    /// (clients killed, stopped, restarted; the daemon killed); lost checkpoints and hangs.
    Chaos(crate::chaos::ChaosArgs),
    /// One client process of `bench chaos` (internal).
    #[command(hide = true)]
    ChaosClient(crate::chaos::ChaosClientArgs),
}

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    #[command(subcommand)]
    which: Option<BenchCommand>,
    /// Print one JSON object on stdout (otherwise a table).
    #[arg(long)]
    json: bool,
    /// Measured runs per kernel (pre-training: see --pretrain-runs).
    #[arg(long, default_value_t = 2000)]
    n: usize,
    /// Measured pre-training runs (each fits 50,000 transitions to early stopping).
    #[arg(long, default_value_t = 1)]
    pretrain_runs: usize,
    /// Skip the pre-training measurement (it takes tens of seconds).
    #[arg(long)]
    skip_pretrain: bool,
}

#[derive(Serialize)]
struct Entry {
    median_us: f64,
    p99_us: f64,
    n: u64,
}

fn measure(n: usize, warmup: usize, mut f: impl FnMut()) -> Result<Entry> {
    for _ in 0..warmup {
        f();
    }
    let mut h = Histogram::<u64>::new_with_bounds(1, 600_000_000_000, 3).context("histogram")?;
    for _ in 0..n {
        let t = Instant::now();
        f();
        let ns = t.elapsed().as_nanos().max(1) as u64;
        h.record(ns.min(600_000_000_000)).context("recording")?;
    }
    Ok(Entry {
        median_us: h.value_at_quantile(0.5) as f64 / 1e3,
        p99_us: h.value_at_quantile(0.99) as f64 / 1e3,
        n: h.len(),
    })
}

fn ensemble(obs: usize, space: &ActionSpace, seed: u64) -> Result<Ensemble> {
    let cfg = EnsembleConfig {
        seed,
        ..EnsembleConfig::default()
    };
    Ok(Ensemble::new(obs, space.clone(), false, cfg)?)
}

/// One plan's time: `cem` over the ensemble; with `prior`, π_L (a linear L-layer, as a
/// `linear` session's) acts in the policy-prior and tail rows.
fn plan_entry(
    n: usize,
    obs_dim: usize,
    space: ActionSpace,
    task: Task,
    fitted: Option<&Replay>,
    cem: CemConfig,
    prior: bool,
) -> Result<Entry> {
    let mut ens = ensemble(obs_dim, &space, 0)?;
    if let Some(d) = fitted {
        ens.fit(d)?;
    }
    let policy = LPolicy::Linear(LinearPolicy::new(
        vec![0.1; space.encoded_dim() * obs_dim],
        vec![0.0; space.encoded_dim()],
        obs_dim,
        space.clone(),
    )?);
    let mut pol_scratch = PolicyScratch::new();
    let mut planner = Planner::new(cem, space.clone(), task, obs_dim)?;
    let mut scratch = EnsembleScratch::new();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut obs: Vec<f32> = (0..obs_dim)
        .map(|_| rng.random_range(-0.05..0.05))
        .collect();
    if matches!(task, Task::Hopper | Task::HopperPaper) {
        // A healthy height: from z ≈ 0 every rollout would end at its first step and the
        // plan would skip the rest (rollouts that have ended are not advanced).
        obs[0] = 1.25;
    }
    let l = vec![0.0f32; space.dim()];
    let mut out = vec![0.0f32; space.dim()];
    measure(n, 50, || {
        // Warm-started, as consecutive Slow-Mode steps are.
        let mut rows = |st: &[f32], k: usize, o: &mut [f32]| {
            policy.act_rows(&space, st, k, &mut pol_scratch, o)
        };
        let prior: Option<&mut dyn RowPolicy> = if prior { Some(&mut rows) } else { None };
        planner.plan(&ens, &mut scratch, &obs, &l, prior, &mut rng, &mut out);
    })
}

fn uncertainty_entry(n: usize, obs_dim: usize, space: ActionSpace, m: usize) -> Result<Entry> {
    let ens = ensemble(obs_dim, &space, 2)?;
    let mut scratch = EnsembleScratch::new();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let obs: Vec<f32> = (0..obs_dim)
        .map(|_| rng.random_range(-0.05..0.05))
        .collect();
    let cands: Vec<f32> = match &space {
        ActionSpace::Discrete { n } => (0..*n).map(|i| i as f32).collect(),
        ActionSpace::Box { .. } => (0..m * space.dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
    };
    let mut sink = 0.0;
    let e = measure(n * 10, 200, || {
        sink += ens.uncertainty(&obs, &cands, m, &mut scratch);
    })?;
    std::hint::black_box(sink);
    Ok(e)
}

/// The inputs of a signals measurement: s_t, s_{t−1}, the candidates and a_{t−1}.
fn signal_inputs(
    obs_dim: usize,
    space: &ActionSpace,
    m: usize,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut draw =
        |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-0.05..0.05)).collect() };
    let (obs, prev) = (draw(obs_dim), draw(obs_dim));
    let (cands, action) = match space {
        ActionSpace::Discrete { n } => ((0..*n).map(|i| i as f32).collect(), vec![1.0]),
        ActionSpace::Box { .. } => (draw(m * space.dim()), draw(space.dim())),
    };
    (obs, prev, cands, action)
}

fn signals_entry(n: usize, obs_dim: usize, space: ActionSpace, m: usize) -> Result<Entry> {
    let ens = ensemble(obs_dim, &space, 2)?;
    let mut scratch = EnsembleScratch::new();
    let (obs, prev, cands, action) = signal_inputs(obs_dim, &space, m);
    let mut sink = 0.0;
    let e = measure(n * 10, 200, || {
        let s = ens.signals(&obs, &cands, m, Some((&prev, &action, &obs)), &mut scratch);
        sink += s.disagreement + s.surprise.unwrap_or(0.0);
    })?;
    std::hint::black_box(sink);
    Ok(e)
}

/// What the surprise costs once online learning has moved the ensemble away from the nominal
/// model: D over the candidates on the learning ensemble, then the transition row alone
/// through the nominal model (a second ensemble), then S's window median.
fn signals_nominal_entry(n: usize, obs_dim: usize, space: ActionSpace, m: usize) -> Result<Entry> {
    let ens = ensemble(obs_dim, &space, 2)?;
    let nominal = ensemble(obs_dim, &space, 4)?;
    let (mut scratch, mut nominal_scratch) = (EnsembleScratch::new(), EnsembleScratch::new());
    let mut window = SurpriseWindow::default();
    let (obs, prev, cands, action) = signal_inputs(obs_dim, &space, m);
    let mut sink = 0.0;
    let e = measure(n * 10, 200, || {
        let d = ens
            .signals(&obs, &cands, m, None, &mut scratch)
            .disagreement;
        let s = nominal
            .signals(
                &obs,
                &[],
                0,
                Some((&prev, &action, &obs)),
                &mut nominal_scratch,
            )
            .surprise
            .unwrap_or(0.0);
        sink += d + window.push(s);
    })?;
    std::hint::black_box(sink);
    Ok(e)
}

/// One step of the sequential test (`signal = "cusum"`): the score of a one-step surprise and
/// G's update, against a reference measured on 5,000 log-normal nominal surprises.
fn cusum_entry(n: usize) -> Result<Entry> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let nominal: Vec<f64> = (0..5000)
        .map(|_| (rng.random_range(-1.0f64..1.0)).exp())
        .collect();
    let r = CusumReference::measure(&nominal, &CusumConfig::default(), 0)?;
    let mut c = Cusum::default();
    let mut i = 0usize;
    let mut sink = 0.0;
    let e = measure(n * 10, 200, || {
        i = (i + 1) % nominal.len();
        sink += c.push(&r, std::hint::black_box(nominal[i]));
    })?;
    std::hint::black_box(sink);
    Ok(e)
}

/// What the end of a 5,000-decision calibration window adds for the sequential test: its
/// reference (bootstrap path and tail) and the window's drift test (`window_drift`).
fn cusum_reference_entry(n: usize) -> Result<Entry> {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    // A closed loop's wander: ln s an AR(1) with ρ = 0.99 (its autocorrelation falls under
    // the drift test's 0.2 at lag 160, as `rsca demo`'s CartPole windows do near 200), so the
    // drift test scans the blocks a real window gives it.
    let mut x = 0.0f64;
    let window: Vec<f64> = (0..5000)
        .map(|_| {
            x = 0.99 * x + 0.141 * rng.random_range(-1.7f64..1.7);
            x.exp()
        })
        .collect();
    let cfg = CusumConfig::default();
    let mut sink = 0.0;
    let e = measure((n / 100).max(10), 2, || {
        if let Ok(r) = CusumReference::measure(&window, &cfg, 0) {
            sink += r.h;
        }
        sink += rsca_core::detector::window_drift(&window).map_or(0.0, |d| d.size);
    })?;
    std::hint::black_box(sink);
    Ok(e)
}

/// One step's ONNX L-layer evaluation: the bench's file written, loaded (checked, optimised)
/// once, then π_L(s) timed.
fn onnx_policy_entry(n: usize) -> Result<Entry> {
    let dir = std::env::temp_dir().join(format!("rsca-bench-onnx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("cartpole_mlp.onnx");
    std::fs::write(&path, rsca_onnx::fixture::cartpole_mlp())
        .with_context(|| format!("writing {}", path.display()))?;
    let space = ActionSpace::Discrete { n: 2 };
    let loaded = rsca_onnx::load(
        &path,
        &path.to_string_lossy(),
        4,
        &space,
        rsca_onnx::DEFAULT_MAX_BYTES,
    );
    let _ = std::fs::remove_dir_all(&dir);
    let policy = loaded?;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-0.05..0.05)).collect();
    let mut out = [0.0f32];
    let mut sink = 0.0;
    let e = measure(n * 10, 200, || {
        policy.act(&space, &obs, &mut out);
        sink += out[0];
    })?;
    std::hint::black_box(sink);
    Ok(e)
}

/// CartPole random-policy transitions from the built-in simulator.
fn cartpole_data(n: usize, seed: u64) -> Result<Replay> {
    let mut env = rsca_envs::make("CartPole-v1")?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = Replay::new(n, 4, 1)?;
    let (mut obs, mut next) = ([0.0f32; 4], [0.0f32; 4]);
    env.reset(Some(seed), &mut obs);
    while data.len() < n {
        let a = [rng.random_range(0..2) as f32];
        let o = env.step(&a, &mut next)?;
        data.push(&obs, &a, &next, o.reward as f32, o.terminated, 9.8)?;
        if o.terminated || o.truncated {
            env.reset(None, &mut obs);
        } else {
            obs = next;
        }
    }
    Ok(data)
}

pub fn run(a: &BenchArgs) -> Result<()> {
    match &a.which {
        Some(BenchCommand::Ipc(x)) => return crate::bench_ipc::ipc(x),
        Some(BenchCommand::Capacity(x)) => return crate::bench_ipc::capacity(x),
        Some(BenchCommand::Soak(x)) => return crate::soak::soak(x),
        Some(BenchCommand::Rogue(x)) => return crate::rogue::rogue_bench(x),
        Some(BenchCommand::Chaos(x)) => return crate::chaos::chaos(x),
        Some(BenchCommand::ChaosClient(x)) => return crate::chaos::client(x),
        None => {}
    }
    let n = a.n.max(1);
    let cart = ActionSpace::Discrete { n: 2 };
    let hop = ActionSpace::uniform_box(-1.0, 1.0, 3);
    let mut out: Vec<(&str, Entry)> = vec![
        // A fitted ensemble, as in a sweep (trained weights, real normaliser).
        (
            "plan",
            plan_entry(
                n,
                4,
                cart.clone(),
                Task::CartpolePaper,
                Some(&cartpole_data(5000, 9)?),
                CemConfig::paper(),
                false,
            )?,
        ),
        (
            "plan_hopper",
            plan_entry(
                n,
                11,
                hop.clone(),
                Task::HopperPaper,
                None,
                CemConfig::paper(),
                false,
            )?,
        ),
        // The project planner (policy prior, tail, kept elites) on the same shapes.
        (
            "plan_default",
            plan_entry(
                n,
                4,
                cart.clone(),
                Task::Cartpole,
                Some(&cartpole_data(5000, 9)?),
                CemConfig::default(),
                true,
            )?,
        ),
        (
            "plan_default_hopper",
            plan_entry(
                n,
                11,
                hop.clone(),
                Task::Hopper,
                None,
                CemConfig::default(),
                true,
            )?,
        ),
        ("uncertainty_m2", uncertainty_entry(n, 4, cart.clone(), 2)?),
        ("signals_m2", signals_entry(n, 4, cart.clone(), 2)?),
        (
            "signals_nominal_m2",
            signals_nominal_entry(n, 4, cart.clone(), 2)?,
        ),
        ("uncertainty_m8", uncertainty_entry(n, 11, hop.clone(), 8)?),
        ("signals_m8", signals_entry(n, 11, hop.clone(), 8)?),
        ("signals_nominal_m8", signals_nominal_entry(n, 11, hop, 8)?),
        ("cusum", cusum_entry(n)?),
        ("cusum_reference", cusum_reference_entry(n)?),
        ("onnx_policy", onnx_policy_entry(n)?),
    ];
    let median = |k: &str, v: &[(&str, Entry)]| {
        v.iter()
            .find(|(name, _)| *name == k)
            .map_or(f64::NAN, |(_, e)| e.median_us)
    };
    let extra = [
        median("signals_m2", &out) - median("uncertainty_m2", &out),
        median("signals_m8", &out) - median("uncertainty_m8", &out),
        median("signals_nominal_m2", &out) - median("uncertainty_m2", &out),
        median("signals_nominal_m8", &out) - median("uncertainty_m8", &out),
    ];
    // Online update: one epoch on the most recent 1,000 transitions, K = 5.
    let data = cartpole_data(1000, 4)?;
    let mut ens = ensemble(4, &cart, 5)?;
    ens.fit(&data)?;
    let mut t = 0u64;
    out.push((
        "online_update",
        measure((n / 10).max(20), 5, || {
            t += 10;
            let _ = ens.online_update(&data, t);
        })?,
    ));
    if !a.skip_pretrain {
        let data = cartpole_data(50_000, 6)?;
        let mut runs = 0u64;
        out.push((
            "pretrain",
            measure(a.pretrain_runs.max(1), 0, || {
                runs += 1;
                if let Ok(mut e) = ensemble(4, &cart, 100 + runs) {
                    let _ = e.fit(&data);
                }
            })?,
        ));
    }
    // The plans' floors: their multiply-adds at this core's measured FMA peak.
    let (paper, project) = (CemConfig::paper(), CemConfig::default());
    let macs = |obs: usize, space: &ActionSpace, cem: &CemConfig| -> Result<u64> {
        Ok(crate::peak::plan_macs(&ensemble(obs, space, 0)?, cem))
    };
    let hop = ActionSpace::uniform_box(-1.0, 1.0, 3);
    let floor = crate::peak::floor(macs(4, &cart, &paper)?);
    let hopper_floor_us = floor.floor_us(macs(11, &hop, &paper)?);
    let default_floor_us = floor.floor_us(macs(4, &cart, &project)?);
    let default_hopper_floor_us = floor.floor_us(macs(11, &hop, &project)?);
    let share = |k: &str, floor_us: f64| floor_us / median(k, &out);
    let (plan_share, hopper_share) = (
        share("plan", floor.plan_floor_us),
        share("plan_hopper", hopper_floor_us),
    );
    let (default_share, default_hopper_share) = (
        share("plan_default", default_floor_us),
        share("plan_default_hopper", default_hopper_floor_us),
    );
    if a.json {
        let mut map: serde_json::Map<String, serde_json::Value> = out
            .into_iter()
            .map(|(k, v)| (k.to_string(), serde_json::to_value(v).unwrap_or_default()))
            .collect();
        map.insert(
            "surprise_extra_us".into(),
            serde_json::json!({
                "m2": extra[0],
                "m8": extra[1],
                "nominal_m2": extra[2],
                "nominal_m8": extra[3],
            }),
        );
        map.insert(
            "floor".into(),
            serde_json::json!({
                "kernel": floor.kernel,
                "peak_gmacs": floor.peak_gmacs,
                "plan": {"macs": floor.plan_macs, "floor_us": floor.plan_floor_us,
                         "fraction_of_peak": plan_share},
                "plan_hopper": {"floor_us": hopper_floor_us, "fraction_of_peak": hopper_share},
                "plan_default": {"floor_us": default_floor_us, "fraction_of_peak": default_share},
                "plan_default_hopper": {"floor_us": default_hopper_floor_us,
                                        "fraction_of_peak": default_hopper_share},
            }),
        );
        println!("{}", serde_json::Value::Object(map));
    } else {
        println!(
            "{:<16} {:>12} {:>12} {:>8}",
            "kernel", "median µs", "p99 µs", "n"
        );
        for (k, e) in out {
            println!(
                "{k:<16} {:>12.2} {:>12.2} {:>8}",
                e.median_us, e.p99_us, e.n
            );
        }
        println!(
            "surprise adds {:.2} µs (2 candidates) and {:.2} µs (8 candidates) to the median step",
            extra[0], extra[1]
        );
        println!(
            "floor: one core's FMA peak {:.1} G multiply-adds/s ({}); plan {} multiply-adds → ≥ {:.0} µs, the median reaches {:.0} % of the peak; plan_hopper ≥ {:.0} µs, {:.0} %",
            floor.peak_gmacs,
            floor.kernel,
            floor.plan_macs,
            floor.plan_floor_us,
            100.0 * plan_share,
            hopper_floor_us,
            100.0 * hopper_share
        );
        println!(
            "the project planner (plan_default): ≥ {default_floor_us:.0} µs, {:.0} % of the peak; plan_default_hopper ≥ {default_hopper_floor_us:.0} µs, {:.0} % (model rows only; the L-layer's rows come on top)",
            100.0 * default_share,
            100.0 * default_hopper_share
        );
    }
    Ok(())
}
