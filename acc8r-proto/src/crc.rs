//! CRC-16/CCITT-FALSE, the UART packet checksum (ICD section 5).
//!
//! Polynomial 0x1021, initial value 0xFFFF, no reflection of input or output,
//! no final XOR. Its check value (the CRC of the ASCII bytes `123456789`) is
//! 0x29B1. Table driven, four bytes per step (slice-by-4).
//!
//! This is our own implementation, not the `crc` crate's: `benches/checksum.rs`
//! finds the crate's slice-by-16 faster on independent buffers but slower
//! when each CRC is needed before the next packet is looked at, as in the UART
//! decoder, which decodes about 1.6× faster with this one (figures in
//! `docs/benchmarks.md`).
//!
//! ```
//! use acc8r_proto::crc::crc16_ccitt_false;
//! assert_eq!(crc16_ccitt_false(b"123456789"), 0x29B1);
//! ```

/// The generator polynomial, x¹⁶ + x¹² + x⁵ + 1 without its top bit.
pub const POLY: u16 = 0x1021;
/// The initial register value.
pub const INIT: u16 = 0xFFFF;

/// `TABLES[0]` is the usual byte table; `TABLES[k][x]` is the register after
/// byte `x` followed by `k` zero bytes, from a zero register. Four bytes then
/// take four independent lookups ("slice-by-4"): the register's two bytes are
/// folded into the first two data bytes, and by linearity
/// `crc' = T3[hi ^ b0] ^ T2[lo ^ b1] ^ T1[b2] ^ T0[b3]`.
const fn make_tables() -> [[u16; 256]; 4] {
    let mut t = [[0u16; 256]; 4];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ POLY
            } else {
                crc << 1
            };
            bit += 1;
        }
        t[0][i] = crc;
        i += 1;
    }
    let mut k = 1;
    while k < 4 {
        let mut i = 0;
        while i < 256 {
            let prev = t[k - 1][i];
            t[k][i] = (prev << 8) ^ t[0][(prev >> 8) as usize];
            i += 1;
        }
        k += 1;
    }
    t
}

static TABLES: [[u16; 256]; 4] = make_tables();
static TABLE: &[u16; 256] = &TABLES[0];

/// An incremental CRC-16/CCITT-FALSE: feed bytes with [`update`](Self::update),
/// read the value with [`value`](Self::value).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crc16 {
    crc: u16,
}

impl Default for Crc16 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc16 {
    /// A register at the initial value 0xFFFF.
    pub const fn new() -> Self {
        Self { crc: INIT }
    }

    /// Feeds `data`.
    pub fn update(&mut self, data: &[u8]) {
        let mut crc = self.crc;
        let mut quads = data.chunks_exact(4);
        for q in &mut quads {
            let hi = usize::from((crc >> 8) as u8 ^ q[0]);
            let lo = usize::from(crc as u8 ^ q[1]);
            crc = TABLES[3][hi]
                ^ TABLES[2][lo]
                ^ TABLES[1][usize::from(q[2])]
                ^ TABLES[0][usize::from(q[3])];
        }
        for &b in quads.remainder() {
            crc = (crc << 8) ^ TABLE[usize::from((crc >> 8) as u8 ^ b)];
        }
        self.crc = crc;
    }

    /// The CRC of everything fed so far.
    pub const fn value(&self) -> u16 {
        self.crc
    }
}

/// CRC-16/CCITT-FALSE of `data`.
pub fn crc16_ccitt_false(data: &[u8]) -> u16 {
    let mut c = Crc16::new();
    c.update(data);
    c.value()
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-at-a-time reference straight from the definition.
    fn bitwise(data: &[u8]) -> u16 {
        let mut crc: u16 = 0xFFFF;
        for &b in data {
            for i in (0..8).rev() {
                let bit = (b >> i) & 1 == 1;
                let top = crc & 0x8000 != 0;
                crc <<= 1;
                if bit != top {
                    crc ^= 0x1021;
                }
            }
        }
        crc
    }

    #[test]
    fn check_value() {
        assert_eq!(crc16_ccitt_false(b"123456789"), 0x29B1);
        assert_eq!(crc16_ccitt_false(b""), 0xFFFF);
        // Hand-worked: one byte 0x00. The register 0xFFFF meets index
        // 0xFF ^ 0x00 = 0xFF; the standard table's last entry is 0x1EF0, so the
        // CRC is (0xFFFF << 8) ^ 0x1EF0 = 0xFF00 ^ 0x1EF0 = 0xE1F0.
        assert_eq!(TABLE[0xFF], 0x1EF0);
        assert_eq!(crc16_ccitt_false(&[0x00]), 0xE1F0);
        assert_eq!(TABLE[1], 0x1021);
    }

    #[test]
    fn table_matches_bitwise_and_incremental() {
        let data: Vec<u8> = (0..1000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect();
        for n in [0, 1, 2, 3, 17, 29, 255, 1000] {
            assert_eq!(
                crc16_ccitt_false(&data[..n]),
                bitwise(&data[..n]),
                "n = {n}"
            );
        }
        let mut c = Crc16::default();
        c.update(&data[..400]);
        c.update(&data[400..]);
        assert_eq!(c.value(), bitwise(&data));
    }
}
