//! `rsca sessions ls|show|rm --state-dir DIR`: the named-session checkpoints a daemon keeps.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use rsca_core::uncertainty::{Calibration, Scales};
use rsca_daemon::checkpoint::{Checkpoint, Source, Store};

#[derive(Args)]
pub struct SessionsArgs {
    /// The daemon's state directory (`state_dir` in rsca.toml).
    #[arg(long, global = true)]
    state_dir: Option<PathBuf>,
    #[command(subcommand)]
    command: SessionsCommand,
}

#[derive(Subcommand)]
enum SessionsCommand {
    /// One line per checkpoint: name, steps, episodes, fitted, buffer, saved, size, status.
    Ls,
    /// Everything about one checkpoint.
    Show {
        /// Session name.
        name: String,
    },
    /// Delete one checkpoint (its current and previous files).
    Rm {
        /// Session name.
        name: String,
    },
}

fn age(saved_unix_ms: u64) -> String {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64);
    let s = now.saturating_sub(saved_unix_ms) / 1000;
    match s {
        0..60 => format!("{s} s ago"),
        60..3600 => format!("{} min ago", s / 60),
        3600..86400 => format!("{:.1} h ago", s as f64 / 3600.0),
        _ => format!("{:.1} d ago", s as f64 / 86400.0),
    }
}

/// A failed-write mark (`<unix ms> <error>`) as `<age>: <error>`.
fn failure_text(mark: &str) -> String {
    match mark
        .split_once(' ')
        .map(|(ms, err)| (ms.parse::<u64>(), err))
    {
        Some((Ok(ms), err)) => format!("{} ({err})", age(ms)),
        _ => mark.to_string(),
    }
}

fn show(c: &Checkpoint, src: Source, bytes: u64) -> String {
    let st = &c.state;
    let spec = &c.spec;
    let mut s = format!("name            {}\n", c.name);
    s += &format!(
        "file            {} bytes{}\n",
        bytes,
        if src == Source::Previous {
            " (the newest file was refused; this is the previous one)"
        } else {
            ""
        }
    );
    s += &format!("saved           {}\n", age(c.saved_unix_ms));
    s += &format!(
        "spaces          obs {} · {:?} · task {:?}\n",
        st.obs_dim, st.action, st.config.task
    );
    s += &format!(
        "gate            {:?} β={} τ={} k={} · α now {:.4}\n",
        spec.gate.kind,
        spec.gate.beta,
        spec.gate.tau,
        spec.gate.k,
        st.gate.alpha()
    );
    let g = &spec.gate;
    s += &format!(
        "gate input      signal {} · calibration {} · q {}\n",
        g.signal.name(),
        g.calibration.name(),
        g.quantile
    );
    match st.ensemble.reference() {
        Some(r) => {
            let q = g.quantile;
            s += &format!(
                "reference       {} held-out nominal transitions · D median {:.3e}, Q({q}) {:.3e} · S median {:.3}, Q({q}) {:.3} · nominal error {:.3e}\n",
                r.transitions,
                r.disagreement_quantile(0.5),
                r.disagreement_quantile(q),
                r.surprise_quantile(0.5),
                r.surprise_quantile(q),
                r.nominal_error(),
            );
            if g.calibration == Calibration::Nominal {
                let sc = Scales::new(g, Some(r));
                s += &format!(
                    "scales          c_D {:.3e} · c_S {:.3e} (τ / Q({q}) of each signal)\n",
                    sc.disagreement, sc.surprise
                );
            }
        }
        None => s += "reference       none (the ensemble has not been fitted and calibrated yet)\n",
    }
    let c8 = &st.counters;
    s += &format!(
        "counters        {} steps · {} decisions · {} Slow-Mode · {} episodes · {} online updates · {} deadline misses\n",
        c8.steps, c8.decisions, c8.h_calls, c8.episodes, c8.online_updates, c8.deadline_misses
    );
    s += &format!(
        "ensemble        K={} · fitted {}\n",
        st.ensemble.members(),
        st.ensemble.is_fitted()
    );
    s += &format!(
        "replay          {} / {} transitions ({} ever)\n",
        st.replay.len(),
        st.replay.capacity(),
        st.replay.total_pushed()
    );
    s += &format!(
        "episode         {}\n",
        if st.in_episode {
            "in progress (resume continues it)"
        } else {
            "none (resume starts with RESET)"
        }
    );
    s
}

pub fn sessions(a: &SessionsArgs) -> Result<()> {
    let Some(dir) = &a.state_dir else {
        bail!("--state-dir DIR is required (the daemon's state_dir)");
    };
    if !dir.is_dir() {
        bail!("{} is not a directory", dir.display());
    }
    let store = Store::open(dir)?;
    match &a.command {
        SessionsCommand::Ls => {
            let list = store.list()?;
            if !store.writable() {
                println!(
                    "{} is not writable: a daemon cannot save checkpoints here, so these may be older than their sessions",
                    dir.display()
                );
            }
            if list.is_empty() {
                println!("no checkpoints in {}", dir.display());
                return Ok(());
            }
            println!(
                "{:<24} {:>9} {:>8} {:>7} {:>15} {:>14} {:>10}  status",
                "name", "steps", "episodes", "fitted", "buffer", "saved", "bytes"
            );
            for e in list {
                // The newest file on disk predates a write that failed.
                let failed = e
                    .last_failure
                    .as_deref()
                    .map(|f| format!("; last write failed: {}", failure_text(f)))
                    .unwrap_or_default();
                match &e.status {
                    Ok((c, src)) => println!(
                        "{:<24} {:>9} {:>8} {:>7} {:>15} {:>14} {:>10}  {}{failed}",
                        e.name,
                        c.state.counters.steps,
                        c.state.counters.episodes,
                        c.state.ensemble.is_fitted(),
                        format!("{}/{}", c.state.replay.len(), c.state.replay.capacity()),
                        age(c.saved_unix_ms),
                        e.bytes,
                        if *src == Source::Previous {
                            "ok (previous file; newest refused)"
                        } else {
                            "ok"
                        }
                    ),
                    Err(err) => println!(
                        "{:<24} {:>9} {:>8} {:>7} {:>15} {:>14} {:>10}  unusable: {err}{failed}",
                        e.name, "-", "-", "-", "-", "-", e.bytes
                    ),
                }
            }
        }
        SessionsCommand::Show { name } => {
            let (c, src) = store.load(name)?;
            let bytes = std::fs::metadata(store.path(name)).map_or(0, |m| m.len());
            print!("{}", show(&c, src, bytes));
            if let Some(f) = store.last_failure(name) {
                println!("last write      failed {}", failure_text(&f));
            }
        }
        SessionsCommand::Rm { name } => {
            if store.remove(name)? {
                println!("removed {name}");
            } else {
                bail!("no checkpoint named {name:?} in {}", dir.display());
            }
        }
    }
    Ok(())
}
