//! `score.relative_error_floor`: the KNN's expected error is clamped at a fraction of each
//! channel's mean error over the KNN set, so every ratio of eq. 3 is at most the one the
//! per-channel mean (`score.expected_error = "channel"`) gives, and at most the paper's.

mod common;

use checkup::detector::Detector;
use common::*;

#[test]
fn the_relative_floor_bounds_each_channel_score_by_the_channel_mean_one() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &["--set", "model.ensemble=1"]);
    let score = |sets: &[&str]| {
        let mut det = Detector::load(&model).unwrap();
        det.set_score_overrides(sets).unwrap();
        let values = det.read_run(&data.join("runs/val_2.csv")).unwrap().values;
        det.analyze_raw(&values).unwrap().score.s_f
    };
    let paper = score(&["score.expected_error=knn", "score.calibration=none", "score.relative_error_floor=0"]);
    let floored = score(&["score.expected_error=knn", "score.calibration=none", "score.relative_error_floor=1"]);
    let channel = score(&["score.expected_error=channel", "score.calibration=none"]);
    for (c, ((p, fl), ch)) in paper.iter().zip(&floored).zip(&channel).enumerate() {
        assert!(fl <= p && fl <= ch, "channel {c}: floored {fl}, paper {p}, channel mean {ch}");
    }
    // The floor binds somewhere: some step's neighbours err less than the channel's mean.
    assert!(floored.iter().zip(&paper).any(|(fl, p)| fl < p), "{floored:?} vs {paper:?}");
    // The default is the floor at 1.
    let default = score(&["score.expected_error=knn", "score.calibration=none"]);
    assert_eq!(default, floored);
}
