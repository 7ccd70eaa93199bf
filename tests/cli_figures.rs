//! The paper's figures through the CLI on a tiny synthetic dataset: `evaluate --group-by` on
//! any manifest column with the per-instance table (known counts), `compare` (several models on
//! one run) and the trajectory figure of `score --report`.

mod common;

use std::path::{Path, PathBuf};

use common::*;

/// Every `<svg>…</svg>` of a page, each checked to parse as XML; the page too.
fn check_page(html: &str) -> usize {
    let opt = roxmltree::ParsingOptions { allow_dtd: true, ..Default::default() };
    roxmltree::Document::parse_with_options(html, opt).unwrap_or_else(|e| panic!("page is not well-formed: {e}"));
    let mut n = 0;
    let mut rest = html;
    while let Some(start) = rest.find("<svg") {
        let end = rest[start..].find("</svg>").expect("unclosed svg") + start + "</svg>".len();
        roxmltree::Document::parse(&rest[start..end]).unwrap_or_else(|e| panic!("SVG does not parse: {e}"));
        n += 1;
        rest = &rest[end..];
    }
    n
}

/// The tiny dataset with two more manifest columns on its labelled runs: `instance` (val/test
/// run `i` on robot `1 + i % 2`) and `weather` (`dry`, `rain`, `snow` in turn; empty for the
/// last test run).
fn dataset_with_columns(dir: &Path) -> PathBuf {
    let data = write_dataset(dir, false);
    let m = std::fs::read_to_string(data.join("manifest.csv")).unwrap();
    let mut out = String::new();
    let mut k = 0;
    for (i, line) in m.lines().enumerate() {
        if i == 0 {
            out += &format!("{line},instance,weather\n");
        } else if line.contains(",val,") || line.contains(",test,") {
            let weather = if line.contains("test_5") { "" } else { ["dry", "rain", "snow"][k % 3] };
            out += &format!("{line},{},{weather}\n", 1 + k % 2);
            k += 1;
        } else {
            out += &format!("{line},,\n");
        }
    }
    std::fs::write(data.join("manifest.csv"), out).unwrap();
    data
}

#[test]
fn evaluate_groups_by_any_column_and_reports_per_instance_metrics() {
    let d = tempfile::tempdir().unwrap();
    let data = dataset_with_columns(&d.path().join("data"));
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let (m, ds) = (model.to_str().unwrap(), data.to_str().unwrap());
    let rep = d.path().join("rep");
    let o = checkup(&[
        "evaluate",
        "--model",
        m,
        "--data",
        ds,
        "--group-by",
        "weather",
        "--json",
        "--report",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let thr = j["threshold"].as_f64().unwrap();
    assert_eq!(j["breakdown"]["column"], "weather");
    // Test runs 0..6 are k = 4..10 over val+test: weather rain, snow, dry, rain, snow, (none);
    // runs 3..6 anomalous; instances 1, 2, 1, 2, 1, 2.
    let g = &j["breakdown"]["groups"]["test"];
    let expect = [("dry", 1, 0), ("rain", 2, 1), ("snow", 2, 1), ("(none)", 1, 1)];
    let runs: Vec<&serde_json::Value> = j["runs"].as_array().unwrap().iter().filter(|r| r["split"] == "test").collect();
    assert_eq!(runs.len(), 6);
    for (w, n, anomalous) in expect {
        assert_eq!((g[w]["n"].as_u64(), g[w]["anomalous"].as_u64()), (Some(n), Some(anomalous)), "{w}: {g}");
        // Detections and false alarms agree with the runs' own scores.
        let of: Vec<&&serde_json::Value> = runs
            .iter()
            .filter(|r| r["columns"]["weather"].as_str().filter(|s| !s.is_empty()).unwrap_or("(none)") == w)
            .collect();
        let above = |a: bool| of.iter().filter(|r| r["anomalous"] == a && r["score"].as_f64().unwrap() > thr).count();
        assert_eq!(g[w]["detected"].as_u64(), Some(above(true) as u64), "{w}");
        assert_eq!(g[w]["false_positives"].as_u64(), Some(above(false) as u64), "{w}");
    }
    let inst = &j["instances"]["test"];
    assert_eq!((inst["1"]["n"].as_u64(), inst["2"]["n"].as_u64()), (Some(3), Some(3)), "{inst}");
    let tp1 = runs
        .iter()
        .filter(|r| r["columns"]["instance"] == "1" && r["anomalous"] == true && r["score"].as_f64().unwrap() > thr)
        .count();
    assert_eq!(inst["1"]["tp"].as_u64(), Some(tp1 as u64));
    let html = std::fs::read_to_string(rep.join("eval_report.html")).unwrap();
    assert!(check_page(&html) >= 2);
    assert!(html.contains("Detections and false alarms by weather") && html.contains("Per robot instance"));
    assert!(html.contains("test split by weather"), "the distribution's rows are the weather values");
    // The text table shows the breakdown asked for.
    let o = checkup(&["evaluate", "--model", m, "--data", ds, "--group-by", "instance"]);
    let text = stdout(&o);
    assert!(
        text.contains("test by instance: detected/anomalous") && text.contains("test by instance: metrics"),
        "{text}"
    );
    // An unknown column is an error naming the manifest and its columns, before any scoring.
    let o = checkup(&["evaluate", "--model", m, "--data", ds, "--group-by", "wind"]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("manifest.csv has no column `wind`") && e.contains("weather"), "{e}");
}

#[test]
fn compare_shows_several_models_on_one_run_and_reports_draw_the_trajectory() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let (m1, m2) = (d.path().join("small.checkup"), d.path().join("wide.checkup"));
    train(&data, &m1, &[]);
    train(&data, &m2, &["--set", "model.hidden=12", "--set", "train.seed=7"]);
    let run = data.join("runs").join("test_4.csv");
    let reference = data.join("runs").join("knn_0.csv");
    let rep = d.path().join("cmp");
    let args = |extra: &[&str]| {
        let mut a =
            vec!["compare", "--models", m1.to_str().unwrap(), m2.to_str().unwrap(), "--run", run.to_str().unwrap()];
        a.extend_from_slice(extra);
        checkup(&a)
    };
    let o = args(&[
        "--report",
        rep.to_str().unwrap(),
        "--json",
        "--speed-channel",
        "a",
        "--reference",
        reference.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let models = j["models"].as_array().unwrap();
    assert_eq!(models.iter().map(|m| m["model"].as_str().unwrap()).collect::<Vec<_>>(), ["small", "wide"]);
    let ch = j["channel"].as_str().unwrap();
    assert!(["a", "b", "c"].contains(&ch), "{ch}");
    assert!(j["why_channel"].as_str().unwrap().contains("differs most"));
    let html = std::fs::read_to_string(rep.join("compare.html")).unwrap();
    assert_eq!(check_page(&html), 2, "reconstructions and trajectory");
    assert!(html.contains("small (s_f = ") && html.contains("wide (s_f = ") && html.contains("1 normal reference run"));
    // The chosen channel is the one whose s_f differs most: check against every channel.
    let spread = |c: &str| {
        let o = args(&["--channel", c, "--json"]);
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let v: Vec<f64> = j["models"].as_array().unwrap().iter().map(|m| m["s_f"].as_f64().unwrap()).collect();
        (v[0] / v[1]).ln().abs()
    };
    let best = spread(ch);
    for c in ["a", "b", "c"] {
        assert!(spread(c) <= best + 1e-12, "{c} differs more than the chosen {ch}");
    }
    let o = args(&["--channel", "zz"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("channel `zz` is not a channel of model small"), "{}", stderr(&o));
    let o = args(&["--report", rep.to_str().unwrap(), "--speed-channel", "speed"]);
    assert_eq!(o.status.code(), Some(2), "a named speed channel the run lacks is an error");
    assert!(stderr(&o).contains("no channel speed"), "{}", stderr(&o));

    // `score --report` draws the trajectory where the data has the channels, not otherwise.
    let with = d.path().join("with");
    let o = checkup(&[
        "score",
        "--model",
        m1.to_str().unwrap(),
        run.to_str().unwrap(),
        "--report",
        with.to_str().unwrap(),
        "--speed-channel",
        "a",
    ]);
    assert!(o.status.code() != Some(2), "{}", stderr(&o));
    let html = std::fs::read_to_string(with.join("report.html")).unwrap();
    check_page(&html);
    assert!(html.contains("<h2>Trajectory</h2>") && html.contains("a integrated over time"));
    let without = d.path().join("without");
    let o = checkup(&[
        "score",
        "--model",
        m1.to_str().unwrap(),
        run.to_str().unwrap(),
        "--report",
        without.to_str().unwrap(),
    ]);
    assert!(o.status.code() != Some(2), "{}", stderr(&o));
    assert!(!std::fs::read_to_string(without.join("report.html")).unwrap().contains("Trajectory"));
}
