//! The daemon: commissioning, supervision (modes, setpoints, faults, the LVDT trim),
//! flight cases and recording.

pub mod commission;
pub mod core;
pub mod events;
pub mod feedback;
pub mod flight_cases;
pub mod history;
pub mod plan;
pub mod procedures;
pub mod recorder;
pub mod recording_dir;
pub mod request;
pub mod setpoints;
pub mod status;
pub mod supervisor;
