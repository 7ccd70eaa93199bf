//! The MDF 4 block structure: the identification block, block headers and links, and the
//! metadata blocks a numeric reader needs (HD, DG, CG, CN, CC, TX/MD, SI).
//!
//! Every block starts with a 24-byte header: a 4-byte id (`##DG`), 4 reserved bytes, the block
//! length (u64, header included) and the number of links (u64), then `link_count` u64 file
//! offsets (0 = none), then the block's data section. All integers are little-endian. Every read
//! here is bounds-checked against the block and the file, and a problem is a [`Mdf4Error`]
//! naming the block type and its file offset.

use std::fmt;

/// Size of the identification block at the start of every MDF file.
pub const ID_BLOCK_LEN: usize = 64;
/// Size of a block header: id, reserved, length, link count.
pub const HEADER_LEN: usize = 24;
/// The most links one block may have: far beyond any real block (a DL lists at most a few
/// thousand data blocks), and small enough that a corrupted count cannot allocate much.
const MAX_LINKS: u64 = 1 << 20;

/// A problem at one place of an MDF 4 file: the block type (`ID`, `DG`, `DZ`, ...) and its offset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mdf4Error {
    /// Block type without the `##`, e.g. `CN`; `ID` for the identification block.
    pub block: String,
    /// File offset of the block.
    pub offset: u64,
    pub message: String,
}

impl fmt::Display for Mdf4Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} block at offset {}: {}", self.block, self.offset, self.message)
    }
}

pub type Result<T> = std::result::Result<T, Mdf4Error>;

pub fn err<T>(block: &str, offset: u64, message: impl Into<String>) -> Result<T> {
    Err(Mdf4Error { block: block.to_string(), offset, message: message.into() })
}

/// One block of the file: its type, offset, links and data section (borrowed from the file).
#[derive(Debug, Clone, Copy)]
pub struct Block<'a> {
    /// Type without `##`, e.g. `CG`.
    pub kind: [u8; 2],
    pub offset: u64,
    links: &'a [u8],
    /// The data section (after the links), as long as the header says.
    pub data: &'a [u8],
}

impl<'a> Block<'a> {
    /// The block type as text (`CG`).
    pub fn kind_str(&self) -> String {
        String::from_utf8_lossy(&self.kind).into_owned()
    }

    pub fn link_count(&self) -> usize {
        self.links.len() / 8
    }

    /// Link `i` (0 when the block has fewer links: an absent optional link).
    pub fn link(&self, i: usize) -> u64 {
        self.links.get(i * 8..i * 8 + 8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes"))).unwrap_or(0)
    }

    fn need(&self, at: usize, n: usize) -> Result<&'a [u8]> {
        match at.checked_add(n).and_then(|end| self.data.get(at..end)) {
            Some(b) => Ok(b),
            None => err(
                &self.kind_str(),
                self.offset,
                format!("data section of {} bytes is too short (needs {} bytes at {at})", self.data.len(), n),
            ),
        }
    }
    pub fn u8(&self, at: usize) -> Result<u8> {
        Ok(self.need(at, 1)?[0])
    }
    pub fn u16(&self, at: usize) -> Result<u16> {
        Ok(u16::from_le_bytes(self.need(at, 2)?.try_into().expect("2 bytes")))
    }
    pub fn u32(&self, at: usize) -> Result<u32> {
        Ok(u32::from_le_bytes(self.need(at, 4)?.try_into().expect("4 bytes")))
    }
    pub fn u64(&self, at: usize) -> Result<u64> {
        Ok(u64::from_le_bytes(self.need(at, 8)?.try_into().expect("8 bytes")))
    }
    pub fn f64(&self, at: usize) -> Result<f64> {
        Ok(f64::from_le_bytes(self.need(at, 8)?.try_into().expect("8 bytes")))
    }
    pub fn bytes(&self, at: usize, n: usize) -> Result<&'a [u8]> {
        self.need(at, n)
    }
    /// A problem with this block.
    pub fn err<T>(&self, message: impl Into<String>) -> Result<T> {
        err(&self.kind_str(), self.offset, message)
    }
}

/// The bytes of an MDF 4 file, read block by block.
#[derive(Debug, Clone, Copy)]
pub struct File<'a> {
    pub bytes: &'a [u8],
    /// Version from the identification block, e.g. 410 for 4.10.
    pub version: u16,
}

impl<'a> File<'a> {
    /// Checks the identification block: `MDF     ` (or an unfinalised `UnFinMF `) and version 4.x.
    pub fn new(bytes: &'a [u8]) -> Result<File<'a>> {
        if bytes.len() < ID_BLOCK_LEN {
            return err(
                "ID",
                0,
                format!("the file has {} bytes, fewer than the 64 of an MDF identification block", bytes.len()),
            );
        }
        let magic = &bytes[0..8];
        if magic == b"UnFinMF " {
            return err(
                "ID",
                0,
                "the file is not finalised (the recorder did not close it): finalise it with the recorder's tool or asammdf first",
            );
        }
        if magic != b"MDF     " {
            return err("ID", 0, "not an MDF file (it does not start with `MDF     `)");
        }
        let version = u16::from_le_bytes([bytes[28], bytes[29]]);
        if !(400..500).contains(&version) {
            return err(
                "ID",
                0,
                format!("MDF version {}.{:02} is not supported (only 4.x)", version / 100, version % 100),
            );
        }
        Ok(File { bytes, version })
    }

    /// The block at `offset`, expected to be one of `kinds` (e.g. `[b"DT", b"DZ"]`).
    pub fn block(&self, offset: u64, kinds: &[&[u8; 2]], what: &str) -> Result<Block<'a>> {
        let expected = || kinds.iter().map(|k| String::from_utf8_lossy(*k).into_owned()).collect::<Vec<_>>().join("/");
        let at = usize::try_from(offset).ok().filter(|&o| o >= ID_BLOCK_LEN && o <= self.bytes.len());
        let Some(at) = at else {
            return err(
                &expected(),
                offset,
                format!("{what}: the link points outside the file ({} bytes)", self.bytes.len()),
            );
        };
        let Some(head) = self.bytes.get(at..at + HEADER_LEN) else {
            return err(&expected(), offset, format!("{what}: the block header is cut off at the end of the file"));
        };
        if &head[0..2] != b"##" {
            return err(&expected(), offset, format!("{what}: no block starts here (expected `##`)"));
        }
        let kind = [head[2], head[3]];
        if !kinds.iter().any(|k| **k == kind) {
            return err(
                &String::from_utf8_lossy(&kind),
                offset,
                format!("{what}: expected a {} block here", expected()),
            );
        }
        let name = String::from_utf8_lossy(&kind).into_owned();
        let len = u64::from_le_bytes(head[8..16].try_into().expect("8 bytes"));
        let links = u64::from_le_bytes(head[16..24].try_into().expect("8 bytes"));
        if links > MAX_LINKS {
            return err(&name, offset, format!("link count {links} is implausible"));
        }
        let links_end = HEADER_LEN as u64 + links * 8;
        if len < links_end {
            return err(&name, offset, format!("block length {len} is shorter than its header and {links} links"));
        }
        let end = offset.checked_add(len).filter(|&e| e <= self.bytes.len() as u64);
        let Some(end) = end else {
            return err(
                &name,
                offset,
                format!(
                    "block length {len} runs past the end of the file ({} bytes): the file is truncated",
                    self.bytes.len()
                ),
            );
        };
        let (start, mid, end) = (at, at + links_end as usize, end as usize);
        Ok(Block { kind, offset, links: &self.bytes[start + HEADER_LEN..mid], data: &self.bytes[mid..end] })
    }

    /// The text of a TX block, or the content of an MD block's XML with its tags removed
    /// (`<TX>km/h</TX>` gives `km/h`); empty for link 0.
    pub fn text(&self, offset: u64, what: &str) -> Result<String> {
        if offset == 0 {
            return Ok(String::new());
        }
        let b = self.block(offset, &[b"TX", b"MD"], what)?;
        let raw = b.data.split(|&c| c == 0).next().unwrap_or(&[]);
        let s = String::from_utf8_lossy(raw).into_owned();
        Ok(if &b.kind == b"MD" { strip_xml(&s) } else { s })
    }

    /// Follows a linked list from `first` through link `next` of each block, refusing a cycle.
    pub fn chain(&self, first: u64, kinds: &[&[u8; 2]], next: usize, what: &str) -> Result<Vec<Block<'a>>> {
        let mut out = Vec::new();
        let mut seen = std::collections::HashSet::new();
        let mut at = first;
        while at != 0 {
            if !seen.insert(at) {
                let b = self.block(at, kinds, what)?;
                return b.err(format!("{what}: the list loops back to this block"));
            }
            let b = self.block(at, kinds, what)?;
            at = b.link(next);
            out.push(b);
        }
        Ok(out)
    }
}

/// The text content of a small XML fragment: tags removed, the common entities decoded, trimmed.
/// MD blocks of units and names hold e.g. `<CNcomment><TX>wheel speed</TX></CNcomment>`; only
/// the first `<TX>` element counts when there is one.
fn strip_xml(s: &str) -> String {
    let inner = match (s.find("<TX>"), s.find("</TX>")) {
        (Some(a), Some(b)) if a + 4 <= b => &s[a + 4..b],
        _ => s,
    };
    let mut out = String::with_capacity(inner.len());
    let mut in_tag = false;
    for c in inner.chars() {
        match c {
            '<' => in_tag = true,
            '>' => in_tag = false,
            c if !in_tag => out.push(c),
            _ => {}
        }
    }
    out.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
        .trim()
        .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xml_text_is_the_tx_element() {
        assert_eq!(strip_xml("<CNcomment><TX>a &amp; b</TX><foo>x</foo></CNcomment>"), "a & b");
        assert_eq!(strip_xml("<x>km/h</x>"), "km/h");
    }

    #[test]
    fn short_and_foreign_files_are_refused_at_the_id_block() {
        let e = File::new(b"MDF").unwrap_err();
        assert_eq!((e.block.as_str(), e.offset), ("ID", 0));
        let mut b = vec![0u8; 64];
        b[..8].copy_from_slice(b"MDF     ");
        b[28..30].copy_from_slice(&330u16.to_le_bytes());
        assert!(File::new(&b).unwrap_err().message.contains("3.30"));
    }
}
