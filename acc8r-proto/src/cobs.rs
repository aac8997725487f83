//! Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999), as the ACC8-R
//! UART uses it (ICD section 5).
//!
//! [`encode`] turns a packet into bytes that contain no 0x00, so 0x00 can
//! delimit packets on the wire; it does not append the delimiter. Each run of up
//! to 254 non-zero bytes costs one code byte: a packet of `n < 254` bytes
//! encodes to `n + 1` bytes. [`decode`] reverses it and rejects input that is
//! not a valid encoding.
//!
//! Encoding is done by the maintained `cobs` crate; decoding is this crate's
//! own, which reports a stray zero and an overrunning code with their offsets
//! (the crate's ends the frame at a zero and gives no position) and was the
//! faster in `benches/checksum.rs`, twice as fast on long frames (figures and
//! the reasoning in `docs/benchmarks.md`).
//!
//! ```
//! use acc8r_proto::cobs;
//!
//! let mut wire = Vec::new();
//! cobs::encode(&[0x11, 0x00, 0x22], &mut wire);
//! assert_eq!(wire, [0x02, 0x11, 0x02, 0x22]);
//! let mut back = [0u8; 8];
//! let n = cobs::decode(&wire, &mut back).unwrap();
//! assert_eq!(&back[..n], &[0x11, 0x00, 0x22]);
//! ```

/// Why a byte string is not a valid COBS encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CobsError {
    /// A 0x00 byte inside the encoded data (0x00 only delimits frames).
    #[error("0x00 at offset {offset} inside a COBS frame: the frame was split or corrupted")]
    ZeroByte {
        /// Offset of the zero in the encoded input.
        offset: usize,
    },
    /// A code byte announces more bytes than the frame has left.
    #[error("COBS code 0x{code:02X} at offset {offset} runs past the end of the {len}-byte frame: truncated or corrupted")]
    Overrun {
        /// Offset of the code byte.
        offset: usize,
        /// The code byte.
        code: u8,
        /// Length of the encoded input.
        len: usize,
    },
    /// The decoded data does not fit the output buffer.
    #[error("decoded COBS data needs more than the {capacity} bytes of the output buffer")]
    OutputFull {
        /// Size of the output buffer.
        capacity: usize,
    },
}

/// The longest encoding of `n` bytes (no delimiter): `n + ⌈n / 254⌉`, at least 1.
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Appends the COBS encoding of `input` to `out` (without the 0x00 delimiter).
/// The maintained `cobs` crate does the encoding (see `docs/benchmarks.md`).
pub fn encode(input: &[u8], out: &mut Vec<u8>) {
    let start = out.len();
    out.resize(start + max_encoded_len(input.len()), 0);
    let n = ::cobs::encode(input, &mut out[start..]);
    out.truncate(start + n);
}

/// Decodes one COBS frame (without its delimiter) into `out`, returning the
/// decoded length. The empty frame decodes to nothing.
pub fn decode(input: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    decode_impl::<true>(input, out)
}

/// [`decode`] for input the caller has already split on 0x00 (so it holds no
/// zero byte): skips the zero scan.
pub(crate) fn decode_zero_free(input: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    decode_impl::<false>(input, out)
}

/// Runs up to this long are copied byte by byte, with the zero check folded
/// in; longer ones with `copy_from_slice` (a `memcpy` call costs more than it
/// saves on the few bytes between a packet's zeros).
const SHORT_RUN: usize = 16;

fn decode_impl<const CHECK_ZEROS: bool>(input: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    let full = CobsError::OutputFull {
        capacity: out.len(),
    };
    let zero_in = |data: &[u8], at: usize| {
        data.iter()
            .position(|&b| b == 0)
            .map(|z| CobsError::ZeroByte { offset: at + z })
    };
    let mut i = 0;
    let mut o = 0;
    while i < input.len() {
        let code = input[i];
        if code == 0 {
            return Err(CobsError::ZeroByte { offset: i });
        }
        let n = usize::from(code) - 1;
        let data = input.get(i + 1..i + 1 + n).ok_or(CobsError::Overrun {
            offset: i,
            code,
            len: input.len(),
        })?;
        let Some(dst) = out.get_mut(o..o + n) else {
            return Err(if CHECK_ZEROS {
                zero_in(data, i + 1)
            } else {
                None
            }
            .unwrap_or(full));
        };
        if n <= SHORT_RUN {
            let mut zero = false;
            for (d, &b) in dst.iter_mut().zip(data) {
                *d = b;
                zero |= b == 0;
            }
            if CHECK_ZEROS && zero {
                return Err(zero_in(data, i + 1).unwrap_or(full));
            }
        } else {
            if CHECK_ZEROS {
                if let Some(e) = zero_in(data, i + 1) {
                    return Err(e);
                }
            }
            dst.copy_from_slice(data);
        }
        o += n;
        i += 1 + n;
        if code != 0xFF && i < input.len() {
            *out.get_mut(o).ok_or(full)? = 0;
            o += 1;
        }
    }
    Ok(o)
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    fn enc(input: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        encode(input, &mut v);
        v
    }

    fn dec(input: &[u8]) -> Result<Vec<u8>, CobsError> {
        let mut buf = vec![0u8; input.len() + 1];
        let n = decode(input, &mut buf)?;
        buf.truncate(n);
        Ok(buf)
    }

    /// The examples of the COBS paper / its common write-ups, worked by hand.
    #[test]
    fn known_vectors() {
        let long: Vec<u8> = (1..=254).collect();
        let mut long_enc = vec![0xFF];
        long_enc.extend(1..=254u8);
        let cases: Vec<(Vec<u8>, Vec<u8>)> = vec![
            (vec![], vec![0x01]),
            (vec![0x00], vec![0x01, 0x01]),
            (vec![0x00, 0x00], vec![0x01, 0x01, 0x01]),
            (
                vec![0x11, 0x22, 0x00, 0x33],
                vec![0x03, 0x11, 0x22, 0x02, 0x33],
            ),
            (
                vec![0x11, 0x22, 0x33, 0x44],
                vec![0x05, 0x11, 0x22, 0x33, 0x44],
            ),
            (
                vec![0x11, 0x00, 0x00, 0x00],
                vec![0x02, 0x11, 0x01, 0x01, 0x01],
            ),
            (long.clone(), long_enc.clone()),
        ];
        for (raw, wire) in cases {
            assert_eq!(enc(&raw), wire, "encode {raw:02X?}");
            assert_eq!(dec(&wire), Ok(raw.clone()), "decode {wire:02X?}");
        }
        // 255 bytes 0x01..0xFF: a full block, then a block of one.
        let raw: Vec<u8> = (1..=255).collect();
        let mut wire = vec![0xFF];
        wire.extend(1..=254u8);
        wire.extend([0x02, 0xFF]);
        assert_eq!(enc(&raw), wire);
        assert_eq!(dec(&wire), Ok(raw));
        // 254 non-zero bytes then a zero.
        let mut raw = long;
        raw.push(0);
        let mut wire = long_enc;
        wire.extend([0x01, 0x01]);
        assert_eq!(enc(&raw), wire);
        assert_eq!(dec(&wire), Ok(raw));
    }

    #[test]
    fn rejects_bad_frames() {
        assert_eq!(
            dec(&[0x05, 0x11, 0x22]),
            Err(CobsError::Overrun {
                offset: 0,
                code: 5,
                len: 3
            })
        );
        assert_eq!(
            dec(&[0x03, 0x11, 0x00]),
            Err(CobsError::ZeroByte { offset: 2 })
        );
        assert_eq!(
            dec(&[0x02, 0x11, 0x00]),
            Err(CobsError::ZeroByte { offset: 2 })
        );
        let mut small = [0u8; 2];
        assert_eq!(
            decode(&[0x04, 1, 2, 3], &mut small),
            Err(CobsError::OutputFull { capacity: 2 })
        );
        assert_eq!(
            decode(&[0x03, 1, 2, 0x01], &mut small),
            Err(CobsError::OutputFull { capacity: 2 })
        );
        assert_eq!(decode(&[], &mut small), Ok(0));
    }

    /// A decoder written from the definition, run by run into a `Vec`, that
    /// the one in use must agree with, errors included: a zero code, a code
    /// past the end, a zero inside a run, then a full buffer, in that order.
    fn plain_decode(input: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
        let full = CobsError::OutputFull {
            capacity: out.len(),
        };
        let mut decoded = Vec::new();
        let mut rest = input;
        while let Some((&code, tail)) = rest.split_first() {
            let at = input.len() - rest.len();
            let n = usize::from(code)
                .checked_sub(1)
                .ok_or(CobsError::ZeroByte { offset: at })?;
            if tail.len() < n {
                let len = input.len();
                return Err(CobsError::Overrun {
                    offset: at,
                    code,
                    len,
                });
            }
            let (run, next) = tail.split_at(n);
            if let Some(z) = run.iter().position(|&b| b == 0) {
                return Err(CobsError::ZeroByte { offset: at + 1 + z });
            }
            decoded.extend_from_slice(run);
            if code != 0xFF && !next.is_empty() {
                if decoded.len() > out.len() {
                    return Err(full);
                }
                decoded.push(0);
            }
            if decoded.len() > out.len() {
                return Err(full);
            }
            rest = next;
        }
        out[..decoded.len()].copy_from_slice(&decoded);
        Ok(decoded.len())
    }

    #[test]
    fn matches_the_plain_decoder_on_any_input() {
        let mut x = 0x9E37_79B9u32;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        for case in 0..20_000 {
            let len = (next() % 80) as usize;
            let input: Vec<u8> = (0..len)
                .map(|_| match next() % 8 {
                    0 => 0,
                    1 => (next() % 20) as u8 + 1, // short codes, often valid
                    _ => next() as u8,
                })
                .collect();
            let cap = (next() % 90) as usize;
            let (mut a, mut b) = (vec![0u8; cap], vec![0u8; cap]);
            let want = plain_decode(&input, &mut a);
            assert_eq!(decode(&input, &mut b), want, "case {case}: {input:02X?}");
            if let Ok(n) = want {
                assert_eq!(a[..n], b[..n], "case {case}");
            }
        }
    }

    #[test]
    fn round_trip_with_zeros_everywhere() {
        for len in 0..600usize {
            let raw: Vec<u8> = (0..len)
                .map(|i| {
                    if i % 7 == 3 || i % 300 == 0 {
                        0
                    } else {
                        (i % 251 + 1) as u8
                    }
                })
                .collect();
            let wire = enc(&raw);
            assert!(wire.len() <= max_encoded_len(raw.len()), "len {len}");
            assert!(!wire.contains(&0));
            assert_eq!(dec(&wire), Ok(raw), "len {len}");
        }
    }
}
