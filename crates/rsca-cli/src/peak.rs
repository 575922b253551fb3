//! The plan's floor on this machine: one core's f32 multiply-add peak, measured, against the
//! multiply-adds one plan needs.
//!
//! A CEM plan is dense MLP forwards and little else: N·I·H·K member forwards (SPEC: 50 · 3 ·
//! 10 · 5 = 7,500) of Σ in·out multiply-adds each. No plan can run faster than that count at
//! the core's peak, so `rsca bench` reports the floor beside the measured median, and the
//! fraction of the peak the kernel reaches, on whatever machine it runs: the floor of an AVX2
//! core (two 256-bit FMA pipes, 16 multiply-adds a cycle) is twice an AVX-512 core's.
//!
//! The peak is measured, not read from a datasheet: twelve independent FMA chains (more than
//! the pipes' latency × width needs, so the loop is throughput-bound) in the widest vectors the
//! CPU has, best of several runs.

use std::time::Instant;

use rsca_core::ensemble::Ensemble;
use rsca_core::nn::Kernel;
use rsca_core::planner::CemConfig;

/// Independent accumulators of the probe.
const CHAINS: usize = 12;

/// The measured peak and the floor of one plan.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Floor {
    /// the vector unit measured (`avx512`, `avx2` or `scalar`)
    pub kernel: &'static str,
    /// one core's f32 multiply-adds per nanosecond, best of the runs
    pub peak_gmacs: f64,
    /// multiply-adds in one plan (N·I·H·K member forwards)
    pub plan_macs: u64,
    /// `plan_macs` at the peak, µs
    pub plan_floor_us: f64,
}

impl Floor {
    /// `macs` multiply-adds at the measured peak, µs.
    pub fn floor_us(&self, macs: u64) -> f64 {
        macs as f64 / self.peak_gmacs / 1e3
    }
}

/// Multiply-adds in one plan of `cfg` over `ens` (reward heads included when learned).
pub fn plan_macs(ens: &Ensemble, cfg: &CemConfig) -> u64 {
    let per_member: usize = ens.networks().first().map_or(0, |m| {
        m.sizes().windows(2).map(|w| w[0] * w[1]).sum::<usize>()
    });
    (plan_rows(cfg) * ens.members() * per_member) as u64
}

/// Model rows one plan advances per member, without early termination: Alg. 2's N·H·I; the
/// project planner's P·(H+T) prior rows, (N − P)·(H+T) in the first iteration and, with kept
/// elites, (N − E)·(H+T) in each later one (its policy rows, the L-layer's forwards, are
/// not counted).
pub fn plan_rows(cfg: &CemConfig) -> usize {
    let (n, e, i) = (cfg.samples, cfg.elites, cfg.iterations);
    let len = cfg.horizon + cfg.tail;
    let later = if cfg.keep_elites { n - e } else { n };
    (n + (i - 1) * later) * len
}

/// Measures the peak (about 0.2 s) and the floor of a plan of `macs` multiply-adds.
pub fn floor(macs: u64) -> Floor {
    let kernel = Kernel::detect();
    let (name, lanes) = match kernel {
        Kernel::Avx512 => ("avx512", 16),
        Kernel::Avx2 => ("avx2", 8),
        Kernel::Scalar => ("scalar", 1),
    };
    let iters: u64 = 2_000_000;
    let mut best = f64::INFINITY;
    let mut sink = 0.0f32;
    for _ in 0..6 {
        let t = Instant::now();
        sink += chains(kernel, std::hint::black_box(iters));
        best = best.min(t.elapsed().as_nanos() as f64);
    }
    std::hint::black_box(sink);
    let mut f = Floor {
        kernel: name,
        peak_gmacs: (iters * CHAINS as u64 * lanes) as f64 / best,
        plan_macs: macs,
        plan_floor_us: 0.0,
    };
    f.plan_floor_us = f.floor_us(macs);
    f
}

/// `iters` rounds of [`CHAINS`] independent multiply-adds in `kernel`'s vectors; the sum keeps
/// them from being optimised away.
fn chains(kernel: Kernel, iters: u64) -> f32 {
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: Kernel::detect only returns Avx512 when the CPU has AVX-512F.
        Kernel::Avx512 => unsafe { x86::chains_avx512(iters) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: Kernel::detect only returns Avx2 when the CPU has AVX2 and FMA.
        Kernel::Avx2 => unsafe { x86::chains_avx2(iters) },
        _ => {
            let mut acc = [1.0f32; CHAINS];
            for _ in 0..iters {
                for a in &mut acc {
                    *a = a.mul_add(0.999_999, 1e-7);
                }
            }
            acc.iter().sum()
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::CHAINS;

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn chains_avx2(iters: u64) -> f32 {
        let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
        let mut acc = [_mm256_set1_ps(1.0); CHAINS];
        for _ in 0..iters {
            for r in &mut acc {
                *r = _mm256_fmadd_ps(*r, a, b);
            }
        }
        let mut out = [0.0f32; 8];
        let s = acc
            .iter()
            .fold(_mm256_setzero_ps(), |s, r| _mm256_add_ps(s, *r));
        // SAFETY: `out` holds 8 f32, the width of one unaligned 256-bit store.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
        out.iter().sum()
    }

    #[target_feature(enable = "avx512f")]
    pub(super) fn chains_avx512(iters: u64) -> f32 {
        let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
        let mut acc = [_mm512_set1_ps(1.0); CHAINS];
        for _ in 0..iters {
            for r in &mut acc {
                *r = _mm512_fmadd_ps(*r, a, b);
            }
        }
        let s = acc
            .iter()
            .fold(_mm512_setzero_ps(), |s, r| _mm512_add_ps(s, *r));
        _mm512_reduce_add_ps(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_sums_what_the_chains_compute() {
        // x ← 0.999999·x + 1e-7 from 1.0, three times, in every chain and lane.
        let mut x = 1.0f32;
        for _ in 0..3 {
            x = x.mul_add(0.999_999, 1e-7);
        }
        let lanes = match Kernel::detect() {
            Kernel::Avx512 => 16.0,
            Kernel::Avx2 => 8.0,
            Kernel::Scalar => 1.0,
        };
        let got = chains(Kernel::detect(), 3);
        let want = x * CHAINS as f32 * lanes;
        assert!((got - want).abs() <= want * 1e-6, "{got} vs {want}");
    }

    #[test]
    fn a_spec_plan_is_7500_member_forwards() {
        use rsca_core::ActionSpace;
        use rsca_core::ensemble::EnsembleConfig;
        let ens = Ensemble::new(
            4,
            ActionSpace::Discrete { n: 2 },
            false,
            EnsembleConfig::default(),
        )
        .expect("ensemble");
        let per: usize = ens.networks()[0]
            .sizes()
            .windows(2)
            .map(|w| w[0] * w[1])
            .sum();
        assert_eq!(plan_macs(&ens, &CemConfig::paper()), 7_500 * per as u64);
        // The project planner: (50 + 2·40)·(10 + 10) rows per member.
        assert_eq!(plan_rows(&CemConfig::default()), 130 * 20);
        let f = floor(1_000_000);
        assert!(f.peak_gmacs > 0.0 && f.plan_floor_us > 0.0);
        assert!((f.plan_floor_us * f.peak_gmacs * 1e3 - 1e6).abs() < 1.0);
    }
}
