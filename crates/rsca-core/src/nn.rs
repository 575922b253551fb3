//! Small dense MLPs with hand-written CPU kernels: the arithmetic under the ensemble, the policy
//! and the CEM planner.
//!
//! The planner pushes 50 candidate rows through every ensemble member 150 times per plan, with a
//! budget of about a millisecond per plan, so the matrices are tiny (64 wide) and the call count is
//! huge. A general BLAS spends more on dispatch and packing than on arithmetic at these sizes, so
//! the GEMMs here are register-blocked microkernels (AVX-512F, AVX2+FMA) chosen at run time, with a
//! portable scalar path for every other CPU.
//!
//! **Bitwise identical on every kernel.** Every output element is computed by the same sequence of
//! fused multiply-adds in the same order whichever [`Kernel`] runs it: vectorisation is only ever
//! across independent outputs, never across a sum. So a seed gives the same weights, predictions
//! and trained networks on an AVX-512 server, an AVX2 laptop and an ARM machine, and the tests
//! compare the SIMD paths with the scalar reference for exact equality. The order is chosen per
//! layer *shape* (never per batch size), so a row's output does not depend on how many rows travel
//! with it. (The softmax helpers call `exp`/`ln`, whose last bit is up to the platform's libm.)
//!
//! Kernels, per layer shape:
//! - the general GEMM keeps a block of up to 6 rows × 64 columns (24 zmm, or 6 × 16 in ymm) in
//!   registers for the whole sum, broadcasting one input per row and FMA-ing it into the block,
//!   with bias, ReLU or the ReLU mask applied before the single store;
//! - outputs at most 8 wide (the 4-wide dynamics head) would waste most of each register, so a
//!   128-bit lane holds four partial sums of one output instead ("taps"), combined pairwise at
//!   the end: four times fewer FMAs;
//! - `dX = dY·Wᵀ` transposes `W` in registers (16 × 16 blocks) and reuses the GEMM; `dW += Xᵀ·dY`
//!   is the GEMM with strided inputs, in whichever orientation fills the vector lanes better.
//!
//! Layout: weights are row-major `[n_in × n_out]` (`w[i * n_out + j]`), batches are row-major
//! `[n × width]`. Nothing needs special alignment; the internal buffers are cache-line aligned.

use rand::Rng;
use rand::distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};
use thiserror::Error;

// ---------------------------------------------------------------------------------------------
// Public types
// ---------------------------------------------------------------------------------------------

/// Which implementation of the inner loops runs.
///
/// All kernels give bitwise identical results (see the module docs); the choice changes speed
/// only. [`Scratch`] and [`Tape`] pick [`Kernel::detect`] by default; tests and benchmarks force
/// one with `with_kernel`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Kernel {
    /// Portable Rust for every CPU, and the reference the SIMD kernels are tested against. It uses
    /// `f32::mul_add`, which is a software routine on x86 CPUs without FMA: slow there, but exact.
    Scalar,
    /// x86-64 with AVX2 and FMA (256-bit vectors).
    Avx2,
    /// x86-64 with AVX-512F (512-bit vectors, masked tails); needs AVX2 and FMA as well.
    Avx512,
}

impl Kernel {
    /// The fastest kernel this CPU supports.
    pub fn detect() -> Kernel {
        if Kernel::Avx512.is_supported() {
            Kernel::Avx512
        } else if Kernel::Avx2.is_supported() {
            Kernel::Avx2
        } else {
            Kernel::Scalar
        }
    }

    /// Whether this CPU can run the kernel.
    pub fn is_supported(self) -> bool {
        match self {
            Kernel::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Every kernel this CPU supports, the scalar reference first.
    pub fn supported() -> Vec<Kernel> {
        [Kernel::Scalar, Kernel::Avx2, Kernel::Avx512]
            .into_iter()
            .filter(|k| k.is_supported())
            .collect()
    }
}

/// What can go wrong when building a network or choosing a kernel.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum NnError {
    /// An MLP needs an input and an output size at least.
    #[error("an MLP needs at least 2 sizes (input and output), got {0}")]
    TooFewSizes(usize),
    /// A layer of width 0 cannot carry anything.
    #[error("MLP sizes must be non-zero, size #{index} is 0")]
    ZeroSize {
        /// position in the `sizes` list
        index: usize,
    },
    /// A layer's buffers do not match its declared shape.
    #[error(
        "layer {index}: {n_in}×{n_out} needs {} weights and {n_out} biases, got {w} and {b}",
        .n_in * .n_out
    )]
    LayerShape {
        /// layer position
        index: usize,
        /// declared inputs
        n_in: usize,
        /// declared outputs
        n_out: usize,
        /// weights present
        w: usize,
        /// biases present
        b: usize,
    },
    /// A layer does not take what the previous one produces.
    #[error("layer {index} takes {n_in} inputs but layer {} gives {prev_out}", .index - 1)]
    LayerChain {
        /// layer position
        index: usize,
        /// its declared inputs
        n_in: usize,
        /// the previous layer's outputs
        prev_out: usize,
    },
    /// The CPU cannot run the requested kernel.
    #[error("this CPU cannot run the {0:?} kernel")]
    KernelUnsupported(Kernel),
}

/// One dense layer: weights row-major `[n_in × n_out]` (`w[i * n_out + j]`), bias `[n_out]`.
///
/// The fields are public so that callers can inspect, average or perturb weights; every
/// [`Mlp`] entry point re-checks the shapes, so editing them into an inconsistent state panics
/// instead of reading out of bounds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Layer {
    /// inputs of the layer
    pub n_in: usize,
    /// outputs of the layer
    pub n_out: usize,
    /// weights, `w[i * n_out + j]` links input `i` to output `j`
    pub w: Vec<f32>,
    /// one bias per output
    pub b: Vec<f32>,
}

impl Layer {
    fn check(&self, index: usize) -> Result<(), NnError> {
        let shape_ok = self.n_in > 0
            && self.n_out > 0
            && self.n_in.checked_mul(self.n_out) == Some(self.w.len())
            && self.b.len() == self.n_out;
        if shape_ok {
            Ok(())
        } else {
            Err(NnError::LayerShape {
                index,
                n_in: self.n_in,
                n_out: self.n_out,
                w: self.w.len(),
                b: self.b.len(),
            })
        }
    }
}

/// A multi-layer perceptron: ReLU on hidden layers, linear output.
///
/// Serialises as its list of layers; deserialising re-validates the shapes.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(try_from = "MlpRepr", into = "MlpRepr")]
pub struct Mlp {
    layers: Vec<Layer>,
}

/// Wire form of [`Mlp`], so that deserialisation goes through [`Mlp::from_layers`].
#[derive(Serialize, Deserialize)]
struct MlpRepr {
    layers: Vec<Layer>,
}

impl TryFrom<MlpRepr> for Mlp {
    type Error = NnError;
    fn try_from(r: MlpRepr) -> Result<Self, NnError> {
        Mlp::from_layers(r.layers)
    }
}

impl From<Mlp> for MlpRepr {
    fn from(m: Mlp) -> Self {
        MlpRepr { layers: m.layers }
    }
}

impl Mlp {
    /// A freshly initialised network with `sizes = [in, h1, ..., out]`.
    ///
    /// Initialisation follows PyTorch's `nn.Linear` default, `w, b ~ U(-1/√n_in, 1/√n_in)`, so
    /// hyper-parameters tuned there carry over. Weights are drawn layer by layer in storage order,
    /// then the biases, so a seed fixes the network.
    pub fn new(sizes: &[usize], rng: &mut impl Rng) -> Result<Mlp, NnError> {
        if sizes.len() < 2 {
            return Err(NnError::TooFewSizes(sizes.len()));
        }
        if let Some(index) = sizes.iter().position(|&s| s == 0) {
            return Err(NnError::ZeroSize { index });
        }
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        for pair in sizes.windows(2) {
            let (n_in, n_out) = (pair[0], pair[1]);
            let bound = 1.0 / (n_in as f32).sqrt();
            let dist = Uniform::new(-bound, bound).expect("1/sqrt(n_in) is finite and positive");
            let mut w = Vec::with_capacity(n_in * n_out);
            for _ in 0..n_in * n_out {
                w.push(dist.sample(rng));
            }
            let mut b = Vec::with_capacity(n_out);
            for _ in 0..n_out {
                b.push(dist.sample(rng));
            }
            layers.push(Layer { n_in, n_out, w, b });
        }
        Ok(Mlp { layers })
    }

    /// A network from given layers (e.g. weights computed elsewhere), after checking that the
    /// shapes are consistent and chain.
    pub fn from_layers(layers: Vec<Layer>) -> Result<Mlp, NnError> {
        if layers.is_empty() {
            return Err(NnError::TooFewSizes(0));
        }
        Self::validate(&layers)?;
        Ok(Mlp { layers })
    }

    fn validate(layers: &[Layer]) -> Result<(), NnError> {
        for (index, layer) in layers.iter().enumerate() {
            layer.check(index)?;
            if index > 0 && layers[index - 1].n_out != layer.n_in {
                return Err(NnError::LayerChain {
                    index,
                    n_in: layer.n_in,
                    prev_out: layers[index - 1].n_out,
                });
            }
        }
        Ok(())
    }

    /// The kernels trust the shapes; `layers_mut` lets callers edit them, so every entry point
    /// re-checks (a few comparisons per layer).
    fn assert_consistent(&self) {
        assert!(!self.layers.is_empty(), "an Mlp has at least one layer");
        if let Err(e) = Self::validate(&self.layers) {
            panic!("inconsistent Mlp: {e}");
        }
    }

    /// Width of the input.
    pub fn in_dim(&self) -> usize {
        self.layers[0].n_in
    }

    /// Width of the output.
    pub fn out_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].n_out
    }

    /// `[in, h1, ..., out]`, as given to [`Mlp::new`].
    pub fn sizes(&self) -> Vec<usize> {
        std::iter::once(self.in_dim())
            .chain(self.layers.iter().map(|l| l.n_out))
            .collect()
    }

    /// The layers, input side first.
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// The layers, for in-place edits (shapes are re-checked on every use).
    pub fn layers_mut(&mut self) -> &mut [Layer] {
        &mut self.layers
    }

    /// Number of trainable scalars (weights and biases).
    pub fn num_params(&self) -> usize {
        self.layers.iter().map(|l| l.w.len() + l.b.len()).sum()
    }

    /// Widest hidden activation, which sizes the ping-pong buffers.
    fn max_hidden(&self) -> usize {
        let nl = self.layers.len();
        self.layers[..nl - 1]
            .iter()
            .map(|l| l.n_out)
            .max()
            .unwrap_or(0)
    }

    /// Batched inference on `n` rows (`x`: `n × in_dim` row-major) into `out` (`n × out_dim`).
    ///
    /// Allocates nothing once `scratch` has seen a batch this large through a network this wide.
    /// Panics if the lengths do not match `n`.
    pub fn forward(&self, x: &[f32], n: usize, scratch: &mut Scratch, out: &mut [f32]) {
        self.assert_consistent();
        assert_eq!(x.len(), n * self.in_dim(), "forward: x must be n × in_dim");
        assert_eq!(
            out.len(),
            n * self.out_dim(),
            "forward: out must be n × out_dim"
        );
        let hidden = n * self.max_hidden();
        scratch.ping.reserve(hidden);
        scratch.pong.reserve(hidden);
        let Scratch {
            kernel,
            ping,
            pong,
            pack,
        } = scratch;
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let relu = l != last;
            let src_len = n * layer.n_in;
            let dst_len = n * layer.n_out;
            if l == 0 {
                let dst: &mut [f32] = if l == last {
                    &mut *out
                } else {
                    ping.get_mut(dst_len)
                };
                dense(*kernel, layer, x, n, dst, pack, relu);
            } else {
                // Layer l reads what layer l-1 wrote: ping after even layers, pong after odd.
                let (src, dst_buf) = if l % 2 == 1 {
                    (&*ping, &mut *pong)
                } else {
                    (&*pong, &mut *ping)
                };
                let dst: &mut [f32] = if l == last {
                    &mut *out
                } else {
                    dst_buf.get_mut(dst_len)
                };
                dense(*kernel, layer, src.get(src_len), n, dst, pack, relu);
            }
        }
    }

    /// Forward pass for training: records every layer's activations in `tape` and returns the
    /// `n × out_dim` output (which lives in the tape).
    pub fn forward_train<'t>(&self, x: &[f32], n: usize, tape: &'t mut Tape) -> &'t [f32] {
        self.assert_consistent();
        assert_eq!(
            x.len(),
            n * self.in_dim(),
            "forward_train: x must be n × in_dim"
        );
        let nl = self.layers.len();
        tape.n = n;
        tape.sizes.clear();
        tape.sizes.push(self.in_dim());
        tape.sizes.extend(self.layers.iter().map(|l| l.n_out));
        if tape.acts.len() < nl + 1 {
            tape.acts.resize_with(nl + 1, Buf::default);
        }
        let Tape {
            kernel, acts, pack, ..
        } = tape;
        acts[0].reserve(x.len());
        acts[0].get_mut(x.len()).copy_from_slice(x);
        for (l, layer) in self.layers.iter().enumerate() {
            let (done, rest) = acts.split_at_mut(l + 1);
            let src = done[l].get(n * layer.n_in);
            let dst = &mut rest[0];
            dst.reserve(n * layer.n_out);
            let dst = dst.get_mut(n * layer.n_out);
            dense(*kernel, layer, src, n, dst, pack, l + 1 != nl);
        }
        let acts: &'t Vec<Buf> = acts;
        acts[nl].get(n * self.out_dim())
    }

    /// Backward pass from `d_out = dL/d(output)` (`n × out_dim`) through the activations of the
    /// last [`Mlp::forward_train`] on `tape`. **Adds** the parameter gradients into `grads` (so
    /// several batches can be accumulated; call [`Gradients::zero`] between steps). If `d_input`
    /// is given, writes `dL/dx` (`n × in_dim`) there.
    ///
    /// ReLU's derivative at 0 is taken as 0, as in PyTorch. Panics if the tape was recorded with a
    /// different shape or batch size, or if a length does not match.
    pub fn backward(
        &self,
        tape: &mut Tape,
        d_out: &[f32],
        grads: &mut Gradients,
        mut d_input: Option<&mut [f32]>,
    ) {
        self.assert_consistent();
        let nl = self.layers.len();
        let n = tape.n;
        let same_shape = tape.sizes.len() == nl + 1
            && tape.sizes[0] == self.in_dim()
            && self
                .layers
                .iter()
                .zip(&tape.sizes[1..])
                .all(|(l, &s)| l.n_out == s);
        assert!(
            same_shape,
            "backward: the tape was not recorded by forward_train on this network's shape"
        );
        assert_eq!(
            d_out.len(),
            n * self.out_dim(),
            "backward: d_out must be n × out_dim"
        );
        assert_eq!(
            grads.layers.len(),
            nl,
            "backward: gradients of another shape"
        );
        for (g, l) in grads.layers.iter().zip(&self.layers) {
            assert!(
                g.dw.len() == l.w.len() && g.db.len() == l.b.len(),
                "backward: gradients of another shape"
            );
        }
        if let Some(d) = d_input.as_deref() {
            assert_eq!(
                d.len(),
                n * self.in_dim(),
                "backward: d_input must be n × in_dim"
            );
        }
        let hidden = n * self.max_hidden();
        let Tape {
            kernel,
            acts,
            grad,
            wt,
            dwt,
            pack,
            ..
        } = tape;
        let kern = *kernel;
        let [g0, g1] = grad;
        g0.reserve(hidden);
        g1.reserve(hidden);
        for l in (0..nl).rev() {
            let layer = &self.layers[l];
            let (k_in, k_out) = (layer.n_in, layer.n_out);
            // dX of layer l goes to buffer l % 2, so dY of layer l (= dX of l+1) is in the other.
            let (rd, wr) = if l.is_multiple_of(2) {
                (&*g1, &mut *g0)
            } else {
                (&*g0, &mut *g1)
            };
            let dy: &[f32] = if l + 1 == nl {
                d_out
            } else {
                rd.get(n * k_out)
            };
            let x = acts[l].get(n * k_in);
            let lg = &mut grads.layers[l];
            weight_grad(kern, x, dy, n, k_in, k_out, &mut lg.dw, dwt);
            add_rows(kern, dy, n, k_out, &mut lg.db);
            if l > 0 {
                input_grad(kern, layer, dy, n, wr.get_mut(n * k_in), Some(x), wt, pack);
            } else if let Some(di) = d_input.as_deref_mut() {
                input_grad(kern, layer, dy, n, di, None, wt, pack);
            }
        }
    }
}

/// Reusable buffers for [`Mlp::forward`], and the kernel choice made once at construction.
///
/// One `Scratch` serves any network and batch size; it only grows.
#[derive(Clone, Debug)]
pub struct Scratch {
    kernel: Kernel,
    ping: Buf,
    pong: Buf,
    pack: Vec<f32>,
}

impl Scratch {
    /// Empty buffers, with the fastest kernel of this CPU.
    pub fn new() -> Self {
        Self::with_kernel(Kernel::detect()).expect("the detected kernel is supported")
    }

    /// Empty buffers running a given kernel (for tests and benchmarks), if this CPU has it.
    pub fn with_kernel(kernel: Kernel) -> Result<Self, NnError> {
        if !kernel.is_supported() {
            return Err(NnError::KernelUnsupported(kernel));
        }
        Ok(Scratch {
            kernel,
            ping: Buf::default(),
            pong: Buf::default(),
            pack: Vec::new(),
        })
    }

    /// The kernel this scratch runs.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Floats currently reserved, to check that steady-state calls do not grow it.
    pub fn capacity(&self) -> usize {
        self.ping.capacity() + self.pong.capacity() + self.pack.capacity()
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Self::new()
    }
}

/// Activations recorded by [`Mlp::forward_train`] and the buffers [`Mlp::backward`] needs.
#[derive(Clone, Debug)]
pub struct Tape {
    kernel: Kernel,
    /// batch size and shape of the last recording, checked by `backward`
    n: usize,
    sizes: Vec<usize>,
    /// `acts[0]` is the input, `acts[l + 1]` the output of layer `l` (after ReLU if hidden)
    acts: Vec<Buf>,
    /// ping-pong for the back-propagated gradient
    grad: [Buf; 2],
    /// a transposed weight matrix, for `dX = dY·Wᵀ`
    wt: Buf,
    /// a transposed weight gradient, for narrow layers
    dwt: Buf,
    pack: Vec<f32>,
}

impl Tape {
    /// An empty tape, with the fastest kernel of this CPU.
    pub fn new() -> Self {
        Self::with_kernel(Kernel::detect()).expect("the detected kernel is supported")
    }

    /// An empty tape running a given kernel (for tests and benchmarks), if this CPU has it.
    pub fn with_kernel(kernel: Kernel) -> Result<Self, NnError> {
        if !kernel.is_supported() {
            return Err(NnError::KernelUnsupported(kernel));
        }
        Ok(Tape {
            kernel,
            n: 0,
            sizes: Vec::new(),
            acts: Vec::new(),
            grad: [Buf::default(), Buf::default()],
            wt: Buf::default(),
            dwt: Buf::default(),
            pack: Vec::new(),
        })
    }

    /// The kernel this tape runs.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Floats currently reserved, to check that steady-state training does not grow it.
    pub fn capacity(&self) -> usize {
        self.acts.iter().map(Buf::capacity).sum::<usize>()
            + self.grad.iter().map(Buf::capacity).sum::<usize>()
            + self.wt.capacity()
            + self.dwt.capacity()
            + self.pack.capacity()
            + self.sizes.capacity()
    }
}

impl Default for Tape {
    fn default() -> Self {
        Self::new()
    }
}

/// Gradient (or optimiser moment) of one layer, shaped like [`Layer`]'s `w` and `b`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LayerGrad {
    /// `dL/dw`, row-major `[n_in × n_out]` like the weights
    pub dw: Vec<f32>,
    /// `dL/db`
    pub db: Vec<f32>,
}

/// Parameter gradients of an [`Mlp`], accumulated by [`Mlp::backward`].
#[derive(Clone, Debug, PartialEq)]
pub struct Gradients {
    layers: Vec<LayerGrad>,
}

impl Gradients {
    /// All-zero gradients shaped like `m`.
    pub fn zeros_like(m: &Mlp) -> Self {
        Gradients {
            layers: zeros_like_layers(m),
        }
    }

    /// Resets to zero, keeping the buffers.
    pub fn zero(&mut self) {
        for l in &mut self.layers {
            l.dw.fill(0.0);
            l.db.fill(0.0);
        }
    }

    /// Per-layer gradients, input side first.
    pub fn layers(&self) -> &[LayerGrad] {
        &self.layers
    }

    /// Per-layer gradients, for in-place edits (e.g. clipping).
    pub fn layers_mut(&mut self) -> &mut [LayerGrad] {
        &mut self.layers
    }

    /// Multiplies every gradient by `s` (e.g. `1/batches` after accumulating).
    pub fn scale(&mut self, s: f32) {
        for l in &mut self.layers {
            l.dw.iter_mut().for_each(|g| *g *= s);
            l.db.iter_mut().for_each(|g| *g *= s);
        }
    }
}

fn zeros_like_layers(m: &Mlp) -> Vec<LayerGrad> {
    m.layers
        .iter()
        .map(|l| LayerGrad {
            dw: vec![0.0; l.w.len()],
            db: vec![0.0; l.b.len()],
        })
        .collect()
}

/// Hyper-parameters of [`Adam`]. The defaults are the ones the paper's ensemble uses.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct AdamConfig {
    /// base learning rate; [`Adam::step`] takes the rate explicitly so callers can decay it
    pub lr: f32,
    /// decay of the first moment
    pub beta1: f32,
    /// decay of the second moment
    pub beta2: f32,
    /// added to the root of the second moment, against division by zero
    pub eps: f32,
    /// coupled L2 penalty, added to the gradient as in `torch.optim.Adam(weight_decay=...)`
    pub weight_decay: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-4,
        }
    }
}

/// Adam with PyTorch's semantics: `g ← g + wd·w` before the moments, bias-corrected moments,
/// `w ← w − lr/(1−β₁ᵗ) · m / (√v/√(1−β₂ᵗ) + ε)`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Adam {
    cfg: AdamConfig,
    t: u64,
    m: Vec<LayerGrad>,
    v: Vec<LayerGrad>,
}

impl Adam {
    /// Zero moments shaped like `m`.
    pub fn new(m: &Mlp, cfg: AdamConfig) -> Self {
        Adam {
            cfg,
            t: 0,
            m: zeros_like_layers(m),
            v: zeros_like_layers(m),
        }
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.cfg
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One update of `m` with gradients `g` at learning rate `lr` (`cfg.lr` is not used here, so
    /// that a schedule can be applied). Panics if `m`, `g` and the optimiser differ in shape.
    pub fn step(&mut self, m: &mut Mlp, g: &Gradients, lr: f32) {
        m.assert_consistent();
        let same = m.layers.len() == g.layers.len()
            && m.layers.len() == self.m.len()
            && m.layers
                .iter()
                .zip(&g.layers)
                .zip(&self.m)
                .all(|((l, g), s)| {
                    l.w.len() == g.dw.len()
                        && l.b.len() == g.db.len()
                        && l.w.len() == s.dw.len()
                        && l.b.len() == s.db.len()
                });
        assert!(
            same,
            "Adam::step: model, gradients and optimiser differ in shape"
        );
        self.t += 1;
        let t = self.t as f64;
        // PyTorch computes the bias corrections in double precision (Python floats).
        let bc1 = 1.0 - f64::from(self.cfg.beta1).powf(t);
        let bc2 = 1.0 - f64::from(self.cfg.beta2).powf(t);
        let c = AdamConsts {
            wd: self.cfg.weight_decay,
            one_minus_b1: 1.0 - self.cfg.beta1,
            b2: self.cfg.beta2,
            one_minus_b2: 1.0 - self.cfg.beta2,
            eps: self.cfg.eps,
            neg_step: -((f64::from(lr) / bc1) as f32),
            inv_bc2_sqrt: (1.0 / bc2.sqrt()) as f32,
        };
        let kern = Kernel::detect();
        for (((layer, g), m1), v1) in m
            .layers
            .iter_mut()
            .zip(&g.layers)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            adam_update(kern, &mut layer.w, &g.dw, &mut m1.dw, &mut v1.dw, &c);
            adam_update(kern, &mut layer.b, &g.db, &mut m1.db, &mut v1.db, &c);
            // Weight decay drives unused weights towards zero, where Adam's sign-like steps
            // leave a few of them subnormal. Every multiply with a subnormal operand takes a
            // microcode assist (~100 cycles per SIMD instruction on x86): 28 such weights made
            // a CEM plan 2× slower. Flushing them to zero changes values below 1.2e-38 only.
            flush_subnormals(&mut layer.w);
            flush_subnormals(&mut layer.b);
        }
    }
}

/// Sets subnormal values to zero (see [`Adam::step`]).
fn flush_subnormals(v: &mut [f32]) {
    for x in v.iter_mut() {
        if x.is_subnormal() {
            *x = 0.0;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Losses and softmax helpers
// ---------------------------------------------------------------------------------------------

/// Mean squared error over all elements; writes `dL/dpred` into `d_out`.
///
/// The sum is accumulated in `f64` so the reported loss does not drift with batch size.
pub fn mse_loss_grad(pred: &[f32], target: &[f32], d_out: &mut [f32]) -> f32 {
    assert_eq!(
        pred.len(),
        target.len(),
        "mse_loss_grad: pred and target lengths differ"
    );
    assert_eq!(
        pred.len(),
        d_out.len(),
        "mse_loss_grad: d_out length differs"
    );
    if pred.is_empty() {
        return 0.0;
    }
    let inv = 1.0 / pred.len() as f32;
    // Eight interleaved partial sums: a fixed order (so deterministic) that still vectorises.
    let mut sums = [0.0f64; 8];
    for (i, ((&p, &t), d)) in pred.iter().zip(target).zip(d_out.iter_mut()).enumerate() {
        let e = p - t;
        sums[i % 8] += f64::from(e) * f64::from(e);
        *d = 2.0 * e * inv;
    }
    (sums.iter().sum::<f64>() / pred.len() as f64) as f32
}

/// Softmax of one row in place, shifted by the maximum so large logits do not overflow.
pub fn softmax_in_place(row: &mut [f32]) {
    if row.is_empty() {
        return;
    }
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for v in row.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    row.iter_mut().for_each(|v| *v *= inv);
}

/// Log-softmax of one row in place (`x − max − ln Σ exp(x − max)`), stable for large logits.
pub fn log_softmax_in_place(row: &mut [f32]) {
    if row.is_empty() {
        return;
    }
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = row.iter().map(|&v| (v - max).exp()).sum();
    // Subtracting max first keeps the result exact-ish for large logits (1000 + 0.4 would not).
    let lse = sum.ln();
    row.iter_mut().for_each(|v| *v = (*v - max) - lse);
}

/// Log-softmax of `row` written to `out` (same length).
pub fn log_softmax(row: &[f32], out: &mut [f32]) {
    assert_eq!(row.len(), out.len(), "log_softmax: lengths differ");
    out.copy_from_slice(row);
    log_softmax_in_place(out);
}

/// Mean cross-entropy of `targets.len()` rows of logits (row-major) against class indices;
/// writes `dL/dlogits = (softmax − onehot) / rows` into `d_out`.
pub fn cross_entropy_loss_grad(logits: &[f32], targets: &[usize], d_out: &mut [f32]) -> f32 {
    let rows = targets.len();
    assert_eq!(
        logits.len(),
        d_out.len(),
        "cross_entropy_loss_grad: d_out length differs"
    );
    if rows == 0 {
        assert!(
            logits.is_empty(),
            "cross_entropy_loss_grad: logits without targets"
        );
        return 0.0;
    }
    assert_eq!(
        logits.len() % rows,
        0,
        "cross_entropy_loss_grad: logits not rows × classes"
    );
    let classes = logits.len() / rows;
    let inv = 1.0 / rows as f32;
    let mut sum = 0.0f64;
    for ((row, d), &t) in logits
        .chunks_exact(classes)
        .zip(d_out.chunks_exact_mut(classes))
        .zip(targets)
    {
        assert!(
            t < classes,
            "cross_entropy_loss_grad: target {t} ≥ {classes} classes"
        );
        d.copy_from_slice(row);
        log_softmax_in_place(d);
        sum -= f64::from(d[t]);
        for v in d.iter_mut() {
            *v = v.exp() * inv;
        }
        d[t] -= inv;
    }
    (sum / rows as f64) as f32
}

// ---------------------------------------------------------------------------------------------
// Layer-level building blocks (safe; they choose the kernel form by shape only)
// ---------------------------------------------------------------------------------------------

/// Grows `v` to at least `len` elements; never shrinks, so steady state allocates nothing.
fn grow(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// A growable buffer whose contents start on a 64-byte boundary, so that rows whose width is a
/// multiple of 16 are whole cache lines: vector loads and stores that straddle two lines cost
/// extra cycles, and the activations are the stores of the forward pass.
#[derive(Debug, Default)]
struct Buf {
    v: Vec<f32>,
}

/// A derived clone would copy the raw vector, whose new allocation may sit at another offset from
/// a cache line, and so shift the contents; this copies what `get` sees instead.
impl Clone for Buf {
    fn clone(&self) -> Self {
        let mut out = Buf::default();
        if let Some(len) = self.v.len().checked_sub(15) {
            out.reserve(len);
            out.get_mut(len).copy_from_slice(self.get(len));
        }
        out
    }
}

impl Buf {
    /// Room for `len` values. Contents survive only while the buffer does not grow, which is
    /// why every entry point reserves before it writes.
    fn reserve(&mut self, len: usize) {
        grow(&mut self.v, len + 15);
    }

    fn offset(&self) -> usize {
        self.v.as_ptr().align_offset(64).min(15)
    }

    fn get(&self, len: usize) -> &[f32] {
        let o = self.offset();
        &self.v[o..o + len]
    }

    fn get_mut(&mut self, len: usize) -> &mut [f32] {
        let o = self.offset();
        &mut self.v[o..o + len]
    }

    fn capacity(&self) -> usize {
        self.v.capacity()
    }
}

/// Narrow outputs (≤ 8) waste most of a vector register in the row-times-matrix form; there the
/// "tap" form computes four partial sums per output instead. The rule depends on the shape only,
/// so a given layer always sums in the same order.
fn use_tap(cols: usize, depth: usize) -> bool {
    cols <= 8 && depth > 0 && depth.is_multiple_of(4)
}

/// Fraction of 16-lane vector slots that `cols` columns fill.
fn lane_fill(cols: usize) -> f64 {
    cols as f64 / (16 * cols.div_ceil(16)) as f64
}

/// `y = act(x·W + b)` for one layer.
fn dense(
    kern: Kernel,
    layer: &Layer,
    x: &[f32],
    n: usize,
    y: &mut [f32],
    pack: &mut Vec<f32>,
    relu: bool,
) {
    let epi = if relu { Epi::Relu } else { Epi::Linear };
    if use_tap(layer.n_out, layer.n_in) {
        tap(
            kern,
            Tap {
                m: n,
                n: layer.n_out,
                k: layer.n_in,
                a: x,
                a_rs: layer.n_in,
                b: &layer.w,
                b_rs: layer.n_out,
                b_cs: 1,
                c: y,
                ldc: layer.n_out,
                bias: Some(&layer.b),
                epi,
            },
            pack,
        );
    } else {
        gemm(
            kern,
            Gemm {
                m: n,
                n: layer.n_out,
                k: layer.n_in,
                a: x,
                a_rs: layer.n_in,
                a_cs: 1,
                b: &layer.w,
                ldb: layer.n_out,
                c: y,
                ldc: layer.n_out,
                init: Init::Bias(&layer.b),
                epi,
            },
        );
    }
}

/// `dW += Xᵀ·dY`, in whichever orientation keeps the vector lanes fuller. Both orientations sum
/// over the rows in the same order starting from the old `dW`, so the result is the same.
#[allow(clippy::too_many_arguments)] // internal; mirrors the GEMM operands
fn weight_grad(
    kern: Kernel,
    x: &[f32],
    dy: &[f32],
    n: usize,
    k_in: usize,
    k_out: usize,
    dw: &mut [f32],
    dwt: &mut Buf,
) {
    if lane_fill(k_in) > lane_fill(k_out) {
        dwt.reserve(k_in * k_out);
        let t = dwt.get_mut(k_in * k_out);
        transpose(kern, dw, k_in, k_out, t);
        gemm(
            kern,
            Gemm {
                m: k_out,
                n: k_in,
                k: n,
                a: dy,
                a_rs: 1,
                a_cs: k_out,
                b: x,
                ldb: k_in,
                c: t,
                ldc: k_in,
                init: Init::Accumulate,
                epi: Epi::Linear,
            },
        );
        transpose(kern, t, k_out, k_in, dw);
    } else {
        gemm(
            kern,
            Gemm {
                m: k_in,
                n: k_out,
                k: n,
                a: x,
                a_rs: 1,
                a_cs: k_in,
                b: dy,
                ldb: k_out,
                c: dw,
                ldc: k_out,
                init: Init::Accumulate,
                epi: Epi::Linear,
            },
        );
    }
}

/// `dX = (dY·Wᵀ) ⊙ [mask > 0]` (no mask for the network input).
#[allow(clippy::too_many_arguments)] // internal; mirrors the GEMM operands
fn input_grad(
    kern: Kernel,
    layer: &Layer,
    dy: &[f32],
    n: usize,
    dx: &mut [f32],
    mask: Option<&[f32]>,
    wt: &mut Buf,
    pack: &mut Vec<f32>,
) {
    let (k_in, k_out) = (layer.n_in, layer.n_out);
    let epi = mask.map_or(Epi::Linear, Epi::Mask);
    if use_tap(k_in, k_out) {
        // Wᵀ is read in place through strides: B(p = output j, c = input i) = w[i·n_out + j].
        tap(
            kern,
            Tap {
                m: n,
                n: k_in,
                k: k_out,
                a: dy,
                a_rs: k_out,
                b: &layer.w,
                b_rs: 1,
                b_cs: k_out,
                c: dx,
                ldc: k_in,
                bias: None,
                epi,
            },
            pack,
        );
    } else {
        wt.reserve(k_in * k_out);
        let t = wt.get_mut(k_in * k_out);
        transpose(kern, &layer.w, k_in, k_out, t);
        gemm(
            kern,
            Gemm {
                m: n,
                n: k_in,
                k: k_out,
                a: dy,
                a_rs: k_out,
                a_cs: 1,
                b: t,
                ldb: k_in,
                c: dx,
                ldc: k_in,
                init: Init::Zero,
                epi,
            },
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Kernel interface: checked once here, then trusted by the SIMD code
// ---------------------------------------------------------------------------------------------

/// How the accumulators start.
#[derive(Clone, Copy)]
enum Init<'a> {
    Zero,
    /// one value per column
    Bias(&'a [f32]),
    /// from the current contents of C
    Accumulate,
}

/// What happens to an accumulator before it is stored.
#[derive(Clone, Copy)]
enum Epi<'a> {
    Linear,
    Relu,
    /// zero where the mask (same shape and row stride as C) is not > 0: the ReLU derivative
    Mask(&'a [f32]),
}

/// `C[m×n] = epi(init + Σ_p A[i,p]·B[p,j])` with `A[i,p] = a[i·a_rs + p·a_cs]`,
/// `B[p,j] = b[p·ldb + j]`, `C[i,j] = c[i·ldc + j]`; the sum runs over `p` in order, one fused
/// multiply-add per term, in every kernel.
struct Gemm<'a> {
    m: usize,
    n: usize,
    k: usize,
    a: &'a [f32],
    a_rs: usize,
    a_cs: usize,
    b: &'a [f32],
    ldb: usize,
    c: &'a mut [f32],
    ldc: usize,
    init: Init<'a>,
    epi: Epi<'a>,
}

/// `C[m×n] = epi(((s₀+s₁)+(s₂+s₃)) + bias)` where `s_t = Σ_q A[i,4q+t]·B[4q+t,j]` (in order of
/// `q`, fused): four interleaved partial sums per output, for outputs too few to fill a vector.
/// `A[i,p] = a[i·a_rs + p]`, `B[p,j] = b[p·b_rs + j·b_cs]`, `k % 4 == 0`, `n ≤ 8`.
struct Tap<'a> {
    m: usize,
    n: usize,
    k: usize,
    a: &'a [f32],
    a_rs: usize,
    b: &'a [f32],
    b_rs: usize,
    b_cs: usize,
    c: &'a mut [f32],
    ldc: usize,
    bias: Option<&'a [f32]>,
    epi: Epi<'a>,
}

/// One past the largest index a `rows × cols` view with strides `(rs, cs)` touches.
fn extent(rows: usize, cols: usize, rs: usize, cs: usize) -> usize {
    if rows == 0 || cols == 0 {
        return 0;
    }
    (rows - 1)
        .checked_mul(rs)
        .and_then(|x| (cols - 1).checked_mul(cs).and_then(|y| x.checked_add(y)))
        .and_then(|x| x.checked_add(1))
        .expect("matrix extent overflows usize")
}

impl Gemm<'_> {
    /// Every access the kernels make is inside these extents.
    fn check(&self) {
        assert!(self.ldc >= self.n, "gemm: C rows overlap");
        assert!(
            self.a.len() >= extent(self.m, self.k, self.a_rs, self.a_cs),
            "gemm: A too short"
        );
        assert!(
            self.b.len() >= extent(self.k, self.n, self.ldb, 1),
            "gemm: B too short"
        );
        let c_ext = extent(self.m, self.n, self.ldc, 1);
        assert!(self.c.len() >= c_ext, "gemm: C too short");
        if let Init::Bias(b) = self.init {
            assert!(b.len() >= self.n, "gemm: bias too short");
        }
        if let Epi::Mask(h) = self.epi {
            assert!(h.len() >= c_ext, "gemm: mask too short");
        }
    }
}

impl Tap<'_> {
    fn check(&self) {
        assert!(use_tap(self.n, self.k), "tap: unsupported shape");
        assert!(self.ldc >= self.n, "tap: C rows overlap");
        assert!(
            self.a.len() >= extent(self.m, self.k, self.a_rs, 1),
            "tap: A too short"
        );
        assert!(
            self.b.len() >= extent(self.k, self.n, self.b_rs, self.b_cs),
            "tap: B too short"
        );
        let c_ext = extent(self.m, self.n, self.ldc, 1);
        assert!(self.c.len() >= c_ext, "tap: C too short");
        if let Some(b) = self.bias {
            assert!(b.len() >= self.n, "tap: bias too short");
        }
        if let Epi::Mask(h) = self.epi {
            assert!(h.len() >= c_ext, "tap: mask too short");
        }
    }

    /// Groups of outputs per packed block: a multiple of 4 so a 128-bit lane holds one output.
    fn groups(&self) -> usize {
        if self.n <= 4 { 4 } else { 8 }
    }
}

/// The same ReLU as `max(0, v)` in the SIMD kernels (`0 > v ? 0 : v`), NaN passing through.
#[inline(always)]
fn relu(v: f32) -> f32 {
    if 0.0 > v { 0.0 } else { v }
}

#[inline(always)]
fn epilogue(v: f32, epi: Epi<'_>, idx: usize) -> f32 {
    match epi {
        Epi::Linear => v,
        Epi::Relu => relu(v),
        Epi::Mask(h) => {
            if h[idx] > 0.0 {
                v
            } else {
                0.0
            }
        }
    }
}

fn gemm(kern: Kernel, mut g: Gemm<'_>) {
    g.check();
    if g.m == 0 || g.n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    {
        if kern == Kernel::Avx512 && Kernel::Avx512.is_supported() {
            let raw = x86::RawGemm::new(&mut g);
            // SAFETY: `check` proved every index the kernel touches is in bounds of the slices
            // borrowed by `g` (which outlive the call), and the CPU supports AVX-512F.
            unsafe { x86::gemm_avx512(&raw) };
            return;
        }
        if kern == Kernel::Avx2 && Kernel::Avx2.is_supported() {
            let raw = x86::RawGemm::new(&mut g);
            // SAFETY: as above, with AVX2 and FMA supported.
            unsafe { x86::gemm_avx2(&raw) };
            return;
        }
    }
    let _ = kern;
    gemm_scalar(g);
}

/// The reference: each output's sum over `p` in order, one fused multiply-add per term. The row
/// of C is the accumulator and `j` the inner loop, so compilers can vectorise across outputs
/// (e.g. NEON on ARM) without changing any output's sequence of operations.
fn gemm_scalar(g: Gemm<'_>) {
    for i in 0..g.m {
        let row = &mut g.c[i * g.ldc..i * g.ldc + g.n];
        match g.init {
            Init::Zero => row.fill(0.0),
            Init::Bias(b) => row.copy_from_slice(&b[..g.n]),
            Init::Accumulate => {}
        }
        for p in 0..g.k {
            let a = g.a[i * g.a_rs + p * g.a_cs];
            let b = &g.b[p * g.ldb..p * g.ldb + g.n];
            for (c, &b) in row.iter_mut().zip(b) {
                *c = a.mul_add(b, *c);
            }
        }
        for (j, c) in row.iter_mut().enumerate() {
            *c = epilogue(*c, g.epi, i * g.ldc + j);
        }
    }
}

fn tap(kern: Kernel, mut t: Tap<'_>, pack: &mut Vec<f32>) {
    t.check();
    if t.m == 0 || t.n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    {
        let avx512 = kern == Kernel::Avx512 && Kernel::Avx512.is_supported();
        let avx2 = kern == Kernel::Avx2 && Kernel::Avx2.is_supported();
        if avx512 && t.b_cs == 1 && t.b_rs == t.n {
            // Row-major B (the forward case): the AVX-512 kernel shuffles it in registers.
            let b = t.b;
            let raw = x86::RawTap::new(&mut t, x86::TapB::Direct(b));
            // SAFETY: `check` proved the A, B, C, bias and mask accesses in bounds, B is
            // row-major k × n, and the CPU supports AVX-512F.
            unsafe { x86::tap_avx512(&raw) };
            return;
        }
        if avx2 && t.m <= 3 && t.n == 4 && t.b_cs == 1 && t.b_rs == 4 {
            // A few rows through a row-major 4-wide head (the per-step signals): rows 4q..4q+4
            // of B are already two vectors of the taps' layout, so packing would cost more
            // than the sums.
            let b = t.b;
            let raw = x86::RawTap::new(&mut t, x86::TapB::Direct(b));
            // SAFETY: `check` proved the A, B, C, bias and mask accesses in bounds, B is
            // row-major k × 4, and the CPU supports AVX2 and FMA.
            unsafe { x86::tap_avx2_direct4(&raw) };
            return;
        }
        if avx512 || avx2 {
            let packed = pack_taps(&t, pack);
            let raw = x86::RawTap::new(&mut t, x86::TapB::Packed(packed));
            if avx512 {
                // SAFETY: `check` proved the A, C, bias and mask accesses in bounds, `packed`
                // holds k/4 blocks of 4·groups floats, and the CPU supports AVX-512F.
                unsafe { x86::tap_avx512(&raw) };
            } else {
                // SAFETY: as above, with AVX2 and FMA supported.
                unsafe { x86::tap_avx2(&raw) };
            }
            return;
        }
    }
    let _ = (kern, pack);
    tap_scalar(t);
}

/// Lays B out as the SIMD tap kernels read it: per block of four taps `q`, per output `j` (padded
/// with zeros to `groups`), the four values `B[4q..4q+4, j]`.
fn pack_taps<'p>(t: &Tap<'_>, pack: &'p mut Vec<f32>) -> &'p [f32] {
    let groups = t.groups();
    let len = t.k * groups;
    grow(pack, len);
    let out = &mut pack[..len];
    if t.n == 4 && t.b_rs == 4 && t.b_cs == 1 {
        // Row-major and four wide (the forward pass of a 4-dimensional head, run once per layer
        // call): each block is the 4 × 4 block of rows 4q..4q+4 transposed, which fixed sizes
        // let the compiler do in registers instead of the strided loop below.
        for (block, src) in out.chunks_exact_mut(16).zip(t.b.chunks_exact(16)) {
            transpose4x4(src, block);
        }
        return out;
    }
    for (q, block) in out.chunks_exact_mut(4 * groups).enumerate() {
        let (used, pad) = block.split_at_mut(4 * t.n);
        for tt in 0..4 {
            let row = &t.b[(4 * q + tt) * t.b_rs..];
            for (j, taps) in used.chunks_exact_mut(4).enumerate() {
                taps[tt] = row[j * t.b_cs];
            }
        }
        pad.fill(0.0);
    }
    out
}

/// `dst = srcᵀ` for a row-major 4 × 4 block (16 floats); pure data movement.
#[inline]
fn transpose4x4(src: &[f32], dst: &mut [f32]) {
    assert!(
        src.len() >= 16 && dst.len() >= 16,
        "transpose4x4: too short"
    );
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: both slices hold 16 floats (asserted), and SSE is part of x86-64.
        unsafe {
            let r0 = _mm_loadu_ps(src.as_ptr());
            let r1 = _mm_loadu_ps(src.as_ptr().add(4));
            let r2 = _mm_loadu_ps(src.as_ptr().add(8));
            let r3 = _mm_loadu_ps(src.as_ptr().add(12));
            let (t0, t1) = (_mm_unpacklo_ps(r0, r1), _mm_unpacklo_ps(r2, r3));
            let (t2, t3) = (_mm_unpackhi_ps(r0, r1), _mm_unpackhi_ps(r2, r3));
            let d = dst.as_mut_ptr();
            _mm_storeu_ps(d, _mm_movelh_ps(t0, t1));
            _mm_storeu_ps(d.add(4), _mm_movehl_ps(t1, t0));
            _mm_storeu_ps(d.add(8), _mm_movelh_ps(t2, t3));
            _mm_storeu_ps(d.add(12), _mm_movehl_ps(t3, t2));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    for (j, col) in dst[..16].chunks_exact_mut(4).enumerate() {
        for (tt, v) in col.iter_mut().enumerate() {
            *v = src[4 * tt + j];
        }
    }
}

/// The reference for [`Tap`]: the same four partial sums and the same pairwise combination.
fn tap_scalar(t: Tap<'_>) {
    for i in 0..t.m {
        for j in 0..t.n {
            let mut s = [0.0f32; 4];
            for q in 0..t.k / 4 {
                for (tt, s) in s.iter_mut().enumerate() {
                    let p = 4 * q + tt;
                    *s = t.a[i * t.a_rs + p].mul_add(t.b[p * t.b_rs + j * t.b_cs], *s);
                }
            }
            let mut y = (s[0] + s[1]) + (s[2] + s[3]);
            if let Some(b) = t.bias {
                y += b[j];
            }
            let ci = i * t.ldc + j;
            t.c[ci] = epilogue(y, t.epi, ci);
        }
    }
}

/// `dst (cols × rows) = srcᵀ` for row-major `src (rows × cols)`; pure data movement.
fn transpose(kern: Kernel, src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    assert!(
        src.len() >= rows * cols && dst.len() >= rows * cols,
        "transpose: too short"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if kern == Kernel::Avx512 && Kernel::Avx512.is_supported() {
            // SAFETY: both slices hold rows·cols floats (checked above), distinct borrows do not
            // overlap, and the CPU has AVX-512F.
            unsafe { x86::transpose_avx512(src.as_ptr(), rows, cols, dst.as_mut_ptr()) };
            return;
        }
        if kern != Kernel::Scalar && Kernel::Avx2.is_supported() {
            // SAFETY: as above; the CPU has AVX.
            unsafe { x86::transpose_avx(src.as_ptr(), rows, cols, dst.as_mut_ptr(), 0, 0) };
            return;
        }
    }
    let _ = kern;
    for (r, row) in src[..rows * cols].chunks_exact(cols.max(1)).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            dst[c * rows + r] = v;
        }
    }
}

/// `db[j] += Σ_r dy[r·cols + j]`, rows in order (exact elementwise adds, so any width agrees).
fn add_rows(kern: Kernel, dy: &[f32], n: usize, cols: usize, db: &mut [f32]) {
    assert!(
        dy.len() >= n * cols && db.len() >= cols,
        "add_rows: too short"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if kern == Kernel::Avx512 && Kernel::Avx512.is_supported() {
            // SAFETY: the CPU supports AVX-512F; the body is safe code.
            unsafe { x86::add_rows_avx512(dy, n, cols, db) };
            return;
        }
        if kern == Kernel::Avx2 && Kernel::Avx2.is_supported() {
            // SAFETY: the CPU supports AVX2; the body is safe code.
            unsafe { x86::add_rows_avx2(dy, n, cols, db) };
            return;
        }
    }
    let _ = kern;
    add_rows_body(dy, n, cols, db);
}

#[inline(always)]
fn add_rows_body(dy: &[f32], n: usize, cols: usize, db: &mut [f32]) {
    if cols == 0 {
        return;
    }
    let db = &mut db[..cols];
    for row in dy[..n * cols].chunks_exact(cols) {
        for (d, &y) in db.iter_mut().zip(row) {
            *d += y;
        }
    }
}

/// Scalars of one Adam step, computed once per step.
#[derive(Clone, Copy)]
struct AdamConsts {
    wd: f32,
    one_minus_b1: f32,
    b2: f32,
    one_minus_b2: f32,
    eps: f32,
    neg_step: f32,
    /// `1/√(1−β₂ᵗ)`: PyTorch divides by `√(1−β₂ᵗ)`; multiplying saves a division per
    /// parameter (Adam is bound by divider throughput) for at most one ulp of difference.
    inv_bc2_sqrt: f32,
}

fn adam_update(
    kern: Kernel,
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    c: &AdamConsts,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if kern == Kernel::Avx512 && Kernel::Avx512.is_supported() {
            // SAFETY: the CPU supports AVX-512F; the body is safe code.
            unsafe { x86::adam_avx512(p, g, m, v, c) };
            return;
        }
        if kern == Kernel::Avx2 && Kernel::Avx2.is_supported() {
            // SAFETY: the CPU supports AVX2; the body is safe code.
            unsafe { x86::adam_avx2(p, g, m, v, c) };
            return;
        }
    }
    let _ = kern;
    adam_body(p, g, m, v, c);
}

/// What `torch.optim.Adam` does (single-tensor path), up to rounding; only exactly rounded
/// operations, so every vector width gives the same bits.
#[inline(always)]
fn adam_body(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &AdamConsts) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        let g = if c.wd != 0.0 { g + c.wd * *p } else { g };
        *m += c.one_minus_b1 * (g - *m);
        *v = *v * c.b2 + c.one_minus_b2 * g * g;
        let denom = v.sqrt() * c.inv_bc2_sqrt + c.eps;
        *p += c.neg_step * (*m / denom);
    }
}

// ---------------------------------------------------------------------------------------------
// x86-64 kernels
// ---------------------------------------------------------------------------------------------

#[cfg(target_arch = "x86_64")]
#[allow(clippy::needless_range_loop)] // register blocks index several arrays with one counter
mod x86 {
    use super::{AdamConsts, Epi, Gemm, Init, Tap};
    use std::arch::x86_64::*;

    #[derive(Clone, Copy)]
    pub(super) enum RawInit {
        Zero,
        Bias(*const f32),
        Accumulate,
    }

    #[derive(Clone, Copy)]
    pub(super) enum RawEpi {
        Linear,
        Relu,
        Mask(*const f32),
    }

    impl RawEpi {
        fn new(e: Epi<'_>) -> Self {
            match e {
                Epi::Linear => RawEpi::Linear,
                Epi::Relu => RawEpi::Relu,
                Epi::Mask(h) => RawEpi::Mask(h.as_ptr()),
            }
        }
    }

    /// [`Gemm`] as pointers, once its extents have been checked.
    pub(super) struct RawGemm {
        m: usize,
        n: usize,
        k: usize,
        a: *const f32,
        a_rs: usize,
        a_cs: usize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        init: RawInit,
        epi: RawEpi,
    }

    impl RawGemm {
        pub(super) fn new(g: &mut Gemm<'_>) -> Self {
            RawGemm {
                m: g.m,
                n: g.n,
                k: g.k,
                a: g.a.as_ptr(),
                a_rs: g.a_rs,
                a_cs: g.a_cs,
                b: g.b.as_ptr(),
                ldb: g.ldb,
                c: g.c.as_mut_ptr(),
                ldc: g.ldc,
                init: match g.init {
                    Init::Zero => RawInit::Zero,
                    Init::Bias(b) => RawInit::Bias(b.as_ptr()),
                    Init::Accumulate => RawInit::Accumulate,
                },
                epi: RawEpi::new(g.epi),
            }
        }
    }

    /// [`Tap`] as pointers, with B already packed.
    /// Where the tap kernels read B.
    pub(super) enum TapB<'a> {
        /// laid out by `pack_taps`
        Packed(&'a [f32]),
        /// row-major `k × n`
        Direct(&'a [f32]),
    }

    pub(super) struct RawTap {
        m: usize,
        n: usize,
        /// blocks of four taps (k / 4)
        q: usize,
        groups: usize,
        a: *const f32,
        a_rs: usize,
        /// packed B, or row-major B when `direct`
        pack: *const f32,
        direct: bool,
        c: *mut f32,
        ldc: usize,
        bias: Option<*const f32>,
        epi: RawEpi,
    }

    impl RawTap {
        pub(super) fn new(t: &mut Tap<'_>, b: TapB<'_>) -> Self {
            let groups = t.groups();
            let (packed, direct) = match b {
                TapB::Packed(p) => {
                    assert!(p.len() >= t.k * groups, "tap: pack too short");
                    (p, false)
                }
                TapB::Direct(b) => {
                    assert!(b.len() >= t.k * t.n, "tap: B too short");
                    (b, true)
                }
            };
            RawTap {
                direct,
                m: t.m,
                n: t.n,
                q: t.k / 4,
                groups,
                a: t.a.as_ptr(),
                a_rs: t.a_rs,
                pack: packed.as_ptr(),
                c: t.c.as_mut_ptr(),
                ldc: t.ldc,
                bias: t.bias.map(<[f32]>::as_ptr),
                epi: RawEpi::new(t.epi),
            }
        }
    }

    /// Calls `$f::<consts>($args)` for the listed constant tuples (monomorphised variants).
    macro_rules! pick {
        ($f:ident, $sel:expr, $args:tt, [$(($($c:literal),+)),+ $(,)?]) => {
            match $sel {
                $( ($($c),+) => $f::<$($c),+> $args, )+
                _ => unreachable!("no kernel variant for this block"),
            }
        };
    }

    // ---- AVX-512 GEMM: blocks of MR rows × NV vectors of 16 columns, the last vector masked ----

    /// # Safety
    /// Every access implied by `g` (see `Gemm::check`) is in bounds, `g.c` is writable and does
    /// not alias the other operands, and the CPU supports AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn gemm_avx512(g: &RawGemm) {
        // SAFETY: forwarded unchanged.
        unsafe { gemm_avx512_panel(g) }
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn gemm_avx512_panel(g: &RawGemm) {
        let mut j = 0;
        while j < g.n {
            let cols = (g.n - j).min(64);
            let nv = cols.div_ceil(16);
            let tail = cols - 16 * (nv - 1);
            let last = low_lanes(tail);
            // Narrow blocks get more rows so enough independent FMA chains hide the latency.
            let tall = if nv <= 2 { 12 } else { 6 };
            let mut i = 0;
            while i < g.m {
                let left = g.m - i;
                let mr = if left >= tall { tall } else { left.min(6) };
                // SAFETY: rows i..i+mr ≤ m and columns j..j+cols ≤ n, within the caller's extents.
                unsafe {
                    pick! {
                        micro512, (mr, nv), (g, i, j, last),
                        [
                            (1, 1), (2, 1), (3, 1), (4, 1), (5, 1), (6, 1), (12, 1), (1, 2),
                            (2, 2), (3, 2), (4, 2), (5, 2), (6, 2), (12, 2), (1, 3), (2, 3),
                            (3, 3), (4, 3), (5, 3), (6, 3), (1, 4), (2, 4), (3, 4), (4, 4),
                            (5, 4), (6, 4),
                        ]
                    }
                };
                i += mr;
            }
            j += cols;
        }
    }

    /// # Safety
    /// Rows `i..i+MR` of A and C and columns `j..j+16·NV` of B, C, bias and mask (lanes not in
    /// `last` excepted on the final vector) are in bounds; AVX-512F is available.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn micro512<const MR: usize, const NV: usize>(
        g: &RawGemm,
        i: usize,
        j: usize,
        last: __mmask16,
    ) {
        let mut masks = [0xFFFFu16; NV];
        masks[NV - 1] = last;
        let zero = _mm512_setzero_ps();
        let mut acc = [[zero; NV]; MR];
        // SAFETY: all pointers below stay inside the extents the caller guarantees; masked-off
        // lanes are neither read nor written.
        unsafe {
            let c0 = g.c.add(i * g.ldc + j);
            match g.init {
                RawInit::Zero => {}
                RawInit::Bias(bias) => {
                    for v in 0..NV {
                        let bv = _mm512_maskz_loadu_ps(masks[v], bias.add(j + 16 * v));
                        for r in 0..MR {
                            acc[r][v] = bv;
                        }
                    }
                }
                RawInit::Accumulate => {
                    for r in 0..MR {
                        for v in 0..NV {
                            acc[r][v] = _mm512_maskz_loadu_ps(masks[v], c0.add(r * g.ldc + 16 * v));
                        }
                    }
                }
            }
            for p in 0..g.k {
                let ap = g.a.add(i * g.a_rs + p * g.a_cs);
                let bp = g.b.add(p * g.ldb + j);
                let mut bv = [zero; NV];
                for v in 0..NV {
                    bv[v] = _mm512_maskz_loadu_ps(masks[v], bp.add(16 * v));
                }
                for r in 0..MR {
                    let av = _mm512_set1_ps(*ap.add(r * g.a_rs));
                    for v in 0..NV {
                        acc[r][v] = _mm512_fmadd_ps(av, bv[v], acc[r][v]);
                    }
                }
            }
            for r in 0..MR {
                for v in 0..NV {
                    let mut y = acc[r][v];
                    match g.epi {
                        RawEpi::Linear => {}
                        RawEpi::Relu => y = _mm512_max_ps(zero, y),
                        RawEpi::Mask(h) => {
                            let hv = _mm512_maskz_loadu_ps(
                                masks[v],
                                h.add((i + r) * g.ldc + j + 16 * v),
                            );
                            let keep = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(hv, zero);
                            y = _mm512_maskz_mov_ps(keep, y);
                        }
                    }
                    _mm512_mask_storeu_ps(c0.add(r * g.ldc + 16 * v), masks[v], y);
                }
            }
        }
    }

    // ---- AVX2 GEMM: blocks of MR rows × NV vectors of 8 columns; FULL = no tail on the last ----

    /// Eight set lanes then eight clear ones: `[8 - t..]` is the mask of the first `t` lanes.
    static TAIL_MASK: [i32; 16] = [-1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0];

    /// # Safety
    /// As [`gemm_avx512`], with AVX2 and FMA available instead.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_avx2(g: &RawGemm) {
        // A block's sums are chains of dependent FMAs, one per accumulator, so a block needs
        // about eight accumulators to keep both FMA pipes busy through the FMA latency. Batches
        // of 4+ rows get them from 6 rows × 2 vectors; the one-to-three-row calls of the
        // per-step signals take them from wider column blocks instead (1 × 8, 2 × 4, 3 × 3
        // vectors; 3 × 4 would need more than the 16 ymm registers).
        // Each output's sum is the same sequence whatever the block, so the bits do not change.
        let (mr_max, width) = match g.m {
            1 => (1, 64),
            2 => (2, 32),
            3 => (3, 24),
            _ => (6, 16),
        };
        let mut j = 0;
        while j < g.n {
            let cols = (g.n - j).min(width);
            let nv = cols.div_ceil(8);
            let tail = cols - 8 * (nv - 1);
            let full = tail == 8;
            // SAFETY: 8 - tail ∈ 0..8, so eight i32 from there stay inside the 16-entry table.
            let tmask = unsafe { _mm256_loadu_si256(TAIL_MASK[8 - tail..].as_ptr().cast()) };
            let mut i = 0;
            while i < g.m {
                let mr = (g.m - i).min(mr_max);
                // SAFETY: rows i..i+mr ≤ m and columns j..j+cols ≤ n, within the caller's extents.
                unsafe {
                    pick! {
                        micro256, (mr, nv, full), (g, i, j, tmask),
                        [
                            (1, 1, true), (2, 1, true), (3, 1, true), (4, 1, true), (5, 1, true),
                            (6, 1, true), (1, 1, false), (2, 1, false), (3, 1, false),
                            (4, 1, false), (5, 1, false), (6, 1, false), (1, 2, true),
                            (2, 2, true), (3, 2, true), (4, 2, true), (5, 2, true), (6, 2, true),
                            (1, 2, false), (2, 2, false), (3, 2, false), (4, 2, false),
                            (5, 2, false), (6, 2, false),
                            (1, 3, true), (1, 3, false), (1, 4, true), (1, 4, false),
                            (1, 5, true), (1, 5, false), (1, 6, true), (1, 6, false),
                            (1, 7, true), (1, 7, false), (1, 8, true), (1, 8, false),
                            (2, 3, true), (2, 3, false), (2, 4, true), (2, 4, false),
                            (3, 3, true), (3, 3, false), (3, 4, true), (3, 4, false),
                        ]
                    }
                };
                i += mr;
            }
            j += cols;
        }
    }

    /// # Safety
    /// Rows `i..i+MR` of A and C and columns `j..j+8·NV` of B, C, bias and mask (only the lanes
    /// in `tmask` on the last vector unless FULL) are in bounds; AVX2 and FMA are available.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn micro256<const MR: usize, const NV: usize, const FULL: bool>(
        g: &RawGemm,
        i: usize,
        j: usize,
        tmask: __m256i,
    ) {
        // Both macros are used inside the `unsafe` block below, with in-bounds vector starts; the
        // masked forms touch only the lanes of `tmask`.
        macro_rules! load {
            ($v:expr, $p:expr) => {
                if !FULL && $v + 1 == NV {
                    _mm256_maskload_ps($p, tmask)
                } else {
                    _mm256_loadu_ps($p)
                }
            };
        }
        macro_rules! store {
            ($v:expr, $p:expr, $x:expr) => {
                if !FULL && $v + 1 == NV {
                    _mm256_maskstore_ps($p, tmask, $x)
                } else {
                    _mm256_storeu_ps($p, $x)
                }
            };
        }
        let zero = _mm256_setzero_ps();
        let mut acc = [[zero; NV]; MR];
        // SAFETY: all pointers below stay inside the extents the caller guarantees.
        unsafe {
            let c0 = g.c.add(i * g.ldc + j);
            match g.init {
                RawInit::Zero => {}
                RawInit::Bias(bias) => {
                    for v in 0..NV {
                        let bv = load!(v, bias.add(j + 8 * v));
                        for r in 0..MR {
                            acc[r][v] = bv;
                        }
                    }
                }
                RawInit::Accumulate => {
                    for r in 0..MR {
                        for v in 0..NV {
                            acc[r][v] = load!(v, c0.add(r * g.ldc + 8 * v));
                        }
                    }
                }
            }
            for p in 0..g.k {
                let ap = g.a.add(i * g.a_rs + p * g.a_cs);
                let bp = g.b.add(p * g.ldb + j);
                let mut bv = [zero; NV];
                for v in 0..NV {
                    bv[v] = load!(v, bp.add(8 * v));
                }
                for r in 0..MR {
                    let av = _mm256_set1_ps(*ap.add(r * g.a_rs));
                    for v in 0..NV {
                        acc[r][v] = _mm256_fmadd_ps(av, bv[v], acc[r][v]);
                    }
                }
            }
            for r in 0..MR {
                for v in 0..NV {
                    let mut y = acc[r][v];
                    match g.epi {
                        RawEpi::Linear => {}
                        RawEpi::Relu => y = _mm256_max_ps(zero, y),
                        RawEpi::Mask(h) => {
                            let hv = load!(v, h.add((i + r) * g.ldc + j + 8 * v));
                            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(hv, zero);
                            y = _mm256_and_ps(y, keep);
                        }
                    }
                    store!(v, c0.add(r * g.ldc + 8 * v), y);
                }
            }
        }
    }

    // ---- Tap kernels: a 128-bit lane holds the four partial sums of one output ----

    /// Mask of the first `lanes` of 16 (all of them from 16 on).
    fn low_lanes(lanes: usize) -> __mmask16 {
        if lanes >= 16 {
            0xFFFF
        } else {
            (1u16 << lanes) - 1
        }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    fn zero_i() -> __m512i {
        _mm512_setzero_si512()
    }

    /// # Safety
    /// Rows `0..m` of A (k = 4·q floats each), the packed B (`q · 4 · groups` floats), rows of C
    /// and mask (`n` floats each) and `n` biases are in bounds; AVX-512F is available.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn tap_avx512(t: &RawTap) {
        let ng = t.groups / 4;
        let mut i = 0;
        while i < t.m {
            let r = (t.m - i).min(8);
            // SAFETY: rows i..i+r ≤ m, within the caller's extents.
            unsafe {
                pick! {
                    tap512, (r, ng, t.direct), (t, i),
                    [
                        (1, 1, false), (2, 1, false), (3, 1, false), (4, 1, false),
                        (5, 1, false), (6, 1, false), (7, 1, false), (8, 1, false),
                        (1, 2, false), (2, 2, false), (3, 2, false), (4, 2, false),
                        (5, 2, false), (6, 2, false), (7, 2, false), (8, 2, false), (1, 1, true),
                        (2, 1, true), (3, 1, true), (4, 1, true), (5, 1, true), (6, 1, true),
                        (7, 1, true), (8, 1, true), (1, 2, true), (2, 2, true), (3, 2, true),
                        (4, 2, true), (5, 2, true), (6, 2, true), (7, 2, true), (8, 2, true),
                    ]
                }
            };
            i += r;
        }
    }

    /// # Safety
    /// As [`tap_avx512`], for rows `i..i+R`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tap512<const R: usize, const NG: usize, const DIRECT: bool>(t: &RawTap, i: usize) {
        let zero = _mm512_setzero_ps();
        let mut acc = [[zero; NG]; R];
        // DIRECT: the 4·n floats of rows 4q..4q+4 of B are loaded as they lie and shuffled so
        // that lane (g, t) of vector gi holds B[4q + t, 4·gi + g] (zero past n), which is what
        // `pack_taps` would have written.
        let n = t.n;
        let mut idx = [zero_i(); 2];
        let mut vmask = [0u16; 2];
        for gi in 0..NG {
            let mut lanes = [0i32; 16];
            for (l, lane) in lanes.iter_mut().enumerate() {
                let g = 4 * gi + l / 4;
                if g < n {
                    *lane = ((l % 4) * n + g) as i32;
                    vmask[gi] |= 1 << l;
                }
            }
            // SAFETY: reads the 16 i32 of a local array.
            idx[gi] = unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) };
        }
        let span = 4 * n;
        let lmask0 = low_lanes(span);
        let lmask1 = low_lanes(span.saturating_sub(16));
        // SAFETY: every pointer below is inside the extents the caller guarantees; masked-off
        // lanes are neither read nor written.
        unsafe {
            for q in 0..t.q {
                let mut w = [zero; NG];
                if DIRECT {
                    let src = t.pack.add(q * span);
                    let s0 = _mm512_maskz_loadu_ps(lmask0, src);
                    if NG == 1 {
                        w[0] = _mm512_maskz_permutexvar_ps(vmask[0], idx[0], s0);
                    } else {
                        let s1 = _mm512_maskz_loadu_ps(lmask1, src.add(16));
                        for gi in 0..NG {
                            w[gi] = _mm512_maskz_permutex2var_ps(vmask[gi], s0, idx[gi], s1);
                        }
                    }
                } else {
                    let wp = t.pack.add(q * 16 * NG);
                    for gi in 0..NG {
                        w[gi] = _mm512_loadu_ps(wp.add(16 * gi));
                    }
                }
                for r in 0..R {
                    let x4 = _mm_loadu_ps(t.a.add((i + r) * t.a_rs + 4 * q));
                    let xv = _mm512_broadcast_f32x4(x4);
                    for gi in 0..NG {
                        acc[r][gi] = _mm512_fmadd_ps(xv, w[gi], acc[r][gi]);
                    }
                }
            }
            let nmask: __mmask16 = (1u16 << t.n) - 1;
            let idx = _mm512_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28, 0, 0, 0, 0, 0, 0, 0, 0);
            let bias = match t.bias {
                Some(b) => _mm512_maskz_loadu_ps(nmask, b),
                None => zero,
            };
            for r in 0..R {
                let mut s = [zero; 2];
                for gi in 0..NG {
                    let a = acc[r][gi];
                    let s1 = _mm512_add_ps(a, _mm512_permute_ps::<0xB1>(a));
                    s[gi] = _mm512_add_ps(s1, _mm512_permute_ps::<0x4E>(s1));
                }
                let mut y = _mm512_permutex2var_ps(s[0], idx, s[1]);
                if t.bias.is_some() {
                    y = _mm512_add_ps(y, bias);
                }
                let row = (i + r) * t.ldc;
                match t.epi {
                    RawEpi::Linear => {}
                    RawEpi::Relu => y = _mm512_max_ps(zero, y),
                    RawEpi::Mask(h) => {
                        let hv = _mm512_maskz_loadu_ps(nmask, h.add(row));
                        let keep = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(hv, zero);
                        y = _mm512_maskz_mov_ps(keep, y);
                    }
                }
                _mm512_mask_storeu_ps(t.c.add(row), nmask, y);
            }
        }
    }

    /// # Safety
    /// As [`tap_avx512`], with AVX2 and FMA available instead.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tap_avx2(t: &RawTap) {
        let nv = t.groups / 2;
        let rmax = 8 / nv;
        let mut i = 0;
        while i < t.m {
            let r = (t.m - i).min(rmax);
            // SAFETY: rows i..i+r ≤ m, within the caller's extents.
            unsafe {
                pick!(
                    tap256,
                    (r, nv),
                    (t, i),
                    [(1, 2), (2, 2), (3, 2), (4, 2), (1, 4), (2, 4),]
                )
            };
            i += r;
        }
    }

    /// # Safety
    /// As [`tap_avx512`], for rows `i..i+R`, with AVX2 and FMA available.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tap256<const R: usize, const NV: usize>(t: &RawTap, i: usize) {
        let zero = _mm256_setzero_ps();
        let mut acc = [[zero; NV]; R];
        // SAFETY: every pointer below is inside the extents the caller guarantees.
        unsafe {
            for q in 0..t.q {
                let wp = t.pack.add(q * 8 * NV);
                let mut w = [zero; NV];
                for v in 0..NV {
                    w[v] = _mm256_loadu_ps(wp.add(8 * v));
                }
                for r in 0..R {
                    let x4 = _mm_loadu_ps(t.a.add((i + r) * t.a_rs + 4 * q));
                    let xv = _mm256_set_m128(x4, x4);
                    for v in 0..NV {
                        acc[r][v] = _mm256_fmadd_ps(xv, w[v], acc[r][v]);
                    }
                }
            }
            for r in 0..R {
                let mut sums = [0.0f32; 8];
                for v in 0..NV {
                    let a = acc[r][v];
                    let s1 = _mm256_add_ps(a, _mm256_permute_ps::<0xB1>(a));
                    let s2 = _mm256_add_ps(s1, _mm256_permute_ps::<0x4E>(s1));
                    let mut lanes = [0.0f32; 8];
                    _mm256_storeu_ps(lanes.as_mut_ptr(), s2);
                    sums[2 * v] = lanes[0];
                    sums[2 * v + 1] = lanes[4];
                }
                let row = (i + r) * t.ldc;
                for o in 0..t.n {
                    tap_store(t, row + o, o, sums[o]);
                }
            }
        }
    }

    /// # Safety
    /// As [`tap_avx2`], with B row-major `k × 4` (`t.direct`) and `t.n == 4`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tap_avx2_direct4(t: &RawTap) {
        // Lanes (tap t, output j): `lo` holds t = 0, 1 and `hi` t = 2, 3, which is how rows
        // 4q..4q+4 of a 4-wide row-major B lie in memory; the inputs are broadcast to match.
        let lo_idx = _mm256_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1);
        let hi_idx = _mm256_setr_epi32(2, 2, 2, 2, 3, 3, 3, 3);
        for i in 0..t.m {
            let (mut lo, mut hi) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            // SAFETY: row i of A holds 4·q floats, B 16·q, and C's row and mask `n` = 4 each.
            unsafe {
                let x = t.a.add(i * t.a_rs);
                for q in 0..t.q {
                    let x4 = _mm256_castps128_ps256(_mm_loadu_ps(x.add(4 * q)));
                    let b = t.pack.add(16 * q);
                    let (xl, xh) = (
                        _mm256_permutevar8x32_ps(x4, lo_idx),
                        _mm256_permutevar8x32_ps(x4, hi_idx),
                    );
                    lo = _mm256_fmadd_ps(xl, _mm256_loadu_ps(b), lo);
                    hi = _mm256_fmadd_ps(xh, _mm256_loadu_ps(b.add(8)), hi);
                }
                let (mut l, mut h) = ([0.0f32; 8], [0.0f32; 8]);
                _mm256_storeu_ps(l.as_mut_ptr(), lo);
                _mm256_storeu_ps(h.as_mut_ptr(), hi);
                let row = i * t.ldc;
                for o in 0..4 {
                    tap_store(t, row + o, o, (l[o] + l[4 + o]) + (h[o] + h[4 + o]));
                }
            }
        }
    }

    /// Output `o` of a tap row from its combined partial sums: bias, epilogue, store at `ci`.
    ///
    /// # Safety
    /// `ci` is inside C (and the mask), and `o` inside the bias.
    #[inline(always)]
    unsafe fn tap_store(t: &RawTap, ci: usize, o: usize, mut y: f32) {
        // SAFETY: forwarded from the caller.
        unsafe {
            if let Some(b) = t.bias {
                y += *b.add(o);
            }
            y = match t.epi {
                RawEpi::Linear => y,
                RawEpi::Relu => super::relu(y),
                RawEpi::Mask(h) => {
                    if *h.add(ci) > 0.0 {
                        y
                    } else {
                        0.0
                    }
                }
            };
            *t.c.add(ci) = y;
        }
    }

    // ---- Transpose: 8×8 blocks in registers, scalar edges ----

    /// 16×16 blocks in zmm registers (four rounds of 16 shuffles), the rest as [`transpose_avx`].
    ///
    /// # Safety
    /// `src` and `dst` hold `rows · cols` floats each, do not overlap, and the CPU has AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn transpose_avx512(
        src: *const f32,
        rows: usize,
        cols: usize,
        dst: *mut f32,
    ) {
        let r16 = rows / 16 * 16;
        let c16 = cols / 16 * 16;
        // SAFETY: every index is < rows·cols by the loop bounds.
        unsafe {
            for r0 in (0..r16).step_by(16) {
                for c0 in (0..c16).step_by(16) {
                    let mut r = [_mm512_setzero_ps(); 16];
                    for k in 0..16 {
                        r[k] = _mm512_loadu_ps(src.add((r0 + k) * cols + c0));
                    }
                    // Within each 128-bit lane: pairs of rows, then 4×4 blocks (u[4g + c] holds
                    // column 4·lane + c of rows 4g..4g+4).
                    let mut t = r;
                    for i in 0..8 {
                        t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
                        t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
                    }
                    let mut u = t;
                    for g in 0..4 {
                        let (a, b, c, d) = (
                            _mm512_castps_pd(t[4 * g]),
                            _mm512_castps_pd(t[4 * g + 1]),
                            _mm512_castps_pd(t[4 * g + 2]),
                            _mm512_castps_pd(t[4 * g + 3]),
                        );
                        u[4 * g] = _mm512_castpd_ps(_mm512_unpacklo_pd(a, c));
                        u[4 * g + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a, c));
                        u[4 * g + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(b, d));
                        u[4 * g + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(b, d));
                    }
                    // Then a 4×4 transpose of 128-bit lanes across u[c], u[4 + c], u[8 + c],
                    // u[12 + c]: output row 4·lane + c.
                    for c in 0..4 {
                        let v0 = _mm512_shuffle_f32x4::<0x88>(u[c], u[4 + c]);
                        let v1 = _mm512_shuffle_f32x4::<0xDD>(u[c], u[4 + c]);
                        let v2 = _mm512_shuffle_f32x4::<0x88>(u[8 + c], u[12 + c]);
                        let v3 = _mm512_shuffle_f32x4::<0xDD>(u[8 + c], u[12 + c]);
                        let out = [
                            _mm512_shuffle_f32x4::<0x88>(v0, v2),
                            _mm512_shuffle_f32x4::<0x88>(v1, v3),
                            _mm512_shuffle_f32x4::<0xDD>(v0, v2),
                            _mm512_shuffle_f32x4::<0xDD>(v1, v3),
                        ];
                        for (lane, o) in out.into_iter().enumerate() {
                            _mm512_storeu_ps(dst.add((c0 + 4 * lane + c) * rows + r0), o);
                        }
                    }
                }
            }
            transpose_avx(src, rows, cols, dst, r16, c16);
        }
    }

    /// 8×8 blocks in ymm registers, 4×4 in xmm, scalar edges; the `[0, done_r) × [0, done_c)`
    /// corner (a multiple of 8 each way) is already written.
    ///
    /// # Safety
    /// `src` and `dst` hold `rows · cols` floats each, do not overlap, and the CPU has AVX.
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn transpose_avx(
        src: *const f32,
        rows: usize,
        cols: usize,
        dst: *mut f32,
        done_r: usize,
        done_c: usize,
    ) {
        let rb = rows / 8 * 8;
        let cb = cols / 8 * 8;
        // SAFETY: every index is < rows·cols by the loop bounds.
        unsafe {
            for r0 in (0..rb).step_by(8) {
                // Rows already done up to done_c start their 8×8 blocks there.
                let c_from = if r0 < done_r { done_c } else { 0 };
                for c0 in (c_from..cb).step_by(8) {
                    let mut v = [_mm256_setzero_ps(); 8];
                    for k in 0..8 {
                        v[k] = _mm256_loadu_ps(src.add((r0 + k) * cols + c0));
                    }
                    let t0 = _mm256_unpacklo_ps(v[0], v[1]);
                    let t1 = _mm256_unpackhi_ps(v[0], v[1]);
                    let t2 = _mm256_unpacklo_ps(v[2], v[3]);
                    let t3 = _mm256_unpackhi_ps(v[2], v[3]);
                    let t4 = _mm256_unpacklo_ps(v[4], v[5]);
                    let t5 = _mm256_unpackhi_ps(v[4], v[5]);
                    let t6 = _mm256_unpacklo_ps(v[6], v[7]);
                    let t7 = _mm256_unpackhi_ps(v[6], v[7]);
                    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
                    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
                    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
                    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
                    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
                    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
                    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
                    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
                    let o = [
                        _mm256_permute2f128_ps::<0x20>(u0, u4),
                        _mm256_permute2f128_ps::<0x20>(u1, u5),
                        _mm256_permute2f128_ps::<0x20>(u2, u6),
                        _mm256_permute2f128_ps::<0x20>(u3, u7),
                        _mm256_permute2f128_ps::<0x31>(u0, u4),
                        _mm256_permute2f128_ps::<0x31>(u1, u5),
                        _mm256_permute2f128_ps::<0x31>(u2, u6),
                        _mm256_permute2f128_ps::<0x31>(u3, u7),
                    ];
                    for k in 0..8 {
                        _mm256_storeu_ps(dst.add((c0 + k) * rows + r0), o[k]);
                    }
                }
            }
            // Narrow matrices (a 4-wide output layer) are mostly edge: 4×4 blocks there.
            let r4 = rows / 4 * 4;
            let c4 = cols / 4 * 4;
            for r0 in (0..r4).step_by(4) {
                let c_from = if r0 < rb { cb } else { 0 };
                for c0 in (c_from..c4).step_by(4) {
                    let a = _mm_loadu_ps(src.add(r0 * cols + c0));
                    let b = _mm_loadu_ps(src.add((r0 + 1) * cols + c0));
                    let c = _mm_loadu_ps(src.add((r0 + 2) * cols + c0));
                    let d = _mm_loadu_ps(src.add((r0 + 3) * cols + c0));
                    let t0 = _mm_unpacklo_ps(a, b);
                    let t1 = _mm_unpacklo_ps(c, d);
                    let t2 = _mm_unpackhi_ps(a, b);
                    let t3 = _mm_unpackhi_ps(c, d);
                    _mm_storeu_ps(dst.add(c0 * rows + r0), _mm_movelh_ps(t0, t1));
                    _mm_storeu_ps(dst.add((c0 + 1) * rows + r0), _mm_movehl_ps(t1, t0));
                    _mm_storeu_ps(dst.add((c0 + 2) * rows + r0), _mm_movelh_ps(t2, t3));
                    _mm_storeu_ps(dst.add((c0 + 3) * rows + r0), _mm_movehl_ps(t3, t2));
                }
            }
            // Edges: the columns right of c4 (if any), then the rows below r4.
            if c4 < cols {
                for r in 0..r4 {
                    for c in c4..cols {
                        *dst.add(c * rows + r) = *src.add(r * cols + c);
                    }
                }
            }
            for r in r4..rows {
                for c in 0..cols {
                    *dst.add(c * rows + r) = *src.add(r * cols + c);
                }
            }
        }
    }

    // ---- Elementwise loops, compiled with wider vectors; the same exact operations ----

    /// The same adds as `add_rows_body`, with the column sums held in registers.
    ///
    /// # Safety
    /// `dy` holds `n · cols` floats, `db` at least `cols`, and the CPU supports AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn add_rows_avx512(dy: &[f32], n: usize, cols: usize, db: &mut [f32]) {
        let (dy, db) = (dy.as_ptr(), db.as_mut_ptr());
        let mut j = 0;
        while j < cols {
            let w = (cols - j).min(64);
            let nv = w.div_ceil(16);
            let mut masks = [0u16; 4];
            for (v, m) in masks.iter_mut().enumerate().take(nv) {
                *m = low_lanes(w - 16 * v);
            }
            // SAFETY: lanes past `cols` are masked off; rows stay below n.
            unsafe {
                let mut acc = [_mm512_setzero_ps(); 4];
                for v in 0..nv {
                    acc[v] = _mm512_maskz_loadu_ps(masks[v], db.add(j + 16 * v));
                }
                for r in 0..n {
                    let row = dy.add(r * cols + j);
                    for v in 0..nv {
                        let y = _mm512_maskz_loadu_ps(masks[v], row.add(16 * v));
                        acc[v] = _mm512_add_ps(acc[v], y);
                    }
                }
                for v in 0..nv {
                    _mm512_mask_storeu_ps(db.add(j + 16 * v), masks[v], acc[v]);
                }
            }
            j += w;
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn add_rows_avx2(dy: &[f32], n: usize, cols: usize, db: &mut [f32]) {
        super::add_rows_body(dy, n, cols, db);
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn adam_avx512(
        p: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        c: &AdamConsts,
    ) {
        super::adam_body(p, g, m, v, c);
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn adam_avx2(
        p: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        c: &AdamConsts,
    ) {
        super::adam_body(p, g, m, v, c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(len: usize, seed: u32) -> Vec<f32> {
        // A cheap deterministic spread of values in [-1, 1), with some exact zeros.
        (0..len)
            .map(|i| {
                let h = (i as u32)
                    .wrapping_mul(2_654_435_761)
                    .wrapping_add(seed.wrapping_mul(97));
                if h.is_multiple_of(11) {
                    0.0
                } else {
                    (h >> 8) as f32 / (1u32 << 23) as f32 - 1.0
                }
            })
            .collect()
    }

    #[test]
    fn transpose_matches_scalar() {
        for &(rows, cols) in &[
            (1, 1),
            (8, 8),
            (64, 64),
            (13, 17),
            (16, 3),
            (64, 4),
            (9, 70),
            (32, 48),
            (33, 17),
            (70, 9),
            (16, 16),
            (48, 20),
        ] {
            let src = data(rows * cols, 3);
            let mut want = vec![0.0; rows * cols];
            transpose(Kernel::Scalar, &src, rows, cols, &mut want);
            for r in [0, rows / 2, rows - 1] {
                for c in [0, cols / 2, cols - 1] {
                    assert_eq!(want[c * rows + r], src[r * cols + c]);
                }
            }
            for k in Kernel::supported() {
                let mut got = vec![0.0; rows * cols];
                transpose(k, &src, rows, cols, &mut got);
                assert_eq!(got, want, "{k:?} {rows}x{cols}");
            }
        }
    }

    #[test]
    fn gemm_forms_match_scalar_bitwise() {
        for &(m, n, k) in &[
            (1, 1, 1),
            (7, 33, 5),
            (50, 64, 64),
            (13, 16, 70),
            (3, 70, 2),
            (25, 9, 1),
            (1, 64, 64),
            (1, 70, 5),
            (1, 11, 64),
            (2, 64, 64),
            (3, 40, 11),
            (2, 9, 3),
        ] {
            let a = data(m * k, 1);
            let b = data(k * n, 2);
            let bias = data(n, 4);
            let mask = data(m * n, 5);
            let start = data(m * n, 6);
            for (init, epi) in [(0, Epi::Relu), (1, Epi::Linear), (2, Epi::Mask(&mask))] {
                let run = |kern: Kernel| {
                    let mut c = start.clone();
                    let init = match init {
                        0 => Init::Bias(&bias),
                        1 => Init::Accumulate,
                        _ => Init::Zero,
                    };
                    gemm(
                        kern,
                        Gemm {
                            m,
                            n,
                            k,
                            a: &a,
                            a_rs: k,
                            a_cs: 1,
                            b: &b,
                            ldb: n,
                            c: &mut c,
                            ldc: n,
                            init,
                            epi,
                        },
                    );
                    c
                };
                let want = run(Kernel::Scalar);
                for kern in Kernel::supported() {
                    assert_eq!(run(kern), want, "{kern:?} m{m} n{n} k{k}");
                }
            }
        }
    }

    #[test]
    fn transpose4x4_is_the_transpose() {
        let src: Vec<f32> = (0..16).map(|v| v as f32).collect();
        let mut dst = vec![0.0; 16];
        transpose4x4(&src, &mut dst);
        for r in 0..4 {
            for c in 0..4 {
                assert_eq!(dst[4 * c + r], src[4 * r + c], "row {r} col {c}");
            }
        }
    }

    #[test]
    fn tap_matches_scalar_bitwise() {
        for &(m, n, k) in &[
            (1, 1, 4),
            (50, 4, 64),
            (9, 8, 12),
            (17, 5, 64),
            (3, 3, 8),
            (1, 4, 64),
            (3, 4, 8),
        ] {
            let a = data(m * k, 1);
            let b = data(k * n, 2);
            let bias = data(n, 4);
            let mask = data(m * n, 5);
            for (with_bias, epi) in [
                (true, Epi::Relu),
                (true, Epi::Linear),
                (false, Epi::Mask(&mask)),
            ] {
                let run = |kern: Kernel| {
                    let mut c = vec![0.0; m * n];
                    let mut pack = Vec::new();
                    tap(
                        kern,
                        Tap {
                            m,
                            n,
                            k,
                            a: &a,
                            a_rs: k,
                            b: &b,
                            b_rs: n,
                            b_cs: 1,
                            c: &mut c,
                            ldc: n,
                            bias: with_bias.then_some(&bias[..]),
                            epi,
                        },
                        &mut pack,
                    );
                    c
                };
                let want = run(Kernel::Scalar);
                for kern in Kernel::supported() {
                    assert_eq!(run(kern), want, "{kern:?} m{m} n{n} k{k}");
                }
            }
        }
    }
}
