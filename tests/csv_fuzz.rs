//! Property test (the CSV fuzz target; the other readers' are in `fuzz.rs`): the CSV reader never
//! panics, whatever the bytes, and anything it accepts satisfies the run invariants.

use checkup::data::{ReadOptions, read_run};
use proptest::prelude::*;

fn check(bytes: &[u8]) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("r.csv");
    std::fs::write(&p, bytes).unwrap();
    for opts in [
        ReadOptions::default(),
        ReadOptions {
            channels: Some(vec!["a".into()]),
            sample_rate_hz: Some(100.0),
            min_len: Some(2),
            ..Default::default()
        },
    ] {
        if let Ok(run) = read_run(&p, &opts) {
            assert_eq!(run.values.len(), run.len() * run.n_channels());
            assert!(run.values.iter().all(|v| v.is_finite()));
            assert!(run.time.windows(2).all(|w| w[1] > w[0]));
        }
    }
}

proptest! {
    // Seeded, no regression files in the tree; PROPTEST_CASES / PROPTEST_RNG_SEED override both
    // (tools/fuzz.sh does, for long runs).
    #![proptest_config(ProptestConfig {
        cases: 400,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x00c5_7f22),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        check(&bytes);
    }

    /// Bytes biased towards CSV structure, so the parser gets past the header.
    #[test]
    fn csv_like_text_never_panics(
        body in proptest::collection::vec(prop_oneof![
            Just(","), Just(";"), Just("\t"), Just("\n"), Just("\r\n"), Just("\""), Just("time"), Just("a"),
            Just("0"), Just("1"), Just("0.01"), Just("-"), Just("e"), Just("nan"), Just("inf"), Just("."), Just(" "),
            Just("\u{feff}"), Just("\u{0}"),
        ], 0..120)
    ) {
        let mut s = String::from("time,a\n");
        s.extend(body);
        check(s.as_bytes());
    }
}
