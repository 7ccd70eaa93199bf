//! Seed ensembles (`model.ensemble = N`): N models in one bundle, the run score the mean of the
//! members' scores, each member the model `model.ensemble = 1` trains with its seed.

mod common;

use checkup::bundle::Bundle;
use checkup::detector::Detector;
use common::*;

/// `s_sample` of `run` under `model`, through `checkup score --json`.
fn score_of(model: &std::path::Path, run: &std::path::Path) -> f64 {
    let o = checkup(&["score", "--model", model.to_str().unwrap(), run.to_str().unwrap(), "--json"]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)));
    j[0]["s_sample"].as_f64().unwrap()
}

#[test]
fn an_ensemble_is_its_members_and_scores_their_mean() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let ens = d.path().join("ens.checkup");
    train(&data, &ens, &["--set", "model.ensemble=3", "--set", "train.seed=4"]);
    let singles: Vec<_> = (0..3)
        .map(|i| {
            let p = d.path().join(format!("m{i}.checkup"));
            train(&data, &p, &["--set", &format!("train.seed={}", 4 + i), "--set", "model.ensemble=1"]);
            p
        })
        .collect();

    // The bundle holds three members, each the single model of its seed; it round-trips.
    let bytes = std::fs::read(&ens).unwrap();
    let b = Bundle::from_bytes(&bytes, "ens").unwrap();
    assert_eq!(b.to_bytes(), bytes, "bit-exact round trip");
    let members = b.members();
    assert_eq!(members.len(), 3);
    assert_eq!(members.iter().map(|m| m.seed).collect::<Vec<_>>(), vec![4, 5, 6]);
    for (m, p) in members.iter().zip(&singles) {
        let s = Bundle::load(p).unwrap();
        assert_eq!(m.model.params, s.model.params, "member of seed {} = the single model", m.seed);
        assert_eq!(m.reference.errors(), s.reference.errors());
        assert_eq!(m.calibration, s.header.calibration.as_ref());
        assert_eq!(b.header.statistics, s.header.statistics, "one data set, one set of whole-run statistics");
    }
    assert!(b.header.members.iter().all(|m| !m.phases.is_empty()), "every member's training history is kept");

    // Its score is the mean of the members' scores (calibrated and raw).
    for (i, run) in [run_csv(101, false, 160), run_csv(102, true, 160).replace(",0.", ",3.")].iter().enumerate() {
        let path = d.path().join(format!("run{i}.csv"));
        std::fs::write(&path, run).unwrap();
        let mean = singles.iter().map(|p| score_of(p, &path)).sum::<f64>() / 3.0;
        let got = score_of(&ens, &path);
        assert!((got - mean).abs() <= 1e-9 * mean.abs().max(1e-12), "run {i}: ensemble {got} vs mean {mean}");
        let det = Detector::load(&ens).unwrap();
        let values = det.read_run(&path).unwrap().values;
        let raw = det.analyze_raw(&values).unwrap().score.s_sample;
        let raw_mean = singles
            .iter()
            .map(|p| {
                let s = Detector::load(p).unwrap();
                s.analyze_raw(&values).unwrap().score.s_sample
            })
            .sum::<f64>()
            / 3.0;
        assert!((raw - raw_mean).abs() <= 1e-9 * raw_mean.abs(), "raw {raw} vs {raw_mean}");
    }
}

#[test]
fn a_bundle_whose_member_list_disagrees_with_its_tensors_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let ens = d.path().join("ens.checkup");
    train(&data, &ens, &["--set", "model.ensemble=2"]);
    let mut b = Bundle::load(&ens).unwrap();
    b.header.members.clear(); // the header now says one member, the file has two
    let bad = d.path().join("bad.checkup");
    std::fs::write(&bad, b.to_bytes()).unwrap();
    let o = checkup(&["score", "--model", bad.to_str().unwrap(), ens.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("bad.checkup") && e.contains("ensemble members"), "{e}");
    let o = checkup(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        bad.to_str().unwrap(),
        "--set",
        "model.ensemble=17",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("model.ensemble"), "{}", stderr(&o));
}
