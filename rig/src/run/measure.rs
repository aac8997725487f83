//! Measurements as test stations have them (after OpenHTF and TestStand):
//! what is measured ([`Quantity`], [`What`]), in which [`Units`], against
//! which [`Limit`] (a TestStand comparison kind, low/high, an optional
//! OpenHTF-style marginal band), and the outcome of one value: PASS, FAIL,
//! or UNSET when no value could be taken.

use std::ops::Range;

use serde::Serialize;

use crate::validate::Stats;

/// What a measurement measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Quantity {
    /// Rms knee error against the resolver, rad.
    KneeRms,
    /// Largest |knee error|, rad.
    KneeMax,
    /// Delay of the estimate behind the resolver, s.
    Delay,
    /// Fraction of samples lost (sequence gaps).
    LostFraction,
    /// Fraction of samples excluded from validation (estimate or reference invalid).
    ExcludedFraction,
    /// Samples with the resolver fault flag, count.
    ResolverFaults,
    /// RMS residual of the static fit of the plan's static poses so far
    /// (`calib::fit_static`, as `rig calibrate`), m/s².
    CalibrationResidual,
}

/// Whether a failed measurement is the board's accuracy (exit 3) or the
/// data's quality (exit 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Class {
    /// The board is outside a limit.
    #[default]
    Accuracy,
    /// The data are not good enough to judge it.
    DataQuality,
}

impl Quantity {
    /// Every name, for messages.
    pub const NAMES: &'static str = "knee-rms, knee-max, delay, lost-fraction, excluded-fraction, resolver-faults, calibration-residual";

    /// The quantity named `name`.
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "knee-rms" => Self::KneeRms,
            "knee-max" => Self::KneeMax,
            "delay" => Self::Delay,
            "lost-fraction" => Self::LostFraction,
            "excluded-fraction" => Self::ExcludedFraction,
            "resolver-faults" => Self::ResolverFaults,
            "calibration-residual" => Self::CalibrationResidual,
            _ => return None,
        })
    }

    /// Its name in plans.
    pub fn name(self) -> &'static str {
        match self {
            Self::KneeRms => "knee-rms",
            Self::KneeMax => "knee-max",
            Self::Delay => "delay",
            Self::LostFraction => "lost-fraction",
            Self::ExcludedFraction => "excluded-fraction",
            Self::ResolverFaults => "resolver-faults",
            Self::CalibrationResidual => "calibration-residual",
        }
    }

    /// Whether it compares the estimate with the resolver (and so needs its zero).
    pub fn needs_reference(self) -> bool {
        matches!(self, Self::KneeRms | Self::KneeMax | Self::Delay)
    }

    /// Accuracy or data quality.
    pub fn class(self) -> Class {
        match self {
            Self::KneeRms | Self::KneeMax | Self::Delay | Self::CalibrationResidual => {
                Class::Accuracy
            }
            Self::LostFraction | Self::ExcludedFraction | Self::ResolverFaults => {
                Class::DataQuality
            }
        }
    }

    /// The values it can take, in `units`.
    pub fn range_in(self, units: Units) -> (f64, f64) {
        match self {
            Self::KneeRms | Self::KneeMax | Self::ResolverFaults | Self::CalibrationResidual => {
                (0.0, f64::INFINITY)
            }
            Self::Delay => (f64::NEG_INFINITY, f64::INFINITY),
            Self::LostFraction | Self::ExcludedFraction => (0.0, units.per_si()),
        }
    }
}

/// Raw or low-passed error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Filter {
    /// Every sample's error.
    Raw,
    /// After the zero-phase low-pass of `[setup] lowpass_hz`.
    Lowpass,
}

/// A quantity with how it is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct What {
    /// The quantity.
    pub quantity: Quantity,
    /// Knee errors: raw or low-passed (default low-passed).
    pub filter: Option<Filter>,
    /// Knee errors: after compensating the delay (default true).
    pub aligned: Option<bool>,
}

impl What {
    /// Checks that `filter` and `aligned` are given only for knee errors.
    pub fn new(
        quantity: Quantity,
        filter: Option<(&str, Range<usize>)>,
        aligned: Option<bool>,
    ) -> Result<Self, (Option<Range<usize>>, String)> {
        let knee = matches!(quantity, Quantity::KneeRms | Quantity::KneeMax);
        let filter = match filter {
            None => knee.then_some(Filter::Lowpass),
            Some((_, span)) if !knee => {
                return Err((
                    Some(span),
                    format!(
                        "`filter` applies to knee-rms and knee-max, not {}",
                        quantity.name()
                    ),
                ))
            }
            Some(("raw", _)) => Some(Filter::Raw),
            Some(("lowpass", _)) => Some(Filter::Lowpass),
            Some((other, span)) => {
                return Err((
                    Some(span),
                    format!("unknown filter `{other}`; filters are raw, lowpass"),
                ))
            }
        };
        if aligned.is_some() && !knee {
            return Err((
                None,
                format!(
                    "`aligned` applies to knee-rms and knee-max, not {}",
                    quantity.name()
                ),
            ));
        }
        Ok(Self {
            quantity,
            filter,
            aligned: if knee {
                Some(aligned.unwrap_or(true))
            } else {
                None
            },
        })
    }
}

/// Units of a measurement's limits and value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Units {
    /// rad
    #[serde(rename = "rad")]
    Rad,
    /// degrees
    #[serde(rename = "deg")]
    Deg,
    /// s
    #[serde(rename = "s")]
    Second,
    /// ms
    #[serde(rename = "ms")]
    Millisecond,
    /// dimensionless fraction
    #[serde(rename = "1")]
    Fraction,
    /// per cent
    #[serde(rename = "%")]
    Percent,
    /// a count
    #[serde(rename = "count")]
    Count,
    /// m/s²
    #[serde(rename = "m/s^2")]
    Mps2,
}

impl Units {
    /// The units `name`, which must suit `quantity`.
    pub fn parse(name: &str, quantity: Quantity) -> Result<Self, String> {
        let (allowed, list): (&[Units], &str) = match quantity {
            Quantity::KneeRms | Quantity::KneeMax => (&[Units::Rad, Units::Deg], "rad, deg"),
            Quantity::Delay => (&[Units::Second, Units::Millisecond], "s, ms"),
            Quantity::LostFraction | Quantity::ExcludedFraction => {
                (&[Units::Fraction, Units::Percent], "1, %")
            }
            Quantity::ResolverFaults => (&[Units::Count], "count"),
            Quantity::CalibrationResidual => (&[Units::Mps2], "m/s^2"),
        };
        allowed
            .iter()
            .copied()
            .find(|u| u.name() == name)
            .ok_or_else(|| format!("units `{name}` do not suit {}: use {list}", quantity.name()))
    }

    /// Its name in plans.
    pub fn name(self) -> &'static str {
        match self {
            Units::Rad => "rad",
            Units::Deg => "deg",
            Units::Second => "s",
            Units::Millisecond => "ms",
            Units::Fraction => "1",
            Units::Percent => "%",
            Units::Count => "count",
            Units::Mps2 => "m/s^2",
        }
    }

    /// How many of these units one SI unit is.
    pub fn per_si(self) -> f64 {
        match self {
            Units::Deg => 180.0 / std::f64::consts::PI,
            Units::Millisecond => 1e3,
            Units::Percent => 100.0,
            _ => 1.0,
        }
    }
}

/// A comparison kind, named as TestStand names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Comparison {
    /// value ≤ high
    LE,
    /// value < high
    LT,
    /// value ≥ low
    GE,
    /// value > low
    GT,
    /// low ≤ value ≤ high
    GELE,
    /// low < value < high
    GTLT,
    /// low ≤ value < high
    GELT,
    /// low < value ≤ high
    GTLE,
}

impl Comparison {
    /// Every name, for messages.
    pub const NAMES: &'static str = "LE, LT, GE, GT, GELE, GTLT, GELT, GTLE";

    /// The comparison named `name`.
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "LE" => Self::LE,
            "LT" => Self::LT,
            "GE" => Self::GE,
            "GT" => Self::GT,
            "GELE" => Self::GELE,
            "GTLT" => Self::GTLT,
            "GELT" => Self::GELT,
            "GTLE" => Self::GTLE,
            _ => return None,
        })
    }

    /// `(needs low, needs high)`.
    fn bounds(self) -> (bool, bool) {
        match self {
            Self::LE | Self::LT => (false, true),
            Self::GE | Self::GT => (true, false),
            _ => (true, true),
        }
    }

    /// `(low inclusive, high inclusive)`.
    fn inclusive(self) -> (bool, bool) {
        match self {
            Self::LE | Self::GE | Self::GELE => (true, true),
            Self::LT | Self::GT | Self::GTLT => (false, false),
            Self::GELT => (true, false),
            Self::GTLE => (false, true),
        }
    }
}

/// A checked limit (values in the measurement's units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Limit {
    /// The comparison kind.
    pub comparison: Comparison,
    /// Low bound.
    pub low: Option<f64>,
    /// High bound.
    pub high: Option<f64>,
    /// A passing value below this is marginal.
    pub marginal_low: Option<f64>,
    /// A passing value above this is marginal.
    pub marginal_high: Option<f64>,
}

/// A bound as written, with its span in the plan.
pub type Bound = Option<(f64, Range<usize>)>;

impl Limit {
    /// Checks the bounds the comparison needs are given, and no other; that
    /// each is finite and inside `range` (the values the quantity can take);
    /// that low < high (low ≤ high for an inclusive pair); and that a
    /// marginal bound lies strictly inside the limits on its own side.
    pub fn new(
        comparison: Comparison,
        low: Bound,
        high: Bound,
        marginal_low: Bound,
        marginal_high: Bound,
        range: (f64, f64),
    ) -> Result<Self, (Option<Range<usize>>, String)> {
        let (need_low, need_high) = comparison.bounds();
        let named = [("low", &low, need_low), ("high", &high, need_high)];
        for (key, b, needed) in named {
            match (b, needed) {
                (None, true) => {
                    return Err((None, format!("comparison {comparison:?} needs `{key}`")))
                }
                (Some((_, span)), false) => {
                    return Err((
                        Some(span.clone()),
                        format!("comparison {comparison:?} takes no `{key}`"),
                    ))
                }
                _ => {}
            }
        }
        for (key, b) in [
            ("low", &low),
            ("high", &high),
            ("marginal_low", &marginal_low),
            ("marginal_high", &marginal_high),
        ] {
            if let Some((x, span)) = b {
                if !x.is_finite() {
                    return Err((
                        Some(span.clone()),
                        format!("{key} = {x}: a limit must be a finite number (a one-sided comparison has no other bound)"),
                    ));
                }
                if *x < range.0 || *x > range.1 {
                    return Err((
                        Some(span.clone()),
                        format!(
                            "{key} = {x}: impossible for this quantity, which lies in [{}, {}]",
                            range.0, range.1
                        ),
                    ));
                }
            }
        }
        let v = |b: &Bound| b.as_ref().map(|(x, _)| *x);
        let (lo, hi) = (v(&low), v(&high));
        let (inc_lo, inc_hi) = comparison.inclusive();
        if let (Some(l), Some((h, span))) = (lo, &high) {
            let empty = if inc_lo && inc_hi { l > *h } else { l >= *h };
            if empty {
                return Err((
                    Some(span.clone()),
                    format!("low = {l} and high = {h}: no value can pass {comparison:?}"),
                ));
            }
        }
        if let Some((m, span)) = &marginal_high {
            let inside = hi.is_some_and(|h| *m < h) && lo.is_none_or(|l| *m >= l);
            if !inside {
                return Err((
                    Some(span.clone()),
                    format!("marginal_high = {m}: must be below `high` and not below `low`"),
                ));
            }
        }
        if let Some((m, span)) = &marginal_low {
            let inside = lo.is_some_and(|l| *m > l)
                && hi.is_none_or(|h| *m <= h)
                && v(&marginal_high).is_none_or(|mh| *m <= mh);
            if !inside {
                return Err((
                    Some(span.clone()),
                    format!("marginal_low = {m}: must be above `low`, not above `high` nor `marginal_high`"),
                ));
            }
        }
        Ok(Self {
            comparison,
            low: lo,
            high: hi,
            marginal_low: v(&marginal_low),
            marginal_high: v(&marginal_high),
        })
    }

    /// Whether `value` passes.
    pub fn passes(&self, value: f64) -> bool {
        let (inc_lo, inc_hi) = self.comparison.inclusive();
        let lo_ok = self
            .low
            .is_none_or(|l| if inc_lo { value >= l } else { value > l });
        let hi_ok = self
            .high
            .is_none_or(|h| if inc_hi { value <= h } else { value < h });
        !value.is_nan() && lo_ok && hi_ok
    }

    /// The outcome of `value` (`None`: nothing could be measured), and
    /// whether a passing value is in the marginal band.
    pub fn judge(&self, value: Option<f64>) -> (Verdict, bool) {
        match value {
            None => (Verdict::Unset, false),
            Some(x) if self.passes(x) => {
                let marginal = self.marginal_low.is_some_and(|m| x < m)
                    || self.marginal_high.is_some_and(|m| x > m);
                (Verdict::Pass, marginal)
            }
            Some(_) => (Verdict::Fail, false),
        }
    }

    /// The limit in words, e.g. `≤ 0.02` or `in [0.1, 0.2)`.
    pub fn describe(&self) -> String {
        let (inc_lo, inc_hi) = self.comparison.inclusive();
        match (self.low, self.high) {
            (None, Some(h)) => format!("{} {h}", if inc_hi { "≤" } else { "<" }),
            (Some(l), None) => format!("{} {l}", if inc_lo { "≥" } else { ">" }),
            (Some(l), Some(h)) => format!(
                "in {}{l}, {h}{}",
                if inc_lo { "[" } else { "(" },
                if inc_hi { "]" } else { ")" }
            ),
            (None, None) => "none".into(),
        }
    }
}

/// The outcome of one measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "UPPERCASE")]
pub enum Verdict {
    /// Within its limit.
    Pass,
    /// Outside its limit.
    Fail,
    /// Not measured (no value could be taken).
    #[default]
    Unset,
}

impl Verdict {
    /// `PASS`, `FAIL`, `UNSET`.
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Pass => "PASS",
            Verdict::Fail => "FAIL",
            Verdict::Unset => "UNSET",
        }
    }
}

/// What a phase's data give, SI: the statistics of its measured window.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Figures {
    /// Raw error.
    pub raw: Option<Stats>,
    /// Low-passed error.
    pub lowpass: Option<Stats>,
    /// Raw error after delay compensation.
    pub aligned_raw: Option<Stats>,
    /// Low-passed error after delay compensation.
    pub aligned_lowpass: Option<Stats>,
    /// The delay found, s.
    pub delay_s: Option<f64>,
    /// Samples compared.
    pub samples: usize,
    /// Samples excluded.
    pub excluded: usize,
    /// Samples lost (sequence gaps).
    pub lost: u64,
    /// Samples with the resolver fault flag.
    pub resolver_faults: u64,
    /// Whether the resolver zero was known.
    pub zero_known: bool,
    /// The static fit's rms residual, m/s².
    pub calibration_residual: Option<f64>,
    /// Why there is none.
    pub calibration_why: Option<String>,
}

/// The value of `what` in `figures`, SI, with a note where it was taken
/// otherwise than asked or could not be taken.
pub fn take(what: &What, f: &Figures) -> (Option<f64>, Option<String>) {
    let received = f.samples + f.excluded;
    match what.quantity {
        Quantity::KneeRms | Quantity::KneeMax => {
            if !f.zero_known {
                return (
                    None,
                    Some("no resolver zero (no valid rest samples)".into()),
                );
            }
            let lowpass = what.filter == Some(Filter::Lowpass);
            let (aligned, plain) = if lowpass {
                (f.aligned_lowpass, f.lowpass)
            } else {
                (f.aligned_raw, f.raw)
            };
            let (stats, note) = match (what.aligned, aligned) {
                (Some(true), Some(s)) => (Some(s), None),
                (Some(true), None) => (
                    plain,
                    plain.map(|_| {
                        "no delay could be found (too little motion): taken without alignment"
                            .to_string()
                    }),
                ),
                _ => (plain, None),
            };
            let value = stats.map(|s| match what.quantity {
                Quantity::KneeRms => s.rms,
                _ => s.max_abs,
            });
            match value {
                Some(v) => (Some(v), note),
                None => (
                    None,
                    Some("no sample could be compared with the resolver".into()),
                ),
            }
        }
        Quantity::Delay => match f.delay_s {
            Some(d) => (Some(d), None),
            None => (
                None,
                Some("no delay could be found (too little motion or no valid samples)".into()),
            ),
        },
        Quantity::ExcludedFraction => {
            if received == 0 {
                (None, Some("no samples".into()))
            } else {
                (Some(f.excluded as f64 / received as f64), None)
            }
        }
        Quantity::LostFraction => {
            let all = received as f64 + f.lost as f64;
            if all == 0.0 {
                (None, Some("no samples".into()))
            } else {
                (Some(f.lost as f64 / all), None)
            }
        }
        Quantity::ResolverFaults => {
            if received == 0 {
                (None, Some("no samples".into()))
            } else {
                (Some(f.resolver_faults as f64), None)
            }
        }
        Quantity::CalibrationResidual => match f.calibration_residual {
            Some(v) => (Some(v), None),
            None => (
                None,
                Some(
                    f.calibration_why
                        .clone()
                        .unwrap_or_else(|| "no static poses before this measurement".into()),
                ),
            ),
        },
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn b(x: f64) -> Bound {
        Some((x, 0..1))
    }

    #[test]
    fn comparisons_by_hand() {
        let le = Limit::new(
            Comparison::LE,
            None,
            b(1.0),
            None,
            b(0.8),
            (0.0, f64::INFINITY),
        )
        .unwrap();
        assert_eq!(le.judge(Some(1.0)), (Verdict::Pass, true));
        assert_eq!(le.judge(Some(0.5)), (Verdict::Pass, false));
        assert_eq!(le.judge(Some(1.0 + 1e-12)), (Verdict::Fail, false));
        assert_eq!(le.judge(Some(f64::NAN)).0, Verdict::Fail);
        assert_eq!(le.judge(None).0, Verdict::Unset);
        let lt = Limit::new(
            Comparison::LT,
            None,
            b(1.0),
            None,
            None,
            (0.0, f64::INFINITY),
        )
        .unwrap();
        assert_eq!(lt.judge(Some(1.0)).0, Verdict::Fail);
        let gtle = Limit::new(
            Comparison::GTLE,
            b(-1.0),
            b(1.0),
            b(-0.5),
            None,
            (f64::NEG_INFINITY, f64::INFINITY),
        )
        .unwrap();
        assert_eq!(gtle.judge(Some(-1.0)).0, Verdict::Fail);
        assert_eq!(gtle.judge(Some(-0.9)), (Verdict::Pass, true));
        assert_eq!(gtle.judge(Some(1.0)), (Verdict::Pass, false));
    }

    #[test]
    fn impossible_limits_are_refused() {
        let any = (f64::NEG_INFINITY, f64::INFINITY);
        let frac = (0.0, 1.0);
        for (c, lo, hi, ml, mh, range) in [
            (Comparison::LE, None, b(f64::NAN), None, None, any),
            (Comparison::LE, None, b(f64::INFINITY), None, None, any),
            (Comparison::LE, None, b(-0.1), None, None, frac),
            (Comparison::GELE, b(2.0), b(1.0), None, None, any),
            (Comparison::GTLT, b(1.0), b(1.0), None, None, any),
            (Comparison::LE, b(0.0), b(1.0), None, None, any),
            (Comparison::GE, None, None, None, None, any),
            (Comparison::LE, None, b(1.0), None, b(1.5), any),
            (Comparison::GE, b(1.0), None, b(0.5), None, any),
        ] {
            assert!(
                Limit::new(c, lo.clone(), hi.clone(), ml, mh, range).is_err(),
                "{c:?} {lo:?} {hi:?}"
            );
        }
        assert!(Limit::new(Comparison::GELE, b(1.0), b(1.0), None, None, any).is_ok());
    }

    #[test]
    fn units_suit_their_quantity() {
        assert_eq!(Units::parse("deg", Quantity::KneeRms), Ok(Units::Deg));
        assert!(Units::parse("s", Quantity::KneeRms).is_err());
        assert!((Units::Deg.per_si() - 57.29577951308232).abs() < 1e-12);
        assert_eq!(
            Quantity::LostFraction.range_in(Units::Percent),
            (0.0, 100.0)
        );
    }
}
