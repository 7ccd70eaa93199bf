//! Shared by the integration tests: a tiny synthetic dataset (three channels, 160 steps at
//! 10 Hz) and a tiny model configuration, so end-to-end tests train in well under a second.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `--set` arguments of a model small enough for tests.
pub const TINY: &[&str] = &[
    "model.window=6",
    "model.hidden=8",
    "train.max_epochs=3",
    "train.batch=32",
    "train.max_windows_per_epoch=256",
    "score.k=5",
    "train.threads=2",
];

/// Owned copies of `args`, to extend with computed arguments.
pub fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

pub fn tiny_sets() -> Vec<String> {
    tiny_sets_except(&[])
}

/// [`tiny_sets`] without the keys named (e.g. the ones a tuning test searches).
pub fn tiny_sets_except(keys: &[&str]) -> Vec<String> {
    TINY.iter()
        .filter(|s| !keys.iter().any(|k| s.starts_with(&format!("{k}="))))
        .flat_map(|s| ["--set".to_string(), s.to_string()])
        .collect()
}

/// One run: smooth signals; `anomalous` adds a high-frequency burst to channel `a` after t = 8 s.
pub fn run_csv(seed: u64, anomalous: bool, len: usize) -> String {
    let mut s = String::from("time,a,b,c\n");
    let phase = (seed % 7) as f64 * 0.4;
    let amp = 1.0 + (seed % 5) as f64 * 0.05;
    for i in 0..len {
        let t = i as f64 * 0.1;
        let mut a = amp * (t * 1.3 + phase).sin();
        let b = 0.5 * (t * 1.3 + phase + 0.7).cos() + 0.2 * a;
        let c = 0.1 * ((i as u64 * 2654435761 + seed * 97) % 1000) as f64 / 1000.0;
        if anomalous && t > 8.0 {
            a += 1.5 * (t * 9.0).sin();
        }
        s += &format!("{t:.1},{a:.5},{b:.5},{c:.5}\n");
    }
    s
}

/// Writes a dataset folder. Splits: pretrain 4 (if `pretrain`), train 6, knn 3, val 2+2,
/// test 3+3. Returns the folder path.
pub fn write_dataset(dir: &Path, pretrain: bool) -> PathBuf {
    std::fs::create_dir_all(dir.join("runs")).unwrap();
    let mut m = String::from("path,split,label,group\n");
    let mut add = |name: &str, split: &str, label: &str, group: &str, seed: u64, anom: bool| {
        std::fs::write(dir.join("runs").join(name), run_csv(seed, anom, 160)).unwrap();
        m += &format!("runs/{name},{split},{label},{group}\n");
    };
    let mut seed = 0;
    let mut next = || {
        seed += 1;
        seed
    };
    if pretrain {
        for i in 0..4 {
            let s = next();
            add(&format!("pre_{i}.csv"), "pretrain", "unknown", "pre", s, i == 3);
        }
    }
    for i in 0..6 {
        let s = next();
        add(&format!("train_{i}.csv"), "train", "normal", "train", s, false);
    }
    for i in 0..3 {
        let s = next();
        add(&format!("knn_{i}.csv"), "knn", "normal", "knn", s, false);
    }
    for i in 0..4 {
        let s = next();
        add(
            &format!("val_{i}.csv"),
            "val",
            if i < 2 { "normal" } else { "anomalous" },
            if i < 2 { "none" } else { "burst" },
            s,
            i >= 2,
        );
    }
    for i in 0..6 {
        let s = next();
        add(
            &format!("test_{i}.csv"),
            "test",
            if i < 3 { "normal" } else { "anomalous" },
            if i < 3 { "none" } else { "burst" },
            s,
            i >= 3,
        );
    }
    std::fs::write(dir.join("manifest.csv"), m).unwrap();
    dir.to_path_buf()
}

pub fn checkup(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_checkup")).args(args).output().unwrap()
}

pub fn checkup_s(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_checkup")).args(args).output().unwrap()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Trains a tiny model on `data` into `model` via the CLI; panics with stderr on failure.
pub fn train(data: &Path, model: &Path, extra: &[&str]) {
    let mut args: Vec<String> = vec![
        "train".into(),
        "--data".into(),
        data.display().to_string(),
        "--out".into(),
        model.display().to_string(),
        "-q".into(),
    ];
    args.extend(tiny_sets());
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = checkup_s(&args);
    assert!(o.status.success(), "train failed: {}", stderr(&o));
}
