//! Micro-benchmarks of rsca-core's hot kernels.
//!
//! One `criterion_group!` per concept; add a group for a new concept and list it in
//! `criterion_main!` at the bottom. Run: `cargo bench -p rsca-core --bench kernels`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rsca_core::nn::{Adam, AdamConfig, Gradients, Kernel, Mlp, Scratch, Tape, mse_loss_grad};

fn inputs(len: usize, seed: u64) -> Vec<f32> {
    use rand::Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// `forward` of `n` rows through `sizes`, as the planner and the uncertainty estimate call it.
fn bench_forward(c: &mut Criterion, name: &str, sizes: &[usize], n: usize) {
    bench_forward_on(c, name, sizes, n, Kernel::detect());
}

fn bench_forward_on(c: &mut Criterion, name: &str, sizes: &[usize], n: usize, kernel: Kernel) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mlp = Mlp::new(sizes, &mut rng).unwrap();
    let x = inputs(n * mlp.in_dim(), 2);
    let mut out = vec![0.0; n * mlp.out_dim()];
    let mut scratch = Scratch::with_kernel(kernel).unwrap();
    c.bench_function(name, |b| {
        b.iter(|| {
            mlp.forward(black_box(&x), n, &mut scratch, &mut out);
            black_box(&out);
        })
    });
}

fn nn_forward(c: &mut Criterion) {
    bench_forward(c, "nn_forward_n50_6x64x64x4", &[6, 64, 64, 4], 50);
    bench_forward(c, "nn_forward_n50_5x64x64x4", &[5, 64, 64, 4], 50);
    bench_forward(c, "nn_forward_n2", &[6, 64, 64, 4], 2);
    bench_forward(
        c,
        "nn_forward_n50_hopper_14x64x64x11",
        &[14, 64, 64, 11],
        50,
    );
}

/// The planner's forward on every kernel this CPU has, to see what other machines would get.
fn nn_forward_kernels(c: &mut Criterion) {
    for kernel in Kernel::supported() {
        let name = format!("nn_forward_n50_6x64x64x4_{kernel:?}");
        bench_forward_on(c, &name, &[6, 64, 64, 4], 50, kernel);
    }
}

/// One ensemble-member training step: forward_train, MSE gradient, backward, Adam.
///
/// The network is reset to the same fresh one every 500 steps (outside the timing): millions of
/// steps on one batch would drive the gradients into subnormal numbers, which real training does
/// not see and which are two orders of magnitude slower on x86.
fn nn_train(c: &mut Criterion) {
    let n = 64;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mlp0 = Mlp::new(&[6, 64, 64, 4], &mut rng).unwrap();
    let adam0 = Adam::new(&mlp0, AdamConfig::default());
    let x = inputs(n * 6, 4);
    let y = inputs(n * 4, 5);
    let mut tape = Tape::new();
    let mut grads = Gradients::zeros_like(&mlp0);
    let mut d_out = vec![0.0; n * 4];
    c.bench_function("nn_train_batch64", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut done = 0;
            while done < iters {
                let chunk = (iters - done).min(500);
                let (mut mlp, mut adam) = (mlp0.clone(), adam0.clone());
                let start = Instant::now();
                for _ in 0..chunk {
                    grads.zero();
                    let pred = mlp.forward_train(black_box(&x), n, &mut tape);
                    let loss = mse_loss_grad(pred, &y, &mut d_out);
                    mlp.backward(&mut tape, &d_out, &mut grads, None);
                    adam.step(&mut mlp, &grads, 1e-4);
                    black_box(loss);
                }
                total += start.elapsed();
                done += chunk;
            }
            total
        })
    });
    let mlp = mlp0.clone();
    c.bench_function("nn_forward_train_backward_batch64", |b| {
        b.iter(|| {
            grads.zero();
            let pred = mlp.forward_train(black_box(&x), n, &mut tape);
            let loss = mse_loss_grad(pred, &y, &mut d_out);
            mlp.backward(&mut tape, &d_out, &mut grads, None);
            black_box(loss)
        })
    });
    let mut adam = adam0.clone();
    c.bench_function("nn_adam_step_6x64x64x4", |b| {
        b.iter_batched_ref(
            || mlp0.clone(),
            |m| adam.step(m, black_box(&grads), 1e-4),
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(nn_benches, nn_forward, nn_train);
criterion_group!(nn_kernel_benches, nn_forward_kernels);
criterion_main!(nn_benches, nn_kernel_benches);
