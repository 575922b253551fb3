//! `rsca experiment report`: `docs/REPORT.md` from the result directories of
//! `rsca experiment` — for each of the paper's headline claims (SPEC §7) one row with the
//! paper's figure, ours (mean ± SEM over seeds), the test and p-value where the paper claims
//! significance, and a verdict computed by the rules below, never by hand.
//!
//! # Verdict rules
//! Each claim is a list of [`Check`]s: *qualitative* ones (the direction or significance the
//! paper asserts) and *quantitative* ones (our figure against the paper's). A check passes,
//! fails, or is undefined (our value is NaN or missing, which counts as a failure); a claim with
//! no measurement at all is *not run*.
//! - **reproduced**: every check passes;
//! - **not reproduced**: every check fails;
//! - **differs**: some pass and some fail (e.g. the direction holds, the size does not).
//!
//! The checks use these rules, the same for every row:
//! - *within the paper's band* ([`Band`]): `|ours − paper| ≤ 2·√(SEM² + pm²)` where the paper
//!   states `± pm` (read as its SEM); where it states none, `|ours − paper| ≤ 2·SEM + tol` with
//!   `tol = 10%` of the paper's value (or the absolute floor a row names, for values near 0);
//!   undefined when our measurement is too imprecise to tell (2·SEM > |paper value|, or > 0.001
//!   for a paper value near 0);
//! - *significant* (where the paper claims significance): the paired Wilcoxon signed-rank p,
//!   Bonferroni-corrected over the environments tested, below 0.05;
//! - *direction* (descriptive claims): the mean of the per-seed difference beyond 2 SEM;
//! - *matched return* ([project]: the paper's "Oracle-level"): the RSCA return within 5% of the
//!   Full Ensemble's, `(R − R_full)/|R_full| ≥ −0.05`.

use std::fmt::Write as _;
use std::fs;
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::experiment::{ExperimentSummary, Finding, PAPER_TAU_TABLE, Protocol, TAUS};
use crate::results::{Stat, Summary};

/// The outcome of one check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// the check holds
    Pass,
    /// the check does not hold
    Fail,
    /// our value is undefined (NaN, no test possible): counts as a failure
    Undefined,
}

/// One check of a claim, with the sentence that explains its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// the outcome
    pub outcome: Outcome,
    /// what was checked and what came out
    pub text: String,
}

impl Check {
    fn new(outcome: Outcome, text: String) -> Check {
        Check { outcome, text }
    }
}

/// A claim's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// every check passes
    Reproduced,
    /// some checks pass, some fail
    Differs,
    /// every check fails
    NotReproduced,
    /// the results are not there
    NotRun,
}

impl Verdict {
    /// The verdict's words in the report.
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Reproduced => "reproduced",
            Verdict::Differs => "differs",
            Verdict::NotReproduced => "not reproduced",
            Verdict::NotRun => "not run",
        }
    }
}

/// The verdict of a list of checks (see the module's rules); no checks → not run.
pub fn verdict(checks: &[Check]) -> Verdict {
    if checks.is_empty() {
        return Verdict::NotRun;
    }
    let pass = checks.iter().filter(|c| c.outcome == Outcome::Pass).count();
    if pass == checks.len() {
        Verdict::Reproduced
    } else if pass == 0 {
        Verdict::NotReproduced
    } else {
        Verdict::Differs
    }
}

/// The paper's figure and how far ours may be from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Band {
    /// `value ± pm` as the paper states it: half-width `2·√(SEM² + pm²)`.
    Paper {
        /// the paper's value
        value: f64,
        /// the paper's ±
        pm: f64,
    },
    /// A value without a stated spread: half-width `2·SEM + max(rel·|value|, abs)`.
    Tolerance {
        /// the paper's value
        value: f64,
        /// relative tolerance
        rel: f64,
        /// absolute floor
        abs: f64,
    },
}

impl Band {
    /// The paper's value with the default 10% tolerance (no absolute floor).
    pub fn approx(value: f64) -> Band {
        Band::Tolerance {
            value,
            rel: 0.1,
            abs: 0.0,
        }
    }

    /// The paper's value.
    pub fn value(self) -> f64 {
        match self {
            Band::Paper { value, .. } | Band::Tolerance { value, .. } => value,
        }
    }

    /// Half-width of the band around the paper's value for our SEM.
    pub fn half_width(self, sem: f64) -> f64 {
        let sem = if sem.is_finite() { sem } else { 0.0 };
        match self {
            Band::Paper { pm, .. } => 2.0 * (sem * sem + pm * pm).sqrt(),
            Band::Tolerance { value, rel, abs } => 2.0 * sem + (rel * value.abs()).max(abs),
        }
    }

    /// Whether `ours` lies within the band: the check and its sentence.
    pub fn check(self, what: &str, ours: &Stat) -> Check {
        if !ours.mean.is_finite() {
            return Check::new(Outcome::Undefined, format!("{what} is undefined"));
        }
        if ours.sem.is_finite() && 2.0 * ours.sem > self.value().abs().max(1e-3) {
            return Check::new(
                Outcome::Undefined,
                format!(
                    "{what} {} ± {} is too imprecise to compare (2 SEM > |paper value| {})",
                    num(ours.mean),
                    num(ours.sem),
                    num(self.value())
                ),
            );
        }
        let h = self.half_width(ours.sem);
        let d = (ours.mean - self.value()).abs();
        let (o, word) = if d <= h {
            (Outcome::Pass, "within")
        } else {
            (Outcome::Fail, "outside")
        };
        Check::new(
            o,
            format!(
                "{what} {} is {word} the paper's {} ± {}",
                num(ours.mean),
                num(self.value()),
                num(h)
            ),
        )
    }
}

/// *Direction*: the per-seed values' mean is beyond 2 SEM above `threshold` (`above`) or
/// below it.
pub fn direction(what: &str, s: &Stat, threshold: f64, above: bool) -> Check {
    if !s.mean.is_finite() {
        return Check::new(Outcome::Undefined, format!("{what} is undefined"));
    }
    let sem = if s.sem.is_finite() { s.sem } else { 0.0 };
    let ok = if above {
        s.mean - 2.0 * sem > threshold
    } else {
        s.mean + 2.0 * sem < threshold
    };
    let rel = if above { ">" } else { "<" };
    Check::new(
        if ok { Outcome::Pass } else { Outcome::Fail },
        format!(
            "{what} {} ± {} {} {rel} {} beyond 2 SEM",
            num(s.mean),
            num(sem),
            if ok { "is" } else { "is not" },
            num(threshold)
        ),
    )
}

/// *Significant*: a Bonferroni-corrected p below 0.05.
pub fn significant(what: &str, p_corrected: Option<f64>, m: usize) -> Check {
    match p_corrected {
        Some(p) if p.is_finite() => Check::new(
            if p < 0.05 {
                Outcome::Pass
            } else {
                Outcome::Fail
            },
            format!(
                "{what}: Bonferroni-corrected p = {} (×{m}) {} 0.05",
                pval(p),
                if p < 0.05 { "<" } else { "≥" }
            ),
        ),
        _ => Check::new(
            Outcome::Undefined,
            format!("{what}: no test possible (every paired difference is zero)"),
        ),
    }
}

/// *Matched return*: `(R − R_full)/|R_full| ≥ −0.05` on the mean.
pub fn matched_return(gap: &Stat) -> Check {
    if !gap.mean.is_finite() {
        return Check::new(Outcome::Undefined, "return gap is undefined".into());
    }
    let ok = gap.mean >= -0.05;
    Check::new(
        if ok { Outcome::Pass } else { Outcome::Fail },
        format!(
            "return {} the Full Ensemble's (gap {:+.1}% ± {:.1}%)",
            if ok {
                "no more than 5% below"
            } else {
                "more than 5% below"
            },
            100.0 * gap.mean,
            100.0 * gap.sem
        ),
    )
}

/// A number for a table cell: 3 decimals, or scientific below 0.001.
pub fn num(x: f64) -> String {
    if !x.is_finite() {
        "n/a".into()
    } else if x != 0.0 && x.abs() < 1e-3 {
        format!("{x:.1e}")
    } else if x.abs() >= 100.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.3}")
    }
}

/// The test cell of a claim the paper states without a test: our paired Wilcoxon over seeds
/// (`what` names the compared quantities), or why there is none.
fn descriptive_test(test: Option<&crate::experiment::PairedTest>, what: &str) -> String {
    test.map_or("paired test impossible: no seed differs".into(), |t| {
        format!(
            "(descriptive in the paper) paired Wilcoxon {what}over seeds: p = {}",
            pval(t.p_value)
        )
    })
}

fn pval(p: f64) -> String {
    if p < 1e-3 {
        format!("{p:.1e}")
    } else {
        format!("{p:.3}")
    }
}

/// `mean ± SEM`.
pub fn pm(s: &Stat) -> String {
    if s.mean.is_finite() {
        format!(
            "{} ± {}",
            num(s.mean),
            num(if s.sem.is_finite() { s.sem } else { 0.0 })
        )
    } else {
        "n/a".into()
    }
}

fn pct(s: &Stat) -> String {
    if s.mean.is_finite() {
        format!("{:.1}% ± {:.1}%", 100.0 * s.mean, 100.0 * s.sem.max(0.0))
    } else {
        "n/a".into()
    }
}

/// One row of the report's table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClaimRow {
    /// the claim
    pub claim: String,
    /// the paper's figure
    pub paper: String,
    /// ours
    pub ours: String,
    /// the test and p-value (where the paper claims significance)
    pub test: String,
    /// the checks behind the verdict
    pub checks: Vec<Check>,
    /// extra facts that explain the outcome (not checks)
    pub notes: Vec<String>,
    /// the verdict
    pub verdict: Verdict,
    /// the command that produced the row's results
    pub command: String,
    /// the variant directories the row reads (relative to the results directory)
    pub sources: Vec<String>,
}

impl ClaimRow {
    fn new(claim: &str, paper: &str) -> ClaimRow {
        ClaimRow {
            claim: claim.into(),
            paper: paper.into(),
            ours: "—".into(),
            test: "—".into(),
            checks: vec![],
            notes: vec![],
            verdict: Verdict::NotRun,
            command: "—".into(),
            sources: vec![],
        }
    }

    fn not_run(mut self, why: &str) -> ClaimRow {
        self.verdict = Verdict::NotRun;
        self.notes.push(why.into());
        self
    }

    fn done(mut self) -> ClaimRow {
        self.verdict = verdict(&self.checks);
        self
    }

    /// The "why" cell: every check and note.
    pub fn why(&self) -> String {
        let mut parts: Vec<String> = self
            .checks
            .iter()
            .map(|c| {
                let mark = match c.outcome {
                    Outcome::Pass => "✓",
                    Outcome::Fail => "✗",
                    Outcome::Undefined => "✗ (undefined)",
                };
                format!("{mark} {}", c.text)
            })
            .collect();
        parts.extend(self.notes.iter().cloned());
        parts.join("; ")
    }
}

/// An experiment's results as read back from its directory.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// `summary.json` of the experiment
    pub summary: ExperimentSummary,
    /// each variant's `summary.json`, by variant name
    pub variants: Vec<(String, Summary)>,
}

impl Loaded {
    /// The variant called `name`.
    pub fn variant(&self, name: &str) -> Option<&Summary> {
        self.variants.iter().find(|v| v.0 == name).map(|v| &v.1)
    }

    fn finding(&self, name: &str) -> Option<&Finding> {
        self.summary.finding(name)
    }
}

fn read_json<T: for<'de> Deserialize<'de>>(p: &Path) -> Result<Option<T>, LabError> {
    let text = match fs::read_to_string(p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(LabError::io(p, e)),
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| LabError::Invalid(format!("{}: {e}", p.display())))
}

/// Reads `<results>/<protocol>/` if it is there.
pub fn load(results: &Path, protocol: Protocol) -> Result<Option<Loaded>, LabError> {
    let dir = results.join(protocol.name());
    let Some(summary) = read_json::<ExperimentSummary>(&dir.join("summary.json"))? else {
        return Ok(None);
    };
    let mut variants = Vec::new();
    for v in &summary.variants {
        if let Some(s) = read_json::<Summary>(&dir.join(&v.name).join("summary.json"))? {
            variants.push((v.name.clone(), s));
        }
    }
    Ok(Some(Loaded { summary, variants }))
}

/// One row of the paper's Table 1: environment, then (value, ±) of the hysteresis area, the
/// OOD variance increase and the compute savings.
pub type Table1Row = (&'static str, (f64, f64), (f64, f64), (f64, f64));

/// The paper's Table 1 rows.
pub const PAPER_TABLE1: [Table1Row; 5] = [
    ("CartPole-v1", (0.65, 0.08), (0.57, 0.12), (0.42, 0.05)),
    ("Acrobot-v1", (0.58, 0.11), (0.43, 0.15), (0.38, 0.07)),
    ("MountainCar-v0", (0.71, 0.09), (0.62, 0.10), (0.35, 0.06)),
    ("Hopper-v5", (0.45, 0.15), (0.88, 0.20), (0.45, 0.10)),
    ("Ant-v5", (0.60, 0.12), (0.75, 0.18), (0.40, 0.08)),
];

/// Where `examples/python/experiments_mujoco.py` (issue 4) writes the MuJoCo hysteresis
/// sweeps, in `rsca sweep`'s format: `<results>/mujoco/<dir>/summary.json`.
pub const MUJOCO_DIRS: [(&str, &str); 2] = [("Hopper-v5", "hopper"), ("Ant-v5", "ant")];

/// The note of a row whose activation sits on the sigmoid's floor σ(−kτ): the gate never saw
/// U near τ, so loading and unloading cannot differ.
fn floor_note(s: &Summary) -> Option<String> {
    let floor = rsca_core::gate::sigmoid(-s.k * s.tau);
    let a = s.activation_rate.mean;
    if s.gate != "rsca" || !a.is_finite() {
        return None;
    }
    ((a - floor).abs() <= 0.2 * floor + 0.005).then(|| {
        format!(
            "the Slow Mode share {} equals the sigmoid floor σ(−kτ) = {}: U stays far below τ = {} \
             (mean U {} at the nominal and {} at the top level), so the gate never switches \
             on purpose",
            num(a),
            num(floor),
            s.tau,
            num(s.u_nominal.mean),
            num(s.u_max_level.mean)
        )
    })
}

fn src(exp: &str, variant: &str) -> String {
    format!("{exp}/{variant}")
}

/// Every claim row from the results under `results`.
pub fn claims(results: &Path) -> Result<Vec<ClaimRow>, LabError> {
    let mut exps = Vec::new();
    for p in Protocol::ALL {
        exps.push((p, load(results, p)?));
    }
    let get = |p: Protocol| exps.iter().find(|e| e.0 == p).and_then(|e| e.1.as_ref());
    let mut rows = Vec::new();
    let hyst = get(Protocol::Hysteresis);

    // MuJoCo hooks.
    let mut mujoco: Vec<(&str, Option<Summary>)> = Vec::new();
    for (env, d) in MUJOCO_DIRS {
        mujoco.push((
            env,
            read_json::<Summary>(&results.join("mujoco").join(d).join("summary.json"))?,
        ));
    }
    let m_envs =
        hyst.map_or(0, |h| h.variants.len()) + mujoco.iter().filter(|m| m.1.is_some()).count();
    let mujoco_missing = "not run: needs the Python client: \
                          `examples/python/experiments_mujoco.py` writes `<results>/mujoco/<env>/`";
    // An environment's hysteresis sweep: the MuJoCo ones from the Python script, the others
    // from `rsca experiment hysteresis`; with its source directory and command.
    let sweep_of = |env: &str| -> Result<(&Summary, String, String), &'static str> {
        if let Some((_, m)) = mujoco.iter().find(|m| m.0 == env) {
            let d = MUJOCO_DIRS.iter().find(|d| d.0 == env).map_or("", |d| d.1);
            return m
                .as_ref()
                .map(|s| {
                    (
                        s,
                        format!("mujoco/{d}"),
                        format!("python examples/python/experiments_mujoco.py --env {d}"),
                    )
                })
                .ok_or(mujoco_missing);
        }
        hyst.and_then(|h| Some((h.variant(env)?, h)))
            .map(|(s, h)| (s, src("hysteresis", env), h.summary.command.clone()))
            .ok_or("not run: `rsca experiment hysteresis`")
    };

    // 1. Hysteresis area per environment (Table 1), with significance.
    for &(env, area, _, _) in &PAPER_TABLE1 {
        let mut row = ClaimRow::new(
            &format!("Hysteresis area, {env} (Table 1)"),
            &format!("{} ± {}, Wilcoxon p < 0.01", area.0, area.1),
        );
        let (s, source, command) = match sweep_of(env) {
            Ok(x) => x,
            Err(why) => {
                rows.push(row.not_run(why));
                continue;
            }
        };
        row.command = command;
        row.sources.push(source);
        row.ours = pm(&s.hysteresis_area);
        let p = s
            .hysteresis_wilcoxon
            .as_ref()
            .map(|w| rsca_core::metrics::bonferroni(w.p_value, m_envs));
        row.test = match &s.hysteresis_wilcoxon {
            Some(w) => format!(
                "Wilcoxon signed-rank, load vs unload activation at {} matched levels (seed means): p = {}, ×{m_envs} Bonferroni = {}",
                w.n,
                pval(w.p_value),
                pval(p.unwrap_or(f64::NAN))
            ),
            None => {
                "Wilcoxon impossible: load and unload activations are equal at every level".into()
            }
        };
        row.checks.push(significant("load vs unload", p, m_envs));
        row.checks.push(
            Band::Paper {
                value: area.0,
                pm: area.1,
            }
            .check("area", &s.hysteresis_area),
        );
        row.notes.extend(floor_note(s));
        if s.hysteresis_area.mean < 0.05 {
            row.notes.push(format!(
                "the area {} is below the paper's own random-gating null baseline (0.05): \
                 whatever its p-value, the loop is negligible",
                num(s.hysteresis_area.mean)
            ));
        }
        rows.push(row.done());
    }

    // 2. OOD variance increase (Table 1).
    for &(env, _, ood, _) in &PAPER_TABLE1 {
        let mut row = ClaimRow::new(
            &format!("OOD variance increase, {env} (Table 1)"),
            &format!("+{:.0}% ± {:.0}%", 100.0 * ood.0, 100.0 * ood.1),
        );
        let (s, source, command) = match sweep_of(env) {
            Ok(x) => x,
            Err(why) => {
                rows.push(row.not_run(why));
                continue;
            }
        };
        row.command = command;
        row.sources.push(source);
        row.ours = format!(
            "{} (U {} at the nominal level → {} at the top, loading)",
            pct(&s.ood_variance_increase),
            num(s.u_nominal.mean),
            num(s.u_max_level.mean)
        );
        row.checks
            .push(direction("increase", &s.ood_variance_increase, 0.0, true));
        row.checks.push(
            Band::Paper {
                value: ood.0,
                pm: ood.1,
            }
            .check("increase", &s.ood_variance_increase),
        );
        rows.push(row.done());
    }

    // 3. Compute savings at matched return (Table 1 per env, Fig. 6 on MountainCar).
    for &(env, _, _, sav) in &PAPER_TABLE1 {
        let mut row = ClaimRow::new(
            &format!("Compute savings vs Full Ensemble at matched return, {env} (Table 1)"),
            &format!("{:.0}% ± {:.0}%", 100.0 * sav.0, 100.0 * sav.1),
        );
        let (s, source, command) = match sweep_of(env) {
            Ok(x) => x,
            Err(why) => {
                rows.push(row.not_run(why));
                continue;
            }
        };
        let (Some(savings), Some(full)) = (s.compute_savings.as_ref(), s.full_ensemble.as_ref())
        else {
            rows.push(row.not_run("the sweep ran without the Full Ensemble"));
            continue;
        };
        let gap = crate::experiment::return_gap(&s.mean_return, &full.mean_return);
        row.command = command;
        row.sources.push(source);
        row.ours = format!("{} (return gap {:+.1}%)", pct(savings), 100.0 * gap.mean);
        row.checks.push(direction("savings", savings, 0.0, true));
        row.checks.push(matched_return(&gap));
        row.checks.push(
            Band::Paper {
                value: sav.0,
                pm: sav.1,
            }
            .check("savings", savings),
        );
        if gap.mean > 0.2 {
            row.notes.push(format!(
                "RSCA's return is {:.0}% above the Full Ensemble's ({} vs {}): here the L-layer \
                 alone does better than CEM on the ensemble, so the Full Ensemble is no Oracle \
                 and \"matched return\" is not the paper's situation",
                100.0 * gap.mean,
                num(s.mean_return.mean),
                num(full.mean_return.mean)
            ));
        }
        rows.push(row.done());
    }
    let base = get(Protocol::Baselines);
    {
        let mut row = ClaimRow::new(
            "Compute savings at Oracle-level return, MountainCar (§6.6, Fig. 6)",
            "≈ 40% (H-layer active ≈ 60%), return matches the Full Ensemble",
        );
        match base.and_then(|b| {
            Some((
                b,
                b.finding("compute_savings")?,
                b.finding("return_gap_rsca")?,
            ))
        }) {
            Some((b, sav, gap)) => {
                row.command = b.summary.command.clone();
                row.sources = vec![src("baselines", "rsca"), src("baselines", "full_ensemble")];
                row.ours = format!(
                    "{} (return gap {:+.1}%)",
                    pct(&sav.value),
                    100.0 * gap.value.mean
                );
                row.checks.push(direction("savings", &sav.value, 0.0, true));
                row.checks.push(matched_return(&gap.value));
                row.checks
                    .push(Band::approx(0.40).check("savings", &sav.value));
                if let Some(s) = b.variant("rsca") {
                    row.notes.extend(floor_note(s));
                }
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment baselines`")),
        }
    }
    {
        let mut row = ClaimRow::new(
            "Single Policy fails above 1.5×, RSCA tracks the Full Ensemble, MountainCar (Fig. 6)",
            "Single Policy collapses for δ > 1.5; RSCA matches the Oracle throughout",
        );
        match base.and_then(|b| {
            Some((
                b,
                b.finding("return_gap_single_hard")?,
                b.finding("return_gap_rsca_hard")?,
            ))
        }) {
            Some((b, single, rsca)) => {
                row.command = b.summary.command.clone();
                row.sources = vec![
                    src("baselines", "single_policy"),
                    src("baselines", "rsca"),
                    src("baselines", "full_ensemble"),
                ];
                row.ours = format!(
                    "return gap to the Full Ensemble over δ > 1.5: Single Policy {:+.1}% ± {:.1}%, RSCA {:+.1}% ± {:.1}%",
                    100.0 * single.value.mean,
                    100.0 * single.value.sem,
                    100.0 * rsca.value.mean,
                    100.0 * rsca.value.sem
                );
                row.checks.push(direction(
                    "Single Policy's return gap",
                    &single.value,
                    -0.10,
                    false,
                ));
                row.checks.push(matched_return(&rsca.value));
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment baselines`")),
        }
    }

    // 4. Chatter reduction at σ = 0.3 (§5.6).
    let noise = get(Protocol::Noise);
    {
        let mut row = ClaimRow::new(
            "Chatter reduction by β = 0.9 at σ = 0.3 (§5.6, Fig. 5)",
            "25.1 (β = 0) vs 1.0 (β = 0.9) switches/episode: 96% reduction",
        );
        match noise.and_then(|n| {
            Some((
                n,
                n.variant("beta0-sigma0.3")?,
                n.variant("beta0.9-sigma0.3")?,
                n.finding("chatter_reduction_sigma0.3")?,
            ))
        }) {
            Some((n, b0, b9, red)) => {
                row.command = n.summary.command.clone();
                row.sources = vec![
                    src("noise", "beta0-sigma0.3"),
                    src("noise", "beta0.9-sigma0.3"),
                ];
                row.ours = format!(
                    "{} (β = 0) vs {} (β = 0.9): reduction {}",
                    pm(&b0.chatter_per_episode),
                    pm(&b9.chatter_per_episode),
                    pct(&red.value)
                );
                row.test = red.test.as_ref().map_or("—".into(), |t| {
                    format!(
                        "(descriptive in the paper) paired Wilcoxon over seeds: p = {}",
                        pval(t.p_value)
                    )
                });
                row.checks
                    .push(direction("reduction", &red.value, 0.0, true));
                row.checks
                    .push(Band::approx(0.96).check("reduction", &red.value));
                row.notes.extend(floor_note(b0));
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment noise`")),
        }
    }

    // 5. Boundary hesitation at g = 15 (§5.5).
    let boundary = get(Protocol::Boundary);
    {
        let mut row = ClaimRow::new(
            "Boundary hesitation: failures at g = 15 while loading (§5.5, Fig. 4)",
            "20% (β = 0.9) vs 0% (β = 0)",
        );
        match boundary.and_then(|b| {
            Some((
                b,
                b.finding("failure_top_load_beta0.9")?,
                b.finding("failure_top_load_beta0")?,
                b.finding("failure_top_load_difference")?,
            ))
        }) {
            Some((b, f9, f0, d)) => {
                row.command = b.summary.command.clone();
                row.sources = vec![src("boundary", "beta0.9"), src("boundary", "beta0")];
                row.ours = format!(
                    "{} (β = 0.9) vs {} (β = 0): difference {}",
                    pct(&f9.value),
                    pct(&f0.value),
                    pct(&d.value)
                );
                row.test = descriptive_test(d.test.as_ref(), "");
                row.checks.push(direction(
                    "β = 0.9 − β = 0 failure difference",
                    &d.value,
                    0.0,
                    true,
                ));
                row.checks
                    .push(Band::approx(0.20).check("difference", &d.value));
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment boundary`")),
        }
    }

    // 6. Frozen-ensemble area (App. D).
    let frozen = get(Protocol::Frozen);
    {
        let mut row = ClaimRow::new(
            "Frozen control collapses the loop (App. D, Fig. 10)",
            "area ≈ 0.0004 (frozen) vs ≈ 0.65 (active)",
        );
        match frozen.and_then(|f| {
            Some((
                f,
                f.variant("frozen")?,
                f.variant("rsca")?,
                f.finding("area_difference")?,
            ))
        }) {
            Some((f, fr, act, d)) => {
                row.command = f.summary.command.clone();
                row.sources = vec![src("frozen", "frozen"), src("frozen", "rsca")];
                row.ours = format!(
                    "{} (frozen) vs {} (active)",
                    pm(&fr.hysteresis_area),
                    pm(&act.hysteresis_area)
                );
                row.test = descriptive_test(d.test.as_ref(), "");
                row.checks
                    .push(direction("active − frozen area", &d.value, 0.0, true));
                row.checks.push(
                    Band::Tolerance {
                        value: 0.0004,
                        rel: 0.1,
                        abs: 0.01,
                    }
                    .check("frozen area", &fr.hysteresis_area),
                );
                row.notes.extend(floor_note(act));
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment frozen`")),
        }
    }

    // 7. Random gating (Table 1's null baseline).
    {
        let mut row = ClaimRow::new(
            "Random gating null baseline (Table 1)",
            "area ≈ 0.05 ± 0.02; RSCA's areas 10–15× larger",
        );
        match base.and_then(|b| {
            Some((
                b,
                b.variant("random")?,
                b.variant("rsca")?,
                b.finding("area_rsca_minus_random")?,
            ))
        }) {
            Some((b, r, a, d)) => {
                row.command = b.summary.command.clone();
                row.sources = vec![src("baselines", "random"), src("baselines", "rsca")];
                let ratio = a.hysteresis_area.mean / r.hysteresis_area.mean;
                row.ours = format!(
                    "{} (random) vs {} (RSCA, MountainCar): ratio {}",
                    pm(&r.hysteresis_area),
                    pm(&a.hysteresis_area),
                    num(ratio)
                );
                row.test = descriptive_test(d.test.as_ref(), "");
                row.checks
                    .push(direction("RSCA − random area", &d.value, 0.0, true));
                row.checks.push(
                    Band::Paper {
                        value: 0.05,
                        pm: 0.02,
                    }
                    .check("random area", &r.hysteresis_area),
                );
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment baselines`")),
        }
    }

    // 8. Survival margin (App. L).
    {
        let mut row = ClaimRow::new(
            "Survival margin M_s = ⌈ln τ / ln β⌉ (App. L)",
            "7 steps at β = 0.9, τ = 0.5",
        );
        match hyst.and_then(|h| Some((h, h.variant("CartPole-v1")?))) {
            Some((h, s)) => {
                row.command = h.summary.command.clone();
                row.sources = vec![src("hysteresis", "CartPole-v1")];
                let a = s.survival_margin_analytic;
                row.ours = format!(
                    "analytic {}, measured {} (seed {} trace)",
                    a.map_or("n/a".into(), |m| m.to_string()),
                    s.survival_margin_measured.map_or("n/a".into(), num),
                    s.seeds.first().copied().unwrap_or(0)
                );
                row.checks.push(Check::new(
                    if a == Some(7) {
                        Outcome::Pass
                    } else {
                        Outcome::Fail
                    },
                    format!(
                        "Eq. 38 gives {} at β = {}, τ = {}",
                        a.map_or("n/a".into(), |m| m.to_string()),
                        s.beta,
                        s.tau
                    ),
                ));
                row.checks.push(match s.survival_margin_measured {
                    Some(m) => Check::new(
                        if (m - 7.0).abs() <= 1.0 {
                            Outcome::Pass
                        } else {
                            Outcome::Fail
                        },
                        format!(
                            "the measured margin {} is {} 7 ± 1 [project tolerance]",
                            num(m),
                            if (m - 7.0).abs() <= 1.0 {
                                "within"
                            } else {
                                "outside"
                            }
                        ),
                    ),
                    None => Check::new(
                        Outcome::Undefined,
                        "no App. L event in the trace (α_raw never fell from ≥ 0.5 while α ≥ τ)"
                            .into(),
                    ),
                });
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment hysteresis`")),
        }
    }

    // 9. τ sensitivity (App. F).
    let tau = get(Protocol::Tau);
    {
        let mut row = ClaimRow::new(
            "τ sensitivity: the loop persists for τ ∈ {0.1 … 0.9} (App. F, Table 6)",
            "areas 0.72, 0.68, 0.65, 0.61, 0.55; Slow Mode 85, 72, 58, 42, 28%",
        );
        match tau {
            Some(t) if TAUS.iter().all(|x| t.variant(&format!("tau{x}")).is_some()) => {
                row.command = t.summary.command.clone();
                let m = TAUS.len();
                let mut cells = Vec::new();
                let mut all_sig = true;
                let mut all_in = true;
                let mut ps = Vec::new();
                let mut shares = Vec::new();
                for (x, paper) in TAUS.iter().zip(PAPER_TAU_TABLE) {
                    let name = format!("tau{x}");
                    row.sources.push(src("tau", &name));
                    let Some(s) = t.variant(&name) else { continue };
                    let p = s
                        .hysteresis_wilcoxon
                        .as_ref()
                        .map(|w| rsca_core::metrics::bonferroni(w.p_value, m));
                    ps.push(format!("τ={x}: {}", p.map_or("n/a".into(), pval)));
                    let c = significant("", p, m);
                    all_sig &= c.outcome == Outcome::Pass;
                    let b = Band::Paper {
                        value: paper.1,
                        pm: paper.2,
                    }
                    .check("", &s.hysteresis_area);
                    all_in &= b.outcome == Outcome::Pass;
                    cells.push(format!(
                        "τ={x}: {} ({:.1}% Slow)",
                        pm(&s.hysteresis_area),
                        100.0 * s.activation_rate.mean
                    ));
                    shares.push(s.activation_rate.mean);
                }
                row.ours = cells.join("; ");
                row.test = format!(
                    "Wilcoxon load vs unload per τ, ×{m} Bonferroni: {}",
                    ps.join(", ")
                );
                let pf = |b: bool| if b { Outcome::Pass } else { Outcome::Fail };
                row.checks.push(Check::new(
                    pf(all_sig),
                    format!(
                        "significant hysteresis at {} τ",
                        if all_sig { "every" } else { "not every" }
                    ),
                ));
                row.checks.push(Check::new(
                    pf(all_in),
                    format!(
                        "the area is {} the paper's band at every τ",
                        if all_in { "within" } else { "not within" }
                    ),
                ));
                let falls = shares.windows(2).all(|w| w[1] < w[0]);
                row.checks.push(Check::new(
                    pf(falls),
                    format!(
                        "the Slow Mode share {} as τ rises",
                        if falls { "falls" } else { "does not fall" }
                    ),
                ));
                if let Some(s) = t.variant("tau0.5") {
                    row.notes.extend(floor_note(s));
                }
                rows.push(row.done());
            }
            _ => rows.push(row.not_run("not run: `rsca experiment tau`")),
        }
    }

    // 10. Buffer-lag dominance (§6.3, Table 3) and the buffer's mean-difficulty lag (App. E).
    let buffer = get(Protocol::Buffer);
    {
        let mut row = ClaimRow::new(
            "Buffer lag, not β, dominates the hysteresis (§6.3, Table 3)",
            "areas 0.061 / 0.049 (buffer 200, β 0 / 0.9), 0.008 / ≈0 (5000); buffer effect −0.05, β effect −0.01: 82% of the effect",
        );
        match buffer.and_then(|b| {
            Some((
                b,
                b.finding("buffer_effect")?,
                b.finding("beta_effect")?,
                b.finding("buffer_share")?,
            ))
        }) {
            Some((b, be, ce, share)) => {
                row.command = b.summary.command.clone();
                let mut cells = Vec::new();
                for n in [
                    "buffer200-beta0",
                    "buffer200-beta0.9",
                    "buffer5000-beta0",
                    "buffer5000-beta0.9",
                ] {
                    row.sources.push(src("buffer", n));
                    if let Some(s) = b.variant(n) {
                        cells.push(format!("{n}: {}", pm(&s.hysteresis_area)));
                    }
                }
                row.ours = format!(
                    "{}; buffer effect {}, β effect {}, buffer share {}",
                    cells.join(", "),
                    pm(&be.value),
                    pm(&ce.value),
                    pct(&share.value)
                );
                row.test = descriptive_test(share.test.as_ref(), "|buffer effect| vs |β effect| ");
                row.checks
                    .push(direction("buffer share", &share.value, 0.5, true));
                row.checks
                    .push(Band::approx(0.82).check("buffer share", &share.value));
                if let Some(s) = b.variant("buffer200-beta0.9") {
                    row.notes.extend(floor_note(s));
                }
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment buffer`")),
        }
    }
    {
        let mut row = ClaimRow::new(
            "Buffer mean gravity lags while unloading (§6.3, App. E)",
            "≈ 11.5 at g = 9.8 (+15%)",
        );
        match hyst.and_then(|h| Some((h, h.variant("CartPole-v1")?))) {
            Some((h, s)) => {
                row.command = h.summary.command.clone();
                row.sources = vec![src("hysteresis", "CartPole-v1")];
                row.ours = format!(
                    "{} at g = {} ({}; buffer {})",
                    pm(&s.buffer_mean_difficulty_at_end),
                    s.levels.first().copied().unwrap_or(f64::NAN),
                    pct(&s.buffer_lag_at_end),
                    s.buffer_size
                );
                row.checks
                    .push(direction("lag", &s.buffer_lag_at_end, 0.0, true));
                row.checks
                    .push(Band::approx(0.15).check("lag", &s.buffer_lag_at_end));
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment hysteresis`")),
        }
    }

    // 11. Entropy gating lock-in (§6.5).
    {
        let mut row = ClaimRow::new(
            "Entropy gating locks into Slow Mode (§6.5)",
            "99.5% Slow Mode, no return to Fast Mode when difficulty falls",
        );
        match base.and_then(|b| {
            Some((
                b,
                b.variant("entropy")?,
                b.finding("entropy_activation_end_of_unloading")?,
            ))
        }) {
            Some((b, e, end)) => {
                row.command = b.summary.command.clone();
                row.sources = vec![src("baselines", "entropy")];
                row.ours = format!(
                    "{} Slow Mode overall, {} at the end of unloading ({})",
                    pct(&e.activation_rate),
                    pct(&end.value),
                    e.env
                );
                row.checks.push(direction(
                    "Slow Mode share at the end of unloading",
                    &end.value,
                    0.9,
                    true,
                ));
                row.checks
                    .push(Band::approx(0.995).check("Slow Mode share", &e.activation_rate));
                row.notes.push(format!(
                    "the paper saw it with binary actions (CartPole, H ≤ ln 2); here {} with 3 actions (H ≤ ln 3 = 1.099) and an L-layer distilled with an entropy penalty [project]",
                    e.env
                ));
                rows.push(row.done());
            }
            None => rows.push(row.not_run("not run: `rsca experiment baselines`")),
        }
    }

    // 12. Per-step latency (§7's CEM 12 ms, RSCA 8.7 ms).
    {
        let mut row = ClaimRow::new(
            "Per-step latency: CEM vs RSCA (SPEC §7)",
            "CEM 12 ms, RSCA 8.7 ms per step (one i7-9700K core)",
        );
        let t: Option<serde_json::Value> = read_json(
            &results
                .join("hysteresis")
                .join("CartPole-v1")
                .join("timing.json"),
        )?;
        match (hyst, t) {
            (Some(h), Some(t)) => {
                row.command = h.summary.command.clone();
                row.sources = vec![src("hysteresis", "CartPole-v1")];
                let f = |k: &str| t[k].as_f64().unwrap_or(f64::NAN);
                let (full, step, cem) = (
                    f("full_ensemble_step_mean_us"),
                    f("step_mean_us"),
                    f("full_ensemble_plan_median_us"),
                );
                row.ours = format!(
                    "mean step: Full Ensemble {:.2} ms, RSCA {:.2} ms (CEM plan median {:.2} ms; this machine, seeds in parallel)",
                    full / 1e3,
                    step / 1e3,
                    cem / 1e3
                );
                let ok = step < full;
                row.checks.push(Check::new(
                    if ok {
                        Outcome::Pass
                    } else if step.is_finite() && full.is_finite() {
                        Outcome::Fail
                    } else {
                        Outcome::Undefined
                    },
                    format!(
                        "an RSCA step is {} than a Full-Ensemble step on average",
                        if ok { "cheaper" } else { "not cheaper" }
                    ),
                ));
                row.notes.push(
                    "absolute times depend on the hardware: not compared with the paper's".into(),
                );
                rows.push(row.done());
            }
            _ => rows.push(row.not_run("not run: `rsca experiment hysteresis`")),
        }
    }
    Ok(rows)
}

/// Where to read and write.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// the results directory (`rsca experiment --out`)
    pub results: PathBuf,
    /// the report file
    pub out: PathBuf,
    /// `docs/deviations.md`, listed at the end
    pub deviations: PathBuf,
    /// Where to copy every file the report links (the embedded figures, the configs), in the
    /// results' layout, linking there instead: a report that can be committed without the
    /// results directory (`docs/report` beside `docs/REPORT.md`). `None` links into `results`.
    pub assets: Option<PathBuf>,
}

/// What [`write`] produced.
#[derive(Debug, Clone)]
pub struct ReportOutput {
    /// the rows of the claims table
    pub rows: Vec<ClaimRow>,
    /// the report file
    pub path: PathBuf,
}

/// `to` relative to the directory `from` (both made absolute first).
pub fn relative(from: &Path, to: &Path) -> PathBuf {
    let abs = |p: &Path| {
        fs::canonicalize(p).unwrap_or_else(|_| {
            std::env::current_dir()
                .map(|d| d.join(p))
                .unwrap_or_else(|_| p.to_path_buf())
        })
    };
    let (f, t) = (abs(from), abs(to));
    let fc: Vec<Component> = f.components().collect();
    let tc: Vec<Component> = t.components().collect();
    let common = fc.iter().zip(&tc).take_while(|(a, b)| a == b).count();
    let mut r = PathBuf::new();
    for _ in common..fc.len() {
        r.push("..");
    }
    for c in &tc[common..] {
        r.push(c.as_os_str());
    }
    if r.as_os_str().is_empty() {
        r.push(".");
    }
    r
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The targets of the markdown links and images in `md`, in order.
pub fn links(md: &str) -> Vec<&str> {
    md.split("](")
        .skip(1)
        .filter_map(|s| s.split(')').next())
        .collect()
}

/// The link to `path` (relative to the results) from the report, remembered in `used` so
/// that [`ReportOptions::assets`] gets a copy.
fn link(used: &mut Vec<String>, rel_results: &Path, path: &str) -> String {
    used.push(path.to_string());
    rel_results.join(path).to_string_lossy().replace('\\', "/")
}

/// The variant figures the report embeds beside each protocol's comparison plots: the loops
/// the claims are about (Fig. 1, 2, 10) and Fig. 5's α traces; every other variant's figures
/// are in its directory.
fn variant_figures(p: Protocol) -> Vec<(&'static str, &'static str)> {
    match p {
        Protocol::Hysteresis => vec![
            ("CartPole-v1", "hysteresis_loop.png"),
            ("Acrobot-v1", "hysteresis_loop.png"),
            ("MountainCar-v0", "hysteresis_loop.png"),
            ("CartPole-v1", "uncertainty.png"),
            ("CartPole-v1", "returns.png"),
        ],
        Protocol::Noise => vec![
            ("beta0-sigma0.3", "alpha_trace.png"),
            ("beta0.9-sigma0.3", "alpha_trace.png"),
        ],
        Protocol::Frozen => vec![("frozen", "hysteresis_loop.png")],
        Protocol::Baselines => vec![
            ("rsca", "hysteresis_loop.png"),
            ("random", "hysteresis_loop.png"),
            ("entropy", "alpha_trace.png"),
        ],
        _ => vec![],
    }
}

/// Writes the report and returns its rows.
pub fn write(opts: &ReportOptions) -> Result<ReportOutput, LabError> {
    let rows = claims(&opts.results)?;
    let out_dir = opts
        .out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    fs::create_dir_all(&out_dir).map_err(|e| LabError::io(&out_dir, e))?;
    if opts
        .assets
        .as_ref()
        .is_some_and(|a| relative(a, &opts.results) == Path::new("."))
    {
        return Err(LabError::Config(crate::ConfigError::Invalid(
            "the assets directory must not be the results directory".into(),
        )));
    }
    let rel = relative(&out_dir, opts.assets.as_ref().unwrap_or(&opts.results));
    let mut used: Vec<String> = Vec::new();
    // The command as typed; an absolute path would put this machine's layout in the report.
    let shown = if opts.results.is_relative() {
        opts.results.clone()
    } else {
        opts.results
            .file_name()
            .map_or_else(|| PathBuf::from("results"), PathBuf::from)
    };
    let mut md = String::new();
    let _ = writeln!(md, "# RSCA: the paper's claims beside our measurements\n");
    let _ = writeln!(
        md,
        "Generated by `rsca experiment report --results {}` from the result directories of \
         `rsca experiment`; every verdict follows the rules below, computed from the files, \
         never set by hand. The paper's tables disagree with each other in places (Table 3's \
         areas of ≈ 0.05 against Table 1's 0.65); a claim that does not reproduce is a finding, \
         and nothing here was tuned toward the paper's numbers.\n",
        shown.display()
    );
    let mut quick = false;
    let mut seeds = Vec::new();
    for p in Protocol::ALL {
        if let Some(l) = load(&opts.results, p)? {
            quick |= l.summary.quick;
            seeds.push(format!("{}: {} seeds", p.name(), l.summary.seeds.len()));
        }
    }
    for (_, d) in MUJOCO_DIRS {
        let f = opts.results.join("mujoco").join(d).join("summary.json");
        if let Some(s) = read_json::<Summary>(&f)? {
            seeds.push(format!("mujoco/{d}: {} seeds", s.seeds.len()));
        }
    }
    if quick {
        let _ = writeln!(
            md,
            "> **Test-sized results (`--quick`)**: 5 levels, 1 short episode per level, small \
             pre-training. These numbers only show that the pipeline works; they are not the \
             paper's protocol.\n"
        );
    }
    if !seeds.is_empty() {
        let _ = writeln!(md, "Seeds: {}.\n", seeds.join(", "));
    }
    let count = |v: Verdict| rows.iter().filter(|r| r.verdict == v).count();
    let _ = writeln!(
        md,
        "**{} claims: {} reproduced, {} differ, {} not reproduced, {} not run.**\n",
        rows.len(),
        count(Verdict::Reproduced),
        count(Verdict::Differs),
        count(Verdict::NotReproduced),
        count(Verdict::NotRun)
    );
    let _ = writeln!(md, "## Claims\n");
    let _ = writeln!(
        md,
        "| # | claim | paper | ours (mean ± SEM over seeds) | test | verdict | why |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for (i, r) in rows.iter().enumerate() {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | **{}** | {} |",
            i + 1,
            md_cell(&r.claim),
            md_cell(&r.paper),
            md_cell(&r.ours),
            md_cell(&r.test),
            r.verdict.text(),
            md_cell(&r.why())
        );
    }
    let _ = writeln!(md, "\n## Rules\n");
    let _ = writeln!(
        md,
        "- **reproduced**: every check of the row passes; **not reproduced**: every check \
         fails; **differs**: some pass, some fail; **not run**: the results are absent. An \
         undefined value (NaN, no possible test) fails its check.\n\
         - *Within the paper's band*: |ours − paper| ≤ 2·√(SEM² + pm²) where the paper states \
         ± pm; where it states none, ≤ 2·SEM + 10% of the paper's value (or the absolute floor \
         the row names); undefined when ours is too imprecise to tell (2·SEM > |paper value|).\n\
         - *Significant* (only where the paper claims significance: the hysteresis of Table 1 \
         and Table 6): paired Wilcoxon signed-rank of loading vs unloading activation at \
         matched levels, Bonferroni-corrected over the environments (or τ values) tested, \
         p < 0.05.\n\
         - *Direction* (descriptive claims): the mean of the per-seed values beyond 2 SEM of \
         the threshold named in the row.\n\
         - *Matched return* [project]: (R − R_full)/|R_full| ≥ −0.05.\n"
    );
    let _ = writeln!(md, "## Where each row comes from\n");
    for (i, r) in rows.iter().enumerate() {
        let srcs: Vec<String> = r
            .sources
            .iter()
            .map(|s| {
                let l = link(&mut used, &rel, &format!("{s}/config.toml"));
                format!("[`{s}`]({l})")
            })
            .collect();
        let _ = writeln!(
            md,
            "{}. `{}` — config: {}",
            i + 1,
            r.command,
            if srcs.is_empty() {
                "—".into()
            } else {
                srcs.join(", ")
            }
        );
    }
    let _ = writeln!(
        md,
        "\nEach variant directory re-runs alone with `rsca sweep --config <dir>/config.toml`.\n"
    );

    let _ = writeln!(md, "## Figures\n");
    for p in Protocol::ALL {
        let dir = opts.results.join(p.name());
        let Some(l) = load(&opts.results, p)? else {
            continue;
        };
        let _ = writeln!(
            md,
            "### {} — `{}`\n\n{}\n",
            p.name(),
            l.summary.command,
            l.summary.description
        );
        let mut pngs: Vec<String> = Vec::new();
        if let Ok(rd) = fs::read_dir(&dir) {
            let mut names: Vec<String> = rd
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".png"))
                .collect();
            names.sort();
            pngs.extend(names.into_iter().map(|n| format!("{}/{n}", p.name())));
        }
        for (v, f) in variant_figures(p) {
            if dir.join(v).join(f).exists() {
                pngs.push(format!("{}/{v}/{f}", p.name()));
            }
        }
        for png in pngs {
            let _ = writeln!(md, "![{png}]({})\n", link(&mut used, &rel, &png));
        }
    }
    let mujoco: Vec<&str> = MUJOCO_DIRS
        .iter()
        .map(|d| d.1)
        .filter(|d| opts.results.join("mujoco").join(d).is_dir())
        .collect();
    if !mujoco.is_empty() {
        let _ = writeln!(
            md,
            "### mujoco — `python examples/python/experiments_mujoco.py`\n\n\
             Table 1's MuJoCo rows through the Python client: torso mass ×1 → ×3 → ×1 (step \
             0.2), beside the Full Ensemble\n"
        );
        for d in mujoco {
            for f in ["hysteresis_loop.png", "uncertainty.png", "returns.png"] {
                let png = format!("mujoco/{d}/{f}");
                if opts.results.join(&png).is_file() {
                    let _ = writeln!(md, "![{png}]({})\n", link(&mut used, &rel, &png));
                }
            }
        }
    }

    let _ = writeln!(md, "## Beyond the paper\n");
    for p in [Protocol::Nonstationary, Protocol::Adaptive] {
        let Some(l) = load(&opts.results, p)? else {
            let _ = writeln!(md, "- `{}`: not run.\n", p.name());
            continue;
        };
        let _ = writeln!(
            md,
            "### {} — `{}`\n\n{}\n",
            p.name(),
            l.summary.command,
            l.summary.description
        );
        let _ = writeln!(
            md,
            "| variant | Slow Mode share | chatter/episode | return | failure rate | H-layer calls | area |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|");
        for v in &l.summary.variants {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {} |",
                md_cell(&v.label),
                pm(&v.activation_rate),
                pm(&v.chatter_per_episode),
                pm(&v.mean_return),
                pm(&v.failure_rate),
                pm(&v.h_layer_calls),
                pm(&v.hysteresis_area)
            );
        }
        let _ = writeln!(md);
        for f in &l.summary.findings {
            let _ = writeln!(
                md,
                "- {}: {}{}",
                f.description,
                pm(&f.value),
                f.test.as_ref().map_or(String::new(), |t| format!(
                    " (paired Wilcoxon p = {})",
                    pval(t.p_value)
                ))
            );
        }
        let _ = writeln!(md);
    }

    let _ = writeln!(md, "## Deviations from the paper\n");
    match fs::read_to_string(&opts.deviations) {
        Ok(text) => {
            let body: Vec<&str> = text
                .lines()
                .skip_while(|l| l.starts_with("# ") || l.trim().is_empty())
                .collect();
            let _ = writeln!(
                md,
                "From `docs/deviations.md` ([project] choices, with their reasons):\n"
            );
            let _ = writeln!(md, "{}", body.join("\n"));
        }
        Err(e) => {
            let _ = writeln!(
                md,
                "(`{}` could not be read: {e})",
                opts.deviations.display()
            );
        }
    }
    fs::write(&opts.out, md).map_err(|e| LabError::io(&opts.out, e))?;
    if let Some(assets) = &opts.assets {
        used.sort();
        used.dedup();
        for f in &used {
            let (from, to) = (opts.results.join(f), assets.join(f));
            if !from.is_file() {
                continue; // a row without results links a config that does not exist
            }
            if let Some(d) = to.parent() {
                fs::create_dir_all(d).map_err(|e| LabError::io(d, e))?;
            }
            fs::copy(&from, &to).map_err(|e| LabError::io(&to, e))?;
        }
    }
    Ok(ReportOutput {
        rows,
        path: opts.out.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stat(v: &[f64]) -> Stat {
        Stat::of(v.to_vec())
    }

    fn check(o: Outcome) -> Check {
        Check::new(o, String::new())
    }

    #[test]
    fn verdicts_follow_the_rules() {
        use Outcome::*;
        assert_eq!(verdict(&[]), Verdict::NotRun);
        assert_eq!(verdict(&[check(Pass), check(Pass)]), Verdict::Reproduced);
        assert_eq!(verdict(&[check(Pass), check(Fail)]), Verdict::Differs);
        assert_eq!(verdict(&[check(Pass), check(Undefined)]), Verdict::Differs);
        assert_eq!(
            verdict(&[check(Fail), check(Undefined)]),
            Verdict::NotReproduced
        );
    }

    #[test]
    fn bands() {
        // The paper's ± and our SEM add in quadrature: 2·√(0.03² + 0.04²) = 0.1.
        let b = Band::Paper {
            value: 0.65,
            pm: 0.04,
        };
        assert!((b.half_width(0.03) - 0.1).abs() < 1e-12);
        // With our SEM 0 the band is 2·0.04 = 0.08 wide on each side.
        assert_eq!(b.check("area", &stat(&[0.58, 0.58])).outcome, Outcome::Pass);
        assert_eq!(b.check("area", &stat(&[0.56, 0.56])).outcome, Outcome::Fail);
        assert_eq!(
            b.check("area", &stat(&[0.002, 0.002])).outcome,
            Outcome::Fail
        );
        assert_eq!(
            b.check("area", &stat(&[f64::NAN])).outcome,
            Outcome::Undefined
        );
        // No stated spread: 2·SEM + 10% of the value, or the absolute floor.
        let t = Band::approx(0.96);
        assert!((t.half_width(0.0) - 0.096).abs() < 1e-12);
        assert_eq!(t.check("r", &stat(&[0.87, 0.87])).outcome, Outcome::Pass);
        assert_eq!(t.check("r", &stat(&[0.85, 0.85])).outcome, Outcome::Fail);
        let f = Band::Tolerance {
            value: 0.0004,
            rel: 0.1,
            abs: 0.01,
        };
        assert_eq!(
            f.check("frozen", &stat(&[0.009, 0.009])).outcome,
            Outcome::Pass
        );
        assert_eq!(
            f.check("frozen", &stat(&[0.02, 0.02])).outcome,
            Outcome::Fail
        );
    }

    #[test]
    fn directions_significance_and_matched_return() {
        // mean 0.5, SEM 0.1: beyond 2 SEM above 0, not above 0.4.
        let s = stat(&[0.4, 0.6, 0.3, 0.7]);
        assert!((s.sem - 0.0912870929).abs() < 1e-9);
        assert_eq!(direction("x", &s, 0.0, true).outcome, Outcome::Pass);
        assert_eq!(direction("x", &s, 0.4, true).outcome, Outcome::Fail);
        assert_eq!(direction("x", &s, 1.0, false).outcome, Outcome::Pass);
        assert_eq!(
            direction("x", &stat(&[f64::NAN]), 0.0, true).outcome,
            Outcome::Undefined
        );
        assert_eq!(significant("h", Some(0.01), 3).outcome, Outcome::Pass);
        assert_eq!(significant("h", Some(0.05), 3).outcome, Outcome::Fail);
        assert_eq!(significant("h", None, 3).outcome, Outcome::Undefined);
        assert_eq!(matched_return(&stat(&[-0.04])).outcome, Outcome::Pass);
        assert_eq!(matched_return(&stat(&[-0.06])).outcome, Outcome::Fail);
    }

    #[test]
    fn relative_paths() {
        let base = std::env::temp_dir().join(format!("rsca-rel-{}", std::process::id()));
        let docs = base.join("docs");
        let res = base.join("results").join("x");
        fs::create_dir_all(&docs).unwrap();
        fs::create_dir_all(&res).unwrap();
        assert_eq!(relative(&docs, &res), PathBuf::from("../results/x"));
        assert_eq!(relative(&base, &res), PathBuf::from("results/x"));
        assert_eq!(relative(&res, &res), PathBuf::from("."));
        let _ = fs::remove_dir_all(&base);
    }

    #[test]
    fn numbers_print_readably() {
        assert_eq!(num(0.6543), "0.654");
        assert_eq!(num(0.0004), "4.0e-4");
        assert_eq!(num(0.0), "0.000");
        assert_eq!(num(500.0), "500.0");
        assert_eq!(num(f64::NAN), "n/a");
        assert_eq!(pm(&stat(&[1.0, 3.0])), "2.000 ± 1.000");
    }
}
