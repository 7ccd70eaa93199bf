//! Batch scoring reports every failure and still scores the rest; a closed pipe ends `checkup`
//! quietly; an error's cause is printed once.

mod common;

use std::io::Read;
use std::process::{Command, Stdio};

use common::{checkup, checkup_s, stderr, stdout, train, write_dataset};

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

/// Runs checkup, killing it if it has not finished after `secs` (a hang is a failure, not a
/// stuck test run).
fn checkup_within(args: &[&str], secs: u64) -> std::process::Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            child.kill().unwrap();
            let o = child.wait_with_output().unwrap();
            panic!("checkup {args:?} hung for {secs} s: {}", stderr(&o));
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn mkfifo(p: &std::path::Path) {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
}

fn is_fifo(p: &std::path::Path) -> bool {
    std::os::unix::fs::FileTypeExt::is_fifo(&std::fs::symlink_metadata(p).unwrap().file_type())
}

/// `train --data DATA --out OUT` with the tiny model and `extra` arguments.
fn train_args(data: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> Vec<String> {
    let mut args = common::strings(&["train", "--data", data.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"]);
    args.extend(common::tiny_sets());
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

fn as_strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Bundle bytes with the header JSON edited by `edit` and the checksum recomputed, so the file
/// passes the integrity check (what a hostile file would do).
fn crafted_bundle(bytes: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    use sha2::Digest;
    let len = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[20..20 + len]).unwrap();
    edit(&mut header);
    let new = serde_json::to_vec(&header).unwrap();
    let mut out = bytes[..12].to_vec();
    out.extend_from_slice(&(new.len() as u64).to_le_bytes());
    out.extend_from_slice(&new);
    out.extend_from_slice(&bytes[20 + len..bytes.len() - 32]);
    let sum = sha2::Sha256::digest(&out);
    out.extend_from_slice(&sum);
    out
}

#[test]
fn hostile_bundles_and_model_paths_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let model = tmp.path().join("m.checkup");
    train(&data, &model, &[]);
    let bytes = std::fs::read(&model).unwrap();
    let run = data.join("runs/test_0.csv");
    let score =
        |m: &std::path::Path| checkup_within(&["score", "--model", m.to_str().unwrap(), run.to_str().unwrap()], 60);
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit, &str); 4] = [
        ("features=1e9", |h| h["model"]["features"] = 1_000_000_000u64.into(), "features must be in 1..=4096"),
        ("features=2^62", |h| h["model"]["features"] = (1u64 << 62).into(), "features must be in 1..=4096"),
        ("window=0", |h| h["config"]["model"]["window"] = 0.into(), "model.window must be"),
        (
            "short scaler",
            |h| {
                h["scaler"]["scale"].as_array_mut().unwrap().pop();
            },
            "scaler.scale has 2 values for 3 channels",
        ),
    ];
    for (name, edit, want) in cases {
        let p = tmp.path().join(format!("{}.checkup", name.replace(['=', '^', ' '], "_")));
        std::fs::write(&p, crafted_bundle(&bytes, edit)).unwrap();
        let o = score(&p);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(p.to_str().unwrap()) && err.contains(want), "{name}: {err}");
    }
    for (m, kind) in [(std::path::PathBuf::from("/dev/zero"), "character device"), (tmp.path().join("fifo"), "FIFO")] {
        if kind == "FIFO" {
            mkfifo(&m);
        }
        let o = score(&m);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(&format!("not a regular file (a {kind})")), "{}", stderr(&o));
    }
}

#[test]
fn absurd_resource_settings_are_errors_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let out = tmp.path().join("m.checkup");
    for (sets, want) in [
        (&["--set", "train.threads=1125899906842624"][..], "train.threads must be in 0..=1024"),
        (
            &["--set", "model.mode=stateful", "--set", "train.batch=4611686018427387904"][..],
            "train.batch must be in 1..=65536",
        ),
    ] {
        let o = checkup_s(&train_args(&data, &out, sets));
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(want), "{}", stderr(&o));
        assert!(!out.exists());
    }
}

#[test]
fn train_fails_before_the_first_epoch_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.checkup");
    // A val run shorter than the window (6): found before training, with every short run listed.
    let data = write_dataset(&tmp.path().join("short"), false);
    std::fs::write(data.join("runs/val_1.csv"), common::run_csv(1, false, 4)).unwrap();
    std::fs::write(data.join("runs/knn_0.csv"), common::run_csv(2, false, 5)).unwrap();
    let started = std::time::Instant::now();
    let o = checkup_s(&train_args(&data, &out, &["--set", "train.max_epochs=10000", "--set", "train.patience=10000"]));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("val_1.csv: the run has 4 time steps, shorter than the window of 6"), "{err}");
    assert!(err.contains("knn_0.csv: the run has 5 time steps"), "{err}");
    assert!(started.elapsed().as_secs() < 30, "it did not train first");
    assert!(!out.exists() && !tmp.path().join("m.checkup.losses.csv").exists());
    // The first training run has one row: the sample rate cannot be told, so no rate check.
    let data = write_dataset(&tmp.path().join("one"), false);
    std::fs::write(data.join("runs/train_0.csv"), "time,a,b,c\n0,1,2,3\n").unwrap();
    let o = checkup_s(&train_args(&data, &out, &["--set", "model.window=1"]));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("train_0.csv: the run has 1 time step(s), too few to tell the sample rate"), "{err}");
    assert!(!out.exists());
}

#[test]
fn run_files_that_are_not_regular_or_have_endless_lines_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let model = tmp.path().join("m.checkup");
    train(&data, &model, &[]);
    let fifo = tmp.path().join("run.csv");
    mkfifo(&fifo);
    // A line past the 1 MiB limit (no newline anywhere): an error naming the line.
    let long = tmp.path().join("long.csv");
    std::fs::write(&long, vec![b'7'; 2 << 20]).unwrap();
    let long_row = tmp.path().join("long_row.csv");
    let mut text = common::run_csv(1, false, 20).into_bytes();
    text.extend(std::iter::repeat_n(b'1', 2 << 20));
    std::fs::write(&long_row, text).unwrap();
    let m = model.to_str().unwrap();
    let o = checkup_within(
        &["score", "--model", m, fifo.to_str().unwrap(), long.to_str().unwrap(), long_row.to_str().unwrap()],
        60,
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("run.csv: cannot read: not a regular file (a FIFO)"), "{err}");
    assert!(err.contains("long.csv, line 1: the line is longer than the limit of 1048576 bytes"), "{err}");
    assert!(err.contains("long_row.csv, line 22: the line is longer than the limit"), "{err}");
    assert!(err.contains("3 of 3 runs could not be scored"), "{err}");
    // A FIFO as the configuration file.
    let cfg_fifo = tmp.path().join("checkup.toml");
    mkfifo(&cfg_fifo);
    let mut args = train_args(&data, &tmp.path().join("m3.checkup"), &[]);
    args.extend(["--config".to_string(), cfg_fifo.display().to_string()]);
    let o = checkup_within(&as_strs(&args), 60);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("checkup.toml: not a regular file (a FIFO)"), "{}", stderr(&o));
    // A FIFO as a dataset's run file: the data set load reports it, it does not hang.
    std::fs::remove_file(data.join("runs/test_5.csv")).unwrap();
    mkfifo(&data.join("runs/test_5.csv"));
    let o = checkup_within(&as_strs(&train_args(&data, &tmp.path().join("m2.checkup"), &[])), 60);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("test_5.csv: cannot read: not a regular file (a FIFO)"), "{}", stderr(&o));
}

#[test]
fn outputs_are_written_only_over_regular_files_under_a_lock() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    // A FIFO or device as --out is refused before training and left as it is.
    let fifo = tmp.path().join("m.fifo");
    mkfifo(&fifo);
    for out in [fifo.as_path(), std::path::Path::new("/dev/null")] {
        let o = checkup_within(&as_strs(&train_args(&data, out, &[])), 60);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("not a regular file"), "{}", stderr(&o));
    }
    assert!(is_fifo(&fifo));
    assert!(std::os::unix::fs::FileTypeExt::is_char_device(&std::fs::metadata("/dev/null").unwrap().file_type()));
    // Another writer of the same name (here: this test process holding the lock) stops `train`
    // at once with a clear error; nothing is written.
    let out = tmp.path().join("same.checkup");
    let lock = checkup::fsutil::OutputLock::acquire(&out).unwrap();
    let o = checkup_s(&train_args(&data, &out, &[]));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("another process is writing") && err.contains("same.checkup"), "{err}");
    assert!(!out.exists() && !tmp.path().join("same.checkup.losses.csv").exists());
    drop(lock);
    // A lock file left by a killed writer (nobody holds it) does not stop the next one.
    std::fs::write(tmp.path().join(".same.checkup.lock"), b"").unwrap();
    // The temp file of a writer killed mid-write goes on the next write of that name.
    let mut child = Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let orphan = tmp.path().join(format!(".same.checkup.{dead}.tmp"));
    std::fs::write(&orphan, b"half a model").unwrap();
    train(&data, &out, &[]);
    assert!(out.exists() && !orphan.exists());
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(!left.iter().any(|n| n.to_string_lossy().ends_with(".lock")), "no lock file stays: {left:?}");
    // A failed write says so (not "cannot read").
    let o = checkup_s(&train_args(&data, &tmp.path().join("no/such/dir/m.checkup"), &[]));
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("cannot write") && !stderr(&o).contains("cannot read"), "{}", stderr(&o));
}

#[test]
fn manifest_paths_stay_inside_the_data_set_and_one_file_is_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.checkup");
    let data = write_dataset(&tmp.path().join("ds"), false);
    let manifest = std::fs::read_to_string(data.join("manifest.csv")).unwrap();
    std::fs::write(tmp.path().join("x.csv"), common::run_csv(9, false, 160)).unwrap();
    let outside = tmp.path().join("x.csv").display().to_string();
    for (line, want) in [
        ("../x.csv,test,normal,none", "run `../x.csv` is not inside the dataset folder"),
        (&format!("{outside},test,normal,none")[..], "is not inside the dataset folder"),
        (
            "./runs/train_0.csv,test,normal,none",
            "run `./runs/train_0.csv` is listed twice (also on line 2, as `runs/train_0.csv`)",
        ),
    ] {
        std::fs::write(data.join("manifest.csv"), format!("{manifest}{line}\n")).unwrap();
        let o = checkup_s(&train_args(&data, &out, &[]));
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{line}: {err}");
        assert!(err.contains("manifest.csv, line 21") && err.contains(want), "{line}: {err}");
    }
}

#[test]
fn an_extreme_finite_value_is_scored_anomalous() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let model = tmp.path().join("m.checkup");
    train(&data, &model, &[]);
    let text = std::fs::read_to_string(data.join("runs/test_0.csv")).unwrap();
    for v in ["3e38", "-3.4e38", "1e25"] {
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        let cells: Vec<&str> = lines[80].split(',').collect();
        lines[80] = format!("{},{v},{},{}", cells[0], cells[2], cells[3]);
        let p = tmp.path().join("extreme.csv");
        std::fs::write(&p, lines.join("\n") + "\n").unwrap();
        let o = checkup(&["score", "--model", model.to_str().unwrap(), "--json", p.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(1), "{v}: {}", stderr(&o));
        let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        assert_eq!(j[0]["anomalous"], true, "{v}");
        assert!(j[0]["s_sample"].as_f64().unwrap().is_finite(), "{v}");
        assert_eq!(j[0]["top_channels"][0]["channel"], "a", "{v}");
    }
}

#[test]
fn a_second_concurrent_train_of_the_same_output_fails_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let data = write_dataset(&tmp.path().join("ds"), false);
    let out = tmp.path().join("same.checkup");
    let long = ["--set", "train.max_epochs=400", "--set", "train.patience=400", "--set", "train.min_delta=0"];
    let mut first = Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(train_args(&data, &out, &long))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The first holds the lock from before training until both its files are written.
    let lock_file = tmp.path().join(".same.checkup.lock");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !lock_file.exists() {
        assert!(std::time::Instant::now() < deadline, "the first train never took the lock");
        assert!(first.try_wait().unwrap().is_none(), "the first train ended before taking the lock");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    // The file is created an instant before it is locked.
    std::thread::sleep(std::time::Duration::from_millis(100));
    let second = checkup_s(&train_args(&data, &out, &[]));
    let first = first.wait_with_output().unwrap();
    assert!(first.status.success(), "{}", stderr(&first));
    assert_eq!(second.status.code(), Some(2), "{}", stderr(&second));
    assert!(stderr(&second).contains("another process is writing"), "{}", stderr(&second));
    // The bundle and its losses are the first run's: 400 epochs' worth of loss rows.
    let losses = std::fs::read_to_string(tmp.path().join("same.checkup.losses.csv")).unwrap();
    assert!(losses.lines().count() > 100, "{losses}");
}
