//! `rsca experiment NAME|all|report`: the paper's protocols (SPEC §6) on the built-in
//! environments, and the report that sets them beside the paper's claims (SPEC §7).

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use rsca_lab::experiment::{self, ExperimentOptions, ExperimentOutput, Protocol};
use rsca_lab::report::{self, ReportOptions};
use rsca_lab::sweep::Shared;

use crate::{Bar, pm};

#[derive(Args)]
pub struct ExperimentArgs {
    /// A protocol (hysteresis, noise, boundary, frozen, buffer, tau, baselines, nonstationary,
    /// adaptive), `all` of them, or `report` (docs/REPORT.md from the results).
    name: String,
    /// Seeds per variant (default 10; 2 with --quick).
    #[arg(long)]
    seeds: Option<usize>,
    /// Test-sized runs: 5 levels, 1 short episode per level, small pre-training.
    #[arg(long)]
    quick: bool,
    /// Results directory of the protocols (default `results`); for `report`, the report file
    /// (default `docs/REPORT.md`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// `report` only: the results directory to read (default `results`).
    #[arg(long)]
    results: Option<PathBuf>,
    /// `report` only: copy the figures and configs the report links into this directory and
    /// link there (e.g. `docs/report`), so the report can be committed without the results.
    #[arg(long)]
    pub assets: Option<PathBuf>,
    /// `report` only: the deviations list to include (default `docs/deviations.md`).
    #[arg(long)]
    deviations: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

pub fn run(a: &ExperimentArgs) -> Result<()> {
    if a.name == "report" {
        if a.seeds.is_some() || a.quick {
            bail!("`report` reads results; --seeds and --quick belong to the protocols");
        }
        let opts = ReportOptions {
            results: a
                .results
                .clone()
                .unwrap_or_else(|| PathBuf::from("results")),
            out: a
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from("docs/REPORT.md")),
            deviations: a
                .deviations
                .clone()
                .unwrap_or_else(|| PathBuf::from("docs/deviations.md")),
            assets: a.assets.clone(),
        };
        if !opts.results.is_dir() {
            bail!("{} is not a results directory", opts.results.display());
        }
        let o = report::write(&opts)?;
        println!("{:<4} {:<16} claim", "#", "verdict");
        for (i, r) in o.rows.iter().enumerate() {
            println!("{:<4} {:<16} {}", i + 1, r.verdict.text(), r.claim);
        }
        println!("\nwritten: {}", o.path.display());
        return Ok(());
    }
    if a.results.is_some() || a.deviations.is_some() || a.assets.is_some() {
        bail!("--results, --deviations and --assets belong to `rsca experiment report`");
    }
    let protocols: Vec<Protocol> = if a.name == "all" {
        Protocol::ALL.to_vec()
    } else {
        match Protocol::from_name(&a.name) {
            Some(p) => vec![p],
            None => bail!(
                "unknown experiment {:?}: expected one of {}, all, report",
                a.name,
                Protocol::ALL.map(|p| p.name()).join(", ")
            ),
        }
    };
    if a.seeds == Some(0) {
        bail!("--seeds must be >= 1");
    }
    crate::configure_threads(a.threads)?;
    let opts = ExperimentOptions {
        seeds: a.seeds,
        quick: a.quick,
    };
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results"));
    let shared = Shared::default();
    let t0 = Instant::now();
    let mut timings = Vec::new();
    let mut cpu = Vec::new();
    for p in protocols {
        eprintln!("== {} ({})", p.name(), opts.command(p.name()));
        let bar = Bar(Mutex::new(None));
        let c0 = process_cpu_seconds();
        let o = experiment::run(p, &opts, &out, &shared, &bar)?;
        cpu.push(c0.zip(process_cpu_seconds()).map(|(a, b)| b - a));
        if let Ok(g) = bar.0.lock()
            && let Some(pb) = g.as_ref()
        {
            pb.finish_and_clear();
        }
        print_table(&o, &out);
        timings.push(o.timing);
    }
    let total = t0.elapsed().as_secs_f64();
    if timings.len() > 1 {
        println!(
            "\n{:<14} {:>10} {:>10} {:>10} {:>8} {:>8}",
            "protocol", "wall s", "cpu s", "runs s", "played", "reused"
        );
        for (t, c) in timings.iter().zip(&cpu) {
            println!(
                "{:<14} {:>10.1} {:>10} {:>10.1} {:>8} {:>8}",
                t.experiment,
                t.wall_time_s,
                c.map_or("-".into(), |c| format!("{c:.1}")),
                t.played_core_s,
                t.runs_played,
                t.runs_reused
            );
        }
        let cpu_total: Option<f64> = cpu.iter().copied().sum();
        println!(
            "{:<14} {:>10.1} {:>10}",
            "total",
            total,
            cpu_total.map_or("-".into(), |c| format!("{c:.1}"))
        );
        let all = serde_json::json!({
            "wall_time_s": total,
            "cpu_s": cpu_total,
            "protocols": timings
                .iter()
                .zip(&cpu)
                .map(|(t, c)| serde_json::json!({ "timing": t, "cpu_s": c }))
                .collect::<Vec<_>>(),
        });
        let p = out.join("timing.json");
        std::fs::write(&p, serde_json::to_string_pretty(&all)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    println!(
        "\nreport: rsca experiment report --results {}",
        out.display()
    );
    Ok(())
}

fn print_table(o: &ExperimentOutput, out: &std::path::Path) {
    let s = &o.summary;
    println!("\n{} — {}", s.experiment, s.command);
    println!(
        "  {:<24} {:<18} {:<16} {:<16} {:<18} {:<14} {:<12}",
        "variant", "area", "Slow share", "chatter/ep", "return", "failure", "savings"
    );
    for v in &s.variants {
        println!(
            "  {:<24} {:<18} {:<16} {:<16} {:<18} {:<14} {:<12}",
            v.name,
            pm(&v.hysteresis_area, 3),
            pm(&v.activation_rate, 3),
            pm(&v.chatter_per_episode, 2),
            pm(&v.mean_return, 1),
            pm(&v.failure_rate, 2),
            v.compute_savings.as_ref().map_or("-".into(), |c| pm(c, 3))
        );
    }
    for f in &s.findings {
        println!(
            "  {}: {}{}",
            f.name,
            pm(&f.value, 3),
            f.test.as_ref().map_or(String::new(), |t| format!(
                " (paired Wilcoxon p = {:.2e})",
                t.p_value
            ))
        );
    }
    println!(
        "  wall {:.1} s (pre-training {:.1} s, {} runs played, {} reused); written: {}",
        o.timing.wall_time_s,
        o.timing.pretrain_s,
        o.timing.runs_played,
        o.timing.runs_reused,
        out.join(&s.experiment).display()
    );
}

/// CPU time of this process so far (user + system, every thread), from `/proc/self/stat`
/// (Linux; clock ticks of 1/100 s, the kernel's USER_HZ). `None` elsewhere. Unlike wall time it
/// does not grow when other processes share the cores, so it is what extrapolations use.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 / 100.0)
}
