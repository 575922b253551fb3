//! Small MLP (temporary reference implementation; replaced by the SIMD version).
#![allow(missing_docs)]

use rand::Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum NnError {
    #[error("bad sizes {0:?}")]
    Sizes(Vec<usize>),
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Layer {
    pub n_in: usize,
    pub n_out: usize,
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Mlp {
    layers: Vec<Layer>,
}

#[derive(Debug, Default)]
pub struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
}
impl Scratch {
    pub fn new() -> Self {
        Self::default()
    }
}

#[derive(Debug, Default)]
pub struct Tape {
    acts: Vec<Vec<f32>>,
    n: usize,
    d: Vec<f32>,
    d2: Vec<f32>,
}
impl Tape {
    pub fn new() -> Self {
        Self::default()
    }
}

#[derive(Clone, Debug)]
pub struct Gradients {
    pub dw: Vec<Vec<f32>>,
    pub db: Vec<Vec<f32>>,
}
impl Gradients {
    pub fn zeros_like(m: &Mlp) -> Self {
        Self {
            dw: m.layers.iter().map(|l| vec![0.0; l.w.len()]).collect(),
            db: m.layers.iter().map(|l| vec![0.0; l.b.len()]).collect(),
        }
    }
    pub fn zero(&mut self) {
        self.dw.iter_mut().for_each(|v| v.fill(0.0));
        self.db.iter_mut().for_each(|v| v.fill(0.0));
    }
    pub fn scale(&mut self, s: f32) {
        self.dw.iter_mut().flatten().for_each(|v| *v *= s);
        self.db.iter_mut().flatten().for_each(|v| *v *= s);
    }
}

fn dense(l: &Layer, x: &[f32], n: usize, y: &mut [f32], relu: bool) {
    for r in 0..n {
        let yr = &mut y[r * l.n_out..(r + 1) * l.n_out];
        yr.copy_from_slice(&l.b);
        for i in 0..l.n_in {
            let xi = x[r * l.n_in + i];
            let w = &l.w[i * l.n_out..(i + 1) * l.n_out];
            for (yj, wj) in yr.iter_mut().zip(w) {
                *yj += xi * wj;
            }
        }
        if relu {
            yr.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }
}

impl Mlp {
    pub fn new(sizes: &[usize], rng: &mut impl Rng) -> Result<Mlp, NnError> {
        if sizes.len() < 2 || sizes.contains(&0) {
            return Err(NnError::Sizes(sizes.to_vec()));
        }
        let layers = sizes
            .windows(2)
            .map(|w| {
                let bound = 1.0 / (w[0] as f32).sqrt();
                Layer {
                    n_in: w[0],
                    n_out: w[1],
                    w: (0..w[0] * w[1])
                        .map(|_| rng.random_range(-bound..bound))
                        .collect(),
                    b: (0..w[1]).map(|_| rng.random_range(-bound..bound)).collect(),
                }
            })
            .collect();
        Ok(Mlp { layers })
    }
    pub fn in_dim(&self) -> usize {
        self.layers[0].n_in
    }
    pub fn out_dim(&self) -> usize {
        self.layers.last().map(|l| l.n_out).unwrap_or(0)
    }
    pub fn sizes(&self) -> Vec<usize> {
        let mut s = vec![self.in_dim()];
        s.extend(self.layers.iter().map(|l| l.n_out));
        s
    }
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }
    pub fn layers_mut(&mut self) -> &mut [Layer] {
        &mut self.layers
    }
    pub fn num_params(&self) -> usize {
        self.layers.iter().map(|l| l.w.len() + l.b.len()).sum()
    }
    pub fn forward(&self, x: &[f32], n: usize, s: &mut Scratch, out: &mut [f32]) {
        let nl = self.layers.len();
        let mut cur: Vec<f32> = x[..n * self.in_dim()].to_vec();
        for (i, l) in self.layers.iter().enumerate() {
            s.a.resize(n * l.n_out, 0.0);
            dense(l, &cur, n, &mut s.a, i + 1 < nl);
            std::mem::swap(&mut cur, &mut s.a);
        }
        out[..n * self.out_dim()].copy_from_slice(&cur);
        s.b.clear();
    }
    pub fn forward_train<'t>(&self, x: &[f32], n: usize, tape: &'t mut Tape) -> &'t [f32] {
        let nl = self.layers.len();
        tape.n = n;
        tape.acts.resize(nl + 1, Vec::new());
        tape.acts[0].clear();
        tape.acts[0].extend_from_slice(&x[..n * self.in_dim()]);
        for (i, l) in self.layers.iter().enumerate() {
            let (lo, hi) = tape.acts.split_at_mut(i + 1);
            hi[0].resize(n * l.n_out, 0.0);
            dense(l, &lo[i], n, &mut hi[0], i + 1 < nl);
        }
        &tape.acts[nl]
    }
    pub fn backward(
        &self,
        tape: &mut Tape,
        d_out: &[f32],
        grads: &mut Gradients,
        d_input: Option<&mut [f32]>,
    ) {
        let n = tape.n;
        let nl = self.layers.len();
        tape.d.clear();
        tape.d.extend_from_slice(&d_out[..n * self.out_dim()]);
        for li in (0..nl).rev() {
            let l = &self.layers[li];
            let x = &tape.acts[li];
            for r in 0..n {
                for j in 0..l.n_out {
                    let dj = tape.d[r * l.n_out + j];
                    grads.db[li][j] += dj;
                    for i in 0..l.n_in {
                        grads.dw[li][i * l.n_out + j] += x[r * l.n_in + i] * dj;
                    }
                }
            }
            tape.d2.clear();
            tape.d2.resize(n * l.n_in, 0.0);
            for r in 0..n {
                for i in 0..l.n_in {
                    let mut s = 0.0;
                    for j in 0..l.n_out {
                        s += l.w[i * l.n_out + j] * tape.d[r * l.n_out + j];
                    }
                    if li > 0 && x[r * l.n_in + i] <= 0.0 {
                        s = 0.0;
                    }
                    tape.d2[r * l.n_in + i] = s;
                }
            }
            std::mem::swap(&mut tape.d, &mut tape.d2);
        }
        if let Some(di) = d_input {
            di[..n * self.in_dim()].copy_from_slice(&tape.d);
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
}
impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-4,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Adam {
    cfg: AdamConfig,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: u64,
}
impl Adam {
    pub fn new(m: &Mlp, cfg: AdamConfig) -> Self {
        let z: Vec<Vec<f32>> = m
            .layers
            .iter()
            .flat_map(|l| [vec![0.0; l.w.len()], vec![0.0; l.b.len()]])
            .collect();
        Self {
            cfg,
            m: z.clone(),
            v: z,
            t: 0,
        }
    }
    pub fn steps(&self) -> u64 {
        self.t
    }
    pub fn step(&mut self, m: &mut Mlp, g: &Gradients, lr: f32) {
        self.t += 1;
        let c = self.cfg;
        let bc1 = 1.0 - c.beta1.powi(self.t as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t as i32);
        for (li, l) in m.layers.iter_mut().enumerate() {
            for (pi, (p, gr)) in [(&mut l.w, &g.dw[li]), (&mut l.b, &g.db[li])]
                .into_iter()
                .enumerate()
            {
                let mm = &mut self.m[2 * li + pi];
                let vv = &mut self.v[2 * li + pi];
                for i in 0..p.len() {
                    let gi = gr[i] + c.weight_decay * p[i];
                    mm[i] = c.beta1 * mm[i] + (1.0 - c.beta1) * gi;
                    vv[i] = c.beta2 * vv[i] + (1.0 - c.beta2) * gi * gi;
                    let mh = mm[i] / bc1;
                    let vh = vv[i] / bc2;
                    p[i] -= lr * mh / (vh.sqrt() + c.eps);
                }
            }
        }
    }
}

pub fn mse_loss_grad(pred: &[f32], target: &[f32], d_out: &mut [f32]) -> f32 {
    let n = pred.len() as f32;
    let mut loss = 0.0;
    for i in 0..pred.len() {
        let d = pred[i] - target[i];
        loss += d * d;
        d_out[i] = 2.0 * d / n;
    }
    loss / n
}

pub fn softmax_in_place(row: &mut [f32]) {
    let m = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let mut s = 0.0;
    for v in row.iter_mut() {
        *v = (*v - m).exp();
        s += *v;
    }
    row.iter_mut().for_each(|v| *v /= s);
}
