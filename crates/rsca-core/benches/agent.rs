//! Criterion benchmarks of the agent's kernels at SPEC sizes (the same ones `rsca bench --json`
//! reports): a warm-started CEM plan (N=50, E=10, I=3, H=10, K=5) for CartPole and Hopper
//! dimensions, U(s) over 2 and 8 candidates, the surprise through a nominal model, and one online update (1,000 transitions, 1 epoch).

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::ActionSpace;
use rsca_core::ensemble::{Ensemble, EnsembleConfig, EnsembleScratch};
use rsca_core::planner::{CemConfig, Planner};
use rsca_core::replay::Replay;
use rsca_core::task::Task;
use rsca_core::uncertainty::SurpriseWindow;
use std::hint::black_box;

fn ensemble(obs: usize, space: &ActionSpace) -> Ensemble {
    Ensemble::new(obs, space.clone(), false, EnsembleConfig::default()).expect("valid config")
}

fn bench_plan(c: &mut Criterion) {
    for (name, obs_dim, space, task) in [
        (
            "plan_cartpole",
            4,
            ActionSpace::Discrete { n: 2 },
            Task::Cartpole,
        ),
        (
            "plan_hopper",
            11,
            ActionSpace::uniform_box(-1.0, 1.0, 3),
            Task::Hopper,
        ),
    ] {
        let ens = ensemble(obs_dim, &space);
        let mut p = Planner::new(CemConfig::default(), space.clone(), task, obs_dim).unwrap();
        let mut s = EnsembleScratch::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let obs = vec![0.01f32; obs_dim];
        let l = vec![0.0f32; space.dim()];
        let mut out = vec![0.0f32; space.dim()];
        c.bench_function(name, |b| {
            b.iter(|| p.plan(&ens, &mut s, black_box(&obs), &l, None, &mut rng, &mut out))
        });
    }
}

fn bench_uncertainty(c: &mut Criterion) {
    let cart = ActionSpace::Discrete { n: 2 };
    let ens = ensemble(4, &cart);
    let mut s = EnsembleScratch::new();
    c.bench_function("uncertainty_m2", |b| {
        b.iter(|| ens.uncertainty(black_box(&[0.01, 0.0, 0.02, 0.0]), &[0.0, 1.0], 2, &mut s))
    });
    let hop = ActionSpace::uniform_box(-1.0, 1.0, 3);
    let ens = ensemble(11, &hop);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let cands: Vec<f32> = (0..24).map(|_| rng.random_range(-1.0..1.0)).collect();
    let obs = [0.01f32; 11];
    c.bench_function("uncertainty_m8", |b| {
        b.iter(|| ens.uncertainty(black_box(&obs), &cands, 8, &mut s))
    });
}

/// The surprise's share of a step once online learning has moved the ensemble away from the
/// nominal model (`rsca bench`'s `signals_nominal_m2`): the last transition's row alone through
/// the nominal model, its residual and S's window median.
fn bench_surprise_nominal(c: &mut Criterion) {
    let cart = ActionSpace::Discrete { n: 2 };
    let nominal = ensemble(4, &cart);
    let mut s = EnsembleScratch::new();
    let mut window = SurpriseWindow::default();
    let (prev, next) = ([0.01f32, 0.0, 0.02, 0.0], [0.012f32, 0.1, 0.021, -0.1]);
    c.bench_function("surprise_nominal_cartpole", |b| {
        b.iter(|| {
            let sig = nominal.signals(
                black_box(&next),
                &[],
                0,
                Some((&prev, &[1.0], &next)),
                &mut s,
            );
            window.push(sig.surprise.unwrap_or(0.0))
        })
    });
}

fn bench_online_update(c: &mut Criterion) {
    let cart = ActionSpace::Discrete { n: 2 };
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut data = Replay::new(1000, 4, 1).unwrap();
    for _ in 0..1000 {
        let s: [f32; 4] = std::array::from_fn(|_| rng.random_range(-0.2..0.2));
        let a = rng.random_range(0..2) as f32;
        let n = [
            s[0] + 0.02 * s[1],
            s[1] + 0.2 * (a - 0.5),
            s[2] + 0.02 * s[3],
            s[3] + 0.3 * s[2],
        ];
        data.push(&s, &[a], &n, 1.0, false, 9.8).unwrap();
    }
    let mut ens = ensemble(4, &cart);
    ens.fit(&data).unwrap();
    let mut t = 0;
    let mut g = c.benchmark_group("online");
    g.sample_size(20);
    g.bench_function("online_update_1000x1_k5", |b| {
        b.iter(|| {
            t += 10;
            ens.online_update(&data, t).unwrap()
        })
    });
    g.finish();
}

criterion_group!(
    agent,
    bench_plan,
    bench_uncertainty,
    bench_surprise_nominal,
    bench_online_update
);
criterion_main!(agent);
