//! `/acc8r/sample` messages read without serde where they have the exact
//! layout `rig`'s recorder writes (what `serde_json` makes of a
//! [`SampleMsg`]: the fields in declaration order, no whitespace, integers
//! in plain decimal):
//!
//! ```text
//! {"seq":7,"board_time_us":3500,"counts":[1,-2,3,4,5,6,7,8],"resolver":812,"flags":0,"host_time_ns":17,"board_time":"native"}
//! ```
//!
//! (`host_time_ns` and `board_time` optional). Anything else — another key
//! order, whitespace, an escape, a number out of its field's range, a
//! leading zero, a fraction, trailing bytes — is not guessed at: the message
//! goes to `serde_json`, which reads any valid JSON and refuses the rest
//! with an error that here also names the field. So the shortcut can only
//! ever give what `serde_json` gives (the tests hold it to that on random
//! and mutated messages); it saves the per-message cost of the generic
//! parser (about a third of reading a recording).

use anyhow::{anyhow, Result};
use drivers::BoardTimeProvenance;

use crate::recording::{parse_message, SampleMsg, MAX_MESSAGE_BYTES};

/// The message in `data`, by the shortcut when it has the recorder's
/// layout, else by `serde_json`; an error names the field it is in.
pub(crate) fn parse_sample(data: &[u8]) -> Result<SampleMsg> {
    if data.len() <= MAX_MESSAGE_BYTES {
        if let Some(m) = exact(data) {
            return Ok(m);
        }
    }
    parse_message::<SampleMsg>(data).map_err(|e| match field_of(&e, data) {
        Some(field) => anyhow!("field `{field}`: {e}"),
        None => e,
    })
}

/// The key whose value holds the position of `serde_json`'s error.
fn field_of(e: &anyhow::Error, data: &[u8]) -> Option<String> {
    let e = e.downcast_ref::<serde_json::Error>()?;
    // Messages are one line; `column` counts bytes from 1.
    if e.line() != 1 || e.column() == 0 {
        return None;
    }
    let upto = &data[..e.column().min(data.len())];
    // The last `"key":` before the error.
    let colon = upto.iter().rposition(|&b| b == b':')?;
    let close = upto[..colon].iter().rposition(|&b| b == b'"')?;
    let open = upto[..close].iter().rposition(|&b| b == b'"')?;
    let key = std::str::from_utf8(&upto[open + 1..close]).ok()?;
    (!key.is_empty() && key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_'))
        .then(|| key.to_string())
}

/// The recorder's exact layout, or `None`.
fn exact(data: &[u8]) -> Option<SampleMsg> {
    let mut c = Cursor { b: data, p: 0 };
    c.lit(br#"{"seq":"#)?;
    let seq = c.uint()?;
    c.lit(br#","board_time_us":"#)?;
    let board_time_us = c.uint()?;
    c.lit(br#","counts":["#)?;
    let mut counts = [0i16; estimator::N_CHANNELS];
    for (k, v) in counts.iter_mut().enumerate() {
        if k > 0 {
            c.lit(b",")?;
        }
        *v = i16::try_from(c.int()?).ok()?;
    }
    c.lit(br#"],"resolver":"#)?;
    let resolver = u16::try_from(c.uint()?).ok()?;
    c.lit(br#","flags":"#)?;
    let flags = u16::try_from(c.uint()?).ok()?;
    let mut host_time_ns = None;
    if c.lit(br#","host_time_ns":"#).is_some() {
        host_time_ns = Some(c.uint()?);
    }
    let mut board_time = None;
    if c.lit(br#","board_time":""#).is_some() {
        board_time = Some(if c.lit(br#"native""#).is_some() {
            BoardTimeProvenance::Native
        } else if c.lit(br#"measured""#).is_some() {
            BoardTimeProvenance::Measured
        } else {
            c.lit(br#"extrapolated""#)?;
            BoardTimeProvenance::Extrapolated
        });
    }
    c.lit(b"}")?;
    (c.p == data.len()).then_some(SampleMsg {
        seq,
        board_time_us,
        counts,
        resolver,
        flags,
        host_time_ns,
        board_time,
    })
}

struct Cursor<'a> {
    b: &'a [u8],
    p: usize,
}

impl Cursor<'_> {
    #[inline]
    fn lit(&mut self, s: &[u8]) -> Option<()> {
        let end = self.p.checked_add(s.len())?;
        (self.b.get(self.p..end)? == s).then(|| self.p = end)
    }

    /// A JSON integer without sign: `0` or a digit 1–9 then digits, in u64.
    #[inline]
    fn uint(&mut self) -> Option<u64> {
        let first = *self.b.get(self.p)?;
        if !first.is_ascii_digit() {
            return None;
        }
        self.p += 1;
        let mut v = u64::from(first - b'0');
        if first == b'0' {
            // A leading zero is not JSON: serde_json says so.
            return (!self.b.get(self.p).is_some_and(u8::is_ascii_digit)).then_some(0);
        }
        while let Some(&d) = self.b.get(self.p) {
            if !d.is_ascii_digit() {
                break;
            }
            v = v.checked_mul(10)?.checked_add(u64::from(d - b'0'))?;
            self.p += 1;
        }
        Some(v)
    }

    /// A JSON integer, maybe negative, in i64.
    #[inline]
    fn int(&mut self) -> Option<i64> {
        if self.lit(b"-").is_some() {
            let v = self.uint()?;
            0i64.checked_sub_unsigned(v)
        } else {
            i64::try_from(self.uint()?).ok()
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn msg(k: u64) -> SampleMsg {
        let mut x = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut counts = [0i16; estimator::N_CHANNELS];
        for c in counts.iter_mut() {
            *c = next() as i16;
        }
        let edge = [0, 1, 9, 10, u64::MAX, u64::MAX / 10];
        SampleMsg {
            seq: if k.is_multiple_of(3) {
                edge[(k / 3) as usize % 6]
            } else {
                next() >> (k % 64)
            },
            board_time_us: next() >> (next() % 64),
            counts,
            resolver: next() as u16,
            flags: if k.is_multiple_of(5) {
                u16::MAX
            } else {
                (next() % 4) as u16
            },
            host_time_ns: k.is_multiple_of(2).then(&mut next),
            board_time: match k % 4 {
                0 => None,
                1 => Some(BoardTimeProvenance::Native),
                2 => Some(BoardTimeProvenance::Measured),
                _ => Some(BoardTimeProvenance::Extrapolated),
            },
        }
    }

    #[test]
    fn the_shortcut_reads_what_serde_json_wrote() {
        for k in 0..5000 {
            let m = msg(k);
            let bytes = serde_json::to_vec(&m).unwrap();
            assert_eq!(
                exact(&bytes).as_ref(),
                Some(&m),
                "{}",
                String::from_utf8_lossy(&bytes)
            );
            assert_eq!(parse_sample(&bytes).unwrap(), m);
        }
    }

    #[test]
    fn other_layouts_go_to_serde_json_and_read_the_same() {
        let m = msg(4);
        let other = [
            // Pretty-printed, keys reordered, an escape, null optionals.
            serde_json::to_string_pretty(&m).unwrap(),
            format!(
                r#"{{"flags":{},"resolver":{},"counts":{:?},"board_time_us":{},"seq":{},"host_time_ns":{}}}"#,
                m.flags,
                m.resolver,
                m.counts,
                m.board_time_us,
                m.seq,
                m.host_time_ns.unwrap()
            ),
            serde_json::to_string(&m)
                .unwrap()
                .replace(r#""seq""#, r#""\u0073eq""#),
            serde_json::to_string(&m).unwrap() + " \n",
        ];
        for text in &other {
            assert!(exact(text.as_bytes()).is_none(), "{text}");
            let got = parse_sample(text.as_bytes()).unwrap();
            assert_eq!(
                (got.seq, got.counts, got.resolver),
                (m.seq, m.counts, m.resolver)
            );
        }
        let nulls = r#"{"seq":1,"board_time_us":2,"counts":[0,0,0,0,0,0,0,0],"resolver":3,"flags":0,"host_time_ns":null}"#;
        assert!(exact(nulls.as_bytes()).is_none());
        assert_eq!(parse_sample(nulls.as_bytes()).unwrap().host_time_ns, None);
    }

    #[test]
    fn malformed_messages_are_refused_naming_the_field() {
        let good =
            r#"{"seq":1,"board_time_us":2,"counts":[0,0,0,0,0,0,0,0],"resolver":3,"flags":0}"#;
        let cases = [
            (
                good.replace(r#""resolver":3"#, r#""resolver":70000"#),
                "resolver",
            ),
            (
                good.replace("[0,0,0,0,0,0,0,0]", "[0,0,0,40000,0,0,0,0]"),
                "counts",
            ),
            (
                good.replace("[0,0,0,0,0,0,0,0]", "[0,0,0,0,0,0,0]"),
                "counts",
            ),
            (good.replace(r#""seq":1"#, r#""seq":01"#), "seq"),
            (good.replace(r#""seq":1"#, r#""seq":-1"#), "seq"),
            (good.replace(r#""flags":0"#, r#""flags":0.5"#), "flags"),
            (
                good.replace(
                    r#""board_time_us":2"#,
                    r#""board_time_us":18446744073709551616"#,
                ),
                "board_time_us",
            ),
            (
                good.replace('}', r#","board_time":"guessed"}"#),
                "board_time",
            ),
        ];
        for (text, field) in &cases {
            assert!(exact(text.as_bytes()).is_none(), "{text}");
            let e = format!("{:#}", parse_sample(text.as_bytes()).unwrap_err());
            assert!(e.contains(&format!("field `{field}`")), "{text}: {e}");
        }
        for text in [&good[..good.len() - 1], "", "{}", &format!("{good}x")] {
            assert!(exact(text.as_bytes()).is_none(), "{text}");
            assert!(parse_sample(text.as_bytes()).is_err(), "{text}");
        }
        let missing = good.replace(r#","resolver":3"#, "");
        let e = format!("{:#}", parse_sample(missing.as_bytes()).unwrap_err());
        assert!(e.contains("resolver"), "{e}");
    }

    #[test]
    fn mutated_messages_never_read_other_than_serde_json_reads_them() {
        // Every single-byte change (to a byte that matters in JSON) of
        // several messages: where the shortcut accepts, serde_json accepts
        // the same message; where serde_json refuses, so does the shortcut.
        let alphabet = b"0123456789-+.eE,:[]{}\" a\\";
        for k in [1u64, 2, 3, 6, 7] {
            let bytes = serde_json::to_vec(&msg(k)).unwrap();
            for pos in 0..bytes.len() {
                for &b in alphabet.iter() {
                    let mut m = bytes.clone();
                    m[pos] = b;
                    let serde: Result<SampleMsg, _> = serde_json::from_slice(&m);
                    if let Some(fast) = exact(&m) {
                        assert_eq!(
                            serde.as_ref().ok(),
                            Some(&fast),
                            "{}",
                            String::from_utf8_lossy(&m)
                        );
                    }
                }
                let cut = &bytes[..pos];
                assert!(exact(cut).is_none() || serde_json::from_slice::<SampleMsg>(cut).is_ok());
            }
        }
    }
}
