//! Fuzz targets on stable Rust (proptest) for every reader of outside bytes besides CSV (which is
//! in `csv_fuzz.rs`): Parquet, MDF4, the manifest, the configuration (file text and `--set`), and the
//! model bundle. Each must end in `Ok` or an error, never a panic, and whatever it accepts must
//! satisfy its invariants.
//!
//! The bundle target is structure-aware: it mutates the header's JSON fields and the tensor
//! sections' safetensors headers and lengths, then recomputes the section lengths and the
//! checksum, so mutations get past the integrity check to the validation behind it; an accepted
//! bundle is then used to score a run.
//!
//! `cargo test` runs a short, seeded run of each (`PROPTEST_CASES` and `PROPTEST_RNG_SEED`
//! override both); `tools/fuzz.sh` runs each for a time budget.

use std::path::Path;
use std::sync::OnceLock;

use checkup::bundle::{Bundle, BundleHeader, MemberHeader, MemberTensors, Provenance};
use checkup::calibration::ReferenceScores;
use checkup::channel_info::ChannelTable;
use checkup::config::{Config, KEYS};
use checkup::data::{ReadOptions, Run, read_run, write_run};
use checkup::dataset::Manifest;
use checkup::detector::Detector;
use checkup::knn::KnnReference;
use checkup::model::{GruVae, GruVaeConfig};
use checkup::scaler::StandardScaler;
use checkup::statistics::{RunMoments, StatisticsReference};
use proptest::prelude::*;
use proptest::test_runner::{Config as PtConfig, RngSeed};
use serde_json::Value;
use sha2::{Digest, Sha256};

/// A fixed seed and `cases` cases (both overridable by proptest's environment variables), and no
/// regression files written into the tree.
fn config(cases: u32) -> PtConfig {
    PtConfig { cases, rng_seed: RngSeed::Fixed(0x00c4_ec6b), failure_persistence: None, ..PtConfig::default() }
}

// ---------------------------------------------------------------------------------------------
// Parquet

const CHANNELS: [&str; 3] = ["a", "b", "c"];

fn sample_run(len: usize) -> Run {
    let time: Vec<f64> = (0..len).map(|i| i as f64 * 0.1).collect();
    let values = (0..len * 3).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.02).collect();
    Run { source: "x".into(), channels: CHANNELS.iter().map(|s| s.to_string()).collect(), time, values }
}

/// A valid Parquet run file's bytes.
fn parquet_bytes() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.parquet");
        write_run(&p, &sample_run(50)).unwrap();
        std::fs::read(p).unwrap()
    })
}

fn check_run_file(path: &Path) {
    for opts in [
        ReadOptions::default(),
        ReadOptions {
            channels: Some(vec!["b".into(), "a".into()]),
            sample_rate_hz: Some(10.0),
            min_len: Some(5),
            ..Default::default()
        },
    ] {
        if let Ok(run) = read_run(path, &opts) {
            assert_eq!(run.values.len(), run.len() * run.n_channels());
            assert!(run.values.iter().all(|v| v.is_finite()));
            assert!(run.time.windows(2).all(|w| w[1] > w[0]));
        }
    }
}

/// One edit of a byte string.
#[derive(Debug, Clone)]
enum ByteEdit {
    Set(usize, u8),
    Truncate(usize),
    Insert(usize, Vec<u8>),
    Remove(usize, usize),
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    prop_oneof![
        4 => (any::<usize>(), any::<u8>()).prop_map(|(i, b)| ByteEdit::Set(i, b)),
        1 => any::<usize>().prop_map(ByteEdit::Truncate),
        1 => (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| ByteEdit::Insert(i, v)),
        1 => (any::<usize>(), 1usize..64).prop_map(|(i, n)| ByteEdit::Remove(i, n)),
    ]
}

fn apply(bytes: &mut Vec<u8>, edit: &ByteEdit) {
    if bytes.is_empty() {
        return;
    }
    let n = bytes.len();
    match edit {
        ByteEdit::Set(i, b) => bytes[i % n] = *b,
        ByteEdit::Truncate(i) => bytes.truncate(i % n),
        ByteEdit::Insert(i, v) => {
            let at = i % n;
            bytes.splice(at..at, v.iter().copied());
        }
        ByteEdit::Remove(i, k) => {
            let at = i % n;
            bytes.drain(at..(at + k).min(n));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Manifest

fn manifest_cell() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("runs/a.csv".to_string()),
        Just("./runs/a.csv".to_string()),
        Just("runs/../runs/a.csv".to_string()),
        Just("runs//a.csv".to_string()),
        Just("../a.csv".to_string()),
        Just("/etc/passwd".to_string()),
        Just("runs/b.csv".to_string()),
        Just(".".to_string()),
        Just("..".to_string()),
        Just(String::new()),
        Just("train".to_string()),
        Just("test".to_string()),
        Just("knn".to_string()),
        Just("normal".to_string()),
        Just("anomalous".to_string()),
        Just("\"q,uoted\"".to_string()),
        Just("\u{feff}".to_string()),
        "[a-z./]{0,12}",
    ]
}

// ---------------------------------------------------------------------------------------------
// Configuration

fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("0".to_string()),
        Just("1".to_string()),
        Just("-1".to_string()),
        Just("20".to_string()),
        Just("4096".to_string()),
        Just("1125899906842624".to_string()),
        Just("9223372036854775807".to_string()),
        Just("-9223372036854775808".to_string()),
        Just("1e400".to_string()),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-0.0".to_string()),
        Just("0.5".to_string()),
        Just("1e-300".to_string()),
        Just("true".to_string()),
        Just("\"stateful\"".to_string()),
        Just("\"fpr:0.05\"".to_string()),
        Just("\"fpr:nan\"".to_string()),
        Just("[\"a\", \"a\"]".to_string()),
        Just("[]".to_string()),
        Just("{}".to_string()),
        "[a-z0-9:._-]{0,10}",
    ]
}

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        9 => (0..KEYS.len()).prop_map(|i| format!("{}.{}", KEYS[i].section, KEYS[i].key)),
        1 => "[a-z._]{0,16}",
    ]
}

// ---------------------------------------------------------------------------------------------
// Bundle

fn base_bundle() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let shape = GruVaeConfig { features: 3, hidden: 4, latent: 2, layers: 1 };
        let model = GruVae::new(shape, 7).unwrap();
        let run = sample_run(40);
        let scaler = StandardScaler::fit([&run.values[..]], 3).unwrap();
        let reference = KnnReference::new((0..20).map(|i| i as f32 * 0.1).collect(), vec![0.25; 30], 2, 3).unwrap();
        let mut config = Config::default();
        config.model.window = 5;
        config.model.hidden = 4;
        config.model.latent = 2;
        config.score.k = 3;
        config.train.threads = 1;
        let header = BundleHeader {
            config,
            model: shape,
            channels: CHANNELS.iter().map(|s| s.to_string()).collect(),
            sample_rate_hz: 10.0,
            scaler,
            threshold: None,
            phases: vec![],
            provenance: Provenance {
                manifest_sha256: String::new(),
                dataset: "fuzz".into(),
                seed: 1,
                crate_version: "0".into(),
                trained_at_unix: 0,
                training_seconds: 0.0,
                interrupted: false,
                reference_split: "knn".into(),
                threads: 1,
                inference_arithmetic: None,
            },
            channel_info: ChannelTable::default(),
            calibration: ReferenceScores::new(vec!["r".into()], &[vec![0.5, 1.0, 2.0]], &[vec![0.1, 0.2, 0.3]]),
            // Whole-run statistics, so the mutations reach them too.
            statistics: StatisticsReference::fit(
                &[RunMoments::of(&run.values, 3), RunMoments::of(&run.values[..60], 3)],
                checkup::statistics::StatisticsSpread::Mad,
            ),
            // A second ensemble member, so the mutations reach the member sections too.
            members: vec![MemberHeader {
                seed: 2,
                phases: vec![],
                calibration: ReferenceScores::new(vec!["r".into()], &[vec![0.4, 1.1, 2.5]], &[vec![0.1, 0.3, 0.2]]),
            }],
        };
        let more = vec![MemberTensors {
            model: GruVae::new(shape, 8).unwrap(),
            reference: KnnReference::new((0..20).map(|i| i as f32 * 0.2).collect(), vec![0.5; 30], 2, 3).unwrap(),
        }];
        let b = Bundle { header, model, reference, more };
        let bytes = b.to_bytes();
        Bundle::from_bytes(&bytes, "base").expect("the base bundle is valid");
        bytes
    })
}

/// The three sections of bundle bytes (header JSON, weights, reference).
fn sections(bytes: &[u8]) -> [Vec<u8>; 3] {
    let mut pos = 12;
    let mut out: [Vec<u8>; 3] = Default::default();
    for s in &mut out {
        let len = u64::from_le_bytes(bytes[pos..pos + 8].try_into().unwrap()) as usize;
        *s = bytes[pos + 8..pos + 8 + len].to_vec();
        pos += 8 + len;
    }
    out
}

/// Bundle bytes from sections, lengths and checksum recomputed.
fn assemble(sections: &[Vec<u8>; 3]) -> Vec<u8> {
    let mut out = base_bundle()[..12].to_vec();
    for s in sections {
        out.extend_from_slice(&(s.len() as u64).to_le_bytes());
        out.extend_from_slice(s);
    }
    let sum = Sha256::digest(&out);
    out.extend_from_slice(&sum);
    out
}

/// Paths (JSON pointers) to every value in `v`.
fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                pointers(x, format!("{at}/{k}"), out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                pointers(x, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
    out.push(at);
}

fn json_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::from(0)),
        Just(Value::from(1)),
        Just(Value::from(2)),
        Just(Value::from(3)),
        Just(Value::from(-1)),
        Just(Value::from(4096)),
        Just(Value::from(4097)),
        Just(Value::from(1_000_000_000u64)),
        Just(Value::from(1u64 << 32)),
        Just(Value::from(1u64 << 62)),
        Just(Value::from(u64::MAX)),
        Just(Value::from(1.5)),
        Just(Value::from(-0.0)),
        Just(Value::from(1e308)),
        Just(Value::from(1e-320)),
        Just(Value::from("x")),
        Just(Value::from("stateful")),
        Just(Value::Null),
        Just(Value::from(true)),
        Just(Value::Array(vec![])),
        Just(serde_json::json!([1, 2])),
        Just(serde_json::json!([0.5, 0.5, 0.5, 0.5])),
        Just(serde_json::json!({})),
    ]
}

/// One structure-aware edit of a bundle.
#[derive(Debug, Clone)]
enum BundleEdit {
    /// Set the header value at pointer index `.0` (mod the count) to `.1`.
    Set(usize, Value),
    /// Remove the value at that pointer from its object or array.
    Remove(usize),
    /// Append a copy of an array's first element (an array longer than it should be).
    Grow(usize),
    /// In section 1 (weights) or 2 (reference), set a number inside the safetensors header (a
    /// shape or data offset) to `.2`.
    TensorNumber(bool, usize, u64),
    /// In a tensor section, set a tensor's dtype.
    TensorDtype(bool, usize, &'static str),
    /// An edit of a tensor section's raw bytes.
    TensorBytes(bool, ByteEdit),
}

fn bundle_edit() -> impl Strategy<Value = BundleEdit> {
    let number =
        prop_oneof![0u64..8, Just(4096), Just(1 << 31), Just(1 << 62), Just(u64::MAX), any::<u64>(), 0u64..2000];
    prop_oneof![
        6 => (any::<usize>(), json_value()).prop_map(|(i, v)| BundleEdit::Set(i, v)),
        2 => any::<usize>().prop_map(BundleEdit::Remove),
        2 => any::<usize>().prop_map(BundleEdit::Grow),
        3 => (any::<bool>(), any::<usize>(), number).prop_map(|(w, i, n)| BundleEdit::TensorNumber(w, i, n)),
        1 => (any::<bool>(), any::<usize>(), prop_oneof![Just("F32"), Just("F16"), Just("I64"), Just("U8"), Just("F64")])
            .prop_map(|(w, i, d)| BundleEdit::TensorDtype(w, i, d)),
        1 => (any::<bool>(), byte_edit()).prop_map(|(w, e)| BundleEdit::TensorBytes(w, e)),
    ]
}

/// A safetensors section as (header JSON, data).
fn split_tensors(s: &[u8]) -> Option<(Value, Vec<u8>)> {
    let n = u64::from_le_bytes(s.get(..8)?.try_into().ok()?) as usize;
    let json = serde_json::from_slice(s.get(8..8 + n)?).ok()?;
    Some((json, s[8 + n..].to_vec()))
}

fn join_tensors(json: &Value, data: &[u8]) -> Vec<u8> {
    let j = serde_json::to_vec(json).unwrap();
    let mut out = (j.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&j);
    out.extend_from_slice(data);
    out
}

fn edit_bundle(secs: &mut [Vec<u8>; 3], edit: &BundleEdit) {
    let header = || -> Value { serde_json::from_slice(&secs[0]).unwrap_or(Value::Null) };
    let put_header = |h: &Value, secs: &mut [Vec<u8>; 3]| secs[0] = serde_json::to_vec(h).unwrap();
    let pick = |h: &Value, i: usize| {
        let mut ps = Vec::new();
        pointers(h, String::new(), &mut ps);
        ps.retain(|p| !p.is_empty());
        (!ps.is_empty()).then(|| ps[i % ps.len()].clone())
    };
    match edit {
        BundleEdit::Set(i, v) => {
            let mut h = header();
            if let Some(p) = pick(&h, *i)
                && let Some(slot) = h.pointer_mut(&p)
            {
                *slot = v.clone();
            }
            put_header(&h, secs);
        }
        BundleEdit::Remove(i) | BundleEdit::Grow(i) => {
            let mut h = header();
            if let Some(p) = pick(&h, *i) {
                let (parent, last) = p.rsplit_once('/').unwrap();
                let grow = matches!(edit, BundleEdit::Grow(_));
                if grow {
                    if let Some(Value::Array(a)) = h.pointer_mut(&p)
                        && let Some(first) = a.first().cloned()
                    {
                        a.push(first);
                    }
                } else {
                    match h.pointer_mut(parent) {
                        Some(Value::Object(m)) => {
                            m.remove(last);
                        }
                        Some(Value::Array(a)) => {
                            if let Ok(k) = last.parse::<usize>()
                                && k < a.len()
                            {
                                a.remove(k);
                            }
                        }
                        _ => {}
                    }
                }
            }
            put_header(&h, secs);
        }
        BundleEdit::TensorNumber(w, i, _) | BundleEdit::TensorDtype(w, i, _) => {
            let s = if *w { 1 } else { 2 };
            let Some((mut json, data)) = split_tensors(&secs[s]) else { return };
            let mut ps = Vec::new();
            pointers(&json, String::new(), &mut ps);
            let want_number = matches!(edit, BundleEdit::TensorNumber(..));
            ps.retain(|p| {
                let v = json.pointer(p);
                if want_number { v.is_some_and(Value::is_u64) } else { p.ends_with("/dtype") }
            });
            if ps.is_empty() {
                return;
            }
            let p = ps[i % ps.len()].clone();
            if let Some(slot) = json.pointer_mut(&p) {
                *slot = match edit {
                    BundleEdit::TensorDtype(_, _, d) => Value::from(*d),
                    BundleEdit::TensorNumber(_, _, n) => Value::from(*n),
                    _ => unreachable!("only tensor edits reach here"),
                };
            }
            secs[s] = join_tensors(&json, &data);
        }
        BundleEdit::TensorBytes(w, e) => apply(&mut secs[if *w { 1 } else { 2 }], e),
    }
}

/// Whatever a mutated bundle does: an error, or a detector that scores a run without panicking.
fn check_bundle(bytes: &[u8]) {
    let Ok(bundle) = Bundle::from_bytes(bytes, "fuzz.checkup") else { return };
    let f = bundle.header.channels.len();
    assert_eq!(bundle.header.model.features, f);
    assert_eq!(bundle.header.scaler.scale.len(), f);
    assert_eq!(bundle.reference.channels(), f);
    assert_eq!(bundle.reference.latent_dim(), bundle.header.model.latent);
    let Ok(det) = Detector::from_bundle(bundle) else { return };
    let window = det.config().model.window;
    let mut run = sample_run(window.clamp(1, 200) + 3);
    run.channels = det.channels().to_vec();
    run.values = (0..run.len() * f).map(|i| ((i * 13 % 29) as f32 - 14.0) * 0.1).collect();
    if let Ok(a) = det.analyze(&run) {
        assert!(a.score.s_sample.is_finite(), "an accepted bundle scored {}", a.score.s_sample);
    }
}

/// Found by the Parquet target (seed 1): one byte of the footer made a column chunk's offset
/// negative, and the `parquet` crate asserted on it while reading. Now an error naming the file.
/// Which byte does it depends on the writer's layout, so every footer byte is tried with a few
/// values that set a varint's high bits: at least one edit must hit a chunk offset, and every
/// edit must give a result, never a panic.
#[test]
fn a_negative_column_chunk_offset_is_an_error() {
    let bytes = parquet_bytes().to_vec();
    let n = bytes.len();
    let footer_len = u32::from_le_bytes(bytes[n - 8..n - 4].try_into().unwrap()) as usize;
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("r.parquet");
    let mut outside = 0;
    for pos in n - 8 - footer_len..n - 8 {
        for v in [0x9b_u8, 0xff, 0x81] {
            let mut b = bytes.clone();
            b[pos] = v;
            std::fs::write(&p, &b).unwrap();
            if let Err(e) = read_run(&p, &ReadOptions::default()) {
                let e = e.to_string();
                if e.contains("outside the file") {
                    assert!(e.contains("r.parquet: not a readable Parquet file"), "{e}");
                    outside += 1;
                }
            }
        }
    }
    assert!(outside > 0, "no footer edit made a column chunk's range leave the file");
}

// ---------------------------------------------------------------------------------------------
// MDF4

/// The asammdf fixtures: uncompressed (mutations reach records, conversions and links) and
/// transposed-deflate in DL lists (mutations reach the DZ and DL blocks).
fn mdf4_bytes(which: usize) -> &'static [u8] {
    static BYTES: OnceLock<[Vec<u8>; 2]> = OnceLock::new();
    let files = BYTES.get_or_init(|| {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mdf4");
        ["multirate.mf4", "multirate_transposed.mf4"].map(|f| std::fs::read(dir.join(f)).unwrap())
    });
    &files[which % 2]
}

fn check_mdf4_file(path: &Path) {
    check_run_file(path);
    let opts =
        ReadOptions { channels: Some(vec!["mode".into(), "accel".into()]), max_gap_s: Some(0.5), ..Default::default() };
    for opts in [opts, ReadOptions { sample_rate_hz: Some(20.0), ..Default::default() }] {
        match read_run(path, &opts) {
            Ok(run) => {
                assert_eq!(run.values.len(), run.len() * run.n_channels());
                assert!(run.values.iter().all(|v| v.is_finite()));
                assert!(run.time.windows(2).all(|w| w[1] > w[0]));
            }
            Err(e) => assert!(e.to_string().contains("r.mf4"), "the error names the file: {e}"),
        }
    }
    let _ = checkup::data::read_columns(path);
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn mdf4_mutations_never_panic(which in 0usize..2, edits in proptest::collection::vec(byte_edit(), 1..6)) {
        let mut bytes = mdf4_bytes(which).to_vec();
        for e in &edits {
            apply(&mut bytes, e);
        }
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.mf4");
        std::fs::write(&p, &bytes).unwrap();
        check_mdf4_file(&p);
    }

    #[test]
    fn parquet_mutations_never_panic(edits in proptest::collection::vec(byte_edit(), 1..6)) {
        let mut bytes = parquet_bytes().to_vec();
        for e in &edits {
            apply(&mut bytes, e);
        }
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.parquet");
        std::fs::write(&p, &bytes).unwrap();
        check_run_file(&p);
    }

    #[test]
    fn manifests_never_panic_and_accepted_paths_stay_inside(
        rows in proptest::collection::vec(proptest::collection::vec(manifest_cell(), 0..5), 0..8),
        header in prop_oneof![Just("path,split,label"), Just("path,split,label,group"), Just("split,path"), Just("")],
    ) {
        let d = tempfile::tempdir().unwrap();
        let mut text = format!("{header}\n");
        for r in &rows {
            text += &r.join(",");
            text.push('\n');
        }
        std::fs::write(d.path().join("manifest.csv"), &text).unwrap();
        if let Ok(m) = Manifest::read(d.path()) {
            let mut seen = std::collections::HashSet::new();
            for e in &m.entries {
                assert!(!e.path.starts_with('/') && !e.path.is_empty(), "{}", e.path);
                let norm: Vec<&str> = e.path.split('/').filter(|c| !c.is_empty() && *c != ".").collect();
                assert!(norm.first() != Some(&".."), "{}", e.path);
                assert!(seen.insert(norm.join("/")), "a duplicate was accepted: {}", e.path);
            }
        }
    }

}

proptest! {
    #![proptest_config(config(512))]

    #[test]
    fn config_text_and_overrides_never_panic(
        lines in proptest::collection::vec((key(), toml_value()), 0..8),
        sets in proptest::collection::vec((key(), toml_value(), prop_oneof![Just("="), Just(""), Just("==")]), 0..4),
    ) {
        let mut text = String::new();
        for (k, v) in &lines {
            let (section, key) = k.split_once('.').unwrap_or(("", k));
            text += &format!("[{section}]\n{key} = {v}\n");
        }
        let overrides: Vec<String> = sets.iter().map(|(k, v, eq)| format!("{k}{eq}{v}")).collect();
        let results = [Config::from_toml_str(&text, "fuzz.toml"), Config::default().with_overrides(&overrides)];
        // Whatever passes the check is within every resource limit.
        for c in results.into_iter().flatten() {
            c.model_shape(3).validate().unwrap();
            assert!((1..=checkup::config::MAX_WINDOW).contains(&c.model.window));
            assert!((1..=checkup::config::MAX_BATCH).contains(&c.train.batch));
            assert!(c.train.threads <= checkup::config::MAX_THREADS);
        }
    }

}

proptest! {
    #![proptest_config(config(1024))]

    #[test]
    fn mutated_bundles_never_panic(edits in proptest::collection::vec(bundle_edit(), 1..4)) {
        let mut secs = sections(base_bundle());
        for e in &edits {
            edit_bundle(&mut secs, e);
        }
        check_bundle(&assemble(&secs));
    }
}
