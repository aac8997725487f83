//! Link budget (ICD section 5): does the link carry the board's sample rate?
//!
//! * UART: a SAMPLE packet is 31 bytes on the wire (29 decoded, one COBS
//!   overhead byte, the delimiter); 8N1 is 10 bits a byte. 921600 baud carries
//!   at most 2972 samples/s, 115200 baud 371.
//! * CAN: three 8-byte data frames a sample. A standard-id frame is 111 bits
//!   with its interframe space, plus at most 24 stuff bits: 135 bits worst
//!   case, so 1 Mbit/s carries at least 2469 samples/s (TIME and STATUS add
//!   two frames a second, negligible).
//! * SLCAN: the CAN limit, and the adapter's serial line: a `tIIIL` line with
//!   8 data bytes is 22 characters (26 with a timestamp), 66 to 78 bytes a sample.

/// Worst-case bits of one 8-byte standard CAN data frame with interframe space.
pub const CAN_FRAME_BITS_WORST: f64 = 135.0;
/// Bytes of one UART SAMPLE packet on the wire.
pub const UART_SAMPLE_BYTES: f64 = 31.0;
/// Serial bits per byte (8N1).
pub const BITS_PER_BYTE_8N1: f64 = 10.0;
/// Bytes of the three SLCAN lines of one sample, with timestamps.
pub const SLCAN_SAMPLE_BYTES: f64 = 3.0 * 26.0;

/// The link of a source, as far as the budget is concerned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Link {
    /// A UART at this baud rate.
    Uart {
        /// Baud.
        baud: f64,
    },
    /// A CAN bus at this bit rate.
    Can {
        /// Bit/s.
        bitrate: f64,
    },
    /// A SLCAN adapter: its serial line and the bus behind it.
    Slcan {
        /// Serial baud to the adapter (USB adapters ignore it: pass `None`).
        baud: Option<f64>,
        /// CAN bit rate.
        bitrate: f64,
    },
}

/// Most samples per second the link carries.
pub fn max_sample_rate_hz(link: Link) -> f64 {
    let can = |bitrate: f64| bitrate / (3.0 * CAN_FRAME_BITS_WORST);
    match link {
        Link::Uart { baud } => baud / BITS_PER_BYTE_8N1 / UART_SAMPLE_BYTES,
        Link::Can { bitrate } => can(bitrate),
        Link::Slcan { baud, bitrate } => {
            let serial = baud
                .map(|b| b / BITS_PER_BYTE_8N1 / SLCAN_SAMPLE_BYTES)
                .unwrap_or(f64::INFINITY);
            serial.min(can(bitrate))
        }
    }
}

/// A warning when `fs_hz` exceeds what `link` carries.
pub fn check(link: Link, fs_hz: f64) -> Option<String> {
    let max = max_sample_rate_hz(link);
    (fs_hz > max).then(|| {
        format!(
            "the board's {fs_hz:.0} samples/s exceed what the link carries ({link:?}: at most {max:.0} samples/s); samples will be lost"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn icd_figures() {
        // ICD section 5: 921600 baud carries at most about 2970 samples/s, 115200 about 370.
        assert!((max_sample_rate_hz(Link::Uart { baud: 921_600.0 }) - 2972.9).abs() < 1.0);
        assert!((max_sample_rate_hz(Link::Uart { baud: 115_200.0 }) - 371.6).abs() < 1.0);
        assert!(check(Link::Uart { baud: 115_200.0 }, 500.0).is_some());
        assert!(check(Link::Uart { baud: 921_600.0 }, 2000.0).is_none());
        assert!(check(Link::Can { bitrate: 1e6 }, 2000.0).is_none());
        assert!(check(Link::Can { bitrate: 500e3 }, 2000.0).is_some());
        assert!(check(
            Link::Slcan {
                baud: Some(115_200.0),
                bitrate: 1e6
            },
            500.0
        )
        .is_some());
    }
}
