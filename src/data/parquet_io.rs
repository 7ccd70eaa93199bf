//! Parquet run files: the same columns as CSV (`time` plus one per channel), any numeric type.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, Float32Array, Float64Array, RecordBatch, cast::AsArray, types};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::{DataError, Location, RawTable, Run, TIME_COLUMN, select_columns};

fn pq_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> DataError + '_ {
    move |e| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() }
}

/// Appends column `col` of a batch to `out` as f64, rejecting nulls and non-numeric types.
fn append_f64(path: &Path, name: &str, col: &ArrayRef, row0: usize, out: &mut Vec<f64>) -> Result<(), DataError> {
    if let Some(i) = (0..col.len()).find(|&i| col.is_null(i)) {
        return Err(DataError::Null {
            path: path.to_path_buf(),
            at: Location::Row((row0 + i) as u64),
            column: name.to_string(),
        });
    }
    macro_rules! ext {
        ($t:ty) => {
            out.extend(col.as_primitive::<$t>().values().iter().map(|&v| v as f64))
        };
    }
    match col.data_type() {
        DataType::Float64 => ext!(types::Float64Type),
        DataType::Float32 => ext!(types::Float32Type),
        DataType::Int64 => ext!(types::Int64Type),
        DataType::Int32 => ext!(types::Int32Type),
        DataType::Int16 => ext!(types::Int16Type),
        DataType::Int8 => ext!(types::Int8Type),
        DataType::UInt64 => ext!(types::UInt64Type),
        DataType::UInt32 => ext!(types::UInt32Type),
        DataType::UInt16 => ext!(types::UInt16Type),
        DataType::UInt8 => ext!(types::UInt8Type),
        other => {
            return Err(DataError::ColumnType {
                path: path.to_path_buf(),
                column: name.to_string(),
                dtype: other.to_string(),
            });
        }
    }
    Ok(())
}

/// Opens a run file: the reader builder (its metadata read) and the column names.
fn open(path: &Path) -> Result<(ParquetRecordBatchReaderBuilder<File>, Vec<String>), DataError> {
    let file =
        crate::fsutil::open_regular(path).map_err(|source| DataError::Io { path: path.to_path_buf(), source })?;
    if file.metadata().map(|m| m.len() == 0).unwrap_or(false) {
        return Err(DataError::Empty { path: path.to_path_buf() });
    }
    let file_len = file.metadata().map_err(|source| DataError::Io { path: path.to_path_buf(), source })?.len();
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq_err(path))?;
    check_column_chunks(path, builder.metadata(), file_len)?;
    let header: Vec<String> = builder.schema().fields().iter().map(|f| f.name().clone()).collect();
    Ok((builder, header))
}

/// Every column chunk's byte range must lie inside the file: the `parquet` crate asserts (panics
/// on) a negative one when it reads the chunk.
fn check_column_chunks(
    path: &Path,
    meta: &parquet::file::metadata::ParquetMetaData,
    file_len: u64,
) -> Result<(), DataError> {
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

fn read_parquet_unguarded(path: &Path, wanted: Option<&[String]>) -> Result<RawTable, DataError> {
    let (builder, header) = open(path)?;
    let (time_col, selected) = select_columns(path, &header, wanted)?;
    let reader = builder.with_batch_size(8192).build().map_err(pq_err(path))?;
    let mut time = Vec::new();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); selected.len()];
    for batch in reader {
        let batch = batch.map_err(|e| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() })?;
        let row0 = time.len();
        append_f64(path, TIME_COLUMN, batch.column(time_col), row0, &mut time)?;
        for (k, &c) in selected.iter().enumerate() {
            append_f64(path, &header[c], batch.column(c), row0, &mut cols[k])?;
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

pub(crate) fn write_parquet(path: &Path, run: &Run) -> Result<(), DataError> {
    let mut fields = vec![Field::new(TIME_COLUMN, DataType::Float64, false)];
    fields.extend(run.channels.iter().map(|c| Field::new(c, DataType::Float32, false)));
    let schema = Arc::new(Schema::new(fields));
    let mut arrays: Vec<ArrayRef> = vec![Arc::new(Float64Array::from(run.time.clone()))];
    for c in 0..run.n_channels() {
        arrays.push(Arc::new(Float32Array::from(run.column(c))));
    }
    let batch = RecordBatch::try_new(schema.clone(), arrays)
        .map_err(|e| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() })?;
    crate::fsutil::write_atomic(path, |w| {
        let mut writer = ArrowWriter::try_new(w, schema, None).map_err(std::io::Error::other)?;
        writer.write(&batch).map_err(std::io::Error::other)?;
        writer.close().map_err(std::io::Error::other)?;
        Ok(())
    })
    .map_err(|source| DataError::Io { path: path.to_path_buf(), source })
}
