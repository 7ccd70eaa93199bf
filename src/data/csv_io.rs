//! CSV run files: header row, then one row per time step. The delimiter (`,`, `;` or tab) is
//! taken from the header line, so files exported by European spreadsheet tools read unchanged.
//!
//! The file is streamed, and no line may be longer than [`MAX_LINE_BYTES`] (a quoted field
//! spanning lines counts as one line): a file with no newline, or a giant header, is an error
//! naming the line once the limit is passed, not a read of the whole file into memory.

use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::path::Path;

use super::{DataError, Location, RawTable, Run, TIME_COLUMN, select_columns};

/// The longest line of a CSV run file, in bytes (1 MiB: some 30 000 channels of `-1.2345678e-10`).
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// The error a [`LineLimit`] reader returns, carried through the CSV reader's I/O error.
#[derive(Debug, thiserror::Error)]
#[error("line {line} is longer than the limit of {limit} bytes")]
struct LineTooLong {
    line: u64,
    limit: usize,
}

/// Where the CSV grammar is, as far as line ends are concerned (the `csv` crate's own rules: a
/// quote opens a quoted field only at the start of a field, `""` inside it is a quote).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scan {
    FieldStart,
    Unquoted,
    Quoted,
    /// A quote inside a quoted field: the field's end, or the first half of `""`.
    QuoteInside,
}

/// A reader that fails once a line (outside quoted fields) grows past `limit` bytes.
struct LineLimit<R> {
    inner: R,
    limit: usize,
    delimiter: u8,
    /// Bytes since the last line end outside a quoted field.
    run: usize,
    /// 1-based line being read (every `\n` counts, as the CSV reader counts them).
    line: u64,
    state: Scan,
}

impl<R: Read> LineLimit<R> {
    fn new(inner: R, limit: usize, delimiter: u8) -> Self {
        LineLimit { inner, limit, delimiter, run: 0, line: 1, state: Scan::FieldStart }
    }
}

impl<R: Read> Read for LineLimit<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            use Scan::*;
            let end_of_line = b == b'\n' && self.state != Quoted;
            self.state = match (self.state, b) {
                (Quoted, b'"') => QuoteInside,
                (Quoted, _) => Quoted,
                (QuoteInside, b'"') | (FieldStart, b'"') => Quoted,
                (_, b'\n') => FieldStart,
                (_, d) if d == self.delimiter => FieldStart,
                _ => Unquoted,
            };
            if b == b'\n' {
                self.line += 1;
            }
            if end_of_line {
                self.run = 0;
            } else {
                self.run += 1;
                if self.run > self.limit {
                    let line = self.line;
                    return Err(io::Error::new(io::ErrorKind::InvalidData, LineTooLong { line, limit: self.limit }));
                }
            }
        }
        Ok(n)
    }
}

/// An I/O error as the data error that says what it is about.
fn from_io(path: &Path, source: io::Error) -> DataError {
    if let Some(t) = source.get_ref().and_then(|e| e.downcast_ref::<LineTooLong>()) {
        return DataError::LineTooLong { path: path.to_path_buf(), at: Location::Line(t.line), limit: t.limit };
    }
    DataError::Io { path: path.to_path_buf(), source }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| from_io(path, source)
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
            csv::ErrorKind::Io(source) => from_io(path, source),
            kind => DataError::Malformed {
                path: path.to_path_buf(),
                at: Location::Line(line),
                message: format!("{kind:?}"),
            },
        }
    }
}

type Reader = csv::Reader<LineLimit<BufReader<File>>>;

/// Opens a run file (a regular file: see [`crate::fsutil::open_regular`]): the reader,
/// positioned after the header, and the column names. No line may exceed `limit` bytes.
fn open(path: &Path, limit: usize) -> Result<(Reader, Vec<String>), DataError> {
    let mut file = crate::fsutil::open_regular(path).map_err(io_err(path))?;
    let mut first = Vec::new();
    // The header line, read only up to the limit (plus its line end).
    BufReader::new((&mut file).take(limit as u64 + 2)).read_until(b'\n', &mut first).map_err(io_err(path))?;
    if first.len() > limit + usize::from(first.ends_with(b"\n")) {
        return Err(DataError::LineTooLong { path: path.to_path_buf(), at: Location::Line(1), limit });
    }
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
        .from_reader(LineLimit::new(BufReader::with_capacity(1 << 20, file), limit, delimiter));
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
    open(path, MAX_LINE_BYTES).map(|(_, header)| header)
}

/// Reads the `wanted` columns. With `missing_ok`, an empty channel cell is a missing value
/// (NaN, for the resampler to bridge) instead of an error.
pub(crate) fn read_csv(path: &Path, wanted: Option<&[String]>, missing_ok: bool) -> Result<RawTable, DataError> {
    read_csv_limited(path, wanted, MAX_LINE_BYTES, missing_ok)
}

/// [`read_csv`] with a line limit of `limit` bytes.
fn read_csv_limited(
    path: &Path,
    wanted: Option<&[String]>,
    limit: usize,
    missing_ok: bool,
) -> Result<RawTable, DataError> {
    let (mut rdr, header) = open(path, limit)?;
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
            if missing_ok && rec[c].trim_ascii().is_empty() {
                values.push(f32::NAN);
                continue;
            }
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

    fn limited(text: &[u8], limit: usize) -> Result<RawTable, DataError> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.csv");
        std::fs::write(&p, text).unwrap();
        read_csv_limited(&p, None, limit, false)
    }

    #[test]
    fn a_line_over_the_limit_is_an_error_naming_it() {
        let ok = b"time,a\n0,1.5\n1,2.5\n";
        assert_eq!(limited(ok, 6).unwrap().values, vec![1.5, 2.5]);
        let long_row = b"time,a\n0,1.5\n1,2.500000\n";
        let e = limited(long_row, 6).unwrap_err();
        assert!(matches!(e, DataError::LineTooLong { at: Location::Line(3), limit: 6, .. }), "{e}");
        assert!(e.to_string().contains("r.csv, line 3: the line is longer than the limit of 6 bytes"), "{e}");
        // A header with no newline at all, longer than the limit.
        let e = limited(&[b'a'; 100], 10).unwrap_err();
        assert!(matches!(e, DataError::LineTooLong { at: Location::Line(1), .. }), "{e}");
        // A quoted field spanning lines is one line: its length counts as a whole.
        let quoted = b"time,\"a\nb\"\n0,1\n";
        assert_eq!(limited(quoted, 10).unwrap().header, vec!["time", "a\nb"]);
        let e = limited(quoted, 9).unwrap_err();
        assert!(matches!(e, DataError::LineTooLong { .. }), "{e}");
        // `""` inside a quoted field does not end it.
        let escaped = b"time,\"x\"\"\ny\"\n0,1\n";
        assert_eq!(limited(escaped, 12).unwrap().header, vec!["time", "x\"\ny"]);
        assert!(limited(escaped, 11).is_err());
    }

    #[test]
    fn a_long_line_is_not_read_whole() {
        // 8 MiB without a newline and a 64 KiB limit: the error comes after the limit, from a
        // reader that never held more than its buffers.
        let big = vec![b'1'; 8 << 20];
        let e = limited(&big, 64 << 10).unwrap_err();
        assert!(matches!(e, DataError::LineTooLong { at: Location::Line(1), limit: 65536, .. }), "{e}");
        let mut body = b"time,a\n0,".to_vec();
        body.extend_from_slice(&big);
        let e = limited(&body, 64 << 10).unwrap_err();
        assert!(matches!(e, DataError::LineTooLong { at: Location::Line(2), .. }), "{e}");
    }
}
