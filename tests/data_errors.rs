//! Every malformed-input case of run files and dataset folders, each with a real file written
//! into a temp dir: the library error names the file and the problem, and `checkup inspect`
//! exits non-zero with the same message.

use std::path::{Path, PathBuf};
use std::process::Command;

use checkup::data::{DataError, ReadOptions, Run, read_run, write_run};
use checkup::dataset::{Dataset, DatasetError, LoadOptions};

fn write(dir: &Path, name: &str, content: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, content).unwrap();
    p
}

/// A valid CSV body: `n` rows at `hz`, channels a and b.
fn csv(n: usize, hz: f64) -> String {
    let mut s = String::from("time,a,b\n");
    for i in 0..n {
        s += &format!("{},{},{}\n", i as f64 / hz, i as f64 * 0.5, 1.0 - i as f64);
    }
    s
}

fn inspect(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_checkup")).arg("inspect").args(args).output().unwrap();
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// Asserts the library error and the CLI both name the file and contain every `needle`.
fn assert_fails(path: &Path, opts: &ReadOptions, cli_extra: &[&str], needles: &[&str]) -> DataError {
    let err = read_run(path, opts).expect_err("must fail");
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "message must name the file: {msg}");
    for n in needles {
        assert!(msg.contains(n), "message must contain `{n}`: {msg}");
    }
    let mut args = vec![path.to_str().unwrap()];
    args.extend_from_slice(cli_extra);
    let (code, stderr) = inspect(&args);
    assert_ne!(code, 0, "CLI must exit non-zero for: {msg}");
    assert!(stderr.contains(&path.display().to_string()), "CLI stderr names the file: {stderr}");
    for n in needles {
        assert!(stderr.contains(n), "CLI stderr must contain `{n}`: {stderr}");
    }
    err
}

#[test]
fn valid_csv_semicolon_tab_and_parquet_read_the_same() {
    let d = tempfile::tempdir().unwrap();
    let body = csv(20, 100.0);
    let comma = write(d.path(), "a.csv", &body);
    let semi = write(d.path(), "b.csv", &body.replace(',', ";"));
    let tab = write(d.path(), "c.tsv", &body.replace(',', "\t"));
    let r = read_run(&comma, &ReadOptions::default()).unwrap();
    assert_eq!(r.channels, vec!["a", "b"]);
    assert_eq!(r.len(), 20);
    assert_eq!(r.row(3), &[1.5, -2.0]);
    assert!((r.sample_rate_hz().unwrap() - 100.0).abs() < 1e-6);
    for p in [&semi, &tab] {
        let o = read_run(p, &ReadOptions::default()).unwrap();
        assert_eq!(
            (o.channels.clone(), o.values.clone(), o.time.clone()),
            (r.channels.clone(), r.values.clone(), r.time.clone())
        );
    }
    let pq = d.path().join("a.parquet");
    write_run(&pq, &r).unwrap();
    let o = read_run(&pq, &ReadOptions::default()).unwrap();
    assert_eq!((o.values, o.time), (r.values.clone(), r.time.clone()));
    // Channel selection reorders.
    let sel =
        read_run(&comma, &ReadOptions { channels: Some(vec!["b".into(), "a".into()]), ..Default::default() }).unwrap();
    assert_eq!(sel.row(3), &[-2.0, 1.5]);
    let (code, _) = inspect(&[comma.to_str().unwrap()]);
    assert_eq!(code, 0);
}

#[test]
fn csv_write_round_trips_exactly() {
    let d = tempfile::tempdir().unwrap();
    let run = Run {
        source: PathBuf::new(),
        channels: vec!["x".into(), "y".into()],
        time: (0..5).map(|i| i as f64 * 0.01).collect(),
        values: vec![0.1, 1e-7, 3.4028e38, -2.5, 1.0 / 3.0, 7.0, 0.0, -0.0, 123456.79, 1e-3],
    };
    let p = d.path().join("r.csv");
    write_run(&p, &run).unwrap();
    let back = read_run(&p, &ReadOptions::default()).unwrap();
    assert_eq!(back.values, run.values);
    assert_eq!(back.time, run.time);
}

#[test]
fn missing_channel() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "r.csv", &csv(10, 100.0));
    let opts = ReadOptions { channels: Some(vec!["a".into(), "zz".into()]), ..Default::default() };
    let e = assert_fails(&p, &opts, &["--channels", "a,zz"], &["channel `zz` is missing"]);
    assert!(matches!(e, DataError::MissingChannel { .. }));
}

#[test]
fn duplicate_column_and_no_time() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "dup.csv", "time,a,a\n0,1,2\n0.01,1,2\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["column `a` appears twice"]);
    let p = write(d.path(), "notime.csv", "t,a\n0,1\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["no `time` column"]);
}

#[test]
fn non_numeric_cell_names_line_and_column() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "r.csv", "time,a,b\n0,1,2\n0.01,1,abc\n0.02,1,2\n");
    let e = assert_fails(&p, &ReadOptions::default(), &[], &["line 3", "column `b`", "`abc` is not a number"]);
    assert!(matches!(e, DataError::NotNumeric { .. }));
    let p = write(d.path(), "empty_cell.csv", "time,a,b\n0,1,2\n0.01,,2\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["line 3", "column `a`"]);
}

#[test]
fn nan_and_inf() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "nan.csv", "time,a,b\n0,1,2\n0.01,NaN,2\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["line 3", "column `a`", "not finite"]);
    let p = write(d.path(), "inf.csv", "time,a,b\n0,1,2\n0.01,1,-inf\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["line 3", "column `b`", "not finite"]);
    let p = write(d.path(), "big.csv", "time,a,b\n0,1,2\n0.01,1,1e300\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["column `b`", "f32 range"]);
}

#[test]
fn empty_header_only_and_truncated() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "empty.csv", "");
    assert_fails(&p, &ReadOptions::default(), &[], &["the file is empty"]);
    let p = write(d.path(), "header.csv", "time,a,b\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["no data rows"]);
    let mut body = csv(10, 100.0);
    body.truncate(body.len() - 4); // cut the last row mid-way
    let p = write(d.path(), "trunc.csv", &body);
    assert_fails(&p, &ReadOptions::default(), &[], &["line 11", "expected 3 fields, found 2"]);
}

#[test]
fn time_axis_not_increasing_gap_and_wrong_rate() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "back.csv", "time,a\n0,1\n0.01,1\n0.005,1\n0.03,1\n");
    assert_fails(&p, &ReadOptions::default(), &[], &["line 4", "does not increase"]);
    let mut s = String::from("time,a\n");
    for i in (0..30).filter(|i| *i != 15 && *i != 16) {
        s += &format!("{},1\n", i as f64 * 0.01);
    }
    let p = write(d.path(), "gap.csv", &s);
    assert_fails(&p, &ReadOptions::default(), &[], &["line 17", "irregular"]);
    let p = write(d.path(), "50hz.csv", &csv(30, 50.0));
    let opts = ReadOptions { sample_rate_hz: Some(100.0), ..Default::default() };
    assert_fails(&p, &opts, &["--sample-rate", "100"], &["50.0000 Hz", "100.0000 Hz"]);
}

#[test]
fn run_shorter_than_window() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "short.csv", &csv(10, 100.0));
    let opts = ReadOptions { min_len: Some(20), ..Default::default() };
    assert_fails(&p, &opts, &["--window", "20"], &["10 time steps", "window of 20"]);
}

#[test]
fn unsupported_extension_and_missing_file() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "r.xlsx", "x");
    assert_fails(&p, &ReadOptions::default(), &[], &["unsupported file type"]);
    let p = d.path().join("nope.csv");
    assert_fails(&p, &ReadOptions::default(), &[], &["cannot read"]);
}

/// A one-row-group Parquet file with `time` (required DOUBLE, 0, 0.01, 0.02) and a column `a`
/// of the given kind, written with the `parquet` crate's column API.
enum ColumnA {
    NullableF64(Vec<Option<f64>>),
    Text(Vec<&'static str>),
    F64(Vec<f64>),
}

fn write_pq(dir: &std::path::Path, name: &str, a: ColumnA) -> std::path::PathBuf {
    use parquet::basic::{LogicalType, Repetition, Type as Physical};
    use parquet::data_type::{ByteArray, ByteArrayType, DoubleType};
    use parquet::file::properties::WriterProperties;
    use parquet::file::writer::SerializedFileWriter;
    use parquet::schema::types::Type;
    use std::sync::Arc;
    let time = Type::primitive_type_builder("time", Physical::DOUBLE).with_repetition(Repetition::REQUIRED);
    let col_a = match &a {
        ColumnA::NullableF64(_) => {
            Type::primitive_type_builder("a", Physical::DOUBLE).with_repetition(Repetition::OPTIONAL)
        }
        ColumnA::Text(_) => Type::primitive_type_builder("a", Physical::BYTE_ARRAY)
            .with_repetition(Repetition::REQUIRED)
            .with_logical_type(Some(LogicalType::String)),
        ColumnA::F64(_) => Type::primitive_type_builder("a", Physical::DOUBLE).with_repetition(Repetition::REQUIRED),
    };
    let schema = Type::group_type_builder("run")
        .with_fields(vec![Arc::new(time.build().unwrap()), Arc::new(col_a.build().unwrap())])
        .build()
        .unwrap();
    let p = dir.join(name);
    let f = std::fs::File::create(&p).unwrap();
    let mut w = SerializedFileWriter::new(f, Arc::new(schema), Arc::new(WriterProperties::builder().build())).unwrap();
    let mut rg = w.next_row_group().unwrap();
    let mut col = rg.next_column().unwrap().unwrap();
    col.typed::<DoubleType>().write_batch(&[0.0, 0.01, 0.02], None, None).unwrap();
    col.close().unwrap();
    let mut col = rg.next_column().unwrap().unwrap();
    match a {
        ColumnA::NullableF64(v) => {
            let defs: Vec<i16> = v.iter().map(|x| i16::from(x.is_some())).collect();
            let vals: Vec<f64> = v.into_iter().flatten().collect();
            col.typed::<DoubleType>().write_batch(&vals, Some(&defs), None).unwrap();
        }
        ColumnA::Text(v) => {
            let vals: Vec<ByteArray> = v.into_iter().map(ByteArray::from).collect();
            col.typed::<ByteArrayType>().write_batch(&vals, None, None).unwrap();
        }
        ColumnA::F64(v) => {
            col.typed::<DoubleType>().write_batch(&v, None, None).unwrap();
        }
    }
    col.close().unwrap();
    rg.close().unwrap();
    w.close().unwrap();
    p
}

#[test]
fn parquet_truncated_null_and_wrong_type() {
    let d = tempfile::tempdir().unwrap();
    let good = read_run(&write(d.path(), "g.csv", &csv(50, 100.0)), &ReadOptions::default()).unwrap();
    let pq = d.path().join("g.parquet");
    write_run(&pq, &good).unwrap();
    let bytes = std::fs::read(&pq).unwrap();
    let cut = d.path().join("cut.parquet");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert_fails(&cut, &ReadOptions::default(), &[], &["not a readable Parquet file"]);
    let empty = d.path().join("empty.parquet");
    std::fs::write(&empty, b"").unwrap();
    assert_fails(&empty, &ReadOptions::default(), &[], &["the file is empty"]);

    let null = write_pq(d.path(), "null.parquet", ColumnA::NullableF64(vec![Some(1.0), None, Some(2.0)]));
    assert_fails(&null, &ReadOptions::default(), &[], &["row 1", "column `a`", "null"]);
    // A nullable column without nulls (what pandas writes) reads.
    let nullable = write_pq(d.path(), "nullable.parquet", ColumnA::NullableF64(vec![Some(1.0), Some(1.5), Some(2.0)]));
    let r = read_run(&nullable, &ReadOptions::default()).unwrap();
    assert_eq!(r.column(0), vec![1.0, 1.5, 2.0]);
    let text = write_pq(d.path(), "text.parquet", ColumnA::Text(vec!["x", "y", "z"]));
    assert_fails(&text, &ReadOptions::default(), &[], &["column `a`", "BYTE_ARRAY (String)"]);
    let nan = write_pq(d.path(), "nan.parquet", ColumnA::F64(vec![1.0, f64::NAN, 2.0]));
    assert_fails(&nan, &ReadOptions::default(), &[], &["row 1", "column `a`", "not finite"]);
}

fn dataset(files: &[(&str, String)], manifest: &str) -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    std::fs::create_dir(d.path().join("runs")).unwrap();
    for (name, body) in files {
        write(d.path(), name, body);
    }
    write(d.path(), "manifest.csv", manifest);
    d
}

#[test]
fn dataset_loads_and_counts() {
    let d = dataset(
        &[("runs/a.csv", csv(30, 100.0)), ("runs/b.csv", csv(40, 100.0)), ("runs/c.csv", csv(30, 100.0))],
        "path,split,label,group\nruns/a.csv,train,normal,g1\nruns/b.csv,test,anomalous,g2\nruns/c.csv,test,normal,g1\n",
    );
    let ds = Dataset::load(d.path(), &LoadOptions::default()).unwrap();
    assert_eq!(ds.runs.len(), 3);
    assert_eq!(ds.channels, vec!["a", "b"]);
    assert_eq!(ds.entries[1].group(), Some("g2"));
    assert_eq!(ds.indices(checkup::dataset::Split::Test), vec![1, 2]);
    let out = Command::new(env!("CARGO_BIN_EXE_checkup")).arg("inspect").arg(d.path()).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("3 runs"), "{text}");
    assert!(
        text.lines().any(|l| l.starts_with("test")
            && l.split_whitespace().take(5).collect::<Vec<_>>() == ["test", "1", "1", "0", "2"]),
        "{text}"
    );
}

#[test]
fn dataset_reports_all_bad_files_at_once() {
    let d = dataset(
        &[
            ("runs/ok.csv", csv(30, 100.0)),
            ("runs/nan.csv", "time,a,b\n0,1,2\n0.01,nan,2\n".into()),
            ("runs/short.csv", csv(5, 100.0)),
            ("runs/rate.csv", csv(30, 50.0)),
            ("runs/nochan.csv", "time,a\n0,1\n0.01,1\n".into()),
        ],
        "path,split,label\nruns/ok.csv,train,normal\nruns/nan.csv,val,normal\nruns/short.csv,val,anomalous\n\
         runs/rate.csv,test,normal\nruns/nochan.csv,test,normal\nruns/missing.csv,test,normal\n",
    );
    let err = Dataset::load(
        d.path(),
        &LoadOptions { read: ReadOptions { min_len: Some(10), ..Default::default() }, ..Default::default() },
    )
    .unwrap_err();
    let msg = err.to_string();
    match &err {
        DatasetError::BadRuns { errors, .. } => assert_eq!(errors.len(), 5, "{msg}"),
        other => panic!("unexpected {other}"),
    }
    for needle in [
        "nan.csv, line 3",
        "short.csv: the run has 5",
        "rate.csv: sample rate 50.0000",
        "nochan.csv: channel `b` is missing",
        "missing.csv: cannot read",
    ] {
        assert!(msg.contains(needle), "`{needle}` missing from:\n{msg}");
    }
    let (code, stderr) = inspect(&[d.path().to_str().unwrap(), "--window", "10"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("5 bad run file(s)"), "{stderr}");
}

#[test]
fn manifest_errors_name_line_and_column() {
    let cases = [
        ("path,split\nruns/a.csv,train\n", "line 1: missing column `label`"),
        ("path,split,label\nruns/a.csv,training,normal\n", "line 2: column `split`: unknown split `training`"),
        ("path,split,label\nruns/a.csv,train,ok\n", "line 2: column `label`: unknown label `ok`"),
        (
            "path,split,label\nruns/a.csv,train,normal\nruns/a.csv,test,normal\n",
            "line 3: run `runs/a.csv` is listed twice",
        ),
        ("path,split,label\n", "lists no runs"),
        ("path,split,label\n,train,normal\n", "line 2: column `path` is empty"),
    ];
    for (manifest, needle) in cases {
        let d = dataset(&[("runs/a.csv", csv(30, 100.0))], manifest);
        let msg = Dataset::load(d.path(), &LoadOptions::default()).unwrap_err().to_string();
        assert!(msg.contains("manifest.csv"), "{msg}");
        assert!(msg.contains(needle), "`{needle}` missing from: {msg}");
        let (code, stderr) = inspect(&[d.path().to_str().unwrap()]);
        assert_ne!(code, 0);
        assert!(stderr.contains(needle), "{stderr}");
    }
    let d = tempfile::tempdir().unwrap();
    let msg = Dataset::load(d.path(), &LoadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("not a dataset folder"), "{msg}");
}

/// Files written by an independent writer (pyarrow, `tools/parquet_fixtures.py`): snappy with
/// dictionary encoding, nullable columns and row groups of 7 rows; zstd with data page v2. Both
/// read to exactly the values of their CSV twin, for float32, int64, uint16, int8 and uint32
/// (above 2^31) columns.
#[test]
fn parquet_written_by_pyarrow_reads_as_its_csv_twin() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let want = read_run(&dir.join("pyarrow_run.csv"), &ReadOptions::default()).unwrap();
    assert_eq!(want.channels, ["a", "b", "c", "d", "e"]);
    assert_eq!(want.len(), 20);
    for name in ["pyarrow_run.parquet", "pyarrow_run_zstd_v2.parquet"] {
        let got = read_run(&dir.join(name), &ReadOptions::default()).unwrap();
        assert_eq!(got.channels, want.channels, "{name}");
        assert_eq!(got.time, want.time, "{name}");
        assert_eq!(got.values, want.values, "{name}");
    }
}
