//! The paper's measurements: hysteresis area (Eq. 7), chatter, compute savings, failure rate,
//! OOD variance increase (Table 1), survival margin (App. L, Eq. 37–38), buffer lag (§6.3) and
//! the statistics of §6.3 (mean ± SEM, paired Wilcoxon signed-rank, Bonferroni).
//!
//! Conventions shared by every function here:
//! - a function returning `Result` rejects structurally wrong input (empty, mismatched lengths,
//!   NaN or infinite values, out-of-range parameters) with a [`MetricsError`];
//! - a function returning `Option` answers `None` where the quantity is undefined (an empty
//!   sample, a zero denominator, a non-finite value), because a caller aggregating many runs
//!   must be able to tell "no value" from zero without a panic.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::spec::Mode;

/// Why a metric could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MetricsError {
    /// An input that must hold at least one value was empty.
    #[error("{what} is empty")]
    Empty {
        /// which input
        what: &'static str,
    },
    /// An input had fewer points than the metric needs.
    #[error("{what} has {got} points, at least {min} needed")]
    TooShort {
        /// which input
        what: &'static str,
        /// points received
        got: usize,
        /// points required
        min: usize,
    },
    /// Two inputs that pair up element by element had different lengths.
    #[error("{what} has length {got}, expected {expected}")]
    LengthMismatch {
        /// which input
        what: &'static str,
        /// its length
        got: usize,
        /// the length of the input it pairs with
        expected: usize,
    },
    /// A value was NaN or infinite.
    #[error("{what}[{index}] is not finite ({value})")]
    NonFinite {
        /// which input
        what: &'static str,
        /// element index
        index: usize,
        /// the offending value
        value: f64,
    },
    /// Difficulty levels must be strictly increasing.
    #[error("levels must be strictly increasing: levels[{index}] = {value} <= levels[{}]", index - 1)]
    NotIncreasing {
        /// index of the first level not above its predecessor
        index: usize,
        /// its value
        value: f64,
    },
    /// A parameter lay outside its open interval.
    #[error("{what} = {value} must lie in ({low}, {high})")]
    OutOfRange {
        /// which parameter
        what: &'static str,
        /// the value received
        value: f64,
        /// exclusive lower bound
        low: f64,
        /// exclusive upper bound
        high: f64,
    },
    /// A relative quantity was asked for against a reference of zero.
    #[error("{what}[{index}] is zero, a relative lag against it is undefined")]
    ZeroReference {
        /// which input
        what: &'static str,
        /// element index
        index: usize,
    },
    /// The survival margin would not fit in a `u32` step count.
    #[error("survival margin ln(tau)/ln(beta) = {ratio} steps is too long to count")]
    MarginTooLong {
        /// ln τ / ln β
        ratio: f64,
    },
    /// Every paired difference was zero: the signed-rank test has nothing to rank.
    #[error("all {0} paired differences are zero")]
    AllZeroDifferences(usize),
}

fn check_finite(what: &'static str, xs: &[f64]) -> Result<(), MetricsError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(MetricsError::NonFinite {
            what,
            index,
            value: xs[index],
        }),
        None => Ok(()),
    }
}

fn check_len(what: &'static str, xs: &[f64], expected: usize) -> Result<(), MetricsError> {
    if xs.len() == expected {
        Ok(())
    } else {
        Err(MetricsError::LengthMismatch {
            what,
            got: xs.len(),
            expected,
        })
    }
}

/// Mean of a sample, `None` if it is empty or holds a non-finite value.
fn finite_mean(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() || xs.iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(xs.iter().sum::<f64>() / xs.len() as f64)
}

// ---------------------------------------------------------------------------------------------
// Hysteresis area (Eq. 7)
// ---------------------------------------------------------------------------------------------

/// Normalised hysteresis area, Eq. 7 of the paper:
/// `(1/(Δmax − Δmin)) · ∫ |σ_load(Δ) − σ_unload(Δ)| dΔ`.
///
/// `levels` are the difficulty levels Δ, strictly increasing (an unloading sweep recorded from
/// hard to easy must be reversed first), at least two; `load` and `unload` are the Slow Mode
/// activation rates σ at those levels.
///
/// The integral is the trapezoid rule applied to the *absolute value of the linear interpolant*
/// of the difference `d = σ_load − σ_unload`: where `d` keeps its sign over a segment this is
/// the ordinary trapezoid `h·(|d₀| + |d₁|)/2`; where it changes sign, the segment is split at
/// the zero crossing and the two triangles are summed, `h·(d₀² + d₁²)/(2·(|d₀| + |d₁|))`.
/// A plain trapezoid of `|d|` would count a crossing segment as if the curves never met and
/// overstate the area of loops that cross. For activations in `[0, 1]` the result is in `[0, 1]`.
pub fn hysteresis_area(levels: &[f64], load: &[f64], unload: &[f64]) -> Result<f64, MetricsError> {
    if levels.len() < 2 {
        return Err(MetricsError::TooShort {
            what: "levels",
            got: levels.len(),
            min: 2,
        });
    }
    check_len("load", load, levels.len())?;
    check_len("unload", unload, levels.len())?;
    check_finite("levels", levels)?;
    check_finite("load", load)?;
    check_finite("unload", unload)?;
    if let Some(i) = (1..levels.len()).find(|&i| levels[i] <= levels[i - 1]) {
        return Err(MetricsError::NotIncreasing {
            index: i,
            value: levels[i],
        });
    }

    let mut integral = 0.0;
    for i in 1..levels.len() {
        let h = levels[i] - levels[i - 1];
        let d0 = load[i - 1] - unload[i - 1];
        let d1 = load[i] - unload[i];
        integral += if d0 * d1 >= 0.0 {
            h * (d0.abs() + d1.abs()) / 2.0
        } else {
            h * (d0 * d0 + d1 * d1) / (2.0 * (d0.abs() + d1.abs()))
        };
    }
    Ok(integral / (levels[levels.len() - 1] - levels[0]))
}

// ---------------------------------------------------------------------------------------------
// Chatter, compute savings, failure, OOD variance (§5.3, §5.5, §6.6, Table 1)
// ---------------------------------------------------------------------------------------------

/// Mode chatter of one episode (§5.6, Fig. 5): the number of steps whose mode differs from the
/// previous step's. An episode of `n` steps has at most `n − 1` switches; empty → 0.
pub fn chatter(modes: &[Mode]) -> usize {
    modes.windows(2).filter(|w| w[0] != w[1]).count()
}

/// Chatter reduction of §5.6 ("96% reduction"): `1 − chatter(β=0.9) / chatter(β=0)`.
///
/// `None` when the memoryless chatter is zero (nothing to reduce) or either value is not finite.
pub fn chatter_reduction(chatter_beta09: f64, chatter_beta0: f64) -> Option<f64> {
    if !chatter_beta09.is_finite() || !chatter_beta0.is_finite() || chatter_beta0 == 0.0 {
        return None;
    }
    Some(1.0 - chatter_beta09 / chatter_beta0)
}

/// Compute savings of Table 1 and §6.6: `1 − (H-layer calls of RSCA) / (H-layer calls of the
/// Full Ensemble)`. `None` when the Full Ensemble made no call.
pub fn compute_savings(h_calls: u64, h_calls_full: u64) -> Option<f64> {
    if h_calls_full == 0 {
        return None;
    }
    Some(1.0 - h_calls as f64 / h_calls_full as f64)
}

/// The CartPole failure threshold of §5.5: an episode with return below 195 failed.
pub const CARTPOLE_FAILURE_THRESHOLD: f64 = 195.0;

/// Failure rate of §5.5: the fraction of episodes whose return is `< threshold`
/// ([`CARTPOLE_FAILURE_THRESHOLD`] for CartPole).
///
/// `None` for no episodes or a NaN return or threshold (a NaN compares false and would
/// silently count as a success).
pub fn failure_rate(returns: &[f64], threshold: f64) -> Option<f64> {
    if returns.is_empty() || threshold.is_nan() || returns.iter().any(|r| r.is_nan()) {
        return None;
    }
    let failed = returns.iter().filter(|&&r| r < threshold).count();
    Some(failed as f64 / returns.len() as f64)
}

/// "OOD Variance ↑" of Table 1 (CartPole +57%): `mean(U_out) / mean(U_in) − 1`, the relative
/// increase of the ensemble variance U (Eq. 6) out of distribution over in distribution.
///
/// The two samples need not have the same length. `None` when either is empty or non-finite,
/// or when `mean(U_in)` is zero.
pub fn ood_variance_increase(u_in: &[f64], u_out: &[f64]) -> Option<f64> {
    let m_in = finite_mean(u_in)?;
    let m_out = finite_mean(u_out)?;
    if m_in == 0.0 {
        return None;
    }
    Some(m_out / m_in - 1.0)
}

// ---------------------------------------------------------------------------------------------
// Survival margin (App. L, Eq. 37–38)
// ---------------------------------------------------------------------------------------------
//
// Convention, used by all three functions: the margin is the number of steps n, counted from
// the last step of full threat, until α is *strictly* below τ, i.e. the smallest n with
// βⁿ < τ. Off the integers this is Eq. 38's ⌈ln τ / ln β⌉. When ln τ / ln β is an exact
// integer m, βᵐ = τ is not below τ, so the margin is m + 1 where Eq. 38's ceiling gives m
// (e.g. β = 0.5, τ = 0.25 → 3, not 2).

/// Half-width of the band around an integer ratio m = ln τ / ln β inside which the logarithms
/// cannot tell βᵐ from τ, so the comparison itself decides (see [`survival_margin_analytic`]).
/// Rounding in βᵐ (m products) and in the logarithms moves the ratio by about m·ε/|ln β|;
/// the band is a thousand times that.
fn tie_band(m: f64, beta: f64) -> f64 {
    1e3 * f64::EPSILON * m.max(1.0) / beta.ln().abs()
}

fn margin_ratio(beta: f64, tau: f64) -> Result<f64, MetricsError> {
    // `!(0 < x < 1)` also rejects NaN.
    if !(beta > 0.0 && beta < 1.0) {
        return Err(MetricsError::OutOfRange {
            what: "beta",
            value: beta,
            low: 0.0,
            high: 1.0,
        });
    }
    if !(tau > 0.0 && tau < 1.0) {
        return Err(MetricsError::OutOfRange {
            what: "tau",
            value: tau,
            low: 0.0,
            high: 1.0,
        });
    }
    let ratio = tau.ln() / beta.ln();
    // +1 for the strict-inequality step past an integer ratio.
    if ratio + 1.0 >= u32::MAX as f64 {
        return Err(MetricsError::MarginTooLong { ratio });
    }
    Ok(ratio)
}

/// α after `n` steps of Eq. 37 with α₀ = 1 and α_raw = 0, multiplied out as the gate does.
fn decayed_alpha(beta: f64, n: u32) -> f64 {
    (0..n).fold(1.0, |alpha, _| beta * alpha)
}

/// Survival margin, App. L Eq. 38: the steps the gate stays at or above τ after a full
/// activation (α = 1) once the threat vanishes (α_raw = 0): `⌈ln τ / ln β⌉`, with the strict
/// `α < τ` convention above at exact integers. β = 0.9, τ = 0.5 → 7.
///
/// β and τ must lie in the open interval (0, 1). Within rounding distance of an integer ratio m
/// the logarithms cannot resolve βᵐ against τ, so βᵐ is multiplied out as in
/// [`survival_margin_simulated`] and compared with τ directly, which keeps the two equal.
pub fn survival_margin_analytic(beta: f64, tau: f64) -> Result<u32, MetricsError> {
    let ratio = margin_ratio(beta, tau)?;
    let m = ratio.round();
    if (ratio - m).abs() <= tie_band(m, beta) {
        let m = m as u32;
        return Ok(if decayed_alpha(beta, m) < tau {
            m
        } else {
            m + 1
        });
    }
    Ok(ratio.floor() as u32 + 1)
}

/// Survival margin by running Eq. 37: α₀ = 1, α ← β·α + (1 − β)·0, counting the steps n until
/// αₙ < τ. Equal to [`survival_margin_analytic`] for every valid (β, τ) (same convention).
///
/// β and τ must lie in (0, 1); the loop runs at most ln τ / ln β + 1 steps.
pub fn survival_margin_simulated(beta: f64, tau: f64) -> Result<u32, MetricsError> {
    margin_ratio(beta, tau)?;
    let mut alpha = 1.0_f64;
    let mut n = 0_u32;
    while alpha >= tau {
        alpha = beta * alpha + (1.0 - beta) * 0.0;
        n += 1;
    }
    Ok(n)
}

/// Survival-margin events found in a gate trace, see [`survival_margin_events`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MarginEvents {
    /// One margin per complete event, in steps (same convention as Eq. 38 above).
    pub margins: Vec<u32>,
    /// Events still at or above τ when the trace ended.
    pub censored: usize,
    /// Events in which the threat came back (α_raw ≥ 0.5) before α fell below τ.
    pub interrupted: usize,
}

/// The threat indicator α_raw = σ(k(U − τ)) is 0.5 exactly where U crosses τ (Eq. 2).
const THREAT_LEVEL: f64 = 0.5;

/// Finds App. L's situation in a gate trace (α_raw and α of Eq. 2 per step) and measures each
/// margin: an event starts at a step `c` where α_raw falls from ≥ 0.5 at `c − 1` to < 0.5 at
/// `c` ("the threat vanishes") while α at `c − 1` is ≥ τ (Slow Mode). Its margin is `s − (c − 1)`
/// for the first `s ≥ c` with α_s < τ — counted from the last threatened step, as Eq. 38 counts
/// from α_t = 1, so a trace generated by Eq. 37 from α = 1 measures exactly the analytic value.
///
/// An event whose trace ends first is *censored* and one where α_raw returns to ≥ 0.5 first is
/// *interrupted*; neither has a margin (both are counted, not averaged), because a margin
/// truncated by the end of the trace or prolonged by a new threat is not App. L's quantity.
pub fn survival_margin_events(
    alpha_raw: &[f64],
    alpha: &[f64],
    tau: f64,
) -> Result<MarginEvents, MetricsError> {
    check_len("alpha", alpha, alpha_raw.len())?;
    check_finite("alpha_raw", alpha_raw)?;
    check_finite("alpha", alpha)?;
    check_finite("tau", &[tau])?;

    let mut events = MarginEvents {
        margins: Vec::new(),
        censored: 0,
        interrupted: 0,
    };
    for c in 1..alpha_raw.len() {
        let vanishes = alpha_raw[c - 1] >= THREAT_LEVEL && alpha_raw[c] < THREAT_LEVEL;
        if !vanishes || alpha[c - 1] < tau {
            continue;
        }
        let mut outcome = None;
        for s in c..alpha.len() {
            if alpha[s] < tau {
                outcome = Some(Ok((s - (c - 1)) as u32));
                break;
            }
            if alpha_raw[s] >= THREAT_LEVEL {
                outcome = Some(Err(()));
                break;
            }
        }
        match outcome {
            Some(Ok(m)) => events.margins.push(m),
            Some(Err(())) => events.interrupted += 1,
            None => events.censored += 1,
        }
    }
    Ok(events)
}

/// Measured survival margin (App. L): the mean margin over the complete events of
/// [`survival_margin_events`] (censored and interrupted events skipped). `Ok(None)` when the
/// trace has no complete event; errors on mismatched lengths or non-finite values.
pub fn survival_margin_measured(
    alpha_raw: &[f64],
    alpha: &[f64],
    tau: f64,
) -> Result<Option<f64>, MetricsError> {
    let events = survival_margin_events(alpha_raw, alpha, tau)?;
    if events.margins.is_empty() {
        return Ok(None);
    }
    let sum: f64 = events.margins.iter().map(|&m| f64::from(m)).sum();
    Ok(Some(sum / events.margins.len() as f64))
}

// ---------------------------------------------------------------------------------------------
// Buffer lag (§6.3)
// ---------------------------------------------------------------------------------------------

fn check_lag_inputs(env_level: &[f64], buffer_mean_level: &[f64]) -> Result<(), MetricsError> {
    if env_level.is_empty() {
        return Err(MetricsError::Empty { what: "env_level" });
    }
    check_len("buffer_mean_level", buffer_mean_level, env_level.len())?;
    check_finite("env_level", env_level)?;
    check_finite("buffer_mean_level", buffer_mean_level)?;
    if let Some(index) = env_level.iter().position(|&e| e == 0.0) {
        return Err(MetricsError::ZeroReference {
            what: "env_level",
            index,
        });
    }
    Ok(())
}

/// Buffer lag of §6.3 ("the buffer's mean gravity lags by ~15% during unloading: at g = 9.8 the
/// buffer's mean is ≈ 11.5"): the mean over the given points of the relative lag
/// `(buffer_mean − env) / env`, where `buffer_mean` is the mean difficulty tag of the replay
/// buffer's transitions and `env` the difficulty in force.
pub fn buffer_lag(env_level: &[f64], buffer_mean_level: &[f64]) -> Result<f64, MetricsError> {
    check_lag_inputs(env_level, buffer_mean_level)?;
    let sum: f64 = env_level
        .iter()
        .zip(buffer_mean_level)
        .map(|(&e, &b)| (b - e) / e)
        .sum();
    Ok(sum / env_level.len() as f64)
}

/// The §6.3 figure itself: the relative buffer lag at the last point only (the end of the
/// unloading sweep, back at nominal difficulty).
pub fn buffer_lag_at_end(
    env_level: &[f64],
    buffer_mean_level: &[f64],
) -> Result<f64, MetricsError> {
    check_lag_inputs(env_level, buffer_mean_level)?;
    let last = env_level.len() - 1;
    buffer_lag(&env_level[last..], &buffer_mean_level[last..])
}

// ---------------------------------------------------------------------------------------------
// Statistics (§6.3 "Statistical Methodology", Table 1, Fig. 1 error bars)
// ---------------------------------------------------------------------------------------------

/// Mean and standard error of the mean, as the paper's "± SEM (n = 10 seeds)" (Fig. 1):
/// SEM = s / √n with the n − 1 sample standard deviation s; a single value has SEM 0.
/// `None` for an empty sample or a non-finite value.
pub fn mean_sem(xs: &[f64]) -> Option<(f64, f64)> {
    let mean = finite_mean(xs)?;
    let n = xs.len();
    if n == 1 {
        return Some((mean, 0.0));
    }
    let ss: f64 = xs.iter().map(|x| (x - mean) * (x - mean)).sum();
    let sd = (ss / (n - 1) as f64).sqrt();
    Some((mean, sd / (n as f64).sqrt()))
}

/// Largest number of non-zero pairs for which [`wilcoxon_signed_rank`] enumerates the exact
/// null distribution (when there are no ties).
pub const WILCOXON_EXACT_MAX_N: usize = 25;

/// How a Wilcoxon p-value was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WilcoxonMethod {
    /// Exact null distribution of W⁺ (no ties, n ≤ [`WILCOXON_EXACT_MAX_N`]).
    Exact,
    /// Normal approximation with tie and continuity corrections.
    Normal,
}

/// Result of the paired, two-sided Wilcoxon signed-rank test (§6.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Wilcoxon {
    /// Pairs with a non-zero difference (zeros are dropped).
    pub n: usize,
    /// Sum of the ranks of positive differences `x − y > 0`.
    pub w_plus: f64,
    /// Sum of the ranks of negative differences.
    pub w_minus: f64,
    /// The test statistic `min(W⁺, W⁻)`.
    pub statistic: f64,
    /// Two-sided p-value, `min(1, 2·P(W ≤ statistic))`.
    pub p_value: f64,
    /// Exact or normal approximation.
    pub method: WilcoxonMethod,
}

/// Paired two-sided Wilcoxon signed-rank test on `x − y`, the paper's test of loading against
/// unloading activation at matched levels (§6.3, Table 1).
///
/// Convention (that of `scipy.stats.wilcoxon(x, y, zero_method="wilcox")`):
/// - zero differences are dropped (Wilcoxon's method) and `n` counts the rest; `|x − y|` is
///   ranked with average ranks for ties (exact floating-point equality);
/// - with no ties and `n ≤ 25`: the exact null distribution of W⁺ (every one of the 2ⁿ sign
///   patterns equally likely, counted by dynamic programming over rank sums), p = `min(1,
///   2·P(W⁺ ≤ statistic))` — scipy's `method="exact"`;
/// - otherwise the normal approximation: mean n(n+1)/4, variance n(n+1)(2n+1)/24 −
///   Σ(t³ − t)/48 over tie groups of size t, continuity correction 0.5 toward the mean,
///   `z = (statistic − mean + 0.5)/sd` (z = 0 when statistic = mean), p = `min(1, 2·Φ(z))` —
///   scipy's `method="asymptotic", correction=True` (scipy's default is `correction=False`).
///
/// Errors on mismatched lengths, empty or non-finite input, and when every difference is zero.
pub fn wilcoxon_signed_rank(x: &[f64], y: &[f64]) -> Result<Wilcoxon, MetricsError> {
    if x.is_empty() {
        return Err(MetricsError::Empty { what: "x" });
    }
    check_len("y", y, x.len())?;
    check_finite("x", x)?;
    check_finite("y", y)?;

    let d: Vec<f64> = x
        .iter()
        .zip(y)
        .map(|(a, b)| a - b)
        .filter(|&d| d != 0.0)
        .collect();
    let n = d.len();
    if n == 0 {
        return Err(MetricsError::AllZeroDifferences(x.len()));
    }

    let (ranks, tie_term) = average_ranks_abs(&d);
    let (mut w_plus, mut w_minus) = (0.0, 0.0);
    for (di, r) in d.iter().zip(&ranks) {
        if *di > 0.0 {
            w_plus += r;
        } else {
            w_minus += r;
        }
    }
    let statistic = w_plus.min(w_minus);
    let nf = n as f64;
    let mean = nf * (nf + 1.0) / 4.0;

    let (p_value, method) = if tie_term == 0.0 && n <= WILCOXON_EXACT_MAX_N {
        // Without ties every rank is an integer, so the statistic is one.
        let p = 2.0 * exact_signed_rank_cdf(n, statistic as usize);
        (p.min(1.0), WilcoxonMethod::Exact)
    } else {
        let var = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - tie_term / 48.0;
        let z = if statistic < mean {
            (statistic - mean + 0.5) / var.sqrt()
        } else {
            0.0
        };
        ((2.0 * normal_cdf(z)).min(1.0), WilcoxonMethod::Normal)
    };

    Ok(Wilcoxon {
        n,
        w_plus,
        w_minus,
        statistic,
        p_value,
        method,
    })
}

/// Average ranks (1-based) of `|d|`, and the tie term Σ(t³ − t) over tie groups.
fn average_ranks_abs(d: &[f64]) -> (Vec<f64>, f64) {
    let mut order: Vec<usize> = (0..d.len()).collect();
    order.sort_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs()));
    let mut ranks = vec![0.0; d.len()];
    let mut tie_term = 0.0;
    let mut start = 0;
    while start < order.len() {
        let value = d[order[start]].abs();
        let mut end = start + 1;
        while end < order.len() && d[order[end]].abs() == value {
            end += 1;
        }
        // Positions start..end hold ranks start+1 ..= end; their average:
        let avg = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = avg;
        }
        let t = (end - start) as f64;
        tie_term += t * t * t - t;
        start = end;
    }
    (ranks, tie_term)
}

/// P(W⁺ ≤ k) under H₀ for n untied ranks: the number of subsets of {1..n} with sum ≤ k over 2ⁿ.
fn exact_signed_rank_cdf(n: usize, k: usize) -> f64 {
    let max = n * (n + 1) / 2;
    // counts[s] = number of subsets of the ranks seen so far summing to s; ≤ 2^25 fits u64.
    let mut counts = vec![0_u64; max + 1];
    counts[0] = 1;
    for r in 1..=n {
        for s in (r..=max).rev() {
            counts[s] += counts[s - r];
        }
    }
    let below: u64 = counts[..=k.min(max)].iter().sum();
    below as f64 / (1_u64 << n) as f64
}

/// Standard normal CDF Φ(z) = erfc(−z/√2)/2.
fn normal_cdf(z: f64) -> f64 {
    0.5 * erfc(-z / std::f64::consts::SQRT_2)
}

/// Complementary error function to ~1e-15 relative accuracy, since std has none on stable.
/// A positive-term series for erf where it converges fast (no cancellation), Lentz's continued
/// fraction for the tail, where 1 − erf would lose the small p-values' digits.
fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x < 2.0 {
        // erf(x) = 2/√π · e^{−x²} · Σ 2ⁿ x^{2n+1} / (1·3·…·(2n+1))
        let mut term = x;
        let mut sum = x;
        let mut k = 0.0;
        while term > sum * 1e-17 {
            k += 1.0;
            term *= 2.0 * x * x / (2.0 * k + 1.0);
            sum += term;
        }
        return 1.0 - 2.0 / std::f64::consts::PI.sqrt() * (-x * x).exp() * sum;
    }
    if x > 27.0 {
        return 0.0;
    }
    // erfc(x) = e^{−x²}/√π · 1/(x + (1/2)/(x + 1/(x + (3/2)/(x + 2/(x + …)))))
    let tiny = 1e-300;
    let mut f = x;
    let mut c = x;
    let mut d = 0.0;
    for j in 1..300 {
        let a = j as f64 / 2.0;
        d = x + a * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = x + a / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() / std::f64::consts::PI.sqrt() / f
}

/// Bonferroni correction of §6.3 (4 environments, threshold 0.05/4): `min(1, p·m)`.
///
/// `m = 0` (no test run) returns `p` unchanged rather than 0, which would read as significant;
/// a NaN `p` stays NaN.
pub fn bonferroni(p: f64, m: usize) -> f64 {
    if p.is_nan() {
        return p;
    }
    (p * m.max(1) as f64).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    // --- Eq. 7 ---

    #[test]
    fn metrics_area_identical_curves_is_zero() {
        let lv = [9.8, 10.0, 10.2, 10.4];
        let s = [0.1, 0.4, 0.9, 1.0];
        assert_eq!(hysteresis_area(&lv, &s, &s).unwrap(), 0.0);
    }

    #[test]
    fn metrics_area_full_separation_is_one() {
        let lv = [9.8, 11.0, 12.5, 15.0];
        assert_eq!(hysteresis_area(&lv, &[0.0; 4], &[1.0; 4]).unwrap(), 1.0);
        assert_eq!(hysteresis_area(&lv, &[1.0; 4], &[0.0; 4]).unwrap(), 1.0);
    }

    #[test]
    fn metrics_area_splits_segments_at_sign_change() {
        // d = load − unload = −1, +1, −1: each unit segment is two triangles of base 1/2,
        // height 1 → 1/2 per segment, 1 in total over a range of 2 → 0.5.
        // A plain trapezoid of |d| would say 1.0.
        let a = hysteresis_area(&[0.0, 1.0, 2.0], &[0.0, 1.0, 0.0], &[1.0, 0.0, 1.0]).unwrap();
        assert!(close(a, 0.5, 1e-15), "{a}");
        // Uneven crossing: levels 0..2, d = −0.2 → +0.6 crosses at Δ = 0.5;
        // triangles 0.5·0.2/2 + 1.5·0.6/2 = 0.05 + 0.45 = 0.5, over range 2 → 0.25.
        let a = hysteresis_area(&[0.0, 2.0], &[0.3, 0.9], &[0.5, 0.3]).unwrap();
        assert!(close(a, 0.25, 1e-15), "{a}");
    }

    #[test]
    fn metrics_area_trapezoid_without_crossing() {
        // d = 0, 0.5, 0.5, 0 on levels 0, 1, 3, 4: 0.25 + 1.0 + 0.25 = 1.5, over 4 → 0.375.
        let a = hysteresis_area(
            &[0.0, 1.0, 3.0, 4.0],
            &[0.2, 0.9, 1.0, 0.6],
            &[0.2, 0.4, 0.5, 0.6],
        )
        .unwrap();
        assert!(close(a, 0.375, 1e-15), "{a}");
    }

    #[test]
    fn metrics_area_rejects_bad_input() {
        assert_eq!(
            hysteresis_area(&[1.0], &[0.0], &[0.0]),
            Err(MetricsError::TooShort {
                what: "levels",
                got: 1,
                min: 2
            })
        );
        assert_eq!(
            hysteresis_area(&[1.0, 2.0], &[0.0], &[0.0, 0.0]),
            Err(MetricsError::LengthMismatch {
                what: "load",
                got: 1,
                expected: 2
            })
        );
        assert!(matches!(
            hysteresis_area(&[1.0, 2.0], &[0.0, f64::NAN], &[0.0, 0.0]),
            Err(MetricsError::NonFinite {
                what: "load",
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            hysteresis_area(&[2.0, 1.0], &[0.0, 0.0], &[0.0, 0.0]),
            Err(MetricsError::NotIncreasing { index: 1, .. })
        ));
        assert!(matches!(
            hysteresis_area(&[1.0, 1.0], &[0.0, 0.0], &[0.0, 0.0]),
            Err(MetricsError::NotIncreasing { index: 1, .. })
        ));
    }

    fn sweep() -> impl Strategy<Value = (Vec<f64>, Vec<f64>, Vec<f64>)> {
        (2_usize..40).prop_flat_map(|n| {
            (
                proptest::collection::vec(1e-3_f64..5.0, n),
                proptest::collection::vec(0.0_f64..=1.0, n),
                proptest::collection::vec(0.0_f64..=1.0, n),
                -20.0_f64..20.0,
            )
                .prop_map(|(steps, load, unload, start)| {
                    let levels = steps
                        .iter()
                        .scan(start, |x, s| {
                            *x += s;
                            Some(*x)
                        })
                        .collect();
                    (levels, load, unload)
                })
        })
    }

    proptest! {
        #[test]
        fn metrics_area_in_unit_interval_and_symmetric((levels, load, unload) in sweep()) {
            let a = hysteresis_area(&levels, &load, &unload).unwrap();
            prop_assert!((0.0..=1.0 + 1e-12).contains(&a), "area {}", a);
            let b = hysteresis_area(&levels, &unload, &load).unwrap();
            prop_assert!((a - b).abs() <= 1e-12);
            // |∫d| ≤ ∫|d| ≤ ∫ of the plain trapezoid of |d|.
            let mut signed = 0.0;
            let mut plain = 0.0;
            for i in 1..levels.len() {
                let h = levels[i] - levels[i - 1];
                let (d0, d1) = (load[i - 1] - unload[i - 1], load[i] - unload[i]);
                signed += h * (d0 + d1) / 2.0;
                plain += h * (d0.abs() + d1.abs()) / 2.0;
            }
            let range = levels[levels.len() - 1] - levels[0];
            prop_assert!((signed / range).abs() <= a + 1e-12);
            prop_assert!(a <= plain / range + 1e-12);
        }
    }

    // --- chatter, savings, failure, OOD ---

    #[test]
    fn metrics_chatter_counts_switches() {
        use Mode::{Fast as F, Slow as S};
        assert_eq!(chatter(&[]), 0);
        assert_eq!(chatter(&[S]), 0);
        assert_eq!(chatter(&[F, F, F]), 0);
        // F→S, S→F, F→S, S→F, F→S
        assert_eq!(chatter(&[F, S, S, F, S, F, F, F, S]), 5);
        assert_eq!(chatter(&[S, F, S, F]), 3);
    }

    #[test]
    fn metrics_chatter_reduction_and_savings() {
        // The paper's §5.6 figures: 25.1 → 1.0 switches/episode is a 96% reduction.
        let r = chatter_reduction(1.0, 25.1).unwrap();
        assert!(close(r, 1.0 - 1.0 / 25.1, 1e-15));
        assert!((r - 0.96).abs() < 0.005);
        assert_eq!(chatter_reduction(3.0, 0.0), None);
        assert_eq!(chatter_reduction(f64::NAN, 2.0), None);
        assert_eq!(compute_savings(60, 100), Some(0.4));
        assert_eq!(compute_savings(0, 100), Some(1.0));
        assert_eq!(compute_savings(5, 0), None);
    }

    #[test]
    fn metrics_failure_rate_is_strictly_below_threshold() {
        let r = [500.0, 195.0, 194.9, 12.0];
        assert_eq!(failure_rate(&r, CARTPOLE_FAILURE_THRESHOLD), Some(0.5));
        assert_eq!(failure_rate(&[], 195.0), None);
        assert_eq!(failure_rate(&[200.0, f64::NAN], 195.0), None);
        assert_eq!(failure_rate(&[200.0], f64::NAN), None);
    }

    #[test]
    fn metrics_ood_variance_increase() {
        // mean_out 1.57 over mean_in 1.0 → +57% (Table 1, CartPole).
        let v = ood_variance_increase(&[0.5, 1.5], &[1.57, 1.0, 2.14]).unwrap();
        assert!(close(v, 0.57, 1e-12), "{v}");
        assert_eq!(ood_variance_increase(&[], &[1.0]), None);
        assert_eq!(ood_variance_increase(&[0.0, 0.0], &[1.0]), None);
        assert_eq!(ood_variance_increase(&[1.0], &[f64::INFINITY]), None);
    }

    // --- App. L ---

    #[test]
    fn metrics_survival_margin_paper_value() {
        assert_eq!(survival_margin_analytic(0.9, 0.5), Ok(7));
        assert_eq!(survival_margin_simulated(0.9, 0.5), Ok(7));
        // 0.9^6 = 0.531 ≥ 0.5 > 0.478 = 0.9^7
        assert!(0.9_f64.powi(6) >= 0.5 && 0.9_f64.powi(7) < 0.5);
    }

    #[test]
    fn metrics_survival_margin_exact_integer_ratio_is_one_past_ceiling() {
        // Powers of two are exact in f64: 0.5² = 0.25 = τ is not < τ, so 3 steps (Eq. 38's
        // ceiling alone would give 2).
        for (beta, tau, m) in [
            (0.5, 0.25, 3),
            (0.5, 0.5, 2),
            (0.25, 0.0625, 3),
            (0.75, 0.5625, 3),
        ] {
            assert_eq!(survival_margin_analytic(beta, tau), Ok(m), "{beta} {tau}");
            assert_eq!(survival_margin_simulated(beta, tau), Ok(m), "{beta} {tau}");
        }
        // Just above and below the tie, the ordinary ceiling.
        assert_eq!(survival_margin_analytic(0.5, 0.25 + 1e-12), Ok(2));
        assert_eq!(survival_margin_analytic(0.5, 0.25 - 1e-12), Ok(3));
        // β close to τ: one step already suffices.
        assert_eq!(survival_margin_analytic(0.4, 0.5), Ok(1));
        assert_eq!(survival_margin_simulated(0.4, 0.5), Ok(1));
    }

    #[test]
    fn metrics_survival_margin_rejects_bad_parameters() {
        for (beta, tau) in [
            (0.0, 0.5),
            (1.0, 0.5),
            (f64::NAN, 0.5),
            (0.9, 0.0),
            (0.9, 1.0),
            (0.9, -0.1),
        ] {
            assert!(
                matches!(
                    survival_margin_analytic(beta, tau),
                    Err(MetricsError::OutOfRange { .. })
                ),
                "{beta} {tau}"
            );
            assert!(survival_margin_simulated(beta, tau).is_err());
        }
        assert!(matches!(
            survival_margin_analytic(1.0 - 1e-15, 1e-300),
            Err(MetricsError::MarginTooLong { .. })
        ));
        assert!(matches!(
            survival_margin_simulated(1.0 - 1e-15, 1e-300),
            Err(MetricsError::MarginTooLong { .. })
        ));
    }

    proptest! {
        #[test]
        fn metrics_survival_margin_analytic_equals_simulated(
            beta in 0.01_f64..0.9999, tau in 0.001_f64..0.999
        ) {
            let a = survival_margin_analytic(beta, tau).unwrap();
            prop_assert_eq!(Ok(a), survival_margin_simulated(beta, tau));
            // The defining property: β^(a−1) ≥ τ > β^a.
            prop_assert!(decayed_alpha(beta, a) < tau);
            prop_assert!(decayed_alpha(beta, a - 1) >= tau);
        }

        #[test]
        fn metrics_survival_margin_ties_agree(beta in 0.05_f64..0.9999, m in 1_u32..60) {
            // τ = β^m exactly as the gate multiplies it out: α_m = τ is not < τ.
            let tau = decayed_alpha(beta, m);
            prop_assume!(tau > 0.0);
            prop_assert_eq!(survival_margin_analytic(beta, tau), Ok(m + 1));
            prop_assert_eq!(survival_margin_simulated(beta, tau), Ok(m + 1));
        }
    }

    /// α_raw and α of Eq. 2 for a given α_raw sequence, from α₀ = 0.
    fn gate_trace(beta: f64, alpha_raw: &[f64]) -> Vec<f64> {
        alpha_raw
            .iter()
            .scan(0.0, |a, &r| {
                *a = beta * *a + (1.0 - beta) * r;
                Some(*a)
            })
            .collect()
    }

    #[test]
    fn metrics_survival_margin_measured_on_gate_traces() {
        // From α = 1 exactly, the measured margin is the analytic one.
        let mut raw = vec![1.0; 5];
        raw.extend([0.0; 20]);
        let mut alpha = vec![1.0; 5];
        alpha.extend((1..=20).map(|n| 0.9_f64.powi(n)));
        assert_eq!(survival_margin_measured(&raw, &alpha, 0.5), Ok(Some(7.0)));

        // Eq. 2 run from α₀ = 0 with 50 threatened steps: α = 1 − 0.9⁵⁰ ≈ 0.9948, then
        // 0.9948·0.9⁶ = 0.528 ≥ 0.5 > 0.475 = 0.9948·0.9⁷ → 7; 40 threatened steps
        // (α ≈ 0.9852) still give 7; a second event censored at the end of the trace.
        let mut raw = vec![1.0; 50];
        raw.extend([0.0; 30]);
        raw.extend([1.0; 40]);
        raw.extend([0.0; 30]);
        raw.extend([1.0; 40]);
        raw.extend([0.0; 3]);
        let alpha = gate_trace(0.9, &raw);
        let ev = survival_margin_events(&raw, &alpha, 0.5).unwrap();
        assert_eq!(ev.margins, vec![7, 7]);
        assert_eq!(ev.censored, 1);
        assert_eq!(ev.interrupted, 0);
        assert_eq!(survival_margin_measured(&raw, &alpha, 0.5), Ok(Some(7.0)));

        // Threat returns after 3 steps: interrupted; β = 0 leaves in one step.
        let raw = [1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0];
        let alpha = [1.0, 1.0, 0.9, 0.81, 0.729, 0.9, 0.9, 0.3, 0.1];
        let ev = survival_margin_events(&raw, &alpha, 0.5).unwrap();
        assert_eq!(
            ev,
            MarginEvents {
                margins: vec![1],
                censored: 0,
                interrupted: 1
            }
        );
        // In Fast Mode when the threat vanishes: no event.
        assert_eq!(
            survival_margin_measured(&[1.0, 0.0, 0.0], &[0.3, 0.2, 0.1], 0.5),
            Ok(None)
        );
        assert_eq!(survival_margin_measured(&[], &[], 0.5), Ok(None));
    }

    #[test]
    fn metrics_survival_margin_measured_rejects_bad_input() {
        assert!(matches!(
            survival_margin_measured(&[1.0, 0.0], &[1.0], 0.5),
            Err(MetricsError::LengthMismatch { .. })
        ));
        assert!(matches!(
            survival_margin_measured(&[1.0, f64::NAN], &[1.0, 1.0], 0.5),
            Err(MetricsError::NonFinite {
                what: "alpha_raw",
                ..
            })
        ));
        assert!(matches!(
            survival_margin_measured(&[1.0, 0.0], &[1.0, 1.0], f64::NAN),
            Err(MetricsError::NonFinite { what: "tau", .. })
        ));
    }

    // --- §6.3 buffer lag ---

    #[test]
    fn metrics_buffer_lag() {
        // The paper's point: g = 9.8 in force, buffer mean 11.5 → (11.5 − 9.8)/9.8 = 17.3%.
        let end = buffer_lag_at_end(&[12.0, 9.8], &[12.5, 11.5]).unwrap();
        assert!(close(end, 1.7 / 9.8, 1e-12), "{end}");
        let mean = buffer_lag(&[10.0, 20.0], &[11.0, 18.0]).unwrap();
        assert!(close(mean, (0.1 - 0.1) / 2.0, 1e-15), "{mean}");
        let mean = buffer_lag(&[10.0, 20.0], &[12.0, 23.0]).unwrap();
        assert!(close(mean, (0.2 + 0.15) / 2.0, 1e-15), "{mean}");
        assert_eq!(
            buffer_lag(&[], &[]),
            Err(MetricsError::Empty { what: "env_level" })
        );
        assert!(matches!(
            buffer_lag(&[1.0], &[1.0, 2.0]),
            Err(MetricsError::LengthMismatch { .. })
        ));
        assert_eq!(
            buffer_lag(&[1.0, 0.0], &[1.0, 2.0]),
            Err(MetricsError::ZeroReference {
                what: "env_level",
                index: 1
            })
        );
        assert!(matches!(
            buffer_lag_at_end(&[1.0], &[f64::NAN]),
            Err(MetricsError::NonFinite { .. })
        ));
    }

    // --- statistics ---

    #[test]
    fn metrics_mean_sem() {
        // 2, 4, 4, 4, 5, 5, 7, 9: mean 5, Σ(x−m)² = 32, s = √(32/7), SEM = s/√8.
        let (m, sem) = mean_sem(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!(m, 5.0);
        assert!(close(sem, (32.0_f64 / 7.0).sqrt() / 8.0_f64.sqrt(), 1e-15));
        assert_eq!(mean_sem(&[3.5]), Some((3.5, 0.0)));
        assert_eq!(mean_sem(&[]), None);
        assert_eq!(mean_sem(&[1.0, f64::NAN]), None);
    }

    #[test]
    fn metrics_bonferroni() {
        assert_eq!(bonferroni(0.003, 4), 0.012);
        assert_eq!(bonferroni(0.3, 4), 1.0);
        assert_eq!(bonferroni(0.02, 0), 0.02);
        assert!(bonferroni(f64::NAN, 4).is_nan());
    }

    #[test]
    fn metrics_normal_cdf_reference_values() {
        // scipy 1.17.1 `scipy.stats.norm.cdf(z)`
        let cases = [
            (0.0, 0.5),
            (-0.3, 0.3820885778110474),
            (-1.0, 0.15865525393145707),
            (1.5, 0.9331927987311419),
            (-1.959963984540054, 0.025),
            (-2.2, 0.013903447513498595),
            (-3.0, 0.0013498980316300933),
            (-5.0, 2.866515718791933e-07),
            (-8.0, 6.22096057427174e-16),
            (-12.0, 1.776482112077653e-33),
        ];
        for (z, p) in cases {
            let got = normal_cdf(z);
            assert!(close(got / p, 1.0, 1e-13), "{z}: {got} vs {p}");
        }
    }

    fn zeros(n: usize) -> Vec<f64> {
        vec![0.0; n]
    }

    /// Asserts the test's statistic, p-value (relative 1e-12) and method.
    fn check_wilcoxon(x: &[f64], y: &[f64], stat: f64, p: f64, method: WilcoxonMethod) {
        let w = wilcoxon_signed_rank(x, y).unwrap();
        assert_eq!(w.statistic, stat, "{w:?}");
        assert_eq!(w.method, method, "{w:?}");
        assert!(close(w.p_value, p, 1e-12), "{w:?} expected p {p}");
    }

    #[test]
    fn metrics_wilcoxon_exact_matches_tables_and_scipy() {
        use WilcoxonMethod::Exact;
        // All n differences positive: p = 2/2ⁿ (n = 5 → 1/16, n = 6 → 1/32; the smallest
        // attainable two-sided p, which is why n = 5 can never reach 0.05/… after Bonferroni).
        // These and the rest: scipy 1.17.1 `wilcoxon(x, y, method="exact")`.
        check_wilcoxon(&[1., 2., 3., 4., 5.], &zeros(5), 0.0, 0.0625, Exact);
        check_wilcoxon(&[1., 2., 3., 4., 5., 6.], &zeros(6), 0.0, 0.03125, Exact);
        let all25: Vec<f64> = (1..=25).map(f64::from).collect();
        check_wilcoxon(&all25, &zeros(25), 0.0, 5.960464477539063e-08, Exact);
        // n = 10: the published two-sided 5% critical value is T = 8 (p = 0.0488 ≤ 0.05),
        // T = 9 is not significant (0.0645).
        let d8 = [1., 2., -3., 4., -5., 6., 7., 8., 9., 10.];
        check_wilcoxon(&d8, &zeros(10), 8.0, 0.048828125, Exact);
        let d9 = [1., 2., 3., 4., 5., 6., 7., 8., -9., 10.];
        check_wilcoxon(&d9, &zeros(10), 9.0, 0.064453125, Exact);
        // n = 10 activation rates; 0.55−0.58 and 0.47−0.50 differ in the last bit, so no tie.
        let x10 = [0.61, 0.72, 0.55, 0.80, 0.64, 0.47, 0.70, 0.66, 0.59, 0.75];
        let y10 = [0.52, 0.60, 0.58, 0.49, 0.41, 0.50, 0.38, 0.71, 0.33, 0.45];
        check_wilcoxon(&x10, &y10, 6.0, 0.02734375, Exact);
        // Zeros dropped before the exact test: 7 pairs, 2 zeros → n = 5.
        let xz = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let yz = [1.0, 2.5, 1.0, 4.0, 2.0, 9.5, 3.0];
        check_wilcoxon(&xz, &yz, 5.0, 0.625, Exact);
        assert_eq!(wilcoxon_signed_rank(&xz, &yz).unwrap().n, 5);
        let d20 = [
            3., -1., 4., 1.5, -5., 9., 2.5, -6., 5.5, 3.5, -8.5, 9.7, -0.3, 11., 12., -13., 14.,
            15., -16., 17.,
        ];
        check_wilcoxon(&d20, &zeros(20), 67.0, 0.16495704650878906, Exact);
        // Near-symmetric (W⁺ 17, W⁻ 19) and exactly symmetric (p clipped to 1).
        check_wilcoxon(
            &[1., -2., 3., -4., -5., 6., 7., -8.],
            &zeros(8),
            17.0,
            0.9453125,
            Exact,
        );
        check_wilcoxon(&[1., 2., -3.], &zeros(3), 3.0, 1.0, Exact);
        check_wilcoxon(&[1.0], &[0.0], 0.0, 1.0, Exact);
    }

    #[test]
    fn metrics_wilcoxon_rank_sums() {
        let w = wilcoxon_signed_rank(&[1., 2., -3.], &zeros(3)).unwrap();
        assert_eq!((w.n, w.w_plus, w.w_minus), (3, 3.0, 3.0));
        // Swapping x and y swaps W⁺ and W⁻ and keeps p.
        let x = [0.9, 0.8, 0.7, 0.75, 0.2];
        let y = [0.1, 0.3, 0.65, 0.1, 0.25];
        let a = wilcoxon_signed_rank(&x, &y).unwrap();
        let b = wilcoxon_signed_rank(&y, &x).unwrap();
        assert_eq!((a.w_plus, a.w_minus), (b.w_minus, b.w_plus));
        assert_eq!(a.p_value, b.p_value);
        assert_eq!(a.w_plus + a.w_minus, 15.0);
    }

    #[test]
    fn metrics_wilcoxon_normal_matches_scipy() {
        use WilcoxonMethod::Normal;
        // scipy 1.17.1 `wilcoxon(x, y, method="asymptotic", correction=True)`.
        // n = 30, one-decimal values (numpy default_rng(7)): 4 zero differences, many ties.
        let x30 = [
            0.6, 0.9, 0.8, 0.2, 0.3, 0.9, 0.0, 0.8, 0.8, 0.5, 0.3, 0.3, 0.3, 0.4, 0.5, 0.6, 1.0,
            0.8, 0.6, 1.0, 0.2, 0.2, 0.6, 0.0, 0.0, 0.5, 0.5, 0.9, 0.6, 0.5,
        ];
        let y30 = [
            0.4, 0.2, 0.0, 0.2, 0.6, 0.2, 0.3, 0.0, 0.7, 0.1, 0.2, 0.7, 0.4, 0.7, 0.5, 0.6, 0.1,
            0.4, 0.4, 0.7, 0.3, 0.5, 0.0, 0.3, 0.3, 0.1, 0.7, 0.3, 0.8, 0.5,
        ];
        check_wilcoxon(&x30, &y30, 103.5, 0.06902910637342215, Normal);
        assert_eq!(wilcoxon_signed_rank(&x30, &y30).unwrap().n, 26);
        // (scipy's default correction=False would give 0.06710888627648254 here.)
        // n = 30 without ties is past the exact limit: normal approximation
        // (scipy's exact value would be 0.07324407435953617).
        let d30: Vec<f64> = (1..=30)
            .map(|i| {
                let i = f64::from(i);
                if (i as u32) % 3 == 1 { -(i + 0.5) } else { i }
            })
            .collect();
        check_wilcoxon(&d30, &zeros(30), 145.0, 0.07354309334531801, Normal);
        // Wikipedia's example (n = 10, one zero, a tie at |d| = 5): W = 18.
        let x = [125., 115., 130., 140., 140., 115., 140., 125., 140., 135.];
        let y = [110., 122., 125., 120., 140., 124., 123., 137., 135., 145.];
        check_wilcoxon(&x, &y, 18.0, 0.6352893188352069, Normal);
    }

    #[test]
    fn metrics_wilcoxon_rejects_bad_input() {
        assert_eq!(
            wilcoxon_signed_rank(&[], &[]),
            Err(MetricsError::Empty { what: "x" })
        );
        assert!(matches!(
            wilcoxon_signed_rank(&[1.0, 2.0], &[1.0]),
            Err(MetricsError::LengthMismatch { what: "y", .. })
        ));
        assert!(matches!(
            wilcoxon_signed_rank(&[1.0, f64::NAN], &[1.0, 2.0]),
            Err(MetricsError::NonFinite {
                what: "x",
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            wilcoxon_signed_rank(&[1.0, 2.0], &[1.0, f64::INFINITY]),
            Err(MetricsError::NonFinite { what: "y", .. })
        ));
        assert_eq!(
            wilcoxon_signed_rank(&[0.5, 0.7], &[0.5, 0.7]),
            Err(MetricsError::AllZeroDifferences(2))
        );
    }

    #[test]
    fn metrics_exact_distribution_counts() {
        // n = 3: subset sums of {1,2,3} are 0,1,2,3,3,4,5,6 → P(W ≤ 3) = 5/8.
        assert_eq!(exact_signed_rank_cdf(3, 3), 5.0 / 8.0);
        assert_eq!(exact_signed_rank_cdf(3, 0), 1.0 / 8.0);
        assert_eq!(exact_signed_rank_cdf(3, 100), 1.0);
        // n = 25 stays exact in u64 and sums to one.
        assert_eq!(exact_signed_rank_cdf(25, 325), 1.0);
    }
}
