//! The one bit codec for CAN signals: where a DBC signal's bits sit in a
//! frame, and how to read and write them, in Intel (little-endian) and
//! Motorola (big-endian) byte order. The DBC loader ([`crate::dbc::Signal`])
//! and the compiled CAN layout ([`crate::can::CanLayout`]) both use it, so the
//! numbering below is written once.
//!
//! # Bit numbering
//!
//! Bit `n` of a frame is bit `n % 8` (0 = least significant) of byte `n / 8`.
//! * Little-endian (`@1`): the start bit is the signal's least significant
//!   bit; the signal runs upwards through bits and on into higher bytes.
//! * Big-endian (`@0`, Motorola): the start bit is the signal's **most**
//!   significant bit; the signal runs downwards through the bits of that byte,
//!   then continues at bit 7 of the next byte (the DBC "sawtooth"). So a
//!   16-bit signal with start bit 7 is `byte0 << 8 | byte1`, and one with start
//!   bit 3 and length 12 is `(byte0 & 0x0F) << 8 | byte1`.
//!
//! # Two ways to read
//!
//! * [`BitField::extract`] / [`BitField::insert`] work on data of any length
//!   (CAN FD payloads included): the signal is read from a 128-bit window
//!   starting at its first byte.
//! * [`BitField::read`] / [`BitField::write`] are the hot path of the CAN
//!   decoder: a classic frame is read once as two 64-bit words
//!   ([`FrameWords`]) and each signal is then one shift and one mask. They
//!   serve signals that lie within the first 8 bytes
//!   ([`BitField::fits_classic_frame`]); the layout compiler only builds
//!   those.
//!
//! ```
//! use acc8r_proto::bits::{BitField, ByteOrder, FrameWords};
//!
//! // A 12-bit Motorola signal with its MSB at bit 3: byte0's low nibble, then byte1.
//! let f = BitField::new(3, 12, ByteOrder::BigEndian, false);
//! let data = [0xAB, 0xCD, 0, 0, 0, 0, 0, 0];
//! assert_eq!(f.extract(&data), Some(0xBCD));
//! assert_eq!(f.read(&FrameWords::new(&data)), 0xBCD);
//! let mut out = [0xFFu8; 8];
//! f.write(&mut out, 0x123);
//! assert_eq!(out[..2], [0xF1, 0x23]);
//! ```

use std::fmt;

/// Byte order of a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ByteOrder {
    /// `@1`: Intel; the start bit is the least significant bit.
    LittleEndian,
    /// `@0`: Motorola; the start bit is the most significant bit.
    BigEndian,
}

impl fmt::Display for ByteOrder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ByteOrder::LittleEndian => "@1 (little-endian)",
            ByteOrder::BigEndian => "@0 (big-endian)",
        })
    }
}

/// A classic (at most 8-byte) frame read both ways, once per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameWords {
    le: u64,
    be: u64,
}

impl FrameWords {
    /// The frame's eight bytes as a little-endian and a big-endian word.
    #[inline]
    pub fn new(data: &[u8; 8]) -> Self {
        Self {
            le: u64::from_le_bytes(*data),
            be: u64::from_be_bytes(*data),
        }
    }
}

/// Where one signal's bits sit, and how they are interpreted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BitField {
    /// `(1 << bits) − 1`.
    mask: u64,
    /// Length, 1..=64.
    bits: u32,
    /// Shift of the least significant bit in a 128-bit window that starts at
    /// `first_byte`, read little-endian (Intel) or big-endian (Motorola).
    window_shift: u32,
    /// Shift of the least significant bit in the 64-bit word of a classic
    /// frame ([`FrameWords`]); 0 when the signal does not fit one.
    word_shift: u32,
    first_byte: u16,
    needed_bytes: u16,
    big_endian: bool,
    signed: bool,
}

impl BitField {
    /// A field at `start_bit` (see the [module docs](self) for the numbering),
    /// `length` bits long (clamped to 1..=64).
    pub fn new(start_bit: u16, length: u16, order: ByteOrder, signed: bool) -> Self {
        let bits = u32::from(length.clamp(1, 64));
        let start = u32::from(start_bit);
        let first_byte = start / 8;
        let in_byte = start % 8;
        let mask = if bits == 64 {
            u64::MAX
        } else {
            (1u64 << bits) - 1
        };
        let (window_shift, end_bit, word_shift) = match order {
            ByteOrder::LittleEndian => (in_byte, start + bits, start),
            ByteOrder::BigEndian => {
                // The MSB's position counted from the top of its byte, then
                // from the top of the frame read as one big-endian number.
                let from_top = 7 - in_byte;
                let end = first_byte * 8 + from_top + bits;
                (128 - from_top - bits, end, 64u32.saturating_sub(end))
            }
        };
        let needed_bytes = end_bit.div_ceil(8);
        Self {
            mask,
            bits,
            window_shift,
            word_shift: if needed_bytes <= 8 { word_shift } else { 0 },
            first_byte: first_byte as u16,
            needed_bytes: needed_bytes as u16,
            big_endian: order == ByteOrder::BigEndian,
            signed,
        }
    }

    /// Length in bits, 1..=64.
    pub fn bits(&self) -> u32 {
        self.bits
    }

    /// Two's complement signed.
    pub fn signed(&self) -> bool {
        self.signed
    }

    /// Byte order.
    pub fn order(&self) -> ByteOrder {
        if self.big_endian {
            ByteOrder::BigEndian
        } else {
            ByteOrder::LittleEndian
        }
    }

    /// Data bytes the signal needs: the frame must be at least this long.
    pub fn bytes_needed(&self) -> usize {
        usize::from(self.needed_bytes)
    }

    /// True when the signal lies within 8 bytes, so [`read`](Self::read) and
    /// [`write`](Self::write) serve it.
    pub fn fits_classic_frame(&self) -> bool {
        self.needed_bytes <= 8
    }

    fn window(&self, data: &[u8]) -> u128 {
        let mut w = [0u8; 16];
        if let Some(src) = data.get(usize::from(self.first_byte)..) {
            let n = src.len().min(16);
            w[..n].copy_from_slice(&src[..n]);
        }
        if self.big_endian {
            u128::from_be_bytes(w)
        } else {
            u128::from_le_bytes(w)
        }
    }

    /// The signal's bits as an unsigned number; `None` if `data` is too short.
    pub fn extract(&self, data: &[u8]) -> Option<u64> {
        if self.bytes_needed() > data.len() {
            return None;
        }
        Some((self.window(data) >> self.window_shift) as u64 & self.mask)
    }

    /// Writes the low [`bits`](Self::bits) of `bits` into `data`, leaving
    /// every other bit as it was. `Err` with the length needed when `data` is
    /// too short (nothing is written then).
    pub fn insert(&self, data: &mut [u8], bits: u64) -> Result<(), usize> {
        let needed = self.bytes_needed();
        if needed > data.len() {
            return Err(needed);
        }
        let mask = u128::from(self.mask) << self.window_shift;
        let value = u128::from(bits & self.mask) << self.window_shift;
        let word = (self.window(data) & !mask) | value;
        let first = usize::from(self.first_byte);
        let n = (data.len() - first).min(16);
        let bytes = if self.big_endian {
            word.to_be_bytes()
        } else {
            word.to_le_bytes()
        };
        data[first..first + n].copy_from_slice(&bytes[..n]);
        Ok(())
    }

    /// The signal's bits from a classic frame: one shift and one mask. Only
    /// meaningful when [`fits_classic_frame`](Self::fits_classic_frame).
    #[inline]
    pub fn read(&self, w: &FrameWords) -> u64 {
        (if self.big_endian { w.be } else { w.le } >> self.word_shift) & self.mask
    }

    /// [`read`](Self::read), sign-extended when the signal is signed.
    #[inline]
    pub fn read_value(&self, w: &FrameWords) -> i64 {
        self.value_of(self.read(w))
    }

    /// Writes the low [`bits`](Self::bits) of `bits` into a classic frame.
    /// Only meaningful when [`fits_classic_frame`](Self::fits_classic_frame).
    pub fn write(&self, data: &mut [u8; 8], bits: u64) {
        let value = (bits & self.mask) << self.word_shift;
        let clear = !(self.mask << self.word_shift);
        *data = if self.big_endian {
            ((u64::from_be_bytes(*data) & clear) | value).to_be_bytes()
        } else {
            ((u64::from_le_bytes(*data) & clear) | value).to_le_bytes()
        };
    }

    /// `bits` (as from [`extract`](Self::extract)) with the signal's
    /// signedness, as a 64-bit value: an unsigned 64-bit signal above
    /// `i64::MAX` wraps (use [`value_i128`](Self::value_i128) for those).
    #[inline]
    pub fn value_of(&self, bits: u64) -> i64 {
        let raw = bits & self.mask;
        if self.signed && self.bits < 64 && (raw >> (self.bits - 1)) & 1 == 1 {
            (raw | !self.mask) as i64
        } else {
            raw as i64
        }
    }

    /// `bits` with the signal's signedness, exactly.
    pub fn value_i128(&self, bits: u64) -> i128 {
        let v = i128::from(bits & self.mask);
        if self.signed && (v >> (self.bits - 1)) & 1 == 1 {
            v - (1i128 << self.bits)
        } else {
            v
        }
    }

    /// Smallest and largest raw value the signal's bits hold.
    pub fn raw_range(&self) -> (i128, i128) {
        if self.signed {
            (-(1i128 << (self.bits - 1)), (1i128 << (self.bits - 1)) - 1)
        } else {
            (0, (1i128 << self.bits) - 1)
        }
    }

    /// True when `raw` is within [`raw_range`](Self::raw_range).
    pub fn holds(&self, raw: i128) -> bool {
        let (min, max) = self.raw_range();
        (min..=max).contains(&raw)
    }
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    /// Bit by bit from the definition in the module docs: the frame bit that
    /// holds signal bit `k` (0 = least significant).
    fn frame_bit(start: u32, len: u32, order: ByteOrder, k: u32) -> u32 {
        match order {
            ByteOrder::LittleEndian => start + k,
            ByteOrder::BigEndian => {
                // Walk down from the MSB along the sawtooth.
                let mut bit = start;
                for _ in 0..(len - 1 - k) {
                    bit = if bit.is_multiple_of(8) {
                        bit + 15
                    } else {
                        bit - 1
                    };
                }
                bit
            }
        }
    }

    fn reference_extract(data: &[u8], start: u32, len: u32, order: ByteOrder) -> u64 {
        (0..len).fold(0u64, |acc, k| {
            let b = frame_bit(start, len, order, k);
            let set = (data[(b / 8) as usize] >> (b % 8)) & 1;
            acc | (u64::from(set) << k)
        })
    }

    #[test]
    fn both_paths_agree_with_the_bitwise_definition() {
        let data: [u8; 8] = [0x9D, 0x3A, 0xF0, 0x0F, 0x55, 0xAA, 0xC3, 0x7E];
        let words = FrameWords::new(&data);
        for order in [ByteOrder::LittleEndian, ByteOrder::BigEndian] {
            for len in 1..=64u16 {
                for start in 0..64u16 {
                    let f = BitField::new(start, len, order, false);
                    if !f.fits_classic_frame() {
                        assert_eq!(f.extract(&data), None);
                        continue;
                    }
                    let want = reference_extract(&data, start.into(), len.into(), order);
                    assert_eq!(f.extract(&data), Some(want), "{order} {start}|{len}");
                    assert_eq!(f.read(&words), want, "{order} {start}|{len}");
                    let mut a = [0x5Au8; 8];
                    let mut b = a;
                    f.write(&mut a, !want);
                    f.insert(&mut b, !want).unwrap();
                    assert_eq!(a, b, "{order} {start}|{len}");
                }
            }
        }
    }

    #[test]
    fn long_payloads_and_short_data() {
        // A 64-bit Intel signal starting at bit 4 spans nine bytes.
        let f = BitField::new(4, 64, ByteOrder::LittleEndian, false);
        assert_eq!(f.bytes_needed(), 9);
        assert!(!f.fits_classic_frame());
        let mut data = [0u8; 12];
        f.insert(&mut data, 0x0123_4567_89AB_CDEF).unwrap();
        assert_eq!(data[0], 0xF0);
        assert_eq!(data[8], 0x00);
        assert_eq!(f.extract(&data), Some(0x0123_4567_89AB_CDEF));
        assert_eq!(f.insert(&mut [0u8; 8], 1), Err(9));
        assert_eq!(f.extract(&[0u8; 8]), None);
        // Motorola in a 64-byte (CAN FD) frame, near the end.
        let f = BitField::new(8 * 62 + 7, 16, ByteOrder::BigEndian, false);
        let mut data = [0u8; 64];
        f.insert(&mut data, 0xBEEF).unwrap();
        assert_eq!(data[62..], [0xBE, 0xEF]);
        assert_eq!(f.extract(&data), Some(0xBEEF));
    }

    #[test]
    fn signedness() {
        let f = BitField::new(0, 10, ByteOrder::LittleEndian, true);
        assert_eq!(f.value_of(0x3FF), -1);
        assert_eq!(f.value_i128(0x200), -512);
        assert_eq!(f.raw_range(), (-512, 511));
        assert!(f.holds(-512) && !f.holds(512));
        let u = BitField::new(0, 64, ByteOrder::LittleEndian, false);
        assert_eq!(u.value_i128(u64::MAX), i128::from(u64::MAX));
        let s = BitField::new(0, 64, ByteOrder::LittleEndian, true);
        assert_eq!(s.value_of(u64::MAX), -1);
        assert_eq!(s.value_i128(u64::MAX), -1);
    }
}
