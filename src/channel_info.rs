//! Channel metadata: the unit, subsystem and description of a data set's channels, so that
//! reports and the root-cause hint can say which part of the robot a channel belongs to for any
//! data set, not only simulated ones.
//!
//! A data set carries it as an optional `channels.csv` beside `manifest.csv`:
//!
//! ```text
//! name,unit,subsystem,description
//! steering_angle_deg,deg,steering,"road-wheel steering angle, sensor at the knuckle"
//! battery_voltage_v,V,battery,
//! ```
//!
//! `name` is required and must be a column of the data set's runs; `unit`, `subsystem`,
//! `description` and `interpolation` may be empty or left out of the header (the columns may
//! come in any order). `interpolation` (`linear` or `hold`) says how the channel is brought onto
//! the model's time grid when a run is resampled ([`crate::data::resample`]): `hold` for steps
//! and set-points, `linear` for continuous signals; empty: the reader's default (linear, and
//! for MDF4 channels what the file says, [`crate::data::mdf4::Channel::default_interpolation`]).
//! Channels the file does not list have no metadata. The dataset loader reads the file
//! ([`load_for`]), the model bundle stores the table of the model's channels, and the simulator
//! writes the file from its channel table.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::data::{DataError, Interpolation};

/// File name of the channel metadata inside a dataset folder.
pub const CHANNELS_FILE: &str = "channels.csv";
/// The columns of [`CHANNELS_FILE`], in the order checkup writes them (`interpolation` only
/// when an entry has one).
pub const COLUMNS: [&str; 5] = ["name", "unit", "subsystem", "description", "interpolation"];

/// What checkup knows about one channel. Empty cells are `None`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChannelInfo {
    /// Column name in the run files.
    pub name: String,
    /// Physical unit of the values, e.g. `deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    /// The part of the robot the channel belongs to, e.g. `steering`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subsystem: Option<String>,
    /// What the channel is and how the robot obtains it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// How the channel is resampled, when not the reader's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interpolation: Option<Interpolation>,
}

impl ChannelInfo {
    /// A channel with the given cells; empty strings become `None`.
    pub fn new(name: impl Into<String>, unit: &str, subsystem: &str, description: &str) -> Self {
        let opt = |s: &str| (!s.is_empty()).then(|| s.to_string());
        ChannelInfo {
            name: name.into(),
            unit: opt(unit),
            subsystem: opt(subsystem),
            description: opt(description),
            interpolation: None,
        }
    }

    /// The same channel, resampled with `interpolation`.
    pub fn with_interpolation(mut self, interpolation: Option<Interpolation>) -> Self {
        self.interpolation = interpolation;
        self
    }
}

/// The metadata of a set of channels, in channel order; empty when there is none. Serialised
/// as a plain list of [`ChannelInfo`].
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ChannelTable {
    entries: Vec<ChannelInfo>,
}

/// Why `channels.csv` cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ChannelInfoError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}, line {line}: {message}")]
    Invalid { path: PathBuf, line: u64, message: String },
    /// The run file whose columns the names are checked against could not be read.
    #[error(transparent)]
    Columns(#[from] DataError),
}

impl ChannelTable {
    /// A table of `entries` (a name listed twice keeps its first entry in lookups).
    pub fn new(entries: Vec<ChannelInfo>) -> Self {
        ChannelTable { entries }
    }

    pub fn entries(&self) -> &[ChannelInfo] {
        &self.entries
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The metadata of channel `name`, if there is any.
    pub fn get(&self, name: &str) -> Option<&ChannelInfo> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The subsystem of channel `name`, if known.
    pub fn subsystem(&self, name: &str) -> Option<&str> {
        self.get(name).and_then(|e| e.subsystem.as_deref())
    }

    /// The channels with an interpolation of their own, for [`crate::data::ReadOptions`].
    pub fn interpolations(&self) -> Vec<(String, Interpolation)> {
        self.entries.iter().filter_map(|e| Some((e.name.clone(), e.interpolation?))).collect()
    }

    /// The unit of channel `name`, if known.
    pub fn unit(&self, name: &str) -> Option<&str> {
        self.get(name).and_then(|e| e.unit.as_deref())
    }

    /// The entries of `channels`, in that order (channels without an entry are left out).
    pub fn restricted_to(&self, channels: &[String]) -> ChannelTable {
        ChannelTable { entries: channels.iter().filter_map(|c| self.get(c).cloned()).collect() }
    }

    /// Parses `channels.csv` text; `path` names the file in errors. Every name must be one of
    /// `columns` (the runs' columns) and appear once.
    pub fn parse(text: &[u8], path: &Path, columns: &[String]) -> Result<ChannelTable, ChannelInfoError> {
        let bad = |line: u64, message: String| ChannelInfoError::Invalid { path: path.to_path_buf(), line, message };
        let csv_err = |e: csv::Error| {
            let line = e.position().map(|p| p.line()).unwrap_or(1);
            match e.into_kind() {
                csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
                    bad(line, format!("expected {expected_len} fields, found {len}"))
                }
                csv::ErrorKind::Utf8 { .. } => bad(line, "not valid UTF-8".into()),
                kind => bad(line, format!("malformed CSV: {kind:?}")),
            }
        };
        let mut rdr = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(text);
        let header: Vec<String> =
            rdr.headers().map_err(csv_err)?.iter().map(|h| h.trim_start_matches('\u{feff}').to_string()).collect();
        let mut at = [None; 5];
        for (i, h) in header.iter().enumerate() {
            let Some(k) = COLUMNS.iter().position(|c| c == h) else {
                return Err(bad(1, format!("unknown column `{h}` (the columns are {})", COLUMNS.join(", "))));
            };
            if at[k].replace(i).is_some() {
                return Err(bad(1, format!("column `{h}` appears twice")));
            }
        }
        if at[0].is_none() {
            return Err(bad(1, format!("missing column `name` (the header is {})", COLUMNS.join(","))));
        }
        let mut entries: Vec<ChannelInfo> = Vec::new();
        let mut lines: Vec<u64> = Vec::new();
        for rec in rdr.records() {
            let rec = rec.map_err(csv_err)?;
            let line = rec.position().map(|p| p.line()).unwrap_or(0);
            let cell = |k: usize| at[k].and_then(|i| rec.get(i)).unwrap_or("");
            let name = cell(0);
            if name.is_empty() {
                return Err(bad(line, "column `name` is empty".into()));
            }
            if !columns.iter().any(|c| c == name) {
                let known = columns.iter().filter(|c| *c != crate::data::TIME_COLUMN).cloned().collect::<Vec<_>>();
                return Err(bad(line, format!("unknown channel `{name}` (the runs have: {})", known.join(", "))));
            }
            if let Some(k) = entries.iter().position(|e| e.name == name) {
                return Err(bad(line, format!("channel `{name}` is listed twice (also on line {})", lines[k])));
            }
            let interpolation = match cell(4) {
                "" => None,
                v => match Interpolation::parse(v) {
                    Some(i) => Some(i),
                    None => {
                        return Err(bad(line, format!("interpolation `{v}` of `{name}` is not `linear` or `hold`")));
                    }
                },
            };
            entries.push(ChannelInfo::new(name, cell(1), cell(2), cell(3)).with_interpolation(interpolation));
            lines.push(line);
        }
        Ok(ChannelTable { entries })
    }

    /// Reads `dir/channels.csv` when there is one (`None` when there is not); see
    /// [`ChannelTable::parse`].
    pub fn read(dir: &Path, columns: &[String]) -> Result<Option<ChannelTable>, ChannelInfoError> {
        let path = dir.join(CHANNELS_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let text = crate::fsutil::read_regular(&path, crate::fsutil::MAX_TABLE_BYTES)
            .map_err(|source| ChannelInfoError::Io { path: path.clone(), source })?;
        ChannelTable::parse(&text, &path, columns).map(Some)
    }

    /// The table as `channels.csv` text: the header [`COLUMNS`], then one row per entry, cells
    /// quoted where they need it.
    pub fn to_csv(&self) -> String {
        let mut w = csv::WriterBuilder::new().terminator(csv::Terminator::Any(b'\n')).from_writer(Vec::new());
        let n = if self.entries.iter().any(|e| e.interpolation.is_some()) { 5 } else { 4 };
        let cells = |e: &ChannelInfo| {
            let o = |v: &Option<String>| v.clone().unwrap_or_default();
            let i = e.interpolation.map(|i| i.as_str().to_string()).unwrap_or_default();
            [e.name.clone(), o(&e.unit), o(&e.subsystem), o(&e.description), i]
        };
        let rows = std::iter::once(COLUMNS.map(str::to_string)).chain(self.entries.iter().map(cells));
        for row in rows {
            w.write_record(&row[..n]).expect("writing to memory");
        }
        String::from_utf8(w.into_inner().expect("writing to memory")).expect("the cells are UTF-8")
    }
}

/// The metadata of `channels` (the channels a dataset loads, in their order) from
/// `dir/channels.csv`; empty without the file. The file's names are checked against
/// `columns()`, every column of the runs (called only when the file exists), so that a file
/// listing more channels than a configuration selects is still checked for typos.
pub fn load_for(
    dir: &Path,
    channels: &[String],
    columns: impl FnOnce() -> Result<Vec<String>, DataError>,
) -> Result<ChannelTable, ChannelInfoError> {
    if !dir.join(CHANNELS_FILE).exists() {
        return Ok(ChannelTable::default());
    }
    let all = columns()?;
    Ok(ChannelTable::read(dir, &all)?.unwrap_or_default().restricted_to(channels))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cols(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    fn parse(text: &str) -> Result<ChannelTable, ChannelInfoError> {
        ChannelTable::parse(text.as_bytes(), Path::new("d/channels.csv"), &cols(&["time", "a", "b", "c"]))
    }

    #[test]
    fn parses_empty_cells_any_column_order_and_quotes() {
        let t = parse("subsystem,name,unit\nsteering,a,deg\n,b,\n\"brakes, rear\",c,bar\n").unwrap();
        assert_eq!(t.entries().len(), 3);
        assert_eq!(t.subsystem("a"), Some("steering"));
        assert_eq!(t.unit("a"), Some("deg"));
        assert_eq!(t.get("b"), Some(&ChannelInfo::new("b", "", "", "")));
        assert_eq!(t.subsystem("c"), Some("brakes, rear"));
        assert_eq!(t.get("nope"), None);
        assert!(parse("name,unit,subsystem,description\n").unwrap().is_empty());
    }

    #[test]
    fn bad_files_are_errors_naming_file_and_line() {
        let msg = |text: &str| parse(text).unwrap_err().to_string();
        let m = msg("name,unit,subsystem,description\na,deg,steering,\nwheel_x,m/s,wheels,\n");
        assert!(m.contains("d/channels.csv, line 3") && m.contains("unknown channel `wheel_x`"), "{m}");
        assert!(m.contains("a, b, c") && !m.contains("time,"), "{m}");
        let m = msg("name,unit\na,deg\nb,deg,extra\n");
        assert!(m.contains("line 3") && m.contains("expected 2 fields, found 3"), "{m}");
        let m = msg("name,units\na,deg\n");
        assert!(m.contains("line 1") && m.contains("unknown column `units`"), "{m}");
        let m = msg("unit,subsystem\ndeg,steering\n");
        assert!(m.contains("line 1") && m.contains("missing column `name`"), "{m}");
        let m = msg("name,unit,unit\na,deg,deg\n");
        assert!(m.contains("appears twice"), "{m}");
        let m = msg("name,unit\na,deg\n,deg\n");
        assert!(m.contains("line 3") && m.contains("`name` is empty"), "{m}");
        let m = msg("name,unit\na,deg\nb,\na,rad\n");
        assert!(m.contains("line 4") && m.contains("listed twice (also on line 2)"), "{m}");
        let e = ChannelTable::parse(b"name\n\xff\xfe\n", Path::new("x.csv"), &cols(&["a"])).unwrap_err();
        assert!(e.to_string().contains("x.csv, line 2"), "{e}");
    }

    #[test]
    fn csv_text_round_trips_and_restricts() {
        let t = ChannelTable::new(vec![
            ChannelInfo::new("a", "deg", "steering", "angle, at the knuckle"),
            ChannelInfo::new("b", "", "", "says \"hi\""),
            ChannelInfo::new("c", "-", "", ""),
        ]);
        let text = t.to_csv();
        assert!(
            text.starts_with("name,unit,subsystem,description\na,deg,steering,\"angle, at the knuckle\"\n"),
            "{text}"
        );
        assert_eq!(parse(&text).unwrap(), t);
        let r = t.restricted_to(&cols(&["c", "a", "zz"]));
        assert_eq!(r.entries().iter().map(|e| e.name.as_str()).collect::<Vec<_>>(), ["c", "a"]);
        // Serialised as a plain list with empty cells left out, so bundles stay small.
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(
            json,
            r#"[{"name":"c","unit":"-"},{"name":"a","unit":"deg","subsystem":"steering","description":"angle, at the knuckle"}]"#
        );
        assert_eq!(serde_json::from_str::<ChannelTable>(&json).unwrap(), r);
    }

    #[test]
    fn load_for_reads_columns_only_when_the_file_exists() {
        let d = tempfile::tempdir().unwrap();
        let t = load_for(d.path(), &cols(&["a"]), || panic!("no file: the runs' columns are not needed")).unwrap();
        assert!(t.is_empty());
        std::fs::write(d.path().join(CHANNELS_FILE), "name,subsystem\na,steering\nb,brakes\n").unwrap();
        let t = load_for(d.path(), &cols(&["b"]), || Ok(cols(&["time", "a", "b"]))).unwrap();
        assert_eq!(t.entries(), &[ChannelInfo::new("b", "", "brakes", "")]);
        let e = load_for(d.path(), &cols(&["b"]), || Ok(cols(&["time", "b"]))).unwrap_err().to_string();
        assert!(e.contains("channels.csv, line 2") && e.contains("unknown channel `a`"), "{e}");
    }
}
