//! Adam against the formula of `torch.optim.Adam`, and a small regression it must be able to fit.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::nn::{Adam, AdamConfig, Gradients, Layer, Mlp, Scratch, Tape, mse_loss_grad};

/// A 2 → 2 linear layer with given parameters (6 scalars).
fn tiny() -> Mlp {
    Mlp::from_layers(vec![Layer {
        n_in: 2,
        n_out: 2,
        w: vec![0.5, -0.25, 1.0, 2.0],
        b: vec![0.1, -0.3],
    }])
    .unwrap()
}

fn params(m: &Mlp) -> Vec<f64> {
    let l = &m.layers()[0];
    l.w.iter().chain(&l.b).map(|&v| v.into()).collect()
}

fn set_grads(g: &mut Gradients, vals: &[f32]) {
    let l = &mut g.layers_mut()[0];
    l.dw.copy_from_slice(&vals[..4]);
    l.db.copy_from_slice(&vals[4..]);
}

/// `torch.optim.Adam` (amsgrad=False, maximize=False), written out in f64 from its docs:
/// g ← g + λθ; m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²;
/// θ ← θ − lr · (m / (1−β₁ᵗ)) / (√(v / (1−β₂ᵗ)) + ε).
fn reference(cfg: &AdamConfig, p0: &[f64], grads: &[Vec<f32>], lrs: &[f32]) -> Vec<f64> {
    let (b1, b2, eps, wd) = (
        f64::from(cfg.beta1),
        f64::from(cfg.beta2),
        f64::from(cfg.eps),
        f64::from(cfg.weight_decay),
    );
    let mut p = p0.to_vec();
    let mut m = vec![0.0; p.len()];
    let mut v = vec![0.0; p.len()];
    for (t, (g, &lr)) in grads.iter().zip(lrs).enumerate() {
        let t = (t + 1) as i32;
        for i in 0..p.len() {
            let g = f64::from(g[i]) + wd * p[i];
            m[i] = b1 * m[i] + (1.0 - b1) * g;
            v[i] = b2 * v[i] + (1.0 - b2) * g * g;
            let m_hat = m[i] / (1.0 - b1.powi(t));
            let v_hat = v[i] / (1.0 - b2.powi(t));
            p[i] -= f64::from(lr) * m_hat / (v_hat.sqrt() + eps);
        }
    }
    p
}

fn check_against_reference(cfg: AdamConfig) {
    let mut m = tiny();
    let p0 = params(&m);
    let grads = [
        vec![0.3f32, -1.2, 0.0, 4.0, 1e-3, -0.07],
        vec![-0.1f32, -0.8, 0.5, 3.0, -2e-3, 0.2],
        vec![0.05f32, 0.4, -0.5, 2.5, 0.0, -0.1],
    ];
    let lrs = [1e-2f32, 5e-3, 2.5e-3];
    let mut adam = Adam::new(&m, cfg);
    let mut g = Gradients::zeros_like(&m);
    for (t, (gv, &lr)) in grads.iter().zip(&lrs).enumerate() {
        set_grads(&mut g, gv);
        adam.step(&mut m, &g, lr);
        assert_eq!(adam.steps(), t as u64 + 1);
        let want = reference(&cfg, &p0, &grads[..=t], &lrs[..=t]);
        for (i, (got, want)) in params(&m).iter().zip(&want).enumerate() {
            // f32 state: a few ulps of the parameter (~1e-7 relative) suffice.
            assert!(
                (got - want).abs() <= 1e-6 * (1.0 + want.abs()),
                "step {} param {i}: {got} vs {want}",
                t + 1
            );
        }
    }
}

#[test]
fn nn_adam_matches_pytorch_formula() {
    check_against_reference(AdamConfig {
        weight_decay: 0.0,
        ..AdamConfig::default()
    });
}

#[test]
fn nn_adam_matches_pytorch_formula_with_weight_decay() {
    check_against_reference(AdamConfig {
        weight_decay: 0.1,
        ..AdamConfig::default()
    });
    check_against_reference(AdamConfig {
        lr: 1.0, // unused: the step's lr wins
        beta1: 0.5,
        beta2: 0.9,
        eps: 1e-3,
        weight_decay: 1e-2,
    });
}

#[test]
fn nn_adam_first_step_is_lr_times_sign() {
    // With zero moments the bias corrections make the first update lr · g / (|g| + ε).
    let mut m = tiny();
    let before = params(&m);
    let cfg = AdamConfig {
        weight_decay: 0.0,
        ..AdamConfig::default()
    };
    let mut adam = Adam::new(&m, cfg);
    let mut g = Gradients::zeros_like(&m);
    set_grads(&mut g, &[0.3, -1.2, 0.0, 4.0, 1e-3, -0.07]);
    adam.step(&mut m, &g, 0.01);
    let delta: Vec<f64> = params(&m).iter().zip(&before).map(|(a, b)| a - b).collect();
    let want = [-0.01, 0.01, 0.0, -0.01, -0.01, 0.01];
    for (d, w) in delta.iter().zip(want) {
        assert!((d - w).abs() < 1e-6, "{delta:?}");
    }
    assert_eq!(adam.config(), &cfg);
}

#[test]
fn nn_adam_fits_sine() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut mlp = Mlp::new(&[1, 32, 32, 1], &mut rng).unwrap();
    let n = 256;
    let xs: Vec<f32> = (0..n)
        .map(|i| -std::f32::consts::PI + 2.0 * std::f32::consts::PI * i as f32 / (n - 1) as f32)
        .collect();
    let ys: Vec<f32> = xs.iter().map(|x| x.sin()).collect();
    let mse = |mlp: &Mlp| {
        let mut out = vec![0.0; n];
        mlp.forward(&xs, n, &mut Scratch::new(), &mut out);
        out.iter()
            .zip(&ys)
            .map(|(p, y)| (p - y) * (p - y))
            .sum::<f32>()
            / n as f32
    };
    let before = mse(&mlp);

    let mut adam = Adam::new(&mlp, AdamConfig::default());
    let mut tape = Tape::new();
    let mut grads = Gradients::zeros_like(&mlp);
    let batch = 32;
    let (mut bx, mut by) = (vec![0.0; batch], vec![0.0; batch]);
    let mut d_out = vec![0.0; batch];
    for step in 0..3000 {
        for k in 0..batch {
            let i = rng.random_range(0..n);
            bx[k] = xs[i];
            by[k] = ys[i];
        }
        grads.zero();
        let pred = mlp.forward_train(&bx, batch, &mut tape);
        mse_loss_grad(pred, &by, &mut d_out);
        mlp.backward(&mut tape, &d_out, &mut grads, None);
        let lr = if step < 2000 { 1e-2 } else { 2e-3 };
        adam.step(&mut mlp, &grads, lr);
    }
    let after = mse(&mlp);
    assert!(
        before > 0.1,
        "the untrained net should not fit sin already ({before})"
    );
    assert!(after < 1e-3, "MSE {before} → {after}");
}
