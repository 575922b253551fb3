//! Loading an ONNX policy file for one session, checking its shapes against the session's
//! spaces, and evaluating it.
//!
//! Shape rules (checked at session open, so a bad file is a REJECTED, never a failed step):
//! - exactly one input, `f32` `[1, obs_dim]`; a symbolic first (batch) dimension is fixed to 1;
//! - the first output, `f32`: Discrete `n` → `[1, n]` logits (the action is their argmax);
//!   Box of dimension `d` → `[1, d]` (the action, clipped to the bounds).
//!
//! The file is read once, whole, after its size was checked against the limit; its bytes are
//! parsed from memory, so an ONNX file with external data (weights in other files) is refused
//! as malformed rather than making the daemon open more paths than the one it was given.

use std::fs::File;
use std::io::{self, Read};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use rsca_core::ActionSpace;
use rsca_core::policy::{ExternalL, ExternalPolicy, ExternalSource};
use thiserror::Error;
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::{Factoid, GenericFactoid, InferenceFact};

/// The default limit on an ONNX file's size: 64 MiB (a CartPole MLP is a few KiB; the limit
/// bounds what one hello can make the daemon read and parse).
pub const DEFAULT_MAX_BYTES: u64 = 64 << 20;

/// Why an ONNX file cannot be a session's L-layer. [`OnnxError::kind`] names the case in one
/// word, which the daemon's REJECTED message starts with. The path comes last in every
/// message: a REJECTED's message is cut at its fixed size, and a long path must not cut off
/// the reason and the figures (the client knows the path it sent; the daemon's log has all).
#[derive(Debug, Error)]
pub enum OnnxError {
    /// No file at the path.
    #[error("onnx missing: {path}")]
    Missing {
        /// the path as the client sent it
        path: String,
    },
    /// The path exists but cannot be read as a file (a directory, a FIFO, no permission…).
    #[error("onnx unreadable: {why}: {path}")]
    Unreadable {
        /// the path
        path: String,
        /// what failed
        why: String,
    },
    /// The file is larger than the daemon's limit.
    #[error("onnx too large: {size} bytes, the limit is {limit}: {path}")]
    TooLarge {
        /// the path
        path: String,
        /// its size
        size: u64,
        /// the limit (`max_onnx_bytes`)
        limit: u64,
    },
    /// Not an ONNX model tract can load and optimise.
    #[error("onnx malformed: {why}: {path}")]
    Malformed {
        /// the path
        path: String,
        /// tract's reason
        why: String,
    },
    /// The model's input is not `[1, obs_dim]` f32.
    #[error("onnx input shape: want one f32 input [1, {obs_dim}], the model has {got}: {path}")]
    InputShape {
        /// the path
        path: String,
        /// the session's obs_dim
        obs_dim: usize,
        /// what the model declares
        got: String,
    },
    /// The model's output is not what the action space needs.
    #[error("onnx output shape: want f32 [1, {want}] for {space}, the model gives {got}: {path}")]
    OutputShape {
        /// the path
        path: String,
        /// the wanted width (Discrete n or Box dimension)
        want: usize,
        /// "Discrete logits" or "a Box action"
        space: &'static str,
        /// what the model gives
        got: String,
    },
}

impl OnnxError {
    /// One word for the case: `missing`, `unreadable`, `too_large`, `malformed`,
    /// `input_shape`, `output_shape` (what the Python client's `OnnxError.reason` reads).
    pub fn kind(&self) -> &'static str {
        match self {
            OnnxError::Missing { .. } => "missing",
            OnnxError::Unreadable { .. } => "unreadable",
            OnnxError::TooLarge { .. } => "too_large",
            OnnxError::Malformed { .. } => "malformed",
            OnnxError::InputShape { .. } => "input_shape",
            OnnxError::OutputShape { .. } => "output_shape",
        }
    }
}

/// FNV-1a, 64 bits, over the file's bytes: with the size, the checkpoint's "same file" check.
/// Not cryptographic: it detects a changed file, not a forged one (docs/security.md).
pub fn content_hash(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Reads the file at `path` (at most `limit` bytes) without ever blocking on a FIFO or a
/// device: anything but a regular file is refused before it is opened.
fn read_limited(path: &Path, shown: &str, limit: u64) -> Result<Vec<u8>, OnnxError> {
    let unreadable = |why: String| OnnxError::Unreadable {
        path: shown.to_string(),
        why,
    };
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            return Err(OnnxError::Missing {
                path: shown.to_string(),
            });
        }
        Err(e) => return Err(unreadable(e.to_string())),
    };
    if !meta.is_file() {
        return Err(unreadable(if meta.is_dir() {
            "is a directory".into()
        } else {
            "not a regular file".into()
        }));
    }
    let too_large = |size| OnnxError::TooLarge {
        path: shown.to_string(),
        size,
        limit,
    };
    if meta.len() > limit {
        return Err(too_large(meta.len()));
    }
    let f = File::open(path).map_err(|e| match e.kind() {
        io::ErrorKind::NotFound => OnnxError::Missing {
            path: shown.to_string(),
        },
        _ => unreadable(e.to_string()),
    })?;
    // The file may grow between the stat and the read: read one byte past the limit to know.
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    f.take(limit.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| unreadable(e.to_string()))?;
    if bytes.len() as u64 > limit {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// A dimension of an inference fact as a number, `None` when unknown or symbolic.
fn concrete(d: &GenericFactoid<TDim>) -> Option<i64> {
    match d {
        GenericFactoid::Only(t) => t.to_i64().ok(),
        GenericFactoid::Any => None,
    }
}

/// "[1, 4] f32"-like text of a declared input, for error messages.
fn describe(fact: &InferenceFact) -> String {
    format!("{fact:?}")
}

/// Loads `path` as an L-layer for `obs_dim` observations and `action`, at most `limit` bytes:
/// reads and hashes the file, checks the shapes, fixes the input to `[1, obs_dim]` and
/// optimises the model once. `shown` is the path as the client sent it (messages and the
/// checkpoint's source use it).
pub fn load(
    path: &Path,
    shown: &str,
    obs_dim: usize,
    action: &ActionSpace,
    limit: u64,
) -> Result<ExternalL, OnnxError> {
    let bytes = read_limited(path, shown, limit)?;
    let source = ExternalSource {
        format: "onnx".into(),
        path: shown.to_string(),
        size: bytes.len() as u64,
        hash: content_hash(&bytes),
    };
    // tract is a large parser over untrusted bytes: a panic inside it must not end the
    // session thread's caller, so it becomes a `malformed`.
    let built = catch_unwind(AssertUnwindSafe(|| build(&bytes, shown, obs_dim, action)));
    let policy = match built {
        Ok(r) => r?,
        Err(_) => {
            return Err(OnnxError::Malformed {
                path: shown.to_string(),
                why: "the ONNX importer failed on this file (panicked)".into(),
            });
        }
    };
    Ok(ExternalL::new(source, Arc::new(policy)))
}

fn build(
    bytes: &[u8],
    shown: &str,
    obs_dim: usize,
    action: &ActionSpace,
) -> Result<OnnxPolicy, OnnxError> {
    let malformed = |e: TractError| OnnxError::Malformed {
        path: shown.to_string(),
        why: format!("{e:#}").chars().take(400).collect(),
    };
    let mut model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .map_err(malformed)?;
    let input_shape = |got: String| OnnxError::InputShape {
        path: shown.to_string(),
        obs_dim,
        got,
    };
    let inputs = model.input_outlets().map_err(malformed)?.len();
    if inputs != 1 {
        return Err(input_shape(format!("{inputs} inputs")));
    }
    let declared = model.input_fact(0).map_err(malformed)?.clone();
    let dims: Vec<_> = declared.shape.dims().cloned().collect();
    let rank_ok = !declared.shape.is_open() && dims.len() == 2;
    let batch_ok = rank_ok && matches!(concrete(&dims[0]), Some(1) | None);
    let width_ok = rank_ok && concrete(&dims[1]) == Some(obs_dim as i64);
    let type_ok = declared
        .datum_type
        .concretize()
        .is_none_or(|t| t == f32::datum_type());
    if !(rank_ok && batch_ok && width_ok && type_ok) {
        return Err(input_shape(describe(&declared)));
    }
    model
        .set_input_fact(0, f32::fact([1, obs_dim]).into())
        .map_err(malformed)?;
    let (want, space) = match action {
        ActionSpace::Discrete { n } => (*n, "Discrete logits"),
        ActionSpace::Box { low, .. } => (low.len(), "a Box action"),
    };
    let typed = model.into_optimized().map_err(|e| OnnxError::Malformed {
        path: shown.to_string(),
        why: format!("{e:#}").chars().take(400).collect(),
    })?;
    let out = typed.output_fact(0).map_err(malformed)?;
    let out_ok =
        out.datum_type == f32::datum_type() && out.shape.as_concrete() == Some(&[1, want][..]);
    if !out_ok {
        return Err(OnnxError::OutputShape {
            path: shown.to_string(),
            want,
            space,
            got: format!("{out:?}"),
        });
    }
    let plan = typed.into_runnable().map_err(malformed)?;
    let state = plan.spawn().map_err(malformed)?;
    Ok(OnnxPolicy {
        plan,
        state: Mutex::new(state),
        obs_dim,
        action: action.clone(),
        failures: AtomicU64::new(0),
    })
}

/// A loaded, optimised ONNX policy (implements rsca-core's [`ExternalPolicy`]).
pub struct OnnxPolicy {
    /// Kept for the state's lifetime and for a new state should one be needed.
    plan: Arc<TypedSimplePlan>,
    /// The plan's reusable run state: one session's thread uses it, so the lock is never
    /// contended; it spares an allocation of every op's state per step.
    state: Mutex<TypedSimpleState>,
    obs_dim: usize,
    action: ActionSpace,
    /// Evaluations that failed (the step then used the fallback action).
    failures: AtomicU64,
}

impl std::fmt::Debug for OnnxPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPolicy")
            .field("obs_dim", &self.obs_dim)
            .field("action", &self.action)
            .field("failures", &self.failures.load(Ordering::Relaxed))
            .finish()
    }
}

impl OnnxPolicy {
    /// Evaluations that failed since the policy was loaded.
    pub fn failures(&self) -> u64 {
        self.failures.load(Ordering::Relaxed)
    }

    /// The model's raw output for `obs` (logits or the unclipped Box action).
    pub fn raw(&self, obs: &[f32]) -> TractResult<Vec<f32>> {
        let input = Tensor::from_shape(&[1, self.obs_dim], &obs[..self.obs_dim.min(obs.len())])?;
        let out = match self.state.lock() {
            Ok(mut s) => s.run(tvec!(input.into_tvalue()))?,
            // A poisoned lock (a panic in a previous run): a fresh state from the plan.
            Err(_) => self.plan.spawn()?.run(tvec!(input.into_tvalue()))?,
        };
        let first = out
            .first()
            .ok_or_else(|| TractError::msg("the model returned no output"))?;
        Ok(first.try_as_plain_ram()?.as_slice::<f32>()?.to_vec())
    }
}

impl ExternalPolicy for OnnxPolicy {
    fn act(&self, obs: &[f32], out: &mut [f32]) {
        let raw = match catch_unwind(AssertUnwindSafe(|| self.raw(obs))) {
            Ok(Ok(v)) => Some(v),
            _ => None,
        };
        if raw.is_none() {
            self.failures.fetch_add(1, Ordering::Relaxed);
        }
        match (&self.action, raw) {
            (ActionSpace::Discrete { .. }, Some(z)) => {
                // First maximum wins; NaN logits never win.
                let mut best = (0usize, f32::NEG_INFINITY);
                for (j, &v) in z.iter().enumerate() {
                    if v > best.1 {
                        best = (j, v);
                    }
                }
                out[0] = best.0 as f32;
            }
            (ActionSpace::Box { .. }, Some(a)) => {
                for (o, &v) in out.iter_mut().zip(&a) {
                    *o = if v.is_finite() { v } else { 0.0 };
                }
                self.action.clip(out);
            }
            // The fallback: action 0, or the Box action nearest zero.
            (space, None) => {
                out.iter_mut().for_each(|x| *x = 0.0);
                if !space.is_discrete() {
                    space.clip(out);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture::{Activation, Batch, mlp};

    fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    /// A 4 → 8 → 2 net with deterministic weights.
    fn layers(sizes: &[usize]) -> Vec<(Vec<f32>, Vec<f32>)> {
        let mut k = 0u32;
        let mut next = || {
            k = k.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            ((k >> 8) % 2000) as f32 / 1000.0 - 1.0
        };
        sizes
            .windows(2)
            .map(|w| {
                let wts = (0..w[0] * w[1]).map(|_| next()).collect();
                let b = (0..w[1]).map(|_| next()).collect();
                (wts, b)
            })
            .collect()
    }

    /// The same net in plain Rust: weights `[out × in]` row-major.
    fn reference(layers: &[(Vec<f32>, Vec<f32>)], act: Activation, x: &[f32]) -> Vec<f32> {
        let mut h = x.to_vec();
        for (i, (w, b)) in layers.iter().enumerate() {
            let o = b.len();
            let n = h.len();
            let mut y: Vec<f32> = (0..o)
                .map(|r| b[r] + (0..n).map(|c| w[r * n + c] * h[c]).sum::<f32>())
                .collect();
            if i + 1 < layers.len() {
                y.iter_mut().for_each(|v| *v = act.apply(*v));
            }
            h = y;
        }
        h
    }

    #[test]
    fn a_discrete_mlp_acts_with_the_argmax_of_its_logits() {
        let dir = tempfile::tempdir().unwrap();
        for act in [Activation::Relu, Activation::Tanh] {
            for batch in [Batch::One, Batch::Symbolic] {
                let l = layers(&[4, 8, 8, 2]);
                let p = write(&dir, "d.onnx", &mlp(&l, act, batch));
                let space = ActionSpace::Discrete { n: 2 };
                let pol = load(&p, "d.onnx", 4, &space, DEFAULT_MAX_BYTES).unwrap();
                assert_eq!(pol.source().format, "onnx");
                let mut out = [0.0f32];
                for i in 0..50 {
                    let x: Vec<f32> = (0..4)
                        .map(|j| ((i * 7 + j * 3) % 11) as f32 / 5.0 - 1.0)
                        .collect();
                    pol.act(&space, &x, &mut out);
                    let z = reference(&l, act, &x);
                    let want = if z[1] > z[0] { 1.0 } else { 0.0 };
                    assert_eq!(out[0], want, "{act:?} {batch:?} x={x:?} z={z:?}");
                }
            }
        }
    }

    #[test]
    fn a_box_mlp_matches_and_is_clipped() {
        let dir = tempfile::tempdir().unwrap();
        let l = layers(&[3, 16, 2]);
        let p = write(&dir, "b.onnx", &mlp(&l, Activation::Tanh, Batch::One));
        let wide = ActionSpace::uniform_box(-100.0, 100.0, 2);
        let pol = load(&p, "b.onnx", 3, &wide, DEFAULT_MAX_BYTES).unwrap();
        let mut out = [0.0f32; 2];
        let x = [0.3, -0.2, 0.9];
        pol.act(&wide, &x, &mut out);
        let z = reference(&l, Activation::Tanh, &x);
        for (a, b) in out.iter().zip(&z) {
            assert!((a - b).abs() <= 1e-5, "{out:?} vs {z:?}");
        }
        let narrow = ActionSpace::uniform_box(-0.01, 0.01, 2);
        let pol = load(&p, "b.onnx", 3, &narrow, DEFAULT_MAX_BYTES).unwrap();
        pol.act(&narrow, &x, &mut out);
        for (a, b) in out.iter().zip(&z) {
            assert!((a - b.clamp(-0.01, 0.01)).abs() <= 1e-7, "{out:?} vs {z:?}");
        }
    }

    #[test]
    fn every_bad_file_gets_its_own_typed_error() {
        let dir = tempfile::tempdir().unwrap();
        let d2 = ActionSpace::Discrete { n: 2 };
        let kind = |p: &Path, obs: usize, space: &ActionSpace, limit: u64| {
            load(p, "x", obs, space, limit).unwrap_err().kind()
        };
        assert_eq!(
            kind(&dir.path().join("nope.onnx"), 4, &d2, DEFAULT_MAX_BYTES),
            "missing"
        );
        assert_eq!(kind(dir.path(), 4, &d2, DEFAULT_MAX_BYTES), "unreadable");
        let fifo = dir.path().join("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        if unsafe { libc::mkfifo(c.as_ptr(), 0o600) } == 0 {
            // Refused without opening it (an open would block with no writer).
            assert_eq!(kind(&fifo, 4, &d2, DEFAULT_MAX_BYTES), "unreadable");
        }
        let junk = write(&dir, "junk.onnx", b"this is not a protobuf \xff\xff\xff");
        assert_eq!(kind(&junk, 4, &d2, DEFAULT_MAX_BYTES), "malformed");
        let good = write(
            &dir,
            "g.onnx",
            &mlp(&layers(&[4, 8, 2]), Activation::Relu, Batch::One),
        );
        assert_eq!(kind(&good, 4, &d2, 100), "too_large");
        assert_eq!(kind(&good, 5, &d2, DEFAULT_MAX_BYTES), "input_shape");
        assert_eq!(
            kind(&good, 4, &ActionSpace::Discrete { n: 3 }, DEFAULT_MAX_BYTES),
            "output_shape"
        );
        assert_eq!(
            kind(
                &good,
                4,
                &ActionSpace::uniform_box(-1.0, 1.0, 3),
                DEFAULT_MAX_BYTES
            ),
            "output_shape"
        );
        // The messages start with the case and end with the path (cut first when too long).
        let e = load(&good, "g.onnx", 5, &d2, DEFAULT_MAX_BYTES).unwrap_err();
        let m = e.to_string();
        assert!(
            m.starts_with("onnx input shape: want one f32 input [1, 5]"),
            "{m}"
        );
        assert!(m.ends_with(": g.onnx"), "{m}");
    }

    #[test]
    fn the_hash_sees_a_changed_file() {
        assert_ne!(content_hash(b"a"), content_hash(b"b"));
        assert_eq!(content_hash(b""), 0xcbf2_9ce4_8422_2325);
        let dir = tempfile::tempdir().unwrap();
        let d2 = ActionSpace::Discrete { n: 2 };
        let p = write(
            &dir,
            "p.onnx",
            &mlp(&layers(&[4, 8, 2]), Activation::Relu, Batch::One),
        );
        let a = load(&p, "p.onnx", 4, &d2, DEFAULT_MAX_BYTES).unwrap();
        let mut restored = a.clone();
        assert!(restored.bind(&a).is_ok());
        write(
            &dir,
            "p.onnx",
            &mlp(&layers(&[4, 9, 2]), Activation::Relu, Batch::One),
        );
        let b = load(&p, "p.onnx", 4, &d2, DEFAULT_MAX_BYTES).unwrap();
        assert!(restored.bind(&b).is_err());
    }
}
