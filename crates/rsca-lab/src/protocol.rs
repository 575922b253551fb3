//! The forward–backward sweep (paper §4.2): difficulty rises level by level from nominal to
//! max (loading), then falls back (unloading); at each level the agent plays E episodes with
//! its L-layer frozen and its ensemble learning online. Every step is recorded per level and
//! phase; the first seed also keeps a per-step trace for the α plot. The same runner plays
//! §5.4.1's non-stationary schedule (a random level per episode) through a [`Plan`].

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::Mode;
use rsca_core::agent::{Decision, RscaAgent, StepInput};
use rsca_envs::Env;
use serde::{Deserialize, Serialize};

use crate::LabError;

/// Loading (difficulty rising) or unloading (falling).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// difficulty rising
    Load,
    /// difficulty falling
    Unload,
    /// [project] a level drawn at random for each episode (the non-stationary schedule)
    Random,
}

impl Phase {
    /// "load" / "unload".
    pub fn name(self) -> &'static str {
        match self {
            Phase::Load => "load",
            Phase::Unload => "unload",
            Phase::Random => "random",
        }
    }
}

/// One episode's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// environment return
    pub ret: f64,
    /// steps taken
    pub steps: usize,
    /// mode switches of the gate's choice within the episode (chatter)
    pub switches: usize,
    /// decisions in Slow Mode as the gate chose them
    pub slow_proposed: usize,
    /// decisions the H-layer executed
    pub slow_executed: usize,
}

/// Everything measured at one level in one phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LevelRecord {
    /// loading or unloading
    pub phase: Phase,
    /// difficulty level
    pub level: f64,
    /// the level's episodes
    pub episodes: Vec<EpisodeRecord>,
    /// sum of U(s) over the level's decisions
    pub u_sum: f64,
    /// sum of the surprise S over the level's decisions
    #[serde(default)]
    pub surprise_sum: f64,
    /// sum of the gate input x over the level's decisions
    #[serde(default)]
    pub signal_sum: f64,
    /// sum of α over the level's decisions
    pub alpha_sum: f64,
    /// decisions at this level
    pub decisions: usize,
    /// the buffer's mean difficulty tag when the level ended (App. E)
    pub buffer_mean_difficulty: f64,
}

impl LevelRecord {
    /// σ(Δ): fraction of decisions in Slow Mode as the gate chose them.
    /// NaN when the level has no decision (a grid point no random episode fell on).
    pub fn activation(&self) -> f64 {
        let s: usize = self.episodes.iter().map(|e| e.slow_proposed).sum();
        ratio(s as f64, self.decisions)
    }
    /// Fraction of decisions the H-layer actually executed.
    pub fn h_rate(&self) -> f64 {
        let s: usize = self.episodes.iter().map(|e| e.slow_executed).sum();
        ratio(s as f64, self.decisions)
    }
    /// Mean episode return.
    pub fn mean_return(&self) -> f64 {
        ratio(
            self.episodes.iter().map(|e| e.ret).sum::<f64>(),
            self.episodes.len(),
        )
    }
    /// Mean switches per episode.
    pub fn chatter(&self) -> f64 {
        ratio(
            self.episodes.iter().map(|e| e.switches as f64).sum::<f64>(),
            self.episodes.len(),
        )
    }
    /// Fraction of episodes with return below `threshold`.
    pub fn failure_rate(&self, threshold: f64) -> f64 {
        ratio(
            self.episodes.iter().filter(|e| e.ret < threshold).count() as f64,
            self.episodes.len(),
        )
    }
    /// Mean U(s).
    pub fn mean_u(&self) -> f64 {
        ratio(self.u_sum, self.decisions)
    }
    /// Mean α.
    pub fn mean_alpha(&self) -> f64 {
        ratio(self.alpha_sum, self.decisions)
    }
    /// Mean surprise S.
    pub fn mean_surprise(&self) -> f64 {
        ratio(self.surprise_sum, self.decisions)
    }
    /// Mean gate input x (the calibrated signal).
    pub fn mean_signal(&self) -> f64 {
        ratio(self.signal_sum, self.decisions)
    }
}

/// `x / n`, NaN for `n = 0` (a mean of nothing is undefined, not zero).
fn ratio(x: f64, n: usize) -> f64 {
    if n == 0 { f64::NAN } else { x / n as f64 }
}

/// Per-step trace (first seed only).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    /// α_t
    pub alpha: Vec<f32>,
    /// σ(k(U − τ))
    pub alpha_raw: Vec<f32>,
    /// U(s_t)
    pub uncertainty: Vec<f32>,
    /// S_t
    #[serde(default)]
    pub surprise: Vec<f32>,
    /// the gate input x_t
    #[serde(default)]
    pub signal: Vec<f32>,
    /// 1 = Slow Mode chosen
    pub slow: Vec<u8>,
    /// index into the visited level sequence
    pub level_index: Vec<u16>,
}

/// One agent's whole sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// levels in visiting order (loading then unloading)
    pub levels: Vec<LevelRecord>,
    /// H-layer calls
    pub h_calls: u64,
    /// decisions
    pub decisions: u64,
    /// optional per-step trace
    pub trace: Option<Trace>,
    /// CEM wall time per Slow-Mode step, µs (timing only; not part of the summary)
    #[serde(skip)]
    pub plan_us: Vec<f32>,
    /// whole-step wall time, µs (timing only)
    #[serde(skip)]
    pub step_us: Vec<f32>,
}

/// The visiting order: levels ascending, then descending (the top level once per phase).
pub fn schedule(levels: &[f64]) -> Vec<(Phase, f64)> {
    let mut v: Vec<(Phase, f64)> = levels.iter().map(|&l| (Phase::Load, l)).collect();
    v.extend(levels.iter().rev().map(|&l| (Phase::Unload, l)));
    v
}

/// One planned episode: the level it is played at and the record it is counted in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedEpisode {
    /// difficulty in force for the whole episode
    pub level: f64,
    /// index into [`Plan::records`]
    pub record: usize,
}

/// What a run plays, in order: the records it fills (phase and level of each) and every
/// episode with the record it belongs to.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// the records, in the order a [`RunRecord`] lists them
    pub records: Vec<(Phase, f64)>,
    /// the episodes, in playing order
    pub episodes: Vec<PlannedEpisode>,
    /// the knob the levels multiply (`rsca_envs::Env::set_knob`); `None`: SPEC §6's
    /// difficulty level (`Env::set_difficulty`)
    pub knob: Option<String>,
}

impl Plan {
    /// §4.2's forward–backward sweep: [`schedule`] with `episodes_per_level` episodes at each
    /// level and phase.
    pub fn forward_backward(levels: &[f64], episodes_per_level: usize) -> Plan {
        let records = schedule(levels);
        let episodes = records
            .iter()
            .enumerate()
            .flat_map(|(i, &(_, level))| {
                (0..episodes_per_level).map(move |_| PlannedEpisode { level, record: i })
            })
            .collect();
        Plan {
            records,
            episodes,
            knob: None,
        }
    }

    /// The same plan with its levels applied to `knob` (multipliers of its nominal value).
    pub fn on_knob(mut self, knob: Option<String>) -> Plan {
        self.knob = knob;
        self
    }

    /// Sets `level` on `env`: the knob's multiplier, or the difficulty level.
    pub fn apply(&self, env: &mut dyn Env, level: f64) -> Result<(), rsca_envs::EnvError> {
        match &self.knob {
            Some(k) => env.set_knob(k, level),
            None => env.set_difficulty(level),
        }
    }

    /// §5.4.1's Non-Stationary CartPole: `n` episodes, each at a level drawn uniformly from
    /// `[low, high]` with a ChaCha8 stream seeded by `seed`; [project] each is counted at the
    /// nearest level of `grid` (ties to the lower one), in phase [`Phase::Random`].
    pub fn random_per_episode(grid: &[f64], low: f64, high: f64, n: usize, seed: u64) -> Plan {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_9a1d);
        let records = grid.iter().map(|&l| (Phase::Random, l)).collect();
        let episodes = (0..n)
            .map(|_| {
                let u: f64 = rng.random();
                let level = low + (high - low) * u;
                PlannedEpisode {
                    level,
                    record: nearest(grid, level),
                }
            })
            .collect();
        Plan {
            records,
            episodes,
            knob: None,
        }
    }
}

/// Index of the grid point nearest to `x` (the lower one on a tie); 0 for an empty grid.
pub fn nearest(grid: &[f64], x: f64) -> usize {
    let mut best = 0;
    for (i, &g) in grid.iter().enumerate() {
        if (g - x).abs() < (grid[best] - x).abs() {
            best = i;
        }
    }
    best
}

/// Runs `agent` through the sweep on `env`: [`run_plan`] of [`Plan::forward_backward`].
#[allow(clippy::too_many_arguments)]
pub fn run_sweep(
    agent: &mut RscaAgent,
    env: &mut dyn Env,
    levels: &[f64],
    episodes_per_level: usize,
    max_episode_steps: usize,
    episode_seed: u64,
    keep_trace: bool,
    on_level: &(dyn Fn() + Sync),
) -> Result<RunRecord, LabError> {
    let plan = Plan::forward_backward(levels, episodes_per_level);
    run_plan(
        agent,
        env,
        &plan,
        max_episode_steps,
        episode_seed,
        keep_trace,
        &|last_of_record| {
            if last_of_record {
                on_level()
            }
        },
    )
}

/// What acts in a protocol run: the RSCA agent, or the oracle planner
/// ([`crate::oracle::OracleAgent`]), which must see the simulator's physics of each episode.
pub trait Controller {
    /// An episode at `env`'s current physics is about to start.
    fn begin_episode(&mut self, _env: &dyn Env) -> Result<(), LabError> {
        Ok(())
    }
    /// The episode's first decision.
    fn reset(&mut self, obs: &[f32]) -> Result<Decision, LabError>;
    /// One step (see [`RscaAgent::step`]).
    fn step(&mut self, input: &StepInput<'_>) -> Result<Decision, LabError>;
    /// (H-layer calls, decisions) so far.
    fn calls(&self) -> (u64, u64);
    /// Mean difficulty tag of the replay buffer (NaN without one).
    fn buffer_mean_difficulty(&self) -> f64;
}

impl Controller for RscaAgent {
    fn reset(&mut self, obs: &[f32]) -> Result<Decision, LabError> {
        Ok(RscaAgent::reset(self, obs, None)?)
    }
    fn step(&mut self, input: &StepInput<'_>) -> Result<Decision, LabError> {
        Ok(RscaAgent::step(self, input)?)
    }
    fn calls(&self) -> (u64, u64) {
        let c = self.counters();
        (c.h_calls, c.decisions)
    }
    fn buffer_mean_difficulty(&self) -> f64 {
        self.replay().mean_difficulty().unwrap_or(f64::NAN)
    }
}

/// Runs `agent` through `plan` on `env`. Episode `i` of the run starts from
/// `env.reset(seed = episode_seed + i)`, so two agents of the same seed meet the same initial
/// states. A record's buffer mean difficulty is the buffer's when its last episode ended.
/// `on_episode(last_of_record)` is called after each episode, with `true` when the next
/// episode belongs to another record (or none follows).
pub fn run_plan(
    agent: &mut dyn Controller,
    env: &mut dyn Env,
    plan: &Plan,
    max_episode_steps: usize,
    episode_seed: u64,
    keep_trace: bool,
    on_episode: &(dyn Fn(bool) + Sync),
) -> Result<RunRecord, LabError> {
    let o = env.obs_dim();
    let mut obs = vec![0.0f32; o];
    let mut trace = keep_trace.then(Trace::default);
    let mut records: Vec<LevelRecord> = plan
        .records
        .iter()
        .map(|&(phase, level)| LevelRecord {
            phase,
            level,
            episodes: Vec::new(),
            u_sum: 0.0,
            surprise_sum: 0.0,
            signal_sum: 0.0,
            alpha_sum: 0.0,
            decisions: 0,
            buffer_mean_difficulty: f64::NAN,
        })
        .collect();
    let mut plan_us = Vec::new();
    let mut step_us = Vec::new();
    // The plan's own calls: a session lifecycle's warm-up and calibration came before it.
    let (h_before, decisions_before) = agent.calls();
    for (episode_index, pe) in plan.episodes.iter().enumerate() {
        let li = pe.record;
        let rec = records.get_mut(li).ok_or_else(|| {
            LabError::Invalid(format!("plan episode counts in missing record {li}"))
        })?;
        let level = pe.level;
        plan.apply(env, level)?;
        env.reset(
            Some(episode_seed.wrapping_add(episode_index as u64)),
            &mut obs,
        );
        let mut ep = EpisodeRecord {
            ret: 0.0,
            steps: 0,
            switches: 0,
            slow_proposed: 0,
            slow_executed: 0,
        };
        agent.begin_episode(env)?;
        let mut d = agent.reset(&obs)?;
        let mut last_mode: Option<Mode> = None;
        loop {
            // Book-keeping of the decision just made.
            rec.decisions += 1;
            rec.u_sum += d.uncertainty;
            rec.surprise_sum += d.surprise;
            rec.signal_sum += d.signal;
            rec.alpha_sum += d.alpha;
            if d.proposed == Mode::Slow {
                ep.slow_proposed += 1;
            }
            if d.mode == Mode::Slow {
                ep.slow_executed += 1;
                plan_us.push(d.timings.plan_us);
            }
            step_us.push(d.timings.total_us);
            if last_mode.is_some_and(|m| m != d.proposed) {
                ep.switches += 1;
            }
            last_mode = Some(d.proposed);
            if let Some(t) = trace.as_mut() {
                t.alpha.push(d.alpha as f32);
                t.alpha_raw.push(d.alpha_raw as f32);
                t.uncertainty.push(d.uncertainty as f32);
                t.surprise.push(d.surprise as f32);
                t.signal.push(d.signal as f32);
                t.slow.push(u8::from(d.proposed == Mode::Slow));
                t.level_index.push(li as u16);
            }
            let out = env.step(d.action(), &mut obs)?;
            ep.ret += out.reward;
            ep.steps += 1;
            let truncated = out.truncated || ep.steps >= max_episode_steps;
            d = agent.step(&StepInput {
                obs: &obs,
                reward: out.reward as f32,
                terminated: out.terminated,
                truncated,
                difficulty: level,
                client_action: None,
            })?;
            if d.done {
                break;
            }
        }
        rec.episodes.push(ep);
        rec.buffer_mean_difficulty = agent.buffer_mean_difficulty();
        let last_of_record = plan
            .episodes
            .get(episode_index + 1)
            .is_none_or(|next| next.record != li);
        on_episode(last_of_record);
    }
    let (h_calls, decisions) = agent.calls();
    let (h_calls, decisions) = (h_calls - h_before, decisions - decisions_before);
    Ok(RunRecord {
        levels: records,
        h_calls,
        decisions,
        trace,
        plan_us,
        step_us,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forward_backward_plan_visits_each_level_once_per_phase() {
        let p = Plan::forward_backward(&[1.0, 2.0, 3.0], 2);
        assert_eq!(p.records, schedule(&[1.0, 2.0, 3.0]));
        assert_eq!(p.episodes.len(), 12);
        let levels: Vec<f64> = p.episodes.iter().map(|e| e.level).collect();
        assert_eq!(
            levels,
            vec![1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 3.0, 3.0, 2.0, 2.0, 1.0, 1.0]
        );
        assert!(p.episodes.iter().all(|e| p.records[e.record].1 == e.level));
        assert_eq!(p.records[3], (Phase::Unload, 3.0));
    }

    #[test]
    fn random_plan_draws_levels_in_range_and_counts_them_at_the_nearest_grid_point() {
        let grid = [7.0, 9.0, 11.0, 13.0, 15.0];
        let p = Plan::random_per_episode(&grid, 7.0, 15.0, 400, 3);
        assert_eq!(p.records.len(), 5);
        assert!(p.records.iter().all(|r| r.0 == Phase::Random));
        assert_eq!(p.episodes.len(), 400);
        for e in &p.episodes {
            assert!((7.0..=15.0).contains(&e.level), "{}", e.level);
            let d = (grid[e.record] - e.level).abs();
            assert!(grid.iter().all(|g| (g - e.level).abs() >= d));
        }
        // Uniform: each interior grid point gets about a quarter of the episodes, the ends an
        // eighth (400 draws: ± 4 standard deviations).
        let count = |i: usize| p.episodes.iter().filter(|e| e.record == i).count();
        assert!((60..=140).contains(&count(2)), "{}", count(2));
        assert!((20..=80).contains(&count(0)), "{}", count(0));
        // Deterministic for a seed, different for another.
        assert_eq!(p, Plan::random_per_episode(&grid, 7.0, 15.0, 400, 3));
        assert_ne!(p, Plan::random_per_episode(&grid, 7.0, 15.0, 400, 4));
        assert_eq!(nearest(&grid, 8.0), 0, "ties go to the lower point");
        assert_eq!(nearest(&grid, 14.9), 4);
    }

    #[test]
    fn an_empty_level_is_undefined_not_zero() {
        let r = LevelRecord {
            phase: Phase::Random,
            level: 7.0,
            episodes: vec![],
            u_sum: 0.0,
            surprise_sum: 0.0,
            signal_sum: 0.0,
            alpha_sum: 0.0,
            decisions: 0,
            buffer_mean_difficulty: f64::NAN,
        };
        assert!(r.activation().is_nan());
        assert!(r.mean_return().is_nan());
        assert!(r.failure_rate(195.0).is_nan());
        assert!(r.chatter().is_nan());
        let ep = EpisodeRecord {
            ret: 100.0,
            steps: 4,
            switches: 2,
            slow_proposed: 1,
            slow_executed: 1,
        };
        let r = LevelRecord {
            episodes: vec![ep, EpisodeRecord { ret: 300.0, ..ep }],
            decisions: 8,
            u_sum: 0.8,
            ..r
        };
        assert_eq!(r.activation(), 0.25);
        assert_eq!(r.mean_return(), 200.0);
        assert_eq!(r.failure_rate(195.0), 0.5);
        assert_eq!(r.chatter(), 2.0);
        assert!((r.mean_u() - 0.1).abs() < 1e-12);
    }
}
