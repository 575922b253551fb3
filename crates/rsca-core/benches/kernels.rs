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

/// One layer of a library forward: `y = x·W + b` (then ReLU on hidden layers), with `x` `n ×
/// n_in` row-major and `W` stored as rsca's [`rsca_core::nn::Layer`] stores it (`w[i·n_out +
/// j]`, i.e. `n_in × n_out` row-major), into a preallocated `y`.
type LayerFn = fn(&rsca_core::nn::Layer, &[f32], usize, &mut [f32]);

/// The bias in every row of `y`, which the library then accumulates `x·W` onto.
fn fill_bias(layer: &rsca_core::nn::Layer, n: usize, y: &mut [f32]) {
    for row in y[..n * layer.n_out].chunks_exact_mut(layer.n_out) {
        row.copy_from_slice(&layer.b);
    }
}

fn relu(y: &mut [f32]) {
    for v in y {
        *v = v.max(0.0);
    }
}

fn layer_matrixmultiply(layer: &rsca_core::nn::Layer, x: &[f32], n: usize, y: &mut [f32]) {
    fill_bias(layer, n, y);
    let (k, m) = (layer.n_in, layer.n_out);
    // SAFETY: x is n × k, w is k × m and y is n × m, all row-major with the strides given, and
    // the slices are at least that long (checked by the caller's shapes).
    unsafe {
        matrixmultiply::sgemm(
            n,
            k,
            m,
            1.0,
            x.as_ptr(),
            k as isize,
            1,
            layer.w.as_ptr(),
            m as isize,
            1,
            1.0,
            y.as_mut_ptr(),
            m as isize,
            1,
        );
    }
}

fn layer_gemm(layer: &rsca_core::nn::Layer, x: &[f32], n: usize, y: &mut [f32]) {
    fill_bias(layer, n, y);
    let (k, m) = (layer.n_in, layer.n_out);
    // SAFETY: as in layer_matrixmultiply; gemm's strides are (column, row): dst := 1·dst +
    // 1·lhs·rhs.
    unsafe {
        gemm::gemm(
            n,
            m,
            k,
            y.as_mut_ptr(),
            1,
            m as isize,
            true,
            x.as_ptr(),
            1,
            k as isize,
            layer.w.as_ptr(),
            1,
            m as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

fn layer_nalgebra(layer: &rsca_core::nn::Layer, x: &[f32], n: usize, y: &mut [f32]) {
    use nalgebra::{DMatrixView, DMatrixViewMut};
    fill_bias(layer, n, y);
    let (k, m) = (layer.n_in, layer.n_out);
    // nalgebra is column-major: a row-major n × k matrix is the column-major k × n transpose,
    // so yᵀ (m × n) += Wᵀ (m × k) · xᵀ (k × n).
    let wt = DMatrixView::from_slice(&layer.w, m, k);
    let xt = DMatrixView::from_slice(&x[..n * k], k, n);
    let mut yt = DMatrixViewMut::from_slice(&mut y[..n * m], m, n);
    yt.gemm(1.0, &wt, &xt, 1.0);
}

/// A whole MLP forward through `f`, ping-ponging between two preallocated buffers as
/// [`Mlp::forward`] does.
fn library_forward(
    mlp: &Mlp,
    f: LayerFn,
    x: &[f32],
    n: usize,
    bufs: &mut [Vec<f32>; 2],
    out: &mut [f32],
) {
    let layers = mlp.layers();
    let last = layers.len() - 1;
    for (l, layer) in layers.iter().enumerate() {
        let [a, b] = bufs;
        let (src, dst): (&[f32], &mut [f32]) = match (l, l % 2) {
            (0, _) => (x, if l == last { &mut *out } else { &mut a[..] }),
            (_, 1) => (&a[..], if l == last { &mut *out } else { &mut b[..] }),
            _ => (&b[..], if l == last { &mut *out } else { &mut a[..] }),
        };
        f(layer, src, n, dst);
        if l != last {
            relu(&mut dst[..n * layer.n_out]);
        }
    }
}

/// rsca's forward against nalgebra, matrixmultiply and gemm on the planner's exact shapes: one
/// ensemble member's forward of the N = 50 CEM samples (CartPole [6, 64, 64, 4] and Hopper
/// [14, 64, 64, 11]; a plan is 7,500 of them), and of one row (the per-step signals). Each
/// library gets the same preallocated buffers and does the bias and ReLU in a plain loop; the
/// outputs are checked against ours before timing.
fn nn_forward_libraries(c: &mut Criterion) {
    let libraries: [(&str, LayerFn); 3] = [
        ("nalgebra", layer_nalgebra),
        ("matrixmultiply", layer_matrixmultiply),
        ("gemm", layer_gemm),
    ];
    for (shape, sizes, n) in [
        ("n50_6x64x64x4", &[6, 64, 64, 4][..], 50),
        ("n50_hopper_14x64x64x11", &[14, 64, 64, 11][..], 50),
        ("n1_6x64x64x4", &[6, 64, 64, 4][..], 1),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mlp = Mlp::new(sizes, &mut rng).unwrap();
        let x = inputs(n * mlp.in_dim(), 2);
        let mut ours = vec![0.0; n * mlp.out_dim()];
        let mut scratch = Scratch::new();
        mlp.forward(&x, n, &mut scratch, &mut ours);
        let mut group = c.benchmark_group(format!("nn_forward_{shape}"));
        group.bench_function("rsca", |b| {
            b.iter(|| {
                mlp.forward(black_box(&x), n, &mut scratch, &mut ours);
                black_box(&ours);
            })
        });
        for (name, f) in libraries {
            let hidden = n * sizes.iter().copied().max().unwrap_or(1);
            let mut bufs = [vec![0.0; hidden], vec![0.0; hidden]];
            let mut out = vec![0.0; n * mlp.out_dim()];
            library_forward(&mlp, f, &x, n, &mut bufs, &mut out);
            let err = out
                .iter()
                .zip(&ours)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(err < 1e-4, "{name} disagrees with rsca's forward by {err}");
            group.bench_function(name, |b| {
                b.iter(|| {
                    library_forward(&mlp, f, black_box(&x), n, &mut bufs, &mut out);
                    black_box(&out);
                })
            });
        }
        group.finish();
    }
}

criterion_group!(nn_benches, nn_forward, nn_train);
criterion_group!(nn_kernel_benches, nn_forward_kernels);
criterion_group!(nn_library_benches, nn_forward_libraries);
criterion_main!(nn_benches, nn_kernel_benches, nn_library_benches);
