//! The SIMD kernels against the scalar reference, buffer reuse, determinism, construction and
//! serialisation of `rsca_core::nn`.
//!
//! The kernels promise *bitwise* identical results (every output is the same sequence of fused
//! multiply-adds on every kernel), so these tests compare with `==`, which is stronger than the
//! 1e-5 relative tolerance callers need.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::nn::{
    Adam, AdamConfig, Gradients, Kernel, Layer, Mlp, NnError, Scratch, Tape, mse_loss_grad,
};

fn values(len: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..len)
        .map(|_| {
            // Exact zeros exercise the ReLU boundary and its derivative.
            if rng.random_range(0..10) == 0 {
                0.0
            } else {
                rng.random_range(-2.0f32..2.0)
            }
        })
        .collect()
}

/// Everything one kernel computes for one network and batch.
#[derive(Debug, PartialEq)]
struct Run {
    out: Vec<f32>,
    out_train: Vec<f32>,
    grads: Gradients,
    d_input: Vec<f32>,
}

fn run(kernel: Kernel, mlp: &Mlp, x: &[f32], n: usize, d_out: &[f32]) -> Run {
    let mut scratch = Scratch::with_kernel(kernel).unwrap();
    let mut tape = Tape::with_kernel(kernel).unwrap();
    let mut out = vec![0.0; n * mlp.out_dim()];
    mlp.forward(x, n, &mut scratch, &mut out);
    let out_train = mlp.forward_train(x, n, &mut tape).to_vec();
    let mut grads = Gradients::zeros_like(mlp);
    let mut d_input = vec![0.0; n * mlp.in_dim()];
    mlp.backward(&mut tape, d_out, &mut grads, Some(&mut d_input));
    Run {
        out,
        out_train,
        grads,
        d_input,
    }
}

fn check_all_kernels(sizes: &[usize], n: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mlp = Mlp::new(sizes, &mut rng).unwrap();
    let x = values(n * mlp.in_dim(), &mut rng);
    let d_out = values(n * mlp.out_dim(), &mut rng);
    let reference = run(Kernel::Scalar, &mlp, &x, n, &d_out);
    assert_eq!(
        reference.out, reference.out_train,
        "forward and forward_train differ for {sizes:?} n={n}"
    );
    for kernel in Kernel::supported() {
        let got = run(kernel, &mlp, &x, n, &d_out);
        assert!(
            got == reference,
            "{kernel:?} differs from the scalar reference for {sizes:?} n={n}"
        );
    }
}

#[test]
fn nn_kernels_available_on_this_machine() {
    let supported = Kernel::supported();
    assert_eq!(supported[0], Kernel::Scalar);
    assert!(supported.contains(&Kernel::detect()));
    assert_eq!(Scratch::new().kernel(), Kernel::detect());
    for k in [Kernel::Avx2, Kernel::Avx512] {
        if !k.is_supported() {
            assert_eq!(
                Scratch::with_kernel(k).unwrap_err(),
                NnError::KernelUnsupported(k)
            );
            eprintln!("note: {k:?} not supported here, only the other kernels are compared");
        }
    }
}

#[test]
fn nn_simd_matches_scalar_on_the_shapes_in_use() {
    let shapes: &[&[usize]] = &[
        &[6, 64, 64, 4],
        &[5, 64, 64, 4],
        &[14, 64, 64, 11],
        &[1, 32, 32, 1],
        // tap kernel on the output (≤ 8 wide, depth % 4 == 0) and on dX of the first layer
        &[6, 16, 8, 4],
        &[3, 8, 4, 2],
        &[4, 8, 8, 8, 8],
        &[64, 4],
        &[2, 4],
        &[7, 12, 5],
        // widths around the vector lengths
        &[17, 15, 16, 33],
        &[9, 65, 31, 7],
        &[70, 70, 70],
        &[1, 1],
    ];
    for sizes in shapes {
        for n in [0, 1, 2, 3, 5, 6, 7, 8, 9, 12, 13, 16, 17, 50, 64, 70] {
            check_all_kernels(sizes, n, 7 + n as u64);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn nn_simd_matches_scalar_random_shapes(
        sizes in prop::collection::vec(1usize..=70, 2..=5),
        n in 1usize..=70,
        seed in any::<u64>(),
    ) {
        check_all_kernels(&sizes, n, seed);
    }
}

#[test]
fn nn_training_is_identical_on_every_kernel() {
    let train = |kernel: Kernel| {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut mlp = Mlp::new(&[6, 64, 64, 4], &mut rng).unwrap();
        let mut adam = Adam::new(&mlp, AdamConfig::default());
        let mut tape = Tape::with_kernel(kernel).unwrap();
        let mut grads = Gradients::zeros_like(&mlp);
        let mut d_out = vec![0.0; 32 * 4];
        for _ in 0..20 {
            let x = values(32 * 6, &mut rng);
            let y = values(32 * 4, &mut rng);
            grads.zero();
            let pred = mlp.forward_train(&x, 32, &mut tape);
            mse_loss_grad(pred, &y, &mut d_out);
            mlp.backward(&mut tape, &d_out, &mut grads, None);
            adam.step(&mut mlp, &grads, 1e-3);
        }
        (mlp, adam)
    };
    let reference = train(Kernel::Scalar);
    for kernel in Kernel::supported() {
        assert!(train(kernel) == reference, "{kernel:?} trains differently");
    }
}

#[test]
fn nn_forward_reuses_scratch() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mlp = Mlp::new(&[6, 64, 64, 4], &mut rng).unwrap();
    let x = values(50 * 6, &mut rng);
    let mut out = vec![0.0; 50 * 4];
    let mut scratch = Scratch::new();
    assert_eq!(scratch.capacity(), 0);
    mlp.forward(&x, 50, &mut scratch, &mut out);
    let warm = scratch.capacity();
    assert!(warm > 0);
    let first = out.clone();
    for _ in 0..3 {
        mlp.forward(&x, 50, &mut scratch, &mut out);
        assert_eq!(scratch.capacity(), warm, "forward grew its scratch");
        assert_eq!(out, first);
    }
    // Smaller batches reuse the same buffers, and rows do not depend on the batch size.
    let mut out2 = vec![0.0; 2 * 4];
    mlp.forward(&x[..2 * 6], 2, &mut scratch, &mut out2);
    assert_eq!(scratch.capacity(), warm);
    assert_eq!(out2, first[..2 * 4]);

    let mut tape = Tape::new();
    let mut grads = Gradients::zeros_like(&mlp);
    let d_out = values(50 * 4, &mut rng);
    let _ = mlp.forward_train(&x, 50, &mut tape);
    mlp.backward(&mut tape, &d_out, &mut grads, None);
    let warm = tape.capacity();
    for _ in 0..3 {
        let _ = mlp.forward_train(&x, 50, &mut tape);
        mlp.backward(&mut tape, &d_out, &mut grads, None);
        assert_eq!(tape.capacity(), warm, "training grew its tape");
    }
}

#[test]
fn nn_same_seed_same_weights() {
    let make = |seed| Mlp::new(&[14, 64, 64, 11], &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
    let (a, b, c) = (make(5), make(5), make(6));
    assert_eq!(a, b);
    for (la, lb) in a.layers().iter().zip(b.layers()) {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&la.w), bits(&lb.w));
        assert_eq!(bits(&la.b), bits(&lb.b));
    }
    assert_ne!(a, c);
}

#[test]
fn nn_init_follows_pytorch_linear_bounds() {
    let mlp = Mlp::new(&[6, 64, 4], &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
    assert_eq!(mlp.sizes(), vec![6, 64, 4]);
    assert_eq!((mlp.in_dim(), mlp.out_dim()), (6, 4));
    assert_eq!(mlp.num_params(), 6 * 64 + 64 + 64 * 4 + 4);
    for l in mlp.layers() {
        let bound = 1.0 / (l.n_in as f32).sqrt();
        assert_eq!(l.w.len(), l.n_in * l.n_out);
        assert!(l.w.iter().chain(&l.b).all(|v| v.abs() <= bound));
        // Spread over the whole range, not a narrower one.
        let max = l.w.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(max > 0.9 * bound);
    }
}

#[test]
fn nn_construction_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert_eq!(
        Mlp::new(&[3], &mut rng).unwrap_err(),
        NnError::TooFewSizes(1)
    );
    assert_eq!(
        Mlp::new(&[], &mut rng).unwrap_err(),
        NnError::TooFewSizes(0)
    );
    assert_eq!(
        Mlp::new(&[3, 0, 2], &mut rng).unwrap_err(),
        NnError::ZeroSize { index: 1 }
    );
    let layer = |n_in: usize, n_out: usize| Layer {
        n_in,
        n_out,
        w: vec![0.0; n_in * n_out],
        b: vec![0.0; n_out],
    };
    assert!(matches!(
        Mlp::from_layers(vec![layer(2, 3), layer(4, 1)]),
        Err(NnError::LayerChain {
            index: 1,
            n_in: 4,
            prev_out: 3
        })
    ));
    let mut bad = layer(2, 3);
    bad.w.pop();
    assert!(matches!(
        Mlp::from_layers(vec![bad]),
        Err(NnError::LayerShape { index: 0, .. })
    ));
    assert!(Mlp::from_layers(vec![]).is_err());
    assert!(Mlp::from_layers(vec![layer(2, 3), layer(3, 1)]).is_ok());
}

#[test]
#[should_panic(expected = "x must be n × in_dim")]
fn nn_forward_checks_lengths() {
    let mlp = Mlp::new(&[3, 4, 2], &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    let mut out = vec![0.0; 2 * 2];
    mlp.forward(&[0.0; 5], 2, &mut Scratch::new(), &mut out);
}

#[test]
#[should_panic(expected = "inconsistent Mlp")]
fn nn_forward_rechecks_edited_layers() {
    let mut mlp = Mlp::new(&[3, 4, 2], &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    mlp.layers_mut()[1].w.truncate(3);
    let mut out = vec![0.0; 2];
    mlp.forward(&[0.0; 3], 1, &mut Scratch::new(), &mut out);
}

#[test]
#[should_panic(expected = "tape was not recorded")]
fn nn_backward_needs_a_matching_tape() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let a = Mlp::new(&[3, 4, 2], &mut rng).unwrap();
    let b = Mlp::new(&[3, 5, 2], &mut rng).unwrap();
    let mut tape = Tape::new();
    let _ = a.forward_train(&[0.0; 3], 1, &mut tape);
    let mut grads = Gradients::zeros_like(&b);
    b.backward(&mut tape, &[0.0; 2], &mut grads, None);
}

#[test]
fn nn_serde_round_trip_and_validation() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mlp = Mlp::new(&[5, 8, 3], &mut rng).unwrap();
    let json = serde_json::to_string(&mlp).unwrap();
    let back: Mlp = serde_json::from_str(&json).unwrap();
    assert_eq!(back, mlp);

    let adam = Adam::new(&mlp, AdamConfig::default());
    let back: Adam = serde_json::from_str(&serde_json::to_string(&adam).unwrap()).unwrap();
    assert_eq!(back, adam);
    assert_eq!(AdamConfig::default().lr, 3e-4);

    let broken = r#"{"layers":[{"n_in":2,"n_out":2,"w":[1.0,2.0,3.0],"b":[0.0,0.0]}]}"#;
    let err = serde_json::from_str::<Mlp>(broken).unwrap_err().to_string();
    assert!(err.contains("layer 0"), "{err}");
}

#[test]
fn nn_gradients_accumulate_zero_and_scale() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mlp = Mlp::new(&[3, 6, 2], &mut rng).unwrap();
    let x = values(4 * 3, &mut rng);
    let d_out = values(4 * 2, &mut rng);
    let mut tape = Tape::new();
    let mut once = Gradients::zeros_like(&mlp);
    let _ = mlp.forward_train(&x, 4, &mut tape);
    mlp.backward(&mut tape, &d_out, &mut once, None);
    let mut twice = Gradients::zeros_like(&mlp);
    mlp.backward(&mut tape, &d_out, &mut twice, None);
    mlp.backward(&mut tape, &d_out, &mut twice, None);
    twice.scale(0.5);
    // The second pass fuses its products onto the first's sums, so this is g up to rounding.
    for (a, b) in twice.layers().iter().zip(once.layers()) {
        for (x, y) in a.dw.iter().chain(&a.db).zip(b.dw.iter().chain(&b.db)) {
            assert!((x - y).abs() <= 1e-6 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }
    // Recomputing from zero is exact.
    let mut again = Gradients::zeros_like(&mlp);
    mlp.backward(&mut tape, &d_out, &mut again, None);
    assert_eq!(again, once);
    twice.zero();
    assert!(
        twice
            .layers()
            .iter()
            .all(|l| l.dw.iter().chain(&l.db).all(|&g| g == 0.0))
    );
}

#[test]
fn nn_cloned_tape_backpropagates_the_same() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mlp = Mlp::new(&[6, 64, 64, 4], &mut rng).unwrap();
    let x = values(33 * 6, &mut rng);
    let d_out = values(33 * 4, &mut rng);
    let mut tape = Tape::new();
    let out = mlp.forward_train(&x, 33, &mut tape).to_vec();
    // Clones land at arbitrary addresses; the recorded activations must travel intact.
    let mut clones: Vec<Tape> = (0..8).map(|_| tape.clone()).collect();
    let mut want = Gradients::zeros_like(&mlp);
    mlp.backward(&mut tape, &d_out, &mut want, None);
    for c in &mut clones {
        let mut got = Gradients::zeros_like(&mlp);
        mlp.backward(c, &d_out, &mut got, None);
        assert_eq!(got, want);
        assert_eq!(mlp.forward_train(&x, 33, c), &out[..]);
    }
}
