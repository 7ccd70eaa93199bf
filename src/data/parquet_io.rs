//! Parquet run files: the same columns as CSV (`time` plus one per channel), any numeric type.
//!
//! Read and written with the `parquet` crate's column API (no Arrow: the Arrow layer was a
//! quarter of checkup's cold build for row tables this simple). Every column must be a
//! top-level, non-repeated column of a number type: DOUBLE, FLOAT, or INT32/INT64 plain or
//! with an integer logical type (signed or unsigned, any width); strings, dates, timestamps,
//! decimals and nested columns are an error naming the column and its type.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use parquet::basic::{ConvertedType, LogicalType, Repetition, Type as PhysicalType};
use parquet::column::reader::ColumnReader;
use parquet::data_type::{DoubleType, FloatType};
use parquet::file::metadata::ParquetMetaData;
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, RowGroupReader, SerializedFileReader};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{ColumnDescriptor, Type};

use super::{DataError, Location, RawTable, Run, TIME_COLUMN, select_columns};

fn pq_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> DataError + '_ {
    move |e| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() }
}

/// How a column's stored values become numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    F64,
    F32,
    I32 { unsigned: bool },
    I64 { unsigned: bool },
}

/// The number kind of a column, or a description of its type for the error.
fn kind_of(c: &ColumnDescriptor) -> Result<Kind, String> {
    let logical = c.logical_type_ref();
    let converted = c.converted_type();
    let describe = || match logical {
        Some(l) => format!("{} ({l:?})", c.physical_type()),
        None if converted != ConvertedType::NONE => format!("{} ({converted})", c.physical_type()),
        None => c.physical_type().to_string(),
    };
    let unsigned = match (logical, converted) {
        (Some(LogicalType::Integer(t)), _) => Some(!t.is_signed),
        (
            None,
            ConvertedType::NONE
            | ConvertedType::INT_8
            | ConvertedType::INT_16
            | ConvertedType::INT_32
            | ConvertedType::INT_64,
        ) => Some(false),
        (None, ConvertedType::UINT_8 | ConvertedType::UINT_16 | ConvertedType::UINT_32 | ConvertedType::UINT_64) => {
            Some(true)
        }
        _ => None,
    };
    match (c.physical_type(), logical, converted) {
        (PhysicalType::DOUBLE, None, ConvertedType::NONE) => Ok(Kind::F64),
        (PhysicalType::FLOAT, None, ConvertedType::NONE) => Ok(Kind::F32),
        (PhysicalType::INT32, ..) => unsigned.map(|u| Kind::I32 { unsigned: u }).ok_or_else(describe),
        (PhysicalType::INT64, ..) => unsigned.map(|u| Kind::I64 { unsigned: u }).ok_or_else(describe),
        _ => Err(describe()),
    }
}

/// Opens a run file: the reader (its metadata read and checked) and the column names.
fn open(path: &Path) -> Result<(SerializedFileReader<File>, Vec<String>), DataError> {
    let file =
        crate::fsutil::open_regular(path).map_err(|source| DataError::Io { path: path.to_path_buf(), source })?;
    let file_len = file.metadata().map_err(|source| DataError::Io { path: path.to_path_buf(), source })?.len();
    if file_len == 0 {
        return Err(DataError::Empty { path: path.to_path_buf() });
    }
    let reader = SerializedFileReader::new(file).map_err(pq_err(path))?;
    check_column_chunks(path, reader.metadata(), file_len)?;
    let root = reader.metadata().file_metadata().schema_descr().root_schema();
    let header: Vec<String> = root.get_fields().iter().map(|f| f.name().to_string()).collect();
    Ok((reader, header))
}

/// Every column chunk's byte range must lie inside the file: the `parquet` crate asserts (panics
/// on) a negative one when it reads the chunk.
fn check_column_chunks(path: &Path, meta: &ParquetMetaData, file_len: u64) -> Result<(), DataError> {
    for (g, rg) in meta.row_groups().iter().enumerate() {
        for c in rg.columns() {
            let start = c.dictionary_page_offset().unwrap_or(c.data_page_offset());
            let inside = u64::try_from(start)
                .ok()
                .zip(u64::try_from(c.compressed_size()).ok())
                .and_then(|(s, l)| s.checked_add(l))
                .is_some_and(|end| end <= file_len);
            if !inside {
                return Err(DataError::Parquet {
                    path: path.to_path_buf(),
                    message: format!(
                        "row group {g}, column `{}`: its byte range (start {start}, {} bytes) is outside the file",
                        c.column_path(),
                        c.compressed_size()
                    ),
                });
            }
        }
    }
    Ok(())
}

/// The column names of a run file, from its metadata alone.
pub(crate) fn read_header(path: &Path) -> Result<Vec<String>, DataError> {
    open(path).map(|(_, header)| header)
}

/// Reads a Parquet run file. The `parquet` crate can still panic on corrupt metadata that
/// [`check_column_chunks`] does not catch: such a panic is this file's error, not the process's.
pub(crate) fn read_parquet(path: &Path, wanted: Option<&[String]>) -> Result<RawTable, DataError> {
    std::panic::catch_unwind(|| read_parquet_unguarded(path, wanted)).unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown".into());
        Err(DataError::Parquet {
            path: path.to_path_buf(),
            message: format!("corrupt file (the reader failed: {why})"),
        })
    })
}

/// Reads all `n_rows` values of leaf column `c` of one row group with the typed reader `$r` and
/// converts them with `$conv`, checking that no value is null.
macro_rules! read_typed {
    ($r:expr, $n_rows:expr, $max_def:expr, $conv:expr) => {{
        let mut r = $r;
        let mut values = Vec::with_capacity($n_rows);
        let mut defs: Vec<i16> = Vec::new();
        let mut records = 0usize;
        while records < $n_rows {
            let mut chunk = Vec::new();
            let mut chunk_defs = Vec::new();
            let (n, _, _) =
                r.read_records($n_rows - records, ($max_def > 0).then_some(&mut chunk_defs), None, &mut chunk)?;
            if n == 0 {
                break;
            }
            records += n;
            values.extend(chunk.into_iter().map($conv));
            defs.extend(chunk_defs);
        }
        (records, values, defs)
    }};
}

/// One leaf column of one row group as f64 `[n_rows]`, nulls and short columns as errors.
fn read_column(
    path: &Path,
    rg: &dyn RowGroupReader,
    c: usize,
    kind: Kind,
    row0: usize,
    out: &mut Vec<f64>,
) -> Result<(), DataError> {
    let descr = rg.metadata().column(c).column_descr_ptr();
    let name = descr.name().to_string();
    let n_rows = usize::try_from(rg.metadata().num_rows()).unwrap_or(0);
    let max_def = descr.max_def_level();
    let read = || -> parquet::errors::Result<(usize, Vec<f64>, Vec<i16>)> {
        Ok(match (rg.get_column_reader(c)?, kind) {
            (ColumnReader::DoubleColumnReader(r), Kind::F64) => read_typed!(r, n_rows, max_def, |v: f64| v),
            (ColumnReader::FloatColumnReader(r), Kind::F32) => read_typed!(r, n_rows, max_def, f64::from),
            (ColumnReader::Int32ColumnReader(r), Kind::I32 { unsigned: false }) => {
                read_typed!(r, n_rows, max_def, f64::from)
            }
            (ColumnReader::Int32ColumnReader(r), Kind::I32 { unsigned: true }) => {
                read_typed!(r, n_rows, max_def, |v: i32| f64::from(v as u32))
            }
            (ColumnReader::Int64ColumnReader(r), Kind::I64 { unsigned: false }) => {
                read_typed!(r, n_rows, max_def, |v: i64| v as f64)
            }
            (ColumnReader::Int64ColumnReader(r), Kind::I64 { unsigned: true }) => {
                read_typed!(r, n_rows, max_def, |v: i64| v as u64 as f64)
            }
            _ => {
                return Err(parquet::errors::ParquetError::General(format!("column `{name}`: unexpected reader type")));
            }
        })
    };
    let (records, values, defs) = read().map_err(pq_err(path))?;
    if let Some(i) = defs.iter().position(|&d| d < max_def) {
        return Err(DataError::Null { path: path.to_path_buf(), at: Location::Row((row0 + i) as u64), column: name });
    }
    if records != n_rows || values.len() != n_rows {
        return Err(DataError::Parquet {
            path: path.to_path_buf(),
            message: format!("column `{name}`: {} values where its row group has {n_rows} rows", values.len()),
        });
    }
    out.extend(values);
    Ok(())
}

fn read_parquet_unguarded(path: &Path, wanted: Option<&[String]>) -> Result<RawTable, DataError> {
    let (reader, header) = open(path)?;
    let (time_col, selected) = select_columns(path, &header, wanted)?;
    let schema = reader.metadata().file_metadata().schema_descr();
    // Flat files only: one leaf per top-level field, so field i is leaf column i.
    let root = schema.root_schema();
    if let Some(f) = root.get_fields().iter().find(|f| f.is_group()) {
        return Err(DataError::ColumnType {
            path: path.to_path_buf(),
            column: f.name().to_string(),
            dtype: "a nested group".into(),
        });
    }
    let kind = |c: usize| -> Result<Kind, DataError> {
        let descr = schema.column(c);
        let kind = if descr.max_rep_level() > 0 { Err("a repeated column".to_string()) } else { kind_of(&descr) };
        kind.map_err(|dtype| DataError::ColumnType { path: path.to_path_buf(), column: header[c].clone(), dtype })
    };
    let time_kind = kind(time_col)?;
    let sel_kinds: Vec<Kind> = selected.iter().map(|&c| kind(c)).collect::<Result<_, _>>()?;
    let mut time = Vec::new();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); selected.len()];
    for g in 0..reader.num_row_groups() {
        let rg = reader.get_row_group(g).map_err(pq_err(path))?;
        let row0 = time.len();
        read_column(path, rg.as_ref(), time_col, time_kind, row0, &mut time)?;
        for (k, &c) in selected.iter().enumerate() {
            read_column(path, rg.as_ref(), c, sel_kinds[k], row0, &mut cols[k])?;
        }
    }
    if time.is_empty() {
        return Err(DataError::NoRows { path: path.to_path_buf() });
    }
    let non_finite = |row: usize, column: &str, v: f64| DataError::NonFinite {
        path: path.to_path_buf(),
        at: Location::Row(row as u64),
        column: column.to_string(),
        value: v.to_string(),
    };
    if let Some(i) = time.iter().position(|t| !t.is_finite()) {
        return Err(non_finite(i, TIME_COLUMN, time[i]));
    }
    let f = selected.len();
    let mut values = vec![0f32; time.len() * f];
    for (k, col) in cols.iter().enumerate() {
        for (t, &v) in col.iter().enumerate() {
            let v32 = v as f32;
            if !v32.is_finite() {
                return Err(non_finite(t, &header[selected[k]], v));
            }
            values[t * f + k] = v32;
        }
    }
    Ok(RawTable { header, selected, time, values, row_lines: Vec::new() })
}

/// The schema of a written run: `time` as a required DOUBLE, each channel a required FLOAT.
fn run_schema(run: &Run) -> parquet::errors::Result<Type> {
    let column = |name: &str, t: PhysicalType| {
        Type::primitive_type_builder(name, t).with_repetition(Repetition::REQUIRED).build().map(Arc::new)
    };
    let mut fields = vec![column(TIME_COLUMN, PhysicalType::DOUBLE)?];
    for c in &run.channels {
        fields.push(column(c, PhysicalType::FLOAT)?);
    }
    Type::group_type_builder("run").with_fields(fields).build()
}

/// Writes a run as one row group (uncompressed), atomically.
pub(crate) fn write_parquet(path: &Path, run: &Run) -> Result<(), DataError> {
    let schema = Arc::new(run_schema(run).map_err(pq_err(path))?);
    crate::fsutil::write_atomic(path, |w| {
        let io = std::io::Error::other;
        let mut writer =
            SerializedFileWriter::new(w, schema, Arc::new(WriterProperties::builder().build())).map_err(io)?;
        let mut rg = writer.next_row_group().map_err(io)?;
        let mut c = 0usize;
        while let Some(mut col) = rg.next_column().map_err(io)? {
            if c == 0 {
                col.typed::<DoubleType>().write_batch(&run.time, None, None).map_err(io)?;
            } else {
                col.typed::<FloatType>().write_batch(&run.column(c - 1), None, None).map_err(io)?;
            }
            col.close().map_err(io)?;
            c += 1;
        }
        rg.close().map_err(io)?;
        writer.close().map_err(io)?;
        Ok(())
    })
    .map_err(|source| DataError::Io { path: path.to_path_buf(), source })
}
