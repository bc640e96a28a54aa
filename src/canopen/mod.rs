//! The CANopen protocol, sans I/O: wire types and (in later slices) the state machines.

pub mod types;

pub use types::{CobId, NodeId, ObjectIndex};
