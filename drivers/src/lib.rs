//! # drivers — sources for the pendulum rig
//!
//! The [`Source`] trait and its backends. The simulated rig ([`mock`]) is a
//! first-class backend: a compound double pendulum integrated with RK4 and a
//! board model that turns the true specific forces into ICD counts.

pub mod mock;
pub mod proto;
pub mod replay;
pub mod source;
pub mod transport;

pub use source::{
    BoardStatus, Command, ErrorKind, Phase, SampleEvent, Source, SourceError, SourceEvent,
    SourceInfo,
};
