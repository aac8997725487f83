//! A classic CAN frame as the decoders see it: a plain value of our own, so the
//! protocol code does not depend on any CAN I/O crate. Front ends (socketcan,
//! SLCAN, candump) convert to and from it.

use std::fmt;

/// Largest 11-bit identifier.
pub const STANDARD_ID_MAX: u32 = 0x7FF;
/// Largest 29-bit identifier.
pub const EXTENDED_ID_MAX: u32 = 0x1FFF_FFFF;
/// Linux's `CAN_ERR_FLAG`: set in the identifier of an error frame.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// Data, remote or error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FrameKind {
    /// A data frame.
    Data,
    /// A remote transmission request: a DLC but no data.
    Remote,
    /// An error frame as Linux reports it: `id` holds the error class bits
    /// (without `CAN_ERR_FLAG`), `data` the details.
    Error,
}

/// One classic CAN 2.0 frame.
///
/// The fields are public for convenience; every consumer treats an
/// inconsistent frame (identifier too large, `len` above 8) as bad input and
/// never panics on it. The constructors only build valid frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    /// Identifier: 11 bits, or 29 bits when `extended`.
    pub id: u32,
    /// 29-bit identifier (CAN 2.0B).
    pub extended: bool,
    /// Data, remote or error frame.
    pub kind: FrameKind,
    /// Data length code, 0..=8 (for a remote frame: the requested length).
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; 8],
}

impl CanFrame {
    fn with(id: u32, extended: bool, kind: FrameKind, len: u8, payload: &[u8]) -> Self {
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Self {
            id,
            extended,
            kind,
            len,
            data,
        }
    }

    /// A data frame with an 11-bit identifier; `None` if `id > 0x7FF` or more
    /// than 8 bytes.
    pub fn new(id: u32, payload: &[u8]) -> Option<Self> {
        (id <= STANDARD_ID_MAX && payload.len() <= 8)
            .then(|| Self::with(id, false, FrameKind::Data, payload.len() as u8, payload))
    }

    /// A data frame with a 29-bit identifier; `None` if `id > 0x1FFFFFFF` or
    /// more than 8 bytes.
    pub fn new_extended(id: u32, payload: &[u8]) -> Option<Self> {
        (id <= EXTENDED_ID_MAX && payload.len() <= 8)
            .then(|| Self::with(id, true, FrameKind::Data, payload.len() as u8, payload))
    }

    /// A remote frame asking for `len` bytes.
    pub fn new_remote(id: u32, extended: bool, len: u8) -> Option<Self> {
        let max = if extended {
            EXTENDED_ID_MAX
        } else {
            STANDARD_ID_MAX
        };
        (id <= max && len <= 8).then(|| Self::with(id, extended, FrameKind::Remote, len, &[]))
    }

    /// An error frame with error class bits `class` (29 bits) and details.
    pub fn new_error(class: u32, payload: &[u8]) -> Option<Self> {
        (class <= EXTENDED_ID_MAX && payload.len() <= 8)
            .then(|| Self::with(class, true, FrameKind::Error, payload.len() as u8, payload))
    }

    /// The payload: the first `len` bytes (none for a remote frame; at most 8
    /// whatever `len` says).
    pub fn payload(&self) -> &[u8] {
        match self.kind {
            FrameKind::Remote => &[],
            _ => &self.data[..usize::from(self.len.min(8))],
        }
    }

    /// True when the identifier fits its format and `len <= 8`.
    pub fn is_valid(&self) -> bool {
        let max = if self.extended {
            EXTENDED_ID_MAX
        } else {
            STANDARD_ID_MAX
        };
        self.id <= max && self.len <= 8
    }
}

impl fmt::Display for CanFrame {
    /// candump's compact form: `123#DEADBEEF`, `12345678#`, `123#R`, `123#R4`
    /// (a remote frame with a non-zero length), `20000004#…` (an error frame:
    /// the class with `CAN_ERR_FLAG`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.kind, self.extended) {
            (FrameKind::Error, _) => write!(f, "{:08X}#", self.id | CAN_ERR_FLAG)?,
            (_, true) => write!(f, "{:08X}#", self.id)?,
            (_, false) => write!(f, "{:03X}#", self.id)?,
        }
        if self.kind == FrameKind::Remote {
            return match self.len {
                0 => write!(f, "R"),
                n => write!(f, "R{}", n.min(8)),
            };
        }
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constructors_validate() {
        assert!(CanFrame::new(0x800, &[]).is_none());
        assert!(CanFrame::new(0x7FF, &[0; 9]).is_none());
        assert!(CanFrame::new_extended(0x2000_0000, &[]).is_none());
        assert!(CanFrame::new_remote(0x123, false, 9).is_none());
        let f = CanFrame::new(0x123, &[0xDE, 0xAD]).unwrap();
        assert_eq!(f.payload(), &[0xDE, 0xAD]);
        assert_eq!(f.to_string(), "123#DEAD");
        assert_eq!(
            CanFrame::new_remote(0x12, false, 3).unwrap().to_string(),
            "012#R3"
        );
        assert_eq!(
            CanFrame::new_remote(0x12, false, 0).unwrap().to_string(),
            "012#R"
        );
        assert_eq!(
            CanFrame::new_error(0x4, &[0, 8]).unwrap().to_string(),
            "20000004#0008"
        );
        assert_eq!(
            CanFrame::new_extended(0x1ABCDE, &[1]).unwrap().to_string(),
            "001ABCDE#01"
        );
        let bad = CanFrame { len: 200, ..f };
        assert!(!bad.is_valid());
        assert_eq!(bad.payload().len(), 8);
    }
}
