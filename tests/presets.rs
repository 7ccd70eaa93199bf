//! `--preset paper`: the paper's configuration trains and scores end to end (at a tiny size here:
//! the preset's W = 100, H = 512 take minutes a model).

mod common;

use checkup::detector::Detector;
use checkup::score::ExpectedError;
use common::*;

#[test]
fn the_paper_preset_trains_and_scores_at_a_tiny_size() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), true);
    let model = d.path().join("paper.checkup");
    let tiny = ["--set", "model.window=8", "--set", "model.hidden=8", "--set", "train.max_epochs=2"];
    let mut args =
        vec!["train", "--preset", "paper", "--data", data.to_str().unwrap(), "--out", model.to_str().unwrap(), "-q"];
    args.extend_from_slice(&tiny);
    let o = checkup(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let det = Detector::load(&model).unwrap();
    let c = det.config();
    // The preset's keys, except the ones overridden for size.
    assert_eq!((c.model.window, c.model.hidden, c.model.latent), (8, 8, 3));
    assert_eq!((c.train.lr, c.train.kl_weight, c.train.batch), (2.508e-5, 0.372, 128));
    assert_eq!(c.score.expected_error, ExpectedError::Knn);
    assert_eq!(c.score.relative_error_floor, 0.0, "the paper's eq. 2 has no clamp");
    assert_eq!(c.model.ensemble, 1, "one model, as in the paper");
    assert_eq!(
        det.bundle.header.phases.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
        ["pretrain", "finetune"],
        "the ft strategy"
    );
    let run = d.path().join("run.csv");
    std::fs::write(&run, run_csv(7, false, 160)).unwrap();
    let o = checkup(&["score", "--model", model.to_str().unwrap(), run.to_str().unwrap(), "--json"]);
    assert!(o.status.code() == Some(0) || o.status.code() == Some(1), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j[0]["s_sample"].as_f64().unwrap().is_finite());
    assert!(j[0].get("evidence").is_none(), "the paper's score is uncalibrated: {}", j[0]);
    let o = checkup(&["train", "--preset", "nope", "--data", data.to_str().unwrap(), "--out", model.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("unknown preset `nope`"), "{}", stderr(&o));
}
