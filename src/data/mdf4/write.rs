//! Writing MDF 4.10 files: one sorted data group per channel group, a float64 time master and
//! float32 channels (little-endian, no conversion), records in one DT block or one DZ block
//! (deflate, or transposed deflate as loggers write it). Enough for the simulator's `.mf4`
//! runs and for tests; the reader is tested against files of an independent writer (asammdf).
//!
//! The file is reproducible: the header's start time is 0 and nothing depends on the clock.

use std::io::Write;

/// How the records of each group are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// A DT block.
    None,
    /// A DZ block, deflate.
    Deflate,
    /// A DZ block, transposed (byte columns of the records) then deflated.
    TransposedDeflate,
}

/// One channel to write: name, unit, comment and one value per time stamp of its group.
#[derive(Debug, Clone)]
pub struct ChannelData<'a> {
    pub name: &'a str,
    pub unit: &'a str,
    pub comment: &'a str,
    pub values: Vec<f32>,
}

/// One channel group: its acquisition name, time stamps in seconds, and channels.
#[derive(Debug, Clone)]
pub struct GroupData<'a> {
    pub name: &'a str,
    pub time: Vec<f64>,
    pub channels: Vec<ChannelData<'a>>,
}

/// A file under construction: blocks appended at 8-byte aligned offsets.
struct Out {
    buf: Vec<u8>,
}

impl Out {
    /// Appends a block with `links` and `data`; returns its offset.
    fn block(&mut self, id: &[u8; 2], links: &[u64], data: &[u8]) -> u64 {
        let at = self.buf.len() as u64;
        let len = 24 + 8 * links.len() + data.len();
        self.buf.extend_from_slice(b"##");
        self.buf.extend_from_slice(id);
        self.buf.extend_from_slice(&[0; 4]);
        self.buf.extend_from_slice(&(len as u64).to_le_bytes());
        self.buf.extend_from_slice(&(links.len() as u64).to_le_bytes());
        for l in links {
            self.buf.extend_from_slice(&l.to_le_bytes());
        }
        self.buf.extend_from_slice(data);
        while !self.buf.len().is_multiple_of(8) {
            self.buf.push(0);
        }
        at
    }
    fn text(&mut self, id: &[u8; 2], s: &str) -> u64 {
        if s.is_empty() {
            return 0;
        }
        let mut d = s.as_bytes().to_vec();
        d.push(0);
        self.block(id, &[], &d)
    }
    fn patch(&mut self, block: u64, link: usize, value: u64) {
        let at = block as usize + 24 + 8 * link;
        self.buf[at..at + 8].copy_from_slice(&value.to_le_bytes());
    }
}

/// A CN block's data section: type, sync, data type, bit offset, byte offset, bit count, flags,
/// invalidation bit, precision, reserved, attachments, then six f64 ranges.
fn cn_data(cn_type: u8, sync: u8, data_type: u8, byte_offset: u32, bits: u32) -> Vec<u8> {
    let mut d = vec![cn_type, sync, data_type, 0];
    d.extend_from_slice(&byte_offset.to_le_bytes());
    d.extend_from_slice(&bits.to_le_bytes());
    d.extend_from_slice(&0u32.to_le_bytes());
    d.extend_from_slice(&0u32.to_le_bytes());
    d.extend_from_slice(&[0, 0, 0, 0]);
    d.extend_from_slice(&[0u8; 48]);
    d
}

/// The whole file as bytes. Channels' value counts must equal their group's time stamps
/// (a shorter channel is padded with NaN; extra values are ignored).
pub fn to_bytes(groups: &[GroupData<'_>], compression: Compression) -> Vec<u8> {
    let mut o = Out { buf: Vec::new() };
    let mut id = [0u8; 64];
    id[..8].copy_from_slice(b"MDF     ");
    id[8..16].copy_from_slice(b"4.10    ");
    id[16..24].copy_from_slice(b"checkup ");
    id[28..30].copy_from_slice(&410u16.to_le_bytes());
    o.buf.extend_from_slice(&id);
    let hd = o.block(b"HD", &[0; 6], &[0u8; 32]);
    let fh_md = o.text(
        b"MD",
        "<FHcomment><TX>written by checkup</TX><tool_id>checkup</tool_id><tool_vendor>checkup</tool_vendor><tool_version>1</tool_version></FHcomment>",
    );
    let fh = o.block(b"FH", &[0, fh_md], &[0u8; 16]);
    o.patch(hd, 1, fh);
    let mut prev_dg = None;
    for g in groups {
        let n = g.time.len();
        let record = 8 + 4 * g.channels.len();
        let mut recs = Vec::with_capacity(n * record);
        for (i, &t) in g.time.iter().enumerate() {
            recs.extend_from_slice(&t.to_le_bytes());
            for c in &g.channels {
                recs.extend_from_slice(&c.values.get(i).copied().unwrap_or(f32::NAN).to_le_bytes());
            }
        }
        let data = match compression {
            Compression::None => o.block(b"DT", &[], &recs),
            Compression::Deflate | Compression::TransposedDeflate => {
                let transposed = compression == Compression::TransposedDeflate && n > 1;
                let body = if transposed { transpose(&recs, record) } else { recs.clone() };
                let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
                z.write_all(&body).expect("writing to memory");
                let zipped = z.finish().expect("writing to memory");
                let mut d = b"DT".to_vec();
                d.push(transposed as u8);
                d.push(0);
                d.extend_from_slice(&(record as u32).to_le_bytes());
                d.extend_from_slice(&(recs.len() as u64).to_le_bytes());
                d.extend_from_slice(&(zipped.len() as u64).to_le_bytes());
                d.extend_from_slice(&zipped);
                o.block(b"DZ", &[], &d)
            }
        };
        // Channels: the time master first, then the group's channels, chained.
        let mut cn_offsets = Vec::new();
        let tname = o.text(b"TX", "time");
        let tunit = o.text(b"TX", "s");
        cn_offsets.push(o.block(b"CN", &[0, 0, tname, 0, 0, 0, tunit, 0], &cn_data(2, 1, 4, 0, 64)));
        for (k, c) in g.channels.iter().enumerate() {
            let name = o.text(b"TX", c.name);
            let unit = o.text(b"TX", c.unit);
            let comment = o.text(b"TX", c.comment);
            let byte = 8 + 4 * k as u32;
            cn_offsets.push(o.block(b"CN", &[0, 0, name, 0, 0, 0, unit, comment], &cn_data(0, 0, 4, byte, 32)));
        }
        for w in cn_offsets.windows(2) {
            o.patch(w[0], 0, w[1]);
        }
        let acq = o.text(b"TX", g.name);
        let mut cg = Vec::new();
        cg.extend_from_slice(&0u64.to_le_bytes());
        cg.extend_from_slice(&(n as u64).to_le_bytes());
        cg.extend_from_slice(&0u16.to_le_bytes());
        cg.extend_from_slice(&0u16.to_le_bytes());
        cg.extend_from_slice(&[0; 4]);
        cg.extend_from_slice(&(record as u32).to_le_bytes());
        cg.extend_from_slice(&0u32.to_le_bytes());
        let cg = o.block(b"CG", &[0, cn_offsets[0], acq, 0, 0, 0], &cg);
        let dg = o.block(b"DG", &[0, cg, data, 0], &[0u8; 8]);
        match prev_dg {
            None => o.patch(hd, 0, dg),
            Some(p) => o.patch(p, 0, dg),
        }
        prev_dg = Some(dg);
    }
    o.buf
}

/// The MDF transposition of `data` in records of `columns` bytes: byte column by byte column,
/// a tail shorter than a record left as it is.
fn transpose(data: &[u8], columns: usize) -> Vec<u8> {
    let rows = data.len() / columns;
    let mut out = Vec::with_capacity(data.len());
    for c in 0..columns {
        out.extend((0..rows).map(|r| data[r * columns + c]));
    }
    out.extend_from_slice(&data[rows * columns..]);
    out
}

/// Writes the file atomically ([`crate::fsutil::write_bytes_atomic`]).
pub fn write_file(path: &std::path::Path, groups: &[GroupData<'_>], compression: Compression) -> std::io::Result<()> {
    crate::fsutil::write_bytes_atomic(path, &to_bytes(groups, compression))
}
