//! One protocol end to end through the library (`frozen`, test-sized), then the report's
//! verdicts on its files, with the files edited to known values so the rules are checked on
//! numbers, not only run; then the report of two such roots side by side.

use std::path::Path;

use rsca_lab::experiment::{self, ExperimentOptions, ExperimentSummary, Protocol};
use rsca_lab::report::{self, Configuration, ReportOptions, Section, Verdict};
use rsca_lab::results::Stat;
use rsca_lab::sweep::{NoProgress, Shared};

fn frozen_row(results: &Path) -> report::ClaimRow {
    report::claims(results)
        .unwrap()
        .into_iter()
        .find(|r| r.claim.starts_with("Frozen control"))
        .unwrap()
}

/// Sets a variant's per-seed hysteresis areas.
fn set_variant_area(results: &Path, variant: &str, area: &[f64]) {
    let p = results.join("frozen").join(variant).join("summary.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    v["hysteresis_area"] = serde_json::to_value(Stat::of(area.to_vec())).unwrap();
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
}

/// Sets the frozen variant's per-seed areas and the experiment's active − frozen difference
/// (without its paired test).
fn set_areas(results: &Path, frozen: &[f64], difference: &[f64]) {
    set_variant_area(results, "frozen", frozen);
    let p = results.join("frozen/summary.json");
    let mut s: ExperimentSummary =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    for f in &mut s.findings {
        if f.name == "area_difference" {
            f.value = Stat::of(difference.to_vec());
            // The run's paired test was of the run's values, not of these.
            f.test = None;
        }
    }
    std::fs::write(&p, serde_json::to_string(&s).unwrap()).unwrap();
}

/// `rsca experiment frozen --seeds 2 --quick` into a fresh `<tmp>/<name>`.
fn run_frozen(name: &str) -> (std::path::PathBuf, experiment::ExperimentOutput) {
    let out = std::env::temp_dir().join(format!("rsca-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let opts = ExperimentOptions::new(Some(2), true);
    let o = experiment::run(
        Protocol::Frozen,
        &opts,
        &out,
        &Shared::default(),
        &NoProgress,
    )
    .unwrap();
    (out, o)
}

fn deviations() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/deviations.md")
}

#[test]
fn frozen_protocol_files_and_report_verdicts() {
    let (out, o) = run_frozen("exp-report");
    assert_eq!(o.summary.variants.len(), 2);
    assert_eq!(o.summary.seeds, vec![0, 1]);
    assert_eq!(o.timing.runs_played, 4);
    assert_eq!(
        o.timing.pretrainings, 2,
        "one per seed, shared by both variants"
    );
    for f in [
        "summary.json",
        "summary.csv",
        "timing.json",
        "activation_active_vs_frozen.png",
        "rsca/config.toml",
        "rsca/levels.csv",
        "rsca/summary.json",
        "rsca/hysteresis_loop.png",
        "frozen/summary.json",
        "frozen/timing.json",
    ] {
        assert!(out.join("frozen").join(f).exists(), "{f}");
    }
    let frozen = o.summary.variant("frozen").unwrap();
    assert_eq!(frozen.gate, "frozen");
    assert_eq!(
        frozen.h_layer_calls.mean, 0.0,
        "the frozen control never plans"
    );
    let d = o.summary.finding("area_difference").unwrap();
    let rsca = o.summary.variant("rsca").unwrap();
    assert!(
        (d.value.mean - (rsca.hysteresis_area.mean - frozen.hysteresis_area.mean)).abs() < 1e-12
    );

    // Every row but the frozen one lacks its protocol.
    let rows = report::claims(&out).unwrap();
    assert_eq!(rows.len(), 27);
    for r in &rows {
        if r.claim.starts_with("Frozen control") {
            assert_ne!(r.verdict, Verdict::NotRun);
            assert_eq!(r.sources, vec!["frozen/frozen", "frozen/rsca"]);
            assert_eq!(r.command, "rsca experiment frozen --seeds 2 --quick");
        } else {
            assert_eq!(r.verdict, Verdict::NotRun, "{}", r.claim);
        }
    }

    // The paper's situation: the frozen area is negligible, the active agent's is not. The
    // row's wording, pinned: the claim table must render what the hand-built rows did.
    set_areas(&out, &[0.0004, 0.0005], &[0.6, 0.62]);
    set_variant_area(&out, "rsca", &[0.6, 0.62]);
    let r = frozen_row(&out);
    assert_eq!(r.verdict, Verdict::Reproduced, "{}", r.why());
    assert_eq!(r.paper, "area ≈ 0.0004 (frozen) vs ≈ 0.65 (active)");
    assert_eq!(r.ours, "4.5e-4 ± 5.0e-5 (frozen) vs 0.610 ± 0.010 (active)");
    let checks: Vec<&str> = r.checks.iter().map(|c| c.text.as_str()).collect();
    assert_eq!(
        checks,
        [
            "active − frozen area 0.610 ± 0.010 is > 0.000 beyond 2 SEM",
            "frozen area 4.5e-4 is within the paper's 4.0e-4 ± 0.010",
        ]
    );
    assert_eq!(r.test, "paired test impossible: no seed differs");
    // Ours at the defaults: both negligible, so the contrast the paper draws is absent.
    set_areas(&out, &[0.0004, 0.0005], &[0.0, 0.0]);
    let r = frozen_row(&out);
    assert_eq!(r.verdict, Verdict::Differs, "{}", r.why());
    assert!(r.why().contains("✓ frozen area"));
    // Neither holds.
    set_areas(&out, &[0.3, 0.31], &[-0.1, -0.12]);
    assert_eq!(frozen_row(&out).verdict, Verdict::NotReproduced);

    // The report file: the row, relative links that resolve, the deviations.
    let doc = out.join("docs").join("REPORT.md");
    let w = report::write(&ReportOptions::single(
        out.clone(),
        doc.clone(),
        deviations(),
    ))
    .unwrap();
    assert_eq!(w.columns.len(), 1);
    assert_eq!(w.columns[0].rows.len(), 27);
    let md = std::fs::read_to_string(&doc).unwrap();
    assert!(md.contains("| Frozen control collapses the loop"));
    assert!(md.contains("**not reproduced**"));
    assert!(md.contains("Where rsca departs") || md.contains("| where | the paper | rsca | why |"));
    assert!(
        !md.contains(out.to_str().unwrap()),
        "no absolute paths in the report"
    );
    let links = report::links(&md);
    assert!(
        links
            .iter()
            .any(|l| l.ends_with("activation_active_vs_frozen.png"))
    );
    for l in &links {
        assert!(doc.parent().unwrap().join(l).exists(), "broken link {l}");
    }

    // With assets: the same report, every link into a copy beside it, none into the results.
    let committed = out.join("repo").join("docs");
    let doc2 = committed.join("REPORT.md");
    report::write(&ReportOptions {
        assets: Some(committed.join("report")),
        ..ReportOptions::single(out.clone(), doc2.clone(), deviations())
    })
    .unwrap();
    let md2 = std::fs::read_to_string(&doc2).unwrap();
    let links2 = report::links(&md2);
    assert_eq!(links2.len(), links.len());
    for l in &links2 {
        assert!(l.starts_with("report/"), "{l} links outside the assets");
        let copy = committed.join(l);
        let orig = out.join(l.trim_start_matches("report/"));
        assert_eq!(
            std::fs::read(&copy).unwrap(),
            std::fs::read(&orig).unwrap(),
            "{l}"
        );
    }
    assert!(
        report::write(&ReportOptions {
            assets: Some(out.clone()),
            ..ReportOptions::single(out.clone(), doc2, out.join("none.md"))
        })
        .is_err(),
        "copying the results onto themselves is refused"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// A stand-in for a section that is not a paper claim: present when any root has a
/// `frozen/summary.json` (the real ones read `<root>/detection/…`, `<root>/stress/…`).
fn section_of_roots(
    ctx: &mut report::SectionContext,
) -> Result<Option<String>, rsca_lab::LabError> {
    let labels: Vec<String> = ctx
        .configurations()
        .iter()
        .filter(|c| c.results.join("frozen/summary.json").is_file())
        .map(|c| c.label.clone())
        .collect();
    Ok((!labels.is_empty()).then(|| format!("from {}", labels.join(" and "))))
}

fn absent_section(_: &mut report::SectionContext) -> Result<Option<String>, rsca_lab::LabError> {
    Ok(None)
}

#[test]
fn two_configurations_side_by_side() {
    // Two roots of the same protocol, edited apart: the paper's situation in one, ours at the
    // defaults (the contrast absent) in the other.
    let (paper, _) = run_frozen("exp-report-paper");
    set_areas(&paper, &[0.0004, 0.0005], &[0.6, 0.62]);
    let default = paper.with_file_name(format!("rsca-exp-report-default-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&default);
    let copied = std::process::Command::new("cp")
        .arg("-r")
        .arg(&paper)
        .arg(&default)
        .status()
        .unwrap();
    assert!(copied.success());
    set_areas(&default, &[0.0004, 0.0005], &[0.0, 0.0]);
    // One figure told apart, so a copy from the wrong root would show.
    let png = "frozen/activation_active_vs_frozen.png";
    std::fs::write(default.join(png), b"the default's figure").unwrap();

    let docs = paper.join("repo").join("docs");
    let doc = docs.join("REPORT.md");
    let conf = |label: &str, results: &Path| Configuration {
        label: label.into(),
        results: results.to_path_buf(),
    };
    let sections: [Section; 2] = [("Extra", section_of_roots), ("Absent", absent_section)];
    let opts = ReportOptions {
        configurations: vec![conf("paper", &paper), conf("default", &default)],
        out: doc.clone(),
        deviations: deviations(),
        assets: Some(docs.join("report")),
    };
    let w = report::write_with_sections(&opts, &sections).unwrap();
    let labels: Vec<&str> = w.columns.iter().map(|c| c.label.as_str()).collect();
    assert_eq!(labels, ["paper", "default"]);
    let frozen = |i: usize| {
        w.columns[i]
            .rows
            .iter()
            .find(|r| r.claim.starts_with("Frozen control"))
            .unwrap()
            .verdict
    };
    assert_eq!(
        (frozen(0), frozen(1)),
        (Verdict::Reproduced, Verdict::Differs)
    );

    let md = std::fs::read_to_string(&doc).unwrap();
    assert!(md.contains(
        "| # | claim | paper | ours (paper) | verdict (paper) | ours (default) | verdict (default) |"
    ));
    let row = md
        .lines()
        .find(|l| l.starts_with("| ") && l.contains("| Frozen control collapses the loop"))
        .unwrap();
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    // | # | claim | paper | ours | verdict | ours | verdict |
    assert_eq!(cells.len(), 9, "{row}");
    assert_eq!(
        (cells[5], cells[7]),
        ("**reproduced**", "**differs**"),
        "{row}"
    );
    assert!(cells[4].contains("(frozen) vs") && cells[6].contains("(frozen) vs"));
    // The verdicts are counted per configuration: only the frozen row ran.
    assert!(md.contains(
        "**27 claims — paper: 1 reproduced, 0 differ, 0 not reproduced, 26 not run; \
         default: 0 reproduced, 1 differ, 0 not reproduced, 26 not run.**"
    ));
    // Each row's why, per configuration.
    assert!(md.contains("| paper |") && md.contains("| default |"));
    assert!(md.contains("### paper: frozen — `") && md.contains("### default: frozen — `"));
    // The extra sections: the present one rendered from both roots, the absent one left out.
    assert!(md.contains("## Extra\n\nfrom paper and default\n"));
    assert!(!md.contains("## Absent"));

    // Every link into its own configuration's copy; both configurations' figure is there.
    let links = report::links(&md);
    for (label, root) in [("paper", &paper), ("default", &default)] {
        let prefix = format!("report/{label}/");
        let mine: Vec<&&str> = links.iter().filter(|l| l.starts_with(&prefix)).collect();
        assert!(mine.iter().any(|l| l.ends_with(png)), "{label}: {mine:?}");
        for l in mine {
            let copy = docs.join(l);
            let orig = root.join(l.trim_start_matches(&prefix));
            assert_eq!(
                std::fs::read(&copy).unwrap(),
                std::fs::read(&orig).unwrap(),
                "{l}"
            );
        }
    }
    assert!(
        links
            .iter()
            .all(|l| l.starts_with("report/paper/") || l.starts_with("report/default/")),
        "{links:?}"
    );

    // Labels name directories: a repeated or a path-like one is refused.
    for labels in [["same", "same"], ["paper", "../up"]] {
        let bad = ReportOptions {
            configurations: vec![conf(labels[0], &paper), conf(labels[1], &default)],
            ..opts.clone()
        };
        assert!(report::write(&bad).is_err(), "{labels:?}");
    }
    let _ = std::fs::remove_dir_all(&paper);
    let _ = std::fs::remove_dir_all(&default);
}
