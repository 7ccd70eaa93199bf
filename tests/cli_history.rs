//! The run history end to end: `score --history` records runs (idempotently), a writer killed
//! with SIGKILL mid-run loses no committed run and leaves a sound database, and `checkup history`
//! shows robots, trends and the HTML page.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use checkup::history::History;
use common::*;

#[test]
fn kill_9_of_a_writer_loses_no_earlier_run_and_leaves_a_sound_file() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let runs_dir = d.path().join("runs");
    std::fs::create_dir_all(&runs_dir).unwrap();
    let n = 400;
    let files: Vec<String> = (0..n)
        .map(|i| {
            let p = runs_dir.join(format!("r{i:03}.csv"));
            std::fs::write(&p, run_csv(1000 + i, false, 160)).unwrap();
            p.display().to_string()
        })
        .collect();
    let db = d.path().join("fleet.db");
    History::open(&db).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(["score", "--model", model.to_str().unwrap(), "--history", db.to_str().unwrap(), "--robot", "r1"])
        .args(&files)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Watch the rows arrive (a reader beside the writer, as WAL allows), then kill mid-run.
    let reader = History::open(&db).unwrap();
    let t0 = Instant::now();
    let seen = loop {
        let k = reader.runs(None, None).unwrap().len();
        if k >= 20 || t0.elapsed() > Duration::from_secs(60) {
            break k;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    drop(reader);
    assert!(seen >= 20, "the writer recorded runs");
    assert_eq!(status.code(), None, "killed by a signal, not finished ({seen} rows seen)");
    let h = History::open(&db).unwrap();
    assert_eq!(h.integrity_check().unwrap(), "ok");
    let runs = h.runs(None, None).unwrap();
    assert!(runs.len() >= seen && runs.len() < n as usize, "{} rows after the kill, {seen} seen before", runs.len());
    for (i, r) in runs.iter().enumerate() {
        assert_eq!(r.id, i as i64 + 1, "no gap: every committed run is there");
        assert_eq!(r.run.channels.len(), 3, "run {} has all its channel rows", r.id);
    }
    // The interrupted batch can simply be scored again: recorded runs are updated, the rest added.
    let o = Command::new(env!("CARGO_BIN_EXE_checkup"))
        .args(["score", "--model", model.to_str().unwrap(), "--history", db.to_str().unwrap(), "--robot", "r1"])
        .args(&files[..runs.len() + 5])
        .output()
        .unwrap();
    assert!(o.status.code().is_some_and(|c| c < 2), "{}", stderr(&o));
    assert_eq!(h.runs(None, None).unwrap().len(), runs.len() + 5);
}

#[test]
fn history_command_lists_robots_trends_and_writes_the_page() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let db = d.path().join("fleet.db");
    let (m, dbs) = (model.to_str().unwrap(), db.to_str().unwrap());
    // Robot "a": twelve weekly runs; the last ones increasingly off. Robot "b": a manifest.
    for i in 0..12u64 {
        let mut text = run_csv(200 + i, false, 160);
        if i >= 6 {
            text = text.replace(",0.", &format!(",{}.", i - 5));
        }
        let p = d.path().join(format!("a{i}.csv"));
        std::fs::write(&p, text).unwrap();
        let day = format!("2024-01-{:02}", 1 + i);
        let o =
            checkup(&["score", "--model", m, p.to_str().unwrap(), "--history", dbs, "--robot", "a", "--started", &day]);
        assert!(o.status.code().is_some_and(|c| c < 2), "{}", stderr(&o));
    }
    let mut manifest = String::from("path,instance,started\n");
    for i in 0..3 {
        std::fs::write(d.path().join(format!("b{i}.csv")), run_csv(300 + i, false, 160)).unwrap();
        manifest += &format!("b{i}.csv,b,2024-02-0{}T08:30\n", i + 1);
    }
    let mpath = d.path().join("fleet.csv");
    std::fs::write(&mpath, manifest).unwrap();
    let mut args = vec!["score", "--model", m, "--history", dbs, "--manifest", mpath.to_str().unwrap()];
    let bfiles: Vec<String> = (0..3).map(|i| d.path().join(format!("b{i}.csv")).display().to_string()).collect();
    args.extend(bfiles.iter().map(String::as_str));
    let o = checkup(&args);
    assert!(o.status.code().is_some_and(|c| c < 2), "{}", stderr(&o));
    // Scoring a run again does not add it.
    let o = checkup(&args);
    assert!(stdout(&o).contains("already recorded"), "{}", stdout(&o));

    let rep = d.path().join("rep");
    let o = checkup(&["history", dbs, "--json", "--report", rep.to_str().unwrap(), "--min-runs", "8"]);
    assert!(o.status.code().is_some_and(|c| c < 2), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stdout(&o)));
    let robots = j["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 2);
    assert_eq!(robots[0]["robot"], "a");
    assert_eq!(robots[0]["runs"].as_array().unwrap().len(), 12);
    assert_eq!(robots[0]["runs"][0]["started_unix"], 1_704_067_200.0, "2024-01-01 UTC");
    assert_eq!(robots[0]["runs"][0]["start_source"], "flag");
    assert_eq!(robots[1]["runs"][2]["started_unix"], 1_704_067_200.0 + 33.0 * 86_400.0 + 8.5 * 3600.0);
    assert_eq!(robots[1]["status"], "too few runs");
    assert_eq!(robots[0]["runs"][0]["channels"].as_array().unwrap().len(), 3);
    assert!(robots[0]["trend"]["slope_per_day"].as_f64().unwrap() > 0.0, "{}", robots[0]["trend"]);
    let html = std::fs::read_to_string(rep.join("history_report.html")).unwrap();
    let opt = roxmltree::ParsingOptions { allow_dtd: true, ..Default::default() };
    roxmltree::Document::parse_with_options(&html, opt).unwrap_or_else(|e| panic!("report is not well-formed: {e}"));
    assert_eq!(html.matches("<svg").count(), 2, "one chart per robot");
    assert!(html.contains("Robot a") && html.contains("threshold"));

    let o = checkup(&["history", dbs, "--robot", "b", "--since", "2024-02-02", "--runs"]);
    let text = stdout(&o);
    assert!(text.contains("robot b") && text.contains("2 runs") && !text.contains("robot a"), "{text}");
    let o = checkup(&["history", dbs, "--since", "yesterday"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--since"), "{}", stderr(&o));

    // Against the fleet baseline: robot b's runs (February) are no level for robot a's
    // (January), so a has no trend; the page draws no trend line on the score chart.
    let o = checkup(&["history", dbs, "--json", "--fleet-days", "14", "--report", rep.to_str().unwrap()]);
    assert!(o.status.code().is_some_and(|c| c < 2), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["options"]["fleet_days"], 14.0);
    assert!(j["robots"][0]["trend"].is_null() && j["robots"][0]["first_flag"].is_null(), "{}", j["robots"][0]);
    let html = std::fs::read_to_string(rep.join("history_report.html")).unwrap();
    assert!(html.contains("minus the fleet"), "the page says what the trend is on");
    for bad in ["0", "-3", "nan", "1e9"] {
        let o = checkup(&["history", dbs, &format!("--fleet-days={bad}")]);
        assert_eq!(o.status.code(), Some(2), "--fleet-days {bad}");
        assert!(stderr(&o).contains("--fleet-days"), "{}", stderr(&o));
    }
}
