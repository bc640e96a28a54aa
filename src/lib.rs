//! morphd: commissioning and supervision of the four maxon EPOS2 drives of a morphing
//! wing over CANopen. See ARCHITECTURE.md for the map of this crate.

pub mod canopen;
pub mod cli;
pub mod config;
pub mod gains;
pub mod od;
