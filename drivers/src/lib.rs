//! # drivers — sources for the pendulum rig
//!
//! The [`Source`] contract and its hardware and replay backends: the serial,
//! SLCAN and SocketCAN transports ([`transport`]) and candump replay
//! ([`replay`]). Decoding is the sans-io codec crate `acc8r_proto`; the
//! simulated rig is the `sim` crate, put behind this contract by `rig`.

pub mod replay;
pub mod source;
pub mod transport;

pub use source::{
    BoardStatus, Command, ErrorKind, SampleEvent, Source, SourceError, SourceEvent, SourceInfo,
};
