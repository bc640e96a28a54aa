//! The daemon: commissioning, supervision (modes, setpoints, faults, the LVDT trim),
//! flight cases and recording.

pub mod commission;
pub mod commission_report;
pub mod core;
pub mod events;
pub mod failure;
pub mod feedback;
pub mod flight_cases;
pub mod history;
/// The drive plan lives below both `daemon` and `sim` (the gain check plans the drive too).
pub use crate::drive_plan as plan;
pub mod procedures;
pub mod recorder;
pub mod recording_dir;
pub mod request;
pub mod setpoints;
pub mod status;
pub mod supervisor;
