//! Short text for messages: numbers as a person writes them (`1.022`, not
//! `1.0219999999999998`; `1e300`, not 301 digits) and untrusted text clipped
//! (a 50 MB CSV cell is never echoed whole).

/// `x` with at most six significant digits, trailing zeros dropped;
/// exponent form outside 1e-4 to 1e9. `NaN`, `inf`, `-inf` as such.
pub fn num(x: f64) -> String {
    if x.is_nan() {
        return "NaN".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf" } else { "-inf" }.into();
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if (1e-4..1e9).contains(&a) {
        let decimals = (5 - a.log10().floor() as i32).max(0) as usize;
        trim_zeros(&format!("{x:.decimals$}")).to_string()
    } else {
        let s = format!("{x:.5e}");
        match s.split_once('e') {
            Some((mantissa, exp)) => format!("{}e{exp}", trim_zeros(mantissa)),
            None => s,
        }
    }
}

/// `1.50000` → `1.5`, `2.000` → `2`; text without a point as it is.
fn trim_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

/// A count as digits (a named helper so that messages read alike).
pub fn count(n: u64) -> String {
    n.to_string()
}

/// `s` cut to `max_chars` characters, saying how long it was when cut.
pub fn clip(s: &str, max_chars: usize) -> String {
    match s.char_indices().nth(max_chars) {
        None => s.to_string(),
        Some((end, _)) => format!("{}… ({} bytes)", &s[..end], s.len()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_short() {
        for (x, want) in [
            (1.0219999999999998, "1.022"),
            (0.1 + 0.2, "0.3"),
            (1e300, "1e300"),
            (-1e300, "-1e300"),
            (2000.0, "2000"),
            (0.05, "0.05"),
            (5e-5, "5e-5"),
            (1e-300, "1e-300"),
            (123456.7, "123457"),
            (0.0, "0"),
            (f64::NAN, "NaN"),
            (f64::NEG_INFINITY, "-inf"),
            (500.0, "500"),
            (9.80665, "9.80665"),
        ] {
            assert_eq!(num(x), want, "{x:e}");
        }
    }

    #[test]
    fn clipping() {
        assert_eq!(clip("abc", 5), "abc");
        let long = "x".repeat(1000);
        let c = clip(&long, 10);
        assert!(
            c.starts_with("xxxxxxxxxx…") && c.contains("1000 bytes"),
            "{c}"
        );
        assert!(clip("ééééé", 2).starts_with("éé…"));
    }
}
