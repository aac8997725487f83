//! Real transports for the ACC8-R board: thin I/O front ends that implement
//! [`Source`] on top of a [link](crate::link) and the sans-io decoders of
//! `acc8r_proto`.
//!
//! | spec | type | link |
//! |------|------|------|
//! | `serial:PATH` | [`SerialSource`] | the board's UART (ICD section 5) over a [`ByteLink`]: a serial port, 921600 baud 8N1 by default, or any other byte link |
//! | `slcan:PATH` | [`SlcanSource`] | a serial SLCAN (Lawicel) CAN adapter over a [`ByteLink`], 1 Mbit/s bus by default |
//! | `can:IFACE` | [`CanBusSource`] | a CAN bus over a [`FrameLink`]: a SocketCAN interface (`can0`, `vcan0`; Linux), kernel receive timestamps, or any other frame link |
//!
//! Each source is opened by path or interface (a new link at every
//! [`Source::start`], closed at [`Source::stop`]) or built on a link given
//! to it (`from_link`, e.g. one end of a [`MemoryLink`](crate::link::MemoryLink)
//! pair, kept across stop and start). [`TransportSpec::parse`] recognises
//! the specs and [`open`] builds the matching source as a `Box<dyn Source>`.
//!
//! # What a transport adds to the decoders
//!
//! * **Host receive time**: every event carries the receive time the link
//!   stamped (ns since the Unix epoch for the serial port, every packet or
//!   frame of one read sharing it; the kernel's `SO_TIMESTAMPNS` receive time
//!   of each frame on SocketCAN). Board time stays what the decoder made of
//!   it, with its [`BoardTimeProvenance`](crate::BoardTimeProvenance):
//!   native on the UART, measured or extrapolated on CAN.
//! * **Everything in order**: samples, STATUS, each decode problem with its
//!   [`Layer`] and position, hip-drive feedback, CAN TIME frames and adapter
//!   replies all come out of [`Source::next_event`]; the totals are also in
//!   [`Source::decode_stats`], one entry per layer: `uart`, or `slcan` and
//!   `can`, or `can` and `link`.
//! * **Capabilities**: [`Source::control`] sends board commands (UART) and
//!   hip-drive commands (UART and CAN); [`Source::can_tap`] (CAN sources)
//!   keeps every received frame with its host time, for a candump-style log.
//! * **Not started**: before [`Source::start`] and after [`Source::stop`],
//!   `next_event` and the controls fail with
//!   [`ErrorKind::NotStarted`].
//! * **Disconnects**: a link that fails mid-run (unplugged, EOF, read error,
//!   the far end of a memory link dropped) ends the source: what the end
//!   reveals (a packet cut short, counted as `truncated`) comes out first,
//!   then a [`SourceError`] of kind [`ErrorKind::Disconnected`] naming the
//!   link, on every later call: never a panic, never a stale sample. The read
//!   loop, the write helper and this mapping are written once for all three.

pub mod can;
pub(crate) mod can_front;
pub(crate) mod port;
pub mod serial;
pub mod slcan;

pub use self::can::{CanBusConfig, CanBusSource};
pub use self::serial::{SerialConfig, SerialSource, DEFAULT_WRITE_TIMEOUT};
pub use self::slcan::{SlcanConfig, SlcanSource, DEFAULT_REPLY_TIMEOUT};
pub use crate::link::{ByteLink, CanFrameSink, FrameLink};
#[cfg(target_os = "linux")]
pub use crate::link::{SocketCanConfig, SocketCanSender};

use crate::link::SerialPortConfig;
use crate::source::{BoardStatus, ErrorKind, Layer, Source, SourceError};
use acc8r_proto::can::{CanConfig, CanLayout};

/// A parsed transport spec.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TransportSpec {
    /// `serial:PATH`: the board's UART.
    Serial {
        /// Serial device path, e.g. `/dev/ttyUSB0` or `COM3`.
        path: String,
    },
    /// `slcan:PATH`: a serial SLCAN adapter.
    Slcan {
        /// Serial device path of the adapter, e.g. `/dev/ttyACM0`.
        path: String,
    },
    /// `can:IFACE`: a SocketCAN interface (Linux only).
    Can {
        /// Interface name, e.g. `can0` or `vcan0`.
        iface: String,
    },
}

impl TransportSpec {
    /// Parses `serial:PATH`, `slcan:PATH` or `can:IFACE`. `Ok(None)` for any
    /// other prefix (`mock:`, `candump:`, … are not transports); an error for
    /// a transport prefix with nothing after it.
    pub fn parse(spec: &str) -> Result<Option<Self>, SourceError> {
        let Some((kind, rest)) = spec.split_once(':') else {
            return Ok(None);
        };
        let make = |what: &str| -> Result<String, SourceError> {
            if rest.trim().is_empty() {
                let example = if kind == "can" {
                    "can0"
                } else {
                    "/dev/ttyUSB0"
                };
                Err(SourceError::new(
                    ErrorKind::Config,
                    format!("source `{spec}` names no {what}: write e.g. `{kind}:{example}`"),
                ))
            } else {
                Ok(rest.to_string())
            }
        };
        Ok(Some(match kind {
            "serial" => TransportSpec::Serial {
                path: make("serial port")?,
            },
            "slcan" => TransportSpec::Slcan {
                path: make("serial port")?,
            },
            "can" => TransportSpec::Can {
                iface: make("CAN interface")?,
            },
            _ => return Ok(None),
        }))
    }

    /// The spec string again.
    pub fn spec(&self) -> String {
        match self {
            TransportSpec::Serial { path } => format!("serial:{path}"),
            TransportSpec::Slcan { path } => format!("slcan:{path}"),
            TransportSpec::Can { iface } => format!("can:{iface}"),
        }
    }
}

/// Settings for [`open`] that the spec string does not carry.
#[derive(Debug, Clone, PartialEq)]
pub struct TransportOptions {
    /// Serial baud rate (`serial:` and the adapter link of `slcan:`); `None`
    /// for the default (921600).
    pub baud: Option<u32>,
    /// CAN bit rate for `slcan:`, bit/s (SocketCAN interfaces are configured
    /// with `ip link`, not here).
    pub can_bitrate_bps: u32,
    /// The CAN frame map; `None` for the ICD's ([`CanLayout::acc8r`]).
    pub can_layout: Option<CanLayout>,
    /// CAN decoder settings (nominal sample rate until a STATUS arrives).
    pub can_config: CanConfig,
}

impl Default for TransportOptions {
    fn default() -> Self {
        Self {
            baud: None,
            can_bitrate_bps: 1_000_000,
            can_layout: None,
            can_config: CanConfig::default(),
        }
    }
}

/// Builds the source for a transport spec (not started: call
/// [`Source::start`]). `Ok(None)` when `spec` is not a transport spec.
pub fn open(
    spec: &str,
    options: &TransportOptions,
) -> Result<Option<Box<dyn Source>>, SourceError> {
    let Some(parsed) = TransportSpec::parse(spec)? else {
        return Ok(None);
    };
    let layout = match &options.can_layout {
        Some(l) => l.clone(),
        None => default_layout()?,
    };
    let port = |path: String| {
        let mut port = SerialPortConfig::new(path);
        if let Some(baud) = options.baud {
            port.baud = baud;
        }
        port
    };
    Ok(Some(match parsed {
        TransportSpec::Serial { path } => {
            Box::new(SerialSource::new(port(path), SerialConfig::default()))
        }
        TransportSpec::Slcan { path } => {
            let mut config = SlcanConfig::with_layout(layout);
            config.set_bitrate_bps(options.can_bitrate_bps)?;
            config.can_config = options.can_config;
            Box::new(SlcanSource::new(port(path), config)?)
        }
        #[cfg(target_os = "linux")]
        TransportSpec::Can { iface } => {
            let config = CanBusConfig {
                layout,
                can_config: options.can_config,
            };
            Box::new(CanBusSource::socketcan(SocketCanConfig::new(iface), config)?)
        }
        #[cfg(not(target_os = "linux"))]
        TransportSpec::Can { iface } => {
            return Err(SourceError::new(
                ErrorKind::Unsupported,
                format!("can:{iface}: SocketCAN exists only on Linux; use an SLCAN adapter (`slcan:PORT`) here"),
            ))
        }
    }))
}

/// The ICD's frame map, as a configuration error if the built-in DBC fails.
pub(crate) fn default_layout() -> Result<CanLayout, SourceError> {
    CanLayout::acc8r().map_err(|e| {
        SourceError::new(
            ErrorKind::Config,
            format!("the built-in ACC8-R frame map does not load: {e}"),
        )
    })
}

/// Firmware string of a STATUS, e.g. `1.0`.
pub(crate) fn firmware_string(status: &BoardStatus) -> String {
    format!("{}.{}", status.fw_major, status.fw_minor)
}

/// The refusal of a START/STOP/SET_RATE by a CAN source.
pub(crate) fn uart_only(spec: &str, command: &acc8r_proto::Command) -> SourceError {
    SourceError::new(
        ErrorKind::Unsupported,
        format!(
            "{spec}: {command:?} is a UART command; on CAN the board always streams at the rate it was set to (ICD section 5)"
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        assert_eq!(
            TransportSpec::parse("serial:/dev/ttyUSB0"),
            Ok(Some(TransportSpec::Serial {
                path: "/dev/ttyUSB0".into()
            }))
        );
        assert_eq!(
            TransportSpec::parse("slcan:COM3"),
            Ok(Some(TransportSpec::Slcan {
                path: "COM3".into()
            }))
        );
        assert_eq!(
            TransportSpec::parse("can:vcan0").map(|s| s.map(|s| s.spec())),
            Ok(Some("can:vcan0".to_string()))
        );
        assert_eq!(TransportSpec::parse("mock:free-swing"), Ok(None));
        assert_eq!(TransportSpec::parse("nothing"), Ok(None));
        let e = TransportSpec::parse("serial:").expect_err("an error");
        assert_eq!(e.kind(), ErrorKind::Config);
        assert!(e.message.contains("serial:/dev/ttyUSB0"), "{e}");
        let e = TransportSpec::parse("can: ").expect_err("an error");
        assert!(e.message.contains("can:can0"), "{e}");
    }
}
