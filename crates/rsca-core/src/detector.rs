//! A sequential change test on the one-step surprise: a one-sided CUSUM (Page, 1954).
//!
//! ```text
//! score      z_t = clamp((ln s_t − m) / σ, −clip, clip)        s_t: the one-step surprise (uncertainty.rs)
//!            m = median(ln s) at nominal,  σ = 1.4826 · median|ln s − m|  (floored at SCALE_FLOOR)
//! statistic  G_t = min(cap·h, max(0, G_{t−1} + z_t − k)),   G_0 = 0,   k = δ/2
//! alarm      G_t ≥ h;   gate input x_t = τ · G_t / h
//! threshold  P̂(h) = share of a bootstrap path of G (no cap) at or over h: a circular block
//!            bootstrap of the nominal scores, `path` decisions long, in blocks of
//!            max(`block`, the scores' correlation length) decisions
//!            h₁ = P̂⁻¹(p₁), h₂ = P̂⁻¹(p₂),  p₁ = 5 %, p₂ = 0.5 %
//!            θ = min( ln(p₁/p₂) / (h₂ − h₁),  θ₁·(1 − ρ)/(1 + ρ) ),  θ₁: mean_i e^{θ₁(z_i − k)} = 1,
//!            ρ the scores' lag-1 autocorrelation
//!            h = h₂ + ln(p₂ · 4 · budget) / θ   (4: [`TAIL_SAFETY`])               [project]
//! ```
//!
//! **Why a sequential test.** The surprise gate compares a 15-step median with a high quantile of
//! its nominal distribution. That quantile sits on the heavy tail that walls, contacts and falls
//! give a model's nominal residuals, and a *persistent* rise of the typical residual can stay
//! below it: measured on MuJoCo with a client-side controller, the median of S rose 4.6× under a
//! gravity change while its p99 stayed below the nominal p90. A CUSUM accumulates evidence of a
//! shift of the typical score instead: each step adds `z_t − k`, so a shift of δ nominal standard
//! deviations reaches h after about `h / (δ_true − k)` steps, whatever the tail.
//!
//! **Why the log, the robust scale and the clip.** The surprise is a positive ratio (a residual
//! over its expected size), so a change of the physics multiplies it; its log turns that into a
//! shift of the mean and tames the right tail. `m` and `σ` are a median and a MAD because the
//! nominal sample holds those rare, badly predicted transitions. The clip bounds what one of them
//! adds to G (`clip − k`), so an alarm needs several high scores close together, which one wall
//! hit is not and a change of gravity is.
//!
//! **Why this threshold.** The false-alarm budget is what a user can reason about: "at most one
//! nominal decision in 10,000 in Slow Mode because of this test". The share of decisions with
//! `G_t ≥ h` falls as h rises (G's path does not depend on h without its cap, and the cap only
//! lowers G), so h is a quantile of G over nominal data. The calibration window is too short to
//! hold 1/budget of its own decisions in the tail, so G is run over a circular block bootstrap of
//! its scores (blocks keep the autocorrelation of consecutive transitions), seeded, so the same
//! window gives the same h. Even that path cannot place a 1-in-10,000 quantile directly: G
//! crosses high levels in clusters, so the top 1/budget of any affordable path is a handful of
//! excursions (measured: h read there gave 3.3× the budget on fresh streams). A reflected random
//! walk's stationary tail is exponential, `P(G ≥ h) ≈ C·e^{−θh}` (Cramér–Lundberg), so the slope
//! θ is measured where the path is dense (between the 5 % and 0.5 % levels, hundreds of
//! excursions) and the tail extrapolated from there to 1/budget.
//!
//! **Why a cap.** The world comes back (a payload is put down, a gust ends). Uncapped, G would
//! have grown for as long as the shift lasted and Fast Mode would return only after `G / k` nominal
//! steps; capped at `cap · h`, it returns after about `(cap − 1) · h / k`. The cap is 1.1: on a
//! closed loop's windows h is in the hundreds (below), and the first cap of 2 kept `rsca demo
//! --signal cusum` in Slow Mode on 99.6 % of the decisions after the world was back.
//!
//! **Why the bootstrap's blocks follow the scores' correlation.** In a closed loop the surprise
//! wanders with where the L-layer takes the system: on `rsca demo`'s CartPole windows the
//! autocorrelation of ln s is 0.5 at lag 100 and 0.25 at lag 200. Blocks of 32 decisions cut
//! that wander out of the bootstrap (h was 75–317 on one demo run's windows), and with the cap of
//! 1.1 Slow Mode took 18.7 % of the demo's nominal decisions (75 % on one client). Blocks are
//! now at least the first lag at which the scores' autocorrelation falls under 0.2 (the drift
//! test's block, [`window_drift`]): Slow Mode at nominal went to 0 % in the next demo run, and h
//! on the recorded windows of the tests is 286–803. The price is the delay:
//! there a shift of 2σ takes 365–556 decisions to reach h, because the wander is itself 1–1.5σ
//! from one stretch of episodes to the next and the budget has to cover it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::uncertainty::median_in_place as median;

/// 1 / Φ⁻¹(3/4): a MAD times this estimates a Gaussian's standard deviation.
pub const MAD_SCALE: f64 = 1.482_602_218_505_602;

/// Floor of σ (log units), so that a nominal sample of identical surprises gives a finite score.
pub const SCALE_FLOOR: f64 = 1e-3;

/// Floor of a one-step surprise before its log (a transition predicted exactly).
pub const SURPRISE_FLOOR: f64 = 1e-12;

/// The bootstrap path's levels the tail's slope is measured between (shares of the path at or
/// over them).
const P1: f64 = 0.05;
const P2: f64 = 0.005;

/// The window's tail is read for a budget this many times stricter than the one asked for: a
/// window's own median centres its own scores exactly, while a fresh nominal stream sits off it
/// by the median's sampling error, and the rate of its rare events (walls, falls) is known to
/// ±10 % from 5,000 decisions; both raise a fresh stream's G tail over the window's (measured:
/// up to 3.3× the budget without this factor). It costs about ln 4 / θ in h, 1–4 of G's units.
pub const TAIL_SAFETY: f64 = 4.0;

/// The tail's asymptotic slope: the adjustment coefficient θ > 0 of the reflected walk's
/// increments X = z − k (Cramér–Lundberg: `E[e^{θX}] = 1`, over the scores as if independent),
/// times (1 − ρ)/(1 + ρ) for their lag-1 autocorrelation ρ (clamped to [0, 0.95]): correlated
/// increments make longer excursions, and for a Gaussian AR(1) walk θ = 2|μ|/σ² scales by
/// exactly that ratio of variances (measured on AR(1) streams with ρ = 0.7: 0.946 as if
/// independent, 0.167 corrected, 0.15–0.17 on a fresh stream's tail). The rare large scores of
/// a heavy tail lower θ below the slope where the path is dense, which is why the smaller of
/// the two sets h. Infinite when no score exceeds k.
fn adjustment(scores: &[f64], k: f64) -> f64 {
    let top = scores.iter().fold(f64::NEG_INFINITY, |m, &z| m.max(z - k));
    if top <= 0.0 {
        return f64::INFINITY;
    }
    let n = scores.len() as f64;
    // ln mean e^{θX}, by log-sum-exp: negative just above 0 (E[X] < 0), positive for large θ.
    let f = |theta: f64| {
        let m = theta * top;
        let mean = scores
            .iter()
            .map(|&z| (theta * (z - k) - m).exp())
            .sum::<f64>()
            / n;
        m + mean.ln()
    };
    let (mut lo, mut hi) = (1e-3f64, 50.0f64);
    let theta = if f(lo) >= 0.0 {
        lo
    } else if f(hi) < 0.0 {
        hi
    } else {
        for _ in 0..30 {
            let mid = 0.5 * (lo + hi);
            if f(mid) < 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    };
    let rho = lag1(scores);
    theta * (1.0 - rho) / (1.0 + rho)
}

/// The lag-1 autocorrelation of `v`, clamped to [0, 0.95] (0 for a constant series).
fn lag1(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var: f64 = v.iter().map(|x| (x - mean).powi(2)).sum();
    let cov: f64 = v.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum();
    if var > 0.0 {
        (cov / var).clamp(0.0, 0.95)
    } else {
        0.0
    }
}

/// The fewest nominal one-step surprises a threshold is measured from.
pub const MIN_TRANSITIONS: usize = 64;

/// The test's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CusumConfig {
    /// δ: the smallest shift of the score's mean (nominal standard deviations) the test is
    /// tuned for; the reference value is k = δ/2. 1.
    pub delta: f64,
    /// Nominal decisions per decision at or over h: the false-alarm budget. 10,000.
    pub budget: f64,
    /// Scores are clipped to ±clip. 3.
    pub clip: f64,
    /// G is capped at cap · h (> 1). 1.1.
    pub cap: f64,
    /// The bootstrap's shortest block (decisions); the scores' correlation length when
    /// longer. 32.
    pub block: usize,
    /// The bootstrap path's length (decisions). 100,000.
    pub path: usize,
}

impl Default for CusumConfig {
    fn default() -> Self {
        CusumConfig {
            delta: 1.0,
            budget: 10_000.0,
            clip: 3.0,
            cap: 1.1,
            block: 32,
            path: 100_000,
        }
    }
}

/// Why a threshold could not be measured.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DetectorError {
    /// Fewer nominal transitions than [`MIN_TRANSITIONS`].
    #[error("a CUSUM threshold needs at least {need} nominal transitions, got {got}")]
    TooFewTransitions {
        /// How many there were.
        got: usize,
        /// [`MIN_TRANSITIONS`].
        need: usize,
    },
    /// A setting outside its range.
    #[error("CUSUM setting {name} = {value} is out of range ({range})")]
    BadSetting {
        /// The field.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        range: &'static str,
    },
}

impl CusumConfig {
    /// Every field in its range.
    pub fn validate(&self) -> Result<(), DetectorError> {
        let bad = |name, value: f64, range| Err(DetectorError::BadSetting { name, value, range });
        if !(self.delta.is_finite() && self.delta > 0.0) {
            return bad("delta", self.delta, "> 0");
        }
        if !(self.budget.is_finite() && self.budget >= 10.0 && self.budget <= 1e7) {
            return bad("budget", self.budget, "10 ..= 1e7");
        }
        if !(self.clip.is_finite() && self.clip > self.delta / 2.0) {
            return bad("clip", self.clip, "> delta / 2");
        }
        if !(self.cap.is_finite() && self.cap > 1.0) {
            return bad("cap", self.cap, "> 1");
        }
        if self.block == 0 {
            return bad("block", 0.0, ">= 1");
        }
        if !(10_000..=10_000_000).contains(&self.path) {
            return bad("path", self.path as f64, "10,000 ..= 10,000,000");
        }
        Ok(())
    }
}

/// The test's nominal reference: where the scores are centred and scaled, and the threshold.
/// Measured once, on the calibration window, then fixed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CusumReference {
    /// m: the median of ln s at nominal.
    pub median: f64,
    /// σ: 1.4826 · MAD of ln s at nominal (floored at [`SCALE_FLOOR`]).
    pub scale: f64,
    /// k = δ/2.
    pub k: f64,
    /// The score clip.
    pub clip: f64,
    /// h: the alarm threshold.
    pub h: f64,
    /// G's cap, as a multiple of h.
    pub cap: f64,
    /// Nominal transitions it was measured on.
    pub transitions: usize,
}

impl CusumReference {
    /// The reference of `one_step` (nominal one-step surprises, in the order they happened):
    /// m and σ of their logs, then h by the block bootstrap of the module docs (seeded by
    /// `seed`). Allocates (once per calibration, not per step).
    pub fn measure(
        one_step: &[f64],
        cfg: &CusumConfig,
        seed: u64,
    ) -> Result<CusumReference, DetectorError> {
        cfg.validate()?;
        if one_step.len() < MIN_TRANSITIONS {
            return Err(DetectorError::TooFewTransitions {
                got: one_step.len(),
                need: MIN_TRANSITIONS,
            });
        }
        let mut logs: Vec<f64> = one_step.iter().map(|&s| log_surprise(s)).collect();
        let m = median(&mut logs);
        let mut dev: Vec<f64> = logs.iter().map(|l| (l - m).abs()).collect();
        let scale = (MAD_SCALE * median(&mut dev)).max(SCALE_FLOOR);
        let mut r = CusumReference {
            median: m,
            scale,
            k: cfg.delta / 2.0,
            clip: cfg.clip,
            h: f64::INFINITY,
            cap: cfg.cap,
            transitions: one_step.len(),
        };
        let scores: Vec<f64> = one_step.iter().map(|&s| r.score(s)).collect();
        let n = scores.len();
        // Blocks at least as long as the scores' correlation, so that the bootstrap keeps a
        // closed loop's wander (ln s and z share it: z is affine in ln s up to the clip).
        let block = cfg
            .block
            .max(correlation_length(&scores, 0.0, n / MIN_DRIFT_BLOCKS))
            .min(n);
        let len = cfg.path;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut g = 0.0f64;
        let mut path = Vec::with_capacity(len);
        while path.len() < len {
            let start = rng.random_range(0..n);
            for i in 0..block.min(len - path.len()) {
                g = (g + scores[(start + i) % n] - r.k).max(0.0);
                path.push(g);
            }
        }
        // The level with a share `p` of the path at or over it.
        let mut level = |p: f64| {
            let over = ((p * len as f64).floor() as usize).clamp(1, len - 1);
            let (_, &mut q, _) = path.select_nth_unstable_by(len - over, f64::total_cmp);
            q
        };
        let (h1, h2) = (level(P1), level(P2));
        let budget = TAIL_SAFETY * cfg.budget;
        let secant = if h2 > h1 {
            (P1 / P2).ln() / (h2 - h1)
        } else {
            f64::INFINITY
        };
        let theta = secant.min(adjustment(&scores, r.k));
        let h = if P2 * budget <= 1.0 || !theta.is_finite() {
            // G never rose past one level at nominal (every score below k): any h above one
            // clipped step's worth is out of reach.
            h2
        } else {
            h2 + (P2 * budget).ln() / theta
        };
        // At least one step's worth above k, so that a single clipped score never alarms.
        r.h = (h + f64::EPSILON).max(cfg.clip - r.k + f64::EPSILON);
        Ok(r)
    }

    /// z_t: the clipped standardised log of a one-step surprise; a NaN surprise scores the clip
    /// (the safe side: evidence of a change).
    pub fn score(&self, s: f64) -> f64 {
        let z = (log_surprise(s) - self.median) / self.scale;
        if z.is_nan() {
            self.clip
        } else {
            z.clamp(-self.clip, self.clip)
        }
    }
}

/// ln of a one-step surprise floored at [`SURPRISE_FLOOR`]; NaN stays NaN.
fn log_surprise(s: f64) -> f64 {
    if s.is_nan() {
        f64::NAN
    } else {
        s.max(SURPRISE_FLOOR).ln()
    }
}

/// A drift found inside a calibration window: the world moved at `at` and stayed moved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowDrift {
    /// The change point: the window's decisions `..at` are nominal (the reference is measured
    /// on them), `at..` shifted.
    pub at: usize,
    /// How far the shifted side's median block lies above the nominal side's, in the nominal
    /// side's σ (1.4826 · MAD of its ln s).
    pub size: f64,
    /// The same gap in the nominal side's wander (the robust spread of its block medians).
    pub separation: f64,
}

/// The autocorrelation of ln s under which two decisions count as apart: 0.2. The first lag
/// where the window's autocorrelation falls under it is [`window_drift`]'s block length.
pub const DRIFT_DECORRELATED: f64 = 0.2;

/// The shortest block: 50 decisions.
pub const MIN_DRIFT_BLOCK: usize = 50;

/// The fewest blocks a window is cut into: 8 (the block length is at most a window's eighth).
pub const MIN_DRIFT_BLOCKS: usize = 8;

/// The fewest blocks after a change point: 2, so that one odd stretch (a bad episode, a fall at
/// the window's end) is never a drift.
pub const MIN_SHIFTED_BLOCKS: usize = 2;

/// The fewest blocks before it: 3, the fewest whose spread means something.
pub const MIN_NOMINAL_BLOCKS: usize = 3;

/// The shortest window tested: 1,000 decisions.
pub const MIN_DRIFT_WINDOW: usize = 1_000;

/// How far above the nominal side the shifted side must lie, in the nominal side's σ: 2.
pub const DRIFT_SIZE: f64 = 2.0;

/// And in the nominal side's wander (its block medians' robust spread): 3.
pub const DRIFT_SEPARATION: f64 = 3.0;

/// [project] Did the world move inside a calibration window, and stay moved? A change-point
/// test on its one-step surprises (in the order they happened), built for a closed loop's
/// wander.
///
/// ```text
/// ℓ      the first lag at which the autocorrelation of ln s falls under 0.2
/// blocks B = n / L consecutive blocks,  L = clamp(ℓ, 50, n / 8);  b_j = median ln s of block j
/// cut c  shifted side H: the blocks after c; nominal side N: the blocks before it;
///        |H| ≥ 2, |N| ≥ 3, and every b in H above every b in N (complete separation)
/// gap    median_H(b) − median_N(b)
/// drift  gap ≥ 2·σ_N  and  gap ≥ 3·max(w_N, 1.2533·σ_N / sqrt(L/2))
///        σ_N: 1.4826·MAD of N's ln s,  w_N: 1.4826·MAD of N's block medians
/// ```
///
/// The cut with the largest gap in w_N is reported; `None`: no drift, or fewer than
/// [`MIN_DRIFT_WINDOW`] decisions. Allocates (once per calibration window).
///
/// Why so: in a closed loop the surprise wanders with where the L-layer takes the system.
/// Measured on the daemon's nominal windows (`rsca demo`'s CartPole, 500-step episodes): the
/// autocorrelation of ln s is still 0.5 at lag 100 and 0.25 at lag 200, and the medians of
/// 250-decision stretches swing over 1.8 nats, 2–3 per-decision σ, in runs of 500–1,000
/// decisions. A test that takes decisions, or 80-decision blocks, as exchangeable calls most of
/// those windows drifted (lag-1-corrected medians: 3 of 8 demo sessions; a block-rank
/// permutation test: p ≤ 0.005 on 9 of 12). Blocks one correlation length long are nearly
/// independent, and a drift must leave the whole envelope the nominal side visited, by a
/// margin in its own wander and in σ. Measured on 17 nominal windows (12 from `rsca demo`,
/// 5 from `rsca experiment detection --quick --lifecycle daemon`): none is a drift; with 3σ
/// added to the last quarter, 16 are, and with 3σ added to the first quarter (the world came
/// back, which this test no longer looks for, below) 14. The price is the small shift: one below
/// 2σ, or within the wander, is folded into the reference (the q = 0.999 surprise gate would
/// not fire on it either).
///
/// Why only a shift that lasts to the window's end: that is the one that would hide itself (the
/// gate, calibrated on it, could never fire on the world it is in). A window whose *first* part
/// is higher is what a session's start looks like: the first L-layer steps after a random-policy
/// warm-up recover from random states, and a Hopper's first episode lands. Measured:
/// `detection_mujoco.py` with the first version of this test, which also calibrated such windows
/// on their later part, put two of three Hopper sessions in Slow Mode on every nominal decision
/// (return 173 and 218 against 998). A shift that came and went inside the window only
/// widens the reference, so the gate stays able to fire on a larger one.
pub fn window_drift(one_step: &[f64]) -> Option<WindowDrift> {
    let n = one_step.len();
    if n < MIN_DRIFT_WINDOW {
        return None;
    }
    let logs: Vec<f64> = one_step.iter().map(|&s| log_surprise(s)).collect();
    // The median of a stretch's finite logs (NaN when it has none).
    let finite_median = |v: &[f64]| {
        let mut f: Vec<f64> = v.iter().copied().filter(|l| !l.is_nan()).collect();
        if f.is_empty() {
            f64::NAN
        } else {
            median(&mut f)
        }
    };
    let finite = |v: &[f64]| {
        v.iter()
            .copied()
            .filter(|l| !l.is_nan())
            .collect::<Vec<_>>()
    };
    let centre = finite_median(&logs);
    if centre.is_nan() {
        return None;
    }
    let block = correlation_length(&logs, centre, n / MIN_DRIFT_BLOCKS)
        .clamp(MIN_DRIFT_BLOCK, n / MIN_DRIFT_BLOCKS);
    let b = n / block;
    let bounds = |j: usize| j * n / b;
    let blocks: Vec<f64> = (0..b)
        .map(|j| finite_median(&logs[bounds(j)..bounds(j + 1)]))
        .collect();
    if blocks.iter().any(|m| m.is_nan()) {
        return None;
    }
    let robust = |v: &mut Vec<f64>| {
        let m = median(v);
        let mut dev: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
        (m, MAD_SCALE * median(&mut dev))
    };
    let mut best: Option<WindowDrift> = None;
    for c in MIN_NOMINAL_BLOCKS..=b.saturating_sub(MIN_SHIFTED_BLOCKS) {
        let (low, high) = blocks.split_at(c);
        let top = low.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if high.iter().any(|&x| x <= top) {
            continue;
        }
        let (m_low, wander) = robust(&mut low.to_vec());
        let (m_high, _) = robust(&mut high.to_vec());
        let (_, sigma) = robust(&mut finite(&logs[..bounds(c)]));
        let sigma = sigma.max(SCALE_FLOOR);
        let wander = wander.max(MEDIAN_SE * sigma / (block as f64 / 2.0).sqrt());
        let gap = m_high - m_low;
        let (size, separation) = (gap / sigma, gap / wander);
        if size >= DRIFT_SIZE
            && separation >= DRIFT_SEPARATION
            && best.is_none_or(|d| separation > d.separation)
        {
            best = Some(WindowDrift {
                at: bounds(c),
                size,
                separation,
            });
        }
    }
    best
}

/// √(π/2): a median's standard error over the mean's, for Gaussian data.
const MEDIAN_SE: f64 = 1.253_314_137_315_500_3;

/// The first lag (1..=max) at which the autocorrelation of `logs` about `centre` falls under
/// [`DRIFT_DECORRELATED`] (NaN counts as the centre); `max` if it never does.
fn correlation_length(logs: &[f64], centre: f64, max: usize) -> usize {
    let y: Vec<f64> = logs
        .iter()
        .map(|&l| if l.is_nan() { 0.0 } else { l - centre })
        .collect();
    let n = y.len();
    let var = y.iter().map(|v| v * v).sum::<f64>() / n as f64;
    if var <= 0.0 {
        return 1;
    }
    (1..max.max(1))
        .find(|&lag| {
            let c = y[..n - lag]
                .iter()
                .zip(&y[lag..])
                .map(|(a, b)| a * b)
                .sum::<f64>()
                / (n - lag) as f64;
            c / var < DRIFT_DECORRELATED
        })
        .unwrap_or(max)
}

/// The running statistic G_t. One f64: pushing allocates nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Cusum {
    g: f64,
}

impl Cusum {
    /// Adds one one-step surprise and returns G_t (module docs).
    pub fn push(&mut self, reference: &CusumReference, s: f64) -> f64 {
        let z = reference.score(s);
        self.g = (self.g + z - reference.k).clamp(0.0, reference.cap * reference.h);
        self.g
    }

    /// G_t.
    pub fn statistic(&self) -> f64 {
        self.g
    }

    /// The gate input τ · G_t / h: τ exactly at the threshold.
    pub fn input(&self, reference: &CusumReference, tau: f64) -> f64 {
        tau * self.g / reference.h
    }

    /// G_t ≥ h.
    pub fn alarm(&self, reference: &CusumReference) -> bool {
        self.g >= reference.h
    }

    /// Back to G = 0 (a new reference, a restored session).
    pub fn reset(&mut self) {
        self.g = 0.0;
    }

    /// G = min(G, h): the evidence kept up to the threshold, where the gate input is τ, so the
    /// next decisions' scores decide whether it rises over h again or falls (an episode's
    /// start under the gate's episode probe).
    pub fn hold_at_threshold(&mut self, reference: &CusumReference) {
        self.g = self.g.min(reference.h);
    }

    /// G is finite and non-negative (a deserialised state may not be).
    pub fn is_valid(&self) -> bool {
        self.g.is_finite() && self.g >= 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn unit(h: f64) -> CusumReference {
        CusumReference {
            median: 0.0,
            scale: 1.0,
            k: 0.5,
            clip: 3.0,
            h,
            cap: 2.0,
            transitions: 0,
        }
    }

    #[test]
    fn the_statistic_matches_hand_computed_values() {
        let r = unit(2.0);
        let mut c = Cusum::default();
        let e = std::f64::consts::E;
        // z = 1, 1, 1: G = 0.5, 1.0, 1.5; then z = −3: max(0, 1.5 − 3 − 0.5) = 0.
        let got: Vec<f64> = [e, e, e, e.powi(-3)]
            .iter()
            .map(|&s| c.push(&r, s))
            .collect();
        for (g, want) in got.iter().zip([0.5, 1.0, 1.5, 0.0]) {
            assert!((g - want).abs() < 1e-12, "{got:?}");
        }
        // z clipped at 3: G = 2.5, alarm (h = 2); then 5.0 capped at cap·h = 4.
        assert!((c.push(&r, e.powi(10)) - 2.5).abs() < 1e-12);
        assert!(c.alarm(&r));
        assert!((c.input(&r, 0.5) - 0.625).abs() < 1e-12);
        assert_eq!(c.push(&r, e.powi(10)), 4.0);
        // Held at the threshold: G = h, the input exactly τ; a G below h is left alone.
        let mut held = c;
        held.hold_at_threshold(&r);
        assert_eq!((held.statistic(), held.input(&r, 0.5)), (2.0, 0.5));
        let mut low = Cusum::default();
        low.push(&r, e);
        low.hold_at_threshold(&r);
        assert!((low.statistic() - 0.5).abs() < 1e-12);
        // A NaN surprise scores the clip; 0 scores −clip, never −∞.
        assert_eq!(r.score(f64::NAN), 3.0);
        assert_eq!(r.score(0.0), -3.0);
        // Back at nominal (z = 0) G falls by k a step: 4 → below h = 2 after 5 steps.
        let falls: Vec<bool> = (0..5).map(|_| c.push(&r, 1.0) >= 2.0).collect();
        assert_eq!(falls, [true, true, true, true, false]);
        c.reset();
        assert_eq!(c.statistic(), 0.0);
    }

    #[test]
    fn the_reference_centres_and_scales_the_logs() {
        // ln s cycles through 0.3, −0.2, 1.3, 0.3, 0.8, −0.7: median 0.3, MAD 0.5.
        let logs: Vec<f64> = (0..101)
            .map(|i| 0.3 + if i % 2 == 0 { 0.5 } else { -0.5 } * (i % 3) as f64)
            .collect();
        let s: Vec<f64> = logs.iter().map(|l| l.exp()).collect();
        let r = CusumReference::measure(&s, &CusumConfig::default(), 0).unwrap();
        let mut sorted = logs.clone();
        let m = median(&mut sorted);
        let mut dev: Vec<f64> = logs.iter().map(|l| (l - m).abs()).collect();
        let mad = median(&mut dev);
        assert!((r.median - m).abs() < 1e-12);
        assert!((r.scale - MAD_SCALE * mad).abs() < 1e-12);
        assert!(
            (r.median - 0.3).abs() < 1e-12 && (mad - 0.5).abs() < 1e-12,
            "{m} {mad}"
        );
        assert_eq!(r.k, 0.5);
        assert_eq!(r.transitions, 101);
    }

    #[test]
    fn the_threshold_is_deterministic_for_a_seed_and_settings_are_checked() {
        let s: Vec<f64> = (0..500)
            .map(|i| 1.0 + ((i * 7919) % 101) as f64 / 50.0)
            .collect();
        let cfg = CusumConfig::default();
        let a = CusumReference::measure(&s, &cfg, 3).unwrap();
        assert_eq!(a, CusumReference::measure(&s, &cfg, 3).unwrap());
        assert!(a.h.is_finite() && a.h >= cfg.clip - a.k);
        assert_eq!(
            CusumReference::measure(&s[..10], &cfg, 0),
            Err(DetectorError::TooFewTransitions { got: 10, need: 64 })
        );
        for bad in [
            CusumConfig { delta: 0.0, ..cfg },
            CusumConfig { budget: 1.0, ..cfg },
            CusumConfig { clip: 0.4, ..cfg },
            CusumConfig { cap: 1.0, ..cfg },
            CusumConfig { block: 0, ..cfg },
            CusumConfig { path: 10, ..cfg },
        ] {
            assert!(matches!(
                CusumReference::measure(&s, &bad, 0),
                Err(DetectorError::BadSetting { .. })
            ));
        }
    }

    /// A nominal stream like a model's one-step surprise: log-normal around `level`, AR(1)
    /// correlated, with rare large spikes (walls, contacts, falls).
    fn nominal(rng: &mut ChaCha8Rng, n: usize, sigma: f64, rho: f64, spikes: f64) -> Vec<f64> {
        let mut x = 0.0f64;
        (0..n)
            .map(|_| {
                let e: f64 = StandardNormal.sample(rng);
                x = rho * x + (1.0 - rho * rho).sqrt() * e;
                let spike = if rng.random::<f64>() < spikes {
                    50.0
                } else {
                    1.0
                };
                (sigma * x).exp() * spike
            })
            .collect()
    }

    /// [`nominal`] plus the closed loop's wander: every `episode` decisions the level moves to
    /// a fresh N(0, (wander·σ)²) offset (where the L-layer takes the system this episode).
    fn wandering(
        rng: &mut ChaCha8Rng,
        n: usize,
        sigma: f64,
        rho: f64,
        wander: f64,
        episode: usize,
    ) -> Vec<f64> {
        let mut v = nominal(rng, n, sigma, rho, 0.005);
        for ep in v.chunks_mut(episode) {
            let e: f64 = StandardNormal.sample(rng);
            let lift = (wander * sigma * e).exp();
            ep.iter_mut().for_each(|s| *s *= lift);
        }
        v
    }

    /// Real nominal calibration windows, recorded from the daemon's lifecycle (the file's
    /// header says where), as one-step surprises.
    fn recorded_windows() -> Vec<Vec<f64>> {
        include_str!("../tests/data/nominal_windows.csv")
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| {
                l.split(',')
                    .map(|x| x.parse::<f64>().unwrap().exp())
                    .collect()
            })
            .collect()
    }

    /// On recorded nominal windows, whose surprise swings by 2–3 σ between stretches of an
    /// episode, no drift is found (the test this replaced found one in 1 or 2 of 4 demo
    /// sessions); 4 σ added to the last quarter is found where it began; 4 σ added to the
    /// first quarter (a session's start) is not a drift.
    #[test]
    fn recorded_nominal_windows_show_no_drift_and_a_shift_in_them_is_found() {
        let windows = recorded_windows();
        assert_eq!(windows.len(), 3);
        for (i, w) in windows.iter().enumerate() {
            assert_eq!(w.len(), 5_000);
            assert_eq!(window_drift(w), None, "window {i}");
            let mut logs: Vec<f64> = w.iter().map(|s| s.ln()).collect();
            let m = median(&mut logs.clone());
            logs.iter_mut().for_each(|l| *l = (*l - m).abs());
            let sigma = MAD_SCALE * median(&mut logs);
            let rise = (4.0 * sigma).exp();
            let mut later = w.clone();
            later[3_750..].iter_mut().for_each(|s| *s *= rise);
            let d = window_drift(&later).unwrap_or_else(|| panic!("window {i}: later"));
            assert!(
                d.at.abs_diff(3_750) <= 5_000 / MIN_DRIFT_BLOCKS,
                "window {i}: {d:?}"
            );
            assert!(
                d.size >= DRIFT_SIZE && d.separation >= DRIFT_SEPARATION,
                "{d:?}"
            );
            let mut earlier = w.clone();
            earlier[..1_250].iter_mut().for_each(|s| *s *= rise);
            assert_eq!(
                window_drift(&earlier),
                None,
                "window {i}: a session's start"
            );
        }
    }

    /// On a closed loop's wander: calibrated on one recorded `rsca demo` window, the CUSUM stays
    /// under h over another session's window of the same loop (and its own), and a persistent
    /// shift of 2σ reaches h within 600 decisions (measured 365–556: the price of a threshold
    /// that covers the wander).
    #[test]
    fn on_recorded_windows_the_cusum_holds_at_nominal_and_fires_on_a_shift() {
        let w = recorded_windows();
        let cfg = CusumConfig::default();
        for (i, j) in [(0, 1), (1, 0), (0, 0), (1, 1), (2, 2)] {
            let r = CusumReference::measure(&w[i], &cfg, 7).unwrap();
            let mut c = Cusum::default();
            let over = w[j]
                .iter()
                .filter(|&&s| {
                    c.push(&r, s);
                    c.alarm(&r)
                })
                .count();
            assert_eq!(over, 0, "reference {i} on window {j} (h = {})", r.h);
            let rise = (2.0 * r.scale).exp();
            let mut c = Cusum::default();
            let first = w[j].iter().position(|&s| {
                c.push(&r, s * rise);
                c.alarm(&r)
            });
            assert!(first.is_some_and(|t| t < 600), "{first:?} (h = {})", r.h);
        }
    }

    /// The block length follows the stream's correlation: an AR(1) with ρ = 0.99 decorrelates
    /// under 0.2 at lag ln 0.2 / ln 0.99 ≈ 160; white noise at lag 1.
    #[test]
    fn the_block_length_is_the_correlation_length() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut x = 0.0f64;
        let ar: Vec<f64> = (0..200_000)
            .map(|_| {
                let e: f64 = StandardNormal.sample(&mut rng);
                x = 0.99 * x + e;
                x
            })
            .collect();
        let l = correlation_length(&ar, 0.0, 1_000);
        assert!((140..=180).contains(&l), "{l}");
        let white: Vec<f64> = (0..10_000)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        assert_eq!(correlation_length(&white, 0.0, 1_000), 1);
        // Too short, or all NaN: no test.
        assert_eq!(window_drift(&white[..999]), None);
        assert_eq!(window_drift(&[f64::NAN; 2_000]), None);
    }

    proptest! {
        // Statistical properties: a fixed stream of cases, so that CI is deterministic.
        #![proptest_config(ProptestConfig {
            cases: 8,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_cafe),
            ..ProptestConfig::default()
        })]

        /// A window of nominal surprises that wanders from episode to episode (by up to 0.6 σ,
        /// in episodes of 200 to 1,000 decisions) shows no drift; the same window with its last
        /// quarter raised by 4 nominal σ of the log shows one, with the change point within a
        /// block of where it happened; with its first quarter raised, none.
        #[test]
        fn a_drift_inside_the_window_is_found_where_it_began(
            seed in 0u64..1_000_000,
            sigma in 0.2f64..1.5,
            rho in 0.0f64..0.5,
            wander in 0.0f64..0.6,
            episode in 200usize..1000,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let window = wandering(&mut rng, 5_000, sigma, rho, wander, episode);
            prop_assert_eq!(window_drift(&window), None);
            let rise = (4.0 * sigma).exp();
            let mut later = window.clone();
            later[3_750..].iter_mut().for_each(|s| *s *= rise);
            let d = window_drift(&later);
            let at = d.map(|d| d.at);
            prop_assert!(at.is_some_and(|at| at.abs_diff(3_750) <= 5_000 / MIN_DRIFT_BLOCKS), "{:?}", d);
            // A raised first quarter is how a session starts (the L-layer recovering from the
            // warm-up's random states), not a world that moved: no drift.
            let mut earlier = window;
            earlier[..1_250].iter_mut().for_each(|s| *s *= rise);
            prop_assert_eq!(window_drift(&earlier), None);
        }

        /// Calibrated on a 5,000-decision window of a nominal stream, the share of a fresh
        /// stream's decisions at or over h stays within the budget, for lag-1
        /// autocorrelations up to 0.5 (48 cases passed once with another seed). At ρ ≈ 0.7
        /// fresh 4-million-decision streams measured 1.1–1.2× the budget: h extrapolates
        /// exponentially in θ, and θ's correction for ρ is what a 5,000-decision window
        /// measures least well.
        #[test]
        fn false_alarms_stay_within_the_budget(
            seed in 0u64..1_000_000,
            sigma in 0.2f64..1.5,
            rho in 0.0f64..0.5,
            spikes in 0.0f64..0.02,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let cfg = CusumConfig { budget: 1_000.0, ..CusumConfig::default() };
            let window = nominal(&mut rng, 5_000, sigma, rho, spikes);
            let r = CusumReference::measure(&window, &cfg, seed).unwrap();
            // 2 million decisions: G's excursions over h come in clusters tens of decisions
            // long, so a shorter stream measures its rate by a handful of them.
            let fresh = nominal(&mut rng, 2_000_000, sigma, rho, spikes);
            let mut c = Cusum::default();
            let alarms = fresh.iter().filter(|&&s| { c.push(&r, s); c.alarm(&r) }).count();
            prop_assert!(alarms as f64 <= fresh.len() as f64 / cfg.budget,
                "{alarms} alarms in {} (h = {})", fresh.len(), r.h);
        }

        /// A persistent rise of the typical surprise by 2 nominal standard deviations of its
        /// log, with the heavy tail unchanged, is detected within h/(2 − k) decisions plus 5
        /// spreads of that first passage (and within the issue's 50), and once the
        /// world is back the alarm ends: G's drift of −k takes T = (cap − 1)·h/k decisions
        /// from its cap down to h on average, and the first passage of a random walk with
        /// that drift and increments of variance v spreads by sqrt((cap − 1)·h·v/k³) (v ≤ 3
        /// for ρ ≤ 0.5); the alarm ends within T plus 5 such spreads.
        #[test]
        fn a_shift_of_the_typical_surprise_is_detected_and_released(
            seed in 0u64..1_000_000,
            sigma in 0.2f64..1.5,
            rho in 0.0f64..0.5,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let cfg = CusumConfig::default();
            let window = nominal(&mut rng, 5_000, sigma, rho, 0.01);
            let r = CusumReference::measure(&window, &cfg, seed).unwrap();
            let mut c = Cusum::default();
            for s in nominal(&mut rng, 200, sigma, rho, 0.01) { c.push(&r, s); }
            let shifted = nominal(&mut rng, 200, sigma, rho, 0.01);
            let rise = (2.0 * r.scale).exp();
            let delay = shifted.iter().position(|&s| { c.push(&r, s * rise); c.alarm(&r) });
            // Increments of 2 − k on average: h/(2 − k) decisions, spread as the release's.
            let mean = r.h / (2.0 - r.k);
            let within = (mean + 5.0 * (r.h * 3.0 / (2.0 - r.k).powi(3)).sqrt()).ceil() as usize;
            prop_assert!(delay.is_some_and(|d| d <= within.min(50)), "delay {delay:?} > {within}, h = {}", r.h);
            for s in shifted { c.push(&r, s * rise); }
            let back = nominal(&mut rng, 400, sigma, rho, 0.0);
            let release = back.iter().position(|&s| { c.push(&r, s); !c.alarm(&r) });
            let over = (r.cap - 1.0) * r.h;
            let bound = (over / r.k + 5.0 * (over * 3.0 / r.k.powi(3)).sqrt()).ceil() as usize;
            prop_assert!(release.is_some_and(|d| d <= bound), "release {release:?} > {bound}");
        }
    }
}
