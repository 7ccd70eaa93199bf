//! The record bytes of a data group: one DT block, or a DZ block (deflate, or transposed
//! deflate), or a DL list of them (possibly under an HL header), concatenated in list order.
//! Records may straddle block boundaries, so the pieces are joined before records are cut.

use std::io::Read;

use super::blocks::{Block, File, Result};

/// The most bytes one data group may decode to (8 GiB): beyond a sensor run, and a guard
/// against a corrupted length asking for an absurd allocation.
const MAX_GROUP_BYTES: u64 = 8 << 30;
/// Deflate cannot shrink data by more than about 1032:1; a DZ claiming more is corrupted.
const MAX_DEFLATE_RATIO: u64 = 1100;

/// The record bytes the data link `link` of a data group points to (empty for link 0).
pub fn group_bytes(file: &File<'_>, link: u64) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    if link != 0 {
        append(file, link, &mut out, true)?;
    }
    Ok(out)
}

fn append(file: &File<'_>, link: u64, out: &mut Vec<u8>, lists_allowed: bool) -> Result<()> {
    let kinds: &[&[u8; 2]] = if lists_allowed {
        &[b"DT", b"DZ", b"DL", b"HL", b"DV", b"DI", b"RD"]
    } else {
        &[b"DT", b"DZ", b"DV", b"DI", b"RD"]
    };
    let b = file.block(link, kinds, "data block")?;
    match &b.kind {
        b"DT" => push(&b, out, b.data),
        b"DZ" => {
            let data = inflate(&b)?;
            push(&b, out, &data)
        }
        b"DL" => {
            for dl in file.chain(link, &[b"DL"], 0, "data list")? {
                let count = dl.u32(4)? as usize;
                if count + 1 > dl.link_count() {
                    return dl.err(format!("lists {count} data blocks but has only {} links", dl.link_count()));
                }
                for i in 0..count {
                    let l = dl.link(1 + i);
                    if l != 0 {
                        append(file, l, out, false)?;
                    }
                }
            }
            Ok(())
        }
        b"HL" => {
            let first = b.link(0);
            if first == 0 {
                return Ok(());
            }
            let dl = file.block(first, &[b"DL"], "header list's data list")?;
            append(file, dl.offset, out, true)
        }
        _ => b.err("column-oriented (DV/DI) and reduction (RD) data blocks are not supported"),
    }
}

fn push(b: &Block<'_>, out: &mut Vec<u8>, data: &[u8]) -> Result<()> {
    if out.len() as u64 + data.len() as u64 > MAX_GROUP_BYTES {
        return b.err(format!("the data group's records exceed the limit of {MAX_GROUP_BYTES} bytes"));
    }
    out.extend_from_slice(data);
    Ok(())
}

/// The original bytes of a DZ block. Data section: `org_block_type [2]`, `zip_type u8`
/// (0 deflate, 1 transposition + deflate), reserved u8, `zip_parameter u32` (the columns of
/// the transposition: the record length), `org_data_length u64`, `data_length u64`, then the
/// zlib stream.
fn inflate(b: &Block<'_>) -> Result<Vec<u8>> {
    let org = b.bytes(0, 2)?;
    if org != b"DT" {
        return b.err(format!("compressed {} blocks are not supported here (only DT)", String::from_utf8_lossy(org)));
    }
    let zip_type = b.u8(2)?;
    let columns = b.u32(4)? as u64;
    let org_len = b.u64(8)?;
    let data_len = b.u64(16)?;
    let stream = match usize::try_from(data_len).ok().and_then(|n| b.data.get(24..24usize.checked_add(n)?)) {
        Some(s) => s,
        None => {
            return b.err(format!(
                "compressed length {data_len} runs past the block's {} data bytes: the file is truncated or corrupted",
                b.data.len().saturating_sub(24)
            ));
        }
    };
    if org_len > MAX_GROUP_BYTES || org_len > data_len.saturating_mul(MAX_DEFLATE_RATIO).saturating_add(1024) {
        return b.err(format!("original length {org_len} is implausible for {data_len} compressed bytes"));
    }
    if zip_type > 1 {
        return b.err(format!("compression type {zip_type} is not supported (0 deflate, 1 transposed deflate)"));
    }
    let mut data = Vec::with_capacity(org_len.min(64 << 20) as usize);
    let mut z = flate2::read::ZlibDecoder::new(stream).take(org_len + 1);
    if let Err(e) = z.read_to_end(&mut data) {
        return b.err(format!("the deflate stream is corrupted: {e}"));
    }
    if data.len() as u64 != org_len {
        return b.err(format!("the deflate stream gives {} bytes, the block says {org_len}", data.len()));
    }
    if zip_type == 1 {
        if columns == 0 {
            return b.err("transposed deflate with 0 columns");
        }
        data = untranspose(&data, columns as usize);
    }
    Ok(data)
}

/// Undoes the MDF transposition: the first `rows · columns` bytes (`rows = len / columns`) were
/// stored column by column; the remaining bytes follow unchanged.
fn untranspose(data: &[u8], columns: usize) -> Vec<u8> {
    let rows = data.len() / columns;
    let body = rows * columns;
    let mut out = vec![0u8; data.len()];
    for c in 0..columns {
        let col = &data[c * rows..(c + 1) * rows];
        for (r, &v) in col.iter().enumerate() {
            out[r * columns + c] = v;
        }
    }
    out[body..].copy_from_slice(&data[body..]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn untranspose_keeps_the_tail() {
        // 2 records of 3 bytes stored column by column, then 2 tail bytes.
        let stored = [1, 4, 2, 5, 3, 6, 7, 8];
        assert_eq!(untranspose(&stored, 3), vec![1, 2, 3, 4, 5, 6, 7, 8]);
    }
}
