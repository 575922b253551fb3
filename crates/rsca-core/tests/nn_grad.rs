//! Back-propagation against central finite differences of an `f64` re-implementation.
//!
//! The reference runs the network in `f64` from the same `f32` weights, so it is the exact
//! function the `f32` code approximates. With `h = 1e-6` the central difference has a truncation
//! error of order `h²·|f'''|` ≈ 1e-12 and a round-off error of order `1e-16 / h` ≈ 1e-10, i.e. it
//! is exact at the scale we test. The analytic gradient is computed in `f32`: each value is a sum
//! of at most a few dozen products per layer through at most four layers, so its relative error is
//! below ~1e-5 of the magnitudes involved. The tolerance `1e-4 · (1 + |g|)` therefore has an order
//! of magnitude of headroom and still catches any wrong term (which is off by O(|g|)).
//! A parameter whose ±h perturbation flips a ReLU is skipped: the derivative does not exist there.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::nn::{
    Gradients, Kernel, Mlp, Tape, cross_entropy_loss_grad, log_softmax, log_softmax_in_place,
    mse_loss_grad, softmax_in_place,
};

const H: f64 = 1e-6;

/// Weights as `f64`, `w[l][i * n_out + j]`, `b[l][j]`.
#[derive(Clone)]
struct Net {
    sizes: Vec<usize>,
    w: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
}

impl Net {
    fn of(m: &Mlp) -> Net {
        Net {
            sizes: m.sizes(),
            w: m.layers()
                .iter()
                .map(|l| l.w.iter().map(|&v| v.into()).collect())
                .collect(),
            b: m.layers()
                .iter()
                .map(|l| l.b.iter().map(|&v| v.into()).collect())
                .collect(),
        }
    }

    /// `Σ c ⊙ f(x)` and the sign pattern of every hidden pre-activation.
    fn loss(&self, x: &[f64], n: usize, c: &[f32]) -> (f64, Vec<bool>) {
        let nl = self.w.len();
        let mut act: Vec<f64> = x.to_vec();
        let mut pattern = Vec::new();
        for l in 0..nl {
            let (k, m) = (self.sizes[l], self.sizes[l + 1]);
            let mut next = vec![0.0; n * m];
            for r in 0..n {
                for j in 0..m {
                    let mut z = self.b[l][j];
                    for i in 0..k {
                        z += act[r * k + i] * self.w[l][i * m + j];
                    }
                    next[r * m + j] = if l + 1 < nl {
                        pattern.push(z > 0.0);
                        z.max(0.0)
                    } else {
                        z
                    };
                }
            }
            act = next;
        }
        let loss = act.iter().zip(c).map(|(&a, &c)| a * f64::from(c)).sum();
        (loss, pattern)
    }
}

/// Central difference of `f` at `v`, or `None` across a ReLU kink.
fn central(v: f64, mut f: impl FnMut(f64) -> (f64, Vec<bool>)) -> Option<f64> {
    let (lp, pp) = f(v + H);
    let (lm, pm) = f(v - H);
    (pp == pm).then(|| (lp - lm) / (2.0 * H))
}

fn close(analytic: f32, fd: f64) -> bool {
    (f64::from(analytic) - fd).abs() <= 1e-4 * (1.0 + fd.abs())
}

/// Checks every weight, bias and input gradient; returns how many were checked.
fn check(sizes: &[usize], n: usize, seed: u64, kernel: Kernel) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mlp = Mlp::new(sizes, &mut rng).unwrap();
    let x: Vec<f32> = (0..n * sizes[0])
        .map(|_| rng.random_range(-1.5f32..1.5))
        .collect();
    let c: Vec<f32> = (0..n * mlp.out_dim())
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();

    let mut tape = Tape::with_kernel(kernel).unwrap();
    let mut grads = Gradients::zeros_like(&mlp);
    let mut dx = vec![0.0f32; x.len()];
    let _ = mlp.forward_train(&x, n, &mut tape);
    mlp.backward(&mut tape, &c, &mut grads, Some(&mut dx));

    let net = Net::of(&mlp);
    let x64: Vec<f64> = x.iter().map(|&v| v.into()).collect();
    let mut checked = 0;
    for l in 0..net.w.len() {
        let g = &grads.layers()[l];
        for idx in 0..net.w[l].len() {
            let fd = central(net.w[l][idx], |v| {
                let mut p = net.clone();
                p.w[l][idx] = v;
                p.loss(&x64, n, &c)
            });
            if let Some(fd) = fd {
                assert!(
                    close(g.dw[idx], fd),
                    "{sizes:?} layer {l} dw[{idx}]: {} vs {fd}",
                    g.dw[idx]
                );
                checked += 1;
            }
        }
        for idx in 0..net.b[l].len() {
            let fd = central(net.b[l][idx], |v| {
                let mut p = net.clone();
                p.b[l][idx] = v;
                p.loss(&x64, n, &c)
            });
            if let Some(fd) = fd {
                assert!(
                    close(g.db[idx], fd),
                    "{sizes:?} layer {l} db[{idx}]: {} vs {fd}",
                    g.db[idx]
                );
                checked += 1;
            }
        }
    }
    for idx in 0..x64.len() {
        let fd = central(x64[idx], |v| {
            let mut xp = x64.clone();
            xp[idx] = v;
            net.loss(&xp, n, &c)
        });
        if let Some(fd) = fd {
            assert!(
                close(dx[idx], fd),
                "{sizes:?} dx[{idx}]: {} vs {fd}",
                dx[idx]
            );
            checked += 1;
        }
    }
    checked
}

fn check_everywhere(sizes: &[usize], n: usize, seed: u64) {
    for kernel in Kernel::supported() {
        let checked = check(sizes, n, seed, kernel);
        assert!(checked > 0, "no gradient of {sizes:?} could be checked");
    }
}

#[test]
fn nn_grad_linear_net() {
    check_everywhere(&[4, 3], 5, 1);
}

#[test]
fn nn_grad_one_hidden_layer() {
    check_everywhere(&[3, 7, 2], 4, 2);
}

#[test]
fn nn_grad_three_hidden_layers() {
    check_everywhere(&[4, 9, 6, 8, 3], 3, 3);
}

#[test]
fn nn_grad_planner_shape_and_tap_paths() {
    // 6 → 16 → 8 → 4 uses the narrow-output kernel forward and for dX of the first layer.
    check_everywhere(&[6, 16, 8, 4], 3, 4);
    check_everywhere(&[6, 20, 4], 2, 5);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn nn_grad_random_shapes(
        sizes in prop::collection::vec(1usize..=9, 2..=5),
        n in 1usize..=4,
        seed in any::<u64>(),
    ) {
        check(&sizes, n, seed, Kernel::detect());
    }
}

#[test]
fn nn_grad_mse_loss() {
    let pred = [0.5f32, -1.0, 2.0, 0.25];
    let target = [0.0f32, -1.5, 1.0, 1.0];
    let mut d = [0.0f32; 4];
    let loss = mse_loss_grad(&pred, &target, &mut d);
    let want: f32 = pred
        .iter()
        .zip(&target)
        .map(|(p, t)| (p - t) * (p - t))
        .sum::<f32>()
        / 4.0;
    assert!((loss - want).abs() < 1e-7);
    for i in 0..4 {
        assert!((d[i] - 2.0 * (pred[i] - target[i]) / 4.0).abs() < 1e-7);
    }
    assert_eq!(mse_loss_grad(&[], &[], &mut []), 0.0);
}

#[test]
fn nn_grad_cross_entropy() {
    let logits = [1.0f32, -0.5, 2.0, 0.0, 0.3, -1.2];
    let targets = [2usize, 0];
    let mut d = [0.0f32; 6];
    let loss = cross_entropy_loss_grad(&logits, &targets, &mut d);
    let f = |z: &[f64]| -> f64 {
        z.chunks(3)
            .zip(&targets)
            .map(|(row, &t)| {
                let lse = row.iter().map(|v| v.exp()).sum::<f64>().ln();
                lse - row[t]
            })
            .sum::<f64>()
            / 2.0
    };
    let z: Vec<f64> = logits.iter().map(|&v| v.into()).collect();
    assert!((f64::from(loss) - f(&z)).abs() < 1e-6);
    for i in 0..6 {
        let (mut zp, mut zm) = (z.clone(), z.clone());
        zp[i] += H;
        zm[i] -= H;
        let fd = (f(&zp) - f(&zm)) / (2.0 * H);
        assert!(close(d[i], fd), "dlogit[{i}] {} vs {fd}", d[i]);
    }
}

#[test]
fn nn_softmax_helpers() {
    let mut row = [1000.0f32, 1001.0, 999.0];
    softmax_in_place(&mut row);
    assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    assert!(row[1] > row[0] && row[0] > row[2]);
    let mut logp = [0.0f32; 3];
    log_softmax(&[1000.0, 1001.0, 999.0], &mut logp);
    for (p, lp) in row.iter().zip(&logp) {
        assert!((p.ln() - lp).abs() < 1e-5);
    }
    let mut again = [1000.0f32, 1001.0, 999.0];
    log_softmax_in_place(&mut again);
    assert_eq!(again, logp);
    softmax_in_place(&mut []);
}
