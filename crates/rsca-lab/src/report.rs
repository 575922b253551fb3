//! `rsca experiment report`: `docs/REPORT.md` from the result directories of
//! `rsca experiment` — for each of the paper's headline claims (SPEC §7) one row with the
//! paper's figure, ours (mean ± SEM over seeds), the test and p-value where the paper claims
//! significance, and a verdict computed by the rules below, never by hand.
//!
//! Each claim is one entry of [`claim_table`] — its text, the paper's figure, its [`Source`]
//! (protocol and variants, or an environment's sweep) and the extractor that reads ours and
//! applies the checks — evaluated on each [`Configuration`] (a label and a results root): one
//! column of the report per configuration, e.g. the paper's configuration beside the project
//! default. Parts of the report that are not paper claims are [`SECTIONS`].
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

/// One results root read back: every protocol of `rsca experiment`, the MuJoCo sweeps of the
/// Python client and CartPole's timing — everything a claim may read, read once.
#[derive(Debug, Clone)]
pub struct Results {
    protocols: Vec<(Protocol, Option<Loaded>)>,
    mujoco: Vec<(&'static str, Option<Summary>)>,
    timing: Option<serde_json::Value>,
}

impl Results {
    /// Reads `<root>/<protocol>/`, `<root>/mujoco/<dir>/` and CartPole's `timing.json`, each if
    /// it is there.
    pub fn load(root: &Path) -> Result<Results, LabError> {
        let mut protocols = Vec::new();
        for p in Protocol::ALL {
            protocols.push((p, load(root, p)?));
        }
        let mut mujoco = Vec::new();
        for (env, d) in MUJOCO_DIRS {
            let f = root.join("mujoco").join(d).join("summary.json");
            mujoco.push((env, read_json::<Summary>(&f)?));
        }
        let timing = read_json(
            &root
                .join("hysteresis")
                .join("CartPole-v1")
                .join("timing.json"),
        )?;
        Ok(Results {
            protocols,
            mujoco,
            timing,
        })
    }

    /// The protocol's results, if it ran.
    pub fn protocol(&self, p: Protocol) -> Option<&Loaded> {
        self.protocols
            .iter()
            .find(|e| e.0 == p)
            .and_then(|e| e.1.as_ref())
    }

    /// The number of environments whose hysteresis is tested: Table 1's Bonferroni `m`.
    pub fn hysteresis_envs(&self) -> usize {
        self.protocol(Protocol::Hysteresis)
            .map_or(0, |h| h.variants.len())
            + self.mujoco.iter().filter(|m| m.1.is_some()).count()
    }

    /// An environment's hysteresis sweep — the MuJoCo ones from the Python script, the others
    /// from `rsca experiment hysteresis` — with its source directory and command, or why it is
    /// not there.
    fn sweep(&self, env: &str) -> Result<(&Summary, String, String), &'static str> {
        if let Some((_, m)) = self.mujoco.iter().find(|m| m.0 == env) {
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
                .ok_or(
                    "not run: needs the Python client: \
                     `examples/python/experiments_mujoco.py` writes `<results>/mujoco/<env>/`",
                );
        }
        self.protocol(Protocol::Hysteresis)
            .and_then(|h| Some((h.variant(env)?, h)))
            .map(|(s, h)| (s, src("hysteresis", env), h.summary.command.clone()))
            .ok_or("not run: `rsca experiment hysteresis`")
    }
}

/// Where a claim's numbers come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// Variants and findings of one protocol of `rsca experiment`; the variants are the row's
    /// sources.
    Protocol(Protocol, Vec<String>),
    /// An environment's hysteresis sweep: `hysteresis/<env>`, or `mujoco/<dir>` for the MuJoCo
    /// environments of [`MUJOCO_DIRS`].
    Sweep(&'static str),
}

impl Source {
    fn protocol(p: Protocol, variants: &[&str]) -> Source {
        Source::Protocol(p, variants.iter().map(|v| v.to_string()).collect())
    }
}

/// What a claim's extractor reads: one results root, with the claim's [`Source`] found in it.
pub struct Reading<'a> {
    /// the whole root, for what the source does not hold (the environment count, the timing)
    pub results: &'a Results,
    loaded: Option<&'a Loaded>,
    sweep: Option<&'a Summary>,
}

impl<'a> Reading<'a> {
    /// A variant of the source protocol.
    pub fn variant(&self, name: &str) -> Option<&'a Summary> {
        self.loaded?.variant(name)
    }

    /// A finding of the source protocol.
    pub fn finding(&self, name: &str) -> Option<&'a Finding> {
        self.loaded?.finding(name)
    }

    /// The source sweep.
    pub fn sweep(&self) -> Option<&'a Summary> {
        self.sweep
    }
}

/// What a claim measured in one results root: the cells of its row that depend on the results.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// ours
    pub ours: String,
    /// the test and p-value (where the paper claims significance)
    pub test: String,
    /// the checks behind the verdict
    pub checks: Vec<Check>,
    /// extra facts that explain the outcome (not checks)
    pub notes: Vec<String>,
}

impl Measured {
    fn new(ours: String, checks: Vec<Check>) -> Measured {
        Measured {
            ours,
            test: "—".into(),
            checks,
            notes: vec![],
        }
    }

    fn test(mut self, test: String) -> Measured {
        self.test = test;
        self
    }

    fn notes(mut self, notes: impl IntoIterator<Item = String>) -> Measured {
        self.notes.extend(notes);
        self
    }
}

type Extract = Box<dyn Fn(&Reading<'_>) -> Option<Measured>>;

/// One of the paper's claims as data: the row's fixed cells, where its numbers come from, and
/// the extractor that reads them and applies the checks (the rules of this module).
pub struct Claim {
    /// unique, stable name of the claim
    pub id: String,
    /// the claim
    pub claim: String,
    /// the paper's figure
    pub paper: String,
    /// where the numbers come from
    pub source: Source,
    /// why the row is not run when the source is there but the extractor finds nothing in it;
    /// `None`: the source's protocol has not run
    pub missing: Option<&'static str>,
    extract: Extract,
}

impl Claim {
    fn new(
        id: impl Into<String>,
        claim: impl Into<String>,
        paper: impl Into<String>,
        source: Source,
        extract: impl Fn(&Reading<'_>) -> Option<Measured> + 'static,
    ) -> Claim {
        Claim {
            id: id.into(),
            claim: claim.into(),
            paper: paper.into(),
            source,
            missing: None,
            extract: Box::new(extract),
        }
    }

    fn missing(mut self, why: &'static str) -> Claim {
        self.missing = Some(why);
        self
    }

    /// The claim's row from `results`: not run when its source or a value it reads is absent.
    pub fn evaluate(&self, results: &Results) -> ClaimRow {
        let row = ClaimRow::new(&self.claim, &self.paper);
        let (reading, command, sources) = match &self.source {
            Source::Protocol(p, variants) => {
                let Some(l) = results.protocol(*p) else {
                    return row.not_run(&not_run(*p));
                };
                let reading = Reading {
                    results,
                    loaded: Some(l),
                    sweep: None,
                };
                let sources = variants.iter().map(|v| src(p.name(), v)).collect();
                (reading, l.summary.command.clone(), sources)
            }
            Source::Sweep(env) => match results.sweep(env) {
                Ok((s, source, command)) => {
                    let reading = Reading {
                        results,
                        loaded: None,
                        sweep: Some(s),
                    };
                    (reading, command, vec![source])
                }
                Err(why) => return row.not_run(why),
            },
        };
        match (self.extract)(&reading) {
            Some(m) => ClaimRow {
                ours: m.ours,
                test: m.test,
                checks: m.checks,
                notes: m.notes,
                command,
                sources,
                ..row
            }
            .done(),
            None => match (self.missing, &self.source) {
                (Some(why), _) => row.not_run(why),
                (None, Source::Protocol(p, _)) => row.not_run(&not_run(*p)),
                (None, Source::Sweep(_)) => row.not_run(&not_run(Protocol::Hysteresis)),
            },
        }
    }
}

fn not_run(p: Protocol) -> String {
    format!("not run: `rsca experiment {}`", p.name())
}

fn pass_if(ok: bool) -> Outcome {
    if ok { Outcome::Pass } else { Outcome::Fail }
}

/// The ours cell of a compute-savings claim.
fn savings_cell(savings: &Stat, gap: &Stat) -> String {
    format!("{} (return gap {:+.1}%)", pct(savings), 100.0 * gap.mean)
}

const BUFFER_VARIANTS: [&str; 4] = [
    "buffer200-beta0",
    "buffer200-beta0.9",
    "buffer5000-beta0",
    "buffer5000-beta0.9",
];

/// The paper's headline claims (SPEC §7), in the report's order.
pub fn claim_table() -> Vec<Claim> {
    let mut t = Vec::new();
    // Table 1, per environment: the hysteresis area with its significance, the OOD variance
    // increase, the compute savings at matched return.
    for &(env, area, _, _) in &PAPER_TABLE1 {
        t.push(Claim::new(
            format!("table1-area-{env}"),
            format!("Hysteresis area, {env} (Table 1)"),
            format!("{} ± {}, Wilcoxon p < 0.01", area.0, area.1),
            Source::Sweep(env),
            move |r| {
                let s = r.sweep()?;
                let m = r.results.hysteresis_envs();
                let w = s.hysteresis_wilcoxon.as_ref();
                let p = w.map(|w| rsca_core::metrics::bonferroni(w.p_value, m));
                let test = match w {
                    Some(w) => format!(
                        "Wilcoxon signed-rank, load vs unload activation at {} matched levels (seed means): p = {}, ×{m} Bonferroni = {}",
                        w.n,
                        pval(w.p_value),
                        pval(p.unwrap_or(f64::NAN))
                    ),
                    None => "Wilcoxon impossible: load and unload activations are equal at every level".into(),
                };
                let band = Band::Paper {
                    value: area.0,
                    pm: area.1,
                };
                let negligible = (s.hysteresis_area.mean < 0.05).then(|| {
                    format!(
                        "the area {} is below the paper's own random-gating null baseline (0.05): \
                         whatever its p-value, the loop is negligible",
                        num(s.hysteresis_area.mean)
                    )
                });
                let checks = vec![
                    significant("load vs unload", p, m),
                    band.check("area", &s.hysteresis_area),
                ];
                Some(
                    Measured::new(pm(&s.hysteresis_area), checks)
                        .test(test)
                        .notes(floor_note(s))
                        .notes(negligible),
                )
            },
        ));
    }
    for &(env, _, ood, _) in &PAPER_TABLE1 {
        t.push(Claim::new(
            format!("table1-ood-{env}"),
            format!("OOD variance increase, {env} (Table 1)"),
            format!("+{:.0}% ± {:.0}%", 100.0 * ood.0, 100.0 * ood.1),
            Source::Sweep(env),
            move |r| {
                let s = r.sweep()?;
                let inc = &s.ood_variance_increase;
                let band = Band::Paper {
                    value: ood.0,
                    pm: ood.1,
                };
                let ours = format!(
                    "{} (U {} at the nominal level → {} at the top, loading)",
                    pct(inc),
                    num(s.u_nominal.mean),
                    num(s.u_max_level.mean)
                );
                let checks = vec![
                    direction("increase", inc, 0.0, true),
                    band.check("increase", inc),
                ];
                Some(Measured::new(ours, checks))
            },
        ));
    }
    for &(env, _, _, sav) in &PAPER_TABLE1 {
        let claim = Claim::new(
            format!("table1-savings-{env}"),
            format!("Compute savings vs Full Ensemble at matched return, {env} (Table 1)"),
            format!("{:.0}% ± {:.0}%", 100.0 * sav.0, 100.0 * sav.1),
            Source::Sweep(env),
            move |r| {
                let s = r.sweep()?;
                let (savings, full) = (s.compute_savings.as_ref()?, s.full_ensemble.as_ref()?);
                let gap = crate::experiment::return_gap(&s.mean_return, &full.mean_return);
                let band = Band::Paper {
                    value: sav.0,
                    pm: sav.1,
                };
                let no_oracle = (gap.mean > 0.2).then(|| {
                    format!(
                        "RSCA's return is {:.0}% above the Full Ensemble's ({} vs {}): here the \
                         L-layer alone does better than CEM on the ensemble, so the Full Ensemble \
                         is no Oracle and \"matched return\" is not the paper's situation",
                        100.0 * gap.mean,
                        num(s.mean_return.mean),
                        num(full.mean_return.mean)
                    )
                });
                let checks = vec![
                    direction("savings", savings, 0.0, true),
                    matched_return(&gap),
                    band.check("savings", savings),
                ];
                Some(Measured::new(savings_cell(savings, &gap), checks).notes(no_oracle))
            },
        );
        t.push(claim.missing("the sweep ran without the Full Ensemble"));
    }

    t.push(Claim::new(
        "savings-oracle-level",
        "Compute savings at Oracle-level return, MountainCar (§6.6, Fig. 6)",
        "≈ 40% (H-layer active ≈ 60%), return matches the Full Ensemble",
        Source::protocol(Protocol::Baselines, &["rsca", "full_ensemble"]),
        |r| {
            let sav = &r.finding("compute_savings")?.value;
            let gap = &r.finding("return_gap_rsca")?.value;
            let checks = vec![
                direction("savings", sav, 0.0, true),
                matched_return(gap),
                Band::approx(0.40).check("savings", sav),
            ];
            let floor = r.variant("rsca").and_then(floor_note);
            Some(Measured::new(savings_cell(sav, gap), checks).notes(floor))
        },
    ));
    t.push(Claim::new(
        "single-policy-fails",
        "Single Policy fails above 1.5×, RSCA tracks the Full Ensemble, MountainCar (Fig. 6)",
        "Single Policy collapses for δ > 1.5; RSCA matches the Oracle throughout",
        Source::protocol(
            Protocol::Baselines,
            &["single_policy", "rsca", "full_ensemble"],
        ),
        |r| {
            let single = &r.finding("return_gap_single_hard")?.value;
            let rsca = &r.finding("return_gap_rsca_hard")?.value;
            let ours = format!(
                "return gap to the Full Ensemble over δ > 1.5: Single Policy {:+.1}% ± {:.1}%, RSCA {:+.1}% ± {:.1}%",
                100.0 * single.mean,
                100.0 * single.sem,
                100.0 * rsca.mean,
                100.0 * rsca.sem
            );
            let checks = vec![
                direction("Single Policy's return gap", single, -0.10, false),
                matched_return(rsca),
            ];
            Some(Measured::new(ours, checks))
        },
    ));

    // §5.6: chatter at σ = 0.3; §5.5: boundary hesitation at g = 15.
    t.push(Claim::new(
        "chatter-reduction",
        "Chatter reduction by β = 0.9 at σ = 0.3 (§5.6, Fig. 5)",
        "25.1 (β = 0) vs 1.0 (β = 0.9) switches/episode: 96% reduction",
        Source::protocol(Protocol::Noise, &["beta0-sigma0.3", "beta0.9-sigma0.3"]),
        |r| {
            let b0 = r.variant("beta0-sigma0.3")?;
            let b9 = r.variant("beta0.9-sigma0.3")?;
            let red = r.finding("chatter_reduction_sigma0.3")?;
            let ours = format!(
                "{} (β = 0) vs {} (β = 0.9): reduction {}",
                pm(&b0.chatter_per_episode),
                pm(&b9.chatter_per_episode),
                pct(&red.value)
            );
            // Unlike the other descriptive rows, a missing test reads "—" here.
            let test = red
                .test
                .as_ref()
                .map_or("—".into(), |t| descriptive_test(Some(t), ""));
            let checks = vec![
                direction("reduction", &red.value, 0.0, true),
                Band::approx(0.96).check("reduction", &red.value),
            ];
            Some(Measured::new(ours, checks).test(test).notes(floor_note(b0)))
        },
    ));
    t.push(Claim::new(
        "boundary-hesitation",
        "Boundary hesitation: failures at g = 15 while loading (§5.5, Fig. 4)",
        "20% (β = 0.9) vs 0% (β = 0)",
        Source::protocol(Protocol::Boundary, &["beta0.9", "beta0"]),
        |r| {
            let f9 = &r.finding("failure_top_load_beta0.9")?.value;
            let f0 = &r.finding("failure_top_load_beta0")?.value;
            let d = r.finding("failure_top_load_difference")?;
            let ours = format!(
                "{} (β = 0.9) vs {} (β = 0): difference {}",
                pct(f9),
                pct(f0),
                pct(&d.value)
            );
            let checks = vec![
                direction("β = 0.9 − β = 0 failure difference", &d.value, 0.0, true),
                Band::approx(0.20).check("difference", &d.value),
            ];
            Some(Measured::new(ours, checks).test(descriptive_test(d.test.as_ref(), "")))
        },
    ));

    // App. D: the frozen control; Table 1's null baseline.
    t.push(Claim::new(
        "frozen-collapses",
        "Frozen control collapses the loop (App. D, Fig. 10)",
        "area ≈ 0.0004 (frozen) vs ≈ 0.65 (active)",
        Source::protocol(Protocol::Frozen, &["frozen", "rsca"]),
        |r| {
            let fr = r.variant("frozen")?;
            let act = r.variant("rsca")?;
            let d = r.finding("area_difference")?;
            let ours = format!(
                "{} (frozen) vs {} (active)",
                pm(&fr.hysteresis_area),
                pm(&act.hysteresis_area)
            );
            let band = Band::Tolerance {
                value: 0.0004,
                rel: 0.1,
                abs: 0.01,
            };
            let checks = vec![
                direction("active − frozen area", &d.value, 0.0, true),
                band.check("frozen area", &fr.hysteresis_area),
            ];
            Some(
                Measured::new(ours, checks)
                    .test(descriptive_test(d.test.as_ref(), ""))
                    .notes(floor_note(act)),
            )
        },
    ));
    t.push(Claim::new(
        "random-null-baseline",
        "Random gating null baseline (Table 1)",
        "area ≈ 0.05 ± 0.02; RSCA's areas 10–15× larger",
        Source::protocol(Protocol::Baselines, &["random", "rsca"]),
        |r| {
            let random = &r.variant("random")?.hysteresis_area;
            let rsca = &r.variant("rsca")?.hysteresis_area;
            let d = r.finding("area_rsca_minus_random")?;
            let ours = format!(
                "{} (random) vs {} (RSCA, MountainCar): ratio {}",
                pm(random),
                pm(rsca),
                num(rsca.mean / random.mean)
            );
            let band = Band::Paper {
                value: 0.05,
                pm: 0.02,
            };
            let checks = vec![
                direction("RSCA − random area", &d.value, 0.0, true),
                band.check("random area", random),
            ];
            Some(Measured::new(ours, checks).test(descriptive_test(d.test.as_ref(), "")))
        },
    ));

    // App. L: the survival margin.
    t.push(Claim::new(
        "survival-margin",
        "Survival margin M_s = ⌈ln τ / ln β⌉ (App. L)",
        "7 steps at β = 0.9, τ = 0.5",
        Source::protocol(Protocol::Hysteresis, &["CartPole-v1"]),
        |r| {
            let s = r.variant("CartPole-v1")?;
            let a = s.survival_margin_analytic;
            let analytic = a.map_or("n/a".into(), |m| m.to_string());
            let ours = format!(
                "analytic {analytic}, measured {} (seed {} trace)",
                s.survival_margin_measured.map_or("n/a".into(), num),
                s.seeds.first().copied().unwrap_or(0)
            );
            let eq38 = Check::new(
                pass_if(a == Some(7)),
                format!("Eq. 38 gives {analytic} at β = {}, τ = {}", s.beta, s.tau),
            );
            let measured = match s.survival_margin_measured {
                Some(m) => {
                    let ok = (m - 7.0).abs() <= 1.0;
                    Check::new(
                        pass_if(ok),
                        format!(
                            "the measured margin {} is {} 7 ± 1 [project tolerance]",
                            num(m),
                            if ok { "within" } else { "outside" }
                        ),
                    )
                }
                None => Check::new(
                    Outcome::Undefined,
                    "no App. L event in the trace (α_raw never fell from ≥ 0.5 while α ≥ τ)".into(),
                ),
            };
            Some(Measured::new(ours, vec![eq38, measured]))
        },
    ));

    // App. F: τ sensitivity, against Table 6 per τ.
    let tau_names: Vec<String> = TAUS.iter().map(|x| format!("tau{x}")).collect();
    t.push(Claim::new(
        "tau-sensitivity",
        "τ sensitivity: the loop persists for τ ∈ {0.1 … 0.9} (App. F, Table 6)",
        "areas 0.72, 0.68, 0.65, 0.61, 0.55; Slow Mode 85, 72, 58, 42, 28%",
        Source::Protocol(Protocol::Tau, tau_names.clone()),
        move |r| {
            let sweeps: Vec<&Summary> = tau_names
                .iter()
                .map(|n| r.variant(n))
                .collect::<Option<_>>()?;
            let m = TAUS.len();
            let (mut cells, mut ps, mut shares) = (Vec::new(), Vec::new(), Vec::new());
            let (mut all_sig, mut all_in) = (true, true);
            for ((x, paper), s) in TAUS.iter().zip(PAPER_TAU_TABLE).zip(sweeps) {
                let p = s
                    .hysteresis_wilcoxon
                    .as_ref()
                    .map(|w| rsca_core::metrics::bonferroni(w.p_value, m));
                ps.push(format!("τ={x}: {}", p.map_or("n/a".into(), pval)));
                all_sig &= significant("", p, m).outcome == Outcome::Pass;
                let band = Band::Paper {
                    value: paper.1,
                    pm: paper.2,
                };
                all_in &= band.check("", &s.hysteresis_area).outcome == Outcome::Pass;
                cells.push(format!(
                    "τ={x}: {} ({:.1}% Slow)",
                    pm(&s.hysteresis_area),
                    100.0 * s.activation_rate.mean
                ));
                shares.push(s.activation_rate.mean);
            }
            let test = format!(
                "Wilcoxon load vs unload per τ, ×{m} Bonferroni: {}",
                ps.join(", ")
            );
            let falls = shares.windows(2).all(|w| w[1] < w[0]);
            let checks = vec![
                Check::new(
                    pass_if(all_sig),
                    format!(
                        "significant hysteresis at {} τ",
                        if all_sig { "every" } else { "not every" }
                    ),
                ),
                Check::new(
                    pass_if(all_in),
                    format!(
                        "the area is {} the paper's band at every τ",
                        if all_in { "within" } else { "not within" }
                    ),
                ),
                Check::new(
                    pass_if(falls),
                    format!(
                        "the Slow Mode share {} as τ rises",
                        if falls { "falls" } else { "does not fall" }
                    ),
                ),
            ];
            let floor = r.variant("tau0.5").and_then(floor_note);
            Some(
                Measured::new(cells.join("; "), checks)
                    .test(test)
                    .notes(floor),
            )
        },
    ));

    // §6.3, Table 3: buffer lag dominates; App. E: the buffer's mean difficulty lags.
    t.push(Claim::new(
        "buffer-dominates",
        "Buffer lag, not β, dominates the hysteresis (§6.3, Table 3)",
        "areas 0.061 / 0.049 (buffer 200, β 0 / 0.9), 0.008 / ≈0 (5000); buffer effect −0.05, β effect −0.01: 82% of the effect",
        Source::protocol(Protocol::Buffer, &BUFFER_VARIANTS),
        |r| {
            let be = &r.finding("buffer_effect")?.value;
            let ce = &r.finding("beta_effect")?.value;
            let share = r.finding("buffer_share")?;
            let cells: Vec<String> = BUFFER_VARIANTS
                .iter()
                .filter_map(|n| Some(format!("{n}: {}", pm(&r.variant(n)?.hysteresis_area))))
                .collect();
            let ours = format!(
                "{}; buffer effect {}, β effect {}, buffer share {}",
                cells.join(", "),
                pm(be),
                pm(ce),
                pct(&share.value)
            );
            let checks = vec![
                direction("buffer share", &share.value, 0.5, true),
                Band::approx(0.82).check("buffer share", &share.value),
            ];
            let floor = r.variant("buffer200-beta0.9").and_then(floor_note);
            Some(
                Measured::new(ours, checks)
                    .test(descriptive_test(
                        share.test.as_ref(),
                        "|buffer effect| vs |β effect| ",
                    ))
                    .notes(floor),
            )
        },
    ));
    t.push(Claim::new(
        "buffer-lag",
        "Buffer mean gravity lags while unloading (§6.3, App. E)",
        "≈ 11.5 at g = 9.8 (+15%)",
        Source::protocol(Protocol::Hysteresis, &["CartPole-v1"]),
        |r| {
            let s = r.variant("CartPole-v1")?;
            let lag = &s.buffer_lag_at_end;
            let ours = format!(
                "{} at g = {} ({}; buffer {})",
                pm(&s.buffer_mean_difficulty_at_end),
                s.levels.first().copied().unwrap_or(f64::NAN),
                pct(lag),
                s.buffer_size
            );
            let checks = vec![
                direction("lag", lag, 0.0, true),
                Band::approx(0.15).check("lag", lag),
            ];
            Some(Measured::new(ours, checks))
        },
    ));

    // §6.5: entropy gating.
    t.push(Claim::new(
        "entropy-lock-in",
        "Entropy gating locks into Slow Mode (§6.5)",
        "99.5% Slow Mode, no return to Fast Mode when difficulty falls",
        Source::protocol(Protocol::Baselines, &["entropy"]),
        |r| {
            let e = r.variant("entropy")?;
            let end = &r.finding("entropy_activation_end_of_unloading")?.value;
            let ours = format!(
                "{} Slow Mode overall, {} at the end of unloading ({})",
                pct(&e.activation_rate),
                pct(end),
                e.env
            );
            let checks = vec![
                direction("Slow Mode share at the end of unloading", end, 0.9, true),
                Band::approx(0.995).check("Slow Mode share", &e.activation_rate),
            ];
            let note = format!(
                "the paper saw it with binary actions (CartPole, H ≤ ln 2); here {} with 3 actions (H ≤ ln 3 = 1.099) and an L-layer distilled with an entropy penalty [project]",
                e.env
            );
            Some(Measured::new(ours, checks).notes([note]))
        },
    ));

    // SPEC §7: per-step latency, CEM 12 ms against RSCA 8.7 ms.
    t.push(Claim::new(
        "latency",
        "Per-step latency: CEM vs RSCA (SPEC §7)",
        "CEM 12 ms, RSCA 8.7 ms per step (one i7-9700K core)",
        Source::protocol(Protocol::Hysteresis, &["CartPole-v1"]),
        |r| {
            let t = r.results.timing.as_ref()?;
            let f = |k: &str| t[k].as_f64().unwrap_or(f64::NAN);
            let (full, step, cem) = (
                f("full_ensemble_step_mean_us"),
                f("step_mean_us"),
                f("full_ensemble_plan_median_us"),
            );
            let ours = format!(
                "mean step: Full Ensemble {:.2} ms, RSCA {:.2} ms (CEM plan median {:.2} ms; this machine, seeds in parallel)",
                full / 1e3,
                step / 1e3,
                cem / 1e3
            );
            let ok = step < full;
            let outcome = if ok {
                Outcome::Pass
            } else if step.is_finite() && full.is_finite() {
                Outcome::Fail
            } else {
                Outcome::Undefined
            };
            let check = Check::new(
                outcome,
                format!(
                    "an RSCA step is {} than a Full-Ensemble step on average",
                    if ok { "cheaper" } else { "not cheaper" }
                ),
            );
            let note =
                "absolute times depend on the hardware: not compared with the paper's".to_string();
            Some(Measured::new(ours, vec![check]).notes([note]))
        },
    ));
    t
}

/// Every claim row from the results under `results`.
pub fn claims(results: &Path) -> Result<Vec<ClaimRow>, LabError> {
    let r = Results::load(results)?;
    Ok(claim_table().iter().map(|c| c.evaluate(&r)).collect())
}

/// One configuration of the report: a label and the results root `rsca experiment all --out`
/// wrote for it (the paper's configuration, the project default, …).
#[derive(Debug, Clone, PartialEq)]
pub struct Configuration {
    /// its name in the report's headers and, with more than one configuration, the directory
    /// of its copied assets
    pub label: String,
    /// the results root (`<results>/<protocol>/summary.json`, …)
    pub results: PathBuf,
}

/// Where to read and write.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// the configurations, one column each in this order; with one, the report has a single
    /// column and does not show its label
    pub configurations: Vec<Configuration>,
    /// the report file
    pub out: PathBuf,
    /// `docs/deviations.md`, listed at the end
    pub deviations: PathBuf,
    /// Where to copy every file the report links (the embedded figures, the configs), in the
    /// results' layout, linking there instead: a report that can be committed without the
    /// results directory (`docs/report` beside `docs/REPORT.md`). With more than one
    /// configuration each one's files go to `<assets>/<label>/`. `None` links into the results.
    pub assets: Option<PathBuf>,
}

impl ReportOptions {
    /// The report of one results root, as `rsca experiment report --results` writes it.
    pub fn single(results: PathBuf, out: PathBuf, deviations: PathBuf) -> ReportOptions {
        ReportOptions {
            configurations: vec![Configuration {
                label: "results".into(),
                results,
            }],
            out,
            deviations,
            assets: None,
        }
    }
}

/// One configuration's claim rows.
#[derive(Debug, Clone)]
pub struct ReportColumn {
    /// the configuration's label
    pub label: String,
    /// its rows, in the order of [`claim_table`]
    pub rows: Vec<ClaimRow>,
}

/// What [`write()`] produced.
#[derive(Debug, Clone)]
pub struct ReportOutput {
    /// the claim rows of each configuration, in the order given
    pub columns: Vec<ReportColumn>,
    /// the report file
    pub path: PathBuf,
}

/// A section of the report that is not a paper claim: its title, and what renders its markdown
/// from the configurations' roots (`None` when its results are in none of them, which leaves
/// the section out).
pub type Section = (
    &'static str,
    fn(&mut SectionContext) -> Result<Option<String>, LabError>,
);

/// What a [`Section`] renders from: the configurations, and links into their roots that
/// `--assets` copies like the claims' own.
pub struct SectionContext<'a, 'b> {
    cols: &'a mut [Column<'b>],
}

impl SectionContext<'_, '_> {
    /// The configurations, in the order given.
    pub fn configurations(&self) -> Vec<&Configuration> {
        self.cols.iter().map(|c| c.conf).collect()
    }

    /// The link from the report to `path` (relative to configuration `i`'s results root),
    /// remembered for `--assets`.
    pub fn link(&mut self, i: usize, path: &str) -> String {
        self.cols
            .get_mut(i)
            .map_or_else(|| path.to_string(), |c| c.link(path))
    }
}

/// The sections [`write()`] adds after "Beyond the paper", in order.
pub const SECTIONS: &[Section] = &crate::sections::SECTIONS;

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

/// One configuration while the report is written: its results, rows, and the files it links.
struct Column<'a> {
    conf: &'a Configuration,
    results: Results,
    rows: Vec<ClaimRow>,
    /// what its headings and lines start with: nothing with one configuration
    tag: String,
    /// where its linked files are copied (`--assets`)
    assets: Option<PathBuf>,
    /// from the report's directory to where its links point
    rel: PathBuf,
    /// its linked files, relative to its results root
    used: Vec<String>,
}

impl Column<'_> {
    /// The link to `path` (relative to the results) from the report, remembered so that
    /// [`ReportOptions::assets`] gets a copy.
    fn link(&mut self, path: &str) -> String {
        self.used.push(path.to_string());
        self.rel.join(path).to_string_lossy().replace('\\', "/")
    }

    /// The "where it comes from" of row `i`: its command and linked configs.
    fn provenance(&mut self, i: usize) -> String {
        let r = &self.rows[i];
        let (command, sources) = (r.command.clone(), r.sources.clone());
        let srcs: Vec<String> = sources
            .iter()
            .map(|s| format!("[`{s}`]({})", self.link(&format!("{s}/config.toml"))))
            .collect();
        let srcs = if srcs.is_empty() {
            "—".into()
        } else {
            srcs.join(", ")
        };
        format!("{}`{command}` — config: {srcs}", self.tag)
    }

    /// The verdicts counted: "n reproduced, n differ, n not reproduced, n not run".
    fn counts(&self) -> String {
        let count = |v: Verdict| self.rows.iter().filter(|r| r.verdict == v).count();
        format!(
            "{} reproduced, {} differ, {} not reproduced, {} not run",
            count(Verdict::Reproduced),
            count(Verdict::Differs),
            count(Verdict::NotReproduced),
            count(Verdict::NotRun)
        )
    }

    /// `hysteresis: 10 seeds, …` for every protocol and MuJoCo sweep that ran.
    fn seeds(&self) -> Vec<String> {
        let mut seeds: Vec<String> = Protocol::ALL
            .iter()
            .filter_map(|&p| Some((p, self.results.protocol(p)?)))
            .map(|(p, l)| format!("{}: {} seeds", p.name(), l.summary.seeds.len()))
            .collect();
        for ((_, s), (_, d)) in self.results.mujoco.iter().zip(MUJOCO_DIRS) {
            if let Some(s) = s {
                seeds.push(format!("mujoco/{d}: {} seeds", s.seeds.len()));
            }
        }
        seeds
    }

    /// The "Figures" subsections: each protocol's comparison plots and chosen variant figures,
    /// then the MuJoCo sweeps'.
    fn figures(&mut self, md: &mut String) {
        let root = self.conf.results.clone();
        for p in Protocol::ALL {
            let Some(l) = self.results.protocol(p) else {
                continue;
            };
            let _ = writeln!(
                md,
                "### {}{} — `{}`\n\n{}\n",
                self.tag,
                p.name(),
                l.summary.command,
                l.summary.description
            );
            let dir = root.join(p.name());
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
                let _ = writeln!(md, "![{png}]({})\n", self.link(&png));
            }
        }
        let mujoco: Vec<&str> = MUJOCO_DIRS
            .iter()
            .map(|d| d.1)
            .filter(|d| root.join("mujoco").join(d).is_dir())
            .collect();
        if mujoco.is_empty() {
            return;
        }
        let _ = writeln!(
            md,
            "### {}mujoco — `python examples/python/experiments_mujoco.py`\n\n\
             Table 1's MuJoCo rows through the Python client: torso mass ×1 → ×3 → ×1 (step \
             0.2), beside the Full Ensemble\n",
            self.tag
        );
        for d in mujoco {
            for f in ["hysteresis_loop.png", "uncertainty.png", "returns.png"] {
                let png = format!("mujoco/{d}/{f}");
                if root.join(&png).is_file() {
                    let _ = writeln!(md, "![{png}]({})\n", self.link(&png));
                }
            }
        }
    }

    /// The "Beyond the paper" subsections: the protocols that test [project] additions.
    fn beyond(&self, md: &mut String) {
        for p in [Protocol::Nonstationary, Protocol::Adaptive] {
            let Some(l) = self.results.protocol(p) else {
                let _ = writeln!(md, "- {}`{}`: not run.\n", self.tag, p.name());
                continue;
            };
            let _ = writeln!(
                md,
                "### {}{} — `{}`\n\n{}\n",
                self.tag,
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
    }

    /// Copies every linked file that exists into the assets directory, in the results' layout.
    fn copy_assets(&mut self) -> Result<(), LabError> {
        let Some(assets) = &self.assets else {
            return Ok(());
        };
        self.used.sort();
        self.used.dedup();
        for f in &self.used {
            let (from, to) = (self.conf.results.join(f), assets.join(f));
            if !from.is_file() {
                continue; // a row without results links a config that does not exist
            }
            if let Some(d) = to.parent() {
                fs::create_dir_all(d).map_err(|e| LabError::io(d, e))?;
            }
            fs::copy(&from, &to).map_err(|e| LabError::io(&to, e))?;
        }
        Ok(())
    }
}

fn invalid(why: String) -> LabError {
    LabError::Config(crate::ConfigError::Invalid(why))
}

/// Refuses what would make an ambiguous report: no configuration, or, with several, labels
/// that repeat or cannot name their assets' directory.
fn check_configurations(confs: &[Configuration]) -> Result<(), LabError> {
    if confs.is_empty() {
        return Err(invalid(
            "the report needs at least one configuration".into(),
        ));
    }
    if confs.len() == 1 {
        return Ok(());
    }
    for (i, c) in confs.iter().enumerate() {
        let safe = c
            .label
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || "-_.".contains(ch));
        if c.label.is_empty() || c.label.starts_with('.') || !safe {
            return Err(invalid(format!(
                "configuration label {:?}: use letters, digits, '-', '_' or '.' (not first); it names a directory of assets",
                c.label
            )));
        }
        if confs[..i].iter().any(|d| d.label == c.label) {
            return Err(invalid(format!(
                "configuration label {:?} is given twice",
                c.label
            )));
        }
    }
    Ok(())
}

/// The command as typed, for the report's first lines; an absolute path would put this
/// machine's layout in the report.
fn shown(results: &Path) -> PathBuf {
    if results.is_relative() {
        results.to_path_buf()
    } else {
        results
            .file_name()
            .map_or_else(|| PathBuf::from("results"), PathBuf::from)
    }
}

/// Writes the report with [`SECTIONS`] and returns its rows.
pub fn write(opts: &ReportOptions) -> Result<ReportOutput, LabError> {
    write_with_sections(opts, SECTIONS)
}

/// Writes the report with `sections` after "Beyond the paper" and returns its rows.
pub fn write_with_sections(
    opts: &ReportOptions,
    sections: &[Section],
) -> Result<ReportOutput, LabError> {
    let confs = &opts.configurations;
    check_configurations(confs)?;
    let many = confs.len() > 1;
    let table = claim_table();
    let mut loaded = Vec::new();
    for c in confs {
        let results = Results::load(&c.results)?;
        let rows: Vec<ClaimRow> = table.iter().map(|cl| cl.evaluate(&results)).collect();
        loaded.push((c, results, rows));
    }
    let out_dir = opts
        .out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    fs::create_dir_all(&out_dir).map_err(|e| LabError::io(&out_dir, e))?;
    let mut cols = Vec::new();
    for (conf, results, rows) in loaded {
        let assets = opts
            .assets
            .as_ref()
            .map(|a| if many { a.join(&conf.label) } else { a.clone() });
        if assets
            .as_ref()
            .is_some_and(|a| relative(a, &conf.results) == Path::new("."))
        {
            return Err(invalid(
                "the assets directory must not be the results directory".into(),
            ));
        }
        let rel = relative(&out_dir, assets.as_ref().unwrap_or(&conf.results));
        cols.push(Column {
            conf,
            results,
            rows,
            tag: if many {
                format!("{}: ", conf.label)
            } else {
                String::new()
            },
            assets,
            rel,
            used: Vec::new(),
        });
    }
    let n_claims = table.len();

    let mut md = String::new();
    let _ = writeln!(md, "# RSCA: the paper's claims beside our measurements\n");
    let command = if many {
        let c: Vec<String> = confs
            .iter()
            .map(|c| format!("--column {}={}", c.label, shown(&c.results).display()))
            .collect();
        c.join(" ")
    } else {
        format!("--results {}", shown(&confs[0].results).display())
    };
    let _ = writeln!(
        md,
        "Generated by `rsca experiment report {command}` from the result directories of \
         `rsca experiment`; every verdict follows the rules below, computed from the files, \
         never set by hand. The paper's tables disagree with each other in places (Table 3's \
         areas of ≈ 0.05 against Table 1's 0.65); a claim that does not reproduce is a finding, \
         and nothing here was tuned toward the paper's numbers.\n"
    );
    let quick: Vec<&str> = cols
        .iter()
        .filter(|c| {
            Protocol::ALL
                .iter()
                .filter_map(|&p| c.results.protocol(p))
                .any(|l| l.summary.quick)
        })
        .map(|c| c.conf.label.as_str())
        .collect();
    if !quick.is_empty() {
        let which = if many {
            format!(" in {}", quick.join(", "))
        } else {
            String::new()
        };
        let _ = writeln!(
            md,
            "> **Test-sized results (`--quick`){which}**: 5 levels, 1 short episode per level, \
             small pre-training. These numbers only show that the pipeline works; they are not \
             the paper's protocol.\n"
        );
    }
    for c in &cols {
        let seeds = c.seeds();
        if seeds.is_empty() {
            continue;
        }
        let label = if many {
            format!(" ({})", c.conf.label)
        } else {
            String::new()
        };
        let _ = writeln!(md, "Seeds{label}: {}.\n", seeds.join(", "));
    }
    let counts: Vec<String> = cols
        .iter()
        .map(|c| format!("{}{}", c.tag, c.counts()))
        .collect();
    let _ = writeln!(
        md,
        "**{n_claims} claims{} {}.**\n",
        if many { " —" } else { ":" },
        counts.join("; ")
    );

    let _ = writeln!(md, "## Claims\n");
    if many {
        claims_table_per_configuration(&mut md, &table, &cols);
    } else {
        let _ = writeln!(
            md,
            "| # | claim | paper | ours (mean ± SEM over seeds) | test | verdict | why |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|");
        for (i, r) in cols[0].rows.iter().enumerate() {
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
    for i in 0..n_claims {
        let per: Vec<String> = cols.iter_mut().map(|c| c.provenance(i)).collect();
        let _ = writeln!(md, "{}. {}", i + 1, per.join("; "));
    }
    let _ = writeln!(
        md,
        "\nEach variant directory re-runs alone with `rsca sweep --config <dir>/config.toml`.\n"
    );

    let _ = writeln!(md, "## Figures\n");
    for c in &mut cols {
        c.figures(&mut md);
    }
    let _ = writeln!(md, "## Beyond the paper\n");
    for c in &cols {
        c.beyond(&mut md);
    }
    for (title, render) in sections {
        let mut ctx = SectionContext { cols: &mut cols };
        if let Some(body) = render(&mut ctx)? {
            let _ = writeln!(md, "## {title}\n\n{}\n", body.trim_end());
        }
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
    for c in &mut cols {
        c.copy_assets()?;
    }
    Ok(ReportOutput {
        columns: cols
            .into_iter()
            .map(|c| ReportColumn {
                label: c.conf.label.clone(),
                rows: c.rows,
            })
            .collect(),
        path: opts.out.clone(),
    })
}

/// The claims with more than one configuration: a row per claim with each configuration's
/// ours and verdict, then a row per claim and configuration with the test and the why.
fn claims_table_per_configuration(md: &mut String, table: &[Claim], cols: &[Column<'_>]) {
    let mut head = String::from("| # | claim | paper |");
    for c in cols {
        let l = md_cell(&c.conf.label);
        let _ = write!(head, " ours ({l}) | verdict ({l}) |");
    }
    let _ = writeln!(md, "{head}");
    let _ = writeln!(md, "|---|---|---|{}", "---|---|".repeat(cols.len()));
    for (i, claim) in table.iter().enumerate() {
        let mut line = format!(
            "| {} | {} | {} |",
            i + 1,
            md_cell(&claim.claim),
            md_cell(&claim.paper)
        );
        for c in cols {
            let r = &c.rows[i];
            let _ = write!(line, " {} | **{}** |", md_cell(&r.ours), r.verdict.text());
        }
        let _ = writeln!(md, "{line}");
    }
    let _ = writeln!(md, "\n### Why, per configuration\n");
    let _ = writeln!(md, "| # | configuration | test | why |");
    let _ = writeln!(md, "|---|---|---|---|");
    for i in 0..table.len() {
        for c in cols {
            let r = &c.rows[i];
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} |",
                i + 1,
                md_cell(&c.conf.label),
                md_cell(&r.test),
                md_cell(&r.why())
            );
        }
    }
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
    fn claim_table_ids_and_sources_exist() {
        let table = claim_table();
        assert_eq!(table.len(), 27);
        let mut ids: Vec<&str> = table.iter().map(|c| c.id.as_str()).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), table.len(), "claim ids are unique");
        let opts = crate::experiment::ExperimentOptions::new(None, false);
        let hysteresis: Vec<String> = Protocol::Hysteresis
            .variants(&opts)
            .into_iter()
            .map(|v| v.name)
            .collect();
        for c in &table {
            match &c.source {
                Source::Protocol(p, variants) => {
                    assert!(!variants.is_empty(), "{}", c.id);
                    let defined: Vec<String> =
                        p.variants(&opts).into_iter().map(|v| v.name).collect();
                    for v in variants {
                        assert!(
                            defined.contains(v),
                            "{}: {} has no variant {v}",
                            c.id,
                            p.name()
                        );
                    }
                }
                Source::Sweep(env) => assert!(
                    hysteresis.iter().any(|h| h == env) || MUJOCO_DIRS.iter().any(|d| d.0 == *env),
                    "{}: no sweep of {env}",
                    c.id
                ),
            }
        }
    }

    #[test]
    fn an_empty_root_leaves_every_claim_not_run_with_its_reason() {
        let root = std::env::temp_dir().join(format!("rsca-empty-{}", std::process::id()));
        fs::create_dir_all(&root).unwrap();
        let rows = claims(&root).unwrap();
        let _ = fs::remove_dir_all(&root);
        assert_eq!(rows.len(), 27);
        for (r, c) in rows.iter().zip(claim_table()) {
            assert_eq!(r.verdict, Verdict::NotRun, "{}", c.id);
            assert_eq!(
                (r.claim.as_str(), r.paper.as_str()),
                (c.claim.as_str(), c.paper.as_str())
            );
            assert_eq!((r.command.as_str(), r.sources.len()), ("—", 0), "{}", c.id);
            let why = match &c.source {
                Source::Sweep(env) if MUJOCO_DIRS.iter().any(|d| d.0 == *env) => {
                    "not run: needs the Python client"
                }
                Source::Sweep(_) => "not run: `rsca experiment hysteresis`",
                Source::Protocol(p, _) => &not_run(*p),
            };
            assert!(r.why().starts_with(why), "{}: {}", c.id, r.why());
        }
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
