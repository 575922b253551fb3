//! One protocol end to end through the library (`frozen`, test-sized), then the report's
//! verdicts on its files, with the files edited to known values so the rules are checked on
//! numbers, not only run.

use std::path::Path;

use rsca_lab::experiment::{self, ExperimentOptions, ExperimentSummary, Protocol};
use rsca_lab::report::{self, ReportOptions, Verdict};
use rsca_lab::results::Stat;
use rsca_lab::sweep::{NoProgress, Shared};

fn frozen_row(results: &Path) -> report::ClaimRow {
    report::claims(results)
        .unwrap()
        .into_iter()
        .find(|r| r.claim.starts_with("Frozen control"))
        .unwrap()
}

/// Sets the frozen variant's per-seed areas and the experiment's active − frozen difference.
fn set_areas(results: &Path, frozen: &[f64], difference: &[f64]) {
    let p = results.join("frozen/frozen/summary.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    v["hysteresis_area"] = serde_json::to_value(Stat::of(frozen.to_vec())).unwrap();
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    let p = results.join("frozen/summary.json");
    let mut s: ExperimentSummary =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    for f in &mut s.findings {
        if f.name == "area_difference" {
            f.value = Stat::of(difference.to_vec());
        }
    }
    std::fs::write(&p, serde_json::to_string(&s).unwrap()).unwrap();
}

#[test]
fn frozen_protocol_files_and_report_verdicts() {
    let out = std::env::temp_dir().join(format!("rsca-exp-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let opts = ExperimentOptions {
        seeds: Some(2),
        quick: true,
    };
    let o = experiment::run(
        Protocol::Frozen,
        &opts,
        &out,
        &Shared::default(),
        &NoProgress,
    )
    .unwrap();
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

    // The paper's situation: the frozen area is negligible, the active agent's is not.
    set_areas(&out, &[0.0004, 0.0005], &[0.6, 0.62]);
    let r = frozen_row(&out);
    assert_eq!(r.verdict, Verdict::Reproduced, "{}", r.why());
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
    let w = report::write(&ReportOptions {
        results: out.clone(),
        out: doc.clone(),
        deviations: Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/deviations.md"),
        assets: None,
    })
    .unwrap();
    assert_eq!(w.rows.len(), 27);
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
        results: out.clone(),
        out: doc2.clone(),
        deviations: Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/deviations.md"),
        assets: Some(committed.join("report")),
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
            results: out.clone(),
            out: doc2,
            deviations: out.join("none.md"),
            assets: Some(out.clone()),
        })
        .is_err(),
        "copying the results onto themselves is refused"
    );
    let _ = std::fs::remove_dir_all(&out);
}
