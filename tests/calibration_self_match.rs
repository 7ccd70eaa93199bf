//! The calibration's reference runs are scored as new runs would be: a knn run, whose own steps
//! are in the KNN reference set, is scored against the set without them (with the KNN expected
//! error, `score.expected_error = "knn"`), not as its own nearest neighbour.

mod common;

use checkup::bundle::Bundle;
use checkup::detector::Detector;
use common::*;

#[test]
fn a_knn_run_is_calibrated_against_the_reference_set_without_its_own_steps() {
    let d = tempfile::tempdir().unwrap();
    let with = write_dataset(&d.path().join("with"), false);
    // The same data with `knn_0` moved out of the knn split: training (train split only, same
    // seed) gives the same model, and the reference set is the first one without knn_0's steps.
    let without = d.path().join("without");
    std::fs::create_dir_all(without.join("runs")).unwrap();
    for e in std::fs::read_dir(with.join("runs")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), without.join("runs").join(e.file_name())).unwrap();
    }
    let manifest = std::fs::read_to_string(with.join("manifest.csv")).unwrap();
    assert!(manifest.contains("runs/knn_0.csv,knn,normal,knn"));
    std::fs::write(
        without.join("manifest.csv"),
        manifest.replace("runs/knn_0.csv,knn,normal,knn", "runs/knn_0.csv,val,normal,none"),
    )
    .unwrap();
    let knn = ["--set", "score.expected_error=knn", "--set", "model.ensemble=1"];
    let (m_with, m_without) = (d.path().join("with.checkup"), d.path().join("without.checkup"));
    train(&with, &m_with, &knn);
    train(&without, &m_without, &knn);

    let b = Bundle::load(&m_with).unwrap();
    let b2 = Bundle::load(&m_without).unwrap();
    assert_eq!(b.model.params, b2.model.params, "the knn split does not enter training");
    let cal = b.header.calibration.as_ref().expect("calibrated");
    let f = b.header.channels.len();
    let row = cal.runs.iter().position(|r| r.contains("knn_0")).expect("knn_0 is a reference run");
    let stored = &cal.s_f[row * f..(row + 1) * f];

    let run = with.join("runs/knn_0.csv");
    let det_without = Detector::load(&m_without).unwrap();
    let values = det_without.read_run(&run).unwrap().values;
    let fresh = det_without.analyze_raw(&values).unwrap().score.s_f;
    assert_eq!(stored, &fresh[..], "knn_0's reference scores are those of a run the set does not hold");

    // Scored against the whole set, each of its steps finds itself: other, lower scores.
    let self_matched = Detector::load(&m_with).unwrap().analyze_raw(&values).unwrap().score.s_f;
    assert_ne!(stored, &self_matched[..]);
    assert!(
        self_matched.iter().sum::<f64>() < stored.iter().sum::<f64>(),
        "its own error in its expected error lowers the ratio: {self_matched:?} vs {stored:?}"
    );
}
