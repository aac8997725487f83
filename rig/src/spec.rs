//! Source specs, parsed once: `rig record --source BACKEND:WHAT` with the
//! flags that qualify it becomes a typed [`SourceSpec`] (link parameters as
//! numbers, not strings), and `rig mock-board --link` a [`BoardLink`]. Both
//! share the scenario, interface and sample-rate rules here.
//!
//! A flag that does not apply to the chosen source (`--baud` on `mock:`,
//! `--seed` on `serial:`, `--realtime` on a live source, …) is a
//! [`UsageError`] naming the flag, as is an unknown backend or scenario.

use std::fmt;
use std::path::PathBuf;

use acc8r_proto::icd::{rate_allowed, MAX_RATE_HZ, MIN_RATE_HZ};
use sim::wire::Faults;
use sim::{ForcedParams, FreeSwingParams, Scenario, SCENARIO_NAMES};

use crate::error::UsageError;
use crate::link::Link;
use crate::sim_source::MockLink;

/// The source specs this build understands, for messages.
pub const SOURCES: &str =
    "mock:free-swing, mock:forced, mock:static-poses, serial:PATH, slcan:PATH, can:IFACE, candump:FILE, mcap:FILE";

/// Seed of the simulation when `--seed` is not given.
pub const DEFAULT_SEED: u64 = 1;
/// Serial baud of `serial:` and `slcan:` when `--baud` is not given.
pub const DEFAULT_BAUD: u32 = 921_600;
/// CAN bit rate of `slcan:` when `--bitrate` is not given, bit/s.
pub const DEFAULT_BITRATE_BPS: u32 = 1_000_000;
/// CAN bit rate assumed for `can:` in the link budget (SocketCAN interfaces
/// are set up with `ip link`), bit/s.
pub const SOCKETCAN_BITRATE_BPS: f64 = 1e6;

/// The simulated rig and board: `mock:` sources and `rig mock-board`.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSpec {
    /// What the rig does, with its parameters.
    pub scenario: Scenario,
    /// Seed of the simulation's noise (and of mock-board's faults).
    pub seed: u64,
    /// Sample rate, Hz: a whole number in the ICD's range.
    pub rate_hz: f64,
    /// Board file (TOML): the simulated board's true errors.
    pub board: Option<PathBuf>,
    /// How the board reaches rig (`record --mock-link`).
    pub link: MockLink,
    /// Faults on that link.
    pub faults: Faults,
}

/// A source, with every parameter it takes.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    /// `mock:SCENARIO`: the simulated rig.
    Mock(SimSpec),
    /// `serial:PATH`: the board's UART.
    Serial {
        /// Serial device.
        path: String,
        /// Baud.
        baud: u32,
    },
    /// `slcan:PATH`: a SLCAN adapter on the board's CAN bus.
    Slcan {
        /// Serial device of the adapter.
        path: String,
        /// Baud of the adapter's serial line.
        baud: u32,
        /// CAN bit rate the adapter is set to, bit/s.
        bitrate_bps: u32,
    },
    /// `can:IFACE`: a SocketCAN interface.
    Can {
        /// Interface, e.g. `can0`.
        iface: String,
    },
    /// `candump:FILE`: a `candump -L` log replayed.
    Candump {
        /// The log.
        path: PathBuf,
        /// Paced by the log's timestamps.
        realtime: bool,
    },
    /// `mcap:FILE`: a recording's raw samples replayed.
    Mcap {
        /// The recording.
        path: PathBuf,
        /// Paced by board time.
        realtime: bool,
    },
}

/// The flags of `rig record` that qualify a source, as given (`None`: not
/// given).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SourceFlags {
    /// `--realtime`.
    pub realtime: bool,
    /// `--baud`.
    pub baud: Option<u32>,
    /// `--bitrate`, bit/s.
    pub bitrate_bps: Option<u32>,
    /// `--candump-out` was given.
    pub candump_out: bool,
    /// `--seed`.
    pub seed: Option<u64>,
    /// `--rate`, Hz.
    pub rate_hz: Option<f64>,
    /// `--board`.
    pub board: Option<PathBuf>,
    /// `--theta1-deg`.
    pub theta1_deg: Option<f64>,
    /// `--psi-deg`.
    pub psi_deg: Option<f64>,
    /// `--sine-hz`.
    pub sine_hz: Option<f64>,
    /// `--sine-amplitude-deg`.
    pub sine_amplitude_deg: Option<f64>,
    /// `--knee-free`.
    pub knee_free: bool,
    /// `--mock-link`.
    pub mock_link: Option<String>,
    /// The fault flags (none given: no faults).
    pub faults: Faults,
}

/// The backends, by the name before the colon.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Backend {
    Mock,
    Serial,
    Slcan,
    Can,
    Candump,
    Mcap,
}

impl Backend {
    fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "mock" => Self::Mock,
            "serial" => Self::Serial,
            "slcan" => Self::Slcan,
            "can" => Self::Can,
            "candump" => Self::Candump,
            "mcap" => Self::Mcap,
            _ => return None,
        })
    }
}

impl SourceSpec {
    /// Parses `--source` (`BACKEND:WHAT`) with the flags that qualify it.
    pub fn parse(spec: &str, flags: &SourceFlags) -> Result<Self, UsageError> {
        let (name, rest) = spec.split_once(':').ok_or_else(|| {
            UsageError::new(format!(
                "--source {spec}: expected BACKEND:WHAT, e.g. mock:free-swing"
            ))
        })?;
        let backend = Backend::from_name(name).ok_or_else(|| {
            UsageError::new(format!(
                "--source {spec}: unknown backend `{name}`; this build has: {SOURCES}"
            ))
        })?;
        if backend != Backend::Mock {
            check_flags(spec, backend, None, flags)?;
        }
        let named = |what: &str, example: &str| -> Result<String, UsageError> {
            if rest.trim().is_empty() {
                Err(UsageError::new(format!(
                    "--source {spec} names no {what}: write e.g. `{name}:{example}`"
                )))
            } else {
                Ok(rest.to_string())
            }
        };
        Ok(match backend {
            Backend::Mock => {
                let scenario =
                    scenario(rest).map_err(|e| UsageError::new(format!("--source {spec}: {e}")))?;
                check_flags(spec, backend, Some(&scenario), flags)?;
                Self::Mock(SimSpec {
                    scenario: with_params(scenario, flags),
                    seed: flags.seed.unwrap_or(DEFAULT_SEED),
                    rate_hz: rate_hz("--rate", flags.rate_hz.unwrap_or(sim::DEFAULT_FS_HZ))?,
                    board: flags.board.clone(),
                    link: match &flags.mock_link {
                        None => MockLink::default(),
                        Some(name) => MockLink::parse(name).ok_or_else(|| {
                            UsageError::new(format!(
                                "--mock-link {name}: unknown link; known: {}",
                                MockLink::NAMES
                            ))
                        })?,
                    },
                    faults: flags.faults,
                })
            }
            Backend::Serial => Self::Serial {
                path: named("serial port", "/dev/ttyUSB0")?,
                baud: flags.baud.unwrap_or(DEFAULT_BAUD),
            },
            Backend::Slcan => Self::Slcan {
                path: named("serial port", "/dev/ttyUSB0")?,
                baud: flags.baud.unwrap_or(DEFAULT_BAUD),
                bitrate_bps: flags.bitrate_bps.unwrap_or(DEFAULT_BITRATE_BPS),
            },
            Backend::Can => Self::Can {
                iface: iface(rest).map(str::to_string).ok_or_else(|| {
                    UsageError::new(format!(
                        "--source {spec} names no CAN interface: write e.g. `can:can0`"
                    ))
                })?,
            },
            Backend::Candump => Self::Candump {
                path: named("file", "run.log")?.into(),
                realtime: flags.realtime,
            },
            Backend::Mcap => Self::Mcap {
                path: named("file", "run.mcap")?.into(),
                realtime: flags.realtime,
            },
        })
    }

    /// The link the samples come over, for the link budget ([`crate::link`]).
    pub fn link(&self) -> Option<Link> {
        match self {
            Self::Serial { baud, .. } => Some(Link::Uart {
                baud: f64::from(*baud),
            }),
            Self::Slcan {
                baud, bitrate_bps, ..
            } => Some(Link::Slcan {
                baud: Some(f64::from(*baud)),
                bitrate: f64::from(*bitrate_bps),
            }),
            Self::Can { .. } => Some(Link::Can {
                bitrate: SOCKETCAN_BITRATE_BPS,
            }),
            Self::Mock(_) | Self::Candump { .. } | Self::Mcap { .. } => None,
        }
    }

    /// The simulation, for `mock:` sources.
    pub fn sim(&self) -> Option<&SimSpec> {
        match self {
            Self::Mock(sim) => Some(sim),
            _ => None,
        }
    }
}

/// The spec as `--source` takes it (the link parameters are flags).
impl fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Mock(sim) => write!(f, "mock:{}", sim.scenario.name()),
            Self::Serial { path, .. } => write!(f, "serial:{path}"),
            Self::Slcan { path, .. } => write!(f, "slcan:{path}"),
            Self::Can { iface } => write!(f, "can:{iface}"),
            Self::Candump { path, .. } => write!(f, "candump:{}", path.display()),
            Self::Mcap { path, .. } => write!(f, "mcap:{}", path.display()),
        }
    }
}

/// The scenario with the parameters the flags set (the flags were checked
/// against it).
fn with_params(scenario: Scenario, flags: &SourceFlags) -> Scenario {
    match scenario {
        Scenario::FreeSwing(p) => Scenario::FreeSwing(FreeSwingParams {
            theta1_rad: flags.theta1_deg.map_or(p.theta1_rad, f64::to_radians),
            psi_rad: flags.psi_deg.map_or(p.psi_rad, f64::to_radians),
            ..p
        }),
        Scenario::Forced(p) => Scenario::Forced(ForcedParams {
            frequency_hz: flags.sine_hz.unwrap_or(p.frequency_hz),
            amplitude_rad: flags
                .sine_amplitude_deg
                .map_or(p.amplitude_rad, f64::to_radians),
            ..p
        }),
        Scenario::StaticPoses(p) => Scenario::StaticPoses(sim::StaticPosesParams {
            knee_free: flags.knee_free || p.knee_free,
            ..p
        }),
        Scenario::Rest => Scenario::Rest,
        Scenario::Driven => Scenario::Driven,
    }
}

/// Flags (each with whether it was given), whether they apply to the
/// source, and what they are for.
type FlagRule<'a> = (&'a [(&'a str, bool)], bool, &'a str);

/// Refuses the first flag given that does not apply to the source.
fn check_flags(
    spec: &str,
    backend: Backend,
    scenario: Option<&Scenario>,
    flags: &SourceFlags,
) -> Result<(), UsageError> {
    use Backend::*;
    let is = |set: &[Backend]| set.contains(&backend);
    let scenario_is = |name: &str| scenario.is_some_and(|s| s.name() == name);
    let faults = !flags.faults.is_none();
    let rules: [FlagRule; 9] = [
        (
            &[("--realtime", flags.realtime)],
            is(&[Candump, Mcap]),
            "file sources (candump:, mcap:)",
        ),
        (
            &[("--baud", flags.baud.is_some())],
            is(&[Serial, Slcan]),
            "serial:PATH and slcan:PATH",
        ),
        (
            &[("--bitrate", flags.bitrate_bps.is_some())],
            is(&[Slcan]),
            "slcan:PATH",
        ),
        (
            &[("--candump-out", flags.candump_out)],
            is(&[Slcan, Can, Candump]),
            "CAN sources (slcan:, can:, candump:)",
        ),
        (
            &[
                ("--seed", flags.seed.is_some()),
                ("--rate", flags.rate_hz.is_some()),
                ("--board", flags.board.is_some()),
                ("--mock-link", flags.mock_link.is_some()),
            ],
            is(&[Mock]),
            "simulated sources (mock:)",
        ),
        (
            &[("fault flags (--corrupt-prob, --drop-prob, …)", faults)],
            is(&[Mock]) && flags.mock_link.as_deref() != Some("none"),
            "a simulated source over a link (mock: with --mock-link uart, slcan or can)",
        ),
        (
            &[
                ("--theta1-deg", flags.theta1_deg.is_some()),
                ("--psi-deg", flags.psi_deg.is_some()),
            ],
            scenario_is("free-swing"),
            "mock:free-swing",
        ),
        (
            &[
                ("--sine-hz", flags.sine_hz.is_some()),
                ("--sine-amplitude-deg", flags.sine_amplitude_deg.is_some()),
            ],
            scenario_is("forced"),
            "mock:forced",
        ),
        (
            &[("--knee-free", flags.knee_free)],
            scenario_is("static-poses"),
            "mock:static-poses",
        ),
    ];
    for (given, applies, to) in rules {
        if let Some((flag, _)) = given.iter().find(|(_, given)| *given && !applies) {
            return Err(UsageError::new(format!(
                "{flag} does not apply to --source {spec}: it is for {to}"
            )));
        }
    }
    Ok(())
}

/// A scenario by name, with its default parameters (`mock:NAME`,
/// `mock-board --scenario NAME`).
pub fn scenario(name: &str) -> Result<Scenario, UsageError> {
    Scenario::parse(name).map_err(|_| {
        UsageError::new(format!(
            "unknown scenario `{name}`; known: {}",
            SCENARIO_NAMES.join(", ")
        ))
    })
}

/// A CAN interface name: not empty, no whitespace.
fn iface(name: &str) -> Option<&str> {
    (!name.is_empty() && !name.contains(char::is_whitespace)).then_some(name)
}

/// `hz` given with `flag` as a sample rate the board takes (ICD section 1:
/// a whole number of Hz in its range).
pub fn rate_hz(flag: &str, hz: f64) -> Result<f64, UsageError> {
    let whole = hz.is_finite() && hz.fract() == 0.0 && (0.0..=f64::from(u16::MAX)).contains(&hz);
    if whole && rate_allowed(hz as u16) {
        Ok(hz)
    } else {
        Err(UsageError::new(format!(
            "{flag} {hz}: must be a whole number of Hz from {MIN_RATE_HZ} to {MAX_RATE_HZ} (ICD section 1)"
        )))
    }
}

/// The link of `rig mock-board`, as `--link` names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BoardLink {
    /// `uart`: COBS packets (ICD section 5) on a pseudo-terminal.
    Uart,
    /// `slcan`: the CAN frames through a simulated SLCAN adapter on a
    /// pseudo-terminal.
    Slcan,
    /// `can:IFACE`: the CAN frames on a SocketCAN interface (Linux).
    Can {
        /// The interface, e.g. `vcan0`.
        iface: String,
    },
}

impl BoardLink {
    /// Parses `uart`, `slcan` or `can:IFACE`.
    pub fn parse(s: &str) -> Result<Self, UsageError> {
        match s {
            "uart" => Ok(Self::Uart),
            "slcan" => Ok(Self::Slcan),
            "can" => Err(UsageError::new(
                "link `can` names no interface: write `can:IFACE`, e.g. `can:vcan0`",
            )),
            _ => match s.strip_prefix("can:") {
                Some(name) => match iface(name) {
                    Some(iface) => Ok(Self::Can {
                        iface: iface.to_owned(),
                    }),
                    None => Err(UsageError::new(format!(
                        "link `{s}`: write `can:IFACE` with an interface name, e.g. `can:vcan0`"
                    ))),
                },
                None => Err(UsageError::new(format!(
                    "unknown link `{s}`: use uart, slcan or can:IFACE"
                ))),
            },
        }
    }

    /// The wire's link.
    pub fn wire_link(&self) -> sim::wire::Link {
        match self {
            Self::Uart => sim::wire::Link::Uart,
            Self::Slcan => sim::wire::Link::Slcan,
            Self::Can { .. } => sim::wire::Link::Can,
        }
    }
}

impl fmt::Display for BoardLink {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Can { iface } => write!(f, "can:{iface}"),
            other => f.write_str(other.wire_link().name()),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn parse(spec: &str, flags: SourceFlags) -> Result<SourceSpec, UsageError> {
        SourceSpec::parse(spec, &flags)
    }

    #[test]
    fn typed_link_parameters_with_defaults() {
        let none = SourceFlags::default;
        assert_eq!(
            parse("serial:/dev/ttyUSB0", none()).unwrap(),
            SourceSpec::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 921_600
            }
        );
        let s = parse(
            "slcan:/dev/ttyACM0",
            flags(|f| {
                f.baud = Some(115_200);
                f.bitrate_bps = Some(500_000);
                f.candump_out = true;
            }),
        )
        .unwrap();
        assert_eq!(
            s,
            SourceSpec::Slcan {
                path: "/dev/ttyACM0".into(),
                baud: 115_200,
                bitrate_bps: 500_000
            }
        );
        assert_eq!(
            s.link(),
            Some(Link::Slcan {
                baud: Some(115_200.0),
                bitrate: 500e3
            })
        );
        assert_eq!(s.to_string(), "slcan:/dev/ttyACM0");
        assert_eq!(
            parse("can:vcan0", none()).unwrap().link(),
            Some(Link::Can { bitrate: 1e6 })
        );
        let m = parse("mcap:a.mcap", flags(|f| f.realtime = true)).unwrap();
        assert_eq!(
            m,
            SourceSpec::Mcap {
                path: "a.mcap".into(),
                realtime: true
            }
        );
        assert_eq!(m.link(), None);
    }

    #[test]
    fn mock_takes_the_simulation_flags() {
        let s = parse(
            "mock:free-swing",
            flags(|f| {
                f.seed = Some(7);
                f.rate_hz = Some(1000.0);
                f.theta1_deg = Some(45.0);
            }),
        )
        .unwrap();
        let sim = s.sim().unwrap();
        assert_eq!((sim.seed, sim.rate_hz), (7, 1000.0));
        match sim.scenario {
            Scenario::FreeSwing(p) => {
                assert_eq!(p.theta1_rad, 45f64.to_radians());
                assert_eq!(p.psi_rad, FreeSwingParams::default().psi_rad);
            }
            _ => panic!("free-swing expected"),
        }
        let d = parse("mock:forced", SourceFlags::default()).unwrap();
        assert_eq!(d.sim().unwrap().seed, DEFAULT_SEED);
        assert_eq!(
            d.sim().unwrap().scenario,
            Scenario::Forced(ForcedParams::default())
        );
    }

    /// No flags but those `set` gives.
    fn flags(set: impl FnOnce(&mut SourceFlags)) -> SourceFlags {
        let mut f = SourceFlags::default();
        set(&mut f);
        f
    }

    #[test]
    fn flags_that_do_not_apply_are_refused_by_name() {
        let cases: [(&str, SourceFlags, &str); 8] = [
            ("mock:free-swing", flags(|f| f.baud = Some(9600)), "--baud"),
            (
                "serial:/dev/x",
                flags(|f| f.board = Some("b.toml".into())),
                "--board",
            ),
            ("can:can0", flags(|f| f.seed = Some(1)), "--seed"),
            ("slcan:/dev/x", flags(|f| f.rate_hz = Some(500.0)), "--rate"),
            ("serial:/dev/x", flags(|f| f.realtime = true), "--realtime"),
            (
                "serial:/dev/x",
                flags(|f| f.bitrate_bps = Some(500_000)),
                "--bitrate",
            ),
            (
                "mcap:x.mcap",
                flags(|f| f.candump_out = true),
                "--candump-out",
            ),
            (
                "mock:forced",
                flags(|f| f.psi_deg = Some(10.0)),
                "--psi-deg",
            ),
        ];
        for (spec, flags, flag) in cases {
            let e = parse(spec, flags).unwrap_err();
            assert!(e.0.starts_with(flag) && e.0.contains(spec), "{spec}: {e}");
        }
    }

    #[test]
    fn bad_specs_say_why() {
        for (spec, says) in [
            ("free-swing", "expected BACKEND:WHAT"),
            ("usb:/dev/x", "unknown backend `usb`"),
            ("mock:jump", "unknown scenario `jump`"),
            ("serial:", "names no serial port"),
            ("can: x", "names no CAN interface"),
            ("candump:", "names no file"),
        ] {
            let e = parse(spec, SourceFlags::default()).unwrap_err();
            assert!(e.0.contains(says), "{spec}: {e}");
        }
    }

    #[test]
    fn rates_are_whole_hz_in_the_icd_range() {
        assert_eq!(rate_hz("--rate", 100.0), Ok(100.0));
        assert_eq!(rate_hz("--rate", 2000.0), Ok(2000.0));
        for bad in [50.0, 2001.0, 500.5, f64::NAN, -500.0, 1e9] {
            let e = rate_hz("--rate", bad).unwrap_err();
            assert!(
                e.0.starts_with("--rate ") && e.0.contains("100 to 2000"),
                "{e}"
            );
        }
    }

    #[test]
    fn board_links() {
        assert_eq!(BoardLink::parse("uart").unwrap(), BoardLink::Uart);
        assert_eq!(
            BoardLink::parse("can:vcan0").unwrap().to_string(),
            "can:vcan0"
        );
        for bad in ["can", "can:", "can: x", "serial", "vcan0"] {
            assert!(BoardLink::parse(bad).is_err(), "{bad}");
        }
    }
}
