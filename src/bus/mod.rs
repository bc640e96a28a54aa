//! Buses: the only module that touches a socket. Two backends (SocketCAN, in-process),
//! candump logs, and the driver task with its handle.

pub mod candump;
pub mod driver;
pub mod error;
pub mod handle;
pub mod link;
pub mod lock;
pub mod memory;
pub mod port;
pub mod socketcan;
pub mod stats;
pub mod timer;

pub use driver::{TapDirection, TapFrame, Tapped, spawn, spawn_precise};
pub use error::BusError;
pub use handle::{BusHandle, RequestError};
pub use link::{Link, LinkEvent};
pub use memory::{Analyser, LinkSwitch, MemoryBus, MemoryPort};
pub use port::BusPort;
