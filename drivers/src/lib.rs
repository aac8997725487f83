//! # drivers — sources for the pendulum rig
//!
//! The [`Source`] contract and its hardware and replay backends. Decoding is
//! the sans-io codec crate `acc8r_proto`; the simulated rig is the `sim`
//! crate, put behind this contract by `rig`.
//!
//! | module | contents |
//! |--------|----------|
//! | [`source`] | the contract: [`Source`], [`SourceEvent`] (samples with their [`BoardTimeProvenance`], STATUS, [`ProblemEvent`]s with their [`Layer`] and position, hip-drive feedback, CAN TIME frames, adapter replies, end of stream), the optional capabilities [`CanTap`] and [`Control`], [`ErrorKind`] |
//! | [`link`] | what carries bytes or frames: [`ByteLink`](link::ByteLink) (serial port, in-memory duplex), [`FrameLink`](link::FrameLink) (SocketCAN, in-memory bus) |
//! | [`transport`] | the sources on links: [`SerialSource`](transport::SerialSource) (UART), [`SlcanSource`](transport::SlcanSource), [`CanBusSource`](transport::CanBusSource) (SocketCAN or any frame link); spec parsing and [`transport::open`] |
//! | [`replay`] | `candump:FILE` through the same CAN back half |
//! | [`clock`] | host time and real-time pacing ([`clock::Pacer`]), written once |
//!
//! The path of one sample: a link read returns bytes with their receive time
//! → the transport pushes them through the decoder (`UartDecoder`, or
//! `SlcanDecoder` then `CanDecoder`) → each decoder event becomes a
//! [`SourceEvent`] in a per-source queue → [`Source::next_event`] hands them
//! out in order. Every backend keeps the same rules (not-started errors of one
//! kind, strictly increasing sequence numbers, no fabricated sample, problems
//! surfaced, end of stream); `tests/tests/contract.rs` checks them on each.

pub mod clock;
pub mod link;
pub mod replay;
pub mod source;
pub mod transport;

pub use source::{
    BoardStatus, BoardTimeProvenance, CanTap, Command, Control, ErrorKind, Layer, MotorCommand,
    MotorFeedback, ProblemEvent, SampleEvent, Source, SourceError, SourceEvent, SourceInfo,
    TappedFrame, DEFAULT_TAP_CAPACITY,
};
