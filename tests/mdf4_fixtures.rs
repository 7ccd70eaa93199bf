//! checkup's MDF4 reader against files written by asammdf (tools/mdf4_fixtures.py): the
//! channel names, the physical values after every conversion type, the invalidation bits, and
//! the resampled grid the script computes with numpy.

use std::path::{Path, PathBuf};

use checkup::data::mdf4::Mdf4;
use checkup::data::{DataError, ReadOptions, read_columns, read_run};
use serde_json::Value;

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/mdf4")
}

fn expected() -> Value {
    serde_json::from_slice(&std::fs::read(dir().join("expected.json")).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<Option<f64>> {
    v.as_array().unwrap().iter().map(Value::as_f64).collect()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

#[test]
fn values_after_conversion_equal_asammdfs() {
    let exp = expected();
    for file in exp["files"].as_array().unwrap() {
        let path = dir().join(file.as_str().unwrap());
        let bytes = std::fs::read(&path).unwrap();
        let m = Mdf4::parse(&bytes).unwrap();
        let signals = m.signals();
        let names: Vec<&str> = signals.iter().map(|s| s.name.as_str()).collect();
        let want: Vec<&str> = exp["channels"].as_object().unwrap().keys().map(String::as_str).collect();
        let mut sorted = names.clone();
        sorted.sort();
        let mut want_sorted = want.clone();
        want_sorted.sort();
        assert_eq!(sorted, want_sorted, "{file}");
        let refs: Vec<_> = signals.iter().collect();
        let samples = m.decode(&bytes, &refs).unwrap();
        for (s, got) in signals.iter().zip(&samples) {
            let e = &exp["channels"][&s.name];
            let (t, v) = (floats(&e["time"]), floats(&e["values"]));
            assert_eq!(got.time.len(), t.len(), "{file} {}", s.name);
            for i in 0..t.len() {
                assert!(close(got.time[i], t[i].unwrap(), 1e-12), "{file} {} time {i}", s.name);
                match v[i] {
                    None => assert!(got.values[i].is_nan(), "{file} {} [{i}] should be invalid", s.name),
                    Some(x) => {
                        assert!(close(got.values[i], x, 1e-9), "{file} {} [{i}]: {} vs {x}", s.name, got.values[i])
                    }
                }
            }
            let interp = m.groups[s.group].channels[s.channel].default_interpolation();
            assert_eq!(interp.as_str(), e["interpolation"].as_str().unwrap(), "{}", s.name);
        }
        assert!(samples.iter().any(|s| s.values.iter().any(|v| v.is_nan())), "the invalidation bits were read");
    }
}

#[test]
fn the_resampled_grid_equals_the_scripts() {
    let exp = expected();
    let g = &exp["grid"];
    let time = floats(&g["time"]);
    for file in exp["files"].as_array().unwrap() {
        let path = dir().join(file.as_str().unwrap());
        let run =
            read_run(&path, &ReadOptions { sample_rate_hz: g["rate_hz"].as_f64(), ..Default::default() }).unwrap();
        assert_eq!(run.len(), time.len(), "{file}");
        for (a, b) in run.time.iter().zip(&time) {
            assert!(close(*a, b.unwrap(), 1e-12));
        }
        for (c, name) in run.channels.iter().enumerate() {
            let want = floats(&g["values"][name]);
            for (k, (a, b)) in run.column(c).iter().zip(&want).enumerate() {
                assert!(close(*a as f64, b.unwrap(), 1e-6), "{file} {name} [{k}]: {a} vs {b:?}");
            }
        }
    }
    // Without a rate the grid takes the fastest group's (100 Hz here).
    let run = read_run(&dir().join("multirate.mf4"), &ReadOptions::default()).unwrap();
    assert_eq!(run.len(), time.len());
    let cols = read_columns(&dir().join("multirate.mf4")).unwrap();
    assert_eq!(cols[0], "time");
    assert!(cols.contains(&"fast.speed".to_string()) && cols.contains(&"gps.speed".to_string()));
}

#[test]
fn channel_selection_interpolation_and_gap_limit() {
    let path = dir().join("multirate.mf4");
    let opts = ReadOptions {
        channels: Some(vec!["voltage".into(), "accel".into()]),
        interpolation: vec![("voltage".into(), checkup::data::Interpolation::Hold)],
        ..Default::default()
    };
    let run = read_run(&path, &opts).unwrap();
    assert_eq!(run.channels, ["voltage", "accel"]);
    // Held: the 1 Hz voltage is a step function on the grid.
    let v = run.column(0);
    assert_eq!(v[0], v[1]);
    // The 1 Hz battery group is 1 s between samples: a gap limit under it is an error naming it.
    let err = read_run(&path, &ReadOptions { max_gap_s: Some(0.5), ..opts.clone() }).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("multirate.mf4") && msg.contains("`voltage`") && msg.contains("from 0 s to 1 s"), "{msg}");
    let err = read_run(&path, &ReadOptions { channels: Some(vec!["nope".into()]), ..Default::default() }).unwrap_err();
    assert!(matches!(err, DataError::MissingChannel { .. }), "{err}");
}

#[test]
fn truncated_and_corrupted_files_name_block_and_offset() {
    let tmp = tempfile::tempdir().unwrap();
    for file in ["multirate.mf4", "multirate_transposed.mf4"] {
        let bytes = std::fs::read(dir().join(file)).unwrap();
        for cut in [10, 64, 100, bytes.len() / 2, bytes.len() - 8] {
            let p = tmp.path().join("cut.mf4");
            std::fs::write(&p, &bytes[..cut]).unwrap();
            let err = read_run(&p, &ReadOptions::default()).unwrap_err();
            let msg = err.to_string();
            assert!(matches!(err, DataError::Mdf4 { .. }), "{file} cut at {cut}: {msg}");
            assert!(msg.contains("cut.mf4: MDF4 ") && msg.contains(" block at offset "), "{msg}");
        }
    }
    // A corrupted deflate stream is an error of its DZ block.
    let bytes = std::fs::read(dir().join("multirate_deflate.mf4")).unwrap();
    let at = bytes.windows(4).position(|w| w == b"##DZ").unwrap();
    let mut bad = bytes.clone();
    for b in &mut bad[at + 24 + 24 + 4..at + 24 + 24 + 40] {
        *b ^= 0x5a;
    }
    let p = tmp.path().join("bad.mf4");
    std::fs::write(&p, &bad).unwrap();
    let msg = read_run(&p, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains(&format!("DZ block at offset {at}")), "{msg}");
    // MDF 3 is refused as such.
    let mut v3 = bytes.clone();
    v3[28..30].copy_from_slice(&330u16.to_le_bytes());
    std::fs::write(&p, &v3).unwrap();
    let msg = read_run(&p, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("ID block at offset 0") && msg.contains("3.30"), "{msg}");
}

#[test]
fn checkups_own_writer_round_trips() {
    let tmp = tempfile::tempdir().unwrap();
    let time: Vec<f64> = (0..300).map(|i| i as f64 * 0.01).collect();
    let values: Vec<f32> = (0..600).map(|i| (i as f32 * 0.37).sin()).collect();
    let run = checkup::data::Run { source: "x".into(), channels: vec!["a".into(), "b".into()], time, values };
    let p = tmp.path().join("r.mf4");
    checkup::data::write_run(&p, &run).unwrap();
    let back = read_run(&p, &ReadOptions { sample_rate_hz: Some(100.0), ..Default::default() }).unwrap();
    assert_eq!(back.channels, run.channels);
    assert_eq!(back.values, run.values);
    for (a, b) in back.time.iter().zip(&run.time) {
        assert!((a - b).abs() < 1e-12);
    }
}

#[test]
fn unsorted_records_equal_asammdfs() {
    let exp = expected();
    let path = dir().join("unsorted.mf4");
    let bytes = std::fs::read(&path).unwrap();
    let m = Mdf4::parse(&bytes).unwrap();
    let signals = m.signals();
    let refs: Vec<_> = signals.iter().collect();
    let samples = m.decode(&bytes, &refs).unwrap();
    assert_eq!(signals.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["pressure", "state"]);
    for (s, got) in signals.iter().zip(&samples) {
        let e = &exp["unsorted_expected"][&s.name];
        let (t, v) = (floats(&e["time"]), floats(&e["values"]));
        assert_eq!(got.time.len(), t.len());
        for i in 0..t.len() {
            assert!(close(got.time[i], t[i].unwrap(), 1e-12));
            match v[i] {
                None => assert!(got.values[i].is_nan(), "{} [{i}]", s.name),
                Some(x) => assert!(close(got.values[i], x, 1e-12), "{} [{i}]", s.name),
            }
        }
    }
    // A record id no group has is an error of the data group.
    let mut bad = bytes.clone();
    let dt = bad.windows(4).position(|w| w == b"##DT").unwrap();
    bad[dt + 24] = 9;
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("u.mf4");
    std::fs::write(&p, &bad).unwrap();
    let msg = read_run(&p, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("DG block at offset") && msg.contains("record id 9 at byte 0"), "{msg}");
}
