//! Small MLP policies as ONNX bytes, encoded by hand (a few protobuf fields of `onnx.proto`),
//! for tests and `rsca bench`: tract reads ONNX but cannot write it, and a generator in Rust
//! keeps the bench free of checked-in binaries and of Python.
//!
//! The graph is `MatMul` + `Add` per layer with the activation between layers (not after the
//! last), opset 13, all `f32`.

/// The hidden layers' activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `max(0, x)`
    Relu,
    /// `tanh(x)`
    Tanh,
}

impl Activation {
    /// The ONNX operator.
    fn op(self) -> &'static str {
        match self {
            Activation::Relu => "Relu",
            Activation::Tanh => "Tanh",
        }
    }

    /// The activation on one value (what a reference evaluation in a test uses).
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Relu => x.max(0.0),
            Activation::Tanh => x.tanh(),
        }
    }
}

/// The declared first (batch) dimension of the input and output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Batch {
    /// `1`
    One,
    /// The symbol `batch` (as exporters write it), which the loader fixes to 1.
    Symbolic,
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn key(out: &mut Vec<u8>, field: u32, wire: u8) {
    varint(out, (u64::from(field) << 3) | u64::from(wire));
}

fn int(out: &mut Vec<u8>, field: u32, v: u64) {
    key(out, field, 0);
    varint(out, v);
}

fn bytes(out: &mut Vec<u8>, field: u32, b: &[u8]) {
    key(out, field, 2);
    varint(out, b.len() as u64);
    out.extend_from_slice(b);
}

fn string(out: &mut Vec<u8>, field: u32, s: &str) {
    bytes(out, field, s.as_bytes());
}

/// TensorProto: a float initializer with `dims`.
fn tensor(name: &str, dims: &[usize], data: &[f32]) -> Vec<u8> {
    let mut t = Vec::new();
    for &d in dims {
        int(&mut t, 1, d as u64);
    }
    int(&mut t, 2, 1); // FLOAT
    string(&mut t, 8, name);
    let raw: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    bytes(&mut t, 9, &raw);
    t
}

/// ValueInfoProto of a float tensor `[batch, width]`.
fn value_info(name: &str, batch: Batch, width: usize) -> Vec<u8> {
    let mut b0 = Vec::new();
    match batch {
        Batch::One => int(&mut b0, 1, 1),
        Batch::Symbolic => string(&mut b0, 2, "batch"),
    }
    let mut b1 = Vec::new();
    int(&mut b1, 1, width as u64);
    let mut shape = Vec::new();
    bytes(&mut shape, 1, &b0);
    bytes(&mut shape, 1, &b1);
    let mut tt = Vec::new();
    int(&mut tt, 1, 1); // elem_type FLOAT
    bytes(&mut tt, 2, &shape);
    let mut ty = Vec::new();
    bytes(&mut ty, 1, &tt);
    let mut vi = Vec::new();
    string(&mut vi, 1, name);
    bytes(&mut vi, 2, &ty);
    vi
}

/// NodeProto.
fn node(op: &str, inputs: &[&str], output: &str) -> Vec<u8> {
    let mut n = Vec::new();
    for i in inputs {
        string(&mut n, 1, i);
    }
    string(&mut n, 2, output);
    string(&mut n, 3, output);
    string(&mut n, 4, op);
    n
}

/// An ONNX model of the MLP `layers`: each `(weights, bias)` has weights `[out × in]`
/// row-major (as a `Linear` layer stores them) and `out` biases. Input `obs`, output `out`.
pub fn mlp(layers: &[(Vec<f32>, Vec<f32>)], act: Activation, batch: Batch) -> Vec<u8> {
    let mut graph = Vec::new();
    let mut h = "obs".to_string();
    let mut width_in = layers.first().map_or(0, |(w, b)| w.len() / b.len().max(1));
    let in_dim = width_in;
    let mut inits = Vec::new();
    for (i, (w, b)) in layers.iter().enumerate() {
        let out = b.len();
        // MatMul wants [in, out]: transpose.
        let mut wt = vec![0.0f32; w.len()];
        for r in 0..out {
            for c in 0..width_in {
                wt[c * out + r] = w[r * width_in + c];
            }
        }
        let (wn, bn) = (format!("w{i}"), format!("b{i}"));
        inits.push(tensor(&wn, &[width_in, out], &wt));
        inits.push(tensor(&bn, &[out], b));
        let (mm, add) = (format!("mm{i}"), format!("add{i}"));
        bytes(&mut graph, 1, &node("MatMul", &[&h, &wn], &mm));
        let last = i + 1 == layers.len();
        let add_name = if last { "out".to_string() } else { add };
        bytes(&mut graph, 1, &node("Add", &[&mm, &bn], &add_name));
        h = add_name;
        if !last {
            let a = format!("act{i}");
            bytes(&mut graph, 1, &node(act.op(), &[&h], &a));
            h = a;
        }
        width_in = out;
    }
    string(&mut graph, 2, "mlp");
    for t in &inits {
        bytes(&mut graph, 5, t);
    }
    bytes(&mut graph, 11, &value_info("obs", batch, in_dim));
    bytes(&mut graph, 12, &value_info("out", batch, width_in));
    let mut model = Vec::new();
    int(&mut model, 1, 7); // ir_version
    string(&mut model, 2, "rsca-onnx fixture");
    bytes(&mut model, 7, &graph);
    let mut opset = Vec::new();
    string(&mut opset, 1, "");
    int(&mut opset, 2, 13);
    bytes(&mut model, 8, &opset);
    model
}

/// A CartPole-sized policy (4 → 64 → 64 → 2, ReLU) with fixed pseudo-random weights, for
/// `rsca bench`'s `onnx_policy` entry.
pub fn cartpole_mlp() -> Vec<u8> {
    let mut k = 0x2545_f491u32;
    let mut next = || {
        k ^= k << 13;
        k ^= k >> 17;
        k ^= k << 5;
        (k % 2001) as f32 / 1000.0 - 1.0
    };
    let sizes = [4usize, 64, 64, 2];
    let layers: Vec<_> = sizes
        .windows(2)
        .map(|w| {
            let s = 1.0 / (w[0] as f32).sqrt();
            let wts = (0..w[0] * w[1]).map(|_| s * next()).collect();
            let b = (0..w[1]).map(|_| 0.1 * next()).collect();
            (wts, b)
        })
        .collect();
    mlp(&layers, Activation::Relu, Batch::One)
}
