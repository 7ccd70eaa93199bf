//! `model.precision`: bf16 inference on AMX tiles, and the fp32 fall-back where a CPU has none
//! (forced here with `CHECKUP_NO_AMX=1`, so it is tested on every machine).

mod common;

use std::path::Path;
use std::process::{Command, Output};

use checkup::bundle::Bundle;
use checkup::model::precision::Arithmetic;
use common::{stderr, train, write_dataset};

/// `checkup evaluate --json --set model.precision=P` with the extra environment.
fn evaluate(model: &Path, data: &Path, precision: &str, env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_checkup"));
    c.args(["evaluate", "--model", model.to_str().unwrap(), "--data", data.to_str().unwrap(), "--json"]);
    c.args(["--set", &format!("model.precision={precision}")]);
    c.env_remove("CHECKUP_NO_AMX");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

/// Every run's score, in the JSON's order.
fn scores(o: &Output) -> Vec<f64> {
    assert!(o.status.success(), "{}", stderr(o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    v["runs"].as_array().unwrap().iter().map(|r| r["score"].as_f64().unwrap()).collect()
}

#[test]
fn bf16_falls_back_to_fp32_without_amx_and_says_so() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let fp32 = evaluate(&model, &data, "fp32", &[]);
    assert!(!stderr(&fp32).contains("AMX"), "{}", stderr(&fp32));
    let want = scores(&fp32);
    // Asked for bf16 on a CPU without AMX: fp32, bit for bit, with a warning.
    let forced = evaluate(&model, &data, "bf16", &[("CHECKUP_NO_AMX", "1")]);
    assert!(stderr(&forced).contains("no usable AMX-BF16: running fp32"), "{}", stderr(&forced));
    assert_eq!(scores(&forced), want);
    // `auto` falls back silently.
    let auto = evaluate(&model, &data, "auto", &[("CHECKUP_NO_AMX", "1")]);
    assert!(!stderr(&auto).contains("AMX"), "{}", stderr(&auto));
    assert_eq!(scores(&auto), want);
    // An unknown precision is a clear error naming the key.
    let bad = evaluate(&model, &data, "fp16", &[]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("model.precision must be one of \"fp32\", \"bf16\", \"auto\""), "{}", stderr(&bad));
}

#[test]
fn the_bundle_records_the_arithmetic_its_reference_set_was_computed_with() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    let mut c = Command::new(env!("CARGO_BIN_EXE_checkup"));
    c.args(["train", "--data", data.to_str().unwrap(), "--out", model.to_str().unwrap(), "-q"]);
    c.args(common::tiny_sets()).args(["--set", "model.precision=bf16"]).env("CHECKUP_NO_AMX", "1");
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let b = Bundle::load(&model).unwrap();
    assert_eq!(b.header.config.model.precision.to_string(), "bf16");
    assert_eq!(b.header.provenance.inference_arithmetic, Some(Arithmetic::Fp32));
}

/// On a CPU with AMX the bf16 scores differ from fp32 (the tiles ran) by no more than bf16's
/// rounding moves a calibrated mean of squared errors (2 % of the score plus 0.02). Skipped
/// (with a note) elsewhere.
#[test]
fn bf16_scores_stay_close_to_fp32() {
    if !checkup::model::amx::available() {
        eprintln!("SKIPPED: this CPU (or CHECKUP_NO_AMX) has no AMX-BF16");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &["--set", "model.hidden=40"]);
    let a = scores(&evaluate(&model, &data, "fp32", &[]));
    let b = scores(&evaluate(&model, &data, "bf16", &[]));
    assert_eq!(a.len(), b.len());
    assert_ne!(a, b, "bf16 gave fp32's scores bit for bit: the tiles did not run");
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 0.02 * (x.abs() + 1.0), "{x} vs {y}");
    }
}

/// A bundle from before `model.precision` (no recorded arithmetic) was calibrated in fp32 and
/// keeps scoring in fp32, though today's default is `auto`.
#[test]
fn bundles_without_a_recorded_arithmetic_score_in_fp32() {
    let d = tempfile::tempdir().unwrap();
    let data = write_dataset(&d.path().join("data"), false);
    let model = d.path().join("m.checkup");
    train(&data, &model, &[]);
    let mut b = Bundle::load(&model).unwrap();
    assert_eq!(b.header.config.model.precision.to_string(), "auto");
    b.header.provenance.inference_arithmetic = None;
    let old = d.path().join("old.checkup");
    b.save(&old).unwrap();
    let det = checkup::detector::Detector::load(&old).unwrap();
    assert_eq!(det.config().model.precision.to_string(), "fp32");
    let det = checkup::detector::Detector::load(&model).unwrap();
    assert_eq!(det.config().model.precision.to_string(), "auto");
}
