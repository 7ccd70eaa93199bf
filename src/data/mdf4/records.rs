//! Channel values out of fixed-length records: integers of 1 to 64 bits at any bit offset in
//! either byte order, IEEE floats of 16, 32 and 64 bits in either byte order, and the
//! invalidation bits after the record's data bytes.

/// `cn_data_type` values this reader decodes.
pub const UINT_LE: u8 = 0;
pub const UINT_BE: u8 = 1;
pub const INT_LE: u8 = 2;
pub const INT_BE: u8 = 3;
pub const FLOAT_LE: u8 = 4;
pub const FLOAT_BE: u8 = 5;

/// Names of `cn_data_type` values, for listings.
pub fn type_name(data_type: u8, bits: u32) -> String {
    let base = match data_type {
        UINT_LE => "uint LE",
        UINT_BE => "uint BE",
        INT_LE => "int LE",
        INT_BE => "int BE",
        FLOAT_LE => "float LE",
        FLOAT_BE => "float BE",
        6..=9 => "string",
        10 => "byte array",
        11 | 12 => "MIME",
        13 | 14 => "CANopen date/time",
        15 | 16 => "complex",
        _ => "unknown type",
    };
    format!("{base} {bits}-bit")
}

/// Where one channel's raw value sits in a record (record id stripped).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub data_type: u8,
    pub byte_offset: u32,
    pub bit_offset: u8,
    pub bit_count: u32,
}

impl Layout {
    /// Why the layout cannot be decoded as a number inside records of `data_bytes` bytes.
    pub fn problem(&self, data_bytes: u32) -> Option<String> {
        let bits = self.bit_count;
        if self.bit_offset > 7 {
            return Some(format!("bit offset {} is not 0 to 7", self.bit_offset));
        }
        match self.data_type {
            UINT_LE..=INT_BE if !(1..=64).contains(&bits) => return Some(format!("integer of {bits} bits")),
            FLOAT_LE | FLOAT_BE if !matches!(bits, 16 | 32 | 64) => return Some(format!("float of {bits} bits")),
            FLOAT_LE | FLOAT_BE if self.bit_offset != 0 => return Some("float not at a byte boundary".into()),
            UINT_LE..=FLOAT_BE => {}
            t => return Some(format!("{} values are not numbers", type_name(t, bits))),
        }
        let end = self.byte_offset as u64 + self.byte_len() as u64;
        (end > data_bytes as u64)
            .then(|| format!("value ends at byte {end}, past the record's {data_bytes} data bytes"))
    }

    /// Bytes the value touches.
    pub fn byte_len(&self) -> usize {
        (self.bit_offset as usize + self.bit_count as usize).div_ceil(8)
    }

    pub fn is_float(&self) -> bool {
        matches!(self.data_type, FLOAT_LE | FLOAT_BE)
    }

    /// The raw value in `record` (the layout is valid: [`Layout::problem`] is `None`).
    #[inline]
    pub fn raw(&self, record: &[u8]) -> f64 {
        let at = self.byte_offset as usize;
        let b = &record[at..at + self.byte_len()];
        match (self.data_type, self.bit_count) {
            (FLOAT_LE, 64) => f64::from_le_bytes(b.try_into().expect("8 bytes")),
            (FLOAT_BE, 64) => f64::from_be_bytes(b.try_into().expect("8 bytes")),
            (FLOAT_LE, 32) => f32::from_le_bytes(b.try_into().expect("4 bytes")) as f64,
            (FLOAT_BE, 32) => f32::from_be_bytes(b.try_into().expect("4 bytes")) as f64,
            (FLOAT_LE, _) => half(u16::from_le_bytes(b.try_into().expect("2 bytes"))),
            (FLOAT_BE, _) => half(u16::from_be_bytes(b.try_into().expect("2 bytes"))),
            (t, bits) => {
                let mut v: u128 = 0;
                if t == UINT_LE || t == INT_LE {
                    for (i, &x) in b.iter().enumerate() {
                        v |= (x as u128) << (8 * i);
                    }
                } else {
                    for &x in b {
                        v = (v << 8) | x as u128;
                    }
                }
                v >>= self.bit_offset;
                let v = (v & ((1u128 << bits) - 1)) as u64;
                if (t == INT_LE || t == INT_BE) && bits < 64 && v >> (bits - 1) & 1 == 1 {
                    (v as i128 - (1i128 << bits)) as f64
                } else if t == INT_LE || t == INT_BE {
                    v as i64 as f64
                } else {
                    v as f64
                }
            }
        }
    }
}

/// IEEE 754 half precision to double.
fn half(h: u16) -> f64 {
    let sign = if h >> 15 == 1 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f64;
    sign * match exp {
        0 => frac * 2f64.powi(-24),
        31 if frac == 0.0 => f64::INFINITY,
        31 => f64::NAN,
        e => (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

/// How a channel's invalidation is signalled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Validity {
    /// Every value is valid.
    Always,
    /// Every value is invalid (`cn_flags` bit 0).
    Never,
    /// Bit `bit` of the invalidation bytes, which start at `data_bytes`; set = invalid.
    Bit { data_bytes: u32, bit: u32 },
}

impl Validity {
    /// Why the validity cannot be checked in records of `record_len` bytes.
    pub fn problem(&self, record_len: usize) -> Option<String> {
        match *self {
            Validity::Bit { data_bytes, bit } if data_bytes as usize + (bit as usize >> 3) >= record_len => {
                Some(format!("invalidation bit {bit} lies past the record's invalidation bytes"))
            }
            _ => None,
        }
    }

    #[inline]
    pub fn is_valid(&self, record: &[u8]) -> bool {
        match *self {
            Validity::Always => true,
            Validity::Never => false,
            Validity::Bit { data_bytes, bit } => {
                record[data_bytes as usize + (bit as usize >> 3)] >> (bit & 7) & 1 == 0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_at_bit_offsets_and_byte_orders() {
        let l =
            |data_type, byte_offset, bit_offset, bit_count| Layout { data_type, byte_offset, bit_offset, bit_count };
        let rec = [0x34, 0x12, 0xff, 0x80];
        assert_eq!(l(UINT_LE, 0, 0, 16).raw(&rec), 0x1234 as f64);
        assert_eq!(l(UINT_BE, 0, 0, 16).raw(&rec), 0x3412 as f64);
        assert_eq!(l(INT_LE, 2, 0, 16).raw(&rec), i16::from_le_bytes([0xff, 0x80]) as f64);
        assert_eq!(l(INT_BE, 2, 0, 16).raw(&rec), i16::from_be_bytes([0xff, 0x80]) as f64);
        // 4 bits at bit 4 of byte 0: 0x3; signed 4 bits of 0xf = -1.
        assert_eq!(l(UINT_LE, 0, 4, 4).raw(&rec), 3.0);
        assert_eq!(l(INT_LE, 2, 0, 4).raw(&rec), -1.0);
        assert_eq!(l(INT_LE, 0, 0, 64).raw(&(-5i64).to_le_bytes()), -5.0);
        assert_eq!(l(UINT_LE, 0, 0, 64).raw(&u64::MAX.to_le_bytes()), u64::MAX as f64);
        assert_eq!(l(FLOAT_BE, 0, 0, 32).raw(&1.5f32.to_be_bytes()), 1.5);
        assert_eq!(half(0x3c00), 1.0);
        assert_eq!(half(0xc000), -2.0);
        assert!(l(FLOAT_LE, 0, 0, 24).problem(8).is_some());
        assert!(l(UINT_LE, 6, 0, 32).problem(8).is_some());
        assert!(l(10, 0, 0, 8).problem(8).is_some());
    }
}
