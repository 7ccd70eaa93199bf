//! `checkup demo`: the quick tour end to end at a tiny model size (every step timed), and
//! `demo --full`'s up-front estimate of the paper's protocol.

mod common;

use common::*;

#[test]
fn the_demo_runs_every_step_and_says_how_long_each_took() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("demo");
    let mut args = strings(&["demo", "--out", out.to_str().unwrap()]);
    args.extend(tiny_sets());
    args.extend(strings(&["--set", "model.ensemble=1", "--set", "train.max_epochs=2"]));
    let o = checkup_s(&args);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let e = stderr(&o);
    for step in [
        "1/4 simulating the small preset",
        "runs in",
        "2/4 training",
        "trained in",
        "3/4 evaluating",
        "scored 44 runs in",
        "4/4 writing reports",
        "written in",
    ] {
        assert!(e.contains(step), "missing {step:?} in:\n{e}");
    }
    let so = stdout(&o);
    assert!(
        so.contains("checkup demo: small simulated fleet") && so.contains("test ") && so.contains("total time"),
        "{so}"
    );
    for f in ["model.checkup", "report/training_report.html", "report/eval_report.html"] {
        assert!(out.join(f).is_file(), "{f}");
    }
}

#[test]
fn demo_full_says_up_front_how_long_the_papers_protocol_takes() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("full");
    let o = checkup(&["demo", "--full", "--estimate-only", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("1/2 simulating the paper preset") && e.contains("471 runs"), "{e}");
    assert!(e.contains("budget: 10 trials x 4 configurations") && e.contains("estimated at most"), "{e}");
    assert!(e.contains("the paper's full model"), "the protocol scores as the paper does: {e}");
    assert!(out.join("data-paper/manifest.csv").is_file());
    assert!(!out.join("experiment/results.md").exists(), "an estimate runs nothing");
    // --estimate-only belongs to --full.
    let o = checkup(&["demo", "--estimate-only", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--full"), "{}", stderr(&o));
}
