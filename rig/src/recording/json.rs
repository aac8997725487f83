//! The JSON of the per-sample topics (`/acc8r/sample`, `/knee`,
//! `/reference`, `/truth`, `/acc8r/status`) written straight into the
//! recorder's byte buffer: fixed keys as literal bytes, integers by a digit
//! loop, no `Value`, no `String` per message.
//!
//! The bytes are exactly those `serde_json::to_vec` writes for the same
//! message (readers, e.g. the validator's fast path, rely on the layout):
//! keys in field order, no whitespace, `null` for `None` and for a
//! non-finite number, absent `skip_serializing_if` fields left out. Floats
//! and strings go through serde_json's own formatter and escaper, so the
//! shortest round-trip digits and the escapes are its own; the tests hold
//! every writer to `serde_json::to_vec` on random and edge-case messages
//! (NaN, ±∞, −0, subnormals, `None`, every invalid reason).

use std::fmt::Write as _;

use acc8r_proto::BoardStatus;
use estimator::KneeEstimate;
use serde::Serialize;

use super::{KneeMsg, ReferenceMsg, SampleMsg, TruthMsg};

/// A message whose JSON is written by hand, byte for byte serde_json's.
pub trait WriteJson {
    /// Appends the message's JSON to `out`.
    fn write_json(&self, out: &mut Vec<u8>);
}

/// `msg`'s JSON as the recorder's message writer takes it: into the
/// buffer, never failing (the scratch space is for `/knee` reasons).
pub(crate) fn writer<T: WriteJson>(
    msg: &T,
) -> impl FnOnce(&mut Vec<u8>, &mut String) -> serde_json::Result<()> + '_ {
    move |buf, _| {
        msg.write_json(buf);
        Ok(())
    }
}

/// Appends `v` in decimal, by serde_json's own integer formatter (`itoa`:
/// four digits a step from a table; a digit at a time was ~7 % of a candump
/// replay's instructions, callgrind).
pub(crate) fn uint(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(itoa::Buffer::new().format(v).as_bytes());
}

/// Appends `v` in decimal, with a minus sign when negative.
pub(crate) fn int(out: &mut Vec<u8>, v: i64) {
    if v < 0 {
        out.push(b'-');
    }
    uint(out, v.unsigned_abs());
}

/// Appends `v` as serde_json writes an `f64`: its shortest round-trip
/// form, `null` when not finite.
pub(crate) fn float(out: &mut Vec<u8>, v: f64) {
    if v.is_finite() {
        // Writing into a Vec cannot fail, nor can an f64's serialisation.
        let _ = v.serialize(&mut serde_json::Serializer::new(&mut *out));
    } else {
        out.extend_from_slice(b"null");
    }
}

/// Appends `Some(v)` as [`float`], `None` as `null`.
pub(crate) fn opt_float(out: &mut Vec<u8>, v: Option<f64>) {
    match v {
        Some(v) => float(out, v),
        None => out.extend_from_slice(b"null"),
    }
}

/// Appends `s` as a JSON string with serde_json's escapes.
pub(crate) fn string(out: &mut Vec<u8>, s: &str) {
    // As for `float`: infallible into a Vec.
    let _ = s.serialize(&mut serde_json::Serializer::new(&mut *out));
}

fn boolean(out: &mut Vec<u8>, b: bool) {
    out.extend_from_slice(if b { b"true" } else { b"false" });
}

impl WriteJson for SampleMsg {
    fn write_json(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(br#"{"seq":"#);
        uint(out, self.seq);
        out.extend_from_slice(br#","board_time_us":"#);
        uint(out, self.board_time_us);
        out.extend_from_slice(br#","counts":["#);
        for (i, &c) in self.counts.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            int(out, i64::from(c));
        }
        out.extend_from_slice(br#"],"resolver":"#);
        uint(out, u64::from(self.resolver));
        out.extend_from_slice(br#","flags":"#);
        uint(out, u64::from(self.flags));
        if let Some(t) = self.host_time_ns {
            out.extend_from_slice(br#","host_time_ns":"#);
            uint(out, t);
        }
        if let Some(p) = self.board_time {
            out.extend_from_slice(br#","board_time":""#);
            out.extend_from_slice(p.name().as_bytes());
            out.push(b'"');
        }
        out.push(b'}');
    }
}

/// The `/knee` message's fields, with the reason not yet text.
fn knee(out: &mut Vec<u8>, psi: Option<f64>, valid: bool, theta1: Option<f64>) {
    out.extend_from_slice(br#"{"psi":"#);
    opt_float(out, psi);
    out.extend_from_slice(br#","valid":"#);
    boolean(out, valid);
    out.extend_from_slice(br#","theta1":"#);
    opt_float(out, theta1);
    out.extend_from_slice(br#","reason":"#);
}

impl WriteJson for KneeMsg {
    fn write_json(&self, out: &mut Vec<u8>) {
        knee(out, self.psi, self.valid, self.theta1);
        match &self.reason {
            Some(r) => string(out, r),
            None => out.extend_from_slice(b"null"),
        }
        out.push(b'}');
    }
}

/// The `/knee` message of an estimate (the bytes of
/// `crate::record::knee_msg(est)`'s JSON), its reason formatted into
/// `scratch` instead of a new `String`.
pub fn write_knee_estimate(est: &KneeEstimate, scratch: &mut String, out: &mut Vec<u8>) {
    let valid = est.is_valid();
    knee(
        out,
        est.valid_psi_rad(),
        valid,
        valid.then_some(est.theta1_rad),
    );
    match &est.invalid {
        Some(reason) => {
            scratch.clear();
            let _ = write!(scratch, "{reason}");
            string(out, scratch);
        }
        None => out.extend_from_slice(b"null"),
    }
    out.push(b'}');
}

impl WriteJson for ReferenceMsg {
    fn write_json(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(br#"{"psi":"#);
        opt_float(out, self.psi);
        out.extend_from_slice(br#","valid":"#);
        boolean(out, self.valid);
        out.push(b'}');
    }
}

/// `{"k1":v1,"k2":v2,…}`: each field's key, then its value written by `value`.
fn object<V: Copy>(out: &mut Vec<u8>, fields: &[(&str, V)], value: fn(&mut Vec<u8>, V)) {
    for (i, (key, v)) in fields.iter().enumerate() {
        out.extend_from_slice(if i == 0 { b"{\"" } else { b",\"" });
        out.extend_from_slice(key.as_bytes());
        out.extend_from_slice(b"\":");
        value(out, *v);
    }
    out.push(b'}');
}

impl WriteJson for TruthMsg {
    fn write_json(&self, out: &mut Vec<u8>) {
        let fields = [
            ("theta1", self.theta1),
            ("theta2", self.theta2),
            ("psi", self.psi),
            ("omega1", self.omega1),
            ("omega2", self.omega2),
        ];
        object(out, &fields, float);
    }
}

impl WriteJson for BoardStatus {
    fn write_json(&self, out: &mut Vec<u8>) {
        let fields = [
            ("fw_major", u64::from(self.fw_major)),
            ("fw_minor", u64::from(self.fw_minor)),
            ("fs_hz", u64::from(self.fs_hz)),
            ("state", u64::from(self.state)),
            ("error_count", u64::from(self.error_count)),
        ];
        object(out, &fields, uint);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use drivers::BoardTimeProvenance;
    use estimator::{Bar, Invalid};
    use proptest::prelude::*;

    fn same<T: WriteJson + Serialize + std::fmt::Debug>(msg: &T) {
        let mut ours = Vec::new();
        msg.write_json(&mut ours);
        let theirs = serde_json::to_vec(msg).unwrap();
        assert_eq!(
            String::from_utf8_lossy(&ours),
            String::from_utf8_lossy(&theirs),
            "{msg:?}"
        );
    }

    #[test]
    fn integers_at_every_digit_count_are_written_as_rust_prints_them() {
        let mut values = vec![0u64, u64::MAX, u64::MAX - 1];
        let mut p = 1u64;
        while let Some(next) = p.checked_mul(10) {
            values.extend([p - 1, p, p + 1, next - 1]);
            p = next;
        }
        values.extend([p - 1, p, p + 1]);
        for v in values {
            let mut out = b"x".to_vec();
            uint(&mut out, v);
            assert_eq!(String::from_utf8(out).unwrap(), format!("x{v}"));
            let mut out = Vec::new();
            int(&mut out, -(v.min(i64::MAX as u64) as i64));
            assert_eq!(
                String::from_utf8(out).unwrap(),
                (-(v.min(i64::MAX as u64) as i64)).to_string()
            );
        }
        let mut out = Vec::new();
        int(&mut out, i64::MIN);
        assert_eq!(String::from_utf8(out).unwrap(), i64::MIN.to_string());
    }

    /// Floats that stress the formatter: signs, zeros, non-finite, the
    /// extremes, subnormals, values at the switch to exponent form.
    const EDGE: [f64; 18] = [
        0.0,
        -0.0,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::MAX,
        f64::MIN,
        f64::MIN_POSITIVE,
        5e-324,
        -5e-324,
        1e16,
        1e15,
        1.2345678901234567e-7,
        0.1,
        std::f64::consts::PI,
        -std::f64::consts::PI,
        1e-5,
        123456789012345680.0,
    ];

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            any::<f64>(),
            -10.0..10.0f64,
            proptest::sample::select(EDGE.to_vec()),
        ]
    }

    fn provenance() -> impl Strategy<Value = Option<BoardTimeProvenance>> {
        proptest::option::of(proptest::sample::select(vec![
            BoardTimeProvenance::Native,
            BoardTimeProvenance::Measured,
            BoardTimeProvenance::Extrapolated,
        ]))
    }

    fn reasons() -> Vec<Option<Invalid>> {
        let mut all = vec![None];
        for channel in [0u8, 1, 8, 255] {
            all.push(Some(Invalid::MissingChannel { channel }));
            all.push(Some(Invalid::NonFinite { channel }));
            all.push(Some(Invalid::Overrange { channel }));
        }
        for m in EDGE {
            all.push(Some(Invalid::LowSpecificForce {
                bar: Bar::Upper,
                magnitude_mps2: m,
            }));
            all.push(Some(Invalid::LowSpecificForce {
                bar: Bar::Lower,
                magnitude_mps2: m,
            }));
            all.push(Some(Invalid::LengthMismatch {
                upper_mps2: m,
                lower_mps2: -m,
            }));
        }
        all
    }

    #[test]
    fn edge_values_equal_serde_json() {
        for v in EDGE {
            for o in [Some(v), None] {
                same(&ReferenceMsg {
                    psi: o,
                    valid: o.is_some(),
                });
                same(&KneeMsg {
                    psi: o,
                    valid: true,
                    theta1: Some(v),
                    reason: None,
                });
            }
            same(&TruthMsg {
                theta1: v,
                theta2: -v,
                psi: v * 0.5,
                omega1: v,
                omega2: 0.0,
            });
        }
        same(&SampleMsg {
            seq: u64::MAX,
            board_time_us: 0,
            counts: [i16::MIN, i16::MAX, 0, -1, 1, 4096, -4096, 9],
            resolver: u16::MAX,
            flags: 0,
            host_time_ns: Some(u64::MAX),
            board_time: Some(BoardTimeProvenance::Extrapolated),
        });
        same(&BoardStatus {
            fw_major: 255,
            fw_minor: 0,
            fs_hz: u16::MAX,
            state: 2,
            error_count: 7,
        });
        // Strings that need escapes, as the KneeMsg read back may carry.
        for r in [
            "",
            "\"quoted\" \\ back",
            "tab\tnew\nline\u{1}\u{1f}",
            "m/s² ψ",
        ] {
            same(&KneeMsg {
                psi: None,
                valid: false,
                theta1: None,
                reason: Some(r.to_string()),
            });
        }
    }

    #[test]
    fn the_knee_of_an_estimate_equals_serde_json_of_its_message() {
        let mut scratch = String::new();
        for invalid in reasons() {
            for (psi, theta1) in [(0.25, -1.5), (f64::NAN, 0.0), (-0.0, f64::INFINITY)] {
                let est = KneeEstimate {
                    psi_rad: psi,
                    theta1_rad: theta1,
                    theta2_rad: theta1 + psi,
                    knee_upper_mps2: [0.0, 9.8],
                    knee_lower_mps2: [0.0, 9.8],
                    hip_specific_force_mps2: 9.8,
                    invalid,
                };
                let mut ours = Vec::new();
                write_knee_estimate(&est, &mut scratch, &mut ours);
                let theirs = serde_json::to_vec(&crate::record::knee_msg(&est)).unwrap();
                assert_eq!(
                    String::from_utf8_lossy(&ours),
                    String::from_utf8_lossy(&theirs)
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn sample_equals_serde_json(
            seq: u64, board_time_us: u64, counts: [i16; 8], resolver: u16, flags: u16,
            host_time_ns: Option<u64>, board_time in provenance(),
        ) {
            same(&SampleMsg { seq, board_time_us, counts, resolver, flags, host_time_ns, board_time });
        }

        #[test]
        fn knee_reference_truth_equal_serde_json(
            a in any_f64(), b in any_f64(), c in any_f64(), d in any_f64(), e in any_f64(),
            some_a: bool, some_b: bool, valid: bool, reason in proptest::option::of(".{0,12}"),
        ) {
            same(&KneeMsg { psi: some_a.then_some(a), valid, theta1: some_b.then_some(b), reason });
            same(&ReferenceMsg { psi: some_a.then_some(c), valid });
            same(&TruthMsg { theta1: a, theta2: b, psi: c, omega1: d, omega2: e });
        }

        #[test]
        fn status_equals_serde_json(fw_major: u8, fw_minor: u8, fs_hz: u16, state: u8, error_count: u8) {
            same(&BoardStatus { fw_major, fw_minor, fs_hz, state, error_count });
        }
    }
}
