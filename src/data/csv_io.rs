//! CSV run files: header row, then one row per time step. The delimiter (`,`, `;` or tab) is
//! taken from the header line, so files exported by European spreadsheet tools read unchanged.

use std::fs::File;
use std::io::{BufRead, BufReader, Seek, SeekFrom, Write};
use std::path::Path;

use super::{DataError, Location, RawTable, Run, TIME_COLUMN, select_columns};

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io { path: path.to_path_buf(), source }
}

/// The delimiter that occurs most often in the header line (comma on a tie or when none occurs).
pub(super) fn detect_delimiter(header_line: &[u8]) -> u8 {
    let count = |c: u8| header_line.iter().filter(|&&b| b == c).count();
    let (comma, semi, tab) = (count(b','), count(b';'), count(b'\t'));
    if tab > comma && tab >= semi {
        b'\t'
    } else if semi > comma {
        b';'
    } else {
        b','
    }
}

pub(super) fn parse_cell(path: &Path, line: u64, column: &str, bytes: &[u8]) -> Result<f64, DataError> {
    let not_numeric = || DataError::NotNumeric {
        path: path.to_path_buf(),
        at: Location::Line(line),
        column: column.to_string(),
        value: String::from_utf8_lossy(bytes).into_owned(),
    };
    let s = std::str::from_utf8(bytes).map_err(|_| not_numeric())?.trim();
    let v: f64 = s.parse().map_err(|_| not_numeric())?;
    if !v.is_finite() {
        return Err(DataError::NonFinite {
            path: path.to_path_buf(),
            at: Location::Line(line),
            column: column.to_string(),
            value: s.to_string(),
        });
    }
    Ok(v)
}

/// A CSV error as the data error that names the file and line.
fn malformed(path: &Path) -> impl Fn(csv::Error) -> DataError + '_ {
    move |e: csv::Error| {
        let line = e.position().map(|p| p.line()).unwrap_or(1);
        match e.into_kind() {
            csv::ErrorKind::Io(source) => DataError::Io { path: path.to_path_buf(), source },
            kind => DataError::Malformed {
                path: path.to_path_buf(),
                at: Location::Line(line),
                message: format!("{kind:?}"),
            },
        }
    }
}

/// Opens a run file: the reader, positioned after the header, and the column names.
fn open(path: &Path) -> Result<(csv::Reader<BufReader<File>>, Vec<String>), DataError> {
    let mut file = File::open(path).map_err(io_err(path))?;
    let mut first = Vec::new();
    BufReader::new(&mut file).read_until(b'\n', &mut first).map_err(io_err(path))?;
    if first.iter().all(|b| b.is_ascii_whitespace()) {
        return Err(DataError::Empty { path: path.to_path_buf() });
    }
    let delimiter = detect_delimiter(&first);
    file.seek(SeekFrom::Start(0)).map_err(io_err(path))?;
    let mut rdr = csv::ReaderBuilder::new()
        .delimiter(delimiter)
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(BufReader::with_capacity(1 << 20, file));
    let header: Vec<String> = rdr
        .byte_headers()
        .map_err(malformed(path))?
        .iter()
        .map(|h| String::from_utf8_lossy(h).trim().trim_start_matches('\u{feff}').to_string())
        .collect();
    Ok((rdr, header))
}

/// The column names of a run file, from its header alone.
pub(crate) fn read_header(path: &Path) -> Result<Vec<String>, DataError> {
    open(path).map(|(_, header)| header)
}

pub(crate) fn read_csv(path: &Path, wanted: Option<&[String]>) -> Result<RawTable, DataError> {
    let (mut rdr, header) = open(path)?;
    let malformed = malformed(path);
    let (time_col, selected) = select_columns(path, &header, wanted)?;
    let n_fields = header.len();
    let mut time = Vec::new();
    let mut values = Vec::new();
    let mut row_lines = Vec::new();
    let mut rec = csv::ByteRecord::new();
    while rdr.read_byte_record(&mut rec).map_err(&malformed)? {
        let line = rec.position().map(|p| p.line()).unwrap_or(0);
        // A lone empty field is a blank line (e.g. a trailing newline pair): skip it.
        if rec.len() == 1 && rec[0].is_empty() && n_fields > 1 {
            continue;
        }
        if rec.len() != n_fields {
            return Err(DataError::FieldCount {
                path: path.to_path_buf(),
                at: Location::Line(line),
                expected: n_fields,
                found: rec.len(),
            });
        }
        time.push(parse_cell(path, line, TIME_COLUMN, &rec[time_col])?);
        for &c in &selected {
            let v = parse_cell(path, line, &header[c], &rec[c])?;
            let v32 = v as f32;
            if !v32.is_finite() {
                return Err(DataError::NonFinite {
                    path: path.to_path_buf(),
                    at: Location::Line(line),
                    column: header[c].clone(),
                    value: format!("{v} (outside the f32 range)"),
                });
            }
            values.push(v32);
        }
        row_lines.push(line);
    }
    if time.is_empty() {
        return Err(DataError::NoRows { path: path.to_path_buf() });
    }
    Ok(RawTable { header, selected, time, values, row_lines })
}

pub(crate) fn write_csv(path: &Path, run: &Run) -> Result<(), DataError> {
    crate::fsutil::write_atomic(path, |w| {
        let mut line = String::with_capacity(16 * (run.n_channels() + 1));
        line.push_str(TIME_COLUMN);
        for c in &run.channels {
            line.push(',');
            line.push_str(c);
        }
        line.push('\n');
        w.write_all(line.as_bytes())?;
        let f = run.n_channels();
        for t in 0..run.len() {
            line.clear();
            line.push_str(&run.time[t].to_string());
            for v in &run.values[t * f..(t + 1) * f] {
                line.push(',');
                line.push_str(&v.to_string());
            }
            line.push('\n');
            w.write_all(line.as_bytes())?;
        }
        Ok(())
    })
    .map_err(|source| DataError::Io { path: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delimiter_detection() {
        assert_eq!(detect_delimiter(b"time,a,b\n"), b',');
        assert_eq!(detect_delimiter(b"time;a;b\n"), b';');
        assert_eq!(detect_delimiter(b"time\ta\tb\n"), b'\t');
        // Decimal commas inside a semicolon file do not fool it: the header has no decimals.
        assert_eq!(detect_delimiter(b"time;speed, m/s;b\n"), b';');
        assert_eq!(detect_delimiter(b"time\n"), b',');
    }
}
