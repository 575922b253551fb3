//! Work units: an experiment or sweep cut into pieces that run anywhere (another process,
//! another machine: `rsca.ray` runs them as Ray tasks) and come back to be written by the
//! same code as a local run.
//!
//! A [`Unit`] is one pre-training — one (pre-training configuration, seed), i.e. one
//! (protocol's environment, seed) — and every run that shares it, grouped exactly as
//! [`crate::sweep::Shared`] shares them within `rsca experiment`: across every variant and,
//! for `all`, across protocols; a run two variants share is in one unit once.
//! [`run_unit`] pre-trains and plays a unit on its own; its [`UnitResult`] holds the
//! pre-training's report (not the models) and the runs' records. [`absorb`] puts results into
//! a [`Shared`], after which [`crate::experiment::run`] (or [`crate::sweep::run_shared`])
//! writes the same files a local run writes — its `summary.json` byte for byte, since every run
//! is deterministic for its configuration and seed.
//!
//! On the wire a unit is postcard with its configurations as TOML (exact for every f64,
//! including θ_shock = ∞); a result is postcard. Both carry [`WIRE_VERSION`] and the crate
//! version, and a decoded unit's run keys are recomputed and checked, so a worker built from
//! other code refuses the unit instead of playing something else.

use std::collections::HashMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::config::SweepConfig;
use crate::experiment::{ExperimentOptions, Protocol};
use crate::pretrain::PretrainReport;
use crate::protocol::RunRecord;
use crate::sweep::{self, NoProgress, RunJob, Shared, Variant};

/// Version of the encoding of [`Unit`] and [`UnitResult`].
pub const WIRE_VERSION: u32 = 1;

/// Progress weight of one pre-training (as in `rsca experiment`: about one CartPole sweep of
/// 25 levels).
pub const PRETRAIN_WEIGHT: u64 = 50;

/// One pre-training and every run that uses it.
#[derive(Debug, Clone)]
pub struct Unit {
    /// the pre-training's key ([`sweep::pretrain_key`])
    pub pretrain_key: String,
    /// the resolved configuration pre-training reads (the first run's)
    pub config: SweepConfig,
    /// the seed
    pub seed: u64,
    /// the runs, each distinct run key once, in the order they were met
    pub jobs: Vec<RunJob>,
}

#[derive(Serialize, Deserialize)]
struct WireJob {
    config: String,
    seed: u64,
    variant: Variant,
    keep_trace: bool,
    key: String,
    units: u64,
}

#[derive(Serialize, Deserialize)]
struct WireUnit {
    wire: u32,
    crate_version: String,
    pretrain_key: String,
    config: String,
    seed: u64,
    jobs: Vec<WireJob>,
}

impl Unit {
    /// What it is, for progress and errors: e.g. `CartPole-v1 seed 1 (3 runs)`.
    pub fn label(&self) -> String {
        format!(
            "{} seed {} ({} run{})",
            self.config.env,
            self.seed,
            self.jobs.len(),
            if self.jobs.len() == 1 { "" } else { "s" }
        )
    }

    /// Its share of the work, in the progress units of `rsca experiment` (pre-training plus
    /// each run's levels × phases or episodes).
    pub fn weight(&self) -> u64 {
        PRETRAIN_WEIGHT + self.jobs.iter().map(|j| j.units).sum::<u64>()
    }

    /// The unit as bytes for another process.
    pub fn encode(&self) -> Result<Vec<u8>, LabError> {
        let w = WireUnit {
            wire: WIRE_VERSION,
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
            pretrain_key: self.pretrain_key.clone(),
            config: self.config.to_toml(),
            seed: self.seed,
            jobs: self
                .jobs
                .iter()
                .map(|j| WireJob {
                    config: j.config.to_toml(),
                    seed: j.seed,
                    variant: j.variant,
                    keep_trace: j.keep_trace,
                    key: j.key.clone(),
                    units: j.units,
                })
                .collect(),
        };
        postcard::to_allocvec(&w).map_err(|e| LabError::Unit(format!("encoding: {e}")))
    }

    /// A unit from [`Unit::encode`]'s bytes; refused if it was encoded by other code (wire or
    /// crate version, or a run key this code computes differently).
    pub fn decode(bytes: &[u8]) -> Result<Unit, LabError> {
        let w: WireUnit =
            postcard::from_bytes(bytes).map_err(|e| LabError::Unit(format!("decoding: {e}")))?;
        check_version(w.wire, &w.crate_version)?;
        let config = SweepConfig::from_toml(&w.config)?;
        if sweep::pretrain_key(&config, w.seed) != w.pretrain_key {
            return Err(LabError::Unit(
                "the pre-training key differs from the sender's (other code?)".into(),
            ));
        }
        let mut jobs = Vec::with_capacity(w.jobs.len());
        for j in w.jobs {
            let config = SweepConfig::from_toml(&j.config)?;
            let job = RunJob {
                config,
                seed: j.seed,
                variant: j.variant,
                keep_trace: j.keep_trace,
                key: j.key,
                units: j.units,
            };
            let key = sweep::run_key(&job.config, job.seed, job.gate_override(), job.keep_trace);
            if key != job.key {
                return Err(LabError::Unit(format!(
                    "run of seed {} has another key here than at the sender (other code?)",
                    job.seed
                )));
            }
            jobs.push(job);
        }
        Ok(Unit {
            pretrain_key: w.pretrain_key,
            config,
            seed: w.seed,
            jobs,
        })
    }
}

fn check_version(wire: u32, crate_version: &str) -> Result<(), LabError> {
    if wire != WIRE_VERSION || crate_version != env!("CARGO_PKG_VERSION") {
        return Err(LabError::Unit(format!(
            "encoded by rsca-lab {crate_version} (wire {wire}), this is {} (wire {WIRE_VERSION})",
            env!("CARGO_PKG_VERSION")
        )));
    }
    Ok(())
}

/// One run of a unit, played.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct UnitRun {
    /// the run's key
    pub key: String,
    /// its record
    pub record: RunRecord,
    /// CEM wall time per Slow-Mode step, µs (not in the record's encoding; timing only)
    pub plan_us: Vec<f32>,
    /// whole-step wall time, µs (timing only)
    pub step_us: Vec<f32>,
    /// one-core wall time of the run, seconds
    pub seconds: f64,
}

/// What [`run_unit`] returns: the pre-training's report and every run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct UnitResult {
    wire: u32,
    crate_version: String,
    /// the pre-training's key
    pub pretrain_key: String,
    /// the seed
    pub seed: u64,
    /// what pre-training measured
    pub report: PretrainReport,
    /// wall time of pre-training, seconds
    pub pretrain_s: f64,
    /// the runs
    pub runs: Vec<UnitRun>,
}

impl UnitResult {
    /// The result as bytes for the driver.
    pub fn encode(&self) -> Result<Vec<u8>, LabError> {
        postcard::to_allocvec(self).map_err(|e| LabError::Unit(format!("encoding result: {e}")))
    }

    /// A result from [`UnitResult::encode`]'s bytes (refused from other code).
    pub fn decode(bytes: &[u8]) -> Result<UnitResult, LabError> {
        let r: UnitResult = postcard::from_bytes(bytes)
            .map_err(|e| LabError::Unit(format!("decoding result: {e}")))?;
        check_version(r.wire, &r.crate_version)?;
        Ok(r)
    }
}

/// Groups runs into units by pre-training key, in the order the keys are first met; a run
/// key met twice is kept once.
pub fn group(jobs: impl IntoIterator<Item = RunJob>) -> Vec<Unit> {
    let mut units: Vec<Unit> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    let mut seen = std::collections::HashSet::new();
    for j in jobs {
        if !seen.insert(j.key.clone()) {
            continue;
        }
        let k = sweep::pretrain_key(&j.config, j.seed);
        let i = *index.entry(k.clone()).or_insert_with(|| {
            units.push(Unit {
                pretrain_key: k,
                config: j.config.clone(),
                seed: j.seed,
                jobs: Vec::new(),
            });
            units.len() - 1
        });
        units[i].jobs.push(j);
    }
    units
}

/// The units of `protocols` run as one `rsca experiment` command with `opts` (sharing across
/// protocols as its one [`Shared`] does).
pub fn experiment_units(
    protocols: &[Protocol],
    opts: &ExperimentOptions,
) -> Result<Vec<Unit>, LabError> {
    let mut jobs = Vec::new();
    for p in protocols {
        for d in p.variants(opts) {
            jobs.extend(sweep::run_jobs(&d.config)?);
        }
    }
    Ok(group(jobs))
}

/// The units of one sweep: one per seed.
pub fn sweep_units(config: &SweepConfig) -> Result<Vec<Unit>, LabError> {
    Ok(group(sweep::run_jobs(config)?))
}

/// Pre-trains and plays `unit` on its own (rayon, on the current pool).
pub fn run_unit(unit: &Unit) -> Result<UnitResult, LabError> {
    let shared = Shared::default();
    let t0 = Instant::now();
    let pre = shared.pretrained(&unit.config, unit.seed)?;
    let pretrain_s = t0.elapsed().as_secs_f64();
    sweep::play(&unit.jobs, &shared, &NoProgress)?;
    let mut runs = Vec::with_capacity(unit.jobs.len());
    for j in &unit.jobs {
        let rec = shared
            .run(&j.key)
            .ok_or_else(|| LabError::Invalid(format!("run of seed {} went missing", j.seed)))?;
        let record = std::sync::Arc::unwrap_or_clone(rec);
        runs.push(UnitRun {
            key: j.key.clone(),
            plan_us: record.plan_us.clone(),
            step_us: record.step_us.clone(),
            seconds: shared.run_seconds(&j.key).unwrap_or(0.0),
            record,
        });
    }
    Ok(UnitResult {
        wire: WIRE_VERSION,
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        pretrain_key: unit.pretrain_key.clone(),
        seed: unit.seed,
        report: pre.report.clone(),
        pretrain_s,
        runs,
    })
}

/// Puts a unit's result into `shared` (see [`Shared::absorb`]).
pub fn absorb(shared: &Shared, result: UnitResult) {
    let runs = result
        .runs
        .into_iter()
        .map(|r| {
            let mut record = r.record;
            record.plan_us = r.plan_us;
            record.step_us = r.step_us;
            (r.key, record, r.seconds)
        })
        .collect();
    shared.absorb(result.pretrain_key, result.report, runs);
}

/// The units of `units` whose results `shared` lacks (any run or the pre-training).
pub fn missing<'a>(units: &'a [Unit], shared: &Shared) -> Vec<&'a Unit> {
    units
        .iter()
        .filter(|u| {
            !shared.has_pretrained(&u.pretrain_key)
                || u.jobs.iter().any(|j| !shared.has_run(&j.key))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> SweepConfig {
        let mut c = SweepConfig::default().quick();
        c.seeds = 2;
        c
    }

    #[test]
    fn units_round_trip_and_group_by_pretraining() {
        let c = tiny();
        let units = sweep_units(&c).unwrap();
        assert_eq!(units.len(), 2, "one unit per seed");
        for u in &units {
            assert_eq!(
                u.jobs.len(),
                2,
                "RSCA and the Full Ensemble share the pre-training"
            );
            let back = Unit::decode(&u.encode().unwrap()).unwrap();
            assert_eq!(back.pretrain_key, u.pretrain_key);
            assert_eq!(back.config, u.config);
            let keys = |u: &Unit| u.jobs.iter().map(|j| j.key.clone()).collect::<Vec<_>>();
            assert_eq!(keys(&back), keys(u));
        }
        // A variant that differs only after pre-training joins the same units.
        let mut b = c.clone();
        b.agent.gate.beta = 0.0;
        let mut jobs = sweep::run_jobs(&c).unwrap();
        jobs.extend(sweep::run_jobs(&b).unwrap());
        jobs.extend(sweep::run_jobs(&c).unwrap()); // met twice: kept once
        let g = group(jobs);
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].jobs.len(), 4);
    }

    #[test]
    fn foreign_or_garbled_bytes_are_refused() {
        assert!(matches!(Unit::decode(b"\x01\x02"), Err(LabError::Unit(_))));
        assert!(matches!(UnitResult::decode(&[]), Err(LabError::Unit(_))));
        let u = &sweep_units(&tiny()).unwrap()[0];
        let mut w: WireUnit = postcard::from_bytes(&u.encode().unwrap()).unwrap();
        w.crate_version = "0.0.0-other".into();
        let bytes = postcard::to_allocvec(&w).unwrap();
        assert!(matches!(Unit::decode(&bytes), Err(LabError::Unit(_))));
    }
}
