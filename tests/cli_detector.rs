//! End to end through the CLI on a tiny synthetic dataset: train, score (verdicts, exit codes,
//! JSON, reports), evaluate (JSON shape, ablation, baseline), and every bad-input path.

mod common;

use checkup::bundle::Bundle;
use common::*;

#[test]
fn train_score_evaluate_end_to_end() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    assert!(model.exists());
    let losses = std::fs::read_to_string(d.path().join("m.checkup.losses.csv")).unwrap();
    assert!(losses.starts_with("epoch,train_loss"), "{losses}");
    assert_eq!(losses.lines().count(), 1 + 3, "header + 3 epochs");

    // A clearly normal run and a clearly anomalous run.
    let normal = d.path().join("normal.csv");
    std::fs::write(&normal, run_csv(101, false, 160)).unwrap();
    let anom = d.path().join("anom.csv");
    let mut burst = run_csv(102, true, 160);
    burst = burst.replace(",0.", ",3."); // lift channel b and c far off
    std::fs::write(&anom, burst).unwrap();
    let o = checkup(&["score", "--model", model.to_str().unwrap(), normal.to_str().unwrap(), "--json"]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)));
    let s_normal = j[0]["s_sample"].as_f64().unwrap();
    assert_eq!(j[0]["top_channels"].as_array().unwrap().len(), 3, "all 3 channels listed (top 5 of 3)");
    let o2 = checkup(&["score", "--model", model.to_str().unwrap(), anom.to_str().unwrap(), "--json"]);
    let j2: serde_json::Value = serde_json::from_slice(&o2.stdout).unwrap();
    let s_anom = j2[0]["s_sample"].as_f64().unwrap();
    assert!(s_anom > 10.0 * s_normal, "anomalous {s_anom} vs normal {s_normal}");
    assert_eq!(j2[0]["anomalous"], serde_json::json!(true));
    assert_eq!(o2.status.code(), Some(1), "exit 1 when any run is anomalous");
    if j[0]["anomalous"] == serde_json::json!(false) {
        assert_eq!(o.status.code(), Some(0));
    }
    // Both at once, with reports.
    let rep = d.path().join("rep");
    let o = checkup(&[
        "score",
        "--model",
        model.to_str().unwrap(),
        normal.to_str().unwrap(),
        anom.to_str().unwrap(),
        "--report",
        rep.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let text = stdout(&o);
    assert!(text.contains("ANOMALOUS") && text.contains("report:"), "{text}");
    assert!(rep.join("01_anom").join("report.html").exists());

    // `checkup evaluate --model MODEL --data DATA EXTRA...`
    let evaluate = |extra: &[&str]| {
        let mut args = vec!["evaluate", "--model", model.to_str().unwrap(), "--data", data.to_str().unwrap()];
        args.extend_from_slice(extra);
        checkup(&args)
    };
    // Evaluate: the JSON shape the issue asks for.
    let o = evaluate(&["--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for split in ["val", "test"] {
        for key in ["auroc", "f1", "tpr", "fpr", "threshold", "precision", "tp", "fp", "tn", "fn"] {
            assert!(!e[split][key].is_null(), "{split}.{key} missing in {e}");
        }
    }
    assert!(e["groups"]["test"]["burst"]["recall"].is_number(), "{e}");
    // The threshold `train` stored lies at the geometric midpoint of the two val scores around
    // it (score.threshold_midpoint's default); the arithmetic one re-chosen on the same scores
    // lies in the same gap, at (a + b) / 2.
    let val: Vec<f64> = e["runs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["split"] == "val")
        .map(|r| r["score"].as_f64().unwrap())
        .collect();
    let gap = |t: f64| {
        let below = val.iter().copied().filter(|s| *s <= t).fold(f64::NEG_INFINITY, f64::max);
        let above = val.iter().copied().filter(|s| *s > t).fold(f64::INFINITY, f64::min);
        (below, above)
    };
    let geometric = e["threshold"].as_f64().unwrap();
    let (a, b) = gap(geometric);
    assert!(a > 0.0 && b.is_finite(), "the cut lies between two positive val scores: {val:?} {geometric}");
    assert!((geometric / (a * b).sqrt() - 1.0).abs() < 1e-12, "{geometric} vs sqrt({a} * {b})");
    let o = evaluate(&["--set", "score.threshold_midpoint=arithmetic", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let arithmetic = serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()["threshold"].as_f64().unwrap();
    assert_eq!(gap(arithmetic), (a, b));
    assert!((arithmetic - 0.5 * (a + b)).abs() <= 1e-12 * b, "{arithmetic} vs ({a} + {b}) / 2");
    assert!(arithmetic > geometric);
    // The ablation and the baseline run too.
    let o = evaluate(&["--no-knn", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("without the KNN"));
    let without: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // `--knn` switches the same model to the paper's full score: ratios to the KNN's expected
    // error, so the scores and the threshold chosen on them change.
    let o = evaluate(&["--knn", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let with: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_ne!(with["threshold"], without["threshold"], "{with}\n{without}");
    let o = evaluate(&["--knn", "--no-knn"]);
    assert_eq!(o.status.code(), Some(2), "--knn and --no-knn together must be refused");
    let o = checkup(&["evaluate", "--baseline", "stats-knn", "--data", data.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let b: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(b["test"]["auroc"].is_number());
    let o = evaluate(&["--set", "model.hidden=3"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("only [score] keys"));
    // Evaluation report.
    let er = d.path().join("eval");
    let o = evaluate(&["--report", er.to_str().unwrap()]);
    assert!(o.status.success());
    assert!(er.join("eval_report.html").exists());
}

#[test]
fn same_seed_same_model_and_scores() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let (a, b) = (d.path().join("a.checkup"), d.path().join("b.checkup"));
    train(&data, &a, &[]);
    train(&data, &b, &[]);
    let (ba, bb) = (Bundle::load(&a).unwrap(), Bundle::load(&b).unwrap());
    assert_eq!(ba.model.params, bb.model.params);
    assert_eq!(ba.reference.errors(), bb.reference.errors());
    assert_eq!(ba.header.threshold, bb.header.threshold);
    let c = d.path().join("c.checkup");
    train(&data, &c, &["--set", "train.seed=9"]);
    assert_ne!(Bundle::load(&c).unwrap().model.params, ba.model.params);
}

#[test]
fn bad_inputs_exit_2_with_the_file_named() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let bytes = std::fs::read(&model).unwrap();
    let m = model.to_str().unwrap();
    let run = data.join("runs/test_0.csv");
    let r = run.to_str().unwrap();
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (bytes[..bytes.len() / 3].to_vec(), "truncated"),
        (
            {
                let mut v = bytes.clone();
                let n = v.len() / 2;
                v[n] ^= 1;
                v
            },
            "checksum",
        ),
        (
            {
                let mut v = bytes.clone();
                v[8] = 99;
                v
            },
            "format version 99",
        ),
        (b"not a model".to_vec(), "not a checkup model"),
        (Vec::new(), "not a checkup model"),
    ];
    for (content, needle) in cases {
        std::fs::write(&model, &content).unwrap();
        let o = checkup(&["score", "--model", m, r]);
        assert_eq!(o.status.code(), Some(2), "{needle}");
        let e = stderr(&o);
        assert!(e.contains(m) && e.contains(needle), "`{needle}` not in: {e}");
    }
    std::fs::write(&model, &bytes).unwrap();
    // A run missing a channel, a short run, a wrongly sampled run.
    let bad = d.path().join("bad.csv");
    std::fs::write(&bad, "time,a,b\n0,1,2\n0.1,1,2\n").unwrap();
    let o = checkup(&["score", "--model", m, bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("channel `c` is missing"), "{}", stderr(&o));
    std::fs::write(&bad, run_csv(1, false, 4)).unwrap();
    let o = checkup(&["score", "--model", m, bad.to_str().unwrap()]);
    assert!(stderr(&o).contains("shorter than the window of 6"), "{}", stderr(&o));
    std::fs::write(
        &bad,
        run_csv(1, false, 40)
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i == 0 {
                    l.to_string()
                } else {
                    let mut p: Vec<String> = l.split(',').map(String::from).collect();
                    p[0] = format!("{:.2}", (i - 1) as f64 * 0.2);
                    p.join(",")
                }
            })
            .collect::<Vec<_>>()
            .join("\n"),
    )
    .unwrap();
    let o = checkup(&["score", "--model", m, bad.to_str().unwrap()]);
    assert!(stderr(&o).contains("5.0000 Hz") && stderr(&o).contains("10.0000 Hz"), "{}", stderr(&o));
    // Training on a dataset with a broken run names it.
    std::fs::write(data.join("runs/val_0.csv"), "time,a,b,c\n0,1,2,x\n").unwrap();
    let o = checkup(&["train", "--data", data.to_str().unwrap(), "--out", d.path().join("x").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("val_0.csv") && stderr(&o).contains("`x` is not a number"), "{}", stderr(&o));
    // Unknown config key.
    let o = checkup(&["train", "--data", data.to_str().unwrap(), "--out", "x", "--set", "model.hiden=3"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("hiden"), "{}", stderr(&o));
}
