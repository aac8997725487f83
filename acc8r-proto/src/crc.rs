//! CRC-16/CCITT-FALSE, the UART packet checksum (ICD section 5).
//!
//! Polynomial 0x1021, initial value 0xFFFF, no reflection of input or output,
//! no final XOR. Its check value (the CRC of the ASCII bytes `123456789`) is
//! 0x29B1. The catalogue of the maintained `crc` crate calls it
//! CRC-16/IBM-3740; that crate computes it here, with its 16-lane table
//! ("slice-by-16"), which `benches/checksum.rs` found faster than this crate's
//! own slice-by-4 (figures in `docs/benchmarks.md`).
//!
//! ```
//! use acc8r_proto::crc::crc16_ccitt_false;
//! assert_eq!(crc16_ccitt_false(b"123456789"), 0x29B1);
//! ```

use crc::{Crc, Table, CRC_16_IBM_3740};

/// The generator polynomial, x¹⁶ + x¹² + x⁵ + 1 without its top bit.
pub const POLY: u16 = 0x1021;
/// The initial register value.
pub const INIT: u16 = 0xFFFF;

/// CRC-16/CCITT-FALSE with the crate's 16 × 256-entry tables (8 KiB, built at
/// compile time).
static CCITT_FALSE: Crc<u16, Table<16>> = Crc::<u16, Table<16>>::new(&CRC_16_IBM_3740);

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

    /// Feeds `data`. (Without reflection or final XOR the register is the
    /// value, so the crate's digest can resume from it.)
    pub fn update(&mut self, data: &[u8]) {
        let mut digest = CCITT_FALSE.digest_with_initial(self.crc);
        digest.update(data);
        self.crc = digest.finalize();
    }

    /// The CRC of everything fed so far.
    pub const fn value(&self) -> u16 {
        self.crc
    }
}

/// CRC-16/CCITT-FALSE of `data`.
pub fn crc16_ccitt_false(data: &[u8]) -> u16 {
    CCITT_FALSE.checksum(data)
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
        // The algorithm the crate is asked for is the one the ICD names.
        let a = CCITT_FALSE.algorithm;
        assert_eq!((a.width, a.poly, a.init), (16, POLY, INIT));
        assert_eq!((a.refin, a.refout, a.xorout), (false, false, 0));
        // Hand-worked: one byte 0x00. The register 0xFFFF meets index
        // 0xFF ^ 0x00 = 0xFF; the standard table's last entry is 0x1EF0, so the
        // CRC is (0xFFFF << 8) ^ 0x1EF0 = 0xFF00 ^ 0x1EF0 = 0xE1F0.
        let table = &CCITT_FALSE.table()[0];
        assert_eq!(table[0xFF], 0x1EF0);
        assert_eq!(crc16_ccitt_false(&[0x00]), 0xE1F0);
        assert_eq!(table[1], 0x1021);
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
