//! The daemon: commissioning, supervision (modes, setpoints, faults, the LVDT trim),
//! flight cases and recording.

pub mod commission;
pub mod flight_cases;
pub mod plan;
