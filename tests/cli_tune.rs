//! `checkup tune` survives SIGKILL mid-trial and shares one study between processes; `checkup
//! experiment` runs the paper's protocol rows. Tiny models and a search space narrowed to tiny
//! sizes keep each trial well under a second.

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{stderr, stdout, strings, tiny_sets_except, write_dataset};

/// `(number, state, value)` of every trial, read straight from the SQLite file so the test does
/// not depend on the library's view of the study.
fn trials(study: &Path) -> Vec<(i64, String, Option<f64>)> {
    let conn = rusqlite::Connection::open(study).unwrap();
    conn.busy_timeout(Duration::from_secs(30)).unwrap();
    let mut q = conn.prepare("SELECT number, state, value FROM trials ORDER BY number").unwrap();
    q.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?))).unwrap().map(|r| r.unwrap()).collect()
}

fn tune_args(data: &Path, study: &Path, trials: usize, seed: u64) -> Vec<String> {
    let mut a = strings(&[
        "tune",
        "--data",
        &data.display().to_string(),
        "--study",
        &study.display().to_string(),
        "--trials",
        &trials.to_string(),
        "--window",
        "4,6",
        "--hidden",
        "8,16",
        "--seed",
        &seed.to_string(),
        "-q",
    ]);
    a.extend(tiny_sets_except(&["model.window", "model.hidden"]));
    // Long enough per trial (tens of epochs) that the kill lands inside one.
    for s in ["train.max_epochs=30", "train.patience=30", "train.min_delta=0", "train.threads=1"] {
        a.push("--set".into());
        a.push(s.into());
    }
    a
}

fn spawn(args: &[String]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn finish(child: Child) -> std::process::Output {
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "tune failed: {}\n{}", stdout(&o), stderr(&o));
    o
}

fn study_exists(study: &Path) -> bool {
    study.exists()
        && rusqlite::Connection::open(study)
            .and_then(|c| c.query_row("SELECT count(*) FROM sqlite_master WHERE name = 'trials'", [], |r| r.get(0)))
            .map(|n: i64| n == 1)
            .unwrap_or(false)
}

#[test]
fn sigkill_mid_trial_loses_no_finished_trial_and_the_study_continues() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let study = tmp.path().join("study.sqlite");
    let args = tune_args(&data, &study, 6, 7);

    // Kill the first process once at least one trial is COMPLETE and another one is RUNNING.
    let mut child = spawn(&args);
    let t0 = Instant::now();
    let before = loop {
        assert!(t0.elapsed() < Duration::from_secs(120), "no trial finished in time");
        if let Ok(Some(status)) = child.try_wait() {
            panic!("tune ended before it could be killed: {status}");
        }
        if study_exists(&study) {
            let t = trials(&study);
            let done = t.iter().filter(|x| x.1 == "COMPLETE").count();
            if done >= 1 && t.last().is_some_and(|x| x.1 == "RUNNING") {
                child.kill().unwrap(); // SIGKILL on Unix: no chance to clean up
                child.wait().unwrap();
                break trials(&study);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let completed: Vec<_> = before.iter().filter(|x| x.1 == "COMPLETE").cloned().collect();
    assert!(!completed.is_empty());
    assert!(completed.len() < 6, "the kill came too late to test anything");

    // Resume: same command, same study file.
    let o = finish(spawn(&args));
    let after = trials(&study);
    for c in &completed {
        assert!(after.contains(c), "finished trial {c:?} lost after the kill: {after:?}\n{}", stderr(&o));
    }
    // The trial the kill interrupted is marked FAILED (its owner is dead), not left RUNNING.
    let killed = before.last().unwrap().0;
    let k = after.iter().find(|x| x.0 == killed).unwrap();
    assert_eq!(k.1, "FAILED", "{after:?}");
    assert!(after.iter().all(|x| x.1 != "RUNNING"), "{after:?}");
    assert_eq!(after.iter().filter(|x| x.1 == "COMPLETE").count(), 6, "{after:?}");
    for (_, state, value) in &after {
        if state == "COMPLETE" {
            let v = value.expect("a COMPLETE trial has a value");
            assert!((0.0..=1.0).contains(&v), "val AUROC out of range: {v}");
        }
    }
    // A best configuration was written next to the study.
    let best = std::fs::read_to_string(tmp.path().join("study.sqlite.best.toml")).unwrap();
    assert!(best.contains("window") && best.contains("hidden"), "{best}");
}

#[test]
fn two_concurrent_tune_processes_finish_n_trials_in_total() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let study = tmp.path().join("study.sqlite");
    // Different sampler seeds, one study: both draw from the shared trial budget of 7.
    let a = spawn(&tune_args(&data, &study, 7, 1));
    let b = spawn(&tune_args(&data, &study, 7, 2));
    let (oa, ob) = (finish(a), finish(b));
    let t = trials(&study);
    let complete = t.iter().filter(|x| x.1 == "COMPLETE").count();
    assert_eq!(complete, 7, "{t:?}\nA: {}\nB: {}", stderr(&oa), stderr(&ob));
    assert!(t.iter().all(|x| x.1 == "COMPLETE"), "no failures expected: {t:?}");
    // Trial numbers are unique and dense: no two processes took the same number.
    let numbers: Vec<i64> = t.iter().map(|x| x.0).collect();
    assert_eq!(numbers, (0..7).collect::<Vec<i64>>());
}

fn experiment_rows(pretrain: bool) -> Vec<String> {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), pretrain);
    let out = tmp.path().join("exp");
    let mut args = strings(&[
        "experiment",
        "--data",
        &data.display().to_string(),
        "--out",
        &out.display().to_string(),
        "--trials",
        "2",
        "--window",
        "4,6",
        "--hidden",
        "8",
        "-q",
    ]);
    args.extend(tiny_sets_except(&["model.window", "model.hidden"]));
    let o = common::checkup_s(&args);
    assert!(o.status.success(), "experiment failed: {}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    // One CSV line per (model, split); the table rows are the distinct models.
    let mut rows: Vec<String> = Vec::new();
    for line in csv.lines().skip(1) {
        let name = line.split(',').next().unwrap().to_string();
        if !rows.contains(&name) {
            rows.push(name);
        }
    }
    for name in &rows {
        assert!(md.contains(name.as_str()), "{name} missing from results.md");
        assert!(out.join("models").join(format!("{name}.checkup")).exists(), "model of {name} missing");
    }
    // The figure pages beside the table: the paper's Fig. 3 trio with a pretrain split.
    let compared: &[&str] =
        if pretrain { &["stl_ts_std", "stl_ps_pt", "stl_ps_ft"] } else { &["stl_ts_std", "stl_ps_std"] };
    let figs = out.join("figures");
    for name in compared {
        assert!(figs.join(format!("eval_{name}")).join("eval_report.html").exists(), "no eval page of {name}");
    }
    for pick in ["normal", "clearest-defect", "faintest-defect"] {
        let page = std::fs::read_to_string(figs.join(format!("compare_{pick}")).join("compare.html")).unwrap();
        assert!(compared.iter().all(|m| page.contains(&format!("{m} (s_f = "))), "{pick}: not every model drawn");
    }
    if pretrain {
        // Each ft model fine-tunes its pt model: the pre-training phase is the pt model's own
        // record, epoch times included (a second pre-training would not repeat those).
        for mode in ["stl", "stf"] {
            let load = |name: &str| checkup::bundle::Bundle::load(&out.join("models").join(name)).unwrap();
            let (pt, ft) = (load(&format!("{mode}_ps_pt.checkup")), load(&format!("{mode}_ps_ft.checkup")));
            assert_eq!(ft.header.phases.len(), 2, "{mode}");
            assert_eq!(ft.header.phases[0], pt.header.phases[0], "{mode}: ft pre-trained anew");
        }
    }
    rows
}

#[test]
fn experiment_runs_four_std_rows_without_pretrain_and_eight_with() {
    let without = experiment_rows(false);
    assert_eq!(without.len(), 4, "{without:?}");
    assert!(without.iter().all(|r| r.ends_with("_std")), "{without:?}");
    let with = experiment_rows(true);
    assert_eq!(with.len(), 8, "{with:?}");
    for strat in ["std", "pt", "ft"] {
        assert!(with.iter().any(|r| r.ends_with(&format!("_{strat}"))), "no {strat} row: {with:?}");
    }
}

#[test]
fn a_key_fixed_by_set_is_not_searched_and_the_command_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let study = tmp.path().join("study.sqlite");
    let mut args = strings(&[
        "tune",
        "--data",
        &data.display().to_string(),
        "--study",
        &study.display().to_string(),
        "--trials",
        "2",
        "--window",
        "4,6",
        "-q",
    ]);
    // TINY fixes model.hidden=8 (and model.window, taken out here because --window searches it).
    args.extend(tiny_sets_except(&["model.window"]));
    let o = common::checkup_s(&args);
    assert!(o.status.success(), "tune failed: {}", stderr(&o));
    assert!(stderr(&o).contains("not searched (fixed by --set/--config): hidden"), "{}", stderr(&o));
    let conn = rusqlite::Connection::open(&study).unwrap();
    let names: Vec<String> = conn
        .prepare("SELECT DISTINCT name FROM trial_params ORDER BY name")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert!(!names.contains(&"hidden".to_string()) && names.contains(&"window".to_string()), "{names:?}");
    let best = std::fs::read_to_string(tmp.path().join("study.sqlite.best.toml")).unwrap();
    assert!(best.contains("hidden = 8"), "{best}");
    // Fixing and searching the same key is an error, not a silent choice.
    let mut both = args.clone();
    both.extend(strings(&["--hidden", "8,16"]));
    let o = common::checkup_s(&both);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("model.hidden is fixed by --set/--config and searched by --hidden"), "{}", stderr(&o));
}

/// `--sampler` picks the TPE variant: both share the random start-up trials (the first 10),
/// then propose differently; an unknown variant is a usage error (exit 2).
#[test]
fn sampler_flag_selects_the_tpe_variant() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let params = |study: &Path| -> Vec<(i64, String, String)> {
        let conn = rusqlite::Connection::open(study).unwrap();
        let mut q =
            conn.prepare("SELECT number, name, CAST(value AS TEXT) FROM trial_params ORDER BY number, name").unwrap();
        q.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?))).unwrap().map(|r| r.unwrap()).collect()
    };
    let run = |sampler: &str| {
        let study = d.path().join(format!("{sampler}.db"));
        let mut a = strings(&["tune", "--data", &data.display().to_string(), "--study", &study.display().to_string()]);
        a.extend(strings(&["--trials", "13", "--window", "4,6", "--hidden", "8,16", "--seed", "5", "-q"]));
        a.extend(strings(&["--sampler", sampler, "--heartbeat-timeout", "0"]));
        a.extend(tiny_sets_except(&["model.window", "model.hidden", "train.max_epochs", "train.threads"]));
        for s in ["train.max_epochs=1", "train.threads=1", "model.ensemble=1"] {
            a.push("--set".into());
            a.push(s.into());
        }
        finish(spawn(&a));
        params(&study)
    };
    let multi = run("multivariate");
    let uni = run("univariate");
    let upto = |p: &[(i64, String, String)], n: i64| p.iter().filter(|r| r.0 < n).cloned().collect::<Vec<_>>();
    assert_eq!(upto(&multi, 10), upto(&uni, 10), "start-up trials differ");
    assert_ne!(multi, uni, "both variants proposed the same trials 10-12");
    let o = Command::new(env!("CARGO_BIN_EXE_checkup")).args(["tune", "--sampler", "bogus"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}
