//! Dev tool: dump a trained model's per-step outputs on every run of a data set, for offline
//! experiments with scoring variants (tools/score_variants.py reads the result).
//!
//! `cargo run --release --example dump_outputs -- <model.checkup> <dataset dir> <out dir> [--pretrain]`
//!
//! Writes into `<out dir>`:
//! * `values.f32`, `e_rec.f32`, `mu.f32`: every run's raw values `[T, F]` (physical units),
//!   scaled squared reconstruction error `[n, F]` and latent means `[n, L]`, concatenated
//!   (little-endian f32) in manifest order;
//! * `ref_latents.f32` `[N, L]`, `ref_errors.f32` `[N, F]`: the bundle's KNN reference set;
//! * `index.json`: channels, F, L, window, seed, and per run its name, split, label, group,
//!   severity, T, first scored step, n scored steps, offsets (in f32 values) into the three files,
//!   and `holdout` (a train run held out for early stopping, so not fitted; recomputed with
//!   `checkup::train::holdout_split` exactly as training draws it).
//!
//! The pretrain split is skipped unless `--pretrain` is given.
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use checkup::dataset::Split;
use checkup::detector::Detector;
use serde_json::json;

fn write_f32(w: &mut impl Write, v: &[f32]) -> std::io::Result<()> {
    for x in v {
        w.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        eprintln!("usage: dump_outputs <model.checkup> <dataset dir> <out dir> [--pretrain]");
        std::process::exit(2);
    }
    let with_pretrain = a.iter().any(|s| s == "--pretrain");
    let det = Detector::load(Path::new(&a[1]))?;
    let out = PathBuf::from(&a[3]);
    std::fs::create_dir_all(&out)?;
    let splits: Vec<Split> = Split::ALL.iter().copied().filter(|s| with_pretrain || *s != Split::Pretrain).collect();
    let ds = det.load_dataset(Path::new(&a[2]), Some(splits))?;
    let cfg = det.config();
    let f = det.channels().len();
    let l = det.bundle.header.model.latent;

    // The training runs held out for early stopping: the same rule the calibration uses.
    let mut holdout = vec![false; ds.entries.len()];
    for i in checkup::detector::holdout_runs(&ds, cfg, cfg.train.seed) {
        holdout[i] = true;
    }

    let mut wv = BufWriter::new(File::create(out.join("values.f32"))?);
    let mut we = BufWriter::new(File::create(out.join("e_rec.f32"))?);
    let mut wm = BufWriter::new(File::create(out.join("mu.f32"))?);
    let (mut ov, mut oe, mut om) = (0usize, 0usize, 0usize);
    let mut runs = Vec::new();
    for (i, (e, r)) in ds.entries.iter().zip(&ds.runs).enumerate() {
        let an = det.analyze_values(&r.values)?;
        let t = r.values.len() / f;
        let n = an.e_rec.len() / f;
        write_f32(&mut wv, &r.values)?;
        write_f32(&mut we, &an.e_rec)?;
        write_f32(&mut wm, &an.mu)?;
        runs.push(json!({
            "name": e.name(),
            "path": e.path,
            "split": e.split.as_str(),
            "label": e.label.as_str(),
            "group": e.meta("defect").or_else(|| e.meta("group")),
            "severity": e.meta("severity").and_then(|v| v.parse::<f64>().ok()).filter(|v| v.is_finite()),
            "T": t,
            "first": an.first,
            "n": n,
            "off_values": ov,
            "off_e_rec": oe,
            "off_mu": om,
            "holdout": holdout[i],
            "s_sample": an.score.s_sample,
        }));
        ov += r.values.len();
        oe += an.e_rec.len();
        om += an.mu.len();
        eprint!("\r{} / {}", i + 1, ds.entries.len());
    }
    eprintln!();
    wv.flush()?;
    we.flush()?;
    wm.flush()?;
    let rf = &det.bundle.reference;
    let mut w = BufWriter::new(File::create(out.join("ref_latents.f32"))?);
    write_f32(&mut w, rf.latents())?;
    w.flush()?;
    let mut w = BufWriter::new(File::create(out.join("ref_errors.f32"))?);
    write_f32(&mut w, rf.errors())?;
    w.flush()?;
    let index = json!({
        "model": a[1],
        "dataset": a[2],
        "channels": det.channels(),
        "F": f,
        "L": l,
        "window": cfg.model.window,
        "seed": cfg.train.seed,
        "expected_error": cfg.score.expected_error.to_string(),
        "reference_split": det.bundle.header.provenance.reference_split,
        "n_reference": rf.len(),
        "training_seconds": det.bundle.header.provenance.training_seconds,
        "runs": runs,
    });
    std::fs::write(out.join("index.json"), serde_json::to_string(&index)?)?;
    Ok(())
}
