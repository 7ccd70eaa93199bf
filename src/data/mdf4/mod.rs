//! ASAM MDF 4.x measurement files (`.mf4`), as data loggers record them: the signals of a run
//! come in several channel groups, each with its own time master and rate.
//!
//! [`Mdf4::parse`] reads the file's structure (groups, channels, units, conversions) and
//! [`Mdf4::signals`] names the numeric channels; [`Mdf4::decode`] decodes the selected ones and brings
//! them onto one time grid ([`super::resample`]).
//!
//! What is read: sorted and unsorted data groups (record ids of 1, 2, 4 or 8 bytes; VLSD
//! records are skipped), DT, DL, HL and DZ data blocks (deflate and transposed deflate),
//! unsigned and signed integers of 1 to 64 bits at any bit offset and IEEE floats of 16, 32
//! and 64 bits, little- or big-endian, the conversions of [`conversion`], and invalidation bits
//! (an invalid sample is a missing one; the resampler bridges it; so is a sample whose physical
//! value is not finite, e.g. a float NaN a logger wrote for "no value"). A group's time comes from
//! its time master channel (`cn_type` 2, or 3 virtual: the record index through its
//! conversion, `cn_sync_type` 1). Strings, byte arrays, structures, arrays, channels with a
//! text conversion and groups without a time master are listed by `checkup inspect` but not
//! read as channels.
//!
//! Names: a channel keeps its name from the file when no other group has a channel of that
//! name; otherwise every channel of that name is called `<group>.<name>`, with `<group>` the
//! group's acquisition name, else its source name, else `group<k>` (k: 0-based index of the
//! group in file order). A name still taken after that gets `#<j>` appended (j: the channel's
//! 0-based index in its group). A channel named `time` is always qualified (the name is the
//! time column's).
//!
//! Every problem is a [`DataError::Mdf4`] naming the file, the block type and its offset.

mod blocks;
pub mod conversion;
mod datablocks;
mod records;
pub mod write;

use std::collections::{HashMap, HashSet};
use std::path::Path;

pub use blocks::Mdf4Error;
use blocks::{File, Result};
pub use conversion::Conversion;
pub use records::type_name;
use records::{Layout, Validity};

use super::resample::Interpolation;
use super::{DataError, TIME_COLUMN};

/// The largest MDF4 file read (16 GiB); it is read into memory whole.
pub const MAX_FILE_BYTES: u64 = 16 << 30;

/// The structure of an MDF 4 file.
#[derive(Debug, Clone)]
pub struct Mdf4 {
    /// Version from the identification block, e.g. 410.
    pub version: u16,
    /// The channel groups with fixed-length records, in file order (VLSD groups left out).
    pub groups: Vec<Group>,
    data_groups: Vec<DataGroup>,
}

#[derive(Debug, Clone)]
struct DataGroup {
    offset: u64,
    data_link: u64,
    record_id_size: u8,
    /// `(record id, record length or None for VLSD, index into Mdf4::groups for fixed ones)`.
    records: Vec<(u64, Option<usize>, Option<usize>)>,
}

/// One channel group: records of one layout, one time master.
#[derive(Debug, Clone)]
pub struct Group {
    /// Acquisition name, else source name, else empty.
    pub name: String,
    /// The name that qualifies duplicate channel names: `name`, or `group<k>` when empty.
    pub label: String,
    /// File offset of the CG block.
    pub offset: u64,
    /// Records the group says it holds.
    pub cycles: u64,
    /// The time master, if the group has one.
    pub master: Option<Channel>,
    /// Why the group has no usable time master (e.g. its master is an angle).
    pub master_problem: Option<String>,
    /// The other channels, in file order.
    pub channels: Vec<Channel>,
    data_group: usize,
    data_bytes: u32,
    inval_bytes: u32,
}

/// One channel of a group.
#[derive(Debug, Clone)]
pub struct Channel {
    /// Name as in the file.
    pub name: String,
    pub unit: String,
    pub comment: String,
    pub conversion: Conversion,
    /// File offset of the CN block.
    pub offset: u64,
    /// e.g. `float LE 64-bit`.
    pub data_type: String,
    /// Why the channel is not read as numbers (`None`: it is).
    pub unsupported: Option<String>,
    /// `cn_flags` bit 6: the file marks the values as discrete.
    pub discrete: bool,
    /// `cn_type` 3: the value is the record index through the conversion.
    virtual_master: bool,
    layout: Layout,
    validity: Validity,
}

impl Channel {
    /// The interpolation this reader gives the channel unless the channel metadata says
    /// otherwise: zero-order hold when the file marks it discrete, when its conversion is a
    /// table without interpolation or a range table, or when it is an integer of at most 8 bits
    /// without a conversion (flags, gears, states); linear otherwise.
    pub fn default_interpolation(&self) -> Interpolation {
        let small_int =
            !self.layout.is_float() && self.layout.bit_count <= 8 && self.conversion == Conversion::Identity;
        if self.discrete || self.conversion.is_stepwise() || small_int {
            Interpolation::Hold
        } else {
            Interpolation::Linear
        }
    }
}

/// A numeric channel under its run-file name ([`Mdf4::signals`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Signal {
    pub name: String,
    /// Index into [`Mdf4::groups`].
    pub group: usize,
    /// Index into the group's `channels`.
    pub channel: usize,
}

/// The decoded samples of one signal: its group's time axis and its physical values, NaN
/// where a sample is invalid. `time` and `values` have the group's record count.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    pub time: std::sync::Arc<Vec<f64>>,
    pub values: Vec<f64>,
}

impl Mdf4 {
    /// Parses the structure of the file in `bytes` (the data blocks are not decoded).
    pub fn parse(bytes: &[u8]) -> std::result::Result<Mdf4, Mdf4Error> {
        let file = File::new(bytes)?;
        let hd = file.block(blocks::ID_BLOCK_LEN as u64, &[b"HD"], "header")?;
        let mut groups = Vec::new();
        let mut data_groups = Vec::new();
        for dg in file.chain(hd.link(0), &[b"DG"], 0, "data group list")? {
            let record_id_size = dg.u8(0)?;
            if !matches!(record_id_size, 0 | 1 | 2 | 4 | 8) {
                return dg.err(format!("record id size {record_id_size} is not 0, 1, 2, 4 or 8"));
            }
            let mut records = Vec::new();
            for cg in file.chain(dg.link(1), &[b"CG"], 0, "channel group list")? {
                let record_id = cg.u64(0)?;
                let cycles = cg.u64(8)?;
                let flags = cg.u16(16)?;
                let data_bytes = cg.u32(24)?;
                let inval_bytes = cg.u32(28)?;
                if records.iter().any(|r: &(u64, _, _)| r.0 == record_id) && record_id_size > 0 {
                    return cg.err(format!("record id {record_id} is used by two groups of the data group"));
                }
                if flags & 1 == 1 {
                    records.push((record_id, None, None));
                    continue;
                }
                let index = groups.len();
                let group = read_group(&file, &cg, index, data_groups.len(), cycles, data_bytes, inval_bytes)?;
                records.push((record_id, Some(data_bytes as usize + inval_bytes as usize), Some(index)));
                groups.push(group);
            }
            if record_id_size == 0 && records.len() > 1 {
                return dg.err(format!("{} channel groups share the data group without record ids", records.len()));
            }
            data_groups.push(DataGroup { offset: dg.offset, data_link: dg.link(2), record_id_size, records });
        }
        Ok(Mdf4 { version: file.version, groups, data_groups })
    }

    /// The numeric channels of groups with a time master, under unique names (module docs).
    pub fn signals(&self) -> Vec<Signal> {
        let mut count: HashMap<&str, usize> = HashMap::new();
        for g in self.groups.iter().filter(|g| g.master.is_some()) {
            for c in g.channels.iter().filter(|c| c.unsupported.is_none()) {
                *count.entry(c.name.as_str()).or_default() += 1;
            }
        }
        let mut taken = HashSet::new();
        let mut out = Vec::new();
        for (gi, g) in self.groups.iter().enumerate().filter(|(_, g)| g.master.is_some()) {
            for (ci, c) in g.channels.iter().enumerate().filter(|(_, c)| c.unsupported.is_none()) {
                let mut name = if count[c.name.as_str()] > 1 || c.name == TIME_COLUMN {
                    format!("{}.{}", g.label, c.name)
                } else {
                    c.name.clone()
                };
                if taken.contains(&name) {
                    name = format!("{name}#{ci}");
                }
                taken.insert(name.clone());
                out.push(Signal { name, group: gi, channel: ci });
            }
        }
        out
    }

    /// The time axis and values of `signals`, decoding each data group once.
    pub fn decode(&self, bytes: &[u8], signals: &[&Signal]) -> std::result::Result<Vec<Samples>, Mdf4Error> {
        let file = File::new(bytes)?;
        let mut records: HashMap<usize, Vec<u8>> = HashMap::new();
        let mut times: HashMap<usize, std::sync::Arc<Vec<f64>>> = HashMap::new();
        let mut out = Vec::with_capacity(signals.len());
        for s in signals {
            let g = &self.groups[s.group];
            if !records.contains_key(&s.group) {
                for (gi, recs) in self.group_records(&file, g.data_group)? {
                    records.insert(gi, recs);
                }
            }
            let recs = &records[&s.group];
            if let std::collections::hash_map::Entry::Vacant(e) = times.entry(s.group) {
                e.insert(std::sync::Arc::new(self.time_of(s.group, recs)?));
            }
            let values = channel_values(g, &g.channels[s.channel], recs);
            out.push(Samples { time: times[&s.group].clone(), values });
        }
        Ok(out)
    }

    /// The time axis of every group with a time master, for listings (`None` for the others).
    pub fn group_times(&self, bytes: &[u8]) -> std::result::Result<Vec<Option<Vec<f64>>>, Mdf4Error> {
        let file = File::new(bytes)?;
        let mut out = vec![None; self.groups.len()];
        for dgi in 0..self.data_groups.len() {
            if !self.groups.iter().any(|g| g.data_group == dgi && g.master.is_some()) {
                continue;
            }
            for (gi, recs) in self.group_records(&file, dgi)? {
                if self.groups[gi].master.is_some() {
                    out[gi] = Some(self.time_of(gi, &recs)?);
                }
            }
        }
        Ok(out)
    }

    fn time_of(&self, gi: usize, recs: &[u8]) -> Result<Vec<f64>> {
        let g = &self.groups[gi];
        let Some(m) = &g.master else {
            return blocks::err("CG", g.offset, g.master_problem.clone().unwrap_or_else(|| "no time master".into()));
        };
        let time = channel_values(g, m, recs);
        let mut prev = f64::NEG_INFINITY;
        for (i, &t) in time.iter().enumerate() {
            if t.is_nan() {
                continue;
            }
            if !t.is_finite() || t <= prev {
                return blocks::err(
                    "CN",
                    m.offset,
                    format!(
                        "time master `{}` of group `{}`: time {t} s at record {i} does not increase (previous {prev} s)",
                        m.name, g.label
                    ),
                );
            }
            prev = t;
        }
        Ok(time)
    }

    /// The records of every fixed-length group of data group `dgi`, ids stripped.
    fn group_records(&self, file: &File<'_>, dgi: usize) -> Result<Vec<(usize, Vec<u8>)>> {
        let dg = &self.data_groups[dgi];
        let bytes = datablocks::group_bytes(file, dg.data_link)?;
        let short = |gi: usize, have: usize| {
            let g = &self.groups[gi];
            let len = g.data_bytes as u64 + g.inval_bytes as u64;
            blocks::err(
                "DG",
                dg.offset,
                format!(
                    "group `{}` holds {} records of {len} bytes, its data blocks end after {have} bytes: the file is truncated",
                    g.label, g.cycles
                ),
            )
        };
        if dg.record_id_size == 0 {
            let Some(&(_, Some(len), Some(gi))) = dg.records.first() else {
                return Ok(Vec::new());
            };
            let need = (self.groups[gi].cycles as u128) * len as u128;
            if need > bytes.len() as u128 {
                return short(gi, bytes.len());
            }
            let mut bytes = bytes;
            bytes.truncate(need as usize);
            return Ok(vec![(gi, bytes)]);
        }
        let id_len = dg.record_id_size as usize;
        let mut parts: HashMap<u64, Vec<u8>> = HashMap::new();
        let mut at = 0usize;
        while at < bytes.len() {
            let Some(idb) = bytes.get(at..at + id_len) else {
                return blocks::err("DG", dg.offset, format!("a record id is cut off at byte {at} of the data"));
            };
            let mut id = [0u8; 8];
            id[..id_len].copy_from_slice(idb);
            let id = u64::from_le_bytes(id);
            let Some(&(_, len, _)) = dg.records.iter().find(|r| r.0 == id) else {
                return blocks::err(
                    "DG",
                    dg.offset,
                    format!("record id {id} at byte {at} of the data belongs to no channel group"),
                );
            };
            at += id_len;
            let len = match len {
                Some(l) => l,
                None => match bytes.get(at..at + 4) {
                    Some(b) => {
                        at += 4;
                        u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize
                    }
                    None => {
                        return blocks::err(
                            "DG",
                            dg.offset,
                            format!("a VLSD length is cut off at byte {at} of the data"),
                        );
                    }
                },
            };
            let Some(rec) = at.checked_add(len).and_then(|end| bytes.get(at..end)) else {
                return blocks::err(
                    "DG",
                    dg.offset,
                    format!("record id {id} at byte {} of the data is cut off", at - id_len),
                );
            };
            if dg.records.iter().any(|r| r.0 == id && r.1.is_some()) {
                parts.entry(id).or_default().extend_from_slice(rec);
            }
            at += len;
        }
        let mut out = Vec::new();
        for &(id, len, gi) in &dg.records {
            let (Some(len), Some(gi)) = (len, gi) else { continue };
            let mut recs = parts.remove(&id).unwrap_or_default();
            let have = (recs.len() / len.max(1)) as u64;
            if have < self.groups[gi].cycles {
                return short(gi, recs.len());
            }
            recs.truncate(self.groups[gi].cycles as usize * len);
            out.push((gi, recs));
        }
        Ok(out)
    }
}

fn read_group(
    file: &File<'_>,
    cg: &blocks::Block<'_>,
    index: usize,
    data_group: usize,
    cycles: u64,
    data_bytes: u32,
    inval_bytes: u32,
) -> Result<Group> {
    let mut name = file.text(cg.link(2), "group acquisition name")?;
    if name.is_empty() && cg.link(3) != 0 {
        let si = file.block(cg.link(3), &[b"SI"], "group source")?;
        name = file.text(si.link(0), "source name")?;
    }
    let label = if name.is_empty() { format!("group{index}") } else { name.clone() };
    let record_len = data_bytes as usize + inval_bytes as usize;
    let mut master = None;
    let mut master_problem = Some("the group has no master channel".to_string());
    let empty = record_len == 0;
    let mut channels = Vec::new();
    for cn in file.chain(cg.link(1), &[b"CN"], 0, "channel list")? {
        let cn_type = cn.u8(0)?;
        let sync = cn.u8(1)?;
        let layout =
            Layout { data_type: cn.u8(2)?, bit_offset: cn.u8(3)?, byte_offset: cn.u32(4)?, bit_count: cn.u32(8)? };
        let flags = cn.u32(12)?;
        let validity = if flags & 1 == 1 {
            Validity::Never
        } else if flags & 2 == 2 {
            Validity::Bit { data_bytes, bit: cn.u32(16)? }
        } else {
            Validity::Always
        };
        let conversion = Conversion::read(file, cn.link(4))?;
        let mut unit = file.text(cn.link(6), "channel unit")?;
        if unit.is_empty() && cn.link(4) != 0 {
            let cc = file.block(cn.link(4), &[b"CC"], "channel conversion")?;
            unit = file.text(cc.link(1), "conversion unit")?;
        }
        let is_master = matches!(cn_type, 2 | 3);
        let virtual_master = cn_type == 3;
        let unsupported = if !conversion.is_numeric() {
            Some(format!("its conversion is {}", conversion.describe()))
        } else if cn.link(1) != 0 {
            Some("structures and arrays are not read".to_string())
        } else if virtual_master {
            None
        } else if !matches!(cn_type, 0 | 2 | 4 | 5) {
            Some(format!("channel type {cn_type} (variable length or virtual) is not read"))
        } else {
            layout.problem(data_bytes).or_else(|| validity.problem(record_len))
        };
        let ch = Channel {
            name: file.text(cn.link(2), "channel name")?,
            unit,
            comment: file.text(cn.link(7), "channel comment")?,
            conversion,
            offset: cn.offset,
            data_type: if virtual_master {
                "virtual (record index)".into()
            } else {
                type_name(layout.data_type, layout.bit_count)
            },
            unsupported,
            discrete: flags & (1 << 6) != 0,
            virtual_master,
            layout,
            validity,
        };
        if is_master {
            if sync != 1 {
                let kind =
                    ["none", "time", "angle", "distance", "index"].get(sync as usize).copied().unwrap_or("unknown");
                master_problem = Some(format!("its master `{}` is not a time (sync type {kind})", ch.name));
            } else if let Some(why) = &ch.unsupported {
                master_problem = Some(format!("its time master `{}` cannot be read: {why}", ch.name));
            } else {
                master_problem = None;
                master = Some(ch);
            }
            continue;
        }
        channels.push(ch);
    }
    if empty {
        // Records of 0 bytes hold nothing to read, and their count cannot be checked against data.
        master = None;
        master_problem = Some("its records have 0 bytes".into());
    }
    Ok(Group {
        name,
        label,
        offset: cg.offset,
        cycles,
        master,
        master_problem,
        channels,
        data_group,
        data_bytes,
        inval_bytes,
    })
}

/// Physical values of `c` in the group's records, NaN where invalid or not finite.
fn channel_values(g: &Group, c: &Channel, recs: &[u8]) -> Vec<f64> {
    let len = g.data_bytes as usize + g.inval_bytes as usize;
    let n = g.cycles as usize;
    let float = c.layout.is_float();
    if c.virtual_master {
        return (0..n).map(|i| c.conversion.apply(i as f64, false)).collect();
    }
    if len == 0 {
        return vec![f64::NAN; n];
    }
    let identity = c.conversion == Conversion::Identity;
    recs.chunks_exact(len)
        .take(n)
        .map(|r| {
            if !c.validity.is_valid(r) {
                return f64::NAN;
            }
            let raw = c.layout.raw(r);
            let v = if identity { raw } else { c.conversion.apply(raw, float) };
            if v.is_finite() { v } else { f64::NAN }
        })
        .collect()
}

/// Reads the file (regular files only, at most [`MAX_FILE_BYTES`]).
pub fn read_bytes(path: &Path) -> std::result::Result<Vec<u8>, DataError> {
    crate::fsutil::read_regular(path, MAX_FILE_BYTES)
        .map_err(|source| DataError::Io { path: path.to_path_buf(), source })
}

/// An MDF error as the data error naming `path`.
pub fn located(path: &Path, e: Mdf4Error) -> DataError {
    DataError::Mdf4 { path: path.to_path_buf(), block: e.block, offset: e.offset, message: e.message }
}

fn at(path: &Path) -> impl Fn(Mdf4Error) -> DataError + '_ {
    move |e| located(path, e)
}

/// Column names as a run file would have them: `time`, then every signal's name.
pub(crate) fn read_header(path: &Path) -> std::result::Result<Vec<String>, DataError> {
    let bytes = read_bytes(path)?;
    let m = Mdf4::parse(&bytes).map_err(at(path))?;
    Ok(std::iter::once(TIME_COLUMN.to_string()).chain(m.signals().into_iter().map(|s| s.name)).collect())
}

/// The selected signals (`wanted`, or every signal in order) with their samples and default
/// interpolation, ready for the resampler.
pub(crate) fn read_signals(
    path: &Path,
    wanted: Option<&[String]>,
) -> std::result::Result<Vec<(String, Samples, Interpolation)>, DataError> {
    let bytes = read_bytes(path)?;
    let m = Mdf4::parse(&bytes).map_err(at(path))?;
    let signals = m.signals();
    let header: Vec<String> =
        std::iter::once(TIME_COLUMN.to_string()).chain(signals.iter().map(|s| s.name.clone())).collect();
    let wanted = match wanted {
        Some(w) => Some(w),
        None if signals.is_empty() => {
            return Err(DataError::NoChannels { path: path.to_path_buf() });
        }
        None => None,
    };
    if let Some(w) = wanted {
        for name in w {
            if !header.contains(name)
                && let Some(why) = m.unreadable(name)
            {
                return Err(DataError::NotNumericChannel {
                    path: path.to_path_buf(),
                    channel: name.clone(),
                    reason: why,
                });
            }
        }
    }
    let (_, selected) = super::select_columns(path, &header, wanted)?;
    let chosen: Vec<&Signal> = selected.iter().map(|&i| &signals[i - 1]).collect();
    let samples = m.decode(&bytes, &chosen).map_err(at(path))?;
    Ok(chosen
        .iter()
        .zip(samples)
        .map(|(s, smp)| (s.name.clone(), smp, m.groups[s.group].channels[s.channel].default_interpolation()))
        .collect())
}

impl Mdf4 {
    /// Why a channel of this file name cannot be read, when it is in the file but not a signal.
    fn unreadable(&self, name: &str) -> Option<String> {
        for g in &self.groups {
            for c in g.channels.iter().filter(|c| c.name == name || format!("{}.{}", g.label, c.name) == name) {
                if let Some(why) = &c.unsupported {
                    return Some(why.clone());
                }
                if let Some(why) = &g.master_problem {
                    return Some(format!("group `{}`: {why}", g.label));
                }
            }
        }
        None
    }
}
