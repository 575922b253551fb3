//! Sharing between sweeps changes nothing but the time: a sweep drawn from [`Shared`] writes
//! the same records as one run alone, pre-training is reused across sweeps that agree on it,
//! and the non-stationary schedule runs through the same code.

mod common;

use common::tiny;
use rsca_lab::config::Schedule;
use rsca_lab::protocol::Phase;
use rsca_lab::results::summarise;
use rsca_lab::sweep::{NoProgress, Shared, run_records, run_records_shared};

#[test]
fn shared_sweeps_equal_sweeps_alone() {
    let mut a = tiny();
    a.seeds = 2;
    let mut b = a.clone();
    b.agent.gate.beta = 0.0; // a different run, the same pre-training
    let shared = Shared::default();
    let sa = summarise(&run_records_shared(&a, &NoProgress, &shared).unwrap());
    assert_eq!(shared.counts().pretrain_runs, 2);
    assert_eq!(
        shared.counts().runs_played,
        4,
        "2 seeds × (RSCA + Full Ensemble)"
    );
    let sb = summarise(&run_records_shared(&b, &NoProgress, &shared).unwrap());
    assert_eq!(shared.counts().pretrain_runs, 2, "pre-training reused");
    // β does not change the Full Ensemble's runs' actions, but it changes their α: they are
    // separate runs.
    assert_eq!(shared.counts().runs_played, 8);
    // Again: nothing new is played.
    let sa2 = summarise(&run_records_shared(&a, &NoProgress, &shared).unwrap());
    assert_eq!(shared.counts().runs_played, 8);
    // (Compared as JSON: NaN is not equal to itself, its JSON `null` is.)
    let json = |s: &rsca_lab::results::Summary| serde_json::to_string(s).unwrap();
    assert_eq!(json(&sa), json(&sa2));
    // And alone, without sharing, the same numbers.
    assert_eq!(
        json(&sa),
        json(&summarise(&run_records(&a, &NoProgress).unwrap()))
    );
    assert_eq!(
        json(&sb),
        json(&summarise(&run_records(&b, &NoProgress).unwrap()))
    );
    assert_ne!(json(&sa), json(&sb));
}

#[test]
fn random_schedule_records_every_episode_at_its_grid_level() {
    let mut c = tiny();
    c.compare_full_ensemble = false;
    c.schedule = Schedule::RandomPerEpisode;
    c.levels = None;
    c.level_min = Some(7.0);
    c.level_max = Some(15.0);
    c.level_step = Some(4.0);
    c.random_episodes = Some(12);
    let rec = run_records(&c, &NoProgress).unwrap();
    assert_eq!(rec.levels, vec![7.0, 11.0, 15.0]);
    let run = &rec.main[0];
    assert_eq!(run.levels.len(), 3);
    assert!(run.levels.iter().all(|l| l.phase == Phase::Random));
    let episodes: usize = run.levels.iter().map(|l| l.episodes.len()).sum();
    assert_eq!(episodes, 12);
    let s = summarise(&rec);
    assert_eq!(s.schedule, Schedule::RandomPerEpisode);
    assert!(
        s.hysteresis_area.mean.is_nan(),
        "no loading and unloading to compare"
    );
    assert!(s.hysteresis_wilcoxon.is_none());
    assert!(s.activation_rate_load.mean.is_nan());
    assert!(s.mean_return.mean.is_finite());
    assert_eq!(s.per_level.len(), 3);
    assert_eq!(s.per_level.iter().map(|l| l.episodes).sum::<usize>(), 12);
    // The directory is written like any sweep's, with an activation plot instead of a loop.
    let out = std::env::temp_dir().join(format!("rsca-random-{}", std::process::id()));
    let o = rsca_lab::results::write(&rec, &out).unwrap();
    for f in [
        "config.toml",
        "levels.csv",
        "summary.json",
        "activation.png",
        "returns.png",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    assert!(!out.join("hysteresis_loop.png").exists());
    // summary.json reads back (NaN written as null comes back as NaN).
    let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let back: rsca_lab::results::Summary = serde_json::from_str(&text).unwrap();
    assert!(back.hysteresis_area.mean.is_nan());
    // (serde_json's float parsing is not exactly round-trip: compare to 1e-12.)
    assert_eq!(back.per_level.len(), o.summary.per_level.len());
    for (a, b) in back.per_level.iter().zip(&o.summary.per_level) {
        assert_eq!(
            (a.phase, a.level, a.episodes),
            (b.phase, b.level, b.episodes)
        );
        for (x, y) in [
            (&a.activation, &b.activation),
            (&a.mean_return, &b.mean_return),
            (&a.buffer_mean_difficulty, &b.buffer_mean_difficulty),
        ] {
            assert!(
                (x.mean - y.mean).abs() <= 1e-12 * y.mean.abs().max(1.0)
                    || (x.mean.is_nan() && y.mean.is_nan())
            );
        }
    }
    let csv = std::fs::read_to_string(out.join("levels.csv")).unwrap();
    assert_eq!(csv.lines().filter(|l| l.contains(",random,")).count(), 3);
    let _ = std::fs::remove_dir_all(&out);
}
