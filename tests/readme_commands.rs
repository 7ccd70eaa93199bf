//! The README's commands work from a fresh clone: the data sets it names are shipped under
//! `data/`, the cheap commands run as written (from the repository root, through the built
//! binary), and no path points outside the repository.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{stderr, stdout};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `checkup ARGS` in the repository root, as a reader of the README would.
fn checkup_in_root(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_checkup")).args(args).current_dir(root()).output().unwrap()
}

fn readme() -> String {
    std::fs::read_to_string(root().join("README.md")).unwrap()
}

/// `checkup inspect DATASET`'s split table: split -> (normal, anomalous, unknown, total).
fn inspect_counts(dataset: &str) -> BTreeMap<String, [usize; 4]> {
    let o = checkup_in_root(&["inspect", dataset]);
    assert!(o.status.success(), "checkup inspect {dataset} failed: {}", stderr(&o));
    let out = stdout(&o);
    let mut counts = BTreeMap::new();
    for line in out.lines() {
        let mut cols = line.split_whitespace();
        let Some(split) = cols.next() else { continue };
        if !["pretrain", "train", "knn", "val", "test", "all"].contains(&split) {
            continue;
        }
        let nums: Vec<usize> = cols.take(4).map_while(|c| c.parse().ok()).collect();
        if let Ok(row) = <[usize; 4]>::try_from(nums) {
            counts.insert(split.to_string(), row);
        }
    }
    assert!(counts.contains_key("all"), "no split table in `checkup inspect {dataset}`:\n{out}");
    counts
}

fn manifest_rows(dataset: &Path) -> usize {
    let m = std::fs::read_to_string(dataset.join("manifest.csv")).unwrap();
    m.lines().skip(1).filter(|l| !l.trim().is_empty()).count()
}

#[test]
fn inspect_tep_counts() {
    let c = inspect_counts("data/tep");
    assert_eq!(c["train"], [17, 0, 0, 17]);
    assert_eq!(c["knn"], [10, 0, 0, 10]);
    assert_eq!(c["val"], [7, 8, 0, 15]);
    assert_eq!(c["test"], [24, 76, 0, 100]);
    assert!(!c.contains_key("pretrain"), "TEP has no pretrain split");
    assert_eq!(c["all"][3], 142);
}

#[test]
fn inspect_skab_counts() {
    let c = inspect_counts("data/skab");
    assert_eq!(c["train"], [124, 0, 0, 124]);
    assert_eq!(c["knn"], [31, 0, 0, 31]);
    assert_eq!(c["val"], [65, 52, 0, 117]);
    assert_eq!(c["test"], [75, 63, 0, 138]);
}

/// Every shipped data set loads, with every run of its manifest, and says where it comes from.
#[test]
fn every_shipped_dataset_loads() {
    let mut seen = 0;
    for entry in std::fs::read_dir(root().join("data")).unwrap() {
        let dir = entry.unwrap().path();
        if !dir.is_dir() {
            continue;
        }
        let name = format!("data/{}", dir.file_name().unwrap().to_str().unwrap());
        let source = std::fs::read_to_string(dir.join("SOURCE.md"))
            .unwrap_or_else(|e| panic!("{name}/SOURCE.md: {e}"))
            .to_lowercase();
        assert!(source.contains("upstream") && source.contains("licen"), "{name}/SOURCE.md names no source or licence");
        let c = inspect_counts(&name);
        assert_eq!(c["all"][3], manifest_rows(&dir), "{name}: runs loaded vs manifest rows");
        seen += 1;
    }
    assert!(seen >= 10, "expected the 10 shipped data sets under data/, found {seen}");
}

#[test]
fn baseline_evaluate_on_tep_runs() {
    let o = checkup_in_root(&["evaluate", "--baseline", "stats-knn", "--data", "data/tep"]);
    assert!(o.status.success(), "checkup evaluate --baseline stats-knn --data data/tep: {}", stderr(&o));
    assert!(stdout(&o).to_lowercase().contains("auroc"), "no AUROC in the output:\n{}", stdout(&o));
}

#[test]
fn readme_points_inside_the_repository() {
    let text = readme();
    for (i, line) in text.lines().enumerate() {
        assert!(!line.contains("../shared"), "README.md:{}: `../shared` is not in a fresh clone: {line}", i + 1);
        assert!(!line.contains("shared/data"), "README.md:{}: use data/, shipped in the repository: {line}", i + 1);
    }
}

/// Every `data/...` path the README names exists.
#[test]
fn readme_data_paths_exist() {
    let text = readme();
    let mut checked = 0;
    for (i, line) in text.lines().enumerate() {
        let mut rest = line;
        while let Some(at) = rest.find("data/") {
            let before = rest[..at].chars().last();
            let tail = &rest[at..];
            rest = &rest[at + 5..];
            // Only paths that start here (not `foo/data/` or `--data/`).
            if before.is_some_and(|c| c.is_alphanumeric() || c == '/' || c == '-' || c == '_' || c == '.') {
                continue;
            }
            let path: String =
                tail.chars().take_while(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '-' | '_' | '.')).collect();
            let path = path.trim_end_matches(['.', '/']);
            if path == "data" || path.contains("CLASS") {
                continue;
            }
            assert!(root().join(path).exists(), "README.md:{}: `{path}` does not exist", i + 1);
            checked += 1;
        }
    }
    assert!(checked >= 3, "found only {checked} data/ paths in README.md");
}
