//! `checkup watch` end to end: a run written by another thread in irregular chunks (cut inside
//! lines, with pauses, into a file that does not exist yet when the watch starts) gives the
//! final score of `checkup score` on the complete file, for a stateless and a stateful model;
//! the JSON lines are valid and carry the documented fields; bad input mid-stream names its line
//! and still reports what was scored before it.

mod common;

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use serde_json::Value;

fn score_of(model: &Path, run: &Path) -> f64 {
    let o = checkup(&["score", "--model", model.to_str().unwrap(), run.to_str().unwrap(), "--json"]);
    let j: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)));
    j[0]["s_sample"].as_f64().unwrap()
}

/// Every stdout line is a JSON object; returns them.
fn json_lines(out: &str) -> Vec<Value> {
    out.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"))).collect()
}

/// Writes `text` to `path` in pieces of 1..97 bytes (cut anywhere, inside lines too) with pauses
/// of 0..15 ms, after first waiting `delay` (so the file does not exist when the watch starts).
fn write_in_chunks(path: &Path, text: &str, delay: Duration) {
    std::thread::sleep(delay);
    let mut f = std::fs::File::create(path).unwrap();
    let bytes = text.as_bytes();
    let (mut at, mut k) = (0usize, 7u64);
    while at < bytes.len() {
        k = k.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let n = 1 + (k >> 33) as usize % 97;
        let end = (at + n).min(bytes.len());
        f.write_all(&bytes[at..end]).unwrap();
        f.flush().unwrap();
        at = end;
        std::thread::sleep(Duration::from_millis((k >> 40) % 16));
    }
}

fn check_followed_file_equals_score(sets: &[&str]) {
    let mode = sets.join(" ");
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    let extra: Vec<&str> = sets.iter().flat_map(|s| ["--set", *s]).collect();
    train(&data, &model, &extra);
    let text = run_csv(55, true, 160);
    let complete = d.path().join("complete.csv");
    std::fs::write(&complete, &text).unwrap();
    let want = score_of(&model, &complete);

    let live = d.path().join("live.csv");
    let child = Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(["watch", "--model", model.to_str().unwrap(), live.to_str().unwrap(), "--json"])
        .args(["--idle", "1.5", "--every", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let writer = {
        let (live, text) = (live.clone(), text.clone());
        std::thread::spawn(move || write_in_chunks(&live, &text, Duration::from_millis(300)))
    };
    let o = child.wait_with_output().unwrap();
    writer.join().unwrap();
    let lines = json_lines(&stdout(&o));
    let last = lines.last().unwrap_or_else(|| panic!("no output: {}", stderr(&o)));
    assert_eq!(last["event"], "final", "{}", stderr(&o));
    assert_eq!(last["ended"], "idle");
    assert_eq!(last["complete"], true);
    assert_eq!(last["step"], 160);
    let got = last["score"].as_f64().unwrap();
    assert!((got - want).abs() <= 1e-6 * want.abs(), "{mode}: watch {got} vs score {want}");
    // The bytes followed are the file: the watch hashed exactly what `score` reads.
    let sha = checkup::bundle::sha256_hex(text.as_bytes());
    assert_eq!(last["sha256"], Value::String(sha));
    // Progress lines every 2 s of run time (t = 0 .. 15.9 s: at 2, 4, .., 14), steps increasing.
    let progress: Vec<&Value> = lines.iter().filter(|l| l["event"] == "progress").collect();
    // One line per read that crosses a multiple of 2 s: 7 when no read spans two of them.
    assert!((4..=7).contains(&progress.len()), "{}", stdout(&o));
    let mut prev = 0;
    for p in &progress {
        for key in ["step", "time", "scored_steps", "score", "threshold", "over_threshold", "top_channels"] {
            assert!(p.get(key).is_some(), "progress line without {key}: {p}");
        }
        let step = p["step"].as_u64().unwrap();
        assert!(step > prev);
        prev = step;
        assert!(p["time"].as_f64().unwrap() >= 2.0);
    }
    // The last progress score is the same statistic over fewer steps, never the final one here.
    assert!(progress.iter().all(|p| p["top_channels"].as_array().is_some_and(|a| !a.is_empty())));
}

#[test]
fn followed_file_in_chunks_gives_the_score_stateless() {
    check_followed_file_equals_score(&["model.mode=stateless"]);
}

#[test]
fn followed_file_in_chunks_gives_the_score_stateful() {
    check_followed_file_equals_score(&["model.mode=stateful"]);
}

/// With the paper's KNN expected error, queried step by step as the latents arrive.
#[test]
fn followed_file_in_chunks_gives_the_score_with_the_knn() {
    check_followed_file_equals_score(&["model.mode=stateful", "score.expected_error=knn"]);
}

/// Pipes `input` into `watch -` at once and returns the output.
fn watch_stdin(model: &Path, input: &str, extra: &[&str]) -> std::process::Output {
    watch_stdin_paced(model, input, extra, usize::MAX)
}

/// Starts `watch -` reading its run from a pipe, with stdout and stderr captured.
fn spawn_watch_stdin(model: &Path, extra: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(["watch", "--model", model.to_str().unwrap(), "-"])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Pipes `input` into `watch -`, `lines` lines at a time with 20 ms pauses.
fn watch_stdin_paced(model: &Path, input: &str, extra: &[&str], lines: usize) -> std::process::Output {
    let mut child = spawn_watch_stdin(model, extra);
    let mut stdin = child.stdin.take().unwrap();
    let all: Vec<&str> = input.split_inclusive('\n').collect();
    for piece in all.chunks(lines.min(all.len()).max(1)) {
        // The watch may stop reading (--steps): a closed pipe ends the writing.
        if stdin.write_all(piece.concat().as_bytes()).is_err() {
            break;
        }
        if lines != usize::MAX {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    drop(stdin);
    child.wait_with_output().unwrap()
}

#[test]
fn stdin_bad_input_names_the_line_and_reports_the_score_so_far() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let text = run_csv(9, false, 160);
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();

    // The whole run through stdin equals `score`; ends at EOF.
    let complete = d.path().join("r.csv");
    std::fs::write(&complete, &text).unwrap();
    let o = watch_stdin(&model, &text, &["--json"]);
    let last = json_lines(&stdout(&o)).pop().unwrap();
    assert_eq!(last["ended"], "eof");
    let want = score_of(&model, &complete);
    assert!((last["score"].as_f64().unwrap() - want).abs() <= 1e-6 * want);
    assert_eq!(o.status.code(), Some(if last["anomalous"] == Value::Bool(true) { 1 } else { 0 }));

    // Time going backwards at line 101 (data row 100).
    let mut back = lines.clone();
    back[100] = back[100].replacen("9.9,", "9.0,", 1);
    assert!(back[100].starts_with("9.0,"), "{}", back[100]);
    let o = watch_stdin(&model, &(back.join("\n") + "\n"), &["--json"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let last = json_lines(&stdout(&o)).pop().unwrap();
    assert_eq!(last["ended"], "error");
    assert_eq!(last["complete"], false);
    let msg = last["error"].as_str().unwrap();
    assert!(msg.contains("line 101") && msg.contains("does not increase"), "{msg}");
    assert_eq!(last["step"], 99, "the rows before the bad line");
    assert!(last["score"].as_f64().is_some(), "the score so far is reported: {last}");
    assert!(stderr(&o).contains("line 101"));

    // A malformed cell, human output.
    lines[50] = lines[50].replacen(',', ",oops", 1);
    let o = watch_stdin(&model, &(lines.join("\n") + "\n"), &[]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(err.contains("<stdin>, line 51, column `a`"), "{err}");
    let out = stdout(&o);
    assert!(out.contains("scored before the error") && out.contains("so far (incomplete run)"), "{out}");
    assert!(out.contains("49 steps"), "{out}");
}

#[test]
fn early_warning_steps_limit_and_history() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    // Channels b and c lifted far off from the start: anomalous from the first window on.
    let text = run_csv(102, true, 160).replace(",0.", ",3.");
    let db = d.path().join("fleet.db");
    let db_s = db.to_str().unwrap();
    let o = watch_stdin_paced(&model, &text, &["--json", "--steps", "120", "--history", db_s, "--robot", "r7"], 5);
    assert_eq!(o.status.code(), Some(1), "anomalous: {}", stderr(&o));
    let lines = json_lines(&stdout(&o));
    let warn = lines.iter().position(|l| l["event"] == "warning").expect("an early warning");
    assert!(warn < lines.len() - 1 && lines[warn]["over_threshold"] == true);
    assert!(lines[warn]["step"].as_u64().unwrap() < 120, "warned before the run's end");
    let last = lines.last().unwrap();
    assert_eq!((last["ended"].as_str(), last["step"].as_u64()), (Some("steps"), Some(120)));
    assert!(last["history"].as_str().unwrap().contains("recorded as run 1 of robot r7"), "{last}");

    // Watching the same bytes again is the same run: the history row is updated, not added.
    let o = watch_stdin(&model, &text, &["--json", "--steps", "120", "--history", db_s, "--robot", "r7"]);
    let last = json_lines(&stdout(&o)).pop().unwrap();
    assert!(last["history"].as_str().unwrap().contains("already recorded as run 1"), "{last}");
    let h = checkup::history::History::open(&db).unwrap();
    let runs = h.runs(None, None).unwrap();
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0].run.recorded_by, "watch");
    assert_eq!(runs[0].run.channels.len(), 3);
    assert_eq!(runs[0].run.anomalous, Some(true));
}

/// Ctrl-C (SIGINT) while the run is still arriving: the watch stops at the next poll, prints
/// the verdict of what it has scored so far as an incomplete run (`ended: interrupted`), and
/// exits with its usual status rather than dying of the signal.
#[test]
fn interrupt_reports_the_score_so_far_and_exits_cleanly() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let text = run_csv(9, false, 160);
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let mut child = spawn_watch_stdin(&model, &["--json", "--every", "0.05"]);
    let mut stdin = child.stdin.take().unwrap();
    // The header and 100 data rows; the pipe stays open, as a logger's would.
    stdin.write_all(lines[..101].concat().as_bytes()).unwrap();
    stdin.flush().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let pid = i32::try_from(child.id()).unwrap();
    // SAFETY: kill(2) on the pid of a child this test spawned and has not reaped yet.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGINT) }, 0);
    let waiter = std::thread::spawn(move || child.wait_with_output().unwrap());
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !waiter.is_finished() {
        assert!(std::time::Instant::now() < deadline, "watch did not stop after SIGINT");
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = waiter.join().unwrap();
    drop(stdin);
    let last = json_lines(&stdout(&o)).pop().unwrap_or_else(|| panic!("no output: {}", stderr(&o)));
    assert_eq!(last["event"], "final", "{last}");
    assert_eq!(last["ended"], "interrupted", "{last}");
    assert_eq!(last["complete"], false);
    assert_eq!(last["step"], 100, "every row that arrived was read: {last}");
    assert!(last["score"].as_f64().is_some_and(f64::is_finite), "{last}");
    let code = o.status.code();
    assert!(code == Some(0) || code == Some(1), "exit {code:?}: {}", stderr(&o));
    assert!(stderr(&o).contains("interrupt"), "{}", stderr(&o));
}
