//! A CSV run read while it is written: bytes arrive in arbitrary pieces (a logger appending to a
//! file, a pipe), and [`CsvRows`] turns every *complete* line into a row as soon as its newline
//! arrives, keeping a partial last line until the rest of it comes (or the input ends).
//!
//! The rows are exactly what [`super::read_run`] would read from the finished file: the same
//! delimiter detection, header trimming, channel selection, number parsing and errors, each
//! naming the line; a time stamp that does not increase is an error at its line as soon as it
//! arrives. The checks that need the whole run (even sampling, sample rate, minimum length) are
//! [`CsvRows::check_complete`], run at the end.

use std::path::{Path, PathBuf};

use super::csv_io::{detect_delimiter, parse_cell};
use super::{DataError, Location, TIME_COLUMN, check, select_columns};

/// The parsed header of the stream.
#[derive(Debug, Clone)]
struct Header {
    columns: Vec<String>,
    delimiter: u8,
    time_col: usize,
    selected: Vec<usize>,
}

/// Rows of one CSV run, parsed incrementally. Row values are in the requested channel order.
#[derive(Debug)]
pub struct CsvRows {
    path: PathBuf,
    wanted: Option<Vec<String>>,
    header: Option<Header>,
    /// Complete lines consumed so far (the header is line 1).
    lines: u64,
    /// Bytes of a line whose newline has not arrived yet.
    partial: Vec<u8>,
    /// Time stamps of the rows so far.
    time: Vec<f64>,
    /// Line of each row.
    row_lines: Vec<u64>,
}

/// One new row: its line, time stamp and values are appended to the caller's buffers by
/// [`CsvRows::feed`]; this says how many arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Fed {
    /// Rows completed by this call.
    pub rows: usize,
}

impl CsvRows {
    /// A reader for the run named `path` in messages (a file, or e.g. `<stdin>`), selecting
    /// `wanted` channels in that order (`None`: every non-time column).
    pub fn new(path: &Path, wanted: Option<Vec<String>>) -> Self {
        CsvRows {
            path: path.to_path_buf(),
            wanted,
            header: None,
            lines: 0,
            partial: Vec::new(),
            time: Vec::new(),
            row_lines: Vec::new(),
        }
    }

    /// The channel names of the rows, once the header has arrived.
    pub fn channels(&self) -> Option<Vec<String>> {
        self.header.as_ref().map(|h| h.selected.iter().map(|&i| h.columns[i].clone()).collect())
    }

    /// Time stamps of every row so far.
    pub fn time(&self) -> &[f64] {
        &self.time
    }

    /// The file line of row `i`.
    pub fn line_of(&self, i: usize) -> Option<u64> {
        self.row_lines.get(i).copied()
    }

    /// Complete lines consumed so far (header and blank lines included).
    pub fn lines(&self) -> u64 {
        self.lines
    }

    /// Whether bytes of an unfinished line are waiting for their newline.
    pub fn has_partial_line(&self) -> bool {
        !self.partial.is_empty()
    }

    /// Consumes the next bytes: every line they complete is parsed, its values appended to
    /// `values` (`[rows, F]`). On a bad line the rows before it are kept (appended) and the error
    /// names the line; nothing after it is read.
    pub fn feed(&mut self, bytes: &[u8], values: &mut Vec<f32>) -> Result<Fed, DataError> {
        let mut fed = Fed::default();
        let mut rest = bytes;
        while let Some(nl) = rest.iter().position(|&b| b == b'\n') {
            let (line, tail) = rest.split_at(nl);
            rest = &tail[1..];
            self.bound(self.partial.len() + line.len())?;
            if self.partial.is_empty() {
                self.line(line, values, &mut fed)?;
            } else {
                let mut whole = std::mem::take(&mut self.partial);
                whole.extend_from_slice(line);
                self.line(&whole, values, &mut fed)?;
            }
        }
        self.bound(self.partial.len() + rest.len())?;
        self.partial.extend_from_slice(rest);
        Ok(fed)
    }

    /// A line of `len` bytes is an error past [`super::MAX_LINE_BYTES`], as in the file reader:
    /// input without newlines cannot grow the buffer without bound.
    fn bound(&self, len: usize) -> Result<(), DataError> {
        if len > super::MAX_LINE_BYTES {
            return Err(DataError::LineTooLong {
                path: self.path.clone(),
                at: super::Location::Line(self.lines + 1),
                limit: super::MAX_LINE_BYTES,
            });
        }
        Ok(())
    }

    /// The input ended: an unfinished last line is parsed as the last row (as the file reader
    /// reads a file without a final newline). Errors when there was no header or no row.
    pub fn finish(&mut self, values: &mut Vec<f32>) -> Result<Fed, DataError> {
        let mut fed = Fed::default();
        if !self.partial.is_empty() {
            let last = std::mem::take(&mut self.partial);
            self.line(&last, values, &mut fed)?;
        }
        if self.header.is_none() {
            return Err(DataError::Empty { path: self.path.clone() });
        }
        if self.time.is_empty() {
            return Err(DataError::NoRows { path: self.path.clone() });
        }
        Ok(fed)
    }

    /// The whole-run checks of [`super::read_run`]: even sampling, the expected rate, the
    /// minimum length.
    pub fn check_complete(&self, expected_hz: Option<f64>, min_len: Option<usize>) -> Result<(), DataError> {
        let locate = |i: usize| Location::Line(self.row_lines.get(i).copied().unwrap_or(0));
        check::check_time_axis(&self.path, &self.time, &locate, expected_hz)?;
        if let Some(min) = min_len
            && self.time.len() < min
        {
            return Err(DataError::TooShort { path: self.path.clone(), len: self.time.len(), needed: min });
        }
        Ok(())
    }

    fn line(&mut self, raw: &[u8], values: &mut Vec<f32>, fed: &mut Fed) -> Result<(), DataError> {
        self.lines += 1;
        let line_no = self.lines;
        let text = raw.strip_suffix(b"\r").unwrap_or(raw);
        let Some(h) = &self.header else {
            return self.header_line(text);
        };
        if text.iter().all(|b| b.is_ascii_whitespace()) {
            return Ok(());
        }
        let mut rdr = csv::ReaderBuilder::new()
            .delimiter(h.delimiter)
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::All)
            .buffer_capacity(text.len() + 16)
            .from_reader(text);
        let mut rec = csv::ByteRecord::new();
        let got = rdr.read_byte_record(&mut rec).map_err(|e| DataError::Malformed {
            path: self.path.clone(),
            at: Location::Line(line_no),
            message: format!("{:?}", e.kind()),
        })?;
        // A lone empty field is a blank line.
        if !got || (rec.len() == 1 && rec[0].is_empty() && h.columns.len() > 1) {
            return Ok(());
        }
        if rec.len() != h.columns.len() {
            return Err(DataError::FieldCount {
                path: self.path.clone(),
                at: Location::Line(line_no),
                expected: h.columns.len(),
                found: rec.len(),
            });
        }
        let time = parse_cell(&self.path, line_no, TIME_COLUMN, &rec[h.time_col])?;
        if let Some(&previous) = self.time.last()
            && time <= previous
        {
            return Err(DataError::TimeNotIncreasing {
                path: self.path.clone(),
                at: Location::Line(line_no),
                time,
                previous,
            });
        }
        let start = values.len();
        for &c in &h.selected {
            let parsed = parse_cell(&self.path, line_no, &h.columns[c], &rec[c]).and_then(|v| {
                let v32 = v as f32;
                if v32.is_finite() {
                    Ok(v32)
                } else {
                    Err(DataError::NonFinite {
                        path: self.path.clone(),
                        at: Location::Line(line_no),
                        column: h.columns[c].clone(),
                        value: format!("{v} (outside the f32 range)"),
                    })
                }
            });
            match parsed {
                Ok(v) => values.push(v),
                Err(e) => {
                    values.truncate(start);
                    return Err(e);
                }
            }
        }
        self.time.push(time);
        self.row_lines.push(line_no);
        fed.rows += 1;
        Ok(())
    }

    fn header_line(&mut self, text: &[u8]) -> Result<(), DataError> {
        if text.iter().all(|b| b.is_ascii_whitespace()) {
            return Err(DataError::Empty { path: self.path.clone() });
        }
        let delimiter = detect_delimiter(text);
        let mut rdr = csv::ReaderBuilder::new()
            .delimiter(delimiter)
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(text);
        let mut rec = csv::ByteRecord::new();
        rdr.read_byte_record(&mut rec).map_err(|e| DataError::Malformed {
            path: self.path.clone(),
            at: Location::Line(1),
            message: format!("{:?}", e.kind()),
        })?;
        let columns: Vec<String> =
            rec.iter().map(|h| String::from_utf8_lossy(h).trim().trim_start_matches('\u{feff}').to_string()).collect();
        let (time_col, selected) = select_columns(&self.path, &columns, self.wanted.as_deref())?;
        self.header = Some(Header { columns, delimiter, time_col, selected });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_without_end_is_an_error_not_an_endless_buffer() {
        let mut r = CsvRows::new(Path::new("live.csv"), None);
        let mut v = Vec::new();
        r.feed(b"time,a\n0,1\n", &mut v).unwrap();
        let chunk = vec![b'1'; 64 * 1024];
        let mut err = None;
        for _ in 0..(crate::data::MAX_LINE_BYTES / chunk.len() + 2) {
            if let Err(e) = r.feed(&chunk, &mut v) {
                err = Some(e.to_string());
                break;
            }
        }
        let e = err.expect("the endless line is refused");
        assert!(e.contains("live.csv") && e.contains("line 3"), "{e}");
        assert!(!r.has_partial_line() || r.partial.len() <= crate::data::MAX_LINE_BYTES);
    }
    use crate::data::{ReadOptions, read_run};

    const RUN: &str = "time;a;b\r\n0.0;1;2\r\n\r\n0.1;3;4.5\r\n0.2; 5 ;6\r\n0.3;7;8";

    /// Fed in every split into two pieces, the rows are those of the file reader.
    #[test]
    fn any_split_gives_the_file_readers_rows() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.csv");
        std::fs::write(&p, RUN).unwrap();
        let want =
            read_run(&p, &ReadOptions { channels: Some(vec!["b".into(), "a".into()]), ..Default::default() }).unwrap();
        for cut in 0..=RUN.len() {
            let mut r = CsvRows::new(&p, Some(vec!["b".into(), "a".into()]));
            let mut v = Vec::new();
            let n1 = r.feed(&RUN.as_bytes()[..cut], &mut v).unwrap().rows;
            let n2 = r.feed(&RUN.as_bytes()[cut..], &mut v).unwrap().rows;
            let n3 = r.finish(&mut v).unwrap().rows;
            assert_eq!(n1 + n2 + n3, 4);
            assert_eq!(n3, 1, "the last line has no newline");
            assert_eq!(v, want.values, "cut at {cut}");
            assert_eq!(r.time(), want.time.as_slice());
            assert_eq!(r.channels().unwrap(), want.channels);
        }
    }

    #[test]
    fn bad_lines_name_their_line_and_keep_earlier_rows() {
        let p = Path::new("<stdin>");
        let mut r = CsvRows::new(p, None);
        let mut v = Vec::new();
        let e = r.feed(b"time,a\n0,1\n0.1,2\n0.05,3\n0.2,4\n", &mut v).unwrap_err();
        assert!(matches!(e, DataError::TimeNotIncreasing { at: Location::Line(4), .. }), "{e}");
        assert_eq!(v, vec![1.0, 2.0], "rows before the bad line are kept");
        let mut r = CsvRows::new(p, None);
        let mut v = Vec::new();
        let e = r.feed(b"time,a\n0,1\n0.1,x\n", &mut v).unwrap_err();
        assert_eq!(e.to_string(), "<stdin>, line 3, column `a`: `x` is not a number");
        assert_eq!(v, vec![1.0]);
        let mut r = CsvRows::new(p, None);
        let e = r.feed(b"time,a\n0,1\n0.1\n", &mut Vec::new()).unwrap_err();
        assert!(matches!(e, DataError::FieldCount { at: Location::Line(3), expected: 2, found: 1, .. }), "{e}");
        let mut r = CsvRows::new(p, Some(vec!["z".into()]));
        assert!(matches!(r.feed(b"time,a\n", &mut Vec::new()), Err(DataError::MissingChannel { .. })));
        let mut r = CsvRows::new(p, None);
        r.feed(b"time,a\n", &mut Vec::new()).unwrap();
        assert!(matches!(r.finish(&mut Vec::new()), Err(DataError::NoRows { .. })));
        assert!(matches!(CsvRows::new(p, None).finish(&mut Vec::new()), Err(DataError::Empty { .. })));
    }

    #[test]
    fn whole_run_checks_at_the_end() {
        let p = Path::new("<stdin>");
        let mut r = CsvRows::new(p, None);
        let mut v = Vec::new();
        r.feed(b"time,a\n0,1\n0.01,2\n0.02,3\n", &mut v).unwrap();
        r.check_complete(Some(100.0), Some(3)).unwrap();
        assert!(matches!(r.check_complete(Some(50.0), None), Err(DataError::SampleRate { .. })));
        assert!(matches!(r.check_complete(None, Some(4)), Err(DataError::TooShort { len: 3, needed: 4, .. })));
    }
}
