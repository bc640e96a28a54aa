//! morphd: commissioning and supervision of the four maxon EPOS2 drives of a morphing
//! wing over CANopen. See ARCHITECTURE.md for the map of this crate.

// Errors carry the file, line, key and offending value for the user; they are on cold paths.
#![allow(clippy::result_large_err)]
// The unsafe budget: none but at the sites allowed one by one, each with its SAFETY
// comment (socketcan's recvmsg with its control message and the reactor registration,
// sched_setscheduler); nix makes the other syscalls.
#![deny(unsafe_code)]

pub mod api;
pub mod bus;
pub mod canopen;
pub mod cia402;
pub mod cli;
pub mod config;
pub mod cpu_time;
pub mod daemon;
pub mod drive_plan;
pub mod gains;
pub mod ident;
pub mod input_file;
pub mod model;
pub mod od;
pub mod sched;
pub mod sim;
pub mod wire;
