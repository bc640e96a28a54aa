//! The daemon: commissioning, supervision (modes, setpoints, faults, the LVDT trim),
//! flight cases and recording.

// Numeric casts are checked (`try_from`) or allowed one by one with the reason they
// cannot truncate (issue 23): a value sent to a drive is never cut silently. Tests may
// cast freely.
#![cfg_attr(
    not(test),
    deny(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_possible_wrap,
        clippy::cast_precision_loss,
        clippy::cast_lossless
    )
)]

pub mod commission;
pub mod commission_report;
pub mod core;
pub mod events;
pub mod failure;
pub mod feedback;
pub mod flight_cases;
pub mod history;
pub mod identify;
/// The drive plan lives below both `daemon` and `sim` (the gain check plans the drive too).
pub use crate::drive_plan as plan;
pub mod procedures;
pub mod recorder;
pub mod recording_dir;
pub mod request;
pub mod setpoints;
pub mod status;
pub mod supervisor;
pub mod verification;
pub mod verify;
