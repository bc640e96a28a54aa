//! CiA 402 (drives and motion control): the controlword/statusword state machine,
//! shared by the master (to read a drive's state and ask for transitions) and the
//! simulated drive (to be one). Pure: no I/O, no clock.

pub mod state;

pub use state::{Command, State, Transition, controlword, statusword};
