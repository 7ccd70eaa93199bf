//! Batch scoring reports every failure and still scores the rest; a closed pipe ends `checkup`
//! quietly; an error's cause is printed once.

mod common;

use std::io::Read;
use std::process::{Command, Stdio};

use common::{checkup, stderr, stdout, train, write_dataset};

#[test]
fn score_scores_every_readable_run_and_exits_2_if_any_failed() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let model = tmp.path().join("m.checkup");
    train(&data, &model, &[]);
    let good_a = data.join("runs/test_0.csv");
    let good_c = data.join("runs/test_4.csv");
    let bad = tmp.path().join("bad.csv");
    std::fs::write(&bad, "time,a,b,c\n0,1,2\n").unwrap();
    let o = checkup(&[
        "score",
        "--model",
        model.to_str().unwrap(),
        good_a.to_str().unwrap(),
        bad.to_str().unwrap(),
        good_c.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "a failed run makes the exit 2: {}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("test_0.csv") && out.contains("test_4.csv"), "the run after the bad one is scored: {out}");
    let err = stderr(&o);
    assert!(err.contains("bad.csv"), "the failure names its file: {err}");
    assert!(err.contains("1 of 3 runs could not be scored"), "{err}");
    // Only good runs: the verdict decides (0 or 1), never 2.
    let o = checkup(&["score", "--model", model.to_str().unwrap(), good_a.to_str().unwrap()]);
    assert!(matches!(o.status.code(), Some(0 | 1)), "{}", stderr(&o));
}

#[test]
fn a_closed_pipe_ends_quietly() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let model = tmp.path().join("m.checkup");
    train(&data, &model, &[]);
    let runs: Vec<String> = (0..6).map(|i| data.join(format!("runs/test_{i}.csv")).display().to_string()).collect();
    let mut args = vec!["score".to_string(), "--model".into(), model.display().to_string(), "--json".into()];
    // Enough output that it cannot all sit in the pipe's buffer before the reader closes it.
    for _ in 0..400 {
        args.extend(runs.iter().cloned());
    }
    let mut child = Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 16];
    child.stdout.as_mut().unwrap().read_exact(&mut first).unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "no panic on a broken pipe: {err}");
    assert_ne!(o.status.code(), Some(101), "{err}");
}

#[test]
fn an_error_cause_is_printed_once() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let missing = tmp.path().join("missing.toml");
    let o = checkup(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        tmp.path().join("m.checkup").to_str().unwrap(),
        "--config",
        missing.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
    assert!(err.contains("missing.toml"), "{err}");
}
