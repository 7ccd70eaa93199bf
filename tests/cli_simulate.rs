//! `checkup simulate` writes datasets that `checkup inspect` accepts with the paper's counts.

mod common;

use common::{checkup, stderr, stdout};

/// The `split normal anomalous unknown total` rows of `checkup inspect`'s table.
fn counts(table: &str, split: &str) -> Vec<usize> {
    let line = table.lines().find(|l| l.split_whitespace().next() == Some(split)).unwrap_or_else(|| panic!("{table}"));
    line.split_whitespace().skip(1).take(4).map(|x| x.parse().unwrap()).collect()
}

#[test]
fn paper_preset_passes_inspect_with_the_papers_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("paper");
    let o = checkup(&["simulate", "--preset", "paper", "--seed", "3", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = checkup(&["inspect", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = stdout(&o);
    assert!(t.contains("471 runs, 34 channels, sample rate 100.0 Hz"), "{t}");
    // normal, anomalous, unknown, total
    assert_eq!(counts(&t, "pretrain"), [0, 0, 250, 250]);
    assert_eq!(counts(&t, "train"), [66, 0, 0, 66]);
    assert_eq!(counts(&t, "knn"), [20, 0, 0, 20]);
    assert_eq!(counts(&t, "val"), [15, 15, 0, 30]);
    // The paper's 50 + 50, and 5 stuck-sensor runs (checkup's own defect).
    assert_eq!(counts(&t, "test"), [50, 55, 0, 105]);
    for col in ["instance", "defect", "severity", "trajectory", "weather", "season"] {
        assert!(t.contains(col), "metadata column {col} missing: {t}");
    }
}

#[test]
fn small_preset_is_byte_identical_per_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    for (dir, seed) in [(&a, "1"), (&b, "1"), (&c, "2")] {
        let o = checkup(&["simulate", "--preset", "small", "--seed", seed, "--out", dir.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert_eq!(read(&a, "manifest.csv"), read(&b, "manifest.csv"));
    let first_test = String::from_utf8(read(&a, "manifest.csv"))
        .unwrap()
        .lines()
        .find(|l| l.contains(",test,"))
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .to_string();
    assert_eq!(read(&a, &first_test), read(&b, &first_test));
    assert_ne!(read(&a, &first_test), read(&c, &first_test), "another seed must give other runs");
    let o = checkup(&["inspect", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = stdout(&o);
    assert_eq!(counts(&t, "test"), [20, 14, 0, 34]);
}

/// The fleet's options are refused, with exit 2 and the flag named, for the other presets and
/// out of range, and nothing is written then.
#[test]
fn fleet_options_are_checked() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x");
    for (args, flag) in [
        (vec!["--preset", "small", "--maker-runs", "8"], "--maker-runs"),
        (vec!["--preset", "paper", "--maker-reference"], "--maker-reference"),
        (vec!["--preset", "small", "--commissioning-weeks", "2"], "--commissioning-weeks"),
        (vec!["--preset", "fleet", "--maker-runs", "1001"], "--maker-runs"),
        (vec!["--preset", "small", "--weeks", "30"], "--weeks"),
        (vec!["--preset", "fleet", "--weeks", "521"], "--weeks"),
        (vec!["--preset", "fleet", "--weeks", "0"], "--weeks"),
        (vec!["--preset", "fleet", "--weeks", "10", "--onset-week", "10"], "--onset-week"),
        (vec!["--preset", "fleet", "--onset-week", "3"], "--commissioning-weeks"),
        (vec!["--preset", "fleet", "--commissioning-weeks", "0"], "--commissioning-weeks"),
    ] {
        let mut a = vec!["simulate", "--out", out.to_str().unwrap()];
        a.extend(args.iter().copied());
        let o = checkup(&a);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(flag), "{args:?}: {}", stderr(&o));
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}
